#version 460
// plane_locate: where each row's sample falls in each feature plane (see train/plane_common.glsl):
// the coordinate along an axis is (position - lo) / (hi - lo) for x, y, z and pc.time for t,
// clamped to [0, 1] and scaled to [0, r - 1] texels (corner-aligned, as grid_sample with
// align_corners); the lower-left texel is floor of that, at most r - 2, so the top edge is the
// last cell at fraction 1.
// Reads  positions [3n] (x, y, z per row), plane_table.
// Writes entry_texels[e], entry_fracs[2e, 2e + 1] for e = row * planes + gp (overwritten; a
//        non-finite coordinate writes PLANE_NOWHERE). One invocation per (row, plane): the
//        sample, its backward and the deterministic backward's keys read these instead of
//        working the coordinates out again, so every pass agrees on the cell.
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer Positions { float positions[]; };
layout(std430, set = 0, binding = 1) readonly buffer PlaneTable { uint plane_table[]; };
layout(std430, set = 0, binding = 2) writeonly buffer EntryTexels { uint entry_texels[]; };
layout(std430, set = 0, binding = 3) writeonly buffer EntryFracs { float entry_fracs[]; };
layout(push_constant) uniform Push {
    uint n;
    uint planes;
    float lo_x, lo_y, lo_z;
    float inv_x, inv_y, inv_z;
    float time;
} pc;

#define PLANE_TABLE_ONLY
#include "train/plane_common.glsl"

float axis_coordinate(uint row, uint axis) {
    if (axis == 3u) return pc.time;
    const float lo = axis == 0u ? pc.lo_x : axis == 1u ? pc.lo_y : pc.lo_z;
    const float inv = axis == 0u ? pc.inv_x : axis == 1u ? pc.inv_y : pc.inv_z;
    return (positions[3u * row + axis] - lo) * inv;
}

// The lower-left texel along one axis of r texels and the fraction past it.
void locate_axis(float x, uint r, out uint i0, out float f) {
    const float s = clamp(x, 0.0, 1.0) * float(r - 1u);
    i0 = min(uint(s), r - 2u);
    f = s - float(i0);
}

void main() {
    const uint e = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (e >= pc.n * pc.planes) return;
    const uint row = e / pc.planes, gp = e % pc.planes;
    const float x = axis_coordinate(row, plane_axis_u(gp));
    const float y = axis_coordinate(row, plane_axis_v(gp));
    if (!finite1(x) || !finite1(y)) {
        entry_texels[e] = PLANE_NOWHERE;
        entry_fracs[2u * e] = 0.0;
        entry_fracs[2u * e + 1u] = 0.0;
        return;
    }
    const uint ru = plane_ru(gp);
    uint i0, j0;
    float fx, fy;
    locate_axis(x, ru, i0, fx);
    locate_axis(y, plane_rv(gp), j0, fy);
    entry_texels[e] = j0 * ru + i0;
    entry_fracs[2u * e] = fx;
    entry_fracs[2u * e + 1u] = fy;
}
