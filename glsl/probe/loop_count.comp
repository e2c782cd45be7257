#version 460
// loop_count: one invocation (the first of one workgroup) runs two loops of iterations[0] and iterations[1] steps (counts
// read from a buffer, so no compiler can fold or unroll them) and writes how many steps each
// completed to completed[0..2). A driver that bounds an invocation's loop iterations shows it
// here as completed < iterations: lavapipe (gallivm) ends every loop of an invocation once
// all of them together have run 65,535 iterations, silently. src/kernels/loop_probe.rs reads
// the result; the passes whose loops can run that long say so where they loop.
#include "lib/common.glsl"

// One workgroup of the smallest size pipelines allow (full subgroups); invocation 0 probes.
layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer Iterations { uint iterations[]; };
layout(std430, set = 0, binding = 1) writeonly buffer Completed { uint completed[]; };
void main() {
    if (gl_LocalInvocationID.x != 0u) return;
    uint first = 0u;
    for (uint i = 0u; i < iterations[0]; ++i) first += 1u;
    uint second = 0u;
    for (uint i = 0u; i < iterations[1]; ++i) second += 1u;
    completed[0] = first;
    completed[1] = second;
}
