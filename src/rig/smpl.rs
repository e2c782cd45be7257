//! SMPL-family body models (SMPL, SMPL+H, SMPL-X) from the `.npz` the user supplies (issue 12
//! item 1): their licences forbid redistribution, so vksplat never ships or downloads one;
//! tests build small synthetic models in the same layout.
//!
//! Members read: `v_template` [V, 3], `shapedirs` [V, 3, B], `J_regressor` [J, V], `weights`
//! [V, J], `kintree_table` [2, J] (row 0: each joint's parent; the root's is -1 or 2³²−1) and
//! `f` [F, 3]. Every other member (`posedirs`, hand PCA components, strings, pickled objects) is
//! skipped unread. The shaped template is `v_template + shapedirs · betas`, the joints
//! `J_regressor · shaped`; each joint's rest transform is the translation from its parent's
//! joint (rotation identity), its inverse bind matrix the translation by −J; each vertex keeps
//! its four largest weights, renormalised. Not applied: the pose blend shapes (`posedirs`) and
//! expression blend shapes.

use std::path::Path;

use glam::{Mat4, Quat, Vec3};

use super::{Joint, Rig, SkinnedMesh, Trs};
use crate::error::{Error, Result};
use crate::io::{load_npz_members, NpyArray};

const MEMBERS: [&str; 6] = ["v_template", "shapedirs", "J_regressor", "weights", "kintree_table", "f"];

/// SMPL's 24 joint names; SMPL+H and SMPL-X share the first 22.
const SMPL_BODY: [&str; 24] = [
    "pelvis",
    "left_hip",
    "right_hip",
    "spine1",
    "left_knee",
    "right_knee",
    "spine2",
    "left_ankle",
    "right_ankle",
    "spine3",
    "left_foot",
    "right_foot",
    "neck",
    "left_collar",
    "right_collar",
    "head",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_hand",
    "right_hand",
];

const HAND: [&str; 15] = [
    "index1", "index2", "index3", "middle1", "middle2", "middle3", "pinky1", "pinky2", "pinky3", "ring1", "ring2",
    "ring3", "thumb1", "thumb2", "thumb3",
];

/// The joint names of a model with `count` joints: SMPL (24), SMPL+H (52), SMPL-X (55), else
/// `joint N`.
pub fn smpl_joint_names(count: usize) -> Vec<String> {
    let hands = |names: &mut Vec<String>| {
        for side in ["left", "right"] {
            names.extend(HAND.iter().map(|h| format!("{side}_{h}")));
        }
    };
    let mut names: Vec<String> = Vec::with_capacity(count);
    match count {
        24 => names.extend(SMPL_BODY.iter().map(|s| s.to_string())),
        52 => {
            names.extend(SMPL_BODY[..22].iter().map(|s| s.to_string()));
            hands(&mut names);
        }
        55 => {
            names.extend(SMPL_BODY[..22].iter().map(|s| s.to_string()));
            names.extend(["jaw", "left_eye_smplhf", "right_eye_smplhf"].iter().map(|s| s.to_string()));
            hands(&mut names);
        }
        _ => names.extend((0..count).map(|j| format!("joint {j}"))),
    }
    names
}

/// Which joints an SMPL-X-style pose parameter drives, for a model of `joints` joints: `(key,
/// first joint, joint count)`. SMPL (24): `body_pose` is joints 1..24 (its hands included);
/// SMPL+H (52): body 1..22, hands 22..37 and 37..52; SMPL-X (55): body 1..22, `jaw_pose` 22,
/// `leye_pose` 23, `reye_pose` 24, hands 25..40 and 40..55.
pub fn smpl_pose_keys(joints: usize) -> Vec<(&'static str, usize, usize)> {
    let mut keys = vec![("global_orient", 0, 1)];
    match joints {
        24 => keys.push(("body_pose", 1, 23)),
        52 => keys.extend([("body_pose", 1, 21), ("left_hand_pose", 22, 15), ("right_hand_pose", 37, 15)]),
        55 => keys.extend([
            ("body_pose", 1, 21),
            ("jaw_pose", 22, 1),
            ("leye_pose", 23, 1),
            ("reye_pose", 24, 1),
            ("left_hand_pose", 25, 15),
            ("right_hand_pose", 40, 15),
        ]),
        j => keys.push(("body_pose", 1, j.saturating_sub(1))),
    }
    keys
}

impl Rig {
    /// Loads an SMPL-family model `.npz` (see the module's documentation) shaped by `betas`
    /// (the first `betas.len()` shape components; empty: the template). Errors name the file
    /// and the member.
    pub fn load_smpl_npz(path: impl AsRef<Path>, betas: &[f32]) -> Result<Rig> {
        let path = path.as_ref();
        let npz = load_npz_members(path, &MEMBERS)?;
        let bad = |why: String| Error::Format { path: path.to_path_buf(), reason: why };
        let get = |name: &str, rank: usize| -> Result<&NpyArray> {
            let a = npz.get(name).ok_or_else(|| bad(format!("no member {name:?} (an SMPL-family model has it)")))?;
            if a.shape.len() != rank {
                return Err(bad(format!("{name} has shape {:?}, rank {rank} expected", a.shape)));
            }
            Ok(a)
        };
        let template = get("v_template", 2)?;
        let (v, three) = (template.shape[0], template.shape[1]);
        if three != 3 || v == 0 {
            return Err(bad(format!("v_template has shape {:?}, [V, 3] expected", template.shape)));
        }
        let shapedirs = get("shapedirs", 3)?;
        if shapedirs.shape[..2] != [v, 3] {
            return Err(bad(format!("shapedirs has shape {:?}, [{v}, 3, B] expected", shapedirs.shape)));
        }
        let b = shapedirs.shape[2];
        if betas.len() > b {
            return Err(bad(format!("{} betas given; the model has {b} shape components", betas.len())));
        }
        if let Some(i) = betas.iter().position(|x| !x.is_finite()) {
            return Err(Error::InvalidArgument(format!("beta {i} is {}", betas[i])));
        }
        let regressor = get("J_regressor", 2)?;
        let j = regressor.shape[0];
        if regressor.shape[1] != v || j == 0 {
            return Err(bad(format!("J_regressor has shape {:?}, [J, {v}] expected", regressor.shape)));
        }
        let weights = get("weights", 2)?;
        if weights.shape != [v, j] {
            return Err(bad(format!("weights has shape {:?}, [{v}, {j}] expected", weights.shape)));
        }
        let kintree = get("kintree_table", 2)?;
        if kintree.shape != [2, j] {
            return Err(bad(format!("kintree_table has shape {:?}, [2, {j}] expected", kintree.shape)));
        }
        let faces = get("f", 2)?;
        if faces.shape.get(1) != Some(&3) {
            return Err(bad(format!("f has shape {:?}, [F, 3] expected", faces.shape)));
        }
        let finite = |name: &str, a: &[f64]| match a.iter().position(|x| !x.is_finite()) {
            Some(i) => Err(bad(format!("{name}: value {i} is {}", a[i]))),
            None => Ok(()),
        };
        let (t, sd, jr, w) = (template.to_f64(), shapedirs.to_f64(), regressor.to_f64(), weights.to_f64());
        for (name, a) in [("v_template", &t), ("shapedirs", &sd), ("J_regressor", &jr), ("weights", &w)] {
            finite(name, a)?;
        }
        // The shaped template and the joints.
        let mut shaped = t.clone();
        for (k, &beta) in betas.iter().enumerate() {
            for (e, s) in shaped.iter_mut().enumerate() {
                *s += sd[e * b + k] * f64::from(beta);
            }
        }
        let mut joints_at = vec![[0.0f64; 3]; j];
        for (ji, at) in joints_at.iter_mut().enumerate() {
            for vi in 0..v {
                let r = jr[ji * v + vi];
                if r != 0.0 {
                    for c in 0..3 {
                        at[c] += r * shaped[3 * vi + c];
                    }
                }
            }
        }
        let parents_raw = kintree.to_f64();
        let mut joints = Vec::with_capacity(j);
        let names = smpl_joint_names(j);
        for ji in 0..j {
            let p = parents_raw[ji];
            let parent = if p < 0.0 || p >= j as f64 {
                None
            } else if p.fract() == 0.0 && (p as usize) < ji {
                Some(p as usize)
            } else {
                return Err(bad(format!("kintree_table: joint {ji}'s parent {p} is not an earlier joint")));
            };
            if parent.is_none() && ji != 0 {
                return Err(bad(format!("kintree_table: joint {ji} has no parent (only joint 0 may be the root)")));
            }
            let here = Vec3::from_array(joints_at[ji].map(|x| x as f32));
            let from = parent.map(|p| Vec3::from_array(joints_at[p].map(|x| x as f32))).unwrap_or(Vec3::ZERO);
            joints.push(Joint {
                name: names[ji].clone(),
                parent,
                rest: Trs { translation: here - from, rotation: Quat::IDENTITY, scale: Vec3::ONE },
                parent_offset: Mat4::IDENTITY,
            });
        }
        let inverse_bind =
            joints_at.iter().map(|p| Mat4::from_translation(-Vec3::from_array(p.map(|x| x as f32)))).collect();
        // Four largest influences per vertex.
        let mut vjoints = Vec::with_capacity(v);
        let mut vweights = Vec::with_capacity(v);
        for vi in 0..v {
            let row = &w[vi * j..(vi + 1) * j];
            let mut order: Vec<usize> = (0..j).collect();
            order.sort_by(|&a, &c| row[c].total_cmp(&row[a]).then(a.cmp(&c)));
            let top: Vec<usize> = order.into_iter().take(4).collect();
            let sum: f64 = top.iter().map(|&k| row[k].max(0.0)).sum();
            if sum <= 0.0 {
                return Err(bad(format!("weights: vertex {vi} has no positive weight")));
            }
            let mut js = [0u32; 4];
            let mut ws = [0.0f32; 4];
            for (slot, &k) in top.iter().enumerate() {
                js[slot] = k as u32;
                ws[slot] = (row[k].max(0.0) / sum) as f32;
            }
            vjoints.push(js);
            vweights.push(ws);
        }
        let f = faces.to_f64();
        let mut indices = Vec::with_capacity(f.len());
        for (e, &x) in f.iter().enumerate() {
            if !(x >= 0.0 && x.fract() == 0.0 && (x as usize) < v) {
                return Err(bad(format!("f: index {e} is {x}, the model has {v} vertices")));
            }
            indices.push(x as u32);
        }
        let positions = shaped.chunks_exact(3).map(|c| [c[0] as f32, c[1] as f32, c[2] as f32]).collect();
        let mesh = SkinnedMesh { positions, normals: None, joints: vjoints, weights: vweights, indices };
        Ok(Rig { joints, inverse_bind, mesh: Some(mesh), mesh_node_world: Mat4::IDENTITY, animations: Vec::new() })
    }

    /// Local transforms from per-joint axis-angle rotations (radians; joints past the slice keep
    /// their rest rotation) and a translation added to the root joints': an SMPL-style pose.
    pub fn local_pose_axis_angle(&self, axis_angles: &[[f32; 3]], translation: [f32; 3]) -> Result<Vec<Trs>> {
        let mut pose = self.bind_pose();
        for (j, (trs, aa)) in pose.iter_mut().zip(axis_angles).enumerate() {
            let v = Vec3::from_array(*aa);
            if !v.is_finite() {
                return Err(Error::InvalidArgument(format!("joint {j}'s rotation {aa:?} is not finite")));
            }
            if v.length() > 0.0 {
                trs.rotation = (trs.rotation * Quat::from_axis_angle(v.normalize(), v.length())).normalize();
            }
        }
        let t = Vec3::from_array(translation);
        if !t.is_finite() {
            return Err(Error::InvalidArgument(format!("translation {translation:?} is not finite")));
        }
        for (trs, joint) in pose.iter_mut().zip(&self.joints) {
            if joint.parent.is_none() {
                trs.translation += t;
            }
        }
        Ok(pose)
    }
}
