#version 460
// loss_ssim_h: horizontal half of the SSIM window over the five SSIM statistics.
// Reads  rendered, target (interleaved RGB), mask (per pixel, if has_mask): the statistics are
//        those of the masked images m x, m y.
// Writes h_stats[s * count + e] for s in {x, y, x², y², xy}, e = the element index.
// One invocation per element; 11 taps; zero outside the image (3DGS pads with zeros).
#include "lib/common.glsl"
#include "train/loss_common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer Rendered { float rendered[]; };
layout(std430, set = 0, binding = 1) readonly buffer Target { float target[]; };
layout(std430, set = 0, binding = 2) writeonly buffer HStats { float h_stats[]; };
layout(std430, set = 0, binding = 3) readonly buffer Mask { float mask[]; };
layout(push_constant) uniform Push { LossParams p; } pc;

void main() {
    const uint count = pc.p.width * pc.p.height * 3;
    const uint e = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (e >= count) return;
    const uint c = e % 3;
    const uint pix = e / 3;
    const int x = int(pix % pc.p.width);
    const uint row = pix - uint(x);
    float s[5] = float[5](0, 0, 0, 0, 0);
    for (int k = 0; k < 11; ++k) {
        int xx = x + k - 5;
        if (xx < 0 || xx >= int(pc.p.width)) continue;
        uint j = (row + uint(xx)) * 3 + c;
        float m = pc.p.has_mask != 0u ? mask[row + uint(xx)] : 1.0;
        float a = m * rendered[j];
        float b = m * target[j];
        float w = SSIM_WINDOW[k];
        s[0] += w * a;
        s[1] += w * b;
        s[2] += w * a * a;
        s[3] += w * b * b;
        s[4] += w * a * b;
    }
    for (uint i = 0; i < 5; ++i) h_stats[i * count + e] = s[i];
}
