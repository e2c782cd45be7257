#version 460
// step_gate: the training step's gate, recorded inside its single submission between the loss
// and the passes that change persistent state (the project backward's densification
// accumulators, Adam). One workgroup of one subgroup (pipelines pin full subgroups); only
// invocation 0 works.
// Reads  count[0] (the frame's (tile, Gaussian) intersections, all of them, also those past
//        the capacity), values[0..n_values) (a loss output: l1, ssim, total, ...).
// Writes step_gate = (first ? 0 : step_gate) | 1 if check_count and count > capacity (the
//        intersection list overflowed: the image is incomplete, the step is rerun with more
//        room) | 2 if a value is NaN or Inf (the step is refused, as the host-checked path does).
// Gated passes read step_gate and return at once when it is nonzero, so an overflowed or
// non-finite step leaves the parameters, the moments and the statistics as they were. Run
// once per loss output buffer (first = 1 on the first): a gate over several small buffers
// without binding each of them.
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer Count { uint count; };
layout(std430, set = 0, binding = 1) readonly buffer Values { float values[]; };
layout(std430, set = 0, binding = 2) buffer StepGate { uint step_gate; };
layout(push_constant) uniform Push {
    uint capacity;
    uint check_count;
    uint n_values;
    uint first;
} pc;

void main() {
    if (gl_LocalInvocationID.x != 0u) return;
    uint g = pc.first != 0u ? 0u : step_gate;
    if (pc.check_count != 0u && count > pc.capacity) g |= 1u;
    for (uint i = 0u; i < pc.n_values; ++i) {
        if (!finite1(values[i])) g |= 2u;
    }
    step_gate = g;
}
