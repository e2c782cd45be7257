#version 460
// tile_ranges: where each tile's run starts and ends in the tile-sorted intersection list.
// Reads  isect_tile_keys[0..num_isect) (sorted by tile id).
// Writes tile_ranges[2 t], tile_ranges[2 t + 1] = [start, end) of tile t's run; the host fills
//        the buffer with 0 first, so a tile without Gaussians reads as the empty range [0, 0).
// One invocation per intersection: an entry writes a start where its key differs from the one
// before and an end where it differs from the one after. Keys past num_tiles are ignored.
#include "lib/wide.glsl"
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;

#ifdef WIDE
WIDE_REF(readonly, IsectTileKeys, uint)
#define isect_tile_keys WIDE_AT(IsectTileKeys, 0)
#else
layout(std430, set = 0, binding = 0) readonly buffer IsectTileKeys { uint isect_tile_keys[]; };
#endif
layout(std430, set = 0, binding = 1) writeonly buffer TileRanges { uint tile_ranges[]; };
layout(push_constant) uniform Push {
    uint num_isect;
    uint num_tiles;
} pc;

void main() {
    const uint i = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (i >= pc.num_isect) return;
    const uint tile = isect_tile_keys[i];
    if (tile >= pc.num_tiles) return;
    if (i == 0u || isect_tile_keys[i - 1] != tile) tile_ranges[2 * tile] = i;
    if (i + 1u == pc.num_isect || isect_tile_keys[i + 1] != tile) tile_ranges[2 * tile + 1] = i + 1u;
}
