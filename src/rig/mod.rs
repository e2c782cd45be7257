//! Skinned rigs from glTF 2.0: a skin's joint hierarchy, its inverse bind matrices, the mesh that
//! uses it (positions, normals, 4 joints and weights per vertex) and the animations that drive
//! its joints, plus the CPU pose and linear-blend-skinning (LBS) maths that a GPU skinning pass
//! is checked against.
//!
//! Conventions are glTF's: right-handed, +Y up, metres (a file may still put a Z-up model under
//! a rotating root node, which is then part of the joints' world transforms), quaternions
//! `xyzw`, and a node's local transform `T · R · S`. Matrices are glam's (column-major, acting on
//! column vectors: `world = parent · local`). [`Rig::load_gltf`] reads the first skin of a
//! `.gltf` (embedded base64 or external buffers) or `.glb` file; morph targets, cameras,
//! materials and images are ignored.

pub mod canonical;
mod load;
mod smpl;

pub use canonical::{gaussians_on_surface, CanonicalGaussians};
pub use smpl::{smpl_joint_names, smpl_pose_keys};

use glam::{DMat4, DVec4, Mat4, Quat, Vec3, Vec4};

use crate::{Error, Result};

/// A translation, rotation and scale: the local transform of a joint (`T · R · S`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Trs {
    /// Translation.
    pub translation: Vec3,
    /// Rotation (unit quaternion).
    pub rotation: Quat,
    /// Per-axis scale.
    pub scale: Vec3,
}

impl Trs {
    /// The transform as a matrix, `T · R · S`.
    pub fn matrix(&self) -> Mat4 {
        Mat4::from_scale_rotation_translation(self.scale, self.rotation, self.translation)
    }
}

/// One joint of a skin.
#[derive(Clone, Debug)]
pub struct Joint {
    /// The node's name (`node N` when the file gives none).
    pub name: String,
    /// Index in [`Rig::joints`] of the nearest ancestor node that is also a joint.
    pub parent: Option<usize>,
    /// The node's own (rest) local transform.
    pub rest: Trs,
    /// The fixed transform between the parent joint's space (the scene root for a root joint)
    /// and this node's parent space: the product of the local transforms of the non-joint nodes
    /// in between, identity when this node's parent is the parent joint. Those nodes keep their
    /// file transforms: animation channels on non-joint nodes are not applied.
    pub parent_offset: Mat4,
}

/// The mesh that uses the skin: all triangle primitives of the skinned node's mesh merged into
/// one vertex list, in the mesh node's space.
#[derive(Clone, Debug)]
pub struct SkinnedMesh {
    /// Vertex positions.
    pub positions: Vec<[f32; 3]>,
    /// Vertex normals, when every merged primitive has them.
    pub normals: Option<Vec<[f32; 3]>>,
    /// Four joint indices per vertex, into [`Rig::joints`] (checked in range on load).
    pub joints: Vec<[u32; 4]>,
    /// Four weights per vertex, normalised on load to sum to 1.
    pub weights: Vec<[f32; 4]>,
    /// Triangle list (3 indices per triangle) into the merged vertices.
    pub indices: Vec<u32>,
}

/// The animated property of a channel.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Property {
    /// The joint's translation.
    Translation,
    /// The joint's rotation.
    Rotation,
    /// The joint's scale.
    Scale,
}

/// How a channel interpolates between keys.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Interpolation {
    /// The previous key's value until the next key.
    Step,
    /// Linear for vectors, normalised shortest-path slerp for rotations.
    Linear,
    /// Cubic Hermite spline with per-key tangents (glTF Appendix C).
    CubicSpline,
}

/// One animated property of one joint.
#[derive(Clone, Debug)]
pub struct Channel {
    /// Index in [`Rig::joints`].
    pub joint: usize,
    /// What is animated.
    pub property: Property,
    /// How keys are interpolated.
    pub interpolation: Interpolation,
    /// Key times in seconds, strictly increasing (at least one).
    pub times: Vec<f32>,
    /// One value per key (vec3 padded with 0, or quaternion `xyzw`); for `CubicSpline`, three
    /// per key as glTF stores them: in-tangent, value, out-tangent.
    pub values: Vec<[f32; 4]>,
}

/// One animation clip, reduced to the channels that drive the skin's joints.
#[derive(Clone, Debug)]
pub struct Animation {
    /// The clip's name (`animation N` when the file gives none).
    pub name: String,
    /// Channels on the skin's joints (channels on other nodes and morph weights are dropped).
    pub channels: Vec<Channel>,
    /// The last key time over all channels, in seconds (the clip runs from 0).
    pub duration: f32,
}

/// A skin loaded from glTF: joints, inverse bind matrices, its mesh and animations.
#[derive(Clone, Debug)]
pub struct Rig {
    /// The skin's joints, in the skin's joint order (the order `SkinnedMesh::joints` indexes).
    pub joints: Vec<Joint>,
    /// One inverse bind matrix per joint (identity where the file gives none).
    pub inverse_bind: Vec<Mat4>,
    /// The first mesh whose node uses the skin, if any.
    pub mesh: Option<SkinnedMesh>,
    /// World transform of the node that uses the skin (identity without a mesh).
    pub mesh_node_world: Mat4,
    /// The file's animations, in file order.
    pub animations: Vec<Animation>,
}

impl Rig {
    /// The rest local transform of every joint.
    pub fn bind_pose(&self) -> Vec<Trs> {
        self.joints.iter().map(|j| j.rest).collect()
    }

    /// Every joint's local transform at `time` seconds of animation `animation`: the rest pose
    /// with each channel sampled at `time` clamped to that channel's first and last keys.
    pub fn local_pose(&self, animation: usize, time: f32) -> Result<Vec<Trs>> {
        let anim = self
            .animations
            .get(animation)
            .ok_or_else(|| Error::InvalidArgument(format!("animation {animation} of {}", self.animations.len())))?;
        if !time.is_finite() {
            return Err(Error::InvalidArgument(format!("animation time {time} is not finite")));
        }
        let mut pose = self.bind_pose();
        for ch in &anim.channels {
            let (Some(trs), Some(v)) = (pose.get_mut(ch.joint), ch.sample(time)) else { continue };
            match ch.property {
                Property::Translation => trs.translation = v.truncate(),
                Property::Rotation => trs.rotation = Quat::from_vec4(v).normalize(),
                Property::Scale => trs.scale = v.truncate(),
            }
        }
        Ok(pose)
    }

    /// The joint indices with every parent before its children (sorted by depth; the walks are
    /// capped at the joint count, so a cycle cannot hang): the order forward kinematics visits.
    pub fn parents_first(&self) -> Vec<usize> {
        let n = self.joints.len();
        let depth = |mut j: usize| {
            let mut d = 0;
            while let Some(p) = self.joints.get(j).and_then(|jt| jt.parent) {
                if d > n {
                    break;
                }
                d += 1;
                j = p;
            }
            d
        };
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by_key(|&j| depth(j));
        order
    }

    /// World transform of every joint for local transforms `local` (indexed like `joints`;
    /// missing entries take the rest pose), through the hierarchy including the fixed transforms
    /// of non-joint ancestors.
    pub fn world_matrices(&self, local: &[Trs]) -> Vec<Mat4> {
        let mut world = vec![Mat4::IDENTITY; self.joints.len()];
        for j in self.parents_first() {
            let joint = &self.joints[j];
            let parent = joint.parent.and_then(|p| world.get(p)).copied().unwrap_or(Mat4::IDENTITY);
            let trs = local.get(j).unwrap_or(&joint.rest);
            world[j] = parent * joint.parent_offset * trs.matrix();
        }
        world
    }

    /// The glTF joint matrices `inverse(mesh_node_world) · world_j · inverse_bind_j`: skinning
    /// with these gives positions in the mesh node's space (as the glTF spec's skinning
    /// shader does before applying the mesh node's own world transform).
    pub fn skin_matrices(&self, world: &[Mat4]) -> Vec<Mat4> {
        let to_mesh = self.mesh_node_world.inverse();
        self.skin_matrices_world(world).into_iter().map(|m| to_mesh * m).collect()
    }

    /// `world_j · inverse_bind_j`: skinning with these gives world-space positions.
    pub fn skin_matrices_world(&self, world: &[Mat4]) -> Vec<Mat4> {
        let ibm = |j: usize| self.inverse_bind.get(j).copied().unwrap_or(Mat4::IDENTITY);
        world.iter().enumerate().map(|(j, w)| *w * ibm(j)).collect()
    }

    /// The sorted, distinct key times over all channels of animation `animation` (empty for an
    /// index out of range).
    pub fn keyframe_times(&self, animation: usize) -> Vec<f32> {
        let Some(anim) = self.animations.get(animation) else { return Vec::new() };
        let mut t: Vec<f32> = anim.channels.iter().flat_map(|c| c.times.iter().copied()).collect();
        t.sort_by(f32::total_cmp);
        t.dedup();
        t
    }
}

impl Channel {
    /// The channel's value at `time` (clamped to the key range); `None` for a channel without
    /// keys or with too few values.
    fn sample(&self, time: f32) -> Option<Vec4> {
        let times = &self.times;
        let (first, last) = (*times.first()?, *times.last()?);
        let t = time.max(first).min(last);
        let cubic = self.interpolation == Interpolation::CubicSpline;
        let value = |k: usize| self.values.get(if cubic { 3 * k + 1 } else { k }).map(|v| Vec4::from_array(*v));
        // The last key at or before t.
        let k = times.partition_point(|&x| x <= t).saturating_sub(1);
        if k + 1 >= times.len() {
            return value(k);
        }
        let (v0, v1) = (value(k)?, value(k + 1)?);
        let dt = times[k + 1] - times[k];
        let s = (t - times[k]) / dt;
        let rotation = self.property == Property::Rotation;
        Some(match self.interpolation {
            Interpolation::Step => v0,
            Interpolation::Linear if rotation => {
                let (q0, q1) = (Quat::from_vec4(v0).normalize(), Quat::from_vec4(v1).normalize());
                Vec4::from(q0.slerp(q1, s).normalize())
            }
            Interpolation::Linear => v0.lerp(v1, s),
            Interpolation::CubicSpline => {
                let out0 = Vec4::from_array(*self.values.get(3 * k + 2)?);
                let in1 = Vec4::from_array(*self.values.get(3 * (k + 1))?);
                let (s2, s3) = (s * s, s * s * s);
                let p = (2.0 * s3 - 3.0 * s2 + 1.0) * v0
                    + dt * (s3 - 2.0 * s2 + s) * out0
                    + (-2.0 * s3 + 3.0 * s2) * v1
                    + dt * (s3 - s2) * in1;
                if rotation {
                    Vec4::from(Quat::from_vec4(p).normalize())
                } else {
                    p
                }
            }
        })
    }
}

/// Linear blend skinning in f64, the CPU reference for GPU skinning: each vertex becomes
/// `Σ_k w_k · M_{j_k} · [p, 1]` with `skin` from [`Rig::skin_matrices`] (mesh-node space) or
/// [`Rig::skin_matrices_world`] (world space). Influences whose joint has no matrix are skipped.
pub fn skin_positions_f64(mesh: &SkinnedMesh, skin: &[Mat4]) -> Vec<[f64; 3]> {
    let skin: Vec<DMat4> = skin.iter().map(Mat4::as_dmat4).collect();
    let influences = mesh.joints.iter().zip(&mesh.weights);
    mesh.positions
        .iter()
        .zip(influences)
        .map(|(p, (joints, weights))| {
            let p = DVec4::new(p[0] as f64, p[1] as f64, p[2] as f64, 1.0);
            let mut acc = DVec4::ZERO;
            for (&j, &w) in joints.iter().zip(weights) {
                if let Some(m) = skin.get(j as usize) {
                    acc += w as f64 * (*m * p);
                }
            }
            [acc.x, acc.y, acc.z]
        })
        .collect()
}
