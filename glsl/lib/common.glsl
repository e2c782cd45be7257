// lib/common.glsl: what every pass includes: the specialisation-constant ids and small helpers.
#ifndef VKSPLAT_COMMON_GLSL
#define VKSPLAT_COMMON_GLSL

#include "lib/spec_ids.glsl"

// Workgroup index for 1D work dispatched as a 2D grid: the host splits counts above the
// device's maxComputeWorkGroupCount[0] into rows (see kernels::groups_1d).
uint flat_workgroup_id() {
    return gl_WorkGroupID.x + gl_WorkGroupID.y * gl_NumWorkGroups.x;
}

#endif
