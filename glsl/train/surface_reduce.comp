#version 460
// surface_reduce: sums the per-workgroup partials of surface_loss in a fixed order
// (compensated summation, one invocation), so the loss is bit-identical run to run.
// Reads  partials[2 * g + {0, 1}] for g < num_partials.
// Writes loss_out = (mean normal error, mean distortion, total = lambda_normal L_normal +
//        lambda_dist L_dist); a term whose flag is off reads 0.
// The workgroup is one subgroup wide only because pipelines pin full subgroups; the partial
// count (pixels / workgroup size) is small enough for one invocation.
#include "lib/common.glsl"
#include "train/surface_common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer Partials { float partials[]; };
layout(std430, set = 0, binding = 1) writeonly buffer LossOut { float loss_out[]; };
layout(push_constant) uniform Push {
    SurfaceParams p;
    uint num_partials;
} pc;

void main() {
    if (gl_LocalInvocationID.x != 0) return;
    // Kahan sums; `precise` keeps the compiler from contracting or reassociating them.
    precise float err = 0.0, err_c = 0.0;
    precise float dist = 0.0, dist_c = 0.0;
    for (uint g = 0; g < pc.num_partials; ++g) {
        precise float y = partials[2 * g] - err_c;
        precise float t = err + y;
        err_c = (t - err) - y;
        err = t;
        y = partials[2 * g + 1] - dist_c;
        t = dist + y;
        dist_c = (t - dist) - y;
        dist = t;
    }
    const float l_normal = (pc.p.flags & SURFACE_NORMAL) != 0u ? err * pc.p.inv_count : 0.0;
    const float l_dist = (pc.p.flags & SURFACE_DISTORTION) != 0u ? dist * pc.p.inv_count : 0.0;
    loss_out[0] = l_normal;
    loss_out[1] = l_dist;
    loss_out[2] = pc.p.lambda_normal * l_normal + pc.p.lambda_dist * l_dist;
}
