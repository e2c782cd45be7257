#version 460
// loss_ssim_back_h: horizontal half of the adjoint window over the three SSIM derivative maps
// (the window is symmetric and zero-padded, so its adjoint is the same filter).
// Reads  ssim_grads (from loss_ssim_v). Writes h_grads, same layout (3 planes of count).
#include "lib/common.glsl"
#include "train/loss_common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer SsimGrads { float ssim_grads[]; };
layout(std430, set = 0, binding = 1) writeonly buffer HGrads { float h_grads[]; };
layout(push_constant) uniform Push { LossParams p; } pc;

void main() {
    const uint count = pc.p.width * pc.p.height * 3;
    const uint e = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (e >= count) return;
    const uint c = e % 3;
    const uint pix = e / 3;
    const int x = int(pix % pc.p.width);
    const uint row = pix - uint(x);
    float s[3] = float[3](0, 0, 0);
    for (int k = 0; k < 11; ++k) {
        int xx = x + k - 5;
        if (xx < 0 || xx >= int(pc.p.width)) continue;
        uint j = (row + uint(xx)) * 3 + c;
        float w = SSIM_WINDOW[k];
        for (uint i = 0; i < 3; ++i) s[i] += w * ssim_grads[i * count + j];
    }
    for (uint i = 0; i < 3; ++i) h_grads[i * count + e] = s[i];
}
