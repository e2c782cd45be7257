#version 460
// mlp_grad_reduce: adds the per-workgroup rows of an MLP's parameter gradient (written by
// adapter_backward) in row order, so the gradient is the same run to run.
// Reads  partials[row * params + p], rows = pc.rows; grad_params when pc.accumulate.
// Writes grad_params[p] = (accumulate ? grad_params[p] : 0) + the rows' sum. One invocation
// per parameter.
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer Partials { float partials[]; };
layout(std430, set = 0, binding = 1) buffer GradParams { float grad_params[]; };
layout(push_constant) uniform Push {
    uint params;
    uint rows;
    uint accumulate;
} pc;

void main() {
    const uint p = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (p >= pc.params) return;
    float acc = 0.0;
    for (uint r = 0u; r < pc.rows; ++r) acc += partials[r * pc.params + p];
    grad_params[p] = pc.accumulate != 0u ? grad_params[p] + acc : acc;
}
