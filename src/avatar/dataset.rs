//! A monocular avatar dataset (issue 12 item 2), the glTF form: a folder with
//!
//! - `avatar.json`: `{"version": 1, "rig": "<glTF file, relative to the folder>", "frames":
//!   [{"name": "0000", "split": "train" | "eval_view" | "novel_pose"}, …]}`;
//! - `cameras.json`: the 3DGS layout, one entry per frame (`img_name` = the frame's name);
//! - `images/<frame>.png` and, optionally, `masks/<frame>.png` (foreground: any non-black pixel);
//! - `poses/<frame>.json`: `{"animation": A, "time": T}`, the rig's animation A sampled at T
//!   seconds, or for an SMPL-family rig (`"rig": "model.npz"`, with `"betas": […]` in
//!   avatar.json) its parameters `global_orient`, `body_pose`, `left_hand_pose`,
//!   `right_hand_pose`, `jaw_pose`, `leye_pose`, `reye_pose` (axis-angle radians, flat or
//!   nested lists; missing ones are the rest pose) and `transl`; either optionally with `"rotation_offsets": {"<joint name>": [x, y, z], …}` (axis-angle
//!   radians right-multiplied onto those joints' local rotations: an estimated pose that is off).
//!
//! `eval_view` frames are held-out views; `novel_pose` frames are held out and have poses no
//! training frame has. Errors name the file, the frame and the key.

use std::path::{Path, PathBuf};

use glam::{Mat4, Quat};

use crate::dataset::{image_size, Dataset, DatasetFormat, DatasetView, Normalization};
use crate::error::{Error, Result};
use crate::io::{format_err, io_err, load_cameras_json};
use crate::rig::{Rig, Trs};

/// The dataset's description file.
pub const AVATAR_JSON: &str = "avatar.json";
/// The `avatar.json` layout version.
pub const AVATAR_VERSION: u32 = 1;

/// What a frame is for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FrameSplit {
    Train,
    /// A held-out view (its pose lies among trained ones).
    EvalView,
    /// A held-out frame whose pose no training frame has.
    NovelPose,
}

impl FrameSplit {
    pub fn name(self) -> &'static str {
        match self {
            Self::Train => "train",
            Self::EvalView => "eval_view",
            Self::NovelPose => "novel_pose",
        }
    }

    fn parse(s: &str) -> Option<Self> {
        [Self::Train, Self::EvalView, Self::NovelPose].into_iter().find(|v| v.name() == s)
    }
}

/// A frame's pose before any offsets.
#[derive(Clone, Debug, PartialEq)]
pub enum PoseSpec {
    /// A glTF rig's animation sampled at `time` seconds.
    Animation { animation: usize, time: f32 },
    /// An SMPL-family pose: per joint an axis-angle rotation (radians) and the root's
    /// translation (`transl`).
    AxisAngle { rotations: Vec<[f32; 3]>, translation: [f32; 3] },
}

/// One frame: a view and the rig's pose in it.
#[derive(Clone, Debug)]
pub struct AvatarFrame {
    /// Its image, camera and mask (`view.is_eval` for held-out splits).
    pub view: DatasetView,
    pub pose: PoseSpec,
    /// Axis-angle offsets (joint index, radians) right-multiplied onto local rotations.
    pub rotation_offsets: Vec<(usize, [f32; 3])>,
    pub split: FrameSplit,
}

/// A loaded avatar dataset: the rig and every frame, in `avatar.json`'s order.
#[derive(Clone, Debug)]
pub struct AvatarDataset {
    pub root: PathBuf,
    pub rig_path: PathBuf,
    pub rig: Rig,
    pub frames: Vec<AvatarFrame>,
}

/// A glTF animation pose's time over its clip's duration, in [0, 1] (0 for a clip of no
/// length); None for SMPL-style parameters, which carry no time.
pub fn clip_time(rig: &Rig, pose: &PoseSpec) -> Option<f32> {
    let PoseSpec::Animation { animation, time } = *pose else { return None };
    let duration = rig.animations.get(animation).map_or(0.0, |a| a.duration);
    Some(if duration > 0.0 { (time / duration).clamp(0.0, 1.0) } else { 0.0 })
}

/// A rig file: an SMPL-family model `.npz` (shaped by `betas`, a list of numbers) or a glTF.
pub fn load_rig(path: &Path, betas: Option<&serde_json::Value>) -> Result<Rig> {
    let is_npz = path.extension().and_then(|e| e.to_str()).is_some_and(|e| e.eq_ignore_ascii_case("npz"));
    if !is_npz {
        if betas.is_some() {
            return Err(Error::InvalidArgument("only an SMPL-family .npz rig takes betas".into()));
        }
        return Rig::load_gltf(path);
    }
    let betas: Vec<f32> = match betas {
        None => Vec::new(),
        Some(b) => b
            .as_array()
            .and_then(|a| a.iter().map(|x| x.as_f64().map(|v| v as f32)).collect::<Option<Vec<f32>>>())
            .ok_or_else(|| Error::InvalidArgument(format!("{b} is not a list of numbers")))?,
    };
    Rig::load_smpl_npz(path, &betas)
}

fn read_json(path: &Path) -> Result<serde_json::Value> {
    let bytes = std::fs::read(path).map_err(|e| io_err(path, e))?;
    serde_json::from_slice(&bytes).map_err(|e| format_err(path, format!("malformed JSON: {e}")))
}

impl AvatarDataset {
    /// Reads the folder `root` (see the module's documentation), checking every frame's camera,
    /// image (its size equals the camera's), mask and pose.
    pub fn load(root: impl AsRef<Path>) -> Result<Self> {
        let root = root.as_ref().to_path_buf();
        let desc_path = root.join(AVATAR_JSON);
        let desc = read_json(&desc_path)?;
        let bad = |why: String| format_err(&desc_path, why);
        match desc.get("version").and_then(|v| v.as_u64()) {
            Some(v) if v == u64::from(AVATAR_VERSION) => {}
            Some(v) => return Err(bad(format!("version {v}; this build reads version {AVATAR_VERSION}"))),
            None => return Err(bad("no \"version\" number".into())),
        }
        let rig_name =
            desc.get("rig").and_then(|v| v.as_str()).ok_or_else(|| bad("no \"rig\" (a glTF file name)".into()))?;
        let rig_path = root.join(rig_name);
        let rig = load_rig(&rig_path, desc.get("betas")).map_err(|e| match e {
            Error::InvalidArgument(why) => bad(format!("\"betas\": {why}")),
            e => e,
        })?;
        let list = desc.get("frames").and_then(|v| v.as_array()).ok_or_else(|| bad("no \"frames\" list".into()))?;
        let cameras_path = root.join("cameras.json");
        let cameras = load_cameras_json(&cameras_path)?;
        let mut frames = Vec::with_capacity(list.len());
        for (i, f) in list.iter().enumerate() {
            let name = f
                .get("name")
                .and_then(|v| v.as_str())
                .ok_or_else(|| bad(format!("frame {i}: no \"name\" string")))?
                .to_string();
            if name.is_empty() || name.contains(['/', '\\']) || name.starts_with('.') {
                return Err(bad(format!("frame {i}: name {name:?} is not a plain file stem")));
            }
            let split = match f.get("split").and_then(|v| v.as_str()) {
                None => FrameSplit::Train,
                Some(s) => FrameSplit::parse(s)
                    .ok_or_else(|| bad(format!("frame {name}: \"split\" is {s:?} (train, eval_view or novel_pose)")))?,
            };
            let camera =
                cameras.iter().find(|c| c.name == name).map(|c| c.camera).ok_or_else(|| {
                    format_err(&cameras_path, format!("no camera with img_name {name:?} (frame {i})"))
                })?;
            let image_path = root.join("images").join(format!("{name}.png"));
            let (w, h) = image_size(&image_path)?;
            if (w, h) != (camera.width, camera.height) {
                return Err(format_err(
                    &image_path,
                    format!("frame {name}: the image is {w}×{h}, its camera {}×{}", camera.width, camera.height),
                ));
            }
            let mask = root.join("masks").join(format!("{name}.png"));
            let mask_path = if mask.exists() {
                let size = image_size(&mask)?;
                if size != (w, h) {
                    return Err(format_err(
                        &mask,
                        format!("frame {name}: the mask is {}×{}, the image {w}×{h}", size.0, size.1),
                    ));
                }
                Some(mask)
            } else {
                None
            };
            let (pose, rotation_offsets) = read_pose(&root.join("poses").join(format!("{name}.json")), &name, &rig)?;
            let view = DatasetView {
                name: name.clone(),
                image_path,
                camera,
                is_eval: split != FrameSplit::Train,
                image_size: [w, h],
                mask_path,
            };
            frames.push(AvatarFrame { view, pose, rotation_offsets, split });
        }
        if !frames.iter().any(|f| f.split == FrameSplit::Train) {
            return Err(bad("no training frame".into()));
        }
        Ok(Self { root, rig_path, rig, frames })
    }

    /// The frames of one split.
    /// The frame's time in [0, 1] for a time-aware decoder: a glTF animation's time over the
    /// clip's duration, else the frame's place in the dataset (first 0, last 1).
    pub fn frame_time(&self, frame: &AvatarFrame) -> f32 {
        if let Some(t) = clip_time(&self.rig, &frame.pose) {
            return t;
        }
        let index = self.frames.iter().position(|f| std::ptr::eq(f, frame)).unwrap_or(0);
        index as f32 / (self.frames.len().max(2) - 1) as f32
    }

    pub fn split(&self, split: FrameSplit) -> impl Iterator<Item = &AvatarFrame> {
        self.frames.iter().filter(move |f| f.split == split)
    }

    /// The joints' local transforms in `frame` (its pose, its offsets applied).
    pub fn local_pose(&self, frame: &AvatarFrame) -> Result<Vec<Trs>> {
        posed_locals(&self.rig, &frame.pose, &frame.rotation_offsets)
    }

    /// The world-space joint matrices of `frame`'s pose ([`Rig::skin_matrices_world`]).
    pub fn skin_matrices(&self, frame: &AvatarFrame) -> Result<Vec<Mat4>> {
        let local = self.local_pose(frame)?;
        Ok(self.rig.skin_matrices_world(&self.rig.world_matrices(&local)))
    }

    /// The frames as a [`Dataset`] (for `crate::train::evaluate_with_images` and image loading;
    /// background black, masks not applied to the loss).
    pub fn as_dataset(&self, frames: &[&AvatarFrame]) -> Dataset {
        let cameras: Vec<DatasetView> = frames.iter().map(|f| f.view.clone()).collect();
        let centres: Vec<glam::Vec3> = cameras.iter().map(|v| v.camera.position()).collect();
        let normalization = if centres.is_empty() {
            Normalization { center: glam::Vec3::ZERO, radius: 1.0 }
        } else {
            crate::dataset::nerfpp_normalization(&centres)
        };
        Dataset {
            source: self.root.clone(),
            format: DatasetFormat::Transforms,
            cameras,
            points: None,
            normalization,
            background: [0.0; 3],
            alpha_mask: false,
            warnings: Vec::new(),
        }
    }
}

/// The local transforms of `rig` in `pose`, `offsets` (joint, axis-angle radians)
/// right-multiplied onto the local rotations.
pub fn posed_locals(rig: &Rig, pose: &PoseSpec, offsets: &[(usize, [f32; 3])]) -> Result<Vec<Trs>> {
    let mut local = match pose {
        PoseSpec::Animation { animation, time } => rig.local_pose(*animation, *time)?,
        PoseSpec::AxisAngle { rotations, translation } => rig.local_pose_axis_angle(rotations, *translation)?,
    };
    for &(j, v) in offsets {
        if let Some(trs) = local.get_mut(j) {
            let v = glam::Vec3::from_array(v);
            let offset =
                if v.length() > 0.0 { Quat::from_axis_angle(v.normalize(), v.length()) } else { Quat::IDENTITY };
            trs.rotation = (trs.rotation * offset).normalize();
        }
    }
    Ok(local)
}

/// A pose file's pose and rotation offsets (joint index, axis-angle radians).
pub type PoseFile = (PoseSpec, Vec<(usize, [f32; 3])>);

/// Reads a pose file (`poses/<frame>.json`, see the module's documentation) for `rig`; errors
/// name `frame` and the key.
pub fn read_pose(path: &Path, frame: &str, rig: &Rig) -> Result<PoseFile> {
    let v = read_json(path)?;
    let bad = |why: String| format_err(path, format!("frame {frame}: {why}"));
    let keys = crate::rig::smpl_pose_keys(rig.joints.len());
    let smpl = keys.iter().any(|(k, _, _)| v.get(*k).is_some()) || v.get("transl").is_some();
    let pose = if smpl {
        if v.get("time").is_some() {
            return Err(bad("both \"time\" (an animation) and SMPL pose parameters".into()));
        }
        let numbers = |key: &str, want: usize| -> Result<Vec<f32>> {
            let Some(value) = v.get(key) else { return Ok(vec![0.0; want]) };
            let mut flat = Vec::new();
            let mut stack = vec![value];
            while let Some(x) = stack.pop() {
                match x {
                    serde_json::Value::Array(a) => stack.extend(a.iter().rev()),
                    x => flat.push(x.as_f64().ok_or_else(|| bad(format!("\"{key}\" holds {x}, not a number")))?),
                }
            }
            if flat.len() != want {
                return Err(bad(format!("\"{key}\" has {} numbers, {want} expected", flat.len())));
            }
            if let Some(i) = flat.iter().position(|x| !x.is_finite()) {
                return Err(bad(format!("\"{key}\" value {i} is not finite")));
            }
            Ok(flat.into_iter().map(|x| x as f32).collect())
        };
        let mut rotations = vec![[0.0f32; 3]; rig.joints.len()];
        for (key, first, count) in keys {
            let values = numbers(key, 3 * count)?;
            for (k, aa) in values.chunks_exact(3).enumerate() {
                rotations[first + k] = [aa[0], aa[1], aa[2]];
            }
        }
        let t = numbers("transl", 3)?;
        PoseSpec::AxisAngle { rotations, translation: [t[0], t[1], t[2]] }
    } else {
        let animation = match v.get("animation") {
            None => 0,
            Some(a) => a.as_u64().ok_or_else(|| bad("\"animation\" is not a non-negative integer".into()))? as usize,
        };
        if animation >= rig.animations.len() {
            return Err(bad(format!("\"animation\" {animation}, but the rig has {}", rig.animations.len())));
        }
        let time = v.get("time").and_then(|t| t.as_f64()).ok_or_else(|| {
            bad("no \"time\" number (seconds), nor SMPL pose parameters (global_orient, body_pose, …)".into())
        })?;
        if !time.is_finite() {
            return Err(bad(format!("\"time\" {time} is not finite")));
        }
        PoseSpec::Animation { animation, time: time as f32 }
    };
    let mut offsets = Vec::new();
    if let Some(o) = v.get("rotation_offsets") {
        let map = o.as_object().ok_or_else(|| bad("\"rotation_offsets\" is not an object of joint names".into()))?;
        for (name, value) in map {
            let j = rig
                .joints
                .iter()
                .position(|jt| &jt.name == name)
                .ok_or_else(|| bad(format!("\"rotation_offsets\": the rig has no joint {name:?}")))?;
            let xyz: Option<Vec<f64>> = value.as_array().and_then(|a| a.iter().map(|x| x.as_f64()).collect());
            let [x, y, z] = xyz.as_deref().unwrap_or_default()[..] else {
                return Err(bad(format!("\"rotation_offsets\".{name}: not 3 numbers (axis-angle radians)")));
            };
            if !(x.is_finite() && y.is_finite() && z.is_finite()) {
                return Err(bad(format!("\"rotation_offsets\".{name}: not finite")));
            }
            offsets.push((j, [x as f32, y as f32, z as f32]));
        }
    }
    Ok((pose, offsets))
}
