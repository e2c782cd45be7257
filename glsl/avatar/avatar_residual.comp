#version 460
// avatar_residual: the decoder's residuals applied to the canonical Gaussians (issue 12 item 5:
// per-Gaussian offsets of position, scale and rotation and a colour residual). Per Gaussian i,
// r = outputs[i * 13 ..] (position 0..3, log-scale 3..6, rotation 6..10, colour 10..13):
//   eff_means = means + s_pos r[0..3]        eff_quats = quats + s_rot r[6..10]
//   posed.log_scales = log_scales + s_scale r[3..6]   posed.sh[DC] = sh[DC] + s_colour r[10..13]
// (skin_forward then poses eff_means and eff_quats into the posed scene's means and rotations;
// its higher SH coefficients and opacity are its own.)
// Reads  outputs [13n] (mlp_forward), the canonical means [3n], quats [4n], log_scales [3n],
//        sh [n x sh_stride].
// Writes eff_means [3n], eff_quats [4n], posed_log_scales [3n], posed_sh[i * sh_stride + 0..3].
// One invocation per Gaussian of the decoder's rows: Gaussian first + i for output row i (a
// body part's decoder covers the avatar's last rows, the body's decoder the others).
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer Outputs { float outputs[]; };
layout(std430, set = 0, binding = 1) readonly buffer Means { float means[]; };
layout(std430, set = 0, binding = 2) readonly buffer Quats { float quats[]; };
layout(std430, set = 0, binding = 3) readonly buffer LogScales { float log_scales[]; };
layout(std430, set = 0, binding = 4) readonly buffer Sh { float sh[]; };
layout(std430, set = 0, binding = 5) writeonly buffer EffMeans { float eff_means[]; };
layout(std430, set = 0, binding = 6) writeonly buffer EffQuats { float eff_quats[]; };
layout(std430, set = 0, binding = 7) writeonly buffer PosedLogScales { float posed_log_scales[]; };
layout(std430, set = 0, binding = 8) buffer PosedSh { float posed_sh[]; };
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
    for (uint c = 0u; c < 3u; ++c) eff_means[3u * g + c] = means[3u * g + c] + pc.s_pos * outputs[o + c];
    for (uint c = 0u; c < 3u; ++c) posed_log_scales[3u * g + c] = log_scales[3u * g + c] + pc.s_scale * outputs[o + 3u + c];
    for (uint c = 0u; c < 4u; ++c) eff_quats[4u * g + c] = quats[4u * g + c] + pc.s_rot * outputs[o + 6u + c];
    for (uint c = 0u; c < 3u; ++c) posed_sh[g * pc.sh_stride + c] = sh[g * pc.sh_stride + c] + pc.s_colour * outputs[o + 10u + c];
}
