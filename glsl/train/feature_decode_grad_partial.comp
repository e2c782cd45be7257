#version 460
// feature_decode_grad_partial: first half of the decoder's parameter gradient, reduced over
// pixels in a fixed order (deterministic: no atomics, no subgroup operations):
//   dW[k][c] = sum_p grad_decoded[k][p] features[c][p],  db[k] = sum_p grad_decoded[k][p].
// The pixels are cut into num_chunks chunks of chunk_len; this pass writes one partial sum
// per (chunk, pair) and feature_decode_grad_reduce adds the chunks in order.
// Reads  features [C x P], grad_decoded [K x P].
// Writes partials[chunk * pairs + r], pairs = K (C + 1), r = k (C + 1) + c; c = C is the bias.
// One invocation per (chunk, pair), walking its chunk's pixels in order. (A plain reduction,
// not a tiled GEMM: each invocation streams two rows, which suits lavapipe; a GPU would
// want shared-memory tiles.)
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer Features { float features[]; };
layout(std430, set = 0, binding = 1) readonly buffer GradDecoded { float grad_decoded[]; };
layout(std430, set = 0, binding = 2) writeonly buffer Partials { float partials[]; };
layout(push_constant) uniform Push {
    uint pixels;
    uint in_channels;
    uint out_channels;
    uint chunk_len;
    uint num_chunks;
} pc;

void main() {
    const uint pairs = pc.out_channels * (pc.in_channels + 1u);
    const uint e = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (e >= pairs * pc.num_chunks) return;
    const uint chunk = e / pairs;
    const uint r = e - chunk * pairs;
    const uint k = r / (pc.in_channels + 1u);
    const uint c = r - k * (pc.in_channels + 1u);
    const uint begin = chunk * pc.chunk_len;
    const uint end = min(pc.pixels, begin + pc.chunk_len);
    const uint g = k * pc.pixels;
    float acc = 0.0;
    if (c < pc.in_channels) {
        const uint f = c * pc.pixels;
        for (uint p = begin; p < end; ++p) acc += grad_decoded[g + p] * features[f + p];
    } else {
        for (uint p = begin; p < end; ++p) acc += grad_decoded[g + p];
    }
    partials[e] = acc;
}
