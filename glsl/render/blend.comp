#version 460
// blend: front-to-back alpha compositing of one 16x16 tile per workgroup (Inria's renderCUDA).
// Reads  params (image size, tiles_x, background), tile_ranges[2T] ([start, end) of each
//        tile's run in the tile-sorted intersection list), isect_gaussian_ids[M] (depth order
//        inside a run), means2d[2N], conic_opacity[4N], depths[N], features[N * CHANNELS].
// Writes per pixel (row-major): out_color[CHANNELS] = sum(f w) + T_final * background,
//        out_alpha = 1 - T_final, out_depth = sum(w z) / sum(w) (0 where nothing contributed),
//        out_median_depth (depth of the Gaussian after which T first drops below 0.5, else 0),
//        out_n_contrib (Inria's last contributor: list position + 1 of the last Gaussian that
//        was blended, 0 if none), out_final_t (T after the last contribution) and
//        out_depth_sums[3P] = (z_r, S = sum w (z - z_r), W = sum w), z_r the first
//        contributor's depth (0, 0, 0 if none): what the blend backward differentiates the
//        depth through (see blend_backward_body.glsl), so it needs no pass of its own for them.
// Semantics (reference::render3dgs::blend_pixel): pixel centres at (x + 0.5, y + 0.5); per
// Gaussian power = -0.5 (a dx^2 + c dy^2) - b dx dy, skipped if power > 0; alpha =
// min(0.99, opacity exp(power)), skipped if alpha < 1/255; blending stops BEFORE the Gaussian
// that would take T below 1e-4; w = alpha T.
//
// Shape: the run is processed in batches of BATCH Gaussians staged in shared memory (each
// invocation loads BATCH / WG of them), then every invocation walks the batch for its PIXELS
// pixels (PIXELS = 256 / WG: the workgroup is as large as the device allows up to 256, so with
// a pinned subgroup size of 4 on lavapipe, 32 subgroups x 4 lanes = 128 invocations handle two
// pixels each). Two barriers per batch: one after staging, one before the next batch
// overwrites it. The whole-tile early exit needs no extra barrier: before staging, each
// subgroup adds its count of finished invocations to s_done[batch & 1] (one shared atomic per
// subgroup, from a ballot; no subgroup size assumed), the staging barrier publishes it, and
// every invocation reads the same total; the other counter is cleared for the next batch
// between the two barriers. Keeping barriers few matters on lavapipe, where a workgroup's
// subgroups run as coroutines that switch at every barrier.
// With many pixels per invocation (the CPU shape) each Gaussian visits only the pixel slots its
// alpha_half_extent box touches (BOUNDS, see blend_skeleton.glsl): the same image bit for bit,
// fewer evaluations.
// CHANNELS is a specialisation constant (3 for RGB): the blend does not assume colour.
#include "render/blend_gaussian.glsl"
