#version 460
// feature_resize_loss: resizes the [K x in_h x in_w] feature image to the target's
// out_h x out_w (bilinear, align_corners=True: taps from feature_loss_common.glsl) and
// evaluates the per-pixel feature loss against the [K x out_h x out_w] target.
// Reads  src (the rendered, or decoded, features), target, taps.
// Writes grad_resized[c * out_h * out_w + q] = d loss / d resized(c, q) (lambda and the mean
//        included), and partials[group] = the workgroup's sum of per-pixel raw terms
//        (L1: sum over channels of |r - t|; cosine: 1 - cos), which feature_loss_reduce sums in
//        a fixed order (deterministic: no float atomics).
// One invocation per target pixel, looping over the channels, because the cosine loss needs
// the whole channel vector of a pixel (the resized value is recomputed in the second loop
// rather than kept in an array of unbounded size). The workgroup sum is subgroup adds, then
// the subgroups' sums in order from shared memory (any subgroup size).
// NaN: a NaN in src or target makes the pixel's term, hence the loss, NaN (nothing guards it).
#extension GL_KHR_shader_subgroup_basic : require
#extension GL_KHR_shader_subgroup_arithmetic : require
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(constant_id = SPEC_MAX_SUBGROUPS) const uint MAX_SUBGROUPS = 64;
layout(std430, set = 0, binding = 0) readonly buffer Src { float src[]; };
layout(std430, set = 0, binding = 1) readonly buffer Target { float target[]; };
layout(std430, set = 0, binding = 2) readonly buffer Taps { uint taps[]; };
layout(std430, set = 0, binding = 3) writeonly buffer GradResized { float grad_resized[]; };
layout(std430, set = 0, binding = 4) writeonly buffer Partials { float partials[]; };

#include "train/feature_loss_common.glsl"

layout(push_constant) uniform Push { FeatureLossParams p; } pc;

shared float s_sum[MAX_SUBGROUPS];

void main() {
    const uint plane = pc.p.out_h * pc.p.out_w;
    const uint in_plane = pc.p.in_h * pc.p.in_w;
    const uint group = flat_workgroup_id();
    const uint q = group * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    float term = 0.0;
    if (q < plane) {
        const uint i = q / pc.p.out_w;
        const uint j = q - i * pc.p.out_w;
        const uint xb = tap_x_base(pc.p.out_h);
        const uint ow = pc.p.out_w;
        const uint row0 = tap_y_i0(i) * pc.p.in_w;
        const uint row1 = tap_y_i1(i, pc.p.out_h) * pc.p.in_w;
        const float wy0 = tap_y_w0(i, pc.p.out_h);
        const float wy1 = tap_y_w1(i, pc.p.out_h);
        const uint x0 = taps[xb + j];
        const uint x1 = taps[xb + ow + j];
        const float wx0 = uintBitsToFloat(taps[xb + 2u * ow + j]);
        const float wx1 = uintBitsToFloat(taps[xb + 3u * ow + j]);
        if (pc.p.kind == FEATURE_LOSS_L1) {
            const float scale = pc.p.lambda * pc.p.inv_count;
            for (uint c = 0; c < pc.p.channels; ++c) {
                const uint b = c * in_plane;
                const float r = wy0 * (wx0 * src[b + row0 + x0] + wx1 * src[b + row0 + x1])
                    + wy1 * (wx0 * src[b + row1 + x0] + wx1 * src[b + row1 + x1]);
                const float d = r - target[c * plane + q];
                term += abs(d);
                grad_resized[c * plane + q] = d > 0.0 ? scale : (d < 0.0 ? -scale : 0.0);
            }
        } else {
            float dot_rt = 0.0, rr = 0.0, tt = 0.0;
            for (uint c = 0; c < pc.p.channels; ++c) {
                const uint b = c * in_plane;
                const float r = wy0 * (wx0 * src[b + row0 + x0] + wx1 * src[b + row0 + x1])
                    + wy1 * (wx0 * src[b + row1 + x0] + wx1 * src[b + row1 + x1]);
                const float t = target[c * plane + q];
                dot_rt += r * t;
                rr += r * r;
                tt += t * t;
            }
            const float nr = sqrt(rr);
            const float a = max(nr, pc.p.eps);
            const float bn = max(sqrt(tt), pc.p.eps);
            const float ab = a * bn;
            const float cosv = dot_rt / ab;
            term = 1.0 - cosv;
            // d(1 - cos)/dr = -(t / (a b) - cos r / (a |r|)), the second term only where |r| >= eps.
            const float rterm = nr >= pc.p.eps ? cosv / (a * nr) : 0.0;
            const float scale = -pc.p.lambda * pc.p.inv_count;
            for (uint c = 0; c < pc.p.channels; ++c) {
                const uint b = c * in_plane;
                const float r = wy0 * (wx0 * src[b + row0 + x0] + wx1 * src[b + row0 + x1])
                    + wy1 * (wx0 * src[b + row1 + x0] + wx1 * src[b + row1 + x1]);
                const float t = target[c * plane + q];
                grad_resized[c * plane + q] = scale * (t / ab - rterm * r);
            }
        }
    }
    term = subgroupAdd(term);
    if (subgroupElect()) s_sum[gl_SubgroupID] = term;
    barrier();
    // A grid rounded up past the work (kernels::groups_1d) has groups that write nothing.
    if (gl_LocalInvocationID.x == 0 && group * gl_WorkGroupSize.x < plane) {
        float total = 0.0;
        for (uint s = 0; s < gl_NumSubgroups; ++s) total += s_sum[s];
        partials[group] = total;
    }
}
