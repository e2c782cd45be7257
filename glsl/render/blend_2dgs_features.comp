#version 460
// blend_2dgs_features: one chunk of N-channel feature splatting for 2DGS surfels. The surfel
// blend (render/blend_2dgs.comp, render/blend_surfel.glsl) over the frame's sorted
// intersections with the colour replaced by CHANNELS feature channels
// (render/feature_pass.glsl says what it reads and writes): the same ray-splat intersection,
// low-pass fallback, thresholds and early stop, so every pixel blends the same surfels with the
// same weights as the colour; no other output is written.
#define FEATURE_PASS
#include "render/blend_surfel.glsl"
