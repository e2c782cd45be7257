#version 460
// project_2dgs_backward: surfel screen-space gradients -> centre, log scales, quaternion,
// opacity logit, and the densification accumulators. One invocation per surfel; runs after
// sh_backward (KG = 20), which wrote the view-direction term of grad_means.
// Reads  params, means[3N], log_scales[3N], quats[4N], normal_opacity[4N] (the forward's
//        camera-facing normal and sigmoid opacity), radii[N] (project_2dgs's screen radius,
//        ceil(max(box half extent, 3 sqrt(1/2))); 0 = culled, as tiles_touched),
//        transforms[9N] (rows Tu, Tv, Tw, for the box centre), grad2d[N * 20] (mean2d.xy in
//        pixels, normal xyz, opacity, rgb, dL/dTu, dL/dTv, dL/dTw, absgrad.xy; the record of
//        blend_2dgs_backward), grad_means[3N].
// Writes grad_means[3N] += the projection terms, grad_log_scales[3N] (the third, ignored by the
//        forward, is 0), grad_quats[4N], grad_opacity_logits[N] (all 0 for culled surfels:
//        overwritten, no zeroing needed); for visible ones grad2d_accum[N] +=
//        |(dL/dTu.z, dL/dTv.z) Tw.z (W, H) / 2| (diff-surfel-rasterization's densification
//        gradient, Inria's NDC units) and absgrad_accum[N] += the same of the per-pixel absolute
//        sums (absgrad.xy), visible_count[N] += 1, max_radii[N] = max(max_radii, radii)
//        (Inria's max_radii2D, as project_backward, for the max-screen-size pruning).
// Chain (the forward of project_2dgs.comp): mean2d is the 3 sigma box centre
// c = (sum t Tu Tw, sum t Tv Tw) / d, d = sum t Tw^2, t = (9, 9, -1) (diff-surfel-rasterization's
// computeCenter, with this forward's t): dL/dTu += gx t Tw / d, dL/dTv += gy t Tw / d,
// dL/dTw += t (gx Tu + gy Tv) / d - 2 (gx c.x + gy c.y) t Tw / d. Then Tu = (fx t_u.x + cx t_u.z,
// fx t_v.x + cx t_v.z, fx p.x + cx p.z), Tv likewise with fy, cy, Tw = (t_u.z, t_v.z, p.z) give
// dL/dt_u, dL/dt_v, dL/dp; t_u = s_u W R0, t_v = s_v W R1, the normal = sign W R2 (sign: the
// forward's facing flip), p = W mean + t. R is from the normalised quaternion (as
// project_backward), s = exp(log scales), opacity = sigmoid(logit). Orthographic cameras
// (project_2dgs.comp): the box centre is (Tu.z, Tv.z) and Tu, Tv carry no cx, cy terms.
#include "lib/wide.glsl"
#include "lib/common.glsl"
#include "lib/camera.glsl"
#include "lib/quat.glsl"
#include "lib/records.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;

layout(std430, set = 0, binding = 0) readonly buffer Params { FrameParams params; };
#ifdef WIDE
WIDE_REF(readonly, Means, float)
#define means WIDE_AT(Means, 1)
#else
layout(std430, set = 0, binding = 1) readonly buffer Means { float means[]; };
#endif
#ifdef WIDE
WIDE_REF(readonly, LogScales, float)
#define log_scales WIDE_AT(LogScales, 2)
#else
layout(std430, set = 0, binding = 2) readonly buffer LogScales { float log_scales[]; };
#endif
#ifdef WIDE
WIDE_REF(readonly, Quats, float)
#define quats WIDE_AT(Quats, 3)
#else
layout(std430, set = 0, binding = 3) readonly buffer Quats { float quats[]; };
#endif
// The same bindings as project_backward for the same buffers (only 4 and 6 differ).
#ifdef WIDE
WIDE_REF(readonly, NormalOpacity, vec4)
#define normal_opacity WIDE_AT(NormalOpacity, 4)
#else
layout(std430, set = 0, binding = 4) readonly buffer NormalOpacity { vec4 normal_opacity[]; };
#endif
layout(std430, set = 0, binding = 5) readonly buffer Radii { uint radii[]; };
#ifdef WIDE
WIDE_REF(readonly, Transforms, float)
#define transforms WIDE_AT(Transforms, 6)
#else
layout(std430, set = 0, binding = 6) readonly buffer Transforms { float transforms[]; };
#endif
#ifdef WIDE
WIDE_REF(readonly, Grad2d, float)
#define grad2d WIDE_AT(Grad2d, 7)
#else
layout(std430, set = 0, binding = 7) readonly buffer Grad2d { float grad2d[]; };
#endif
#ifdef WIDE
WIDE_REF(, GradMeans, float)
#define grad_means WIDE_AT(GradMeans, 8)
#else
layout(std430, set = 0, binding = 8) buffer GradMeans { float grad_means[]; };
#endif
#ifdef WIDE
WIDE_REF(writeonly, GradLogScales, float)
#define grad_log_scales WIDE_AT(GradLogScales, 9)
#else
layout(std430, set = 0, binding = 9) writeonly buffer GradLogScales { float grad_log_scales[]; };
#endif
#ifdef WIDE
WIDE_REF(writeonly, GradQuats, float)
#define grad_quats WIDE_AT(GradQuats, 10)
#else
layout(std430, set = 0, binding = 10) writeonly buffer GradQuats { float grad_quats[]; };
#endif
layout(std430, set = 0, binding = 11) writeonly buffer GradOpacityLogits { float grad_opacity_logits[]; };
layout(std430, set = 0, binding = 12) buffer Grad2dAccum { float grad2d_accum[]; };
layout(std430, set = 0, binding = 13) buffer AbsgradAccum { float absgrad_accum[]; };
layout(std430, set = 0, binding = 14) buffer VisibleCount { uint visible_count[]; };
layout(std430, set = 0, binding = 15) buffer MaxRadii { float max_radii[]; };
// A nonzero step_gate (the training step's gate, glsl/train/step_gate.comp: the frame overflowed its
// intersection capacity or the loss is not finite) skips the whole pass, accumulators included.
layout(std430, set = 0, binding = 16) readonly buffer StepGate { uint step_gate; };

const uint KG = SURFEL_LEN;
const vec3 TT = vec3(9.0, 9.0, -1.0); // (cutoff^2, cutoff^2, -1)

void main() {
    const uint i = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (i >= params.counts.x || step_gate != 0u) return;
    if (radii[i] == 0u) {
        for (uint c = 0; c < 3; ++c) grad_log_scales[3 * i + c] = 0.0;
        for (uint c = 0; c < 4; ++c) grad_quats[4 * i + c] = 0.0;
        grad_opacity_logits[i] = 0.0;
        return;
    }
    float gr[KG];
    for (uint c = 0; c < KG; ++c) gr[c] = grad2d[i * KG + c];
    const vec3 Tu = vec3(transforms[9 * i], transforms[9 * i + 1], transforms[9 * i + 2]);
    const vec3 Tv = vec3(transforms[9 * i + 3], transforms[9 * i + 4], transforms[9 * i + 5]);
    const vec3 Tw = vec3(transforms[9 * i + 6], transforms[9 * i + 7], transforms[9 * i + 8]);
    vec3 gTu = vec3(gr[SURFEL_TU], gr[SURFEL_TU + 1u], gr[SURFEL_TU + 2u]);
    vec3 gTv = vec3(gr[SURFEL_TV], gr[SURFEL_TV + 1u], gr[SURFEL_TV + 2u]);
    vec3 gTw = vec3(gr[SURFEL_TW], gr[SURFEL_TW + 1u], gr[SURFEL_TW + 2u]);

    const bool orthographic = params.modes.z == CAMERA_ORTHOGRAPHIC;
    const vec2 gm = vec2(gr[SURFEL_MEAN2D], gr[SURFEL_MEAN2D + 1u]);
    const float fx = params.focal.x, fy = params.focal.y, cx = params.focal.z, cy = params.focal.w;
    vec3 g_tu, g_tv, g_p;
    if (orthographic) {
        // Box centre (Tu.z, Tv.z); Tu = (fx t_u.x, fx t_v.x, fx p.x + cx), Tv likewise, Tw the
        // depth row (t_u.z, t_v.z, p.z).
        gTu.z += gm.x;
        gTv.z += gm.y;
        g_tu = vec3(fx * gTu.x, fy * gTv.x, gTw.x);
        g_tv = vec3(fx * gTu.y, fy * gTv.y, gTw.y);
        g_p = vec3(fx * gTu.z, fy * gTv.z, gTw.z);
    } else {
        // Box centre -> transform rows.
        const float d = dot(TT * Tw, Tw);
        const vec2 c2 = vec2(dot(TT * Tu, Tw), dot(TT * Tv, Tw)) / d;
        gTu += gm.x * TT * Tw / d;
        gTv += gm.y * TT * Tw / d;
        gTw += TT * (gm.x * Tu + gm.y * Tv) / d - 2.0 * dot(gm, c2) * TT * Tw / d;

        // Rows -> camera-space tangents and centre.
        g_tu = vec3(fx * gTu.x, fy * gTv.x, cx * gTu.x + cy * gTv.x + gTw.x);
        g_tv = vec3(fx * gTu.y, fy * gTv.y, cx * gTu.y + cy * gTv.y + gTw.y);
        g_p = vec3(fx * gTu.z, fy * gTv.z, cx * gTu.z + cy * gTv.z + gTw.z);
    }

    const vec3 mean = vec3(means[3 * i], means[3 * i + 1], means[3 * i + 2]);
    const vec2 s = exp(vec2(log_scales[3 * i], log_scales[3 * i + 1]));
    const vec4 q_raw = vec4(quats[4 * i], quats[4 * i + 1], quats[4 * i + 2], quats[4 * i + 3]);
    const vec4 no = normal_opacity[i];
    const mat3 W = camera_rotation(params.w2c_row0, params.w2c_row1, params.w2c_row2);
    const vec3 p = W * mean + vec3(params.w2c_row0.w, params.w2c_row1.w, params.w2c_row2.w);
    const float q_max = quat_max_abs(q_raw);
    const float q_len = length(q_raw / q_max);
    const vec4 q = (q_raw / q_max) / q_len;
    const float q_norm = q_len * q_max;
    const mat3 R = rotation_from_unit_quat(q);
    // The forward flipped n = W R2 to face the camera; the stored normal tells which way.
    const vec3 n = W * R[2];
    const float sign = dot(n, no.xyz) < 0.0 ? -1.0 : 1.0;
    const vec3 g_n = sign * vec3(gr[SURFEL_NORMAL], gr[SURFEL_NORMAL + 1u], gr[SURFEL_NORMAL + 2u]);

    const mat3 Wt = transpose(W);
    const vec3 gR0 = s.x * (Wt * g_tu);
    const vec3 gR1 = s.y * (Wt * g_tv);
    const vec3 gR2 = Wt * g_n;
    const vec2 g_log = vec2(dot(W * R[0], g_tu) * s.x, dot(W * R[1], g_tv) * s.y);
    // Column k of dL/dR is gRk.
    const vec4 gq = quat_backward(q, q_norm, mat3(gR0, gR1, gR2));
    const vec3 gmean = Wt * g_p;

    for (uint c = 0; c < 3; ++c) grad_means[3 * i + c] += gmean[c];
    grad_log_scales[3 * i] = g_log.x;
    grad_log_scales[3 * i + 1] = g_log.y;
    grad_log_scales[3 * i + 2] = 0.0;
    for (uint c = 0; c < 4; ++c) grad_quats[4 * i + c] = gq[c];
    grad_opacity_logits[i] = gr[SURFEL_OPACITY] * no.w * (1.0 - no.w);

    // Densification signal (diff-surfel-rasterization's "hack ... to ndc"): the blend's
    // dL/dTu.z, dL/dTv.z times the depth Tw.z is dL/d(centre pixel) for the splat moved parallel
    // to the image plane (Tu.z = x z); times (W/2, H/2) as Inria's NDC units, so 2DGS's 2e-4
    // threshold applies as in 3DGS. The low-pass gradient gm is not part of it (as there).
    // (Orthographic: the centre pixel is Tu.z itself, no depth factor.)
    const vec2 ndc = 0.5 * vec2(params.image.xy) * (orthographic ? 1.0 : Tw.z);
    grad2d_accum[i] += length(vec2(gr[SURFEL_TU + 2u], gr[SURFEL_TV + 2u]) * ndc);
    absgrad_accum[i] += length(vec2(gr[SURFEL_ABSGRAD], gr[SURFEL_ABSGRAD + 1u]) * ndc);
    visible_count[i] += 1u;
    max_radii[i] = max(max_radii[i], float(radii[i]));
}
