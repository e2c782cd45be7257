#version 460
// feature_decode_backward: the decoder's gradient with respect to the rendered features,
// grad_features[c][p] = sum_k W[k][c] grad_decoded[k][p] (the transpose of feature_decode).
// Reads  grad_decoded [K x P], params = [W (K x C) | b (K)].
// Writes grad_features [C x P] (every element).
// One invocation per (c, p), summing k = 0..K-1 in order: a gather, no atomics; same access
// pattern as feature_decode.
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer GradDecoded { float grad_decoded[]; };
layout(std430, set = 0, binding = 1) readonly buffer Params { float params[]; };
layout(std430, set = 0, binding = 2) writeonly buffer GradFeatures { float grad_features[]; };
layout(push_constant) uniform Push {
    uint pixels;
    uint in_channels;
    uint out_channels;
} pc;

void main() {
    const uint e = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (e >= pc.in_channels * pc.pixels) return;
    const uint c = e / pc.pixels;
    const uint p = e - c * pc.pixels;
    float acc = 0.0;
    for (uint k = 0; k < pc.out_channels; ++k) {
        acc += params[k * pc.in_channels + c] * grad_decoded[k * pc.pixels + p];
    }
    grad_features[e] = acc;
}
