#version 460
// compact: stream compaction, the scatter after an exclusive scan of keep-flags.
// Reads  flags[0..n) (nonzero = keep), offsets[0..n) (exclusive scan of flags != 0).
// Writes kept_indices[offsets[i]] = i for every kept i, so kept indices stay in order.
// One invocation per element; no shared memory, no cross-invocation dependence.
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;

layout(std430, set = 0, binding = 0) readonly buffer Flags { uint flags[]; };
layout(std430, set = 0, binding = 1) readonly buffer Offsets { uint offsets[]; };
layout(std430, set = 0, binding = 2) writeonly buffer KeptIndices { uint kept_indices[]; };
layout(push_constant) uniform Push { uint n; } pc;

void main() {
    uint i = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (i < pc.n && flags[i] != 0) kept_indices[offsets[i]] = i;
}
