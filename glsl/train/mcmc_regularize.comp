#version 460
// mcmc_regularize: the gradients of MCMC's opacity and scale regularisers (gsplat's
// simple_trainer with the MCMC strategy: opacity_reg · mean σ(logit) + scale_reg ·
// mean exp(log_scale)), added to the step's gradients before Adam.
// Reads  opacity_logits[N], log_scales[3N]; reads/writes grad_opacity[N], grad_log_scales[3N].
// ∂/∂logit = opacity_coeff · σ(1 − σ) with opacity_coeff = opacity_reg / N; ∂/∂log_scale_a =
// scale_coeff · exp(log_scale_a) with scale_coeff = scale_reg / (axes · N) (the mean runs over
// every scale entry: 3 per Gaussian, 2 per surfel, whose ignored third is untouched). One
// invocation per Gaussian, no atomics: deterministic.
#include "lib/wide.glsl"
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer OpacityLogits { float opacity_logits[]; };
#ifdef WIDE
WIDE_REF(readonly, LogScales, float)
#define log_scales WIDE_AT(LogScales, 1)
#else
layout(std430, set = 0, binding = 1) readonly buffer LogScales { float log_scales[]; };
#endif
layout(std430, set = 0, binding = 2) buffer GradOpacity { float grad_opacity[]; };
#ifdef WIDE
WIDE_REF(, GradLogScales, float)
#define grad_log_scales WIDE_AT(GradLogScales, 3)
#else
layout(std430, set = 0, binding = 3) buffer GradLogScales { float grad_log_scales[]; };
#endif
layout(push_constant) uniform Push {
    uint n;
    float opacity_coeff;
    float scale_coeff;
    uint axes;
} pc;

void main() {
    uint i = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (i >= pc.n) return;
    float o = 1.0 / (1.0 + exp(-opacity_logits[i]));
    grad_opacity[i] += pc.opacity_coeff * o * (1.0 - o);
    for (uint a = 0u; a < pc.axes; ++a) grad_log_scales[3 * i + a] += pc.scale_coeff * exp(log_scales[3 * i + a]);
}
