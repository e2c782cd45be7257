#version 460
// blend_2dgs_backward: reverse of blend_2dgs per 16x16 tile (one workgroup per tile), gradients
// of the loss w.r.t. each surfel's screen-space parameters, accumulated with float atomics
// (GL_EXT_shader_atomic_float; blend_2dgs_backward_cas is the same pass with a compare-and-swap
// loop, and hosts the deterministic mode). It is blend_backward_body.glsl with SURFEL defined:
// the traversal, the reductions and the accumulation modes are the 3DGS backward's.
// Reads  params (image size, tiles_x, background, near), tile_ranges[2T],
//        isect_gaussian_ids[M], means2d[2N] (low-pass centre), normal_opacity[4N],
//        transforms[9N] (rows Tu, Tv, Tw; project_2dgs), features[3N], per pixel n_contrib,
//        final_t and surfel_state[4P] (blend_2dgs's final distortion sums and m0), and the
//        pixel gradients grad_rgb[3P], grad_depth[P] (w.r.t. the expected depth), grad_alpha[P],
//        grad_normal[3P] (w.r.t. the rendered normal sum w n, interleaved xyz),
//        grad_distortion[P], median_contrib[P] (blend_2dgs's list position + 1 of the median
//        contributor) and grad_median_depth[P] (push flags say which of the gradients after
//        rgb are given).
// Writes grad2d[N * 20] += per surfel (mean2d.xy, normal xyz, opacity, rgb, dL/dTu, dL/dTv,
//        dL/dTw, absgrad.xy); must be zeroed first. isect_partials (binding 13, as in the
//        3DGS pass) is bound but unused here. 19 bindings (the recorder allows 24).
// The shape and the maths are documented in blend_backward_body.glsl.
#extension GL_EXT_shader_atomic_float : require
#define ATOMIC_FLOAT 1
#define SURFEL 1
#include "backward/blend_backward_body.glsl"
