//! Linear blend skinning of canonical Gaussians (the avatar issue's deformation before
//! projection): glsl/train/skin_forward.comp poses the canonical means and rotations with
//! per-Gaussian joint influences and the joints' transforms, glsl/train/skin_backward.comp
//! returns the gradient to the canonical means and rotations. Semantics:
//! [`crate::reference::skinning`].

use std::sync::Arc;

use glam::{Mat3, Mat4, Quat};

use super::adapter::{ReduceBindings, ReducePush};
use super::{check_capacity, check_len, groups_1d};
use crate::error::{Error, Result};
use crate::shaders::{self, spec};
use crate::vk::{Buffer, Context, Pass, Recorder};

const WANTED_WG: u32 = 64;

/// Per-Gaussian joint influences on the GPU: 4 joint indices (u32) and 4 weights per Gaussian.
pub struct GpuSkinWeights {
    pub joints: Buffer,
    pub weights: Buffer,
    len: u32,
    joint_count: u32,
}

impl GpuSkinWeights {
    /// Uploads influences for `joints.len()` Gaussians over a rig of `joint_count` joints;
    /// refuses a joint index out of range (with a nonzero weight), a negative or non-finite
    /// weight, and weights that do not sum to 1 within 1e-3.
    pub fn upload(ctx: &Arc<Context>, joints: &[[u32; 4]], weights: &[[f32; 4]], joint_count: u32) -> Result<Self> {
        if joints.len() != weights.len() {
            return Err(Error::InvalidArgument(format!(
                "skin: {} joint rows and {} weight rows",
                joints.len(),
                weights.len()
            )));
        }
        for (i, (j, w)) in joints.iter().zip(weights).enumerate() {
            let sum: f32 = w.iter().sum();
            if w.iter().any(|v| !(v.is_finite() && *v >= 0.0)) || (sum - 1.0).abs() > 1e-3 {
                return Err(Error::InvalidArgument(format!("skin: Gaussian {i}'s weights {w:?} (≥ 0, summing to 1)")));
            }
            if let Some(k) = (0..4).find(|&k| w[k] > 0.0 && j[k] >= joint_count) {
                return Err(Error::InvalidArgument(format!(
                    "skin: Gaussian {i}'s influence {k} names joint {}, the rig has {joint_count}",
                    j[k]
                )));
            }
        }
        let len = check_len("skin", joints.len())?;
        let pad = |n: usize| n.max(1);
        let mut jflat: Vec<u32> = joints.iter().flatten().copied().collect();
        let mut wflat: Vec<f32> = weights.iter().flatten().copied().collect();
        jflat.resize(pad(jflat.len()), 0);
        wflat.resize(pad(wflat.len()), 0.0);
        Ok(Self {
            joints: Buffer::from_slice(ctx, "skin joints", &jflat)?,
            weights: Buffer::from_slice(ctx, "skin weights", &wflat)?,
            len,
            joint_count,
        })
    }

    pub fn len(&self) -> u32 {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

/// One pose of a rig on the GPU: each joint's skinning transform as 3 × 4 rows and its
/// rotation as a unit quaternion (w, x, y, z).
pub struct GpuJointPose {
    pub transforms: Buffer,
    pub rotations: Buffer,
    joint_count: u32,
}

/// The 3 × 4 rows and the rotation (w, x, y, z) of a skinning matrix: its linear part with the
/// columns' scale divided out, as a quaternion (the rotation the Gaussians turn with).
pub fn joint_rows_and_rotation(m: &Mat4) -> ([f32; 12], [f32; 4]) {
    let c = m.to_cols_array_2d();
    let mut rows = [0.0f32; 12];
    for r in 0..3 {
        for k in 0..4 {
            rows[4 * r + k] = c[k][r];
        }
    }
    let lin = Mat3::from_mat4(*m);
    let unit = |v: glam::Vec3| if v.length() > 0.0 { v.normalize() } else { v };
    let q = Quat::from_mat3(&Mat3::from_cols(unit(lin.x_axis), unit(lin.y_axis), unit(lin.z_axis))).normalize();
    (rows, [q.w, q.x, q.y, q.z])
}

impl GpuJointPose {
    /// A pose of `matrices.len()` joints (column-major skinning matrices, e.g.
    /// `rig::Rig::skin_matrices`); refuses non-finite matrices.
    pub fn upload(ctx: &Arc<Context>, matrices: &[Mat4]) -> Result<Self> {
        let (rows, quats) = Self::flatten(matrices)?;
        Ok(Self {
            transforms: Buffer::from_slice(ctx, "joint transforms", &rows)?,
            rotations: Buffer::from_slice(ctx, "joint rotations", &quats)?,
            joint_count: check_len("joints", matrices.len())?,
        })
    }

    /// Replaces the pose (the same joint count).
    pub fn update(&self, matrices: &[Mat4]) -> Result<()> {
        if matrices.len() != self.joint_count as usize {
            return Err(Error::InvalidArgument(format!(
                "joint pose of {} joints updated with {}",
                self.joint_count,
                matrices.len()
            )));
        }
        let (rows, quats) = Self::flatten(matrices)?;
        self.transforms.upload(&rows)?;
        self.rotations.upload(&quats)
    }

    fn flatten(matrices: &[Mat4]) -> Result<(Vec<f32>, Vec<f32>)> {
        if matrices.is_empty() {
            return Err(Error::InvalidArgument("a rig pose of 0 joints".into()));
        }
        let mut rows = Vec::with_capacity(12 * matrices.len());
        let mut quats = Vec::with_capacity(4 * matrices.len());
        for (j, m) in matrices.iter().enumerate() {
            if !m.is_finite() {
                return Err(Error::InvalidArgument(format!("joint {j}'s skinning matrix is not finite")));
            }
            let (r, q) = joint_rows_and_rotation(m);
            rows.extend(r);
            quats.extend(q);
        }
        Ok((rows, quats))
    }

    pub fn joint_count(&self) -> u32 {
        self.joint_count
    }
}

crate::bindings! {
    /// glsl/train/skin_forward.comp.
    struct ForwardBindings {
        canonical_means: "CanonicalMeans",
        canonical_quats: "CanonicalQuats",
        skin_joints: "SkinJoints",
        skin_weights: "SkinWeights",
        joint_transforms: "JointTransforms",
        joint_quats: "JointQuats",
        means: "Means",
        quats: "Quats",
    }
}

crate::bindings! {
    /// glsl/train/skin_backward.comp.
    struct BackwardBindings {
        skin_joints: "SkinJoints",
        skin_weights: "SkinWeights",
        joint_transforms: "JointTransforms",
        joint_quats: "JointQuats",
        grad_means: "GradMeans",
        grad_quats: "GradQuats",
        grad_canonical_means: "GradCanonicalMeans",
        grad_canonical_quats: "GradCanonicalQuats",
    }
}

crate::bindings! {
    /// glsl/train/skin_joint_grad.comp.
    struct JointGradBindings {
        canonical_means: "CanonicalMeans",
        canonical_quats: "CanonicalQuats",
        skin_joints: "SkinJoints",
        skin_weights: "SkinWeights",
        joint_transforms: "JointTransforms",
        joint_quats: "JointQuats",
        grad_means: "GradMeans",
        grad_quats: "GradQuats",
        partials: "Partials",
    }
}

/// Gaussians per workgroup of glsl/train/skin_joint_grad.comp.
const JOINT_CHUNK: u32 = 64;
/// Chunks per dispatch of the joint gradient (its partial rows: 256 × joints × 16 floats).
const JOINT_ROWS: u32 = 256;
/// Floats per joint in the joint gradient: the 3 × 4 rows, then the rotation (w, x, y, z).
pub const JOINT_GRAD_WIDTH: u32 = 16;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct JointGradPush {
    n: u32,
    joints: u32,
    chunk_base: u32,
}

/// The joint gradient's per-chunk partial rows, for one skin and pose size.
pub struct JointGradScratch {
    partials: Buffer,
    rows: u32,
    joints: u32,
}

/// The skinning passes.
pub struct Skinning {
    forward: Pass<ForwardBindings<'static>>,
    backward: Pass<BackwardBindings<'static>>,
    joint_grad: Pass<JointGradBindings<'static>>,
    reduce: Pass<ReduceBindings<'static>>,
    wg: u32,
}

impl Skinning {
    pub fn new(ctx: &Arc<Context>) -> Result<Self> {
        let wg = ctx.info().workgroup_size(WANTED_WG);
        let spec = [(spec::WORKGROUP, wg)];
        Ok(Self {
            forward: Pass::new(ctx, shaders::SKIN_FORWARD, &spec)?,
            backward: Pass::new(ctx, shaders::SKIN_BACKWARD, &spec)?,
            joint_grad: Pass::new(ctx, shaders::SKIN_JOINT_GRAD, &[])?,
            reduce: Pass::new(ctx, shaders::MLP_GRAD_REDUCE, &spec)?,
            wg,
        })
    }

    fn check(skin: &GpuSkinWeights, pose: &GpuJointPose, rows: &[(&str, &Buffer, u32)]) -> Result<()> {
        if skin.joint_count > pose.joint_count {
            return Err(Error::InvalidArgument(format!(
                "skin over {} joints, pose of {}",
                skin.joint_count, pose.joint_count
            )));
        }
        let n = skin.len;
        for (what, b, width) in rows {
            check_capacity(what, b, check_len(what, n as usize * *width as usize)?)?;
        }
        Ok(())
    }

    /// Records the posed `means` [3n] and `quats` [4n] of the canonical ones (n = `skin.len()`).
    #[allow(clippy::too_many_arguments)]
    pub fn record_forward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        skin: &'a GpuSkinWeights,
        pose: &'a GpuJointPose,
        canonical_means: &'a Buffer,
        canonical_quats: &'a Buffer,
        means: &'a Buffer,
        quats: &'a Buffer,
    ) -> Result<()> {
        let rows = [
            ("canonical means", canonical_means, 3),
            ("canonical quats", canonical_quats, 4),
            ("posed means", means, 3),
            ("posed quats", quats, 4),
        ];
        Self::check(skin, pose, &rows)?;
        if skin.is_empty() {
            return Ok(());
        }
        let groups = self.groups(skin.len)?;
        let bindings = ForwardBindings {
            canonical_means,
            canonical_quats,
            skin_joints: &skin.joints,
            skin_weights: &skin.weights,
            joint_transforms: &pose.transforms,
            joint_quats: &pose.rotations,
            means,
            quats,
        };
        rec.dispatch(&self.forward, &bindings, bytemuck::bytes_of(&skin.len), groups)
    }

    /// Records the gradient to the canonical means [3n] and quats [4n] (overwritten) from the
    /// posed ones' (`grad_means`, `grad_quats`).
    #[allow(clippy::too_many_arguments)]
    pub fn record_backward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        skin: &'a GpuSkinWeights,
        pose: &'a GpuJointPose,
        grad_means: &'a Buffer,
        grad_quats: &'a Buffer,
        grad_canonical_means: &'a Buffer,
        grad_canonical_quats: &'a Buffer,
    ) -> Result<()> {
        let rows = [
            ("grad means", grad_means, 3),
            ("grad quats", grad_quats, 4),
            ("grad canonical means", grad_canonical_means, 3),
            ("grad canonical quats", grad_canonical_quats, 4),
        ];
        Self::check(skin, pose, &rows)?;
        if skin.is_empty() {
            return Ok(());
        }
        let groups = self.groups(skin.len)?;
        let bindings = BackwardBindings {
            skin_joints: &skin.joints,
            skin_weights: &skin.weights,
            joint_transforms: &pose.transforms,
            joint_quats: &pose.rotations,
            grad_means,
            grad_quats,
            grad_canonical_means,
            grad_canonical_quats,
        };
        rec.dispatch(&self.backward, &bindings, bytemuck::bytes_of(&skin.len), groups)
    }

    /// Scratch for [`record_joint_backward`](Self::record_joint_backward) over `skin` and a
    /// pose of `joints` joints.
    pub fn joint_scratch(&self, ctx: &Arc<Context>, skin: &GpuSkinWeights, joints: u32) -> Result<JointGradScratch> {
        let rows = skin.len.div_ceil(JOINT_CHUNK).clamp(1, JOINT_ROWS);
        let floats = rows as usize * joints.max(1) as usize * JOINT_GRAD_WIDTH as usize;
        Ok(JointGradScratch {
            partials: Buffer::with_len::<f32>(ctx, "joint gradient partials", floats)?,
            rows,
            joints,
        })
    }

    /// Records the gradient to the pose's joints (pose refinement): `grad_joints`
    /// [[`JOINT_GRAD_WIDTH`] × joints] (overwritten), per joint dL/d(its 3 × 4 rows, row-major)
    /// then dL/d(its rotation w, x, y, z), summed over the Gaussians in a fixed order (the same
    /// bits run to run). `grad_means`, `grad_quats`: the posed ones' gradients.
    #[allow(clippy::too_many_arguments)]
    pub fn record_joint_backward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        skin: &'a GpuSkinWeights,
        pose: &'a GpuJointPose,
        canonical_means: &'a Buffer,
        canonical_quats: &'a Buffer,
        grad_means: &'a Buffer,
        grad_quats: &'a Buffer,
        scratch: &'a JointGradScratch,
        grad_joints: &'a Buffer,
    ) -> Result<()> {
        let rows = [
            ("canonical means", canonical_means, 3),
            ("canonical quats", canonical_quats, 4),
            ("grad means", grad_means, 3),
            ("grad quats", grad_quats, 4),
        ];
        Self::check(skin, pose, &rows)?;
        let joints = pose.joint_count;
        if scratch.joints != joints || scratch.rows < skin.len.div_ceil(JOINT_CHUNK).min(JOINT_ROWS) {
            return Err(Error::InvalidArgument(format!(
                "joint gradient scratch for {} joints and {} chunk rows, used for {joints} joints and {} Gaussians",
                scratch.joints, scratch.rows, skin.len
            )));
        }
        let params = joints * JOINT_GRAD_WIDTH;
        check_capacity("grad joints", grad_joints, params)?;
        if skin.is_empty() {
            return rec.fill(grad_joints, 0, None);
        }
        let bindings = JointGradBindings {
            canonical_means,
            canonical_quats,
            skin_joints: &skin.joints,
            skin_weights: &skin.weights,
            joint_transforms: &pose.transforms,
            joint_quats: &pose.rotations,
            grad_means,
            grad_quats,
            partials: &scratch.partials,
        };
        let reduce_groups = groups_1d(self.reduce.context().info(), u64::from(params).div_ceil(u64::from(self.wg)))?;
        let chunks = skin.len.div_ceil(JOINT_CHUNK);
        let mut base = 0;
        while base < chunks {
            let push = JointGradPush { n: skin.len, joints, chunk_base: base };
            rec.dispatch(&self.joint_grad, &bindings, bytemuck::bytes_of(&push), [scratch.rows, joints, 1])?;
            let reduce = ReducePush { params, rows: scratch.rows, accumulate: u32::from(base > 0) };
            let reduce_bindings = ReduceBindings { partials: &scratch.partials, grad_params: grad_joints };
            rec.dispatch(&self.reduce, &reduce_bindings, bytemuck::bytes_of(&reduce), reduce_groups)?;
            base += scratch.rows;
        }
        Ok(())
    }

    fn groups(&self, n: u32) -> Result<[u32; 3]> {
        groups_1d(self.forward.context().info(), u64::from(n).div_ceil(u64::from(self.wg)))
    }
}
