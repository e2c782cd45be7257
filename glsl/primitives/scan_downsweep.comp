#version 460
// scan_downsweep: second half of the reduce-then-scan prefix sum of u32.
// Reads  values[0..n) (optionally as 0/1 flags), block_offsets[g] (the exclusive scan of the
//        level above; only when has_offsets != 0).
// Writes out_values[0..n): exclusive (or inclusive) prefix sums plus the tile's offset;
//        total[0] = sum of everything, when write_total != 0 (top level: a single tile).
// Shape: the tile (WG * ITEMS values) is staged in shared memory with coalesced loads; each
// invocation then scans ITEMS consecutive values serially, subgroupExclusiveAdd combines the
// invocations, and subgroup 0 scans the per-subgroup totals in chunks of gl_SubgroupSize (so
// any subgroup size from 4 to 64 works). values and out_values may be the same buffer: a tile
// reads all its values before it writes any.
#extension GL_KHR_shader_subgroup_basic : require
#extension GL_KHR_shader_subgroup_arithmetic : require
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(constant_id = SPEC_ITEMS) const uint ITEMS = 8;
layout(constant_id = SPEC_MAX_SUBGROUPS) const uint MAX_SUBGROUPS = 64;

layout(std430, set = 0, binding = 0) readonly buffer Values { uint values[]; };
layout(std430, set = 0, binding = 1) writeonly buffer OutValues { uint out_values[]; };
layout(std430, set = 0, binding = 2) readonly buffer BlockOffsets { uint block_offsets[]; };
layout(std430, set = 0, binding = 3) writeonly buffer Total { uint total[]; };
layout(push_constant) uniform Push {
    uint n;
    uint inclusive;
    uint has_offsets;
    uint write_total;
    uint transform_flags;
} pc;

shared uint s_tile[gl_WorkGroupSize.x * ITEMS];
shared uint s_subgroup_offsets[MAX_SUBGROUPS];

void main() {
    const uint wg = gl_WorkGroupSize.x;
    const uint lid = gl_LocalInvocationID.x;
    const uint group = flat_workgroup_id();
    const uint base = group * wg * ITEMS;
    for (uint k = 0; k < ITEMS; ++k) {
        uint i = k * wg + lid;
        uint v = base + i < pc.n ? values[base + i] : 0;
        s_tile[i] = pc.transform_flags != 0 ? uint(v != 0) : v;
    }
    barrier();

    uint sum = 0;
    for (uint k = 0; k < ITEMS; ++k) sum += s_tile[lid * ITEMS + k];
    uint before_me = subgroupExclusiveAdd(sum);
    uint subgroup_total = subgroupAdd(sum);
    if (subgroupElect()) s_subgroup_offsets[gl_SubgroupID] = subgroup_total;
    barrier();
    if (gl_SubgroupID == 0) {
        uint carry = 0;
        for (uint j0 = 0; j0 < gl_NumSubgroups; j0 += gl_SubgroupSize) {
            uint j = j0 + gl_SubgroupInvocationID;
            uint v = j < gl_NumSubgroups ? s_subgroup_offsets[j] : 0;
            uint e = subgroupExclusiveAdd(v);
            if (j < gl_NumSubgroups) s_subgroup_offsets[j] = carry + e;
            carry += subgroupAdd(v);
        }
        if (pc.write_total != 0 && subgroupElect()) total[0] = carry;
    }
    barrier();

    uint running = (pc.has_offsets != 0 ? block_offsets[group] : 0) + s_subgroup_offsets[gl_SubgroupID] + before_me;
    for (uint k = 0; k < ITEMS; ++k) {
        uint idx = lid * ITEMS + k;
        uint v = s_tile[idx];
        if (pc.inclusive != 0) {
            running += v;
            s_tile[idx] = running;
        } else {
            s_tile[idx] = running;
            running += v;
        }
    }
    barrier();
    for (uint k = 0; k < ITEMS; ++k) {
        uint i = k * wg + lid;
        if (base + i < pc.n) out_values[base + i] = s_tile[i];
    }
}
