#version 460
// blend_2dgs_features_backward_cas: the blend backward of one chunk of N-channel features for
// 2DGS surfels, with the compare-and-swap loop or (DETERMINISTIC = 1) per-intersection partials.
// The kind's blend backward (backward/blend_backward_body.glsl with FEATURE_PASS): the same
// traversal, T recovery and per-pixel evaluation, with the chunk's feature channels in place
// of the colour and no depth, alpha, normal or distortion channel. Reads the splat data, the
// frame's n_contrib and final T, features[N * C] (row-major), dL/dF[C * P] (channel-major) and
// the per-channel background; writes per splat the feature record (lib/records.glsl FGAUSS_* /
// FSURFEL_*: dL/d the screen-space parameters through alpha, dL/d the chunk's features),
// which backward/feature_records.comp adds to the splat's record.
#define SURFEL 1
#define FEATURE_PASS 1
#include "backward/blend_backward_body.glsl"
