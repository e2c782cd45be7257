#version 460
// hf_reduce: the high-frequency loss from hf_analysis's per-workgroup partials, in a fixed
// order (bit-identical run to run, any subgroup size), and each level's gradient scale.
// Reads  partials / partial_counts of every level (level l's groups[l] entries follow level
//        l - 1's).
// Writes loss_out[0] = lambda * L_hf, loss_out[1] = L_hf, and scales[l] = lambda / (9 B_l L)
//        (0 for a level without a valid block), B_l = valid blocks of level l.
// One invocation walks them all: there are (pixels / 4) / workgroup size partials, few.
#include "lib/common.glsl"
#include "train/hf_common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer Partials { float partials[]; };
layout(std430, set = 0, binding = 1) readonly buffer PartialCounts { uint partial_counts[]; };
layout(std430, set = 0, binding = 2) writeonly buffer LossOut { float loss_out[]; };
layout(std430, set = 0, binding = 3) writeonly buffer Scales { float scales[]; };
layout(push_constant) uniform Push {
    uint levels;
    float lambda;
    uint groups[HF_MAX_LEVELS];
} pc;

void main() {
    if (gl_LocalInvocationID.x != 0u) return;
    float loss = 0.0;
    uint first = 0u;
    for (uint l = 0u; l < pc.levels; ++l) {
        float sum = 0.0;
        uint blocks = 0u;
        for (uint g = 0u; g < pc.groups[l]; ++g) {
            sum += partials[first + g];
            blocks += partial_counts[first + g];
        }
        first += pc.groups[l];
        const float inv = blocks == 0u ? 0.0 : 1.0 / (9.0 * float(blocks) * float(pc.levels));
        loss += sum * inv;
        scales[l] = pc.lambda * inv;
    }
    loss_out[0] = pc.lambda * loss;
    loss_out[1] = loss;
}
