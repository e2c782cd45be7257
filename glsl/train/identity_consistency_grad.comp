#version 460
// identity_consistency_grad: Gaussian Grouping's 3D identity consistency loss and its gradient
// per distinct Gaussian (semantics: src/reference/identity_consistency.rs).
// L = scale * sum over pairs (q, n) of sum_c p_q,c (log(p_q,c + eps) - log(p_n,c + eps)),
// scale = lambda / (K Q k); neither side detached (the reference's autograd reaches both).
// Reads  probs[u * K + c] (identity_consistency_probs), row_start[u] .. row_start[u + 1]: the
//        row's entries (pair << 1 | role, role 0 = the row is the pair's query, 1 = its
//        neighbour, ascending), pair_rows[2 p], pair_rows[2 p + 1] (the pair's query and
//        neighbour rows), rows[u] (Gaussian ids), params = [W | b].
// Writes dz[u * K + c] = dL/dlogit (first dL/dp, then through the softmax in place),
//        grad_identity[rows[u] * D + d] += (W^T dz)_d (the rows are distinct: no two
//        invocations touch one code), partials[u] = the row's unscaled KL sum as a query
//        (summed in a fixed order by feature_loss_reduce).
// One invocation per distinct Gaussian gathering its own entries in a fixed order, so a
// Gaussian that is the neighbour of several queries sums its terms deterministically with no
// float atomics.
#include "lib/wide.glsl"
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer Probs { float probs[]; };
layout(std430, set = 0, binding = 1) readonly buffer RowStart { uint row_start[]; };
layout(std430, set = 0, binding = 2) readonly buffer Entries { uint entries[]; };
layout(std430, set = 0, binding = 3) readonly buffer PairRows { uint pair_rows[]; };
layout(std430, set = 0, binding = 4) readonly buffer Rows { uint rows[]; };
layout(std430, set = 0, binding = 5) readonly buffer Params { float params[]; };
layout(std430, set = 0, binding = 6) buffer Dz { float dz[]; };
#ifdef WIDE
WIDE_REF(, GradIdentity, float)
#define grad_identity WIDE_AT(GradIdentity, 7)
#else
layout(std430, set = 0, binding = 7) buffer GradIdentity { float grad_identity[]; };
#endif
layout(std430, set = 0, binding = 8) writeonly buffer Partials { float partials[]; };

layout(push_constant) uniform Push {
    uint num_rows;
    uint classes;
    uint dim;
    float scale;
} pc;

const float EPS = 1e-10;

void main() {
    const uint u = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (u >= pc.num_rows) return;
    const uint K = pc.classes, D = pc.dim;
    for (uint c = 0; c < K; ++c) dz[u * K + c] = 0.0;
    float kl = 0.0;
    for (uint e = row_start[u]; e < row_start[u + 1]; ++e) {
        const uint pair = entries[e] >> 1;
        if ((entries[e] & 1u) == 0u) {
            const uint n = pair_rows[2 * pair + 1];
            for (uint c = 0; c < K; ++c) {
                const float pq = probs[u * K + c], pn = probs[n * K + c];
                const float diff = log(pq + EPS) - log(pn + EPS);
                kl += pq * diff;
                // d/dp_q of p_q log(p_q + eps) is log(p_q + eps) + p_q / (p_q + eps) =
                // log(p_q + eps) + 1 - eps / (p_q + eps); the constant 1 vanishes through the
                // softmax backward (sum_c p_c (1 - 1) = 0), so it is left out (no f32 rounding
                // of a large constant that cancels).
                dz[u * K + c] += pc.scale * (diff - EPS / (pq + EPS));
            }
        } else {
            const uint q = pair_rows[2 * pair];
            for (uint c = 0; c < K; ++c) {
                dz[u * K + c] -= pc.scale * probs[q * K + c] / (probs[u * K + c] + EPS);
            }
        }
    }
    float dot_pg = 0.0;
    for (uint c = 0; c < K; ++c) dot_pg += probs[u * K + c] * dz[u * K + c];
    for (uint c = 0; c < K; ++c) dz[u * K + c] = probs[u * K + c] * (dz[u * K + c] - dot_pg);
    const uint g = rows[u];
    for (uint d = 0; d < D; ++d) {
        float s = 0.0;
        for (uint c = 0; c < K; ++c) s += params[c * D + d] * dz[u * K + c];
        grad_identity[g * D + d] += s;
    }
    partials[u] = kl;
}
