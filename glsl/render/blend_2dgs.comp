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
//        pixel, which also keeps the pass within 16 bindings), out_median_contrib[P] (list position + 1 of the
//        median contributor, 0 if none) and out_state[4P] = (sum w, sum w (m - m0),
//        sum w (m - m0)^2, m0): the final prefix sums a backward pass needs, with m0 the first
//        contributor's m (0 if none). The distortion's prefix form
//        w_i (m_i^2 A + M2 - 2 m_i M1) cancels catastrophically in f32 when the m are close (a
//        surface); m is shifted by m0 (the distortion is shift-invariant), so the error scales
//        with the spread of depths, not with m^2.
#extension GL_KHR_shader_subgroup_basic : require
#extension GL_KHR_shader_subgroup_ballot : require
#include "lib/common.glsl"
#include "lib/frame_params.glsl"
#include "lib/splat.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(constant_id = SPEC_PIXELS) const uint PIXELS = 1;
layout(constant_id = SPEC_CHANNELS) const uint CHANNELS = 3;
layout(constant_id = SPEC_BATCH) const uint BATCH = 256;

layout(std430, set = 0, binding = 0) readonly buffer Params { FrameParams params; };
layout(std430, set = 0, binding = 1) readonly buffer TileRanges { uint tile_ranges[]; };
layout(std430, set = 0, binding = 2) readonly buffer IsectGaussianIds { uint isect_gaussian_ids[]; };
layout(std430, set = 0, binding = 3) readonly buffer Means2d { vec2 means2d[]; };
layout(std430, set = 0, binding = 4) readonly buffer NormalOpacity { vec4 normal_opacity[]; };
layout(std430, set = 0, binding = 5) readonly buffer Transforms { float transforms[]; };
layout(std430, set = 0, binding = 6) readonly buffer Features { float features[]; };
layout(std430, set = 0, binding = 7) writeonly buffer OutColor { float out_color[]; };
layout(std430, set = 0, binding = 8) writeonly buffer OutAlpha { float out_alpha[]; };
layout(std430, set = 0, binding = 9) writeonly buffer OutDepth { float out_depth[]; };
layout(std430, set = 0, binding = 10) writeonly buffer OutMedianDepth { float out_median_depth[]; };
layout(std430, set = 0, binding = 11) writeonly buffer OutNContrib { uint out_n_contrib[]; };
layout(std430, set = 0, binding = 12) writeonly buffer OutFinalT { float out_final_t[]; };
layout(std430, set = 0, binding = 13) writeonly buffer OutNormalDistortion { vec4 out_normal_distortion[]; };
layout(std430, set = 0, binding = 14) writeonly buffer OutMedianContrib { uint out_median_contrib[]; };
layout(std430, set = 0, binding = 15) writeonly buffer OutState { vec4 out_state[]; };

const uint TILE_PIXELS = TILE * TILE;

shared vec2 s_xy[BATCH];
shared vec4 s_normal_opacity[BATCH];
shared vec3 s_tu[BATCH];
shared vec3 s_tv[BATCH];
shared vec3 s_tw[BATCH];
shared float s_features[BATCH * CHANNELS];

// sums: sum w, sum w (m - m0), sum w (m - m0)^2, sum w z.
#define BLEND_STATE \
    vec3 normal_acc[PIXELS]; \
    vec4 sums[PIXELS]; \
    float m0[PIXELS]; \
    float distortion[PIXELS]; \
    float median[PIXELS]; \
    uint median_contrib[PIXELS];
#define BLEND_INIT(k) \
    normal_acc[k] = vec3(0.0); \
    sums[k] = vec4(0.0); \
    m0[k] = 0.0; \
    distortion[k] = 0.0; \
    median[k] = 0.0; \
    median_contrib[k] = 0u;
#define BLEND_STAGE(l, g) \
    s_xy[l] = means2d[g]; \
    s_normal_opacity[l] = normal_opacity[g]; \
    s_tu[l] = vec3(transforms[9 * g], transforms[9 * g + 1], transforms[9 * g + 2]); \
    s_tv[l] = vec3(transforms[9 * g + 3], transforms[9 * g + 4], transforms[9 * g + 5]); \
    s_tw[l] = vec3(transforms[9 * g + 6], transforms[9 * g + 7], transforms[9 * g + 8]); \
    for (uint c = 0; c < CHANNELS; ++c) s_features[l * CHANNELS + c] = features[g * CHANNELS + c];
#define BLEND_LOAD(j) \
    const vec3 tu = s_tu[j], tv = s_tv[j], tw = s_tw[j]; \
    const vec2 xy = s_xy[j]; \
    const vec4 no = s_normal_opacity[j];
// The ray-splat intersection, the low-pass fallback, alpha rules, then the accumulators; the
// surfel stops *before* T < 1e-4; m is shifted by the first contributor's m0.
#define BLEND_PIXEL(j, k) \
    thread_done = false; \
    SurfelHit hit; \
    if (!surfel_hit(centre[k], xy - centre[k], tu, tv, tw, params.clip.x, hit)) continue; \
    const float depth = hit.depth; \
    const float alpha = splat_alpha(no.w, exp(-0.5 * hit.rho)); \
    if (alpha < ALPHA_MIN) continue; \
    const float test_t = T[k] * (1.0 - alpha); \
    if (test_t < TRANSMITTANCE_MIN) { \
        done[k] = true; \
        continue; \
    } \
    const float w = alpha * T[k]; \
    const float m_abs = distortion_m(depth); \
    if (last[k] == 0u) m0[k] = m_abs; \
    const float m = m_abs - m0[k]; \
    distortion[k] += w * (m * m * sums[k].x + sums[k].z - 2.0 * m * sums[k].y); \
    sums[k] += w * vec4(1.0, m, m * m, depth); \
    normal_acc[k] += w * no.xyz; \
    for (uint c = 0; c < CHANNELS; ++c) acc[k * CHANNELS + c] += s_features[j * CHANNELS + c] * w; \
    const uint position = base - start + j + 1u; \
    if (T[k] > MEDIAN_TRANSMITTANCE) { \
        median[k] = depth; \
        median_contrib[k] = position; \
    } \
    T[k] = test_t; \
    last[k] = position;
#define BLEND_WRITE(k, idx) \
    out_depth[idx] = sums[k].x > 0.0 ? sums[k].w / sums[k].x : 0.0; \
    out_median_depth[idx] = median[k]; \
    out_normal_distortion[idx] = vec4(normal_acc[k], distortion[k]); \
    out_median_contrib[idx] = median_contrib[k]; \
    out_state[idx] = vec4(sums[k].xyz, m0[k]);

#include "render/blend_skeleton.glsl"
