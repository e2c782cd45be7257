#version 460
// mcmc_relocate: the new opacity and scale of every drawn Gaussian and of its copies (3DGS-MCMC,
// equation 9; gsplat's `compute_relocation`), on the gathered scene of a refinement.
// Reads  param_src[rows] (each row's source in the old scene), sample_counts[N] (how often
//        each old Gaussian was drawn); reads/writes the gathered opacity_logits[rows],
//        log_scales[3 rows].
// A row whose source was drawn c > 0 times is one of n = min(c + 1, 51) copies of it (the
// source's own row and its c copies hold the source's old values, so each row computes the
// same result on its own and the old scene is never written): opacity o' = 1 − (1 − o)^(1/n),
// scale s' = s · o / Σ_{i=1..n} Σ_{k=0..i−1} C(i−1, k) (−1)^k o'^(k+1) / √(k+1) (the copies
// together render like the original), then o' clamped to [min_opacity, 1 − 2⁻²³], as gsplat
// does. axes 2 (surfels): the ignored third log-scale is not touched. f32 like gsplat; the
// alternating sum loses about three digits at n = 51 (the reference test bounds it).
#include "lib/wide.glsl"
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer ParamSrc { uint param_src[]; };
layout(std430, set = 0, binding = 1) readonly buffer SampleCounts { uint sample_counts[]; };
layout(std430, set = 0, binding = 2) buffer OpacityLogits { float opacity_logits[]; };
#ifdef WIDE
WIDE_REF(, LogScales, float)
#define log_scales WIDE_AT(LogScales, 3)
#else
layout(std430, set = 0, binding = 3) buffer LogScales { float log_scales[]; };
#endif
layout(push_constant) uniform Push {
    uint rows;
    float min_opacity;
    uint axes;
} pc;

const uint N_MAX = 51u;

void main() {
    uint i = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (i >= pc.rows) return;
    uint c = sample_counts[param_src[i]];
    if (c == 0u) return;
    uint copies = min(c + 1u, N_MAX);
    float o = 1.0 / (1.0 + exp(-opacity_logits[i]));
    float o_new = 1.0 - pow(1.0 - o, 1.0 / float(copies));
    float denom = 0.0;
    for (uint r = 1u; r <= copies; ++r) {
        // C(r − 1, k), built up along k.
        float binom = 1.0;
        float o_pow = o_new;
        for (uint k = 0u; k < r; ++k) {
            float sign = (k & 1u) == 0u ? 1.0 : -1.0;
            denom += binom * sign * o_pow * inversesqrt(float(k + 1u));
            binom = binom * float(r - 1u - k) / float(k + 1u);
            o_pow *= o_new;
        }
    }
    float log_coeff = log(o / denom);
    o_new = clamp(o_new, pc.min_opacity, 1.0 - 1.1920929e-7);
    opacity_logits[i] = log(o_new / (1.0 - o_new));
    for (uint a = 0u; a < pc.axes; ++a) log_scales[3 * i + a] += log_coeff;
}
