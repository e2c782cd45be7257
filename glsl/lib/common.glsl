// lib/common.glsl: what every pass includes: the specialisation-constant ids and small helpers.
#ifndef VKSPLAT_COMMON_GLSL
#define VKSPLAT_COMMON_GLSL

#include "lib/spec_ids.glsl"

// Finite and NaN tests on the bit pattern: they survive any fast-math folding of isnan/isinf
// (which a driver may assume never true), so every pass tests this way.
bool finite1(float x) { return (floatBitsToUint(x) & 0x7f800000u) != 0x7f800000u; }
bool finite2(vec2 v) { return finite1(v.x) && finite1(v.y); }
bool finite3(vec3 v) { return finite1(v.x) && finite1(v.y) && finite1(v.z); }
bool finite4(vec4 v) { return finite3(v.xyz) && finite1(v.w); }
bool nan_bits(float x) { return (floatBitsToUint(x) & 0x7fffffffu) > 0x7f800000u; }

// Workgroup index for 1D work dispatched as a 2D grid: the host splits counts above the
// device's maxComputeWorkGroupCount[0] into rows (see kernels::groups_1d).
uint flat_workgroup_id() {
    return gl_WorkGroupID.x + gl_WorkGroupID.y * gl_NumWorkGroups.x;
}

#endif
