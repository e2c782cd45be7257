#version 460
// isect_wrap_check: whether the frame's intersection count passed 2^32, which the u32 scan
// cannot hold (it wraps). Runs after the exclusive scan of tiles_touched in depth order, only
// for frames where n x tiles could reach 2^32 (the host checks first).
// Reads  tiles_touched_sorted[n] (tiles per Gaussian, depth order), isect_offsets[n] (their
//        exclusive scan, mod 2^32).
// Writes count = 0xFFFFFFFF when some Gaussian's run ends past 2^32: the true offsets grow
//        monotonically, so the first run that crosses 2^32 is the one whose u32 end wraps,
//        and any total >= 2^32 has one. The host reads that value as "too many" (an error).
// One invocation per Gaussian; the writes race, all with the same value.
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer TilesTouchedSorted { uint tiles_touched_sorted[]; };
layout(std430, set = 0, binding = 1) readonly buffer IsectOffsets { uint isect_offsets[]; };
layout(std430, set = 0, binding = 2) writeonly buffer Count { uint count; };
layout(push_constant) uniform Push { uint n; } pc;

void main() {
    const uint j = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (j >= pc.n) return;
    const uint at = isect_offsets[j];
    if (at + tiles_touched_sorted[j] < at) count = 0xFFFFFFFFu;
}
