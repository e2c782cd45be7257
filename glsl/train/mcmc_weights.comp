#version 460
// mcmc_weights: the sampling weights of one MCMC refinement draw (3DGS as Markov chain Monte
// Carlo; gsplat's MCMCStrategy), p(i) ∝ opacity(i).
// Reads  opacity_logits[N].
// Writes weights[N] (u32): round(σ(logit) · scale), at least 1, so the inclusive scan of the
//        weights is an exact integer CDF (scale ≤ (2³² − 1) / N keeps the total in 32 bits;
//        src/train/mcmc.rs picks it); dead_flags[N]: 1 where the opacity is ≤ min_opacity or
//        NaN (gsplat: `opacities <= min_opacity`), for stream compaction.
// exclude_dead 1 (the relocation draw): dead Gaussians get weight 0, so only live ones are
// drawn; 0 (the draw of new Gaussians): every finite one may be drawn. A non-finite opacity
// (NaN) always weighs 0. Integer weights keep the draw bit-identical across devices and runs.
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer OpacityLogits { float opacity_logits[]; };
layout(std430, set = 0, binding = 1) writeonly buffer Weights { uint weights[]; };
layout(std430, set = 0, binding = 2) writeonly buffer DeadFlags { uint dead_flags[]; };
layout(push_constant) uniform Push {
    uint n;
    float min_opacity;
    float scale;
    uint exclude_dead;
} pc;

void main() {
    uint i = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (i >= pc.n) return;
    float opacity = 1.0 / (1.0 + exp(-opacity_logits[i]));
    bool finite = !nan_bits(opacity); // σ is in [0, 1] or NaN
    bool dead = !(opacity > pc.min_opacity);
    uint w = finite ? max(1u, uint(round(opacity * pc.scale))) : 0u;
    weights[i] = (pc.exclude_dead != 0u && dead) ? 0u : w;
    dead_flags[i] = uint(dead);
}
