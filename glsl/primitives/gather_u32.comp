#version 460
// gather_u32: out_values[i] = values[indices[i]] for i < n.
// Brings a per-element array into a permutation's order (e.g. the second key of a two-pass
// 64-bit sort, or per-Gaussian data into depth order). One invocation per element.
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;

layout(std430, set = 0, binding = 0) readonly buffer Values { uint values[]; };
layout(std430, set = 0, binding = 1) readonly buffer Indices { uint indices[]; };
layout(std430, set = 0, binding = 2) writeonly buffer OutValues { uint out_values[]; };
layout(push_constant) uniform Push { uint n; uint values_len; } pc;

void main() {
    uint i = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (i < pc.n) {
        uint j = indices[i];
        // An out-of-range index reads as 0xFFFFFFFF instead of reading past the buffer.
        out_values[i] = j < pc.values_len ? values[j] : 0xFFFFFFFFu;
    }
}
