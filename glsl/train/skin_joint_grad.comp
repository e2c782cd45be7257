#version 460
// skin_joint_grad: the gradient of skin_forward with respect to the joints' transforms and
// rotations (pose refinement), summed over Gaussians in a fixed order (deterministic: no
// atomics, no subgroup operations). Per Gaussian i and influence k on joint j (weight w, sign s
// of the rotation's alignment with the first influence's):
//   dL/d[A_j | t_j][r][c] += w g[r] m~[c]      (g = dL/dmean, m~ = (mean_c, 1))
//   dL/dq_j              += s w (dn - n (n . dn)) / |b|,   dn = dL/dquat ⊗ conj(quat_c)
// (b = Σ ± w q the unnormalised blend, n = b / |b|; right multiplication by quat_c has the
// transpose right multiplication by its conjugate).
// Reads  canonical_means [3n], canonical_quats [4n], skin_joints, skin_weights, joint_transforms,
//        joint_quats (as skin_forward), grad_means [3n], grad_quats [4n].
// Writes partials[(chunk_row * joints + j) * 16 + e] (e < 12: the rows, row-major; 12..15 the
//        quaternion), one row of 16 per (chunk, joint); mlp_grad_reduce adds the chunk rows in
//        order.
// Shape: workgroup (x, y) takes chunk chunk_base + x of CHUNK Gaussians (one invocation each)
// and joint y; each invocation forms its Gaussian's contribution to joint y, and a tree in
// shared memory sums them in a fixed order. One joint per workgroup keeps the live state across
// barriers small (a loop over joints with barriers in it would carry every influence's terms
// across them; lavapipe mis-summed such a loop in the adapter's backward).
#include "lib/common.glsl"

#define CHUNK 64u
layout(local_size_x = 64) in;
layout(std430, set = 0, binding = 0) readonly buffer CanonicalMeans { float canonical_means[]; };
layout(std430, set = 0, binding = 1) readonly buffer CanonicalQuats { float canonical_quats[]; };
layout(std430, set = 0, binding = 2) readonly buffer SkinJoints { uint skin_joints[]; };
layout(std430, set = 0, binding = 3) readonly buffer SkinWeights { float skin_weights[]; };
layout(std430, set = 0, binding = 4) readonly buffer JointTransforms { float joint_transforms[]; };
layout(std430, set = 0, binding = 5) readonly buffer JointQuats { float joint_quats[]; };
layout(std430, set = 0, binding = 6) readonly buffer GradMeans { float grad_means[]; };
layout(std430, set = 0, binding = 7) readonly buffer GradQuats { float grad_quats[]; };
layout(std430, set = 0, binding = 8) writeonly buffer Partials { float partials[]; };
layout(push_constant) uniform Push {
    uint n;
    uint joints;
    uint chunk_base;
} pc;

#include "train/skin_common.glsl"

shared float s_terms[CHUNK][16];

vec4 joint_quat(uint j) {
    return vec4(joint_quats[4u * j], joint_quats[4u * j + 1u], joint_quats[4u * j + 2u], joint_quats[4u * j + 3u]);
}

void main() {
    const uint t = gl_LocalInvocationID.x;
    const uint joint = gl_WorkGroupID.y;
    const uint i = (pc.chunk_base + gl_WorkGroupID.x) * CHUNK + t;
    float terms[16];
    for (uint e = 0u; e < 16u; ++e) terms[e] = 0.0;
    if (i < pc.n) {
        bool touches = false;
        for (uint k = 0u; k < 4u; ++k) {
            touches = touches || (skin_weights[4u * i + k] != 0.0 && skin_joints[4u * i + k] == joint);
        }
        if (touches) {
            const vec3 g = vec3(grad_means[3u * i], grad_means[3u * i + 1u], grad_means[3u * i + 2u]);
            const vec4 m = vec4(canonical_means[3u * i], canonical_means[3u * i + 1u], canonical_means[3u * i + 2u], 1.0);
            const vec4 qc = vec4(canonical_quats[4u * i], canonical_quats[4u * i + 1u], canonical_quats[4u * i + 2u],
                                 canonical_quats[4u * i + 3u]);
            const vec4 gq = vec4(grad_quats[4u * i], grad_quats[4u * i + 1u], grad_quats[4u * i + 2u], grad_quats[4u * i + 3u]);
            // The blend again (as skin_common's blended_transform), keeping |b| and the signs.
            vec4 b = vec4(0.0);
            vec4 first = vec4(0.0);
            float ws = 0.0; // Σ s w over this joint's influences
            for (uint k = 0u; k < 4u; ++k) {
                const float w = skin_weights[4u * i + k];
                if (w == 0.0) continue;
                const uint j = skin_joints[4u * i + k];
                const vec4 qj = joint_quat(j);
                if (first == vec4(0.0)) first = qj;
                const float s = dot(qj, first) < 0.0 ? -1.0 : 1.0;
                b += w * s * qj;
                if (j == joint) {
                    for (uint r = 0u; r < 3u; ++r) {
                        for (uint c = 0u; c < 4u; ++c) terms[4u * r + c] += w * g[r] * m[c];
                    }
                    ws += s * w;
                }
            }
            const float len = length(b);
            if (len > 0.0) {
                const vec4 n = b / len;
                const vec4 dn = quat_mul(gq, vec4(qc.x, -qc.yzw));
                const vec4 db = (dn - n * dot(n, dn)) / len;
                for (uint c = 0u; c < 4u; ++c) terms[12u + c] = ws * db[c];
            }
        }
    }
    for (uint e = 0u; e < 16u; ++e) s_terms[t][e] = terms[e];
    barrier();
    for (uint s = CHUNK / 2u; s > 0u; s >>= 1u) {
        if (t < s) {
            for (uint e = 0u; e < 16u; ++e) s_terms[t][e] += s_terms[t + s][e];
        }
        barrier();
    }
    if (t < 16u) partials[(gl_WorkGroupID.x * pc.joints + joint) * 16u + t] = s_terms[0][t];
}
