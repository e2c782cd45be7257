// render/blend_gaussian.glsl: the 3DGS blend (render/blend.comp's header says what it does and
// why it is shaped so), included by blend.comp and, with FEATURE_PASS defined, by
// blend_features.comp, so the feature channels are blended with exactly the colour's weights,
// and with CONTRIB_PASS by contributors.comp (the same walk, recording who contributes).
#extension GL_KHR_shader_subgroup_basic : require
#extension GL_KHR_shader_subgroup_ballot : require
#include "lib/wide.glsl"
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
#ifdef WIDE
WIDE_REF(readonly, IsectGaussianIds, uint)
#define isect_gaussian_ids WIDE_AT(IsectGaussianIds, 2)
#else
layout(std430, set = 0, binding = 2) readonly buffer IsectGaussianIds { uint isect_gaussian_ids[]; };
#endif
layout(std430, set = 0, binding = 3) readonly buffer Means2d { vec2 means2d[]; };
#ifdef WIDE
WIDE_REF(readonly, ConicOpacity, vec4)
#define conic_opacity WIDE_AT(ConicOpacity, 4)
#else
layout(std430, set = 0, binding = 4) readonly buffer ConicOpacity { vec4 conic_opacity[]; };
#endif
#if defined(CONTRIB_PASS)
#define CONTRIB_BINDING 5
#include "render/contributor_pass.glsl"
#elif defined(FEATURE_PASS)
#define FEATURE_BINDING 5
#include "render/feature_pass.glsl"
#else
layout(std430, set = 0, binding = 5) readonly buffer Depths { float depths[]; };
#ifdef WIDE
WIDE_REF(readonly, Features, float)
#define features WIDE_AT(Features, 6)
#else
layout(std430, set = 0, binding = 6) readonly buffer Features { float features[]; };
#endif
layout(std430, set = 0, binding = 7) writeonly buffer OutColor { float out_color[]; };
layout(std430, set = 0, binding = 8) writeonly buffer OutAlpha { float out_alpha[]; };
layout(std430, set = 0, binding = 9) writeonly buffer OutDepth { float out_depth[]; };
layout(std430, set = 0, binding = 10) writeonly buffer OutMedianDepth { float out_median_depth[]; };
layout(std430, set = 0, binding = 11) writeonly buffer OutNContrib { uint out_n_contrib[]; };
layout(std430, set = 0, binding = 12) writeonly buffer OutFinalT { float out_final_t[]; };
layout(std430, set = 0, binding = 13) writeonly buffer OutDepthSums { float out_depth_sums[]; };
#endif

const uint TILE_PIXELS = TILE * TILE;

shared vec2 s_xy[BATCH];
shared vec4 s_conic_opacity[BATCH];
#if !defined(FEATURE_PASS) && !defined(CONTRIB_PASS)
shared float s_depth[BATCH];
#endif
shared float s_features[BATCH * CHANNELS];

// The splat-specific parts of the shared skeleton (blend_skeleton.glsl); the body is the
// per-pixel step of the header's semantics (the Gaussian stops *before* T < 1e-4). The feature
// pass (FEATURE_PASS, render/feature_pass.glsl) shares the evaluation and keeps only the
// channel accumulation.
#if defined(CONTRIB_PASS)
#define BLEND_STATE CONTRIB_STATE
#define BLEND_INIT(k) CONTRIB_INIT(k)
#define BLEND_STAGE(l, g) \
    s_xy[l] = means2d[g]; \
    s_conic_opacity[l] = conic_opacity[g]; \
    CONTRIB_STAGE(l, g)
#define BLEND_ACCUMULATE(j, k, w) CONTRIB_ACCUMULATE(j, k, w)
#elif defined(FEATURE_PASS)
#define BLEND_STATE
#define BLEND_INIT(k)
#define BLEND_STAGE(l, g) \
    s_xy[l] = means2d[g]; \
    s_conic_opacity[l] = conic_opacity[g]; \
    FEATURE_STAGE(l, g)
#define BLEND_ACCUMULATE(j, k, w)
#else
#define BLEND_STATE \
    float weighted_depth[PIXELS]; \
    float weight_sum[PIXELS]; \
    float median[PIXELS]; \
    float depth_ref[PIXELS]; \
    float depth_rel[PIXELS];
#define BLEND_INIT(k) \
    weighted_depth[k] = 0.0; \
    weight_sum[k] = 0.0; \
    median[k] = 0.0; \
    depth_ref[k] = 0.0; \
    depth_rel[k] = 0.0;
#define BLEND_STAGE(l, g) \
    s_xy[l] = means2d[g]; \
    s_conic_opacity[l] = conic_opacity[g]; \
    s_depth[l] = depths[g]; \
    for (uint c = 0; c < CHANNELS; ++c) s_features[l * CHANNELS + c] = features[g * CHANNELS + c];
// Depth, weight and median of pixel slot k, after the colour (test_t: T after this Gaussian);
// the depth sums relative to the first contributor's depth for the backward (w > 0, so
// weight_sum is 0 only before the first).
#define BLEND_ACCUMULATE(j, k, w) \
    weighted_depth[k] += s_depth[j] * w; \
    if (weight_sum[k] == 0.0) depth_ref[k] = s_depth[j]; \
    depth_rel[k] += w * (s_depth[j] - depth_ref[k]); \
    weight_sum[k] += w; \
    if (T[k] >= MEDIAN_TRANSMITTANCE && test_t < MEDIAN_TRANSMITTANCE) median[k] = s_depth[j];
#define BLEND_WRITE(k, idx) \
    out_depth[idx] = weight_sum[k] > 0.0 ? weighted_depth[k] / weight_sum[k] : 0.0; \
    out_median_depth[idx] = median[k]; \
    out_depth_sums[3u * idx] = depth_ref[k]; \
    out_depth_sums[3u * idx + 1u] = depth_rel[k]; \
    out_depth_sums[3u * idx + 2u] = weight_sum[k];
#endif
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
    BLEND_ACCUMULATE(j, k, w) \
    T[k] = test_t; \
    last[k] = base - start + j + 1u;

// The alpha box of alpha_bound.glsl (the slot walks of blend_skeleton.glsl).
#define BLEND_HALF(l) alpha_half_extent(s_conic_opacity[l])

#include "render/blend_skeleton.glsl"
