#version 460
// contributors: the first max_contrib contributing 3D Gaussians of every pixel and their blend
// weights (render/contributor_pass.glsl says what it reads and writes), by the 3DGS blend's own
// walk (render/blend.comp, render/blend_gaussian.glsl), one 16x16 tile per workgroup over a
// band of tile rows.
#define CONTRIB_PASS
#include "render/blend_gaussian.glsl"
