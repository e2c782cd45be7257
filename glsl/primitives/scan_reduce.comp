#version 460
// scan_reduce: first half of a reduce-then-scan prefix sum of u32.
// Reads  values[0..n) (optionally as 0/1 flags: transform_flags != 0 maps v != 0 to 1).
// Writes block_sums[g] = sum of tile g, a tile being WG * ITEMS consecutive values.
// Shape: each invocation sums ITEMS values read at a stride of WG (coalesced loads), then a
// subgroup add and one shared slot per subgroup. No cross-workgroup waiting of any kind, so it
// is correct without forward-progress guarantees (lavapipe), at any subgroup size.
#extension GL_KHR_shader_subgroup_basic : require
#extension GL_KHR_shader_subgroup_arithmetic : require
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(constant_id = SPEC_ITEMS) const uint ITEMS = 8;
layout(constant_id = SPEC_MAX_SUBGROUPS) const uint MAX_SUBGROUPS = 64;

layout(std430, set = 0, binding = 0) readonly buffer Values { uint values[]; };
layout(std430, set = 0, binding = 1) writeonly buffer BlockSums { uint block_sums[]; };
layout(push_constant) uniform Push {
    uint n;
    uint transform_flags;
} pc;

shared uint s_subgroup_sums[MAX_SUBGROUPS];

void main() {
    const uint wg = gl_WorkGroupSize.x;
    const uint group = flat_workgroup_id();
    const uint base = group * wg * ITEMS;
    uint sum = 0;
    for (uint k = 0; k < ITEMS; ++k) {
        uint i = base + k * wg + gl_LocalInvocationID.x;
        if (i < pc.n) {
            uint v = values[i];
            sum += pc.transform_flags != 0 ? uint(v != 0) : v;
        }
    }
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
