#version 460
// sh_backward: colour gradients -> SH coefficients and -> mean (through the view direction).
// Runs first in the per-Gaussian half of the backward (project_backward adds to grad_means).
// Reads  params (camera centre, active degree, coefficients per Gaussian), means[3N], sh,
//        tiles_touched[N] (0 = culled; sh_color zeroes it for its own culls), clamped_mask[N],
//        grad2d[N * KG] (colour gradient at 6..8; KG = 12 for 3DGS records, 20 for 2DGS
//        surfel records: a specialisation constant, the colour slots are the same).
// Writes grad_sh[N * K * 3] (every coefficient: Y_k(dir) g_c up to the active degree, 0 above it,
//        for culled Gaussians and for channels the forward clamped at 0) and grad_means[3N]
//        (= the view-direction term; 0 for culled Gaussians). Overwrites, so no zeroing needed.
// dir = v / |v| with v = mean - centre: dL/dv = (dL/ddir - dir (dir . dL/ddir)) / |v|. The
// basis derivatives are those of Inria's computeColorFromSH backward, in reference::sh's order.
// One invocation per Gaussian, no shared memory.
#include "lib/wide.glsl"
#include "lib/common.glsl"
#include "lib/frame_params.glsl"
#include "lib/sh.glsl"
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
WIDE_REF(readonly, Sh, float)
#define sh WIDE_AT(Sh, 2)
#else
layout(std430, set = 0, binding = 2) readonly buffer Sh { float sh[]; };
#endif
layout(std430, set = 0, binding = 3) readonly buffer TilesTouched { uint tiles_touched[]; };
layout(std430, set = 0, binding = 4) readonly buffer ClampedMask { uint clamped_mask[]; };
#ifdef WIDE
WIDE_REF(readonly, Grad2d, float)
#define grad2d WIDE_AT(Grad2d, 5)
#else
layout(std430, set = 0, binding = 5) readonly buffer Grad2d { float grad2d[]; };
#endif
#ifdef WIDE
WIDE_REF(writeonly, GradSh, float)
#define grad_sh WIDE_AT(GradSh, 6)
#else
layout(std430, set = 0, binding = 6) writeonly buffer GradSh { float grad_sh[]; };
#endif
#ifdef WIDE
WIDE_REF(writeonly, GradMeans, float)
#define grad_means WIDE_AT(GradMeans, 7)
#else
layout(std430, set = 0, binding = 7) writeonly buffer GradMeans { float grad_means[]; };
#endif

// Floats per record (GAUSS_LEN or SURFEL_LEN); the colour is at the same offset in both.
layout(constant_id = SPEC_RECORD_LEN) const uint KG = GAUSS_LEN;

void main() {
    const uint i = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (i >= params.counts.x) return;
    const uint degree = params.counts.y;
    const uint stride = params.counts.z;
    const uint base = i * stride * 3;
    const bool visible = tiles_touched[i] != 0u;
    const uint used = visible ? (degree + 1) * (degree + 1) : 0u;
    for (uint k = used; k < stride; ++k) {
        for (uint c = 0; c < 3; ++c) grad_sh[base + 3 * k + c] = 0.0;
    }
    if (!visible) {
        for (uint c = 0; c < 3; ++c) grad_means[3 * i + c] = 0.0;
        return;
    }
    vec3 gc = vec3(grad2d[i * KG + GAUSS_RGB], grad2d[i * KG + GAUSS_RGB + 1u], grad2d[i * KG + GAUSS_RGB + 2u]);
    const uint mask = clamped_mask[i];
    for (uint c = 0; c < 3; ++c) {
        if ((mask & (1u << c)) != 0u) gc[c] = 0.0;
    }
    const vec3 v = vec3(means[3 * i], means[3 * i + 1], means[3 * i + 2]) - params.centre.xyz;
    const float largest = max(max(abs(v.x), abs(v.y)), abs(v.z));
    const vec3 vs = v / largest;
    const float len = length(vs) * largest;
    const vec3 dir = vs / length(vs);
    const float x = dir.x, y = dir.y, z = dir.z;
    const float xx = x * x, yy = y * y, zz = z * z;
    const float xy = x * y, yz = y * z, xz = x * z;

    float Y[16];
    vec3 dY[16]; // d Y_k / d(x, y, z)
    Y[0] = SH_C0;
    dY[0] = vec3(0.0);
    if (degree >= 1) {
        Y[1] = -SH_C1 * y;  dY[1] = vec3(0.0, -SH_C1, 0.0);
        Y[2] = SH_C1 * z;   dY[2] = vec3(0.0, 0.0, SH_C1);
        Y[3] = -SH_C1 * x;  dY[3] = vec3(-SH_C1, 0.0, 0.0);
    }
    if (degree >= 2) {
        Y[4] = SH_C2[0] * xy;                 dY[4] = SH_C2[0] * vec3(y, x, 0.0);
        Y[5] = SH_C2[1] * yz;                 dY[5] = SH_C2[1] * vec3(0.0, z, y);
        Y[6] = SH_C2[2] * (2.0 * zz - xx - yy); dY[6] = SH_C2[2] * vec3(-2.0 * x, -2.0 * y, 4.0 * z);
        Y[7] = SH_C2[3] * xz;                 dY[7] = SH_C2[3] * vec3(z, 0.0, x);
        Y[8] = SH_C2[4] * (xx - yy);          dY[8] = SH_C2[4] * vec3(2.0 * x, -2.0 * y, 0.0);
    }
    if (degree >= 3) {
        Y[9] = SH_C3[0] * y * (3.0 * xx - yy);
        dY[9] = SH_C3[0] * vec3(6.0 * xy, 3.0 * xx - 3.0 * yy, 0.0);
        Y[10] = SH_C3[1] * xy * z;
        dY[10] = SH_C3[1] * vec3(yz, xz, xy);
        Y[11] = SH_C3[2] * y * (4.0 * zz - xx - yy);
        dY[11] = SH_C3[2] * vec3(-2.0 * xy, 4.0 * zz - xx - 3.0 * yy, 8.0 * yz);
        Y[12] = SH_C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy);
        dY[12] = SH_C3[3] * vec3(-6.0 * xz, -6.0 * yz, 6.0 * zz - 3.0 * xx - 3.0 * yy);
        Y[13] = SH_C3[4] * x * (4.0 * zz - xx - yy);
        dY[13] = SH_C3[4] * vec3(4.0 * zz - 3.0 * xx - yy, -2.0 * xy, 8.0 * xz);
        Y[14] = SH_C3[5] * z * (xx - yy);
        dY[14] = SH_C3[5] * vec3(2.0 * xz, -2.0 * yz, xx - yy);
        Y[15] = SH_C3[6] * x * (xx - 3.0 * yy);
        dY[15] = SH_C3[6] * vec3(3.0 * xx - 3.0 * yy, -6.0 * xy, 0.0);
    }
    vec3 g_dir = vec3(0.0);
    for (uint k = 0; k < used; ++k) {
        const vec3 coeff = vec3(sh[base + 3 * k], sh[base + 3 * k + 1], sh[base + 3 * k + 2]);
        for (uint c = 0; c < 3; ++c) grad_sh[base + 3 * k + c] = Y[k] * gc[c];
        g_dir += dot(coeff, gc) * dY[k];
    }
    const vec3 g_v = (g_dir - dir * dot(dir, g_dir)) / len;
    for (uint c = 0; c < 3; ++c) grad_means[3 * i + c] = g_v[c];
}
