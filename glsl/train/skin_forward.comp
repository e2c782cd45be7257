#version 460
// skin_forward: linear blend skinning of canonical Gaussians (the avatar's deformation before
// projection): per Gaussian i with joints j_k and weights w_k (4 influences, weights summing to
// 1; a zero weight is skipped),
//   mean = Σ w_k (A_k mean_c + t_k),   quat = normalise(Σ ± w_k q_k) ⊗ quat_c
// (the blended rotation applied to the canonical rotation; scales are unchanged, so the
// covariance turns with the blended rotation, not with A's scale or shear).
// Reads  canonical_means [3n], canonical_quats [4n], skin_joints [4n] (u32), skin_weights [4n],
//        joint_transforms [12 J] (3 x 4 rows), joint_quats [4 J].
// Writes means [3n], quats [4n]. One invocation per Gaussian.
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer CanonicalMeans { float canonical_means[]; };
layout(std430, set = 0, binding = 1) readonly buffer CanonicalQuats { float canonical_quats[]; };
layout(std430, set = 0, binding = 2) readonly buffer SkinJoints { uint skin_joints[]; };
layout(std430, set = 0, binding = 3) readonly buffer SkinWeights { float skin_weights[]; };
layout(std430, set = 0, binding = 4) readonly buffer JointTransforms { float joint_transforms[]; };
layout(std430, set = 0, binding = 5) readonly buffer JointQuats { float joint_quats[]; };
layout(std430, set = 0, binding = 6) writeonly buffer Means { float means[]; };
layout(std430, set = 0, binding = 7) writeonly buffer Quats { float quats[]; };
layout(push_constant) uniform Push {
    uint n;
} pc;

#include "train/skin_common.glsl"

void main() {
    const uint i = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (i >= pc.n) return;
    vec4 rows[3];
    vec4 rotation;
    blended_transform(i, rows, rotation);
    const vec4 m = vec4(canonical_means[3u * i], canonical_means[3u * i + 1u], canonical_means[3u * i + 2u], 1.0);
    for (uint r = 0u; r < 3u; ++r) means[3u * i + r] = dot(rows[r], m);
    const vec4 qc = vec4(canonical_quats[4u * i], canonical_quats[4u * i + 1u], canonical_quats[4u * i + 2u],
                         canonical_quats[4u * i + 3u]);
    const vec4 q = quat_mul(rotation, qc);
    for (uint c = 0u; c < 4u; ++c) quats[4u * i + c] = q[c];
}
