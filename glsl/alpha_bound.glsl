// alpha_bound.glsl: a conservative pixel box around a 3DGS Gaussian outside which the blends'
// f32 test alpha = min(0.99, opacity exp(power)) < 1/255 always skips it, so the blend
// (blend.comp's slot lists) and the blend backward (its slot ranges) may leave those pixels out
// and still compute the same bits. opacity exp(power) >= 1/255 needs q = a dx^2 + 2 b dx dy +
// c dy^2 <= 2 ln(255 opacity); the box bounds the ellipse q <= R = 2 (ln(255 opacity) + 1): the
// extra 1 (a factor e in alpha, at least 8% more radius) covers the f32 rounding of power, exp
// and of this box many times over. The half extents of q <= R are sqrt(R c / det),
// sqrt(R a / det), det = ac - b^2. Where the conic is not clearly positive definite (or det
// would lose more than ~1e-4 of its bits to cancellation) there is no bound (+inf); NaNs give
// NaN extents, which the users treat as "no bound" as well.
#ifndef VKSPLAT_ALPHA_BOUND_GLSL
#define VKSPLAT_ALPHA_BOUND_GLSL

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
    if (isnan(lo) || isnan(hi)) return ivec2(0, int(TILE) - 1);
    const float a = clamp(ceil(lo - 0.5), -1.0, float(TILE));
    const float b = clamp(floor(hi - 0.5), -1.0, float(TILE));
    return ivec2(max(int(a), 0), min(int(b), int(TILE) - 1));
}

#endif
