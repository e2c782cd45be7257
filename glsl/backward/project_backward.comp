#version 460
// project_backward: screen-space gradients -> 3D mean, log-scales, quaternion, opacity logit,
// and the densification accumulators. One invocation per Gaussian; runs after sh_backward.
// Reads  params, means[3N], log_scales[3N], quats[4N], conic_opacity[4N] (the forward's conic
//        and sigmoid opacity), tiles_touched[N] (0 = culled), grad2d[N * 12] (mean2d.xy in
//        pixels, conic a b c, opacity, rgb, depth, absgrad.xy), grad_means[3N] (sh_backward's
//        view-direction term).
// Writes grad_means[3N] += the projection terms, grad_log_scales[3N], grad_quats[4N],
//        grad_opacity_logits[N] (all 0 for culled Gaussians: overwritten, no zeroing needed);
//        for visible ones (radius > 0, Inria's visibility filter) grad2d_accum[N] +=
//        |dL/dmean2d| and absgrad_accum[N] += |absgrad|, both in Inria's NDC units (pixels x
//        (W/2, H/2)), so the 2e-4 densification threshold applies, visible_count[N] += 1, and
//        max_radii[N] = max(max_radii, radii) (Inria's max_radii2D: the largest screen radius
//        in pixels over the steps since the last reset; radii[N] from project).
// Chain (the forward of project.comp): p = W m + t; mean2d = (fx x/z + cx, fy y/z + cy);
// cov = M M^T + 0.3 I with M = T R S, T = J W, J = [[fx/z, 0, -fx tx/z^2], [0, fy/z,
// -fy ty/z^2]], tx = clamp(x/z, +-1.3 tan) z. conic = cov^-1: dL/dcov = -Q G Q with G the
// symmetric gradient of the conic matrix Q (the off-diagonal scalar b appears twice, so G_01 =
// dL/db / 2); dL/dM = 2 dL/dcov M. Where x/z is clamped, tx = +-lim z, so J02 = -+fx lim / z
// depends on z alone: x gets no gradient through tx (as Inria) and z gets the exact derivative
// fx lim / z^2 (Inria's code applies 2 fx tx / z^3 there, which is not the derivative of its
// forward). R is from the normalised quaternion: dL/dq = (g - q_n (q_n . g)) / |q|; scales are
// exp(log-scales); opacity = sigmoid(logit): dL/dlogit = dL/do o (1 - o).
// Orthographic and fisheye cameras (params.modes.z): T = J W with the projection's exact
// Jacobian J (orthographic: constant; fisheye: lib/camera.glsl's fisheye_jacobian_backward
// gives dL/dp through J), and dL/dp += J^T dL/dmean2d.
// Antialiased mode (params.modes.x = 1): the blend's opacity is o' = sigmoid(logit) k with
// k = sqrt(det(cov - h I) / det(cov)) = sqrt(det(I - h Q)) = sqrt(1 - h (Qa + Qc) + h^2 det Q)
// (h the low-pass, Q the forward's conic). dL/dlogit = dL/do' k o (1 - o); dL/dk = dL/do' o
// reaches the conic through d(k^2)/dQ = (h^2 Qc - h, -2 h^2 Qb, h^2 Qa - h) / (2 k) and then the
// covariance chain above (k = 0: no gradient, the ratio is clamped there). k is recomputed from
// this pass's M exactly as project.comp computes it; o from the opacity logit (binding 16).
// Mip-Splatting's 3D filter (params.modes.y = 1, filter_3d bound at 17): the covariance chain
// runs on the smoothed scales e_k = sqrt(s_k^2 + f^2), so dL/dlog s_k = (dL/dlog e_k)(s_k^2 /
// e_k^2); the opacity factor F = prod s_k / e_k adds dL/do' o k F f^2 / e_k^2 to each
// log-scale, and multiplies the logit's and k's gradients (o' = o F k). The filter itself is
// not trained.
#include "lib/wide.glsl"
#include "lib/common.glsl"
#include "lib/frame_params.glsl"
#include "lib/quat.glsl"
#include "lib/compensated.glsl"
#include "lib/records.glsl"
#include "lib/camera.glsl"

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
// The same bindings as project_2dgs_backward for the same buffers (only 4 and 6 differ).
#ifdef WIDE
WIDE_REF(readonly, ConicOpacity, vec4)
#define conic_opacity WIDE_AT(ConicOpacity, 4)
#else
layout(std430, set = 0, binding = 4) readonly buffer ConicOpacity { vec4 conic_opacity[]; };
#endif
layout(std430, set = 0, binding = 5) readonly buffer Radii { uint radii[]; };
layout(std430, set = 0, binding = 6) readonly buffer TilesTouched { uint tiles_touched[]; };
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
layout(std430, set = 0, binding = 16) readonly buffer OpacityLogits { float opacity_logits[]; };
// Read only when params.modes.y = 1 (otherwise any buffer is bound).
layout(std430, set = 0, binding = 17) readonly buffer Filter3d { float filter_3d[]; };
// A nonzero step_gate (the training step's gate, glsl/train/step_gate.comp: the frame overflowed its
// intersection capacity or the loss is not finite) skips the whole pass, accumulators included.
layout(std430, set = 0, binding = 18) readonly buffer StepGate { uint step_gate; };

const uint KG = GAUSS_LEN;

void main() {
    const uint i = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (i >= params.counts.x || step_gate != 0u) return;
    if (tiles_touched[i] == 0u) {
        for (uint c = 0; c < 3; ++c) grad_log_scales[3 * i + c] = 0.0;
        for (uint c = 0; c < 4; ++c) grad_quats[4 * i + c] = 0.0;
        grad_opacity_logits[i] = 0.0;
        return;
    }
    const float gr[KG] = float[KG](grad2d[i * KG], grad2d[i * KG + 1], grad2d[i * KG + 2], grad2d[i * KG + 3],
                                   grad2d[i * KG + 4], grad2d[i * KG + 5], grad2d[i * KG + 6], grad2d[i * KG + 7],
                                   grad2d[i * KG + 8], grad2d[i * KG + 9], grad2d[i * KG + 10], grad2d[i * KG + 11]);
    const vec3 mean = vec3(means[3 * i], means[3 * i + 1], means[3 * i + 2]);
    const vec3 s_raw = exp(vec3(log_scales[3 * i], log_scales[3 * i + 1], log_scales[3 * i + 2]));
    vec3 s = s_raw;
    float filter_factor = 1.0;
    vec3 filter_share = vec3(0.0); // f^2 / e_k^2
    vec3 scale_share = vec3(1.0);  // s_k^2 / e_k^2 (= 1 - filter_share, without the cancellation)
    const float f = params.modes.y != 0u ? filter_3d[i] : 0.0;
    if (f != 0.0) {
        const vec3 smoothed = sqrt(s_raw * s_raw + f * f);
        filter_factor = (s_raw.x / smoothed.x) * (s_raw.y / smoothed.y) * (s_raw.z / smoothed.z);
        filter_share = (f * f) / (smoothed * smoothed);
        scale_share = (s_raw * s_raw) / (smoothed * smoothed);
        s = smoothed;
    }
    const vec4 q_raw = vec4(quats[4 * i], quats[4 * i + 1], quats[4 * i + 2], quats[4 * i + 3]);
    const vec4 co = conic_opacity[i];

    const vec3 w0 = params.w2c_row0.xyz, w1 = params.w2c_row1.xyz, w2 = params.w2c_row2.xyz;
    const vec3 p = vec3(dot(w0, mean) + params.w2c_row0.w, dot(w1, mean) + params.w2c_row1.w,
                        dot(w2, mean) + params.w2c_row2.w);
    const float q_max = quat_max_abs(q_raw);
    const float q_len = length(q_raw / q_max);
    const vec4 q = (q_raw / q_max) / q_len;
    const float q_norm = q_len * q_max;
    const mat3 R = rotation_from_unit_quat(q);
    const mat3 RS = mat3(R[0] * s.x, R[1] * s.y, R[2] * s.z); // columns R[:, k] s_k

    const float fx = params.focal.x, fy = params.focal.y;
    const uint camera_model = params.modes.z;
    const float lim_x = params.clip.y, lim_y = params.clip.z;
    const float rz = 1.0 / p.z, rz2 = rz * rz;
    const float ux = p.x * rz, uy = p.y * rz;
    const bool clamp_x = ux < -lim_x || ux > lim_x;
    const bool clamp_y = uy < -lim_y || uy > lim_y;
    const float sx = clamp_x ? clamp(ux, -lim_x, lim_x) : ux; // tx / z
    const float sy = clamp_y ? clamp(uy, -lim_y, lim_y) : uy;
    // The projection's Jacobian rows (pinhole: the clamped EWA J; others: the exact one).
    vec3 j0 = vec3(fx * rz, 0.0, -fx * sx * rz), j1 = vec3(0.0, fy * rz, -fy * sy * rz);
    FisheyeTerms ft;
    if (camera_model == CAMERA_ORTHOGRAPHIC) {
        j0 = vec3(fx, 0.0, 0.0);
        j1 = vec3(0.0, fy, 0.0);
    } else if (camera_model == CAMERA_FISHEYE) {
        ft = fisheye_terms(p, params.distortion, params.focal);
        fisheye_jacobian(p, ft, params.focal.xy, j0, j1);
    }
    vec3 t0, t1;
    if (camera_model == CAMERA_PINHOLE) {
        t0 = j0.x * w0 + j0.z * w2;
        t1 = j1.y * w1 + j1.z * w2;
    } else {
        t0 = j0.x * w0 + j0.y * w1 + j0.z * w2;
        t1 = j1.x * w0 + j1.y * w1 + j1.z * w2;
    }
    const vec3 m0 = vec3(dot(t0, RS[0]), dot(t0, RS[1]), dot(t0, RS[2]));
    const vec3 m1 = vec3(dot(t1, RS[0]), dot(t1, RS[1]), dot(t1, RS[2]));

    // Opacity: sigmoid(logit) times the 3D filter's factor and, in antialiased mode, the 2D
    // compensation k_2d.
    const float o = sigmoid(opacity_logits[i]);
    float k_2d = 1.0;
    vec3 g_conic = vec3(gr[GAUSS_CONIC], gr[GAUSS_CONIC + 1u], gr[GAUSS_CONIC + 2u]);
    if (params.modes.x != 0u) {
        const float h = params.clip.w;
        const float a0 = dot(m0, m0), c0 = dot(m1, m1);
        const vec3 minors = vec3(m0.x * m1.y - m0.y * m1.x, m0.x * m1.z - m0.z * m1.x, m0.y * m1.z - m0.z * m1.y);
        const float det0 = dot(minors, minors);
        k_2d = sqrt(det0 / (det0 + h * (a0 + c0) + h * h));
        if (k_2d > 0.0) {
            const float g_k2 = gr[GAUSS_OPACITY] * o * filter_factor / (2.0 * k_2d);
            g_conic += g_k2 * vec3(h * h * co.z - h, -2.0 * h * h * co.y, h * h * co.x - h);
        }
    }

    // Conic -> covariance.
    const mat2 Q = mat2(co.x, co.y, co.y, co.z);
    const mat2 Gq = mat2(g_conic.x, 0.5 * g_conic.y, 0.5 * g_conic.y, g_conic.z);
    const mat2 dcov = -(Q * Gq * Q);
    // dL/dM = 2 dcov M (rows m0, m1).
    const vec3 gm0 = 2.0 * (dcov[0][0] * m0 + dcov[1][0] * m1);
    const vec3 gm1 = 2.0 * (dcov[0][1] * m0 + dcov[1][1] * m1);
    // M = T RS: dL/dT_r = sum_k gM_r[k] RS[:, k]; dL/dRS[:, k] = sum_r gM_r[k] t_r.
    const vec3 gt0 = gm0.x * RS[0] + gm0.y * RS[1] + gm0.z * RS[2];
    const vec3 gt1 = gm1.x * RS[0] + gm1.y * RS[1] + gm1.z * RS[2];
    mat3 gR;
    vec3 g_log;
    for (int k = 0; k < 3; ++k) {
        const vec3 g_rs = gm0[k] * t0 + gm1[k] * t1;
        // dL/dlog e_k times s_k^2 / e_k^2, plus the 3D filter's opacity factor (0 without it).
        g_log[k] = dot(g_rs, R[k]) * s[k] * scale_share[k]
                   + gr[GAUSS_OPACITY] * o * k_2d * filter_factor * filter_share[k];
        gR[k] = g_rs * s[k]; // column k of dL/dR
    }
    const vec4 gq = quat_backward(q, q_norm, gR);

    // T = J W -> J entries -> camera-space position.
    const vec2 g_mean2d = vec2(gr[GAUSS_MEAN2D], gr[GAUSS_MEAN2D + 1u]);
    vec3 gp = vec3(0.0);
    if (camera_model == CAMERA_PINHOLE) {
        const float gj00 = dot(gt0, w0), gj02 = dot(gt0, w2), gj11 = dot(gt1, w1), gj12 = dot(gt1, w2);
        gp.z += -fx * rz2 * gj00 - fy * rz2 * gj11;
        if (clamp_x) {
            gp.z += fx * sx * rz2 * gj02; // J02 = -fx sx / z with sx constant
        } else {
            gp.x += -fx * rz2 * gj02;
            gp.z += 2.0 * fx * ux * rz2 * gj02; // J02 = -fx x / z^2
        }
        if (clamp_y) {
            gp.z += fy * sy * rz2 * gj12;
        } else {
            gp.y += -fy * rz2 * gj12;
            gp.z += 2.0 * fy * uy * rz2 * gj12;
        }
        // mean2d = (fx x/z + cx, fy y/z + cy) at the unclamped x/z, y/z.
        gp.x += fx * rz * g_mean2d.x;
        gp.y += fy * rz * g_mean2d.y;
        gp.z += -fx * ux * rz * g_mean2d.x - fy * uy * rz * g_mean2d.y + gr[GAUSS_DEPTH];
    } else {
        if (camera_model == CAMERA_FISHEYE) {
            const vec3 gj0 = vec3(dot(gt0, w0), dot(gt0, w1), dot(gt0, w2));
            const vec3 gj1 = vec3(dot(gt1, w0), dot(gt1, w1), dot(gt1, w2));
            gp += fisheye_jacobian_backward(p, ft, params.focal.xy, gj0, gj1);
        }
        // Orthographic J is constant; both models' mean2d has Jacobian J itself.
        gp += g_mean2d.x * j0 + g_mean2d.y * j1;
        gp.z += gr[GAUSS_DEPTH];
    }
    const vec3 gmean = gp.x * w0 + gp.y * w1 + gp.z * w2;

    for (uint c = 0; c < 3; ++c) {
        grad_means[3 * i + c] += gmean[c];
        grad_log_scales[3 * i + c] = g_log[c];
    }
    for (uint c = 0; c < 4; ++c) grad_quats[4 * i + c] = gq[c];
    grad_opacity_logits[i] = gr[GAUSS_OPACITY] * k_2d * filter_factor * o * (1.0 - o);

    const vec2 ndc = 0.5 * vec2(params.image.xy);
    grad2d_accum[i] += length(g_mean2d * ndc);
    absgrad_accum[i] += length(vec2(gr[GAUSS_ABSGRAD], gr[GAUSS_ABSGRAD + 1u]) * ndc);
    visible_count[i] += 1u;
    max_radii[i] = max(max_radii[i], float(radii[i]));
}
