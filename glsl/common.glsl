// common.glsl: helpers shared by every pass.
#ifndef VKSPLAT_COMMON_GLSL
#define VKSPLAT_COMMON_GLSL

// Workgroup index for 1D work dispatched as a 2D grid: the host splits counts above the
// device's maxComputeWorkGroupCount[0] into rows (see kernels::groups_1d).
uint flat_workgroup_id() {
    return gl_WorkGroupID.x + gl_WorkGroupID.y * gl_NumWorkGroups.x;
}

#endif
