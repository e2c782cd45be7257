#version 460
// sh_color: colour of each projected Gaussian from its SH coefficients, and the depth sort keys.
// Runs after project; the last pass that may cull, so it also writes the sort input.
// Reads  params (camera centre, active SH degree, coefficients per Gaussian, channels),
//        means[3N], sh[N * K * 3] ([gaussian][coefficient][rgb], K = (scene degree + 1)^2),
//        depths[N], tiles_touched[N] (0 = already culled by project).
// Writes features[N * channels] = max(SH(dir) + 0.5, 0) with dir = normalize(mean - centre)
//        (Inria's computeColorFromSH, degrees 0..3; reference::sh), clamped_mask[N] (bit c set
//        when channel c was clamped at 0; the backward pass zeroes those gradients),
//        depth_keys[N] (f32 depth bits as u32, which order like the depths since depth > near
//        > 0; 0xFFFFFFFF for a culled Gaussian, so culled ones sort last; the high half of the
//        depth key, project wrote the sub-ulp low half) and depth_ids[N] = i (the values the
//        depth sorts carry).
//        A Gaussian whose active SH coefficients or colour are not finite is culled here:
//        tiles_touched[i] = radii[i] = 0 and cull_reasons[i] = non-finite, like the reference.
// One invocation per Gaussian; the SH constants are reference::sh's, in Inria's order.
#include "lib/wide.glsl"
#include "lib/common.glsl"
#include "lib/frame_params.glsl"
#include "lib/sh.glsl"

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
layout(std430, set = 0, binding = 3) readonly buffer Depths { float depths[]; };
layout(std430, set = 0, binding = 4) buffer TilesTouched { uint tiles_touched[]; };
layout(std430, set = 0, binding = 5) buffer Radii { uint radii[]; };
layout(std430, set = 0, binding = 6) buffer CullReasons { uint cull_reasons[]; };
#ifdef WIDE
WIDE_REF(writeonly, Features, float)
#define features WIDE_AT(Features, 7)
#else
layout(std430, set = 0, binding = 7) writeonly buffer Features { float features[]; };
#endif
layout(std430, set = 0, binding = 8) writeonly buffer ClampedMask { uint clamped_mask[]; };
layout(std430, set = 0, binding = 9) writeonly buffer DepthKeys { uint depth_keys[]; };
layout(std430, set = 0, binding = 10) writeonly buffer DepthIds { uint depth_ids[]; };


vec3 coeff(uint base, uint k) {
    return vec3(sh[base + 3 * k], sh[base + 3 * k + 1], sh[base + 3 * k + 2]);
}

void write_culled(uint i, uint channels, bool cull_now) {
    if (cull_now) {
        tiles_touched[i] = 0u;
        radii[i] = 0u;
        cull_reasons[i] = CULL_NON_FINITE;
    }
    for (uint c = 0; c < channels; ++c) features[i * channels + c] = 0.0;
    clamped_mask[i] = 0u;
    depth_keys[i] = 0xFFFFFFFFu;
    depth_ids[i] = i;
}

void main() {
    const uint i = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (i >= params.counts.x) return;
    const uint degree = params.counts.y;
    const uint stride = params.counts.z;
    const uint channels = params.counts.w;
    if (tiles_touched[i] == 0u) {
        write_culled(i, channels, false);
        return;
    }
    const uint used = (degree + 1) * (degree + 1);
    const uint base = i * stride * 3;
    for (uint k = 0; k < used; ++k) {
        if (!finite3(coeff(base, k))) {
            write_culled(i, channels, true);
            return;
        }
    }

    const vec3 to_gaussian = vec3(means[3 * i], means[3 * i + 1], means[3 * i + 2]) - params.centre.xyz;
    const float largest = max(max(abs(to_gaussian.x), abs(to_gaussian.y)), abs(to_gaussian.z));
    if (!(largest > 0.0) || !finite3(to_gaussian)) {
        write_culled(i, channels, true);
        return;
    }
    const vec3 dir = normalize(to_gaussian / largest);
    const float x = dir.x, y = dir.y, z = dir.z;

    vec3 result = SH_C0 * coeff(base, 0);
    if (degree >= 1) {
        result += -SH_C1 * y * coeff(base, 1) + SH_C1 * z * coeff(base, 2) - SH_C1 * x * coeff(base, 3);
        if (degree >= 2) {
            const float xx = x * x, yy = y * y, zz = z * z;
            const float xy = x * y, yz = y * z, xz = x * z;
            result += SH_C2[0] * xy * coeff(base, 4) + SH_C2[1] * yz * coeff(base, 5) +
                      SH_C2[2] * (2.0 * zz - xx - yy) * coeff(base, 6) + SH_C2[3] * xz * coeff(base, 7) +
                      SH_C2[4] * (xx - yy) * coeff(base, 8);
            if (degree >= 3) {
                result += SH_C3[0] * y * (3.0 * xx - yy) * coeff(base, 9) + SH_C3[1] * xy * z * coeff(base, 10) +
                          SH_C3[2] * y * (4.0 * zz - xx - yy) * coeff(base, 11) +
                          SH_C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy) * coeff(base, 12) +
                          SH_C3[4] * x * (4.0 * zz - xx - yy) * coeff(base, 13) +
                          SH_C3[5] * z * (xx - yy) * coeff(base, 14) + SH_C3[6] * x * (xx - 3.0 * yy) * coeff(base, 15);
            }
        }
    }
    if (!finite3(result)) {
        write_culled(i, channels, true);
        return;
    }
    const vec3 shifted = result + 0.5;
    uint mask = 0u;
    for (uint c = 0; c < 3; ++c) {
        const bool clamped = shifted[c] < 0.0;
        if (clamped) mask |= 1u << c;
        features[i * channels + c] = clamped ? 0.0 : shifted[c];
    }
    for (uint c = 3; c < channels; ++c) features[i * channels + c] = 0.0;
    clamped_mask[i] = mask;
    depth_keys[i] = floatBitsToUint(depths[i]);
    depth_ids[i] = i;
}
