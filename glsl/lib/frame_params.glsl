// lib/frame_params.glsl: the per-frame camera and image parameters every render pass reads, as
// one small read-only storage buffer (push constants are limited to 128 bytes on lavapipe and
// this block is shared by five passes). Mirrors `render::FrameParams` (std430, 16-byte rows).
#ifndef VKSPLAT_FRAME_PARAMS_GLSL
#define VKSPLAT_FRAME_PARAMS_GLSL

#include "lib/common.glsl"

// Declare with: layout(std430, set = 0, binding = N) readonly buffer Params { FrameParams params; };
struct FrameParams {
    vec4 w2c_row0;   // world->camera rotation row 0 (xyz), translation x (w)
    vec4 w2c_row1;
    vec4 w2c_row2;
    vec4 centre;     // camera centre in world space (xyz), from the f64 inverse of the view
    vec4 focal;      // fx, fy, cx, cy (pixel centres at +0.5)
    vec4 clip;       // near, 1.3 tan(fov_x / 2), 1.3 tan(fov_y / 2), 2D low-pass (0.3)
    vec4 background; // rgb over which the image is composited; w unused
    uvec4 image;     // width, height, tiles_x, tiles_y
    uvec4 counts;    // n Gaussians, active SH degree, SH coefficients per Gaussian, channels
    uvec4 modes;     // x: 1 = antialiased (3DGS: opacity x sqrt(det(cov) / det(cov + low-pass)),
                     //    Mip-Splatting's 2D filter); y: 1 = the scene has Mip-Splatting's 3D
                     //    filter (filter_3d bound: scales sqrt(s^2 + f^2), opacity x prod s /
                     //    sqrt(s^2 + f^2)); z: camera model (CAMERA_* below); w unused (0)
    vec4 distortion; // the fisheye's k1..k4 (0 for the other models)
};

// Camera models (FrameParams.modes.z), as CameraModel::code.
const uint CAMERA_PINHOLE = 0u;
const uint CAMERA_ORTHOGRAPHIC = 1u;
const uint CAMERA_FISHEYE = 2u;

const uint TILE = 16u;

// Cull reasons written to cull_reasons[] (0 = visible); same order as reference::CullReason.
const uint CULL_NONE = 0u;
const uint CULL_NON_FINITE = 1u;
const uint CULL_NEAR = 2u;
const uint CULL_DEGENERATE = 3u;
const uint CULL_OUTSIDE = 4u;

#endif
