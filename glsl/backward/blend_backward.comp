#version 460
// blend_backward: reverse of the blend per 16x16 tile (one workgroup per tile), gradients of
// the loss w.r.t. each Gaussian's screen-space parameters, accumulated with float atomics
// (GL_EXT_shader_atomic_float; blend_backward_cas is the same pass with a compare-and-swap
// loop for devices without shaderBufferFloat32AtomicAdd, and hosts the deterministic mode).
// Reads  params (image size, tiles_x, background), tile_ranges[2T], isect_gaussian_ids[M],
//        means2d[2N], conic_opacity[4N], depths[N], features[3N] (forward outputs), per pixel
//        n_contrib and final_t, and the pixel gradients grad_rgb[3P],
//        grad_depth[P], grad_alpha[P] (push flags say which of the last two are given).
// Writes grad2d[N * 12] += per Gaussian (mean2d.xy, conic a b c, opacity, rgb, depth,
//        absgrad.xy); must be zeroed first. isect_partials is bound but unused here.
// The shape and the maths are documented in blend_backward_body.glsl.
#extension GL_EXT_shader_atomic_float : require
#define ATOMIC_FLOAT 1
#include "backward/blend_backward_body.glsl"
