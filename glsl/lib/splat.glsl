// lib/splat.glsl: the per-(pixel, splat) evaluation and the blend thresholds, one definition
// for the forward blends (render/blend.comp, render/blend_2dgs.comp) and the blend backwards
// (backward/blend_backward_body.glsl), so the backward's replay of the forward's decisions
// (which splats a pixel skips, their alpha, the surfel's intersection) cannot drift from it.
// Semantics: reference::render3dgs::blend_pixel and reference::render2dgs.
#ifndef VKSPLAT_SPLAT_GLSL
#define VKSPLAT_SPLAT_GLSL

// Blend thresholds (Inria / diff-surfel-rasterization): alpha is capped at ALPHA_MAX; a splat
// with power > 0 (3DGS) or alpha < ALPHA_MIN is skipped; blending stops before the splat that
// would take the transmittance below TRANSMITTANCE_MIN; the median depth is where it crosses
// MEDIAN_TRANSMITTANCE.
const float ALPHA_MAX = 0.99;
const float ALPHA_MIN = 1.0 / 255.0;
const float TRANSMITTANCE_MIN = 1e-4;
const float MEDIAN_TRANSMITTANCE = 0.5;

// alpha of a splat of opacity `opacity` whose Gaussian factor at the pixel is `g`.
float splat_alpha(float opacity, float g) {
    return min(ALPHA_MAX, opacity * g);
}

// 3DGS: the exponent of the 2D Gaussian with conic (a, b, c) = co.xyz at offset d = mean2d -
// pixel centre: power = -0.5 (a dx^2 + c dy^2) - b dx dy; its factor is exp(power).
float gaussian_power(vec4 co, vec2 d) {
    return -0.5 * (co.x * d.x * d.x + co.z * d.y * d.y) - co.y * d.x * d.y;
}

// 2DGS surfels.
const float FILTER_INV_SQUARE = 2.0; // the low-pass filter: rho2 = 2 |mean2d - x|^2
const float FLT_MIN = 1.17549435e-38;
// The distortion's depth map m = far / (far - near) (1 - near / z) (reference::render2dgs).
const float DISTORTION_NEAR = 0.2;
const float DISTORTION_FAR = 100.0;
const float DISTORTION_M_SCALE = DISTORTION_FAR / (DISTORTION_FAR - DISTORTION_NEAR);

float distortion_m(float depth) {
    return DISTORTION_M_SCALE * (1.0 - DISTORTION_NEAR / depth);
}

// A surfel's ray-splat intersection at one pixel.
struct SurfelHit {
    vec3 k;        // x Tw - Tu (x: the pixel centre's x)
    vec3 l;        // y Tw - Tv
    vec3 q;        // k x l: the homogeneous local (u, v) of the intersection
    vec2 uv;       // q.xy / q.z
    bool on_splat; // rho3 <= rho2: the intersection, else the low-pass fallback
    float rho;     // min(rho3 = u^2 + v^2 (+inf if not finite), rho2)
    float depth;   // Tw . (u, v, 1) on the splat, else the centre's Tw.z
};

// The intersection of the surfel with transform rows (tu, tv, tw) at pixel centre `centre`,
// d = mean2d - centre. False where the surfel is skipped before its alpha: |q.z| < FLT_MIN (or
// NaN), or a depth below `near` (or NaN). Its Gaussian factor is exp(-0.5 rho).
bool surfel_hit(vec2 centre, vec2 d, vec3 tu, vec3 tv, vec3 tw, bool orthographic, float near, out SurfelHit h) {
    // M's homogeneous row: Tw for a pinhole (w = z), (0, 0, 1) for an orthographic camera,
    // whose Tw is the depth row alone (project_2dgs.comp).
    const vec3 hw = orthographic ? vec3(0.0, 0.0, 1.0) : tw;
    h.k = centre.x * hw - tu;
    h.l = centre.y * hw - tv;
    h.q = cross(h.k, h.l);
    if (!(abs(h.q.z) >= FLT_MIN)) return false;
    h.uv = h.q.xy / h.q.z;
    float rho3 = dot(h.uv, h.uv);
    if (!finite1(rho3)) rho3 = uintBitsToFloat(0x7f800000u);
    const float rho2 = FILTER_INV_SQUARE * dot(d, d);
    h.on_splat = rho3 <= rho2;
    h.rho = h.on_splat ? rho3 : rho2;
    h.depth = h.on_splat ? h.uv.x * tw.x + h.uv.y * tw.y + tw.z : tw.z;
    return h.depth >= near;
}

#endif
