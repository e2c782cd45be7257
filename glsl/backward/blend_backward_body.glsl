// blend_backward_body.glsl: the body of the blend backward pass, shared by
// blend_backward.comp (float atomics), blend_backward_cas.comp (compare-and-swap loop, and the
// deterministic mode) and, with SURFEL defined, by their 2DGS twins blend_2dgs_backward.comp
// and blend_2dgs_backward_cas.comp. See blend_backward.comp / blend_2dgs_backward.comp for
// what they read and write. Everything below (traversal, T recovery, the channel recursion,
// the depth's sums, the subgroup reduction and the three accumulation modes) is common;
// only the per-pixel evaluation of a splat, the staged data and the record differ (SURFEL
// sections at the end of this header).
//
// Shape: one workgroup per 16x16 tile, as the forward; every invocation owns PIXELS pixels.
// The tile's run is walked back to front, in shared-memory batches of BATCH Gaussians (one
// barrier after staging, one before restaging), starting at the tile's largest n_contrib
// (subgroupMax, then one shared atomicMax per subgroup). Inside a batch the Gaussian index j
// is uniform across the workgroup, so every lane works on the same Gaussian at the same time:
// each lane sums its pixels' contributions, subgroupAdd reduces them, and one elected lane per
// subgroup adds the KG sums to grad2d with KG global atomics (float atomics or a CAS loop: a
// lock-free retry that always lets some invocation progress, not a spin-wait on another
// invocation). A subgroup where no lane touches the Gaussian skips the atomics (subgroupAny).
// 3DGS with BOUNDS (the CPU shape, several pixels per invocation): each Gaussian visits only
// the pixel slots that hold a pixel of its alpha box (alpha_bound.glsl; slot k of the workgroup
// is tile pixels [k wg, (k + 1) wg): with wg < 16 a row segment, SPR = 16 / wg to a row, so the
// box's slots are rows r0..r1 times segments s0..s1): the pixels left out would skip it (alpha <
// 1/255), so the gradients are the same bits; the slot walk is uniform, which is what saves
// time on lavapipe (a skipped branch costs both sides there).
// DETERMINISTIC: instead of atomics, each subgroup writes its sums to s_part[j][subgroup]; after
// the batch one barrier, then the workgroup sums the subgroup rows in subgroup order and writes
// isect_partials[intersection][KG] (no atomics anywhere; backward_reduce sums them per
// Gaussian in intersection order). subgroupAdd itself is a fixed reduction tree on a given
// device and subgroup size.
//
// Per pixel, back to front over the Gaussians it blended (list position < n_contrib, not
// skipped: the forward's power > 0 / alpha < 1/255 tests are recomputed with the same f32
// expressions), with T recovered from the saved final T by T_i = T_{i+1} / (1 - alpha_i)
// (Inria's renderCUDA backward). Channels: the CHANNELS colours, the depth z and a constant 1
// (the weight sum W = sum w = 1 - T_final). The forward's depth is the normalised
// D = sum(w z) / W; it is differentiated exactly, relative to a per-pixel reference depth z_r
// (that of the pixel's first contributor): D = z_r + S / W with S = sum w (z - z_r), so
// dL/dS = gD / W on the channel z - z_r and dL/dW = -gD S / W^2 on the channel 1 (a given
// dL/d(alpha output) adds to dL/dW). z_r, S and W are the forward's (depth_sums, written by the
// blend as it composites; read only when a depth gradient is given): computing z - D from the
// forward's rounded D instead leaves an ulp of D that the 1 / W factor blows up where W is
// small (faint pixels), while S is exactly 0 where one Gaussian covers the pixel. (They used
// to come from a first back-to-front pass over the pixel's Gaussians here, which cost as much
// as the gradient pass itself.) Then
//   dL/dc_i   = alpha_i T_i g_c,   dL/dz_i = alpha_i T_i gD / W,
//   dL/dalpha = T_i sum_ch (f_i,ch - acc_ch) g_ch - T_final / (1 - alpha_i) sum_c bg_c g_c,
// where acc_ch is the blend of what lies behind i. alpha = min(0.99, o G) is differentiated as
// o G (Inria), skipped Gaussians contribute nothing. mean2d gradients are in pixels (d = mean2d
// - pixel centre), conic gradients are w.r.t. the scalars (a, b, c) of power = -0.5 (a dx^2 +
// c dy^2) - b dx dy, and absgrad sums |dL/dmean2d| per pixel and component.
//
// SURFEL (2DGS, reference::render2dgs; diff-surfel-rasterization's renderCUDA backward): the
// per-pixel depth z is the ray-splat intersection (or Tw.z under the low-pass fallback), and
// four more channels ride the same recursion: the camera-frame normal n (xyz, g = dL/dN of the
// rendered N = sum w n) and the distortion "weight" e_i = sum_j w_j (m_i - m_j)^2 =
// m_i^2 A - 2 m_i M1 + M2 with the forward's final sums (state: A = sum w, M1, M2 of m - m0;
// the distortion is shift-invariant), g = dL/d(distortion): dDist/dw_i = e_i exactly, so the
// channel formula gives the alpha gradient through every later weight. The intersection depth
// also gets dL/dz_i = w_i gD / W + gDist 2 w_i (m_i A - M1) dm/dz, dm/dz = far near /
// ((far - near) z^2). alpha = min(0.99, o G), G = exp(-rho / 2), differentiated as o G. With
// rho = rho3 (on the splat): rho3 = u^2 + v^2, (u, v) = q.xy / q.z, q = k x l, k = x Tw - Tu,
// l = y Tw - Tv, z = Tw . (u, v, 1), P = (u, v, 1) solves k . P = l . P = 0, so with
// J = [[k.x, k.y], [l.x, l.y]] (det q.z) and a = J^-T (gu, gv): dL/dTu = a.x P, dL/dTv = a.y P,
// dL/dTw = (gz - x a.x - y a.y) P. (The reference's dL/dk = l x dL/dq, dL/dl = dL/dq x k is the
// same in exact arithmetic but goes through k.z = x Tw.z - Tu.z and l.z, which cancel in f32:
// 1.4e-2 off on a tilted surfel where this form is 2e-4 off.) Orthographic cameras: M's
// homogeneous row is (0, 0, 1) and Tw the depth row alone, so dL/dTw = gz P.
// With rho = rho2 (low-pass fallback): rho2 = 2 |mean2d - x|^2 gives dL/dmean2d (pixels; the
// reference's dL_dmean2D, nonzero only there) and the centre depth z = Tw.z gets gz. The median
// depth (blend_2dgs: the depth of the last contributor that saw T > 0.5 before its own
// contribution, or the last contributor if T never got there) is that one surfel's depth at
// the pixel: the forward's median contributor (its list position + 1, median_contrib[P]; read,
// not re-derived from the recovered T, which may round across 0.5) adds g = dL/d(median depth)
// to its gz, through the same (u, v) or Tw.z chain (diff-surfel-rasterization's
// dL_dmedian_depth). Piecewise constant elsewhere: no alpha term. absgrad
// sums the on-splat |dL/dTu.z|, |dL/dTv.z| per pixel (the densification signal is built from
// dL/dTu.z, dL/dTv.z as diff-surfel-rasterization does, in project_2dgs_backward).
// Surfel record (KG = 20): mean2d.xy, normal xyz, opacity, colour rgb, dL/dTu, dL/dTv, dL/dTw,
// absgrad.xy (of dL/dTu.z, dL/dTv.z).
#extension GL_KHR_shader_subgroup_basic : require
#extension GL_KHR_shader_subgroup_arithmetic : require
#extension GL_KHR_shader_subgroup_vote : require
#include "lib/wide.glsl"
#include "lib/common.glsl"
#include "lib/frame_params.glsl"
#include "lib/alpha_bound.glsl"
#include "lib/splat.glsl"
#include "lib/records.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(constant_id = SPEC_PIXELS) const uint PIXELS = 1;
layout(constant_id = SPEC_BATCH) const uint BATCH = 256;
layout(constant_id = SPEC_DETERMINISTIC) const uint DETERMINISTIC = 0;
// DETERMINISTIC ? BATCH * (most subgroups per workgroup) * KG : 1 floats.
layout(constant_id = SPEC_PART_SIZE) const uint PART_SIZE = 1;
// 1: per-Gaussian slot ranges (3DGS only; see the header).
layout(constant_id = SPEC_BOUNDS) const uint BOUNDS = 0;
// BOUNDS: pixel slots per tile row where a slot is a row segment (wg < 16 dividing 16), else 1.
layout(constant_id = SPEC_SPR) const uint SPR = 1;

// The record (lib/records.glsl): KG floats per splat. REC_CHANNELS: the gradients of the
// blended channels (colour, or the feature pass's chunk).
#ifdef FEATURE_PASS
// One chunk of CHANNELS feature channels (backward/blend_features_backward*): no depth, alpha,
// normal or distortion channel, nothing but the chunk's colour-like channels.
layout(constant_id = SPEC_CHANNELS) const uint CHANNELS = 8;
const uint CH = CHANNELS;
const uint FEAT = CHANNELS;
// KG = the screen part + CHANNELS (FSURFEL_FEATURES + CHANNELS or FGAUSS_FEATURES + CHANNELS),
// set by the host: a plain specialisation constant sizes the per-splat sums (glslang checks
// constant indices against a spec-constant expression's size as if it were 1).
layout(constant_id = SPEC_RECORD_LEN) const uint KG = FSURFEL_FEATURES + 8u;
#ifdef SURFEL
const uint REC_MEAN2D = FSURFEL_MEAN2D;
const uint REC_OPACITY = FSURFEL_OPACITY;
const uint REC_CHANNELS = FSURFEL_FEATURES;
const uint REC_TU = FSURFEL_TU;
const uint REC_TV = FSURFEL_TV;
const uint REC_TW = FSURFEL_TW;
#else
const uint REC_MEAN2D = FGAUSS_MEAN2D;
const uint REC_CONIC = FGAUSS_CONIC;
const uint REC_OPACITY = FGAUSS_OPACITY;
const uint REC_CHANNELS = FGAUSS_FEATURES;
#endif
#else
const uint CHANNELS = 3u;
#ifdef SURFEL
const uint KG = SURFEL_LEN;
const uint REC_MEAN2D = SURFEL_MEAN2D;
const uint REC_OPACITY = SURFEL_OPACITY;
const uint REC_CHANNELS = SURFEL_RGB;
const uint REC_TU = SURFEL_TU;
const uint REC_TV = SURFEL_TV;
const uint REC_TW = SURFEL_TW;
const uint CH = CHANNELS + 6u; // colours, depth, weight, normal xyz, distortion weight
const uint CH_NORMAL = CHANNELS + 2u;
const uint CH_DIST = CHANNELS + 5u;
const uint FEAT = CHANNELS + 3u; // staged per surfel: colours, normal
#else
const uint KG = GAUSS_LEN;
const uint REC_MEAN2D = GAUSS_MEAN2D;
const uint REC_CONIC = GAUSS_CONIC;
const uint REC_OPACITY = GAUSS_OPACITY;
const uint REC_CHANNELS = GAUSS_RGB;
const uint CH = CHANNELS + 2u; // colours, depth, weight
const uint FEAT = CHANNELS + 1u; // staged per Gaussian: colours, depth
#endif
#endif

layout(std430, set = 0, binding = 0) readonly buffer Params { FrameParams params; };
layout(std430, set = 0, binding = 1) readonly buffer TileRanges { uint tile_ranges[]; };
#ifdef WIDE
WIDE_REF(readonly, IsectGaussianIds, uint)
#define isect_gaussian_ids WIDE_AT(IsectGaussianIds, 2)
#else
layout(std430, set = 0, binding = 2) readonly buffer IsectGaussianIds { uint isect_gaussian_ids[]; };
#endif
layout(std430, set = 0, binding = 3) readonly buffer Means2d { vec2 means2d[]; };
#ifdef SURFEL
#ifdef WIDE
WIDE_REF(readonly, NormalOpacity, vec4)
#define conic_opacity WIDE_AT(NormalOpacity, 4)
#else
layout(std430, set = 0, binding = 4) readonly buffer NormalOpacity { vec4 conic_opacity[]; };
#endif
#ifdef WIDE
WIDE_REF(readonly, Transforms, float)
#define transforms WIDE_AT(Transforms, 5)
#else
layout(std430, set = 0, binding = 5) readonly buffer Transforms { float transforms[]; };
#endif
#else
#ifdef WIDE
WIDE_REF(readonly, ConicOpacity, vec4)
#define conic_opacity WIDE_AT(ConicOpacity, 4)
#else
layout(std430, set = 0, binding = 4) readonly buffer ConicOpacity { vec4 conic_opacity[]; };
#endif
#endif
#ifdef FEATURE_PASS
// The chunk's inputs and outputs after the kind's splat data: features[N * total_channels],
// dL/d(rendered features)[total_channels * P] (channel-major), the per-channel background, and
// the per-splat feature records (float atomics, the CAS loop, or (DETERMINISTIC) per-intersection
// partials reduced by backward_reduce).
#ifdef SURFEL
#define FB 6
#else
#define FB 5
#endif
#ifdef WIDE
WIDE_REF(readonly, Features, float)
#define features WIDE_AT(Features, FB)
#else
layout(std430, set = 0, binding = FB) readonly buffer Features { float features[]; };
#endif
layout(std430, set = 0, binding = FB + 1) readonly buffer NContrib { uint n_contrib[]; };
layout(std430, set = 0, binding = FB + 2) readonly buffer FinalT { float final_t[]; };
layout(std430, set = 0, binding = FB + 3) readonly buffer GradFeatures { float grad_features[]; };
layout(std430, set = 0, binding = FB + 4) readonly buffer FeatureBackground { float feature_background[]; };
#ifdef ATOMIC_FLOAT
#ifdef WIDE
WIDE_REF(, FeatureRecords, float)
#define grad2d WIDE_AT(FeatureRecords, FB + 5)
#else
layout(std430, set = 0, binding = FB + 5) buffer FeatureRecords { float grad2d[]; };
#endif
#else
#ifdef WIDE
WIDE_REF(, FeatureRecords, uint)
#define grad2d WIDE_AT(FeatureRecords, FB + 5)
#else
layout(std430, set = 0, binding = FB + 5) buffer FeatureRecords { uint grad2d[]; };
#endif
#endif
#ifdef WIDE
WIDE_REF(writeonly, IsectPartials, float)
#define isect_partials WIDE_AT(IsectPartials, FB + 6)
#else
layout(std430, set = 0, binding = FB + 6) writeonly buffer IsectPartials { float isect_partials[]; };
#endif
layout(push_constant) uniform Push {
    uint total_channels; // C: channels per splat in features[] and per pixel in grad_features[]
    uint channel_offset; // c0: the chunk's first channel
} pc;
#else
#ifndef SURFEL
layout(std430, set = 0, binding = 5) readonly buffer Depths { float depths[]; };
#endif
#ifdef WIDE
WIDE_REF(readonly, Features, float)
#define features WIDE_AT(Features, 6)
#else
layout(std430, set = 0, binding = 6) readonly buffer Features { float features[]; };
#endif
layout(std430, set = 0, binding = 7) readonly buffer NContrib { uint n_contrib[]; };
layout(std430, set = 0, binding = 8) readonly buffer FinalT { float final_t[]; };
layout(std430, set = 0, binding = 9) readonly buffer GradRgb { float grad_rgb[]; };
layout(std430, set = 0, binding = 10) readonly buffer GradDepth { float grad_depth[]; };
layout(std430, set = 0, binding = 11) readonly buffer GradAlpha { float grad_alpha[]; };
#ifdef ATOMIC_FLOAT
#ifdef WIDE
WIDE_REF(, Grad2d, float)
#define grad2d WIDE_AT(Grad2d, 12)
#else
layout(std430, set = 0, binding = 12) buffer Grad2d { float grad2d[]; };
#endif
#else
#ifdef WIDE
WIDE_REF(, Grad2d, uint)
#define grad2d WIDE_AT(Grad2d, 12)
#else
layout(std430, set = 0, binding = 12) buffer Grad2d { uint grad2d[]; };
#endif
#endif
// The deterministic mode's per-intersection partials (the other modes bind any buffer here).
#ifdef WIDE
WIDE_REF(writeonly, IsectPartials, float)
#define isect_partials WIDE_AT(IsectPartials, 13)
#else
layout(std430, set = 0, binding = 13) writeonly buffer IsectPartials { float isect_partials[]; };
#endif
#ifdef SURFEL
layout(std430, set = 0, binding = 14) readonly buffer SurfelState { vec4 surfel_state[]; };
layout(std430, set = 0, binding = 15) readonly buffer GradNormal { float grad_normal[]; };
layout(std430, set = 0, binding = 16) readonly buffer GradDistortion { float grad_distortion[]; };
layout(std430, set = 0, binding = 17) readonly buffer MedianContrib { uint median_contrib[]; };
layout(std430, set = 0, binding = 18) readonly buffer GradMedianDepth { float grad_median_depth[]; };
// The forward's per-pixel depth sums (z_r, S, W): blend_2dgs's out_depth_sums.
layout(std430, set = 0, binding = 19) readonly buffer DepthSums { float depth_sums[]; };
#else
// The forward's per-pixel depth sums (z_r, S, W): blend's out_depth_sums.
layout(std430, set = 0, binding = 14) readonly buffer DepthSums { float depth_sums[]; };
#endif
layout(push_constant) uniform Push {
    uint flags; // bit 0: grad_depth given, bit 1: grad_alpha given (SURFEL: bit 2 grad_normal,
                // bit 3 grad_distortion, bit 4 grad_median_depth)
} pc;
#endif

const uint TILE_PIXELS = TILE * TILE;

shared vec2 s_xy[BATCH];
shared vec4 s_conic_opacity[BATCH];
shared float s_feat[BATCH * FEAT];
#ifdef SURFEL
shared vec3 s_tu[BATCH];
shared vec3 s_tv[BATCH];
shared vec3 s_tw[BATCH];
#endif
shared float s_part[PART_SIZE];
#ifndef SURFEL
// BOUNDS: the Gaussian's slots (alpha_slots).
shared uint s_slots[BATCH];
#endif
shared uint s_max_last;

void add_grad(uint idx, float v) {
#ifdef ATOMIC_FLOAT
    atomicAdd(grad2d[idx], v);
#else
    uint old = grad2d[idx];
    for (;;) {
        const uint assumed = old;
        old = atomicCompSwap(grad2d[idx], assumed, floatBitsToUint(uintBitsToFloat(assumed) + v));
        if (old == assumed) break;
    }
#endif
}

// The deterministic mode's row of partials.
void write_partial(uint idx, float v) {
    isect_partials[idx] = v;
}

void main() {
    const uint wg = gl_WorkGroupSize.x;
    const uint lid = gl_LocalInvocationID.x;
    const uint width = params.image.x, height = params.image.y;
    const uvec2 tile_xy = gl_WorkGroupID.xy;
    const uint tile = tile_xy.y * params.image.z + tile_xy.x;
    const uint start = tile_ranges[2 * tile];
#ifdef FEATURE_PASS
    const bool has_depth = false;
    const uint pixel_count = width * height;
#else
    const bool has_depth = (pc.flags & 1u) != 0u;
    const bool has_alpha = (pc.flags & 2u) != 0u;
    const vec3 bg = params.background.xyz;
#endif
#ifdef SURFEL
#ifndef FEATURE_PASS
    const bool has_normal = (pc.flags & 4u) != 0u;
    const bool has_dist = (pc.flags & 8u) != 0u;
    const bool has_median = (pc.flags & 16u) != 0u;
#endif
    const float near = params.clip.x;
    const bool orthographic = params.modes.z == CAMERA_ORTHOGRAPHIC;
    vec4 dstate[PIXELS]; // final A, M1, M2 (of m - m0), m0
    float g_dist[PIXELS];
    uint median_at[PIXELS]; // list position + 1 of the median contributor (0: none / no gradient)
    float g_median[PIXELS];
#endif

    vec2 centre[PIXELS];
    uint last[PIXELS];
    float T[PIXELS];
    float T_final[PIXELS];
    float g[PIXELS * CH];   // per-channel gradient of the pixel
    float acc[PIXELS * CH]; // blend of what lies behind the current Gaussian
    float prev_f[PIXELS * CH];
    float prev_alpha[PIXELS];
    float bg_dot[PIXELS];
    float g_depth[PIXELS];
    float z_ref[PIXELS];
    float s_rel[PIXELS]; // sum w (z - z_ref), from the forward
    float w_sum[PIXELS]; // sum w, from the forward
    uint my_max = 0u;
    for (uint k = 0; k < PIXELS; ++k) {
        const uint p = lid + k * wg;
        const uvec2 px = tile_xy * TILE + uvec2(p % TILE, p / TILE);
        const bool inside = p < TILE_PIXELS && px.x < width && px.y < height;
        const uint idx = px.y * width + px.x;
        centre[k] = vec2(px) + 0.5;
        last[k] = inside ? n_contrib[idx] : 0u;
        T_final[k] = inside ? final_t[idx] : 1.0;
        T[k] = T_final[k];
        prev_alpha[k] = 0.0;
        bg_dot[k] = 0.0;
        g_depth[k] = 0.0;
        z_ref[k] = 0.0;
        s_rel[k] = 0.0;
        w_sum[k] = 0.0;
        for (uint c = 0; c < CH; ++c) {
            g[k * CH + c] = 0.0;
            acc[k * CH + c] = 0.0;
            prev_f[k * CH + c] = 0.0;
        }
#ifdef SURFEL
        dstate[k] = vec4(0.0);
        g_dist[k] = 0.0;
        median_at[k] = 0u;
        g_median[k] = 0.0;
#endif
        if (last[k] == 0u) continue;
#ifdef FEATURE_PASS
        for (uint c = 0; c < CHANNELS; ++c) {
            const uint chan = pc.channel_offset + c;
            if (chan >= pc.total_channels) continue;
            g[k * CH + c] = grad_features[chan * pixel_count + idx];
            bg_dot[k] += feature_background[chan] * g[k * CH + c];
        }
#else
        for (uint c = 0; c < CHANNELS; ++c) {
            g[k * CH + c] = grad_rgb[idx * CHANNELS + c];
            bg_dot[k] += bg[c] * g[k * CH + c];
        }
        if (has_depth) {
            g_depth[k] = grad_depth[idx];
            z_ref[k] = depth_sums[3u * idx];
            s_rel[k] = depth_sums[3u * idx + 1u];
            w_sum[k] = depth_sums[3u * idx + 2u];
        }
        if (has_alpha) g[k * CH + CHANNELS + 1u] = grad_alpha[idx];
#endif
#if defined(SURFEL) && !defined(FEATURE_PASS)
        if (has_normal) {
            for (uint c = 0; c < 3u; ++c) g[k * CH + CH_NORMAL + c] = grad_normal[idx * 3u + c];
        }
        if (has_dist) {
            g_dist[k] = grad_distortion[idx];
            g[k * CH + CH_DIST] = g_dist[k];
            dstate[k] = surfel_state[idx];
        }
        if (has_median) {
            median_at[k] = median_contrib[idx];
            g_median[k] = grad_median_depth[idx];
        }
#endif
        my_max = max(my_max, last[k]);
    }
    if (lid == 0) s_max_last = 0u;
    barrier();
    const uint sg_max = subgroupMax(my_max);
    if (subgroupElect()) atomicMax(s_max_last, sg_max);
    barrier();
    const uint max_last = s_max_last; // uniform

    const uint rounds = (max_last + BATCH - 1) / BATCH;
#ifndef FEATURE_PASS
    if (has_depth) {
        for (uint k = 0; k < PIXELS; ++k) {
            if (w_sum[k] > 0.0) {
                g[k * CH + CHANNELS] = g_depth[k] / w_sum[k];
                g[k * CH + CHANNELS + 1u] -= g_depth[k] * (s_rel[k] / w_sum[k]) / w_sum[k];
            }
        }
    }
#endif
    for (uint rr = rounds; rr > 0u; --rr) {
        const uint r = rr - 1u;
        const uint base = start + r * BATCH;
        const uint count = min(BATCH, max_last - r * BATCH);
        for (uint l = lid; l < count; l += wg) {
            const uint gid = isect_gaussian_ids[base + l];
            s_xy[l] = means2d[gid];
            s_conic_opacity[l] = conic_opacity[gid];
#ifdef FEATURE_PASS
            for (uint c = 0; c < CHANNELS; ++c) {
                const uint chan = pc.channel_offset + c;
                s_feat[l * FEAT + c] = chan < pc.total_channels ? features[gid * pc.total_channels + chan] : 0.0;
            }
#else
            for (uint c = 0; c < CHANNELS; ++c) s_feat[l * FEAT + c] = features[gid * CHANNELS + c];
#endif
#ifdef SURFEL
            s_tu[l] = vec3(transforms[9 * gid], transforms[9 * gid + 1], transforms[9 * gid + 2]);
            s_tv[l] = vec3(transforms[9 * gid + 3], transforms[9 * gid + 4], transforms[9 * gid + 5]);
            s_tw[l] = vec3(transforms[9 * gid + 6], transforms[9 * gid + 7], transforms[9 * gid + 8]);
#ifndef FEATURE_PASS
            for (uint c = 0; c < 3u; ++c) s_feat[l * FEAT + CHANNELS + c] = conic_opacity[gid][c];
#endif
#else
#ifndef FEATURE_PASS
            s_feat[l * FEAT + CHANNELS] = depths[gid];
#endif
            if (BOUNDS != 0u) {
                const vec2 h = alpha_half_extent(s_conic_opacity[l]);
                s_slots[l] = alpha_slots(s_xy[l], h, vec2(tile_xy * TILE), wg, SPR, PIXELS);
            }
#endif
        }
        barrier();
        for (uint jj = count; jj > 0u; --jj) {
            const uint j = jj - 1u;
            const uint position = r * BATCH + j; // 0-based position in the tile's list
            const vec2 xy = s_xy[j];
            const vec4 co = s_conic_opacity[j];
#ifdef SURFEL
            const vec3 tu = s_tu[j], tv = s_tv[j], tw = s_tw[j];
#endif
            float f[CH];
            for (uint c = 0; c < CHANNELS; ++c) f[c] = s_feat[j * FEAT + c];
#ifndef FEATURE_PASS
            f[CHANNELS + 1u] = 1.0;
#ifdef SURFEL
            for (uint c = 0; c < 3u; ++c) f[CH_NORMAL + c] = s_feat[j * FEAT + CHANNELS + c];
#else
            f[CHANNELS] = s_feat[j * FEAT + CHANNELS];
#endif
#endif
            float sums[KG];
            for (uint q = 0; q < KG; ++q) sums[q] = 0.0;
            bool touched = false;
            // The Gaussian's slots (uniform); without BOUNDS every slot, constant bounds (SPR 1).
            // Every slot k is tested, in a loop of constant bounds (alpha_bound.glsl's slot_in_walk).
#ifdef SURFEL
            const bool walk = false;
            const uint slots = 0u;
#else
            const bool walk = BOUNDS != 0u;
            const uint slots = walk ? s_slots[j] : 0u;
#endif
            for (uint k = 0u; k < PIXELS; ++k) {
                if ((walk && !slot_in_walk(k, slots, SPR)) || position >= last[k]) continue;
                const vec2 d = xy - centre[k];
#ifdef SURFEL
                // The forward's evaluation (lib/splat.glsl, as blend_2dgs.comp).
                SurfelHit hit;
                if (!surfel_hit(centre[k], d, tu, tv, tw, orthographic, near, hit)) continue;
                const vec3 kk = hit.k, ll = hit.l;
                const vec2 uv = hit.uv;
                const bool on_splat = hit.on_splat;
                const float depth = hit.depth;
                const float G = exp(-0.5 * hit.rho);
                const float alpha = splat_alpha(co.w, G);
                if (alpha < ALPHA_MIN) continue;
#ifndef FEATURE_PASS
                f[CHANNELS] = depth;
                // m relative to the forward's m0, as the final sums.
                const float m = distortion_m(depth) - dstate[k].w;
                f[CH_DIST] = m * m * dstate[k].x - 2.0 * m * dstate[k].y + dstate[k].z;
#endif
#else
                // The forward's evaluation (lib/splat.glsl, as blend.comp).
                const float power = gaussian_power(co, d);
                if (power > 0.0) continue;
                const float G = exp(power);
                const float alpha = splat_alpha(co.w, G);
                if (alpha < ALPHA_MIN) continue;
#endif
                touched = true;
                T[k] = T[k] / (1.0 - alpha);
                const float w = alpha * T[k];
                float dl_dalpha = 0.0;
                for (uint c = 0; c < CH; ++c) {
                    const uint o = k * CH + c;
                    const float fc = c == CHANNELS ? f[c] - z_ref[k] : f[c];
                    acc[o] = prev_alpha[k] * prev_f[o] + (1.0 - prev_alpha[k]) * acc[o];
                    prev_f[o] = fc;
                    dl_dalpha += (fc - acc[o]) * g[o];
                }
                dl_dalpha *= T[k];
                dl_dalpha -= T_final[k] / (1.0 - alpha) * bg_dot[k];
                prev_alpha[k] = alpha;
                for (uint c = 0; c < CHANNELS; ++c) sums[REC_CHANNELS + c] += w * g[k * CH + c];
                const float dl_dg = co.w * dl_dalpha;
                sums[REC_OPACITY] += G * dl_dalpha;
#ifdef SURFEL
#ifdef FEATURE_PASS
                const float gz = 0.0; // no depth-dependent channel
#else
                for (uint c = 0; c < 3u; ++c) sums[SURFEL_NORMAL + c] += w * g[k * CH + CH_NORMAL + c];
                float gz = w * g[k * CH + CHANNELS];
                gz += g_dist[k] * 2.0 * w * (m * dstate[k].x - dstate[k].y) * DISTORTION_M_SCALE * DISTORTION_NEAR /
                      (depth * depth);
                if (position + 1u == median_at[k]) gz += g_median[k];
#endif
                const float dl_drho = -0.5 * G * dl_dg;
                if (on_splat) {
                    const float gu = 2.0 * uv.x * dl_drho + gz * tw.x;
                    const float gv = 2.0 * uv.y * dl_drho + gz * tw.y;
                    // (u, v, 1) = P solves k . P = 0, l . P = 0: with J = [[k.x, k.y], [l.x, l.y]]
                    // (det J = q.z) and a = J^-T (gu, gv), dL/dTu = a.x P, dL/dTv = a.y P,
                    // dL/dTw = -(x a.x + y a.y) P (+ the depth term); the same as
                    // dL/dk = l x dL/dq, dL/dl = dL/dq x k, without k.z and l.z.
                    const vec2 a = vec2(ll.y * gu - ll.x * gv, kk.x * gv - kk.y * gu) / hit.q.z;
                    const vec3 P = vec3(uv, 1.0);
                    // Orthographic: Tw is the depth row alone (the homogeneous row is constant).
                    const vec3 gtw = (orthographic ? gz : gz - centre[k].x * a.x - centre[k].y * a.y) * P;
                    for (uint c = 0; c < 3u; ++c) {
                        sums[REC_TU + c] += a.x * P[c];
                        sums[REC_TV + c] += a.y * P[c];
                        sums[REC_TW + c] += gtw[c];
                    }
#ifndef FEATURE_PASS
                    // absgrad: per-pixel |dL/dTu.z|, |dL/dTv.z| (P.z = 1), the densification
                    // signal's components (project_2dgs_backward).
                    sums[SURFEL_ABSGRAD] += abs(a.x);
                    sums[SURFEL_ABSGRAD + 1u] += abs(a.y);
#endif
                } else {
                    const vec2 gm = 2.0 * FILTER_INV_SQUARE * dl_drho * d;
                    sums[REC_MEAN2D] += gm.x;
                    sums[REC_MEAN2D + 1u] += gm.y;
                    sums[REC_TW + 2u] += gz; // dL/dTw.z: the centre depth
                }
#else
#ifndef FEATURE_PASS
                sums[GAUSS_DEPTH] += w * g[k * CH + CHANNELS];
#endif
                const float gdx = G * d.x, gdy = G * d.y;
                const float gmx = dl_dg * (-gdx * co.x - gdy * co.y);
                const float gmy = dl_dg * (-gdy * co.z - gdx * co.y);
                sums[REC_MEAN2D] += gmx;
                sums[REC_MEAN2D + 1u] += gmy;
                sums[REC_CONIC] += -0.5 * gdx * d.x * dl_dg;
                sums[REC_CONIC + 1u] += -gdx * d.y * dl_dg;
                sums[REC_CONIC + 2u] += -0.5 * gdy * d.y * dl_dg;
#ifndef FEATURE_PASS
                sums[GAUSS_ABSGRAD] += abs(gmx);
                sums[GAUSS_ABSGRAD + 1u] += abs(gmy);
#endif
#endif
            }
            if (DETERMINISTIC != 0u) {
                // Every subgroup writes its row (zeros if untouched): the fixed-order sum below
                // reads all of them.
                for (uint q = 0; q < KG; ++q) {
                    const float s = subgroupAdd(sums[q]);
                    if (subgroupElect()) s_part[(j * gl_NumSubgroups + gl_SubgroupID) * KG + q] = s;
                }
            } else if (subgroupAny(touched)) {
                const uint gid = isect_gaussian_ids[base + j];
                for (uint q = 0; q < KG; ++q) {
                    const float s = subgroupAdd(sums[q]);
                    if (subgroupElect() && s != 0.0) add_grad(gid * KG + q, s);
                }
            }
        }
        if (DETERMINISTIC != 0u) {
            barrier();
            for (uint l = lid; l < count * KG; l += wg) {
                const uint j = l / KG, q = l % KG;
                float s = 0.0;
                for (uint sg = 0; sg < gl_NumSubgroups; ++sg) s += s_part[(j * gl_NumSubgroups + sg) * KG + q];
                write_partial((base + j) * KG + q, s);
            }
        }
        barrier();
    }
}
