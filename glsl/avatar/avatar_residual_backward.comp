#version 460
// avatar_residual_backward: the decoder's output gradient from avatar_residual's outputs':
//   grad_outputs[i * 13 + k] = s_k dL/d(what output k moved): the effective means (from
//   skin_backward), the posed log-scales, the effective rotations (skin_backward), the posed
//   SH DC; (the canonical attributes get the same gradients unscaled: eff = canonical + s r).
// Reads  grad_eff_means [3n], grad_eff_quats [4n], grad_log_scales [3n], grad_sh [n x sh_stride].
// Writes grad_outputs [13n] (overwritten). One invocation per Gaussian of the decoder's rows
// (Gaussian first + i for output row i, as in avatar_residual).
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer GradEffMeans { float grad_eff_means[]; };
layout(std430, set = 0, binding = 1) readonly buffer GradEffQuats { float grad_eff_quats[]; };
layout(std430, set = 0, binding = 2) readonly buffer GradLogScales { float grad_log_scales[]; };
layout(std430, set = 0, binding = 3) readonly buffer GradSh { float grad_sh[]; };
layout(std430, set = 0, binding = 4) writeonly buffer GradOutputs { float grad_outputs[]; };
layout(push_constant) uniform Push {
    uint n;
    uint sh_stride;
    float s_pos, s_scale, s_rot, s_colour;
    uint first;
} pc;

const uint OUT = 13u;

void main() {
    const uint i = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (i >= pc.n) return;
    const uint o = i * OUT;
    const uint g = pc.first + i;
    for (uint c = 0u; c < 3u; ++c) grad_outputs[o + c] = pc.s_pos * grad_eff_means[3u * g + c];
    for (uint c = 0u; c < 3u; ++c) grad_outputs[o + 3u + c] = pc.s_scale * grad_log_scales[3u * g + c];
    for (uint c = 0u; c < 4u; ++c) grad_outputs[o + 6u + c] = pc.s_rot * grad_eff_quats[4u * g + c];
    for (uint c = 0u; c < 3u; ++c) grad_outputs[o + 10u + c] = pc.s_colour * grad_sh[g * pc.sh_stride + c];
}
