#version 460
// loss_ssim_back_v: vertical half of the adjoint window, then the gradient of the total loss
// (1 - lambda) L1 + lambda (1 - mean SSIM) with respect to every rendered element:
//   (1 - lambda) sign(x - y) / count - lambda / count * (F[g_mu] + 2 x F[g_xx] + y F[g_xy]).
// Reads  h_grads (from loss_ssim_back_h), rendered, target, mask (if has_mask: x, y are the
//        masked m x, m y, and excluded elements get a zero gradient). Writes grad_rendered.
// sign(0) = 0. One invocation per element.
#include "lib/common.glsl"
#include "train/loss_common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer HGrads { float h_grads[]; };
layout(std430, set = 0, binding = 1) readonly buffer Rendered { float rendered[]; };
layout(std430, set = 0, binding = 2) readonly buffer Target { float target[]; };
layout(std430, set = 0, binding = 3) writeonly buffer GradRendered { float grad_rendered[]; };
layout(std430, set = 0, binding = 4) readonly buffer Mask { float mask[]; };
layout(push_constant) uniform Push { LossParams p; } pc;

void main() {
    const uint count = pc.p.width * pc.p.height * 3;
    const uint e = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (e >= count) return;
    if (pc.p.has_mask != 0u && mask[e / 3] == 0.0) {
        grad_rendered[e] = 0.0;
        return;
    }
    const uint row_stride = pc.p.width * 3;
    const int y = int(e / row_stride);
    float s[3] = float[3](0, 0, 0);
    for (int k = 0; k < 11; ++k) {
        int yy = y + k - 5;
        if (yy < 0 || yy >= int(pc.p.height)) continue;
        uint j = e + uint(yy - y) * row_stride;
        float w = SSIM_WINDOW[k];
        for (uint i = 0; i < 3; ++i) s[i] += w * h_grads[i * count + j];
    }
    float x = rendered[e];
    float t = target[e];
    float d_ssim = s[0] + 2.0 * x * s[1] + t * s[2];
    float l1_sign = x > t ? 1.0 : (x < t ? -1.0 : 0.0);
    grad_rendered[e] = ((1.0 - pc.p.lambda) * l1_sign - pc.p.lambda * d_ssim) * pc.p.inv_count;
}
