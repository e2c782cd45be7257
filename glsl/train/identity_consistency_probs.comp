#version 460
// identity_consistency_probs: p = softmax(W e + b) of each Gaussian the 3D identity
// consistency term touches (semantics: src/reference/identity_consistency.rs).
// Reads  rows[u] (the distinct Gaussian ids of the step's queries and neighbours, ascending),
//        identity[g * D + d] (the codes, [N x D]), params = [W (K x D) | b (K)] (the classifier).
// Writes probs[u * K + c]: the logits first, then normalised in place.
// One invocation per distinct Gaussian, looping over the K classes (K <= 256): a few thousand
// rows per step, so a simple loop beats any cleverness. A NaN or Inf code or parameter gives a
// NaN row, hence a NaN loss, which the host turns into an error.
#include "lib/wide.glsl"
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer Rows { uint rows[]; };
#ifdef WIDE
WIDE_REF(readonly, Identity, float)
#define identity WIDE_AT(Identity, 1)
#else
layout(std430, set = 0, binding = 1) readonly buffer Identity { float identity[]; };
#endif
layout(std430, set = 0, binding = 2) readonly buffer Params { float params[]; };
layout(std430, set = 0, binding = 3) buffer Probs { float probs[]; };

layout(push_constant) uniform Push {
    uint num_rows;
    uint classes;
    uint dim;
} pc;

void main() {
    const uint u = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (u >= pc.num_rows) return;
    const uint g = rows[u];
    const uint K = pc.classes, D = pc.dim;
    float m = uintBitsToFloat(0xff800000u);
    bool bad = false;
    for (uint c = 0; c < K; ++c) {
        float z = params[K * D + c];
        for (uint d = 0; d < D; ++d) z += params[c * D + d] * identity[g * D + d];
        bad = bad || !finite1(z);
        m = max(m, z);
        probs[u * K + c] = z;
    }
    float s = 0.0;
    for (uint c = 0; c < K; ++c) s += exp(probs[u * K + c] - m);
    const float lse = m + log(s);
    for (uint c = 0; c < K; ++c) {
        probs[u * K + c] = bad ? uintBitsToFloat(0x7fc00000u) : exp(probs[u * K + c] - lse);
    }
}
