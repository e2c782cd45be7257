#version 460
// emit_intersections: the (tile, Gaussian) pairs of the frame, in depth order.
// Reads  params (tiles_x), depth_ids[n] (Gaussian ids sorted by depth, ties by index; culled
//        ones last), tiles_touched[N], isect_offsets[n] (exclusive scan of tiles_touched in
//        depth order), tile_rects[N].
// Writes for the Gaussian at depth position j: its tile ids (row-major over its rectangle) to
//        isect_tile_keys[isect_offsets[j] ..] and its id to isect_gaussian_ids[same], so the
//        whole list is in depth order and a *stable* sort by tile id keeps that order inside
//        every tile (DESIGN: sort N depth keys once, then M intersections on ~12 tile bits).
// Push: n, num_isect (the list length: the count, or in capacity mode the capacity; writes
//        past it are dropped).
// One invocation per Gaussian; a large Gaussian writes many entries serially, which is fine
// for the forward pass (the writes are consecutive).
#include "lib/wide.glsl"
#include "lib/common.glsl"
#include "lib/frame_params.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;

layout(std430, set = 0, binding = 0) readonly buffer Params { FrameParams params; };
layout(std430, set = 0, binding = 1) readonly buffer DepthIds { uint depth_ids[]; };
layout(std430, set = 0, binding = 2) readonly buffer TilesTouched { uint tiles_touched[]; };
layout(std430, set = 0, binding = 3) readonly buffer IsectOffsets { uint isect_offsets[]; };
#ifdef WIDE
WIDE_REF(readonly, TileRects, uvec4)
#define tile_rects WIDE_AT(TileRects, 4)
#else
layout(std430, set = 0, binding = 4) readonly buffer TileRects { uvec4 tile_rects[]; };
#endif
#ifdef WIDE
WIDE_REF(writeonly, IsectTileKeys, uint)
#define isect_tile_keys WIDE_AT(IsectTileKeys, 5)
#else
layout(std430, set = 0, binding = 5) writeonly buffer IsectTileKeys { uint isect_tile_keys[]; };
#endif
#ifdef WIDE
WIDE_REF(writeonly, IsectGaussianIds, uint)
#define isect_gaussian_ids WIDE_AT(IsectGaussianIds, 6)
#else
layout(std430, set = 0, binding = 6) writeonly buffer IsectGaussianIds { uint isect_gaussian_ids[]; };
#endif
layout(push_constant) uniform Push {
    uint n;
    uint num_isect;
} pc;

void main() {
    const uint j = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (j >= pc.n) return;
    const uint g = depth_ids[j];
    if (g >= pc.n) return;
    if (tiles_touched[g] == 0u) return;
    uint at = isect_offsets[j];
    const uvec4 rect = tile_rects[g];
    const uint tiles_x = params.image.z;
    // Entries past num_isect (an overflowed capacity, or a count that wrapped) are dropped, and
    // the loops end there: an overflowed frame is rendered again, so its work is wasted.
    for (uint ty = rect.y; ty < rect.w && at < pc.num_isect; ++ty) {
        for (uint tx = rect.x; tx < rect.z && at < pc.num_isect; ++tx) {
            isect_tile_keys[at] = ty * tiles_x + tx;
            isect_gaussian_ids[at] = g;
            ++at;
        }
    }
}
