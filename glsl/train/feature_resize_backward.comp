#version 460
// feature_resize_backward: the adjoint of feature_resize_loss's bilinear resize, as a gather:
// d loss / d src(c, y, x) = sum over the output rows i that sample row y and the output columns
// j that sample column x of w_y(i, y) w_x(j, x) grad_resized(c, i, j).
// Reads  grad_resized [K x out_h x out_w], taps (ranges and weights: feature_loss_common.glsl).
// Writes grad_src [K x in_h x in_w] (every element, zeros where no output samples it).
// One invocation per source element, summing its taps in a fixed order: deterministic
// without float atomics, and the identity resize (out = in) copies the gradient exactly. When
// upsampling by f, an element gathers about (2f)^2 taps; downsampling, at most 4 (rows and
// columns no output samples get 0).
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer GradResized { float grad_resized[]; };
layout(std430, set = 0, binding = 1) readonly buffer Taps { uint taps[]; };
layout(std430, set = 0, binding = 2) writeonly buffer GradSrc { float grad_src[]; };

#include "train/feature_loss_common.glsl"

layout(push_constant) uniform Push { FeatureLossParams p; } pc;

void main() {
    const uint in_plane = pc.p.in_h * pc.p.in_w;
    const uint e = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (e >= pc.p.channels * in_plane) return;
    const uint c = e / in_plane;
    const uint rem = e - c * in_plane;
    const uint y = rem / pc.p.in_w;
    const uint x = rem - y * pc.p.in_w;
    const uint oh = pc.p.out_h;
    const uint ow = pc.p.out_w;
    const uint xb = tap_x_base(oh);
    const uint ranges = xb + 4u * ow;
    const uint lo_y = taps[ranges + 2u * y];
    const uint hi_y = taps[ranges + 2u * y + 1u];
    const uint rx = ranges + 2u * pc.p.in_h + 2u * x;
    const uint lo_x = taps[rx];
    const uint hi_x = taps[rx + 1u];
    const uint plane = oh * ow;
    float acc = 0.0;
    for (uint i = lo_y; i < hi_y; ++i) {
        const float wy = tap_weight(0u, oh, i, y);
        float row = 0.0;
        for (uint j = lo_x; j < hi_x; ++j) {
            row += tap_weight(xb, ow, j, x) * grad_resized[c * plane + i * ow + j];
        }
        acc += wy * row;
    }
    grad_src[e] = acc;
}
