#version 460
// backward_reduce: the fixed-order per-Gaussian reduction of the deterministic backward.
// Reads  sorted_gids[M] (isect_gaussian_ids stably sorted by Gaussian id) and sorted_isect[M]
//        (the intersection index each entry came from, ascending within a Gaussian),
//        isect_partials[M * KG] (blend_backward_cas or blend_2dgs_backward_cas with
//        DETERMINISTIC = 1; KG, a specialisation constant, is the record length: 12 or 20).
// Writes grad2d[g * KG + q] = sum of isect_partials[i * KG + q] over g's intersections i, in
//        ascending i; Gaussians without intersections are not written (zero grad2d first).
// One invocation per Gaussian: a binary search finds the start of its segment, then it sums
// the segment serially. Nothing depends on scheduling or atomics, so two runs give identical
// bits. (One invocation per sorted entry, the segment's first summing, left all but one lane
// of a subgroup idle while it walked: 4-8x slower on lavapipe at 66k-280k intersections.)
#include "lib/wide.glsl"
#include "lib/common.glsl"
#include "lib/records.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
#ifdef WIDE
WIDE_REF(readonly, SortedGids, uint)
#define sorted_gids WIDE_AT(SortedGids, 0)
#else
layout(std430, set = 0, binding = 0) readonly buffer SortedGids { uint sorted_gids[]; };
#endif
#ifdef WIDE
WIDE_REF(readonly, SortedIsect, uint)
#define sorted_isect WIDE_AT(SortedIsect, 1)
#else
layout(std430, set = 0, binding = 1) readonly buffer SortedIsect { uint sorted_isect[]; };
#endif
#ifdef WIDE
WIDE_REF(readonly, IsectPartials, float)
#define isect_partials WIDE_AT(IsectPartials, 2)
#else
layout(std430, set = 0, binding = 2) readonly buffer IsectPartials { float isect_partials[]; };
#endif
#ifdef WIDE
WIDE_REF(writeonly, Grad2d, float)
#define grad2d WIDE_AT(Grad2d, 3)
#else
layout(std430, set = 0, binding = 3) writeonly buffer Grad2d { float grad2d[]; };
#endif
layout(push_constant) uniform Push { uint num_isect; uint num_gaussians; } pc;

layout(constant_id = SPEC_RECORD_LEN) const uint KG = GAUSS_LEN; // or SURFEL_LEN

void main() {
    const uint gid = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (gid >= pc.num_gaussians) return;
    // First entry with sorted_gids[e] >= gid.
    uint lo = 0u, hi = pc.num_isect;
    while (lo < hi) {
        const uint mid = lo + (hi - lo) / 2u;
        if (sorted_gids[mid] < gid) lo = mid + 1u; else hi = mid;
    }
    if (lo >= pc.num_isect || sorted_gids[lo] != gid) return;
    float s[KG];
    for (uint q = 0; q < KG; ++q) s[q] = 0.0;
    for (uint e = lo; e < pc.num_isect && sorted_gids[e] == gid; ++e) {
        const uint i = sorted_isect[e];
        for (uint q = 0; q < KG; ++q) s[q] += isect_partials[i * KG + q];
    }
    for (uint q = 0; q < KG; ++q) grad2d[gid * KG + q] = s[q];
}
