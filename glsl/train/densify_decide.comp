#version 460
// densify_decide: 3DGS adaptive density control, the per-Gaussian decision.
// Reads  log_scales[3N], opacity_logits[N], grad_accum[N] (f32) and grad_count[N] (u32): sum
//        and count of the view-space mean gradient norms since the last densification (the
//        backward's grad2d_accum / visible_count), max_radii[N].
// Writes keep_flags[N] (survives unchanged), clone_flags[N] (kept and duplicated),
//        split_flags[N] (replaced by two smaller samples), each 0/1, for stream compaction.
// Rules (Inria's densify_and_prune): g = accum / count; g >= grad_threshold densifies: clone
// when the largest scale <= dense_scale_limit, split otherwise; prune when opacity <
// prune_opacity, or max screen radius > prune_screen_radius (if > 0), or largest scale >
// prune_world_scale (if > 0). A pruned Gaussian is neither kept, cloned nor split.
// axes: 3 for 3D Gaussians, 2 for 2DGS surfels (the largest scale over the two tangent axes;
// the ignored third log-scale is not read).
#include "lib/wide.glsl"
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
#ifdef WIDE
WIDE_REF(readonly, LogScales, float)
#define log_scales WIDE_AT(LogScales, 0)
#else
layout(std430, set = 0, binding = 0) readonly buffer LogScales { float log_scales[]; };
#endif
layout(std430, set = 0, binding = 1) readonly buffer OpacityLogits { float opacity_logits[]; };
layout(std430, set = 0, binding = 2) readonly buffer GradAccum { float grad_accum[]; };
layout(std430, set = 0, binding = 3) readonly buffer GradCount { uint grad_count[]; };
layout(std430, set = 0, binding = 4) readonly buffer MaxRadii { float max_radii[]; };
layout(std430, set = 0, binding = 5) writeonly buffer KeepFlags { uint keep_flags[]; };
layout(std430, set = 0, binding = 6) writeonly buffer CloneFlags { uint clone_flags[]; };
layout(std430, set = 0, binding = 7) writeonly buffer SplitFlags { uint split_flags[]; };
layout(push_constant) uniform Push {
    uint n;
    float grad_threshold;
    float dense_scale_limit;
    float prune_opacity;
    float prune_screen_radius;
    float prune_world_scale;
    uint axes;
} pc;

void main() {
    uint i = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (i >= pc.n) return;
    uint count = grad_count[i];
    float g = count > 0u ? grad_accum[i] / float(count) : 0.0;
    float biggest_log = max(log_scales[3 * i], log_scales[3 * i + 1]);
    if (pc.axes == 3u) biggest_log = max(biggest_log, log_scales[3 * i + 2]);
    float biggest = exp(biggest_log);
    float opacity = 1.0 / (1.0 + exp(-opacity_logits[i]));
    bool densify = g >= pc.grad_threshold;
    bool prune = !(opacity >= pc.prune_opacity) // also prunes NaN opacity
        || (pc.prune_screen_radius > 0.0 && max_radii[i] > pc.prune_screen_radius)
        || (pc.prune_world_scale > 0.0 && biggest > pc.prune_world_scale)
        || nan_bits(biggest);
    bool split = densify && biggest > pc.dense_scale_limit;
    bool clone = densify && !split;
    keep_flags[i] = uint(!prune && !split);
    clone_flags[i] = uint(!prune && clone);
    split_flags[i] = uint(!prune && split);
}
