#version 460
// scan_reduce_serial: first half of the reduce-then-scan prefix sum, "serial run" shape for
// CPU devices (lavapipe), where every memory access is a per-lane operation.
// Reads  values[0..n) (as uvec4 through values4 where four are whole; 0/1 flags optional).
// Writes block_sums[g] = sum of tile g (WG * ITEMS consecutive values).
// Shape: each invocation sums its own ITEMS consecutive values with 16-byte loads, then one
// subgroup add and a shared slot per subgroup. GPUs default to scan_reduce.comp (coalesced).
#extension GL_KHR_shader_subgroup_basic : require
#extension GL_KHR_shader_subgroup_arithmetic : require
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(constant_id = SPEC_ITEMS) const uint ITEMS = 64; // a multiple of 4
layout(constant_id = SPEC_MAX_SUBGROUPS) const uint MAX_SUBGROUPS = 16;

layout(std430, set = 0, binding = 0) readonly buffer Values { uint values[]; };
layout(std430, set = 0, binding = 1) readonly buffer Values4 { uvec4 values4[]; };
layout(std430, set = 0, binding = 2) writeonly buffer BlockSums { uint block_sums[]; };
layout(push_constant) uniform Push {
    uint n;
    uint transform_flags;
} pc;

shared uint s_subgroup_sums[MAX_SUBGROUPS];

uint load1(uint i) {
    uint v = values[i];
    return pc.transform_flags != 0 ? uint(v != 0) : v;
}

void main() {
    const uint group = flat_workgroup_id();
    const uint start = (group * gl_WorkGroupSize.x + gl_LocalInvocationID.x) * ITEMS;
    const uint end = min(start + ITEMS, pc.n);
    uint sum = 0;
    uint i = start;
    for (; i + 4 <= end; i += 4) {
        uvec4 v = values4[i >> 2];
        if (pc.transform_flags != 0) v = uvec4(notEqual(v, uvec4(0)));
        sum += v.x + v.y + v.z + v.w;
    }
    for (; i < end; ++i) sum += load1(i);
    sum = subgroupAdd(sum);
    if (subgroupElect()) s_subgroup_sums[gl_SubgroupID] = sum;
    barrier();
    if (gl_SubgroupID == 0) {
        uint t = 0;
        for (uint j = gl_SubgroupInvocationID; j < gl_NumSubgroups; j += gl_SubgroupSize) t += s_subgroup_sums[j];
        t = subgroupAdd(t);
        if (subgroupElect()) block_sums[group] = t;
    }
}
