#version 460
// plane_keys: the deterministic plane backward's sort input: per entry e = row * planes + gp
// (plane_locate's), the key of the cell its sample falls in (the plane's first cell +
// j0 * (ru - 1) + i0; pc.nowhere, past every cell, for a non-finite coordinate) and the value
// e. A stable radix sort by key then lists each cell's entries in row order.
// Reads  plane_table, entry_texels.
// Writes cell_keys[e], cell_entries[e] (overwritten). One invocation per entry.
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer PlaneTable { uint plane_table[]; };
layout(std430, set = 0, binding = 1) readonly buffer EntryTexels { uint entry_texels[]; };
layout(std430, set = 0, binding = 2) writeonly buffer CellKeys { uint cell_keys[]; };
layout(std430, set = 0, binding = 3) writeonly buffer CellEntries { uint cell_entries[]; };
layout(push_constant) uniform Push {
    uint entries;
    uint planes;
    uint nowhere;
} pc;

#define PLANE_TABLE_ONLY
#include "train/plane_common.glsl"

void main() {
    const uint e = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (e >= pc.entries) return;
    const uint gp = e % pc.planes;
    const uint t = entry_texels[e];
    uint key = pc.nowhere;
    if (t != PLANE_NOWHERE) {
        const uint ru = plane_ru(gp);
        key = plane_cell_offset(gp) + (t / ru) * (ru - 1u) + t % ru;
    }
    cell_keys[e] = key;
    cell_entries[e] = e;
}
