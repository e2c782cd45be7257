#version 460
// backward_reduce: the fixed-order per-Gaussian reduction of the deterministic backward.
// Reads  sorted_gids[M] (isect_gaussian_ids stably sorted by Gaussian id) and sorted_isect[M]
//        (the intersection index each entry came from, ascending within a Gaussian),
//        isect_partials[M * KG] (blend_backward_cas or blend_2dgs_backward_cas with
//        DETERMINISTIC = 1; KG, a specialisation constant, is the record length: 12 or 20).
// Writes grad2d[g * KG + q] = sum of isect_partials[i * KG + q] over g's intersections i, in
//        ascending i; Gaussians without intersections are not written (zero grad2d first).
// One invocation per sorted entry; the one at the start of a Gaussian's segment sums the whole
// segment serially. Nothing depends on scheduling or atomics, so two runs give identical bits.
// (A segment is one Gaussian's tiles: short, so the serial sum costs little.)
#include "common.glsl"

layout(local_size_x_id = 0) in;
layout(std430, set = 0, binding = 0) readonly buffer SortedGids { uint sorted_gids[]; };
layout(std430, set = 0, binding = 1) readonly buffer SortedIsect { uint sorted_isect[]; };
layout(std430, set = 0, binding = 2) readonly buffer IsectPartials { float isect_partials[]; };
layout(std430, set = 0, binding = 3) writeonly buffer Grad2d { float grad2d[]; };
layout(push_constant) uniform Push { uint num_isect; } pc;

layout(constant_id = 1) const uint KG = 12;

void main() {
    const uint m = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (m >= pc.num_isect) return;
    const uint gid = sorted_gids[m];
    if (m > 0u && sorted_gids[m - 1u] == gid) return;
    float s[KG];
    for (uint q = 0; q < KG; ++q) s[q] = 0.0;
    for (uint e = m; e < pc.num_isect && sorted_gids[e] == gid; ++e) {
        const uint i = sorted_isect[e];
        for (uint q = 0; q < KG; ++q) s[q] += isect_partials[i * KG + q];
    }
    for (uint q = 0; q < KG; ++q) grad2d[gid * KG + q] = s[q];
}
