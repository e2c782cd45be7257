#version 460
// blend: front-to-back alpha compositing of one 16x16 tile per workgroup (Inria's renderCUDA).
// Reads  params (image size, tiles_x, background), tile_ranges[2T] ([start, end) of each
//        tile's run in the tile-sorted intersection list), isect_gaussian_ids[M] (depth order
//        inside a run), means2d[2N], conic_opacity[4N], depths[N], features[N * CHANNELS].
// Writes per pixel (row-major): out_color[CHANNELS] = sum(f w) + T_final * background,
//        out_alpha = 1 - T_final, out_depth = sum(w z) / sum(w) (0 where nothing contributed),
//        out_median_depth (depth of the Gaussian after which T first drops below 0.5, else 0),
//        out_n_contrib (Inria's last contributor: list position + 1 of the last Gaussian that
//        was blended, 0 if none) and out_final_t (T after the last contribution).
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
#extension GL_KHR_shader_subgroup_basic : require
#extension GL_KHR_shader_subgroup_ballot : require
#include "lib/common.glsl"
#include "lib/frame_params.glsl"
#include "lib/alpha_bound.glsl"
#include "lib/splat.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(constant_id = SPEC_PIXELS) const uint PIXELS = 1;
layout(constant_id = SPEC_CHANNELS) const uint CHANNELS = 3;
layout(constant_id = SPEC_BATCH) const uint BATCH = 256;

layout(std430, set = 0, binding = 0) readonly buffer Params { FrameParams params; };
layout(std430, set = 0, binding = 1) readonly buffer TileRanges { uint tile_ranges[]; };
layout(std430, set = 0, binding = 2) readonly buffer IsectGaussianIds { uint isect_gaussian_ids[]; };
layout(std430, set = 0, binding = 3) readonly buffer Means2d { vec2 means2d[]; };
layout(std430, set = 0, binding = 4) readonly buffer ConicOpacity { vec4 conic_opacity[]; };
layout(std430, set = 0, binding = 5) readonly buffer Depths { float depths[]; };
layout(std430, set = 0, binding = 6) readonly buffer Features { float features[]; };
layout(std430, set = 0, binding = 7) writeonly buffer OutColor { float out_color[]; };
layout(std430, set = 0, binding = 8) writeonly buffer OutAlpha { float out_alpha[]; };
layout(std430, set = 0, binding = 9) writeonly buffer OutDepth { float out_depth[]; };
layout(std430, set = 0, binding = 10) writeonly buffer OutMedianDepth { float out_median_depth[]; };
layout(std430, set = 0, binding = 11) writeonly buffer OutNContrib { uint out_n_contrib[]; };
layout(std430, set = 0, binding = 12) writeonly buffer OutFinalT { float out_final_t[]; };

const uint TILE_PIXELS = TILE * TILE;

shared vec2 s_xy[BATCH];
shared vec4 s_conic_opacity[BATCH];
shared float s_depth[BATCH];
shared float s_features[BATCH * CHANNELS];

// The splat-specific parts of the shared skeleton (blend_skeleton.glsl); the body is the
// per-pixel step of the header's semantics (the Gaussian stops *before* T < 1e-4).
#define BLEND_STATE \
    float weighted_depth[PIXELS]; \
    float weight_sum[PIXELS]; \
    float median[PIXELS];
#define BLEND_INIT(k) \
    weighted_depth[k] = 0.0; \
    weight_sum[k] = 0.0; \
    median[k] = 0.0;
#define BLEND_STAGE(l, g) \
    s_xy[l] = means2d[g]; \
    s_conic_opacity[l] = conic_opacity[g]; \
    s_depth[l] = depths[g]; \
    for (uint c = 0; c < CHANNELS; ++c) s_features[l * CHANNELS + c] = features[g * CHANNELS + c];
#define BLEND_LOAD(j) \
    const vec2 xy = s_xy[j]; \
    const vec4 co = s_conic_opacity[j];
#define BLEND_PIXEL(j, k) \
    const float power = gaussian_power(co, xy - centre[k]); \
    const float alpha = splat_alpha(co.w, exp(power)); \
    const float test_t = T[k] * (1.0 - alpha); \
    if (power > 0.0 || alpha < ALPHA_MIN) { \
        thread_done = false; \
        continue; \
    } \
    if (test_t < TRANSMITTANCE_MIN) { \
        done[k] = true; /* stop before this Gaussian */ \
        continue; \
    } \
    thread_done = false; \
    const float w = alpha * T[k]; \
    for (uint c = 0; c < CHANNELS; ++c) acc[k * CHANNELS + c] += s_features[j * CHANNELS + c] * w; \
    weighted_depth[k] += s_depth[j] * w; \
    weight_sum[k] += w; \
    if (T[k] >= MEDIAN_TRANSMITTANCE && test_t < MEDIAN_TRANSMITTANCE) median[k] = s_depth[j]; \
    T[k] = test_t; \
    last[k] = base - start + j + 1u;
#define BLEND_WRITE(k, idx) \
    out_depth[idx] = weight_sum[k] > 0.0 ? weighted_depth[k] / weight_sum[k] : 0.0; \
    out_median_depth[idx] = median[k];

// The alpha box of alpha_bound.glsl (the slot walks of blend_skeleton.glsl).
#define BLEND_HALF(l) alpha_half_extent(s_conic_opacity[l])

#include "render/blend_skeleton.glsl"
