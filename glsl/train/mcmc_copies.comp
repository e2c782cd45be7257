#version 460
// mcmc_copies: points the rows that receive a drawn Gaussian at it, in the gather lists of
// an MCMC refinement.
// Reads  sampled[count] (mcmc_sample), dead_ids[count] (relocation: the compacted dead rows).
// Writes param_src[row] = sampled[j] and moment_src[row] = 0xFFFFFFFF (zero moments) for
//        row = dead_ids[j] (use_dead_ids 1: relocation overwrites dead Gaussians) or
//        row = first + j (0: growth appends new Gaussians).
// Runs after mcmc_relocate wrote the identity lists; rows are distinct, so no two
// invocations write one entry.
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer Sampled { uint sampled[]; };
layout(std430, set = 0, binding = 1) readonly buffer DeadIds { uint dead_ids[]; };
layout(std430, set = 0, binding = 2) writeonly buffer ParamSrc { uint param_src[]; };
layout(std430, set = 0, binding = 3) writeonly buffer MomentSrc { uint moment_src[]; };
layout(push_constant) uniform Push {
    uint count;
    uint first;
    uint use_dead_ids;
} pc;

void main() {
    uint j = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (j >= pc.count) return;
    uint row = pc.use_dead_ids != 0u ? dead_ids[j] : pc.first + j;
    param_src[row] = sampled[j];
    moment_src[row] = 0xFFFFFFFFu;
}
