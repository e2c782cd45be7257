#version 460
// blend_features_backward: the blend backward of one chunk of N-channel features for 3D
// Gaussians, with float atomics.
// The kind's blend backward (backward/blend_backward_body.glsl with FEATURE_PASS): the same
// traversal, T recovery and per-pixel evaluation, with the chunk's feature channels in place
// of the colour and no depth, alpha, normal or distortion channel. Reads the splat data, the
// frame's n_contrib and final T, features[N * C] (row-major), dL/dF[C * P] (channel-major) and
// the per-channel background; writes per splat the feature record (lib/records.glsl FGAUSS_* /
// FSURFEL_*: dL/d the screen-space parameters through alpha, dL/d the chunk's features),
// which backward/feature_records.comp adds to the splat's record.
#extension GL_EXT_shader_atomic_float : require
#define ATOMIC_FLOAT 1
#define FEATURE_PASS 1
#include "backward/blend_backward_body.glsl"
