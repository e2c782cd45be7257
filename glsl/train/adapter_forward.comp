#version 460
// adapter_forward: the residual Gaussian adapter (UFV-Splatter's adapter module) applied to
// fixed base Gaussians: per Gaussian i, r = MLP(inputs[i]) (lib/mlp.glsl), then
//   means = base_means + s_pos r[0..3],   log_scales = base + s_scale r[3..6],
//   quats = base + s_rot r[6..10],        opacity_logits = base + s_opacity r[10],
//   sh[DC] = base_dc + s_colour r[11..14] (the higher SH coefficients are the base's, untouched).
// Reads  inputs [n x dims[0]], mlp_weights, base [n x 14] (means, log-scales, quat, opacity
//        logit, SH DC: the packed base rows).
// Writes means [3n], log_scales [3n], quats [4n], opacity_logits [n], sh[i * sh_stride + 0..3].
// One invocation per Gaussian; the network is small (≤ 4 layers of ≤ 64), so each invocation
// keeps its activations in registers and reads the weights, the same for every invocation.
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer Inputs { float inputs[]; };
layout(std430, set = 0, binding = 1) readonly buffer MlpWeights { float mlp_weights[]; };
layout(std430, set = 0, binding = 2) readonly buffer Base { float base[]; };
layout(std430, set = 0, binding = 3) writeonly buffer Means { float means[]; };
layout(std430, set = 0, binding = 4) writeonly buffer LogScales { float log_scales[]; };
layout(std430, set = 0, binding = 5) writeonly buffer Quats { float quats[]; };
layout(std430, set = 0, binding = 6) writeonly buffer OpacityLogits { float opacity_logits[]; };
layout(std430, set = 0, binding = 7) writeonly buffer Sh { float sh[]; };
layout(push_constant) uniform Push {
    uint n;
    uint sh_stride;
    uint pad;
    float scale[5]; // position, log-scale, rotation, opacity, colour
} pc;

#define MLP_INPUT(row, j) inputs[(row) * MLP_D0 + (j)]
#include "lib/mlp.glsl"
#include "train/adapter_common.glsl"

void main() {
    const uint i = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (i >= pc.n) return;
    float acts[MLP_MAX_LAYERS][MLP_MAX_WIDTH];
    mlp_eval(i, acts);
    const uint last = MLP_LAYERS - 1u;
    float r[ADAPTER_OUT];
    for (uint k = 0u; k < ADAPTER_OUT; ++k) r[k] = acts[last][k] * adapter_scale(k);
    const uint b = i * ADAPTER_OUT;
    for (uint c = 0u; c < 3u; ++c) means[3u * i + c] = base[b + c] + r[c];
    for (uint c = 0u; c < 3u; ++c) log_scales[3u * i + c] = base[b + 3u + c] + r[3u + c];
    for (uint c = 0u; c < 4u; ++c) quats[4u * i + c] = base[b + 6u + c] + r[6u + c];
    opacity_logits[i] = base[b + 10u] + r[10u];
    for (uint c = 0u; c < 3u; ++c) sh[i * pc.sh_stride + c] = base[b + 11u + c] + r[11u + c];
}
