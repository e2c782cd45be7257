#version 460
// skin_backward: the gradient of skin_forward with respect to the canonical means and
// rotations (the joints' transforms and the weights held fixed):
//   dL/dmean_c = A^T dL/dmean (A = Σ w_k A_k),   dL/dquat_c = conj(p) ⊗ dL/dquat
// (p the blended unit rotation: left multiplication by a unit quaternion is orthogonal, so its
// transpose is multiplication by the conjugate).
// Reads  skin_joints, skin_weights, joint_transforms, joint_quats (as skin_forward),
//        grad_means [3n], grad_quats [4n].
// Writes grad_canonical_means [3n], grad_canonical_quats [4n] (overwritten). One invocation per
// Gaussian; no reduction (each canonical Gaussian has one posed image).
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer SkinJoints { uint skin_joints[]; };
layout(std430, set = 0, binding = 1) readonly buffer SkinWeights { float skin_weights[]; };
layout(std430, set = 0, binding = 2) readonly buffer JointTransforms { float joint_transforms[]; };
layout(std430, set = 0, binding = 3) readonly buffer JointQuats { float joint_quats[]; };
layout(std430, set = 0, binding = 4) readonly buffer GradMeans { float grad_means[]; };
layout(std430, set = 0, binding = 5) readonly buffer GradQuats { float grad_quats[]; };
layout(std430, set = 0, binding = 6) writeonly buffer GradCanonicalMeans { float grad_canonical_means[]; };
layout(std430, set = 0, binding = 7) writeonly buffer GradCanonicalQuats { float grad_canonical_quats[]; };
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
    const vec3 g = vec3(grad_means[3u * i], grad_means[3u * i + 1u], grad_means[3u * i + 2u]);
    const vec3 gc = g.x * rows[0].xyz + g.y * rows[1].xyz + g.z * rows[2].xyz;
    for (uint c = 0u; c < 3u; ++c) grad_canonical_means[3u * i + c] = gc[c];
    const vec4 gq = vec4(grad_quats[4u * i], grad_quats[4u * i + 1u], grad_quats[4u * i + 2u], grad_quats[4u * i + 3u]);
    const vec4 conj = vec4(rotation.x, -rotation.yzw);
    const vec4 gqc = quat_mul(conj, gq);
    for (uint c = 0u; c < 4u; ++c) grad_canonical_quats[4u * i + c] = gqc[c];
}
