#version 460
// weighted_l1_reduce: weighted_l1's loss from its per-workgroup partials, in a fixed order.
// Reads  partials [groups].
// Writes out[0] = lambda · L, out[1] = L, L = (Σ partials) / (3P).
// One invocation walks them all: there are 3P / workgroup partials, few.
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer Partials { float partials[]; };
layout(std430, set = 0, binding = 1) writeonly buffer LossOut { float loss_out[]; };
layout(push_constant) uniform Push {
    uint groups;
    float inv_elements; // 1 / (3P)
    float lambda;
} pc;

void main() {
    if (gl_LocalInvocationID.x != 0u || flat_workgroup_id() != 0u) return;
    float sum = 0.0;
    for (uint g = 0u; g < pc.groups; ++g) sum += partials[g];
    const float l = sum * pc.inv_elements;
    loss_out[0] = pc.lambda * l;
    loss_out[1] = l;
}
