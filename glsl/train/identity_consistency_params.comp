#version 460
// identity_consistency_params: the 3D identity consistency term's classifier gradient, added
// into the classifier's gradient buffer [dW (K x D) | db (K)] after the 2D identity loss wrote
// it (semantics: src/reference/identity_consistency.rs).
// Reads  dz[u * K + c] (identity_consistency_grad), rows[u], identity[g * D + d].
// Writes grads[i] += sum over the rows u, in order, of dz[u][k] e_u[d] (i = k D + d) or
//        dz[u][k] (i = K D + k).
// One invocation per parameter looping over the few thousand rows in a fixed order:
// deterministic without float atomics, and K (D + 1) invocations is plenty of parallelism.
#include "lib/wide.glsl"
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer Dz { float dz[]; };
layout(std430, set = 0, binding = 1) readonly buffer Rows { uint rows[]; };
#ifdef WIDE
WIDE_REF(readonly, Identity, float)
#define identity WIDE_AT(Identity, 2)
#else
layout(std430, set = 0, binding = 2) readonly buffer Identity { float identity[]; };
#endif
layout(std430, set = 0, binding = 3) buffer Grads { float grads[]; };

layout(push_constant) uniform Push {
    uint num_rows;
    uint classes;
    uint dim;
} pc;

void main() {
    const uint i = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    const uint K = pc.classes, D = pc.dim;
    if (i >= K * D + K) return;
    float s = 0.0;
    if (i < K * D) {
        const uint k = i / D, d = i % D;
        for (uint u = 0; u < pc.num_rows; ++u) s += dz[u * K + k] * identity[rows[u] * D + d];
    } else {
        const uint k = i - K * D;
        for (uint u = 0; u < pc.num_rows; ++u) s += dz[u * K + k];
    }
    grads[i] += s;
}
