// alpha_bound.glsl: a conservative pixel box around a 3DGS Gaussian outside which the blends'
// f32 test alpha = min(0.99, opacity exp(power)) < 1/255 always skips it, so the blend
// and the blend backward may leave those pixels out (their slot walks, alpha_slots) and still
// compute the same bits. opacity exp(power) >= 1/255 needs q = a dx^2 + 2 b dx dy +
// c dy^2 <= 2 ln(255 opacity); the box bounds the ellipse q <= R = 2 (ln(255 opacity) + 1): the
// extra 1 (a factor e in alpha, at least 8% more radius) covers the f32 rounding of power, exp
// and of this box many times over. The half extents of q <= R are sqrt(R c / det),
// sqrt(R a / det), det = ac - b^2. Where the conic is not clearly positive definite (or det
// would lose more than ~1e-4 of its bits to cancellation) there is no bound (+inf); NaNs give
// NaN extents, which the users treat as "no bound" as well.
#ifndef VKSPLAT_ALPHA_BOUND_GLSL
#define VKSPLAT_ALPHA_BOUND_GLSL

#include "lib/common.glsl"

// Half extents (x, y) in pixels around mean2d of the Gaussian with conic_opacity `co`.
vec2 alpha_half_extent(vec4 co) {
    const float r2 = max(0.0, 2.0 * (log(255.0 * co.w) + 1.0));
    const float det = co.x * co.z - co.y * co.y;
    if (!(co.x > 0.0 && co.z > 0.0 && det > 1e-3 * co.x * co.z)) return vec2(uintBitsToFloat(0x7f800000u));
    return sqrt(r2 / det * vec2(co.z, co.x));
}

// The tile-local pixel columns (or rows) [x, y] whose centres (c + 0.5) lie in [lo, hi]
// (tile-local pixels), clipped to the tile; empty (x > y) when none does; the whole tile when
// either bound is NaN.
ivec2 centre_span(float lo, float hi) {
    if (nan_bits(lo) || nan_bits(hi)) return ivec2(0, int(TILE) - 1);
    const float a = clamp(ceil(lo - 0.5), -1.0, float(TILE));
    const float b = clamp(floor(hi - 0.5), -1.0, float(TILE));
    return ivec2(max(int(a), 0), min(int(b), int(TILE) - 1));
}


// The pixel slots of a workgroup of `wg` invocations with `pixels` slots each (slot k: tile
// pixels [k wg, (k + 1) wg)) that hold a pixel whose centre lies in the box `half` around `xy`,
// the tile's origin at `origin` (pixels), packed as bytes (first slot, end, first segment s0,
// last segment s1): with `spr` > 1 slots per tile row (wg < 16 dividing 16) the slots are rows
// r0..r1 times segments s0..s1 of each row (walk k = r0 spr + s0 .. r1 spr + s1, jumping from
// segment s1 to s0 of the next row: slot_in_walk); with spr = 1 every slot in the range.
// Empty: end 0.
uint alpha_slots(vec2 xy, vec2 half_extent, vec2 origin, uint wg, uint spr, uint pixels) {
    const vec2 o = xy - origin;
    const ivec2 cols = centre_span(o.x - half_extent.x, o.x + half_extent.x);
    const ivec2 rows = centre_span(o.y - half_extent.y, o.y + half_extent.y);
    if (cols.x > cols.y || rows.x > rows.y) return 0u;
    if (spr > 1u) {
        const uint s0 = uint(cols.x) / wg, s1 = uint(cols.y) / wg;
        const uint lo = uint(rows.x) * spr + s0, hi = uint(rows.y) * spr + s1;
        return lo | (min(hi + 1u, pixels) << 8) | (s0 << 16) | (s1 << 24);
    }
    const uint lo = (uint(rows.x) * TILE + uint(cols.x)) / wg;
    const uint hi = (uint(rows.y) * TILE + uint(cols.y)) / wg;
    return lo | (min(hi + 1u, pixels) << 8);
}

// Whether the walk over `slots` (alpha_slots) visits pixel slot k: k in [first, end) and, with
// `spr` > 1 slots per row, its segment k % spr in [s0, s1]. The walks test every slot k of a
// loop with constant bounds (unrolled: no loop left) instead of stepping k through the walk:
// lavapipe leaves every loop of an invocation once its loops together have made 65,535 passes
// (gallivm's loop limiter, silently; tests/loop_limit.rs), and a stepped walk adds up to PIXELS
// passes per splat, so dense tiles stopped blending part-way (docs/slot-walks.md).
bool slot_in_walk(uint k, uint slots, uint spr) {
    const uint first = slots & 0xffu, end = (slots >> 8) & 0xffu;
    const uint s0 = (slots >> 16) & 0xffu, s1 = slots >> 24;
    const uint s = k % spr;
    return k >= first && k < end && (spr == 1u || (s >= s0 && s <= s1));
}

#endif
