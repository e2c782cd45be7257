// surface_stencil.glsl: the normal-from-depth stencil (reference::surface::normal_terms).
// Include after surface_common.glsl and after declaring the depth map; the including pass
// defines SURFACE_DEPTH(i) first, reading the depth map at pixel i.
#ifndef VKSPLAT_SURFACE_STENCIL_GLSL
#define VKSPLAT_SURFACE_STENCIL_GLSL

// Central differences at (x, y): a = P(x, y+1) - P(x, y-1), b = P(x+1, y) - P(x-1, y),
// normal n = (a x b) / len with len = |a x b|. False where the normal is zero: border pixels,
// an invalid depth among the five taps, or a degenerate cross product.
bool surface_normal_terms(SurfaceParams p, int x, int y, out vec3 a, out vec3 b, out float len, out vec3 n) {
    a = vec3(0.0);
    b = vec3(0.0);
    len = 0.0;
    n = vec3(0.0);
    const int w = int(p.width);
    const int h = int(p.height);
    if (x <= 0 || y <= 0 || x + 1 >= w || y + 1 >= h) return false;
    const uint i = uint(y * w + x);
    const float d_c = SURFACE_DEPTH(i);
    const float d_up = SURFACE_DEPTH(i - uint(w));
    const float d_dn = SURFACE_DEPTH(i + uint(w));
    const float d_lt = SURFACE_DEPTH(i - 1u);
    const float d_rt = SURFACE_DEPTH(i + 1u);
    if (!(surface_depth_ok(d_c) && surface_depth_ok(d_up) && surface_depth_ok(d_dn) && surface_depth_ok(d_lt)
            && surface_depth_ok(d_rt))) {
        return false;
    }
    a = d_dn * surface_ray(p, x, y + 1) - d_up * surface_ray(p, x, y - 1);
    b = d_rt * surface_ray(p, x + 1, y) - d_lt * surface_ray(p, x - 1, y);
    const vec3 c = cross(a, b);
    const float len_sq = dot(c, c);
    if (!(len_sq >= SURFACE_MIN_CROSS_SQ && len_sq <= SURFACE_FLT_MAX)) return false;
    len = sqrt(len_sq);
    n = c / len;
    return true;
}


#endif
