#version 460
// plane_gather: the deterministic plane backward (no atomics): each texel channel sums its
// gradient itself, over the entries of the up to four cells it is a corner of (cells in the
// order (i-1, j-1), (i, j-1), (i-1, j), (i, j); in a cell, the entries in row order of the
// stable sort), the same terms as train/plane_backward_body.glsl, so two runs on one device
// give the same bits.
// Reads  planes (the product's other factors), plane_table, entry_texels, entry_fracs
//        (plane_locate), cell_ranges (plane_cell_ranges), cell_entries (sorted with the keys),
//        grad_features [row * grad_stride + grad_offset + level * C + c].
// Writes grad_planes (overwritten). One invocation per texel and group of PLANE_GROUP channels
//        (pc.texels: all planes' texels); a cell's loop is as long as its entries (the
//        fallback's cost where many samples share a coarse cell).
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer Planes { float planes[]; };
layout(std430, set = 0, binding = 1) readonly buffer PlaneTable { uint plane_table[]; };
layout(std430, set = 0, binding = 2) readonly buffer EntryTexels { uint entry_texels[]; };
layout(std430, set = 0, binding = 3) readonly buffer EntryFracs { float entry_fracs[]; };
layout(std430, set = 0, binding = 4) readonly buffer CellRanges { uint cell_ranges[]; };
layout(std430, set = 0, binding = 5) readonly buffer CellEntries { uint cell_entries[]; };
layout(std430, set = 0, binding = 6) readonly buffer GradFeatures { float grad_features[]; };
layout(std430, set = 0, binding = 7) writeonly buffer GradPlanes { float grad_planes[]; };
layout(push_constant) uniform Push {
    uint texels;
    uint per_level;
    uint levels;
    uint channels;
    uint product;
    uint grad_stride;
    uint grad_offset;
} pc;

#include "train/plane_common.glsl"

void main() {
    const uint idx = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    const uint groups = (pc.channels + PLANE_GROUP - 1u) / PLANE_GROUP;
    // idx = texel (of all planes) * groups + group.
    if (idx >= pc.texels * groups) return;
    const uint planes_total = pc.levels * pc.per_level;
    const uint texel_all = idx / groups, c0 = (idx % groups) * PLANE_GROUP;
    const uint cn = min(PLANE_GROUP, pc.channels - c0);
    uint gp = 0u;
    while (gp + 1u < planes_total && plane_offset(gp + 1u) / pc.channels <= texel_all) ++gp;
    const uint level = gp / pc.per_level, p = gp % pc.per_level;
    const uint texel = texel_all - plane_offset(gp) / pc.channels;
    const uint ru = plane_ru(gp), rv = plane_rv(gp);
    const uint i = texel % ru, j = texel / ru;
    vec4 acc = vec4(0.0);
    for (uint dj = 0u; dj < 2u; ++dj) {
        for (uint di = 0u; di < 2u; ++di) {
            // The cell (i - 1 + di, j - 1 + dj); this texel is its corner (1 - di, 1 - dj).
            if ((di == 0u && i == 0u) || (dj == 0u && j == 0u)) continue;
            const uint ci = i + di - 1u, cj = j + dj - 1u;
            if (ci >= ru - 1u || cj >= rv - 1u) continue;
            const uint cell = plane_cell_offset(gp) + cj * (ru - 1u) + ci;
            const uint start = cell_ranges[2u * cell], end = cell_ranges[2u * cell + 1u];
            for (uint k = start; k < end; ++k) {
                const uint e = cell_entries[k];
                const uint row = e / planes_total;
                const uint grad_base = row * pc.grad_stride + pc.grad_offset + level * pc.channels + c0;
                vec4 g = vec4(0.0);
                for (uint c = 0u; c < PLANE_GROUP; ++c) {
                    if (c < cn) g[c] = grad_features[grad_base + c];
                }
                const float fx = entry_fracs[2u * e], fy = entry_fracs[2u * e + 1u];
                const float w = (di == 1u ? 1.0 - fx : fx) * (dj == 1u ? 1.0 - fy : fy);
                // A row with a plane of this level out of reach (non-finite coordinate) has a
                // NaN feature and adds nothing, as in the atomic backward.
                bool reached = true;
                const uint first = row * planes_total + level * pc.per_level;
                for (uint o = 0u; o < pc.per_level; ++o) {
                    const uint eo = first + o;
                    const uint to = entry_texels[eo];
                    if (to == PLANE_NOWHERE) {
                        reached = false;
                    } else if (o != p && pc.product != 0u) {
                        g *= plane_bilinear4(level * pc.per_level + o, to,
                                             vec2(entry_fracs[2u * eo], entry_fracs[2u * eo + 1u]), pc.channels, c0, cn);
                    }
                }
                if (reached) acc += w * g;
            }
        }
    }
    const uint out_base = plane_offset(gp) + texel * pc.channels + c0;
    for (uint c = 0u; c < PLANE_GROUP; ++c) {
        if (c < cn) grad_planes[out_base + c] = acc[c];
    }
}
