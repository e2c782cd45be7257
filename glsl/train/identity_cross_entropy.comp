#version 460
// identity_cross_entropy: Gaussian Grouping's identity loss per pixel: softmax cross-entropy
// of the classifier's logits against the pixel's object id (semantics:
// src/reference/identity_loss.rs).
// Reads  logits[k * pixels + p] ([K x P], the 1x1 classifier's output: feature_decode.comp),
//        labels[p] (the object id, < K).
// Writes grad_logits[k * pixels + p] = grad_scale * (softmax_k - [k == label]) (grad_scale =
//        lambda / (P ln K)), and partials[group] = the workgroup's sum of -log softmax_label,
//        which feature_loss_reduce sums in a fixed order (deterministic: no float atomics).
// One invocation per pixel looping over the K classes (three passes over the pixel's logits:
// max, sum of exp beside the max's, gradient), because the softmax needs the whole logit vector of a pixel and
// K <= 256 keeps the loop short; the logits are re-read rather than held in an array. The
// workgroup sum is subgroup adds, then the subgroups' sums in order from shared memory (any
// subgroup size).
// NaN: a NaN or Inf logit makes the pixel's term NaN (exp of NaN, or Inf - Inf), hence the loss
// NaN; a label >= K is written as a NaN term too, so a bad mask can never pass unnoticed.
#extension GL_KHR_shader_subgroup_basic : require
#extension GL_KHR_shader_subgroup_arithmetic : require
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(constant_id = SPEC_MAX_SUBGROUPS) const uint MAX_SUBGROUPS = 64;
layout(std430, set = 0, binding = 0) readonly buffer Logits { float logits[]; };
layout(std430, set = 0, binding = 1) readonly buffer Labels { uint labels[]; };
layout(std430, set = 0, binding = 2) writeonly buffer GradLogits { float grad_logits[]; };
layout(std430, set = 0, binding = 3) writeonly buffer Partials { float partials[]; };

layout(push_constant) uniform Push {
    uint pixels;
    uint classes;
    float grad_scale;
} pc;

shared float s_sum[MAX_SUBGROUPS];

// log(1 + x) for x >= 0 to a few ulps (Goldberg's trick: the rounding of 1 + x cancels; `precise`
// keeps the compiler from folding (1 + x) - 1 into x, which would undo it).
float log1p_accurate(float x) {
    precise const float u = 1.0 + x;
    precise const float d = u - 1.0;
    return u == 1.0 ? x : log(u) * (x / d);
}

void main() {
    const uint group = flat_workgroup_id();
    const uint p = group * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    float term = 0.0;
    if (p < pc.pixels) {
        const uint y = labels[p];
        float m = logits[p];
        uint k_max = 0u;
        bool bad = !finite1(m);
        for (uint k = 1; k < pc.classes; ++k) {
            const float z = logits[k * pc.pixels + p];
            bad = bad || !finite1(z);
            if (z > m) {
                m = z;
                k_max = k;
            }
        }
        // s = 1 + rest: the largest logit contributes exactly 1, so log(s) = log1p(rest), kept
        // accurate when the pixel is classified confidently (rest << 1, where log(1 + rest)
        // would lose the digits of rest: a loss of 3e-4 came out 1.3e-3 off relative).
        float rest = 0.0;
        for (uint k = 0; k < pc.classes; ++k) {
            if (k != k_max) rest += exp(logits[k * pc.pixels + p] - m);
        }
        const float log_s = log1p_accurate(rest);
        const float lse = m + log_s;
        if (bad || y >= pc.classes) {
            term = uintBitsToFloat(0x7fc00000u);
        } else {
            term = (m - logits[y * pc.pixels + p]) + log_s;
        }
        for (uint k = 0; k < pc.classes; ++k) {
            const float q = exp(logits[k * pc.pixels + p] - lse);
            grad_logits[k * pc.pixels + p] = pc.grad_scale * (k == y ? q - 1.0 : q);
        }
    }
    term = subgroupAdd(term);
    if (subgroupElect()) s_sum[gl_SubgroupID] = term;
    barrier();
    // A grid rounded up past the work (kernels::groups_1d) has groups that write nothing.
    if (gl_LocalInvocationID.x == 0 && group * gl_WorkGroupSize.x < pc.pixels) {
        float total = 0.0;
        for (uint s = 0; s < gl_NumSubgroups; ++s) total += s_sum[s];
        partials[group] = total;
    }
}
