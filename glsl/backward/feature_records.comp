#version 460
// feature_records: folds one feature chunk's per-splat records into the backward.
// Reads  feature_records[N * KF] (blend_*features_backward*, or backward_reduce of their
//        partials: lib/records.glsl FGAUSS_* for 3D Gaussians, FSURFEL_* for surfels, KF = the
//        screen part + CHANNELS).
// Writes grad2d[N * KG] += the screen part (mean2d, conic or transform rows, opacity: the
//        gradients the chunk's features send through alpha), at the kind's record offsets;
//        grad_features[g * C + c0 + c] = the chunk's feature gradients (c < CHANNELS, c0 + c < C).
// One invocation per splat, a fixed order of additions (chunk after chunk, after the colour's
// own record), so the deterministic mode stays bit-identical.
#include "lib/wide.glsl"
#include "lib/common.glsl"
#include "lib/records.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(constant_id = SPEC_CHANNELS) const uint CHANNELS = 8;
#ifdef WIDE
WIDE_REF(readonly, FeatureRecords, float)
#define feature_records WIDE_AT(FeatureRecords, 0)
#else
layout(std430, set = 0, binding = 0) readonly buffer FeatureRecords { float feature_records[]; };
#endif
#ifdef WIDE
WIDE_REF(, Grad2d, float)
#define grad2d WIDE_AT(Grad2d, 1)
#else
layout(std430, set = 0, binding = 1) buffer Grad2d { float grad2d[]; };
#endif
#ifdef WIDE
WIDE_REF(writeonly, GradFeatures, float)
#define grad_features WIDE_AT(GradFeatures, 2)
#else
layout(std430, set = 0, binding = 2) writeonly buffer GradFeatures { float grad_features[]; };
#endif
layout(push_constant) uniform Push {
    uint n;
    uint surfel;         // 0: 3D Gaussian records, 1: surfel records
    uint total_channels; // C
    uint channel_offset; // c0
} pc;

void main() {
    const uint g = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (g >= pc.n) return;
    if (pc.surfel == 0u) {
        const uint kf = FGAUSS_FEATURES + CHANNELS, src = g * kf, dst = g * GAUSS_LEN;
        for (uint q = 0; q < 2u; ++q) grad2d[dst + GAUSS_MEAN2D + q] += feature_records[src + FGAUSS_MEAN2D + q];
        for (uint q = 0; q < 3u; ++q) grad2d[dst + GAUSS_CONIC + q] += feature_records[src + FGAUSS_CONIC + q];
        grad2d[dst + GAUSS_OPACITY] += feature_records[src + FGAUSS_OPACITY];
        for (uint c = 0; c < CHANNELS; ++c) {
            const uint chan = pc.channel_offset + c;
            if (chan < pc.total_channels) grad_features[g * pc.total_channels + chan] = feature_records[src + FGAUSS_FEATURES + c];
        }
    } else {
        const uint kf = FSURFEL_FEATURES + CHANNELS, src = g * kf, dst = g * SURFEL_LEN;
        for (uint q = 0; q < 2u; ++q) grad2d[dst + SURFEL_MEAN2D + q] += feature_records[src + FSURFEL_MEAN2D + q];
        grad2d[dst + SURFEL_OPACITY] += feature_records[src + FSURFEL_OPACITY];
        for (uint q = 0; q < 3u; ++q) {
            grad2d[dst + SURFEL_TU + q] += feature_records[src + FSURFEL_TU + q];
            grad2d[dst + SURFEL_TV + q] += feature_records[src + FSURFEL_TV + q];
            grad2d[dst + SURFEL_TW + q] += feature_records[src + FSURFEL_TW + q];
        }
        for (uint c = 0; c < CHANNELS; ++c) {
            const uint chan = pc.channel_offset + c;
            if (chan < pc.total_channels) grad_features[g * pc.total_channels + chan] = feature_records[src + FSURFEL_FEATURES + c];
        }
    }
}
