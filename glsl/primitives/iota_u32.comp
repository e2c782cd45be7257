#version 460
// iota_u32: dst[i] = i for i < n. Reads nothing. The values the deterministic backward's sort
// of intersections by Gaussian id carries (intersection indices).
#include "lib/wide.glsl"
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
#ifdef WIDE
WIDE_REF(writeonly, Dst, uint)
#define dst WIDE_AT(Dst, 0)
#else
layout(std430, set = 0, binding = 0) writeonly buffer Dst { uint dst[]; };
#endif
layout(push_constant) uniform Push { uint n; } pc;
void main() {
    const uint i = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (i < pc.n) dst[i] = i;
}
