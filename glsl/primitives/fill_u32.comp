#version 460
// fill_u32: writes `value` to dst[0..n). Reads nothing; the smallest pass, used to
// poison buffers in tests and as the template for new passes.
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) writeonly buffer Dst { uint dst[]; };
layout(push_constant) uniform Push { uint n; uint value; } pc;
void main() {
    uint i = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (i < pc.n) dst[i] = pc.value;
}
