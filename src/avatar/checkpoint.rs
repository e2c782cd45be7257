//! Avatar training checkpoints (issue 12 item 7: Ctrl-C and resume as `vksplat train`): one
//! `.npz` (written atomically; every member CRC-checked on reading) holding everything a run
//! needs to continue: the model as [`GpuAvatar::download`](super::GpuAvatar::download) gives it,
//! the posed scene's Adam moments, [`CanonicalAdam`](super::CanonicalAdam)'s moments, the
//! decoder and its Adam state (and a body part's), and a JSON header (stored as the member `header`, one byte per
//! float32): the kind and version, the iteration, what the run must match (Gaussians, SH degree,
//! seed, the training frames' names), the losses so far and each training frame's pose
//! correction and its Adam state (f64, exact in JSON).

use std::path::Path;

use super::decoder::DecoderModel;
use super::pose::{PoseAdam, PoseCorrection};
use super::train::AvatarModel;
use crate::error::{Error, Result};
use crate::io::{load_npz, save_npz_f32};
use crate::scene::GaussianScene;

/// The checkpoint `avatar train` writes into its output folder.
pub const AVATAR_CHECKPOINT: &str = "avatar-ckpt.npz";
const KIND: &str = "vksplat-avatar-checkpoint";
const VERSION: u64 = 1;

/// A run's state after `iteration` iterations.
#[derive(Clone, Debug)]
pub struct AvatarCheckpoint {
    pub iteration: u32,
    pub model: AvatarModel,
    /// The posed scene's Adam moments (the attributes the training step trains there).
    pub exp_avg: GaussianScene,
    pub exp_avg_sq: GaussianScene,
    /// [`CanonicalAdam`](super::CanonicalAdam)'s moment buffers, in its order.
    pub canonical_moments: Vec<Vec<f32>>,
    /// The decoder and its Adam state (plane m, v, MLP m, v).
    pub decoder: Option<(DecoderModel, Vec<Vec<f32>>)>,
    /// A body part's decoder, the first of its Gaussians, and its Adam state.
    pub part_decoder: Option<(DecoderModel, u32, Vec<Vec<f32>>)>,
    pub corrections: Vec<PoseCorrection>,
    pub pose_adams: Vec<PoseAdam>,
    pub losses: Vec<f32>,
    /// What a resumed run must match (see [`AvatarCheckpoint::check_matches`]).
    pub identity: serde_json::Value,
}

/// A named array to write: name, shape, values.
type Member<'a> = (String, Vec<usize>, &'a [f32]);

fn scene_arrays<'a>(prefix: &str, s: &'a GaussianScene) -> Result<Vec<Member<'a>>> {
    if !s.extra.is_empty() {
        return Err(Error::InvalidArgument("avatar checkpoint: a scene with extra attributes".into()));
    }
    let n = s.len();
    let coeffs = s.sh.len() / n.max(1);
    Ok(vec![
        (format!("{prefix}means"), vec![n, 3], s.means.as_flattened()),
        (format!("{prefix}log_scales"), vec![n, 3], s.log_scales.as_flattened()),
        (format!("{prefix}quats"), vec![n, 4], s.quats.as_flattened()),
        (format!("{prefix}opacity_logits"), vec![n], &s.opacity_logits),
        (format!("{prefix}sh"), vec![n, coeffs], &s.sh),
    ])
}

impl AvatarCheckpoint {
    /// Writes the checkpoint (atomically).
    pub fn save(&self, path: &Path) -> Result<()> {
        let corrections: Vec<serde_json::Value> = self
            .corrections
            .iter()
            .map(|c| {
                let r: Vec<[f64; 4]> = c.rotations.iter().map(|q| q.to_array()).collect();
                serde_json::json!({ "rotations": r, "root_translation": c.root_translation.to_array() })
            })
            .collect();
        let adams: Vec<serde_json::Value> = self.pose_adams.iter().map(PoseAdam::to_json).collect();
        let header = serde_json::json!({
            "kind": KIND,
            "version": VERSION,
            "iteration": self.iteration,
            "identity": self.identity,
            "sh_degree": self.model.canonical.sh_degree,
            "losses": self.losses,
            "corrections": corrections,
            "pose_adams": adams,
            "decoder": self.decoder.is_some(),
            "part_first": self.part_decoder.as_ref().map(|(_, first, _)| *first),
        });
        let header_floats: Vec<f32> = serde_json::to_vec(&header)
            .map_err(|e| Error::InvalidArgument(format!("avatar checkpoint header: {e}")))?
            .iter()
            .map(|&b| f32::from(b))
            .collect();
        let joints: Vec<f32> = self.model.joints.iter().flatten().map(|&j| j as f32).collect();
        let weights: Vec<f32> = self.model.weights.iter().flatten().copied().collect();
        let n = self.model.joints.len();
        let mut arrays: Vec<Member> = vec![
            ("header".into(), vec![header_floats.len()], &header_floats),
            ("joints".into(), vec![n, 4], &joints),
            ("weights".into(), vec![n, 4], &weights),
        ];
        arrays.extend(scene_arrays("model_", &self.model.canonical)?);
        arrays.extend(scene_arrays("exp_avg_", &self.exp_avg)?);
        arrays.extend(scene_arrays("exp_avg_sq_", &self.exp_avg_sq)?);
        for (k, m) in self.canonical_moments.iter().enumerate() {
            arrays.push((format!("canonical_moment_{k}"), vec![m.len()], m));
        }
        let decoder_arrays = self.decoder.as_ref().map(|(d, _)| d.arrays("decoder_")).unwrap_or_default();
        for (name, shape, values) in &decoder_arrays {
            arrays.push((name.clone(), shape.clone(), values));
        }
        if let Some((_, moments)) = &self.decoder {
            for (k, m) in moments.iter().enumerate() {
                arrays.push((format!("decoder_moment_{k}"), vec![m.len()], m));
            }
        }
        let part_arrays = self.part_decoder.as_ref().map(|(d, _, _)| d.arrays("part_decoder_")).unwrap_or_default();
        for (name, shape, values) in &part_arrays {
            arrays.push((name.clone(), shape.clone(), values));
        }
        if let Some((_, _, moments)) = &self.part_decoder {
            for (k, m) in moments.iter().enumerate() {
                arrays.push((format!("part_decoder_moment_{k}"), vec![m.len()], m));
            }
        }
        let refs: Vec<(&str, &[usize], &[f32])> =
            arrays.iter().map(|(a, s, v)| (a.as_str(), s.as_slice(), *v)).collect();
        save_npz_f32(path, &refs)
    }

    /// Reads a checkpoint; errors name the file and what is wrong.
    pub fn load(path: &Path) -> Result<Self> {
        let npz = load_npz(path)?;
        let bad = |why: String| Error::Format { path: path.to_path_buf(), reason: why };
        let get = |name: &str| -> Result<Vec<f32>> {
            let a = npz.get(name).ok_or_else(|| bad(format!("no array {name:?} (not an avatar checkpoint?)")))?;
            Ok(a.to_f64().iter().map(|&v| v as f32).collect())
        };
        let bytes = |name: &str| -> Result<Vec<u8>> {
            get(name)?
                .iter()
                .map(|&v| {
                    if (0.0..=255.0).contains(&v) && v.fract() == 0.0 {
                        Ok(v as u8)
                    } else {
                        Err(bad(format!("{name} is not bytes")))
                    }
                })
                .collect()
        };
        let header: serde_json::Value =
            serde_json::from_slice(&bytes("header")?).map_err(|e| bad(format!("header: {e}")))?;
        if header.get("kind").and_then(|k| k.as_str()) != Some(KIND) {
            return Err(bad("not an avatar checkpoint".into()));
        }
        if header.get("version").and_then(|v| v.as_u64()) != Some(VERSION) {
            return Err(bad(format!("version {:?}; this build reads {VERSION}", header.get("version"))));
        }
        let field = |k: &str| header.get(k).ok_or_else(|| bad(format!("header has no {k:?}")));
        let from = |k: &str| -> Result<serde_json::Value> { Ok(field(k)?.clone()) };
        let iteration =
            field("iteration")?.as_u64().and_then(|v| u32::try_from(v).ok()).ok_or_else(|| bad("iteration".into()))?;
        let sh_degree =
            field("sh_degree")?.as_u64().and_then(|v| u32::try_from(v).ok()).ok_or_else(|| bad("sh_degree".into()))?;
        let losses: Vec<f32> = serde_json::from_value(from("losses")?).map_err(|e| bad(format!("losses: {e}")))?;
        #[derive(serde::Deserialize)]
        struct Correction {
            rotations: Vec<[f64; 4]>,
            root_translation: [f64; 3],
        }
        let corrections: Vec<Correction> =
            serde_json::from_value(from("corrections")?).map_err(|e| bad(format!("corrections: {e}")))?;
        let corrections: Vec<PoseCorrection> = corrections
            .into_iter()
            .map(|c| PoseCorrection {
                rotations: c.rotations.iter().map(|q| glam::DQuat::from_array(*q)).collect(),
                root_translation: glam::DVec3::from_array(c.root_translation),
            })
            .collect();
        let pose_adams = field("pose_adams")?
            .as_array()
            .ok_or_else(|| bad("pose_adams is not a list".into()))?
            .iter()
            .map(|v| PoseAdam::from_json(v).ok_or_else(|| bad("a malformed pose_adams entry".into())))
            .collect::<Result<Vec<_>>>()?;
        let scene = |prefix: &str| -> Result<GaussianScene> {
            let s = GaussianScene::from_flat(
                &get(&format!("{prefix}means"))?,
                &get(&format!("{prefix}log_scales"))?,
                &get(&format!("{prefix}quats"))?,
                get(&format!("{prefix}opacity_logits"))?,
                get(&format!("{prefix}sh"))?,
                sh_degree,
            );
            s.validate().map_err(|e| bad(format!("{prefix}: {e}")))?;
            Ok(s)
        };
        let canonical = scene("model_")?;
        let (exp_avg, exp_avg_sq) = (scene("exp_avg_")?, scene("exp_avg_sq_")?);
        let n = canonical.len();
        if exp_avg.len() != n || exp_avg_sq.len() != n {
            return Err(bad("moments of another size than the model".into()));
        }
        let joints = get("joints")?;
        let weights = get("weights")?;
        if joints.len() != 4 * n || weights.len() != 4 * n {
            return Err(bad(format!("{} joint and {} weight values for {n} Gaussians", joints.len(), weights.len())));
        }
        let model = AvatarModel {
            canonical,
            joints: joints.chunks_exact(4).map(|c| [0, 1, 2, 3].map(|k| c[k] as u32)).collect(),
            weights: weights.chunks_exact(4).map(|c| [c[0], c[1], c[2], c[3]]).collect(),
        };
        let canonical_moments = (0..)
            .map(|k| format!("canonical_moment_{k}"))
            .take_while(|name| npz.get(name).is_some())
            .map(|name| get(&name))
            .collect::<Result<Vec<_>>>()?;
        let decoder = if field("decoder")?.as_bool() == Some(true) {
            let d = DecoderModel::from_npz(&npz, "decoder_", path)?;
            let moments = (0..4).map(|k| get(&format!("decoder_moment_{k}"))).collect::<Result<Vec<_>>>()?;
            Some((d, moments))
        } else {
            None
        };
        let part_decoder = match header.get("part_first").and_then(serde_json::Value::as_u64) {
            Some(first) => {
                let first = u32::try_from(first).ok().filter(|&f| f > 0 && (f as usize) < n);
                let first = first.ok_or_else(|| bad(format!("part_first is not a Gaussian of the {n}")))?;
                let d = DecoderModel::from_npz(&npz, "part_decoder_", path)?;
                let moments = (0..4).map(|k| get(&format!("part_decoder_moment_{k}"))).collect::<Result<Vec<_>>>()?;
                Some((d, first, moments))
            }
            None => None,
        };
        let all_finite = |v: &[f32]| v.iter().all(|x| x.is_finite());
        if !canonical_moments.iter().all(|m| all_finite(m))
            || !decoder.as_ref().is_none_or(|(_, m)| m.iter().all(|m| all_finite(m)))
            || !part_decoder.as_ref().is_none_or(|(_, _, m)| m.iter().all(|m| all_finite(m)))
        {
            return Err(bad("a non-finite moment".into()));
        }
        Ok(Self {
            iteration,
            model,
            exp_avg,
            exp_avg_sq,
            canonical_moments,
            decoder,
            part_decoder,
            corrections,
            pose_adams,
            losses,
            identity: from("identity")?,
        })
    }

    /// Refuses to continue a run that differs from the checkpoint's in what it must keep:
    /// `identity` as [`train_avatar`](super::train_avatar) builds it.
    pub fn check_matches(&self, identity: &serde_json::Value, path: &Path) -> Result<()> {
        if &self.identity != identity {
            return Err(Error::InvalidArgument(format!(
                "{}: the checkpoint is of another run ({} ≠ this run's {}); resume with the same dataset, --gaussians, \
                 --sh-degree, --seed, --planes, decoder shape and --part",
                path.display(),
                self.identity,
                identity
            )));
        }
        Ok(())
    }
}
