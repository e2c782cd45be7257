#version 460
// depth_loss_reduce: the depth-prior loss from depth_loss_stats's segments, in a fixed order
// (bit-identical run to run, any subgroup size), and the coefficients of its gradient.
// Reads  stats (segments 0 .. chunks−1: runs of pixels; then the patch grid's patches).
// Writes loss_out[0] = lambda · L, loss_out[1] = L, and coef[COEF_FLOATS]: whether the global
//        correlation is defined, r̄, p̄, 1/q, corr/srr' (reference pearson_into), the global
//        term's weight, each patch's weight (local weight / patches holding a valid pixel),
//        and 1 / pixels (aligned).
// The runs merge by Chan et al.'s pairwise update of count, means and centred sums (stable in
// f32, unlike sums of raw squares). One invocation walks them all: there are pixels / 512
// runs and pixels / 25 patches at most, few for one invocation.
#include "lib/common.glsl"
#include "train/depth_loss_common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer Stats { float stats[]; };
layout(std430, set = 0, binding = 1) writeonly buffer LossOut { float loss_out[]; };
layout(std430, set = 0, binding = 2) writeonly buffer Coef { float coef[]; };
layout(push_constant) uniform Push { DepthLossParams p; } pc;

void main() {
    if (gl_LocalInvocationID.x != 0u || flat_workgroup_id() != 0u) return;
    float n = 0.0, mr = 0.0, mp = 0.0, srr = 0.0, spp = 0.0, srp = 0.0, err = 0.0;
    for (uint s = 0u; s < pc.p.chunks; ++s) {
        const uint o = SEGMENT_FLOATS * s;
        err += stats[o + 6u];
        const float nb = stats[o];
        if (!(nb > 0.0)) continue;
        const float total = n + nb;
        const float dr = stats[o + 1u] - mr, dp = stats[o + 2u] - mp;
        const float f = n * nb / total;
        srr += stats[o + 3u] + dr * dr * f;
        spp += stats[o + 4u] + dp * dp * f;
        srp += stats[o + 5u] + dr * dp * f;
        mr += dr * nb / total;
        mp += dp * nb / total;
        n = total;
    }
    const float pixels = float(pc.p.width * pc.p.height);
    float loss = 0.0;
    float defined_ = 0.0, inv_q = 0.0, corr_over_srr = 0.0, per_patch = 0.0;
    if (pc.p.loss == DEPTH_LOSS_ALIGNED) {
        loss = err / max(pixels, 1.0);
    } else {
        if (n >= 2.0 && !prior_constant(spp, n, mp)) {
            const float srr_eps = srr + n * PEARSON_EPS;
            const float q = sqrt(srr_eps * spp);
            const float corr = srp / q;
            inv_q = 1.0 / q;
            corr_over_srr = corr / srr_eps;
            defined_ = 1.0;
            loss = pc.p.global_weight * (1.0 - corr);
        }
        if (pc.p.loss == DEPTH_LOSS_PATCH_PEARSON) {
            const uint patches = pc.p.nx * pc.p.ny;
            uint listed = 0u;
            for (uint q = 0u; q < patches; ++q) listed += stats[SEGMENT_FLOATS * (pc.p.chunks + q)] > 0.0 ? 1u : 0u;
            if (listed != 0u) {
                per_patch = pc.p.local_weight / float(listed);
                float sum = 0.0;
                for (uint q = 0u; q < patches; ++q) {
                    const uint o = SEGMENT_FLOATS * (pc.p.chunks + q);
                    if (stats[o + 9u] > 0.5) sum += 1.0 - stats[o + 5u] * stats[o + 7u];
                }
                loss += per_patch * sum;
            }
        }
    }
    loss_out[0] = pc.p.lambda * loss;
    loss_out[1] = loss;
    coef[0] = defined_;
    coef[1] = mr;
    coef[2] = mp;
    coef[3] = inv_q;
    coef[4] = corr_over_srr;
    coef[5] = pc.p.global_weight;
    coef[6] = per_patch;
    coef[7] = 1.0 / max(pixels, 1.0);
}
