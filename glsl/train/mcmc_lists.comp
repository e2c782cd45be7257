#version 460
// mcmc_lists: the gather lists of one MCMC refinement, before mcmc_copies points the dead /
// new rows at their sources.
// Reads  sample_counts[N] (mcmc_sample).
// Writes param_src[i] = i (every Gaussian keeps its row) and moment_src[i] = i, or
//        0xFFFFFFFF (the gather writes zero moments) for a drawn source when
//        zero_source_moments is 1 (relocation: gsplat zeroes the sources' Adam state; growth
//        keeps it).
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer SampleCounts { uint sample_counts[]; };
layout(std430, set = 0, binding = 1) writeonly buffer ParamSrc { uint param_src[]; };
layout(std430, set = 0, binding = 2) writeonly buffer MomentSrc { uint moment_src[]; };
layout(push_constant) uniform Push {
    uint n;
    uint zero_source_moments;
} pc;

void main() {
    uint i = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (i >= pc.n) return;
    param_src[i] = i;
    moment_src[i] = (sample_counts[i] > 0u && pc.zero_source_moments != 0u) ? 0xFFFFFFFFu : i;
}
