#version 460
// feature_loss_reduce: the feature loss from the per-workgroup partial sums of
// feature_resize_loss, in a fixed order (bit-identical run to run, whatever the subgroup size:
// no subgroup operations, no atomics).
// Reads  partials[0, num_partials).
// Writes loss_out[0] = lambda * raw, loss_out[1] = raw, raw = (sum of partials) * inv_count.
// One workgroup: invocation t sums partials t, t + WG, t + 2 WG, ... in order into shared
// memory, then invocation 0 adds the WG sums in order.
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
const uint WG = gl_WorkGroupSize.x;
layout(std430, set = 0, binding = 0) readonly buffer Partials { float partials[]; };
layout(std430, set = 0, binding = 1) writeonly buffer LossOut { float loss_out[]; };
layout(push_constant) uniform Push {
    uint num_partials;
    float lambda;
    float inv_count;
} pc;

shared float s_sum[WG];

void main() {
    const uint t = gl_LocalInvocationID.x;
    float sum = 0.0;
    for (uint g = t; g < pc.num_partials; g += WG) sum += partials[g];
    s_sum[t] = sum;
    barrier();
    if (t == 0) {
        float total = 0.0;
        for (uint s = 0; s < WG; ++s) total += s_sum[s];
        const float raw = total * pc.inv_count;
        loss_out[0] = pc.lambda * raw;
        loss_out[1] = raw;
    }
}
