#version 460
// feature_decode_grad_reduce: second half of the decoder's parameter gradient: adds the
// per-chunk partial sums of feature_decode_grad_partial in chunk order and writes them in the
// parameter layout, so one Adam step over [W | b] trains the decoder.
// Reads  partials[chunk * pairs + r], r = k (C + 1) + c (c = C: bias).
// Writes grad_params = [dW (K x C, row-major) | db (K)] (overwritten, not accumulated).
// One invocation per pair.
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer Partials { float partials[]; };
layout(std430, set = 0, binding = 1) writeonly buffer GradParams { float grad_params[]; };
layout(push_constant) uniform Push {
    uint pixels;
    uint in_channels;
    uint out_channels;
    uint chunk_len;
    uint num_chunks;
} pc;

void main() {
    const uint pairs = pc.out_channels * (pc.in_channels + 1u);
    const uint r = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (r >= pairs) return;
    const uint k = r / (pc.in_channels + 1u);
    const uint c = r - k * (pc.in_channels + 1u);
    float acc = 0.0;
    for (uint chunk = 0; chunk < pc.num_chunks; ++chunk) acc += partials[chunk * pairs + r];
    grad_params[c < pc.in_channels ? k * pc.in_channels + c : pc.out_channels * pc.in_channels + k] = acc;
}
