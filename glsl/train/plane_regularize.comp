#version 460
// plane_regularize: the feature planes' regularisers (K-Planes'), their gradient added into
// grad_planes and their value summed per workgroup:
//   space planes (no time axis): total variation 2 (Σ_u d² / n_u + Σ_v d² / n_v), d the
//     differences of neighbouring texels along u and along v, n_u = (ru - 1) rv C,
//     n_v = ru (rv - 1) C; weight pc.tv;
//   time planes (v is time): smoothness Σ s² / n_s, s = x[j-1] - 2 x[j] + x[j+1] the second
//     differences along time, n_s = ru (rv - 2) C (none when rv < 3), weight pc.smooth; and
//     L1 toward 1 (the product's neutral value) Σ |1 - x| / (ru rv C), weight pc.l1.
// Reads  planes, plane_table.
// Writes grad_planes[q] += the regularisers' gradient (each float by its own invocation: no
//        atomics), partials[plane * chunks + chunk] = the loss terms of the chunk's floats
//        (each pair and second difference counted once, at its first texel), summed in a fixed
//        tree. Workgroup (chunk, plane) of 64 invocations takes ITEMS floats each (a 2D grid
//        over the planes; the tree's barriers are paid once per 1,024 floats).
#include "lib/common.glsl"

#define WG 64u
#define ITEMS 16u
layout(local_size_x = 64) in;
layout(std430, set = 0, binding = 0) readonly buffer Planes { float planes[]; };
layout(std430, set = 0, binding = 1) readonly buffer PlaneTable { uint plane_table[]; };
layout(std430, set = 0, binding = 2) buffer GradPlanes { float grad_planes[]; };
layout(std430, set = 0, binding = 3) writeonly buffer Partials { float partials[]; };
layout(push_constant) uniform Push {
    uint channels;
    float tv;
    float smooth_weight;
    float l1;
} pc;

#include "train/plane_common.glsl"

shared float s_sum[WG];

// Float q of plane gp: its gradient added, its loss terms returned.
float regularize(uint gp, uint q) {
    const uint C = pc.channels;
    const uint ru = plane_ru(gp), rv = plane_rv(gp);
    const uint texel = (q - plane_offset(gp)) / C;
    const uint i = texel % ru, j = texel / ru;
    const float x = planes[q];
    const uint du = C, dv = ru * C;
    float loss = 0.0, grad = 0.0;
    if (!plane_has_time(gp)) {
        if (pc.tv != 0.0) {
            const float nu = float((ru - 1u) * rv * C), nv = float(ru * (rv - 1u) * C);
            float gu = 0.0, gv = 0.0;
            if (i > 0u) gu += x - planes[q - du];
            if (i + 1u < ru) {
                const float d = planes[q + du] - x;
                gu -= d;
                loss += pc.tv * 2.0 * d * d / nu;
            }
            if (j > 0u) gv += x - planes[q - dv];
            if (j + 1u < rv) {
                const float d = planes[q + dv] - x;
                gv -= d;
                loss += pc.tv * 2.0 * d * d / nv;
            }
            grad += pc.tv * 4.0 * (gu / nu + gv / nv);
        }
    } else {
        if (pc.smooth_weight != 0.0 && rv >= 3u) {
            const float ns = float(ru * (rv - 2u) * C);
            // s_m = x[m-1] - 2 x[m] + x[m+1] for 1 <= m <= rv - 2; x[j] is in s_{j-1} (+1),
            // s_j (-2) and s_{j+1} (+1).
            float g = 0.0;
            for (int o = -1; o <= 1; ++o) {
                const int m = int(j) + o;
                if (m < 1 || m > int(rv) - 2) continue;
                const uint qm = q + uint(o * int(dv));
                const float s = planes[qm - dv] - 2.0 * planes[qm] + planes[qm + dv];
                g += (o == 0 ? -2.0 : 1.0) * s;
                if (o == 0) loss += pc.smooth_weight * s * s / ns;
            }
            grad += pc.smooth_weight * 2.0 * g / ns;
        }
        if (pc.l1 != 0.0) {
            const float nl = float(ru * rv * C);
            loss += pc.l1 * abs(1.0 - x) / nl;
            grad += pc.l1 * (x > 1.0 ? 1.0 : x < 1.0 ? -1.0 : 0.0) / nl;
        }
    }
    grad_planes[q] += grad;
    return loss;
}

void main() {
    const uint lid = gl_LocalInvocationID.x;
    // Workgroup (x, gp): floats x * WG * ITEMS .. of plane gp, WG apart per item.
    const uint gp = gl_WorkGroupID.y;
    const uint size = plane_ru(gp) * plane_rv(gp) * pc.channels;
    const uint chunk = gl_WorkGroupID.x * WG * ITEMS;
    float loss = 0.0;
    for (uint k = 0u; k < ITEMS; ++k) {
        const uint local_q = chunk + k * WG + lid;
        if (local_q < size) loss += regularize(gp, plane_offset(gp) + local_q);
    }
    s_sum[lid] = loss;
    barrier();
    for (uint stride = WG / 2u; stride > 0u; stride >>= 1u) {
        if (lid < stride) s_sum[lid] += s_sum[lid + stride];
        barrier();
    }
    if (lid == 0u) partials[gp * gl_NumWorkGroups.x + gl_WorkGroupID.x] = s_sum[0];
}
