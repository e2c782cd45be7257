// lib/quat.glsl: quaternions (w, x, y, z; the raw SoA `quats` layout) and their rotation, the
// one definition the projections, their backwards and the densifier's split share
// (reference::rotation_from_quat).
#ifndef VKSPLAT_QUAT_GLSL
#define VKSPLAT_QUAT_GLSL

// Largest |component|: dividing by it before normalising neither underflows nor overflows.
float quat_max_abs(vec4 q) {
    return max(max(abs(q.x), abs(q.y)), max(abs(q.z), abs(q.w)));
}

// Rotation of the unit quaternion q = (w, x, y, z), as columns (R[k] is column k of the
// row-major matrix of reference::rotation_from_quat).
mat3 rotation_from_unit_quat(vec4 q) {
    const float w = q.x, x = q.y, y = q.z, z = q.w;
    return mat3(vec3(1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z), 2.0 * (x * z - w * y)),
                vec3(2.0 * (x * y - w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z + w * x)),
                vec3(2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)));
}

// dL/d(raw quaternion) from dL/dR (columns: dR[k] is column k of dL/dR) for R =
// rotation_from_unit_quat(q), q = raw / |raw| with |raw| = q_norm: the derivative w.r.t. the
// unit quaternion, projected onto the tangent space, divided by |raw|.
vec4 quat_backward(vec4 q, float q_norm, mat3 dR) {
    const float w = q.x, x = q.y, y = q.z, z = q.w;
    // dL/dR[row][col] = dR[col][row].
    const float G00 = dR[0][0], G01 = dR[1][0], G02 = dR[2][0];
    const float G10 = dR[0][1], G11 = dR[1][1], G12 = dR[2][1];
    const float G20 = dR[0][2], G21 = dR[1][2], G22 = dR[2][2];
    const vec4 gqn = 2.0 * vec4(-z * G01 + y * G02 + z * G10 - x * G12 - y * G20 + x * G21,
                                y * G01 + z * G02 + y * G10 - 2.0 * x * G11 - w * G12 + z * G20 + w * G21 - 2.0 * x * G22,
                                -2.0 * y * G00 + x * G01 + w * G02 + x * G10 + z * G12 - w * G20 + z * G21 - 2.0 * y * G22,
                                -2.0 * z * G00 - w * G01 + x * G02 + w * G10 - 2.0 * z * G11 + y * G12 + x * G20 + y * G21);
    return (gqn - q * dot(q, gqn)) / q_norm;
}

#endif
