// surface_common.glsl: the parameters and helpers shared by the 2DGS surface regularizer
// passes (depth_to_normal*.comp, surface_loss*.comp).
// Semantics: reference::surface. Maps are row-major, pixel (x, y) at y * width + x; normal
// maps hold 3 interleaved floats per pixel.
#ifndef VKSPLAT_SURFACE_COMMON_GLSL
#define VKSPLAT_SURFACE_COMMON_GLSL

const uint SURFACE_NORMAL = 1u;         // the normal-consistency term is on (lambda_normal > 0)
const uint SURFACE_DISTORTION = 2u;     // the distortion term is on (lambda_dist > 0)
const uint SURFACE_DEPTH_GRADIENT = 4u; // the normal term reaches the depth map

// Scalars only, so the push-constant layout is the Rust struct's (kernels::surface::Params).
struct SurfaceParams {
    uint width;
    uint height;
    float fx;
    float fy;
    float cx;
    float cy;
    float lambda_normal;
    float lambda_dist;
    float inv_count; // 1 / (width * height)
    uint flags;      // SURFACE_* bits
};

const float SURFACE_FLT_MAX = 3.402823466e38;
// reference::surface::MIN_CROSS_SQ.
const float SURFACE_MIN_CROSS_SQ = 1e-30;

// Finite and positive (comparisons with NaN are false).
bool surface_depth_ok(float d) {
    return d > 0.0 && d <= SURFACE_FLT_MAX;
}

// Camera-space ray through the centre of pixel (x, y), z = 1 (pixel centres at +0.5).
vec3 surface_ray(SurfaceParams p, int x, int y) {
    return vec3((float(x) + 0.5 - p.cx) / p.fx, (float(y) + 0.5 - p.cy) / p.fy, 1.0);
}

#endif
