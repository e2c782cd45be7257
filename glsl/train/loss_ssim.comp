#version 460
// loss_ssim: the whole SSIM forward in one pass: the 11x11 window over the five SSIM
// statistics, the SSIM map, its partial derivatives and per-workgroup partial sums of SSIM,
// |rendered - target| and the clamped squared error.
// Reads  rendered, target (interleaved RGB), mask (per pixel, if has_mask: the statistics are
//        those of the masked images m x, m y; excluded elements add nothing to the sums and
//        get zero SSIM derivatives).
// Writes ssim_grads[s * count + e] for s in {d/d mu_x, d/d E[x²], d/d E[xy]} of element e's
//        SSIM value, and partials[3 * group + {0, 1, 2}] = (sum of SSIM, sum of |x - y|, sum of
//        (clamp(x, 0, 1) - y)^2) of the workgroup's elements, reduced later in a fixed order
//        (loss_reduce: no float atomics, the loss is bit-identical run to run).
// Shape: an invocation owns one element column (x, c) of a band of 8 rows. It walks the 18
// input rows the band's windows cover once, takes each row's horizontal 11-tap sums of the five
// statistics straight from the images (zero outside, as 3DGS pads), and adds them into the
// vertical sums of the 8 output rows, held as two vec4 per statistic; the row and tap loops are
// unrolled, so every weight is a constant (see ssim_band_weights). Each input value is read
// 18/8 times per output instead of the 11 + 55 reads (and a five-plane intermediate written
// and read back) of separate horizontal and vertical passes; loads are what lavapipe pays for
// (each is a gather). The taps are branch-free (an index clamped into the row, a select to 0
// outside) so lavapipe's SIMD lanes never diverge, and the mask is read only with a mask (a
// select would load it anyway). Adjacent invocations hold adjacent elements of a row, so a
// GPU's loads stay coalesced. The sums run in the taps' order, as the separable passes and the
// f64 reference do (zero weights add exact zeros; a non-finite input also reaches the band's
// rows outside its window through them, where it is NaN instead of 0 x finite).
#extension GL_KHR_shader_subgroup_basic : require
#extension GL_KHR_shader_subgroup_arithmetic : require
#extension GL_EXT_control_flow_attributes : require
#include "lib/common.glsl"
#include "train/loss_common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(constant_id = SPEC_MAX_SUBGROUPS) const uint MAX_SUBGROUPS = 64;
layout(std430, set = 0, binding = 0) readonly buffer Rendered { float rendered[]; };
layout(std430, set = 0, binding = 1) readonly buffer Target { float target[]; };
layout(std430, set = 0, binding = 2) writeonly buffer SsimGrads { float ssim_grads[]; };
layout(std430, set = 0, binding = 3) writeonly buffer Partials { float partials[]; };
layout(std430, set = 0, binding = 4) readonly buffer Mask { float mask[]; };
layout(push_constant) uniform Push { LossParams p; } pc;

shared float s_ssim[MAX_SUBGROUPS];
shared float s_l1[MAX_SUBGROUPS];
shared float s_se[MAX_SUBGROUPS];

void main() {
    const uint width = pc.p.width, height = pc.p.height;
    const uint row_stride = width * 3;
    const uint count = row_stride * height;
    const uint col = gl_WorkGroupID.x * gl_WorkGroupSize.x + gl_LocalInvocationID.x; // x * 3 + c
    const uint group = gl_WorkGroupID.y * gl_NumWorkGroups.x + gl_WorkGroupID.x;
    const int y0 = int(gl_WorkGroupID.y * SSIM_BAND_ROWS);
    const int x = int(col / 3);
    const bool in_image = col < row_stride;
    const bool masked = pc.p.has_mask != 0u;

    // Vertical sums of output rows 0..3 (a) and 4..7 (b) for statistics x, y, x², y², xy.
    vec4 sx_a = vec4(0), sx_b = vec4(0), sy_a = vec4(0), sy_b = vec4(0);
    vec4 sxx_a = vec4(0), sxx_b = vec4(0), syy_a = vec4(0), syy_b = vec4(0);
    vec4 sxy_a = vec4(0), sxy_b = vec4(0);
    [[unroll]] for (int i = 0; i < SSIM_BAND_ROWS + 10; ++i) {
        const int yy = y0 + i - 5;
        if (!in_image || yy < 0 || yy >= int(height)) continue; // uniform but for the last group
        float h0 = 0.0, h1 = 0.0, h2 = 0.0, h3 = 0.0, h4 = 0.0;
        [[unroll]] for (int k = 0; k < 11; ++k) {
            const int xx = x + k - 5;
            const bool inside = xx >= 0 && xx < int(width);
            const int xc = clamp(xx, 0, int(width) - 1);
            const uint j = uint(yy) * row_stride + uint(xc) * 3 + col % 3;
            float a = rendered[j], b = target[j];
            if (masked) { // uniform: no mask load without a mask
                const float m = mask[uint(yy) * width + uint(xc)];
                a *= m;
                b *= m;
            }
            const float w = SSIM_WINDOW[k];
            h0 += inside ? w * a : 0.0;
            h1 += inside ? w * b : 0.0;
            h2 += inside ? w * a * a : 0.0;
            h3 += inside ? w * b * b : 0.0;
            h4 += inside ? w * a * b : 0.0;
        }
        // Input row i is tap i - o of output row o.
        const vec4 wa = ssim_band_weights(i, 0), wb = ssim_band_weights(i, 4);
        sx_a += wa * h0;
        sx_b += wb * h0;
        sy_a += wa * h1;
        sy_b += wb * h1;
        sxx_a += wa * h2;
        sxx_b += wb * h2;
        syy_a += wa * h3;
        syy_b += wb * h3;
        sxy_a += wa * h4;
        sxy_b += wb * h4;
    }

    float ssim_sum = 0.0, l1_sum = 0.0, se_sum = 0.0;
    for (int o = 0; o < SSIM_BAND_ROWS; ++o) {
        const int y = y0 + o;
        if (!in_image || y >= int(height)) continue;
        const uint e = uint(y) * row_stride + col;
        const int q = o & 3;
        const bool lo = o < 4;
        const float m1 = lo ? sx_a[q] : sx_b[q];
        const float m2 = lo ? sy_a[q] : sy_b[q];
        const float s11 = (lo ? sxx_a[q] : sxx_b[q]) - m1 * m1;
        const float s22 = (lo ? syy_a[q] : syy_b[q]) - m2 * m2;
        const float s12 = (lo ? sxy_a[q] : sxy_b[q]) - m1 * m2;
        const float a = 2.0 * m1 * m2 + SSIM_C1;
        const float b = 2.0 * s12 + SSIM_C2;
        const float c = m1 * m1 + m2 * m2 + SSIM_C1;
        const float d = s11 + s22 + SSIM_C2;
        const float cd = c * d;
        const float ssim = a * b / cd;
        const bool keep = !masked || mask[e / 3] != 0.0;
        ssim_grads[e] = keep ? (2.0 * m2 * b - 2.0 * m2 * a) / cd - ssim * (2.0 * m1 / c - 2.0 * m1 / d) : 0.0;
        ssim_grads[count + e] = keep ? -ssim / d : 0.0;
        ssim_grads[2 * count + e] = keep ? 2.0 * a / cd : 0.0;
        const float dc = clamp(rendered[e], 0.0, 1.0) - target[e];
        ssim_sum += keep ? ssim : 0.0;
        l1_sum += keep ? abs(rendered[e] - target[e]) : 0.0;
        se_sum += keep ? dc * dc : 0.0;
    }

    ssim_sum = subgroupAdd(ssim_sum);
    l1_sum = subgroupAdd(l1_sum);
    se_sum = subgroupAdd(se_sum);
    if (subgroupElect()) {
        s_ssim[gl_SubgroupID] = ssim_sum;
        s_l1[gl_SubgroupID] = l1_sum;
        s_se[gl_SubgroupID] = se_sum;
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
