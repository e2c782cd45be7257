// train/skin_common.glsl: what the skinning passes share (after their buffers): the blended
// transform of Gaussian i. Joint j's transform is rows 3j..3j+2 of joint_transforms (3 x 4,
// row-major: [A | t]) and its rotation the unit quaternion joint_quats[j] (w, x, y, z).
#ifndef VKSPLAT_SKIN_COMMON_GLSL
#define VKSPLAT_SKIN_COMMON_GLSL

// Hamilton product of quaternions (w, x, y, z).
vec4 quat_mul(vec4 a, vec4 b) {
    return vec4(a.x * b.x - a.y * b.y - a.z * b.z - a.w * b.w,
                a.x * b.y + a.y * b.x + a.z * b.w - a.w * b.z,
                a.x * b.z - a.y * b.w + a.z * b.x + a.w * b.y,
                a.x * b.w + a.y * b.z - a.z * b.y + a.w * b.x);
}

// Σ_k w_k [A_k | t_k] (rows) and the normalised blend of the joints' rotations, each sign-
// aligned with the first influence's (q and -q are one rotation).
void blended_transform(uint i, out vec4 rows[3], out vec4 rotation) {
    rows[0] = vec4(0.0);
    rows[1] = vec4(0.0);
    rows[2] = vec4(0.0);
    vec4 q = vec4(0.0);
    vec4 first = vec4(0.0);
    for (uint k = 0u; k < 4u; ++k) {
        const float w = skin_weights[4u * i + k];
        if (w == 0.0) continue;
        const uint j = skin_joints[4u * i + k];
        for (uint r = 0u; r < 3u; ++r) {
            const uint b = 12u * j + 4u * r;
            rows[r] += w * vec4(joint_transforms[b], joint_transforms[b + 1u], joint_transforms[b + 2u],
                                joint_transforms[b + 3u]);
        }
        const vec4 qj = vec4(joint_quats[4u * j], joint_quats[4u * j + 1u], joint_quats[4u * j + 2u],
                             joint_quats[4u * j + 3u]);
        if (first == vec4(0.0)) first = qj;
        q += w * (dot(qj, first) < 0.0 ? -qj : qj);
    }
    const float len = length(q);
    rotation = len > 0.0 ? q / len : vec4(1.0, 0.0, 0.0, 0.0);
}

#endif
