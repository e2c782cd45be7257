//! Linear blend skinning of one Gaussian in f64 (what glsl/train/skin_forward.comp and
//! skin_backward.comp compute): with influences `(j_k, w_k)`, joint transforms `[A_k | t_k]`
//! (3 × 4 rows) and joint rotations `q_k` (unit, w x y z),
//! `mean = Σ w_k (A_k mean_c + t_k)` and `quat = normalise(Σ ± w_k q_k) ⊗ quat_c`, each `q_k`
//! sign-aligned with the first influence's; influences of weight 0 are skipped.

/// The Hamilton product of two quaternions (w, x, y, z).
pub fn quat_mul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    [
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    ]
}

/// The blended rows `Σ w_k [A_k | t_k]` and the blended unit rotation.
pub fn blend(joints: [u32; 4], weights: [f64; 4], rows: &[[f64; 12]], rotations: &[[f64; 4]]) -> ([f64; 12], [f64; 4]) {
    let mut m = [0.0; 12];
    let mut q = [0.0; 4];
    let mut first: Option<[f64; 4]> = None;
    for k in 0..4 {
        if weights[k] == 0.0 {
            continue;
        }
        let j = joints[k] as usize;
        for (e, v) in m.iter_mut().zip(&rows[j]) {
            *e += weights[k] * v;
        }
        let qj = rotations[j];
        let f = *first.get_or_insert(qj);
        let s = if (0..4).map(|c| qj[c] * f[c]).sum::<f64>() < 0.0 { -1.0 } else { 1.0 };
        for c in 0..4 {
            q[c] += weights[k] * s * qj[c];
        }
    }
    let len = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    let rotation = if len > 0.0 { q.map(|v| v / len) } else { [1.0, 0.0, 0.0, 0.0] };
    (m, rotation)
}

/// The posed mean and (raw) rotation of a canonical Gaussian.
pub fn skin(
    mean_c: [f64; 3],
    quat_c: [f64; 4],
    joints: [u32; 4],
    weights: [f64; 4],
    rows: &[[f64; 12]],
    rotations: &[[f64; 4]],
) -> ([f64; 3], [f64; 4]) {
    let (m, p) = blend(joints, weights, rows, rotations);
    let mean =
        [0, 1, 2].map(|r| m[4 * r] * mean_c[0] + m[4 * r + 1] * mean_c[1] + m[4 * r + 2] * mean_c[2] + m[4 * r + 3]);
    (mean, quat_mul(p, quat_c))
}

/// `(dL/dmean_c, dL/dquat_c)` from `(dL/dmean, dL/dquat)` (the joints held fixed).
pub fn skin_backward(
    joints: [u32; 4],
    weights: [f64; 4],
    rows: &[[f64; 12]],
    rotations: &[[f64; 4]],
    grad_mean: [f64; 3],
    grad_quat: [f64; 4],
) -> ([f64; 3], [f64; 4]) {
    let (m, p) = blend(joints, weights, rows, rotations);
    let gm = [0, 1, 2].map(|c| (0..3).map(|r| m[4 * r + c] * grad_mean[r]).sum());
    (gm, quat_mul([p[0], -p[1], -p[2], -p[3]], grad_quat))
}

/// The gradient to the joints (glsl/train/skin_joint_grad.comp) of one Gaussian, added into
/// `grad` (per joint: dL/d its 12 rows, row-major, then dL/d its rotation w, x, y, z; the
/// rotations are taken as free 4-vectors, normalised only through the blend).
#[allow(clippy::too_many_arguments)]
pub fn skin_joint_backward(
    mean_c: [f64; 3],
    quat_c: [f64; 4],
    joints: [u32; 4],
    weights: [f64; 4],
    rotations: &[[f64; 4]],
    grad_mean: [f64; 3],
    grad_quat: [f64; 4],
    grad: &mut [[f64; 16]],
) {
    let m = [mean_c[0], mean_c[1], mean_c[2], 1.0];
    let mut b = [0.0; 4];
    let mut first: Option<[f64; 4]> = None;
    let mut signs = [0.0; 4];
    for k in 0..4 {
        if weights[k] == 0.0 {
            continue;
        }
        let qj = rotations[joints[k] as usize];
        let f = *first.get_or_insert(qj);
        signs[k] = if (0..4).map(|c| qj[c] * f[c]).sum::<f64>() < 0.0 { -1.0 } else { 1.0 };
        for c in 0..4 {
            b[c] += weights[k] * signs[k] * qj[c];
        }
    }
    let len = b.iter().map(|v| v * v).sum::<f64>().sqrt();
    let db = if len > 0.0 {
        let n = b.map(|v| v / len);
        let dn = quat_mul(grad_quat, [quat_c[0], -quat_c[1], -quat_c[2], -quat_c[3]]);
        let along = (0..4).map(|c| n[c] * dn[c]).sum::<f64>();
        [0, 1, 2, 3].map(|c| (dn[c] - n[c] * along) / len)
    } else {
        [0.0; 4]
    };
    for k in 0..4 {
        if weights[k] == 0.0 {
            continue;
        }
        let g = &mut grad[joints[k] as usize];
        for r in 0..3 {
            for c in 0..4 {
                g[4 * r + c] += weights[k] * grad_mean[r] * m[c];
            }
        }
        for c in 0..4 {
            g[12 + c] += signs[k] * weights[k] * db[c];
        }
    }
}
