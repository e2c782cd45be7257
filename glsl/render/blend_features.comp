#version 460
// blend_features: one chunk of N-channel feature splatting for 3D Gaussians (gsplat's
// `rasterization` with arbitrary channels, Feature 3DGS). The 3DGS blend (render/blend.comp,
// render/blend_gaussian.glsl) over the frame's sorted intersections, with the colour replaced
// by CHANNELS feature channels (render/feature_pass.glsl says what it reads and writes): the
// same evaluation, thresholds, early stop and alpha boxes, so every pixel blends the same
// Gaussians with the same weights w = alpha T as the colour; no other output is written.
#define FEATURE_PASS
#include "render/blend_gaussian.glsl"
