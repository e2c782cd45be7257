#version 460
// loss_ssim_v: vertical half of the SSIM window, the SSIM map, its partial derivatives and
// per-workgroup partial sums of SSIM and |rendered - target|.
// Reads  h_stats (from loss_ssim_h), rendered, target, mask (if has_mask: excluded elements
//        add nothing to either sum and get zero SSIM derivatives).
// Writes ssim_grads[s * count + e] for s in {d/d mu_x, d/d E[x²], d/d E[xy]} of the element's
//        SSIM value, and partials[3 * group + {0, 1, 2}] = (sum of SSIM, sum of |x - y|, sum of
//        (clamp(x, 0, 1) - y)^2, for the PSNR the trainer reports) of the workgroup's elements. Partial sums are reduced later in a fixed order, so the loss is
//        bit-identical run to run (no float atomics).
#extension GL_KHR_shader_subgroup_basic : require
#extension GL_KHR_shader_subgroup_arithmetic : require
#include "lib/common.glsl"
#include "train/loss_common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(constant_id = SPEC_MAX_SUBGROUPS) const uint MAX_SUBGROUPS = 64;
layout(std430, set = 0, binding = 0) readonly buffer HStats { float h_stats[]; };
layout(std430, set = 0, binding = 1) readonly buffer Rendered { float rendered[]; };
layout(std430, set = 0, binding = 2) readonly buffer Target { float target[]; };
layout(std430, set = 0, binding = 3) writeonly buffer SsimGrads { float ssim_grads[]; };
layout(std430, set = 0, binding = 4) writeonly buffer Partials { float partials[]; };
layout(std430, set = 0, binding = 5) readonly buffer Mask { float mask[]; };
layout(push_constant) uniform Push { LossParams p; } pc;

shared float s_ssim[MAX_SUBGROUPS];
shared float s_l1[MAX_SUBGROUPS];
shared float s_se[MAX_SUBGROUPS];

void main() {
    const uint count = pc.p.width * pc.p.height * 3;
    const uint group = flat_workgroup_id();
    const uint e = group * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    float ssim = 0.0;
    float l1 = 0.0;
    float se = 0.0;
    if (e < count) {
        const uint row_stride = pc.p.width * 3;
        const int y = int(e / row_stride);
        float s[5] = float[5](0, 0, 0, 0, 0);
        for (int k = 0; k < 11; ++k) {
            int yy = y + k - 5;
            if (yy < 0 || yy >= int(pc.p.height)) continue;
            uint j = e + uint(yy - y) * row_stride;
            float w = SSIM_WINDOW[k];
            for (uint i = 0; i < 5; ++i) s[i] += w * h_stats[i * count + j];
        }
        float m1 = s[0], m2 = s[1];
        float s11 = s[2] - m1 * m1;
        float s22 = s[3] - m2 * m2;
        float s12 = s[4] - m1 * m2;
        float a = 2.0 * m1 * m2 + SSIM_C1;
        float b = 2.0 * s12 + SSIM_C2;
        float c = m1 * m1 + m2 * m2 + SSIM_C1;
        float d = s11 + s22 + SSIM_C2;
        float cd = c * d;
        ssim = a * b / cd;
        const bool keep = pc.p.has_mask == 0u || mask[e / 3] != 0.0;
        ssim_grads[e] = keep ? (2.0 * m2 * b - 2.0 * m2 * a) / cd - ssim * (2.0 * m1 / c - 2.0 * m1 / d) : 0.0;
        ssim_grads[count + e] = keep ? -ssim / d : 0.0;
        ssim_grads[2 * count + e] = keep ? 2.0 * a / cd : 0.0;
        ssim = keep ? ssim : 0.0;
        l1 = keep ? abs(rendered[e] - target[e]) : 0.0;
        const float dc = clamp(rendered[e], 0.0, 1.0) - target[e];
        se = keep ? dc * dc : 0.0;
    }
    ssim = subgroupAdd(ssim);
    l1 = subgroupAdd(l1);
    se = subgroupAdd(se);
    if (subgroupElect()) {
        s_ssim[gl_SubgroupID] = ssim;
        s_l1[gl_SubgroupID] = l1;
        s_se[gl_SubgroupID] = se;
    }
    barrier();
    if (gl_LocalInvocationID.x == 0) {
        float ts = 0.0, tl = 0.0, te = 0.0;
        for (uint i = 0; i < gl_NumSubgroups; ++i) {
            ts += s_ssim[i];
            tl += s_l1[i];
            te += s_se[i];
        }
        partials[3 * group] = ts;
        partials[3 * group + 1] = tl;
        partials[3 * group + 2] = te;
    }
}
