#version 460
// loss_ssim_back: the adjoint 11x11 window over the three SSIM derivative maps (the window is
// symmetric and zero-padded, so its adjoint is the same filter), then the gradient of the total
// loss (1 - lambda) L1 + lambda (1 - mean SSIM) with respect to every rendered element:
//   (1 - lambda) sign(x - y) / count - lambda / count * (F[g_mu] + 2 x F[g_xx] + y F[g_xy]).
// Reads  ssim_grads (from loss_ssim), rendered, target, mask (if has_mask: x, y are the masked
//        m x, m y, and excluded elements get a zero gradient). Writes grad_rendered.
// sign(0) = 0. Shaped as loss_ssim (one element column of a band of 8 rows per invocation, each
// input row's branch-free horizontal sums added into the vertical sums of the rows it reaches,
// two vec4 per map, loops unrolled) for the same reasons: each derivative value is read 18/8 times per
// output instead of 11 + 33 times with a three-plane intermediate.
#extension GL_EXT_control_flow_attributes : require
#include "lib/common.glsl"
#include "train/loss_common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer SsimGrads { float ssim_grads[]; };
layout(std430, set = 0, binding = 1) readonly buffer Rendered { float rendered[]; };
layout(std430, set = 0, binding = 2) readonly buffer Target { float target[]; };
layout(std430, set = 0, binding = 3) writeonly buffer GradRendered { float grad_rendered[]; };
layout(std430, set = 0, binding = 4) readonly buffer Mask { float mask[]; };
layout(push_constant) uniform Push { LossParams p; } pc;

void main() {
    const uint width = pc.p.width, height = pc.p.height;
    const uint row_stride = width * 3;
    const uint count = row_stride * height;
    const uint col = gl_WorkGroupID.x * gl_WorkGroupSize.x + gl_LocalInvocationID.x; // x * 3 + c
    const int y0 = int(gl_WorkGroupID.y * SSIM_BAND_ROWS);
    const int x = int(col / 3);
    if (col >= row_stride) return;

    // Vertical sums of output rows 0..3 (a) and 4..7 (b) of the three filtered maps.
    vec4 g0_a = vec4(0), g0_b = vec4(0), g1_a = vec4(0), g1_b = vec4(0), g2_a = vec4(0), g2_b = vec4(0);
    [[unroll]] for (int i = 0; i < SSIM_BAND_ROWS + 10; ++i) {
        const int yy = y0 + i - 5;
        if (yy < 0 || yy >= int(height)) continue;
        float h0 = 0.0, h1 = 0.0, h2 = 0.0;
        [[unroll]] for (int k = 0; k < 11; ++k) {
            const int xx = x + k - 5;
            const bool inside = xx >= 0 && xx < int(width);
            const uint j = uint(yy) * row_stride + uint(clamp(xx, 0, int(width) - 1)) * 3 + col % 3;
            const float w = SSIM_WINDOW[k];
            h0 += inside ? w * ssim_grads[j] : 0.0;
            h1 += inside ? w * ssim_grads[count + j] : 0.0;
            h2 += inside ? w * ssim_grads[2 * count + j] : 0.0;
        }
        const vec4 wa = ssim_band_weights(i, 0), wb = ssim_band_weights(i, 4);
        g0_a += wa * h0;
        g0_b += wb * h0;
        g1_a += wa * h1;
        g1_b += wb * h1;
        g2_a += wa * h2;
        g2_b += wb * h2;
    }

    for (int o = 0; o < SSIM_BAND_ROWS; ++o) {
        const int y = y0 + o;
        if (y >= int(height)) continue;
        const uint e = uint(y) * row_stride + col;
        if (pc.p.has_mask != 0u && mask[e / 3] == 0.0) {
            grad_rendered[e] = 0.0;
            continue;
        }
        const int q = o & 3;
        const bool lo = o < 4;
        const float xv = rendered[e];
        const float t = target[e];
        const float d_ssim = (lo ? g0_a[q] : g0_b[q]) + 2.0 * xv * (lo ? g1_a[q] : g1_b[q]) + t * (lo ? g2_a[q] : g2_b[q]);
        const float l1_sign = xv > t ? 1.0 : (xv < t ? -1.0 : 0.0);
        grad_rendered[e] = ((1.0 - pc.p.lambda) * l1_sign - pc.p.lambda * d_ssim) * pc.p.inv_count;
    }
}
