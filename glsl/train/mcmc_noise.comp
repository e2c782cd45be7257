#version 460
// mcmc_noise: the MCMC position noise after each Adam step (3DGS-MCMC's SGLD term; gsplat's
// `inject_noise_to_position`): means += Σ · (z · σ_k(1 − o) · scaler), z ~ N(0, I), with Σ =
// R diag(s²) Rᵀ the Gaussian's covariance and σ_k(x) = 1 / (1 + exp(−100 (x − 0.995))), so
// nearly transparent Gaussians wander and opaque ones stay put; scaler = the step's position
// learning rate × noise_lr (5e5).
// Reads  opacity_logits[N], log_scales[3N], quats[4N]; reads/writes means[3N].
// z comes from a counter-based hash of (seed, i): deterministic for a seed. axes 2 (surfels):
// the covariance of the two tangent axes (the third scale is 0), so surfels move in their plane.
#include "lib/wide.glsl"
#include "lib/common.glsl"
#include "lib/quat.glsl"
#include "lib/random.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer OpacityLogits { float opacity_logits[]; };
#ifdef WIDE
WIDE_REF(readonly, LogScales, float)
#define log_scales WIDE_AT(LogScales, 1)
#else
layout(std430, set = 0, binding = 1) readonly buffer LogScales { float log_scales[]; };
#endif
#ifdef WIDE
WIDE_REF(readonly, Quats, vec4)
#define quats WIDE_AT(Quats, 2)
#else
layout(std430, set = 0, binding = 2) readonly buffer Quats { vec4 quats[]; };
#endif
#ifdef WIDE
WIDE_REF(, Means, float)
#define means WIDE_AT(Means, 3)
#else
layout(std430, set = 0, binding = 3) buffer Means { float means[]; };
#endif
layout(push_constant) uniform Push {
    uint n;
    float scaler;
    uint seed;
    uint axes;
} pc;

void main() {
    uint i = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (i >= pc.n) return;
    float o = 1.0 / (1.0 + exp(-opacity_logits[i]));
    float gate = 1.0 / (1.0 + exp(-100.0 * ((1.0 - o) - 0.995)));
    float f = gate * pc.scaler;
    if (!(f > 0.0)) return; // opaque Gaussians (gate underflows to 0) and NaN stay put
    vec3 z = normal3(hash_u32(pc.seed ^ hash_u32(i))) * f;
    vec3 s = exp(vec3(log_scales[3 * i], log_scales[3 * i + 1], log_scales[3 * i + 2]));
    if (pc.axes != 3u) s.z = 0.0;
    vec4 q = quats[i];
    q = q / max(length(q), 1e-30);
    mat3 R = rotation_from_unit_quat(q);
    // Σ z = R S² Rᵀ z.
    vec3 d = R * ((s * s) * (transpose(R) * z));
    for (uint a = 0u; a < 3u; ++a) means[3 * i + a] += d[a];
}
