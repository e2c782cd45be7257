// train/plane_common.glsl: the feature planes' table and bilinear reads (glsl/train/plane_*.comp;
// the host side is kernels::FeaturePlanes, the semantics reference::planes).
// A plane set is `levels` groups of P planes (P = 3: xy, xz, yz, a triplane; P = 6: also xt, yt,
// zt, a hexplane), each plane ru × rv texels of C channels, channels innermost:
//   planes[offset + (j * ru + i) * C + c].
// plane_table[8 * gp + k], gp = level * P + p: 0 the plane's first float, 1 ru, 2 rv, 3 the
// axis along u, 4 along v (0..2 x, y, z; 3 time), 5 its first cell (cells: the
// (ru - 1) × (rv - 1) squares between texels, the deterministic backward's sort keys), 6: 1 for
// a plane with a time axis. The including pass declares `plane_table[]` and `planes[]` first (only the table with
// PLANE_TABLE_ONLY defined).
// A sample's place in a plane (plane_locate) is its lower-left texel i0 + j0 * ru and the
// fractions (fx, fy) toward the next texel; PLANE_NOWHERE marks a non-finite coordinate.
#ifndef VKSPLAT_PLANE_COMMON_GLSL
#define VKSPLAT_PLANE_COMMON_GLSL

const uint PLANE_NOWHERE = 0xffffffffu;
const uint PLANE_TABLE_WIDTH = 8u;
// Channels per invocation of the row passes (plane_sample, plane_backward*, plane_gather): a
// row's places and the table are read once for the group.
const uint PLANE_GROUP = 4u;

uint plane_offset(uint gp) { return plane_table[PLANE_TABLE_WIDTH * gp]; }
uint plane_ru(uint gp) { return plane_table[PLANE_TABLE_WIDTH * gp + 1u]; }
uint plane_rv(uint gp) { return plane_table[PLANE_TABLE_WIDTH * gp + 2u]; }
uint plane_axis_u(uint gp) { return plane_table[PLANE_TABLE_WIDTH * gp + 3u]; }
uint plane_axis_v(uint gp) { return plane_table[PLANE_TABLE_WIDTH * gp + 4u]; }
uint plane_cell_offset(uint gp) { return plane_table[PLANE_TABLE_WIDTH * gp + 5u]; }
bool plane_has_time(uint gp) { return plane_table[PLANE_TABLE_WIDTH * gp + 6u] != 0u; }

#ifndef PLANE_TABLE_ONLY
// Channel c of plane gp bilinearly at lower-left texel t with fractions f.
float plane_bilinear(uint gp, uint t, vec2 f, uint channels, uint c) {
    const uint ru = plane_ru(gp);
    const uint base = plane_offset(gp) + t * channels + c;
    const uint up = ru * channels;
    const float v00 = planes[base], v10 = planes[base + channels];
    const float v01 = planes[base + up], v11 = planes[base + up + channels];
    return (1.0 - f.y) * ((1.0 - f.x) * v00 + f.x * v10) + f.y * ((1.0 - f.x) * v01 + f.x * v11);
}

// Channels c0 .. c0 + cn - 1 (cn ≤ PLANE_GROUP) of the same read; the other lanes are 0.
vec4 plane_bilinear4(uint gp, uint t, vec2 f, uint channels, uint c0, uint cn) {
    vec4 out4 = vec4(0.0);
    for (uint k = 0u; k < PLANE_GROUP; ++k) {
        if (k < cn) out4[k] = plane_bilinear(gp, t, f, channels, c0 + k);
    }
    return out4;
}
#endif

#endif
