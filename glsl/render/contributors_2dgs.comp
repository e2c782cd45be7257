#version 460
// contributors_2dgs: the first max_contrib contributing 2DGS surfels of every pixel and their
// blend weights (render/contributor_pass.glsl says what it reads and writes), by the surfel
// blend's own walk (render/blend_2dgs.comp, render/blend_surfel.glsl: ray-splat intersection,
// low-pass fallback), one 16x16 tile per workgroup over a band of tile rows.
#define CONTRIB_PASS
#include "render/blend_surfel.glsl"
