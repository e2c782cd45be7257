#version 460
// loss_reduce: sums the per-workgroup partials of loss_ssim (or loss_ssim_v) in a fixed order
// (one invocation walks them), so the loss is bit-identical run to run, with compensated
// (TwoSum) accumulation, so the reported means do not drift with the number of partials (the
// two SSIM shapes make 8x different counts; a plain f32 walk over 25k partials of a 1296x840
// image was 1.5e-4 off).
// Reads  partials[3 * g + {0, 1, 2}] for g < num_partials.
// Writes loss_out = (L1 mean, SSIM mean, total = (1 - lambda) L1 + lambda (1 - SSIM), MSE of
//        the render clamped to [0, 1]).
// Invocation 0 does it all (the partial count is width * height * 3 / workgroup size, small);
// the workgroup is one subgroup wide only because pipelines pin full subgroups.
#include "lib/common.glsl"
#include "train/loss_common.glsl"
#include "lib/compensated.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer Partials { float partials[]; };
layout(std430, set = 0, binding = 1) writeonly buffer LossOut { float loss_out[]; };
layout(push_constant) uniform Push {
    LossParams p;
    uint num_partials;
} pc;

void main() {
    if (gl_LocalInvocationID.x != 0) return;
    float ssim = 0.0, l1 = 0.0, se = 0.0;
    float ssim_err = 0.0, l1_err = 0.0, se_err = 0.0;
    for (uint g = 0; g < pc.num_partials; ++g) {
        float e;
        ssim = two_sum(ssim, partials[3 * g], e);
        ssim_err += e;
        l1 = two_sum(l1, partials[3 * g + 1], e);
        l1_err += e;
        se = two_sum(se, partials[3 * g + 2], e);
        se_err += e;
    }
    ssim += ssim_err;
    l1 += l1_err;
    se += se_err;
    ssim *= pc.p.inv_count;
    l1 *= pc.p.inv_count;
    loss_out[0] = l1;
    loss_out[1] = ssim;
    loss_out[2] = (1.0 - pc.p.lambda) * l1 + pc.p.lambda * (1.0 - ssim);
    loss_out[3] = se * pc.p.inv_count;
}
