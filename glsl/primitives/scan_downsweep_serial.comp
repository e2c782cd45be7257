#version 460
// scan_downsweep_serial: second half of the reduce-then-scan prefix sum, "serial run" shape
// for CPU devices (lavapipe).
// Reads  values[0..n) (uvec4 view values4 where four are whole), block_offsets[g] (exclusive
//        scan of the level above; only when has_offsets != 0).
// Writes out_values[0..n) (uvec4 view out4 likewise): exclusive or inclusive prefix sums;
//        total[0] = sum of everything when write_total != 0 (single-tile top level).
// Shape: each invocation sums its ITEMS consecutive values, subgroupExclusiveAdd and one shared
// slot per subgroup combine the invocations, then each walks its run again writing prefixes
// with 16-byte stores. values and out_values may be the same buffer: every element is read
// before it is written, by the same invocation. GPUs default to scan_downsweep.comp.
#extension GL_KHR_shader_subgroup_basic : require
#extension GL_KHR_shader_subgroup_arithmetic : require
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(constant_id = SPEC_ITEMS) const uint ITEMS = 64; // a multiple of 4
layout(constant_id = SPEC_MAX_SUBGROUPS) const uint MAX_SUBGROUPS = 16;

layout(std430, set = 0, binding = 0) readonly buffer Values { uint values[]; };
layout(std430, set = 0, binding = 1) readonly buffer Values4 { uvec4 values4[]; };
layout(std430, set = 0, binding = 2) writeonly buffer OutValues { uint out_values[]; };
layout(std430, set = 0, binding = 3) writeonly buffer OutValues4 { uvec4 out_values4[]; };
layout(std430, set = 0, binding = 4) readonly buffer BlockOffsets { uint block_offsets[]; };
layout(std430, set = 0, binding = 5) writeonly buffer Total { uint total[]; };
layout(push_constant) uniform Push {
    uint n;
    uint inclusive;
    uint has_offsets;
    uint write_total;
    uint transform_flags;
} pc;

shared uint s_subgroup_offsets[MAX_SUBGROUPS];

uvec4 load4(uint i) {
    uvec4 v = values4[i >> 2];
    return pc.transform_flags != 0 ? uvec4(notEqual(v, uvec4(0))) : v;
}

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
        uvec4 v = load4(i);
        sum += v.x + v.y + v.z + v.w;
    }
    for (; i < end; ++i) sum += load1(i);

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
    const bool inclusive = pc.inclusive != 0;
    i = start;
    for (; i + 4 <= end; i += 4) {
        uvec4 v = load4(i);
        uvec4 e = uvec4(running, running + v.x, running + v.x + v.y, running + v.x + v.y + v.z);
        running += v.x + v.y + v.z + v.w;
        out_values4[i >> 2] = inclusive ? e + v : e;
    }
    for (; i < end; ++i) {
        uint v = load1(i);
        out_values[i] = inclusive ? running + v : running;
        running += v;
    }
}
