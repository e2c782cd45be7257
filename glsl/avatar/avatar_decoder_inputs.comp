#version 460
// avatar_decoder_inputs: the pose part of each Gaussian's decoder input (the plane features
// fill the rest, plane_sample): the skinning rotation of its dominant joint (the joint of its
// largest weight), sign-fixed to w >= 0 so the input does not jump between the two
// quaternions of one rotation.
// Reads  dominant_joints[n], joint_quats [4 x joints] (w, x, y, z; kernels::GpuJointPose).
// Writes inputs[i * stride + offset + 0..4] (the row's other floats are left alone). One
//        invocation per Gaussian.
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer DominantJoints { uint dominant_joints[]; };
layout(std430, set = 0, binding = 1) readonly buffer JointQuats { float joint_quats[]; };
layout(std430, set = 0, binding = 2) buffer Inputs { float inputs[]; };
layout(push_constant) uniform Push {
    uint n;
    uint stride;
    uint offset;
} pc;

void main() {
    const uint i = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (i >= pc.n) return;
    const uint j = dominant_joints[i];
    vec4 q = vec4(joint_quats[4u * j], joint_quats[4u * j + 1u], joint_quats[4u * j + 2u], joint_quats[4u * j + 3u]);
    if (q.x < 0.0) q = -q;
    for (uint k = 0u; k < 4u; ++k) inputs[i * pc.stride + pc.offset + k] = q[k];
}
