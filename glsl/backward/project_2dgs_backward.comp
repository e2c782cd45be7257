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
// project_backward), s = exp(log scales), opacity = sigmoid(logit).
#include "lib/common.glsl"
#include "lib/frame_params.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;

layout(std430, set = 0, binding = 0) readonly buffer Params { FrameParams params; };
layout(std430, set = 0, binding = 1) readonly buffer Means { float means[]; };
layout(std430, set = 0, binding = 2) readonly buffer LogScales { float log_scales[]; };
layout(std430, set = 0, binding = 3) readonly buffer Quats { float quats[]; };
// The same bindings as project_backward for the same buffers (only 4 and 6 differ).
layout(std430, set = 0, binding = 4) readonly buffer NormalOpacity { vec4 normal_opacity[]; };
layout(std430, set = 0, binding = 5) readonly buffer Radii { uint radii[]; };
layout(std430, set = 0, binding = 6) readonly buffer Transforms { float transforms[]; };
layout(std430, set = 0, binding = 7) readonly buffer Grad2d { float grad2d[]; };
layout(std430, set = 0, binding = 8) buffer GradMeans { float grad_means[]; };
layout(std430, set = 0, binding = 9) writeonly buffer GradLogScales { float grad_log_scales[]; };
layout(std430, set = 0, binding = 10) writeonly buffer GradQuats { float grad_quats[]; };
layout(std430, set = 0, binding = 11) writeonly buffer GradOpacityLogits { float grad_opacity_logits[]; };
layout(std430, set = 0, binding = 12) buffer Grad2dAccum { float grad2d_accum[]; };
layout(std430, set = 0, binding = 13) buffer AbsgradAccum { float absgrad_accum[]; };
layout(std430, set = 0, binding = 14) buffer VisibleCount { uint visible_count[]; };
layout(std430, set = 0, binding = 15) buffer MaxRadii { float max_radii[]; };

const uint KG = 20u;
const vec3 TT = vec3(9.0, 9.0, -1.0); // (cutoff^2, cutoff^2, -1)

void main() {
    const uint i = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (i >= params.counts.x) return;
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
    vec3 gTu = vec3(gr[9], gr[10], gr[11]);
    vec3 gTv = vec3(gr[12], gr[13], gr[14]);
    vec3 gTw = vec3(gr[15], gr[16], gr[17]);

    // Box centre -> transform rows.
    const float d = dot(TT * Tw, Tw);
    const vec2 c2 = vec2(dot(TT * Tu, Tw), dot(TT * Tv, Tw)) / d;
    const vec2 gm = vec2(gr[0], gr[1]);
    gTu += gm.x * TT * Tw / d;
    gTv += gm.y * TT * Tw / d;
    gTw += TT * (gm.x * Tu + gm.y * Tv) / d - 2.0 * dot(gm, c2) * TT * Tw / d;

    // Rows -> camera-space tangents and centre.
    const float fx = params.focal.x, fy = params.focal.y, cx = params.focal.z, cy = params.focal.w;
    const vec3 g_tu = vec3(fx * gTu.x, fy * gTv.x, cx * gTu.x + cy * gTv.x + gTw.x);
    const vec3 g_tv = vec3(fx * gTu.y, fy * gTv.y, cx * gTu.y + cy * gTv.y + gTw.y);
    const vec3 g_p = vec3(fx * gTu.z, fy * gTv.z, cx * gTu.z + cy * gTv.z + gTw.z);

    const vec3 mean = vec3(means[3 * i], means[3 * i + 1], means[3 * i + 2]);
    const vec2 s = exp(vec2(log_scales[3 * i], log_scales[3 * i + 1]));
    const vec4 q_raw = vec4(quats[4 * i], quats[4 * i + 1], quats[4 * i + 2], quats[4 * i + 3]);
    const vec4 no = normal_opacity[i];
    const vec3 w0 = params.w2c_row0.xyz, w1 = params.w2c_row1.xyz, w2 = params.w2c_row2.xyz;
    const mat3 W = transpose(mat3(w0, w1, w2)); // W * v = camera-space v
    const vec3 p = W * mean + vec3(params.w2c_row0.w, params.w2c_row1.w, params.w2c_row2.w);
    const float q_max = max(max(abs(q_raw.x), abs(q_raw.y)), max(abs(q_raw.z), abs(q_raw.w)));
    const float q_len = length(q_raw / q_max);
    const vec4 q = (q_raw / q_max) / q_len;
    const float q_norm = q_len * q_max;
    const float w = q.x, x = q.y, y = q.z, z = q.w;
    const mat3 R = mat3(vec3(1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z), 2.0 * (x * z - w * y)),
                        vec3(2.0 * (x * y - w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z + w * x)),
                        vec3(2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)));
    // The forward flipped n = W R2 to face the camera; the stored normal tells which way.
    const vec3 n = W * R[2];
    const float sign = dot(n, no.xyz) < 0.0 ? -1.0 : 1.0;
    const vec3 g_n = sign * vec3(gr[2], gr[3], gr[4]);

    const mat3 Wt = transpose(W);
    const vec3 gR0 = s.x * (Wt * g_tu);
    const vec3 gR1 = s.y * (Wt * g_tv);
    const vec3 gR2 = Wt * g_n;
    const vec2 g_log = vec2(dot(W * R[0], g_tu) * s.x, dot(W * R[1], g_tv) * s.y);
    // dL/dR[row][col]: column k of dL/dR is gRk.
    const float G00 = gR0[0], G01 = gR1[0], G02 = gR2[0];
    const float G10 = gR0[1], G11 = gR1[1], G12 = gR2[1];
    const float G20 = gR0[2], G21 = gR1[2], G22 = gR2[2];
    const vec4 gqn = 2.0 * vec4(-z * G01 + y * G02 + z * G10 - x * G12 - y * G20 + x * G21,
                                y * G01 + z * G02 + y * G10 - 2.0 * x * G11 - w * G12 + z * G20 + w * G21 - 2.0 * x * G22,
                                -2.0 * y * G00 + x * G01 + w * G02 + x * G10 + z * G12 - w * G20 + z * G21 - 2.0 * y * G22,
                                -2.0 * z * G00 - w * G01 + x * G02 + w * G10 - 2.0 * z * G11 + y * G12 + x * G20 + y * G21);
    const vec4 gq = (gqn - q * dot(q, gqn)) / q_norm;
    const vec3 gmean = Wt * g_p;

    for (uint c = 0; c < 3; ++c) grad_means[3 * i + c] += gmean[c];
    grad_log_scales[3 * i] = g_log.x;
    grad_log_scales[3 * i + 1] = g_log.y;
    grad_log_scales[3 * i + 2] = 0.0;
    for (uint c = 0; c < 4; ++c) grad_quats[4 * i + c] = gq[c];
    grad_opacity_logits[i] = gr[5] * no.w * (1.0 - no.w);

    // Densification signal (diff-surfel-rasterization's "hack ... to ndc"): the blend's
    // dL/dTu.z, dL/dTv.z times the depth Tw.z is dL/d(centre pixel) for the splat moved parallel
    // to the image plane (Tu.z = x z); times (W/2, H/2) as Inria's NDC units, so 2DGS's 2e-4
    // threshold applies as in 3DGS. The low-pass gradient gm is not part of it (as there).
    const vec2 ndc = 0.5 * vec2(params.image.xy) * Tw.z;
    grad2d_accum[i] += length(vec2(gr[11], gr[14]) * ndc);
    absgrad_accum[i] += length(vec2(gr[18], gr[19]) * ndc);
    visible_count[i] += 1u;
    max_radii[i] = max(max_radii[i], float(radii[i]));
}
