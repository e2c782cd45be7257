//! Body parts of an avatar (issue 12 item 6, the hands): a part is a set of the rig's joints
//! (named ones and everything below them, or the rig's hand joints by default); the Gaussians
//! whose largest skinning weight is on one of them are the part's. The trainer
//! ([`super::train`]) gives a part its own Gaussians sampled on its surface (`gaussians`), its
//! own decoder of finer planes and its own MLP over its Gaussians ([`super::decoder`], the
//! body's decoder then covers the rest), and an image loss weighted up inside its projected box
//! in each frame (`loss_weight`).
//!
//! A part's Gaussians are the avatar's last ones ([`order_part_last`]), so its decoder covers a
//! run of rows.

use std::str::FromStr;

use glam::Vec3;

use super::decoder::{dominant_joints, DecoderConfig};
use crate::camera::Camera;
use crate::error::{Error, Result};
use crate::rig::{CanonicalGaussians, Rig, SkinnedMesh};

/// Words in a joint's name (lower-cased) that make it a hand joint (glTF rigs, Mixamo, SMPL's
/// `left_wrist` / `left_hand`, SMPL-X's finger joints).
const HAND_WORDS: [&str; 8] = ["hand", "wrist", "finger", "thumb", "index", "middle", "ring", "pinky"];

/// `--part NAME[=JOINT,JOINT,...]`: a part's name and the joints that root it (`None`: the
/// part's default, which only `hands` has).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PartSpec {
    pub name: String,
    pub joints: Option<Vec<String>>,
}

impl FromStr for PartSpec {
    type Err = String;

    fn from_str(s: &str) -> std::result::Result<Self, String> {
        let (name, joints) = match s.split_once('=') {
            Some((n, j)) => {
                let list: Vec<String> = j.split(',').map(|x| x.trim().to_string()).collect();
                if list.iter().any(String::is_empty) {
                    return Err(format!("--part {s}: an empty joint name (NAME=JOINT,JOINT,...)"));
                }
                (n.trim(), Some(list))
            }
            None => (s.trim(), None),
        };
        if name.is_empty() || !name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-') {
            return Err(format!("--part {s}: the part's name must be letters, digits, '_' or '-'"));
        }
        Ok(Self { name: name.to_string(), joints })
    }
}

/// A part resolved on a rig: its joints (the named ones and their descendants), sorted.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BodyPart {
    pub name: String,
    pub joints: Vec<usize>,
}

impl BodyPart {
    /// Resolves `spec` on `rig`: every named joint must exist; `hands` without joints takes the
    /// joints whose names say hand, wrist or a finger. Errors name what is missing.
    pub fn resolve(rig: &Rig, spec: &PartSpec) -> Result<Self> {
        let roots: Vec<usize> = match &spec.joints {
            Some(names) => names
                .iter()
                .map(|n| {
                    rig.joints.iter().position(|j| &j.name == n).ok_or_else(|| {
                        Error::InvalidArgument(format!(
                            "--part {}: the rig has no joint {n:?} (its joints: {})",
                            spec.name,
                            joint_list(rig)
                        ))
                    })
                })
                .collect::<Result<_>>()?,
            None if spec.name == "hands" => {
                let found: Vec<usize> = rig
                    .joints
                    .iter()
                    .enumerate()
                    .filter(|(_, j)| {
                        let lower = j.name.to_lowercase();
                        HAND_WORDS.iter().any(|w| lower.contains(w))
                    })
                    .map(|(i, _)| i)
                    .collect();
                if found.is_empty() {
                    return Err(Error::InvalidArgument(format!(
                        "--part hands: no joint of the rig is named like a hand ({}); name them: --part \
                         hands=JOINT,JOINT (its joints: {})",
                        HAND_WORDS.join(", "),
                        joint_list(rig)
                    )));
                }
                found
            }
            None => {
                return Err(Error::InvalidArgument(format!(
                    "--part {}: name its joints (--part {}=JOINT,JOINT; only hands has a default)",
                    spec.name, spec.name
                )))
            }
        };
        let mut inside = vec![false; rig.joints.len()];
        for r in roots {
            inside[r] = true;
        }
        // Descendants: a joint is inside when its parent is (parents come first in this walk).
        for j in rig.parents_first() {
            if let Some(p) = rig.joints[j].parent {
                inside[j] |= inside[p];
            }
        }
        let joints: Vec<usize> = (0..rig.joints.len()).filter(|&j| inside[j]).collect();
        Ok(Self { name: spec.name.clone(), joints })
    }

    pub fn contains(&self, joint: u32) -> bool {
        self.joints.binary_search(&(joint as usize)).is_ok()
    }

    /// Which of the Gaussians (influences `joints`, `weights`) are the part's.
    pub fn members(&self, joints: &[[u32; 4]], weights: &[[f32; 4]]) -> Vec<bool> {
        dominant_joints(joints, weights).into_iter().map(|j| self.contains(j)).collect()
    }

    /// The template restricted to the part: the triangles whose three vertices' largest weights
    /// are on the part's joints. `None` when there is none.
    pub fn mesh(&self, mesh: &SkinnedMesh) -> Option<SkinnedMesh> {
        let member = self.members(&mesh.joints, &mesh.weights);
        let indices: Vec<u32> = mesh
            .indices
            .chunks_exact(3)
            .filter(|t| t.iter().all(|&v| member.get(v as usize).copied().unwrap_or(false)))
            .flatten()
            .copied()
            .collect();
        (!indices.is_empty()).then(|| SkinnedMesh { indices, ..mesh.clone() })
    }

    /// The part's pixel box in `camera` when `rig` is posed by world-space joint matrices
    /// `skin`: the bounds of its template vertices (skinned in f64), 10 % wider on each side
    /// and 2 pixels more, clamped to the image: `[x0, y0, x1, y1)`. `None` when no vertex is in
    /// front of the camera or the box misses the image.
    pub fn pixel_box(&self, mesh: &SkinnedMesh, skin: &[glam::Mat4], camera: &Camera) -> Option<[u32; 4]> {
        let member = self.members(&mesh.joints, &mesh.weights);
        let posed = crate::rig::skin_positions_f64(mesh, skin);
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for (p, _) in posed.iter().zip(&member).filter(|(_, &m)| m) {
            let q = camera.world_to_camera.transform_point3(Vec3::new(p[0] as f32, p[1] as f32, p[2] as f32));
            if let Some(px) = camera.project_f64(q.to_array().map(f64::from)) {
                for a in 0..2 {
                    lo[a] = lo[a].min(px[a]);
                    hi[a] = hi[a].max(px[a]);
                }
            }
        }
        if !(lo[0] <= hi[0] && lo[1] <= hi[1]) {
            return None;
        }
        let size = [f64::from(camera.width), f64::from(camera.height)];
        let mut b = [0u32; 4];
        for a in 0..2 {
            let pad = 0.1 * (hi[a] - lo[a]) + 2.0;
            let (l, h) = ((lo[a] - pad).floor().max(0.0), (hi[a] + pad).ceil().min(size[a]));
            if l >= h || l.is_nan() || h.is_nan() {
                return None;
            }
            b[a] = l as u32;
            b[a + 2] = h as u32;
        }
        Some(b)
    }
}

fn joint_list(rig: &Rig) -> String {
    let names: Vec<&str> = rig.joints.iter().map(|j| j.name.as_str()).collect();
    if names.len() > 24 {
        format!("{}, … ({} in all)", names[..24].join(", "), names.len())
    } else {
        names.join(", ")
    }
}

/// How a part trains: its joints, its own Gaussians, its loss weight and its decoder.
#[derive(Clone, Debug, PartialEq)]
pub struct PartConfig {
    pub spec: PartSpec,
    /// Gaussians sampled on the part's surface on top of the body's (which also put some on
    /// it): the part's own budget.
    pub gaussians: usize,
    /// The image loss inside the part's projected box is weighted this much (1: as elsewhere):
    /// the L1 term there counts `loss_weight` times (a per-pixel weight of the loss mask; the
    /// D-SSIM term, nearly scale-free, about as before).
    pub loss_weight: f32,
    /// The part's own decoder (the body's decoder must be on too), over the part's box.
    pub decoder: Option<DecoderConfig>,
}

impl PartConfig {
    /// The hands with 2,000 Gaussians of their own, their loss weighted 4×, and a triplane of
    /// twice the default resolutions.
    pub fn hands() -> Self {
        let d = DecoderConfig::default();
        Self {
            spec: PartSpec { name: "hands".into(), joints: None },
            gaussians: 2_000,
            loss_weight: 4.0,
            decoder: Some(DecoderConfig { resolutions: d.resolutions.iter().map(|r| 2 * r).collect(), ..d }),
        }
    }

    pub fn check(&self) -> Result<()> {
        if !(self.loss_weight.is_finite() && self.loss_weight > 0.0) {
            return Err(Error::InvalidArgument(format!(
                "--part-weight {}: must be a finite number > 0",
                self.loss_weight
            )));
        }
        Ok(())
    }
}

/// Reorders `init` so the part's Gaussians (`member`) come last, keeping each side's order;
/// returns where the part's start.
pub fn order_part_last(init: &mut CanonicalGaussians, member: &[bool]) -> usize {
    let order: Vec<usize> =
        (0..member.len()).filter(|&i| !member[i]).chain((0..member.len()).filter(|&i| member[i])).collect();
    let first = member.iter().filter(|&&m| !m).count();
    init.scene = init.scene.select(&order);
    init.joints = order.iter().map(|&i| init.joints[i]).collect();
    init.weights = order.iter().map(|&i| init.weights[i]).collect();
    first
}

/// `extra`'s Gaussians appended to `init`'s.
pub fn append(init: &mut CanonicalGaussians, extra: CanonicalGaussians) {
    let s = &mut init.scene;
    let e = extra.scene;
    s.means.extend(e.means);
    s.quats.extend(e.quats);
    s.log_scales.extend(e.log_scales);
    s.opacity_logits.extend(e.opacity_logits);
    s.sh.extend(e.sh);
    init.joints.extend(extra.joints);
    init.weights.extend(extra.weights);
}

/// Per-pixel values of a `width × height` frame: `inside` in `pixel_box`, `outside` elsewhere.
pub fn box_weights(width: u32, height: u32, pixel_box: Option<[u32; 4]>, inside: f32, outside: f32, out: &mut [f32]) {
    out.iter_mut().for_each(|v| *v = outside);
    if let Some([x0, y0, x1, y1]) = pixel_box {
        for y in y0..y1.min(height) {
            for x in x0..x1.min(width) {
                out[(y * width + x) as usize] = inside;
            }
        }
    }
}
