#version 460
// blend_2dgs: front-to-back compositing of 2DGS surfels, one 16x16 tile per workgroup
// (diff-surfel-rasterization's renderCUDA with its auxiliary outputs; reference::render2dgs).
// The skeleton (tile ranges, BATCH-sized shared-memory staging, PIXELS pixels per invocation,
// the ballot-counted whole-tile early exit, two barriers per batch, the colour / alpha /
// n_contrib / final T outputs) is blend.comp's, shared through blend_skeleton.glsl; this file
// supplies the per-surfel evaluation and the extra per-pixel state and outputs.
// Reads  params, tile_ranges[2T], isect_gaussian_ids[M], means2d[2N] (low-pass centre),
//        normal_opacity[4N] (camera-frame normal facing the camera, opacity), transforms[9N]
//        (rows Tu, Tv, Tw of the ray-splat transform; project_2dgs), features[N * CHANNELS].
// Per surfel and pixel centre x: k = x.x Tw - Tu, l = x.y Tw - Tv, q = k x l (skipped if
// |q.z| < FLT_MIN or NaN), (u, v) = q.xy / q.z, rho3 = u^2 + v^2 (a non-finite rho3 counts as
// +inf), rho2 = 2 |mean2d - x|^2, rho = min; depth = Tw . (u, v, 1) if rho3 <= rho2 else Tw.z,
// skipped if depth < near; alpha = min(0.99, o exp(-rho / 2)), skipped below 1/255, stop before
// T < 1e-4; w = alpha T.
// Writes per pixel: out_color (sum w c + T bg), out_alpha (1 - T), out_depth (sum w z / sum w,
//        0 if none), out_median_depth (depth of the last contributor that saw T > 0.5 before
//        its contribution, 0 if none), out_n_contrib, out_final_t (as blend.comp),
//        out_normal_distortion[4P] = (sum w n: the rendered normal, camera frame, not
//        normalised; the distortion sum_i sum_{j<i} w_i w_j (m_i - m_j)^2 with
//        m = far/(far - near) (1 - near/z), the reference's near 0.2 / far 100; one vec4 per
//        pixel), out_median_contrib[P] (list position + 1 of the
//        median contributor, 0 if none) and out_state[4P] = (sum w, sum w (m - m0),
//        sum w (m - m0)^2, m0): the final prefix sums a backward pass needs, with m0 the first
//        contributor's m (0 if none). The distortion's prefix form
//        w_i (m_i^2 A + M2 - 2 m_i M1) cancels catastrophically in f32 when the m are close (a
//        surface); m is shifted by m0 (the distortion is shift-invariant), so the error scales
//        with the spread of depths, not with m^2. out_depth_sums[3P] = (z_r, sum w (z - z_r),
//        sum w) with z_r the first contributor's depth, as blend.comp's, for the backward.
#include "render/blend_surfel.glsl"
