//! Pose refinement (issue 12 item 3, `--refine-poses`): a per-frame correction of the rig's pose
//! (a rotation right-multiplied onto every joint's local rotation, and a translation of the root
//! joints) trained with the image loss, as monocular avatar methods refine estimated poses.
//!
//! The GPU gives the loss's gradient to every joint's skinning matrix, as 3 × 4 rows and the
//! rotation the Gaussians turn with ([`crate::kernels::Skinning::record_joint_backward`]). The
//! chain through the forward kinematics to the corrections runs here, in f64: for each
//! correction parameter, the central difference of every joint's skinning rows and rotation
//! (h = 1e-5: truncation ~h², rounding ~1e-11), dotted with the GPU's gradient. The kinematics
//! are tiny (J joints: 6 J evaluations of J matrices per frame), and differencing them keeps
//! scale, shear and the rotation extraction exact where an analytic chain would approximate.
//! The corrections live in the tangent space: Adam steps a 3-vector per joint and the rotation
//! is composed with its exponential.

use glam::{DMat3, DMat4, DQuat, DVec3, Mat4};

use crate::rig::{Rig, Trs};

/// One frame's correction: per joint a rotation applied after its local rotation
/// (`R_local · c_j`), and a translation added to the root joints' local translations.
#[derive(Clone, Debug, PartialEq)]
pub struct PoseCorrection {
    pub rotations: Vec<DQuat>,
    pub root_translation: DVec3,
}

impl PoseCorrection {
    /// No change, for a rig of `joints` joints.
    pub fn identity(joints: usize) -> Self {
        Self { rotations: vec![DQuat::IDENTITY; joints], root_translation: DVec3::ZERO }
    }

    /// Parameters in the tangent space: 3 per joint, then 3 for the root translation.
    pub fn parameter_count(&self) -> usize {
        3 * self.rotations.len() + 3
    }

    /// The correction moved by tangent step `step` (`parameter_count` values): each rotation
    /// right-multiplied by `exp(step_j)`, the translation shifted.
    pub fn retract(&mut self, step: &[f64]) {
        for (j, r) in self.rotations.iter_mut().enumerate() {
            let v = DVec3::new(step[3 * j], step[3 * j + 1], step[3 * j + 2]);
            *r = (*r * quat_exp(v)).normalize();
        }
        let t = 3 * self.rotations.len();
        self.root_translation += DVec3::new(step[t], step[t + 1], step[t + 2]);
    }

    /// The mean rotation angle of the corrections, in radians.
    pub fn mean_angle(&self) -> f64 {
        let n = self.rotations.len().max(1) as f64;
        self.rotations.iter().map(|q| rotation_angle(*q)).sum::<f64>() / n
    }
}

/// The rotation by angle |v| about v (axis-angle), as a unit quaternion.
pub fn quat_exp(v: DVec3) -> DQuat {
    let angle = v.length();
    if angle < 1e-12 {
        DQuat::from_xyzw(0.5 * v.x, 0.5 * v.y, 0.5 * v.z, 1.0).normalize()
    } else {
        DQuat::from_axis_angle(v / angle, angle)
    }
}

/// The angle of a unit quaternion's rotation, in [0, π].
pub fn rotation_angle(q: DQuat) -> f64 {
    2.0 * q.w.abs().min(1.0).acos()
}

/// World-space skinning matrices (`world_j · inverse_bind_j`, as [`Rig::skin_matrices_world`])
/// of local transforms `local` with `correction` applied, in f64.
pub fn skin_matrices_f64(rig: &Rig, local: &[Trs], correction: &PoseCorrection) -> Vec<DMat4> {
    let mut world = vec![DMat4::IDENTITY; rig.joints.len()];
    for j in rig.parents_first() {
        let joint = &rig.joints[j];
        let parent = joint.parent.and_then(|p| world.get(p)).copied().unwrap_or(DMat4::IDENTITY);
        let trs = local.get(j).unwrap_or(&joint.rest);
        let c = correction.rotations.get(j).copied().unwrap_or(DQuat::IDENTITY);
        let mut t = trs.translation.as_dvec3();
        if joint.parent.is_none() {
            t += correction.root_translation;
        }
        let m = DMat4::from_scale_rotation_translation(trs.scale.as_dvec3(), trs.rotation.as_dquat() * c, t);
        world[j] = parent * joint.parent_offset.as_dmat4() * m;
    }
    let ibm = |j: usize| rig.inverse_bind.get(j).copied().unwrap_or(Mat4::IDENTITY).as_dmat4();
    world.iter().enumerate().map(|(j, w)| *w * ibm(j)).collect()
}

/// The 3 × 4 rows and rotation (w, x, y, z) of a skinning matrix in f64, as
/// [`crate::kernels::joint_rows_and_rotation`] forms them for the GPU.
pub fn rows_and_rotation_f64(m: &DMat4) -> ([f64; 12], [f64; 4]) {
    let c = m.to_cols_array_2d();
    let mut rows = [0.0; 12];
    for r in 0..3 {
        for k in 0..4 {
            rows[4 * r + k] = c[k][r];
        }
    }
    let lin = DMat3::from_mat4(*m);
    let unit = |v: DVec3| if v.length() > 0.0 { v.normalize() } else { v };
    let q = DQuat::from_mat3(&DMat3::from_cols(unit(lin.x_axis), unit(lin.y_axis), unit(lin.z_axis))).normalize();
    (rows, [q.w, q.x, q.y, q.z])
}

/// The loss's gradient with respect to `correction`'s tangent parameters (see
/// [`PoseCorrection::parameter_count`]), given `grad_joints`: per joint dL/d(its 12 rows, its
/// rotation), as the GPU's joint gradient holds them.
pub fn correction_gradient(
    rig: &Rig,
    local: &[Trs],
    correction: &PoseCorrection,
    grad_joints: &[[f64; 16]],
) -> Vec<f64> {
    const H: f64 = 1e-5;
    let base: Vec<[f64; 4]> =
        skin_matrices_f64(rig, local, correction).iter().map(|m| rows_and_rotation_f64(m).1).collect();
    // dL along a perturbed pose: Σ_j <grad_j, (f(+h) − f(−h)) / 2h>, each rotation sign-aligned
    // with the unperturbed one (q and −q are one rotation; the GPU saw `base`'s sign).
    let directional = |plus: &PoseCorrection, minus: &PoseCorrection| -> f64 {
        let (a, b) = (skin_matrices_f64(rig, local, plus), skin_matrices_f64(rig, local, minus));
        let mut sum = 0.0;
        for (j, g) in grad_joints.iter().enumerate().take(a.len()) {
            let ((ra, qa), (rb, qb)) = (rows_and_rotation_f64(&a[j]), rows_and_rotation_f64(&b[j]));
            let align = |q: [f64; 4]| {
                if (0..4).map(|c| q[c] * base[j][c]).sum::<f64>() < 0.0 {
                    q.map(|v| -v)
                } else {
                    q
                }
            };
            let (qa, qb) = (align(qa), align(qb));
            for e in 0..12 {
                sum += g[e] * (ra[e] - rb[e]);
            }
            for c in 0..4 {
                sum += g[12 + c] * (qa[c] - qb[c]);
            }
        }
        sum / (2.0 * H)
    };
    let count = correction.parameter_count();
    let mut grad = vec![0.0; count];
    for (p, out) in grad.iter_mut().enumerate() {
        let mut step = vec![0.0; count];
        step[p] = H;
        let mut plus = correction.clone();
        plus.retract(&step);
        step[p] = -H;
        let mut minus = correction.clone();
        minus.retract(&step);
        *out = directional(&plus, &minus);
    }
    grad
}

/// Adam over one frame's correction parameters (tangent space), on the CPU.
#[derive(Clone, Debug)]
pub struct PoseAdam {
    m: Vec<f64>,
    v: Vec<f64>,
    steps: u32,
}

impl PoseAdam {
    pub fn new(count: usize) -> Self {
        Self { m: vec![0.0; count], v: vec![0.0; count], steps: 0 }
    }

    /// Its state as JSON (checkpoints; f64 round-trips exactly).
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::json!({ "m": self.m, "v": self.v, "steps": self.steps })
    }

    /// The state [`to_json`](Self::to_json) wrote, or None for anything else.
    pub fn from_json(v: &serde_json::Value) -> Option<Self> {
        let list = |k: &str| -> Option<Vec<f64>> { v.get(k)?.as_array()?.iter().map(|x| x.as_f64()).collect() };
        let (m, s) = (list("m")?, list("v")?);
        let steps = u32::try_from(v.get("steps")?.as_u64()?).ok()?;
        (m.len() == s.len() && s.iter().all(|x| x.is_finite() && *x >= 0.0) && m.iter().all(|x| x.is_finite()))
            .then_some(Self { m, v: s, steps })
    }

    /// The step to retract by for gradient `grad`, rates `lr` per parameter.
    pub fn step(&mut self, grad: &[f64], lr: impl Fn(usize) -> f64) -> Vec<f64> {
        const B1: f64 = 0.9;
        const B2: f64 = 0.999;
        const EPS: f64 = 1e-15;
        self.steps += 1;
        let (c1, c2) = (1.0 - B1.powi(self.steps as i32), 1.0 - B2.powi(self.steps as i32));
        (0..grad.len())
            .map(|p| {
                self.m[p] = B1 * self.m[p] + (1.0 - B1) * grad[p];
                self.v[p] = B2 * self.v[p] + (1.0 - B2) * grad[p] * grad[p];
                -lr(p) * (self.m[p] / c1) / ((self.v[p] / c2).sqrt() + EPS)
            })
            .collect()
    }
}

/// f32 matrices for [`crate::kernels::GpuJointPose`].
pub fn to_f32(matrices: &[DMat4]) -> Vec<Mat4> {
    matrices.iter().map(DMat4::as_mat4).collect()
}
