#version 460
// weighted_l1: a per-pixel weighted L1 term added to the photometric loss (a body part's box
// weighted up in avatar training: kernels::WeightedL1): L = mean over the 3P elements of
// w[pixel] · |rendered − target|, times lambda.
// Reads  rendered, target (interleaved RGB, P pixels), weights [P] (0: the pixel adds nothing).
// Writes grad_rendered[e] += lambda / (3P) · w · sign(rendered − target) where w ≠ 0 (added:
//        the photometric loss writes it first; untouched where w = 0), and per workgroup the
//        sum of w · |rendered − target| over its elements (partials), summed by invocation 0
//        in order: no atomics, no subgroup operations, the same bits run to run.
// One invocation per element.
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
const uint WG = gl_WorkGroupSize.x;
layout(std430, set = 0, binding = 0) readonly buffer Rendered { float rendered[]; };
layout(std430, set = 0, binding = 1) readonly buffer Target { float target[]; };
layout(std430, set = 0, binding = 2) readonly buffer Weights { float weights[]; };
layout(std430, set = 0, binding = 3) buffer GradRendered { float grad_rendered[]; };
layout(std430, set = 0, binding = 4) writeonly buffer Partials { float partials[]; };
layout(push_constant) uniform Push {
    uint elements; // 3P
    float coef;    // lambda / (3P)
} pc;

shared float s_sum[WG];

void main() {
    const uint group = flat_workgroup_id();
    const uint t = gl_LocalInvocationID.x;
    const uint e = group * WG + t;
    float sum = 0.0;
    if (e < pc.elements) {
        const float w = weights[e / 3u];
        if (w != 0.0) {
            const float d = rendered[e] - target[e];
            sum = w * abs(d);
            grad_rendered[e] += pc.coef * w * (d > 0.0 ? 1.0 : (d < 0.0 ? -1.0 : 0.0));
        }
    }
    s_sum[t] = sum;
    barrier();
    if (t == 0u) {
        float total = 0.0;
        for (uint j = 0u; j < WG; ++j) total += s_sum[j];
        partials[group] = total;
    }
}
