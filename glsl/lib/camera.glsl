// lib/camera.glsl: camera helpers of the projections, on FrameParams' world -> camera rows
// (xyz: rotation row, w: translation) and its tile grid: the compensated camera-space centre
// and its sub-ulp depth key (why: render/project.comp's header), the world -> camera rotation,
// the screen radius in pixels, Inria's getRect tile rectangle, and the orthographic and
// fisheye (Kannala-Brandt) projections with their Jacobians and the Jacobian's own backward
// (the formulas: src/camera.rs and reference::projection::View::model_jacobian).
#ifndef VKSPLAT_CAMERA_GLSL
#define VKSPLAT_CAMERA_GLSL

#include "lib/compensated.glsl"
#include "lib/frame_params.glsl"

// Camera-space position of `mean`: each coordinate the compensated row . mean + translation
// (correctly rounded in all but astronomically rare cases); z_residual = exact z - rounded z.
vec3 camera_point_exact(vec4 row0, vec4 row1, vec4 row2, vec3 mean, out float z_residual) {
    const vec2 px = dot2(row0.xyz, row0.w, mean);
    const vec2 py = dot2(row1.xyz, row1.w, mean);
    const vec2 pz = dot2(row2.xyz, row2.w, mean);
    z_residual = pz.y;
    return vec3(px.x, py.x, pz.x);
}

// The sort key's low half for camera depth z > 0 (a normal float) with residual z_residual:
// residual / ulp(z) is in [-0.5, 0.5], mapped monotonically to 16 bits.
uint depth_key_lo(float z, float z_residual) {
    const float ulp = uintBitsToFloat(floatBitsToUint(z) & 0x7f800000u) * 1.1920928955078125e-7;
    const float frac = clamp(z_residual / ulp + 0.5, 0.0, 1.0);
    return min(uint(frac * 65536.0), 65535u);
}

// World -> camera rotation W (W * v = v in camera axes).
mat3 camera_rotation(vec4 row0, vec4 row1, vec4 row2) {
    return transpose(mat3(row0.xyz, row1.xyz, row2.xyz));
}

// Tiles [min, max) per axis (x, y, x_end, y_end) of a screen radius around centre (pixels,
// centres at +0.5): Inria's getRect on integer-centred coordinates, clamped to the grid.
uvec4 tile_rect(vec2 centre, float radius, vec2 grid) {
    const vec2 m = centre - 0.5;
    const vec2 lo = clamp(trunc((m - radius) / float(TILE)), vec2(0.0), grid);
    const vec2 hi = clamp(trunc((m + radius + float(TILE - 1u)) / float(TILE)), vec2(0.0), grid);
    return uvec4(uvec2(lo), uvec2(hi));
}

uint tile_count(uvec4 rect) {
    return (rect.z - rect.x) * (rect.w - rect.y);
}

// The radius as a u32; the largest f32 below 2^32 and above saturate (as the reference's
// `as u32`).
uint radius_u32(float radius) {
    return radius >= 4294967040.0 ? 0xFFFFFFFFu : uint(radius);
}

// atan(y / x) for y >= 0, x > 0 to a few f32 ulp on every driver (GLSL leaves atan's precision
// to the implementation; llvmpipe's is off by ~2e-6 rad, which moved fisheye centres by 1e-4
// px): octant reduction, then atan(t) = pi/6 + atan((t sqrt3 - 1) / (t + sqrt3)) above
// tan(pi/12), then the Taylor series to t^15 (truncation below 2e-11 for |t| <= tan(pi/12)).
float atan_poly(float t) {
    const float u = t * t;
    return t * (1.0 + u * (-1.0 / 3.0 + u * (0.2 + u * (-1.0 / 7.0 + u * (1.0 / 9.0 + u * (-1.0 / 11.0
           + u * (1.0 / 13.0 - u / 15.0)))))));
}

float precise_atan2(float y, float x) {
    const bool steep = y > x;
    const float t = steep ? x / y : y / x; // in [0, 1]
    const float sqrt3 = 1.7320508075688772;
    const float a = t > 0.2679491924311227 ? 0.5235987755982988 + atan_poly((t * sqrt3 - 1.0) / (t + sqrt3))
                                           : atan_poly(t);
    return steep ? 1.5707963267948966 - a : a;
}

// What the fisheye's projection, its Jacobian and that Jacobian's backward need at camera-space
// p (z > 0): theta = atan(r, z), theta_d = theta (1 + k1 t^2 + k2 t^4 + k3 t^6 + k4 t^8).
struct FisheyeTerms {
    vec2 uv;     // pixel position
    float g;     // theta_d / r (its limit on the axis)
    float slope; // d theta_d / d theta (<= 0: the distortion folds back, culled)
    float h;     // (slope sin cos - theta_d) / sin^3
    float q;     // h'(theta) / sin
    float e;     // theta_d''(theta) / sin
    float rho2;  // |p|^2
};

FisheyeTerms fisheye_terms(vec3 p, vec4 k, vec4 focal) {
    FisheyeTerms t;
    const float r2 = p.x * p.x + p.y * p.y;
    const float r = sqrt(r2);
    t.rho2 = r2 + p.z * p.z;
    const float rho = sqrt(t.rho2);
    const float theta = precise_atan2(r, p.z);
    const float t2 = theta * theta;
    const float poly = 1.0 + t2 * (k.x + t2 * (k.y + t2 * (k.z + t2 * k.w)));
    t.slope = 1.0 + t2 * (3.0 * k.x + t2 * (5.0 * k.y + t2 * (7.0 * k.z + t2 * 9.0 * k.w)));
    const float curvature = theta * (6.0 * k.x + t2 * (20.0 * k.y + t2 * (42.0 * k.z + t2 * 72.0 * k.w)));
    if (theta < 1e-3) {
        // Series at theta = 0 (the direct forms divide 0 by 0 there): theta / r =
        // (theta / sin) / rho, and h, q, e to second order.
        t.g = poly * (1.0 + t2 / 6.0) / rho;
        t.h = 2.0 * k.x - 2.0 / 3.0 + (4.0 * k.y - k.x - 0.2) * t2;
        t.q = 8.0 * k.y - 2.0 * k.x - 0.4;
        t.e = 6.0 * k.x + (k.x + 20.0 * k.y) * t2;
    } else {
        const float s = r / rho, c = p.z / rho;
        t.g = theta * poly / r;
        t.h = (t.slope * s * c - theta * poly) / (s * s * s);
        t.q = (curvature * c - 2.0 * t.slope * s) / (s * s * s) - 3.0 * c * t.h / (s * s);
        t.e = curvature / s;
    }
    t.uv = vec2(fma(focal.x * t.g, p.x, focal.z), fma(focal.y * t.g, p.y, focal.w));
    return t;
}

// Rows of the fisheye's Jacobian d(u, v)/d(x, y, z) at p.
void fisheye_jacobian(vec3 p, FisheyeTerms t, vec2 f, out vec3 j0, out vec3 j1) {
    const float rho = sqrt(t.rho2);
    const float hh = t.h / (t.rho2 * rho), dd = t.slope / t.rho2;
    j0 = f.x * vec3(t.g + p.x * p.x * hh, p.x * p.y * hh, -p.x * dd);
    j1 = f.y * vec3(p.x * p.y * hh, t.g + p.y * p.y * hh, -p.y * dd);
}

// dL/dp through the fisheye's Jacobian, for dL/dJ rows gj0, gj1. With g = theta_d / r,
// H = h / rho^3, D = slope / rho^2: grad g = (x H, y H, -D), grad H = q v / rho^3 - 3 h p /
// rho^5, grad D = e v / rho^2 - 2 slope p / rho^4, v = (c x, c y, -r^2 / rho) / rho^2 (so that
// h' grad theta = q v and theta_d'' grad theta = e v, finite on the axis).
vec3 fisheye_jacobian_backward(vec3 p, FisheyeTerms t, vec2 f, vec3 gj0, vec3 gj1) {
    const float rho = sqrt(t.rho2);
    const float rho3 = t.rho2 * rho;
    const float H = t.h / rho3, D = t.slope / t.rho2;
    const float r2 = p.x * p.x + p.y * p.y;
    const vec3 v = vec3(p.z / rho * p.x, p.z / rho * p.y, -r2 / rho) / t.rho2;
    const vec3 grad_g = vec3(p.x * H, p.y * H, -D);
    const vec3 grad_h = t.q * v / rho3 - 3.0 * t.h * p / (rho3 * t.rho2);
    const vec3 grad_d = t.e * v / t.rho2 - 2.0 * t.slope * p / (t.rho2 * t.rho2);
    const float g00 = f.x * gj0.x, g01 = f.x * gj0.y, g02 = f.x * gj0.z;
    const float g10 = f.y * gj1.x, g11 = f.y * gj1.y, g12 = f.y * gj1.z;
    const float cross_xy = g01 + g10;
    const float c_g = g00 + g11;
    const float c_h = g00 * p.x * p.x + cross_xy * p.x * p.y + g11 * p.y * p.y;
    const float c_d = -g02 * p.x - g12 * p.y;
    const vec3 direct = vec3(H * (2.0 * p.x * g00 + p.y * cross_xy) - g02 * D,
                             H * (2.0 * p.y * g11 + p.x * cross_xy) - g12 * D, 0.0);
    return c_g * grad_g + c_h * grad_h + c_d * grad_d + direct;
}

#endif
