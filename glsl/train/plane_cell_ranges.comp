#version 460
// plane_cell_ranges: each cell's run [start, end) in the sorted cell keys (plane_keys, then the
// radix sort), as tile_ranges does for tiles. Cells without entries keep what the host filled
// (0, 0); the key pc.nowhere (non-finite coordinates) has no cell and is skipped.
// Reads  cell_keys[m] (sorted).
// Writes cell_ranges[2 * cell], [2 * cell + 1] at the first and past the last entry of each
//        run. One invocation per sorted entry.
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer CellKeys { uint cell_keys[]; };
layout(std430, set = 0, binding = 1) buffer CellRanges { uint cell_ranges[]; };
layout(push_constant) uniform Push {
    uint entries;
    uint nowhere;
} pc;

void main() {
    const uint i = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (i >= pc.entries) return;
    const uint key = cell_keys[i];
    if (key >= pc.nowhere) return;
    if (i == 0u || cell_keys[i - 1u] != key) cell_ranges[2u * key] = i;
    if (i + 1u == pc.entries || cell_keys[i + 1u] != key) cell_ranges[2u * key + 1u] = i + 1u;
}
