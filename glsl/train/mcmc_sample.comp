#version 460
// mcmc_sample: draws `count` Gaussians with replacement, p(i) = weights[i] / total (the
// multinomial draw of MCMC relocation and growth; gsplat's `_multinomial_sample`).
// Reads  cdf[N]: the inclusive scan of mcmc_weights' integer weights; total[0] = cdf[N − 1].
// Writes sampled[count]: the drawn index of each sample (0xFFFFFFFF when total is 0);
//        sample_counts[N] += how often each Gaussian was drawn (zeroed by the host first:
//        gsplat's bincount, the relocation's ratio − 1).
// Sample j draws u = ⌊hash(seed, j) · total / 2³²⌋ ∈ [0, total) and takes the first i with
// cdf[i] > u (a binary search), which always has weights[i] > 0. The draw is exact integer
// arithmetic and the counts integer atomics, so it is bit-identical for a seed on every device.
#include "lib/common.glsl"
#include "lib/random.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer Cdf { uint cdf[]; };
layout(std430, set = 0, binding = 1) readonly buffer Total { uint total[]; };
layout(std430, set = 0, binding = 2) writeonly buffer Sampled { uint sampled[]; };
layout(std430, set = 0, binding = 3) buffer SampleCounts { uint sample_counts[]; };
layout(push_constant) uniform Push {
    uint n;
    uint count;
    uint seed;
} pc;

void main() {
    uint j = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (j >= pc.count) return;
    uint sum = total[0];
    if (sum == 0u || pc.n == 0u) {
        sampled[j] = 0xFFFFFFFFu;
        return;
    }
    uint hi, lo;
    umulExtended(hash_u32(pc.seed ^ hash_u32(j)), sum, hi, lo);
    uint u = hi;
    // First i with cdf[i] > u: cdf is non-decreasing and cdf[n - 1] = sum > u.
    uint a = 0u, b = pc.n - 1u;
    while (a < b) {
        uint m = a + (b - a) / 2u;
        if (cdf[m] > u) b = m; else a = m + 1u;
    }
    sampled[j] = a;
    atomicAdd(sample_counts[a], 1u);
}
