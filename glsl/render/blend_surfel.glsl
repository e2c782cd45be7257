// render/blend_surfel.glsl: the 2DGS blend (render/blend_2dgs.comp's header says what it does
// and why it is shaped so), included by blend_2dgs.comp, by contributors_2dgs.comp (with
// CONTRIB_PASS: the same walk, recording who contributes) and, with FEATURE_PASS defined, by
// blend_2dgs_features.comp, so the feature channels are blended with exactly the colour's
// weights.
#extension GL_KHR_shader_subgroup_basic : require
#extension GL_KHR_shader_subgroup_ballot : require
#include "lib/wide.glsl"
#include "lib/common.glsl"
#include "lib/frame_params.glsl"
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
WIDE_REF(readonly, NormalOpacity, vec4)
#define normal_opacity WIDE_AT(NormalOpacity, 4)
#else
layout(std430, set = 0, binding = 4) readonly buffer NormalOpacity { vec4 normal_opacity[]; };
#endif
#ifdef WIDE
WIDE_REF(readonly, Transforms, float)
#define transforms WIDE_AT(Transforms, 5)
#else
layout(std430, set = 0, binding = 5) readonly buffer Transforms { float transforms[]; };
#endif
#if defined(CONTRIB_PASS)
#define CONTRIB_BINDING 6
#include "render/contributor_pass.glsl"
#elif defined(FEATURE_PASS)
#define FEATURE_BINDING 6
#include "render/feature_pass.glsl"
#else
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
layout(std430, set = 0, binding = 13) writeonly buffer OutNormalDistortion { vec4 out_normal_distortion[]; };
layout(std430, set = 0, binding = 14) writeonly buffer OutMedianContrib { uint out_median_contrib[]; };
layout(std430, set = 0, binding = 15) writeonly buffer OutState { vec4 out_state[]; };
layout(std430, set = 0, binding = 16) writeonly buffer OutDepthSums { float out_depth_sums[]; };
#endif

const uint TILE_PIXELS = TILE * TILE;

shared vec2 s_xy[BATCH];
shared vec4 s_normal_opacity[BATCH];
shared vec3 s_tu[BATCH];
shared vec3 s_tv[BATCH];
shared vec3 s_tw[BATCH];
shared float s_features[BATCH * CHANNELS];

#if defined(CONTRIB_PASS)
#define BLEND_STATE CONTRIB_STATE
#define BLEND_INIT(k) CONTRIB_INIT(k)
#define BLEND_STAGE(l, g) \
    SURFEL_STAGE(l, g) \
    CONTRIB_STAGE(l, g)
#define BLEND_ACCUMULATE(j, k, w) CONTRIB_ACCUMULATE(j, k, w)
#define BLEND_ACCUMULATE_AFTER(j, k, w)
#elif defined(FEATURE_PASS)
#define BLEND_STATE
#define BLEND_INIT(k)
#define BLEND_STAGE(l, g) \
    SURFEL_STAGE(l, g) \
    FEATURE_STAGE(l, g)
#define BLEND_ACCUMULATE(j, k, w)
#define BLEND_ACCUMULATE_AFTER(j, k, w)
#else
// sums: sum w, sum w (m - m0), sum w (m - m0)^2, sum w z.
#define BLEND_STATE \
    vec3 normal_acc[PIXELS]; \
    vec4 sums[PIXELS]; \
    float m0[PIXELS]; \
    float distortion[PIXELS]; \
    float median[PIXELS]; \
    uint median_contrib[PIXELS]; \
    float depth_ref[PIXELS]; \
    float depth_rel[PIXELS];
#define BLEND_INIT(k) \
    normal_acc[k] = vec3(0.0); \
    sums[k] = vec4(0.0); \
    m0[k] = 0.0; \
    distortion[k] = 0.0; \
    median[k] = 0.0; \
    median_contrib[k] = 0u; \
    depth_ref[k] = 0.0; \
    depth_rel[k] = 0.0;
#define BLEND_STAGE(l, g) \
    SURFEL_STAGE(l, g) \
    for (uint c = 0; c < CHANNELS; ++c) s_features[l * CHANNELS + c] = features[g * CHANNELS + c];
// The distortion, depth sums and normal before the colour; the median after it.
#define BLEND_ACCUMULATE(j, k, w) \
    const float m_abs = distortion_m(depth); \
    if (last[k] == 0u) { \
        m0[k] = m_abs; \
        depth_ref[k] = depth; \
    } \
    depth_rel[k] += w * (depth - depth_ref[k]); \
    const float m = m_abs - m0[k]; \
    distortion[k] += w * (m * m * sums[k].x + sums[k].z - 2.0 * m * sums[k].y); \
    sums[k] += w * vec4(1.0, m, m * m, depth); \
    normal_acc[k] += w * no.xyz;
#define BLEND_ACCUMULATE_AFTER(j, k, w) \
    if (T[k] > MEDIAN_TRANSMITTANCE) { \
        median[k] = depth; \
        median_contrib[k] = position; \
    }
#define BLEND_WRITE(k, idx) \
    out_depth[idx] = sums[k].x > 0.0 ? sums[k].w / sums[k].x : 0.0; \
    out_median_depth[idx] = median[k]; \
    out_normal_distortion[idx] = vec4(normal_acc[k], distortion[k]); \
    out_median_contrib[idx] = median_contrib[k]; \
    out_state[idx] = vec4(sums[k].xyz, m0[k]); \
    out_depth_sums[3u * idx] = depth_ref[k]; \
    out_depth_sums[3u * idx + 1u] = depth_rel[k]; \
    out_depth_sums[3u * idx + 2u] = sums[k].x;
#endif
#define SURFEL_STAGE(l, g) \
    s_xy[l] = means2d[g]; \
    s_normal_opacity[l] = normal_opacity[g]; \
    s_tu[l] = vec3(transforms[9 * g], transforms[9 * g + 1], transforms[9 * g + 2]); \
    s_tv[l] = vec3(transforms[9 * g + 3], transforms[9 * g + 4], transforms[9 * g + 5]); \
    s_tw[l] = vec3(transforms[9 * g + 6], transforms[9 * g + 7], transforms[9 * g + 8]);
#define BLEND_LOAD(j) \
    const vec3 tu = s_tu[j], tv = s_tv[j], tw = s_tw[j]; \
    const vec2 xy = s_xy[j]; \
    const vec4 no = s_normal_opacity[j];
// The ray-splat intersection, the low-pass fallback, alpha rules, then the accumulators; the
// surfel stops *before* T < 1e-4; m is shifted by the first contributor's m0.
#define BLEND_PIXEL(j, k) \
    thread_done = false; \
    SurfelHit hit; \
    if (!surfel_hit(centre[k], xy - centre[k], tu, tv, tw, params.modes.z == CAMERA_ORTHOGRAPHIC, params.clip.x, hit)) continue; \
    const float depth = hit.depth; \
    const float alpha = splat_alpha(no.w, exp(-0.5 * hit.rho)); \
    if (alpha < ALPHA_MIN) continue; \
    const float test_t = T[k] * (1.0 - alpha); \
    if (test_t < TRANSMITTANCE_MIN) { \
        done[k] = true; \
        continue; \
    } \
    const float w = alpha * T[k]; \
    BLEND_ACCUMULATE(j, k, w) \
    for (uint c = 0; c < CHANNELS; ++c) acc[k * CHANNELS + c] += s_features[j * CHANNELS + c] * w; \
    const uint position = base - start + j + 1u; \
    BLEND_ACCUMULATE_AFTER(j, k, w) \
    T[k] = test_t; \
    last[k] = position;

#include "render/blend_skeleton.glsl"
