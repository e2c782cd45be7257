//! The avatar trainer (issue 12 items 3 and 7, first form): canonical Gaussians on the rig's
//! template ([`crate::rig::gaussians_on_surface`]) follow each frame's pose by linear blend
//! skinning ([`Skinning`]) before the ordinary training step renders and back-propagates; the
//! skinning's backward turns the posed means' and rotations' gradients into the canonical ones'.
//!
//! A step: the frame's joint matrices are uploaded, the skinning forward writes the posed
//! scene's means and rotations, [`TrainStep::run`] renders, back-propagates and steps the posed
//! scene's other attributes (scales, opacity, colour; its position and rotation rates are 0, as
//! those buffers are rewritten each step), then the skinning backward and Adam step the
//! canonical means and rotations. With a decoder ([`super::decoder`]), its residuals are
//! added to the canonical Gaussians before the skinning, the canonical log-scales and SH DC are
//! trained here too, and the decoder's planes and MLP are stepped with them. Pose refinement
//! (`--refine-poses`, [`super::pose`]) steps each training frame's pose on the CPU. No
//! densification yet.

use std::path::Path;
use std::sync::Arc;

use std::sync::atomic::{AtomicBool, Ordering};

use super::checkpoint::AvatarCheckpoint;
use super::dataset::{AvatarDataset, AvatarFrame, FrameSplit};
use super::decoder::{dominant_joints, DecoderConfig, DecoderModel, GpuDecoder};
use super::part::{append, box_weights, order_part_last, BodyPart, PartConfig};
use super::pose::{correction_gradient, skin_matrices_f64, to_f32, PoseAdam, PoseCorrection};
use crate::attributes::{groups, LearningRates};
use crate::error::{Error, Result};
use crate::io::{load_npz, save_npz_f32};
use crate::kernels::{
    Adam, AdamStep, GpuJointPose, GpuSkinWeights, JointGradScratch, PlaneRegularizer, Skinning, JOINT_GRAD_WIDTH,
};
use crate::render::{GpuScene, RenderOptions, Renderer};
use crate::rig::{gaussians_on_surface, Rig};
use crate::scene::GaussianScene;
use crate::train::step::{StepView, TrainStep};
use crate::train::{evaluate_with_images, EvalOptions, EvalReport, ExponentialLr, TrainObserver};
use crate::vk::{Buffer, Context, Recorder};

/// How [`train_avatar`] trains.
#[derive(Clone, Debug, PartialEq)]
pub struct AvatarConfig {
    /// Canonical Gaussians sampled on the template.
    pub gaussians: usize,
    pub iterations: u32,
    pub sh_degree: u32,
    /// Weight of the D-SSIM term (3DGS: 0.2).
    pub lambda_dssim: f32,
    /// Canonical position learning rate at the start, times the training cameras' radius
    /// (3DGS's spatial scale), decaying exponentially to a hundredth.
    pub position_lr: f32,
    /// Canonical rotation learning rate.
    pub rotation_lr: f32,
    pub seed: u64,
    /// The deterministic backward (bit-identical runs).
    pub deterministic: bool,
    /// Refine each training frame's pose (`super::pose`): from `refine_from` × iterations on,
    /// Adam at `pose_lr` (radians; the root translation at `pose_lr` × the figure's height).
    pub refine_poses: bool,
    pub pose_lr: f32,
    pub refine_from: f32,
    /// Write each held-out frame's render beside its image (`<frame>.png`) into the
    /// sub-folders `eval_views/` and `novel_poses/` of this folder.
    pub eval_image_dir: Option<std::path::PathBuf>,
    /// The structure-aware decoder (feature planes and an MLP), or none.
    pub decoder: Option<DecoderConfig>,
    /// Write a checkpoint ([`AvatarCheckpoint`]) here every `checkpoint_every` iterations (0:
    /// never on a schedule), when stopped, and at the end.
    pub checkpoint: Option<std::path::PathBuf>,
    pub checkpoint_every: u32,
    /// Continue the run of this checkpoint (the same dataset, Gaussians, SH degree, seed and
    /// decoder shape) up to `iterations`.
    pub resume: Option<std::path::PathBuf>,
    /// A body part trained with its own Gaussians, decoder and loss weight ([`super::part`]).
    pub part: Option<PartConfig>,
}

impl Default for AvatarConfig {
    fn default() -> Self {
        Self {
            gaussians: 10_000,
            iterations: 2_000,
            sh_degree: 1,
            lambda_dssim: 0.2,
            position_lr: 1.6e-4,
            rotation_lr: 1e-3,
            seed: 1,
            deterministic: false,
            refine_poses: false,
            pose_lr: 5e-3,
            refine_from: 0.1,
            eval_image_dir: None,
            decoder: None,
            checkpoint: None,
            checkpoint_every: 0,
            resume: None,
            part: None,
        }
    }
}

/// A trained avatar: canonical Gaussians and each one's skinning influences on the rig.
#[derive(Clone, Debug)]
pub struct AvatarModel {
    pub canonical: GaussianScene,
    pub joints: Vec<[u32; 4]>,
    pub weights: Vec<[f32; 4]>,
}

/// `skin.npz` beside the canonical PLY: `joints` [n, 4] and `weights` [n, 4], float32.
pub const SKIN_NPZ: &str = "skin.npz";

impl AvatarModel {
    /// Writes the influences as [`SKIN_NPZ`] (atomically).
    pub fn save_skin(&self, path: &Path) -> Result<()> {
        let joints: Vec<f32> = self.joints.iter().flatten().map(|&j| j as f32).collect();
        let weights: Vec<f32> = self.weights.iter().flatten().copied().collect();
        let n = self.joints.len();
        save_npz_f32(path, &[("joints", &[n, 4], &joints), ("weights", &[n, 4], &weights)])
    }

    /// Reads [`SKIN_NPZ`] for `canonical` (one row per Gaussian, joints below `joint_count`).
    pub fn load(canonical: GaussianScene, skin: &Path, joint_count: usize) -> Result<Self> {
        let npz = load_npz(skin)?;
        let bad = |why: String| Error::Format { path: skin.to_path_buf(), reason: why };
        let n = canonical.len();
        let get = |name: &str| -> Result<Vec<f64>> {
            let a = npz.get(name).ok_or_else(|| bad(format!("no array {name:?}")))?;
            if a.shape != [n, 4] {
                return Err(bad(format!(
                    "{name} has shape {:?}, the scene {n} Gaussians ([{n}, 4] expected)",
                    a.shape
                )));
            }
            Ok(a.to_f64())
        };
        let (j, w) = (get("joints")?, get("weights")?);
        let mut joints = Vec::with_capacity(n);
        for (i, row) in j.chunks_exact(4).enumerate() {
            let mut r = [0u32; 4];
            for (k, &v) in row.iter().enumerate() {
                if !(v >= 0.0 && v.fract() == 0.0 && (v as usize) < joint_count) {
                    return Err(bad(format!("Gaussian {i}: joint {v} (the rig has {joint_count})")));
                }
                r[k] = v as u32;
            }
            joints.push(r);
        }
        let weights = w.chunks_exact(4).map(|r| [r[0] as f32, r[1] as f32, r[2] as f32, r[3] as f32]).collect();
        Ok(Self { canonical, joints, weights })
    }
}

/// What [`train_avatar`] returns.
#[derive(Clone, Debug)]
pub struct AvatarResult {
    pub model: AvatarModel,
    pub losses: Vec<f32>,
    /// Held-out views (poses among the trained ones) and novel poses.
    pub eval_views: EvalReport,
    pub novel_poses: EvalReport,
    /// The training frames' pose corrections (identities without `refine_poses`), in the
    /// order of `data.split(FrameSplit::Train)`.
    pub corrections: Vec<PoseCorrection>,
    /// The training frames' surface error from their pose files, before and after the
    /// corrections: the mean distance of the template's vertices skinned by the animation's own
    /// pose and by the corrected pose file, over the template's height (0 for exact poses).
    pub pose_vertex_error: (f64, f64),
    /// The trained decoder (with [`AvatarConfig::decoder`]).
    pub decoder: Option<DecoderModel>,
    /// With [`AvatarConfig::part`]: the first of the part's Gaussians (the avatar's last ones).
    pub part_first: Option<u32>,
    /// The part's trained decoder.
    pub part_decoder: Option<DecoderModel>,
    /// The mean PSNR inside the part's box over the held-out views and over the novel poses
    /// (frames where the part is in view).
    pub part_psnr: Option<(f64, f64)>,
    /// Iterations done (the run's, counting those before a resume).
    pub iterations: u32,
    /// Stopped early by the caller's flag: the checkpoint is written, the held-out frames were
    /// not scored.
    pub interrupted: bool,
    pub seconds: f64,
}

/// The mean distance, over `frames` and the template's vertices, between the vertices skinned
/// by the animation's own pose and by the frame's pose file (its offsets) with `corrections`
/// applied, over the template's height: how far the trained poses put the surface from where
/// the images show it (the offsets being errors, as the dataset tool's `--pose-noise` writes).
fn pose_vertex_error(data: &AvatarDataset, frames: &[&AvatarFrame], corrections: &[PoseCorrection]) -> Result<f64> {
    let Some(mesh) = data.rig.mesh.as_ref() else { return Ok(0.0) };
    let (lo, hi) = mesh
        .positions
        .iter()
        .fold((glam::Vec3::splat(f32::INFINITY), glam::Vec3::splat(f32::NEG_INFINITY)), |(lo, hi), p| {
            (lo.min(glam::Vec3::from_array(*p)), hi.max(glam::Vec3::from_array(*p)))
        });
    let height = f64::from((hi - lo).max_element()).max(1e-12);
    let (mut sum, mut count) = (0.0, 0usize);
    for (frame, c) in frames.iter().zip(corrections) {
        let truth = super::dataset::posed_locals(&data.rig, &frame.pose, &[])?;
        let truth = rig_skin(&data.rig, &truth, &PoseCorrection::identity(data.rig.joints.len()), mesh);
        let posed = rig_skin(&data.rig, &data.local_pose(frame)?, c, mesh);
        for (a, b) in truth.iter().zip(&posed) {
            sum += (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>().sqrt();
            count += 1;
        }
    }
    Ok(if count == 0 { 0.0 } else { sum / count as f64 / height })
}

fn rig_skin(rig: &Rig, local: &[crate::rig::Trs], c: &PoseCorrection, mesh: &crate::rig::SkinnedMesh) -> Vec<[f64; 3]> {
    crate::rig::skin_positions_f64(mesh, &to_f32(&skin_matrices_f64(rig, local, c)))
}

/// The GPU side of an avatar: canonical and posed scenes, influences, one pose, and the
/// structure-aware decoder when it has one.
pub struct GpuAvatar {
    skinning: Skinning,
    skin: GpuSkinWeights,
    pose: GpuJointPose,
    /// Canonical means and rotations are trained here, and with a decoder the log-scales and
    /// SH DC too (its other attributes are unused).
    canonical: GpuScene,
    /// What is rendered: the canonical attributes with means and rotations posed (and with a
    /// decoder its residuals added).
    pub posed: GpuScene,
    /// The body's decoder (all Gaussians, or those before the part's).
    decoder: Option<GpuDecoder>,
    /// A body part's own decoder over the avatar's last Gaussians ([`super::part`]).
    part_decoder: Option<GpuDecoder>,
    /// With a decoder: the canonical means and rotations with the residuals added (what the
    /// skinning poses), written by the decoders.
    eff: Option<(Buffer, Buffer)>,
}

impl GpuAvatar {
    /// Uploads `model` for `rig` (posed at the bind pose until [`pose`](Self::pose)).
    pub fn new(ctx: &Arc<Context>, model: &AvatarModel, rig: &Rig) -> Result<Self> {
        Self::with_decoder(ctx, model, rig, None, false)
    }

    /// [`new`](Self::new) with a structure-aware decoder (`deterministic`: its planes'
    /// deterministic backward).
    pub fn with_decoder(
        ctx: &Arc<Context>,
        model: &AvatarModel,
        rig: &Rig,
        decoder: Option<&DecoderModel>,
        deterministic: bool,
    ) -> Result<Self> {
        Self::with_decoders(ctx, model, rig, decoder, None, deterministic)
    }

    /// [`with_decoder`](Self::with_decoder) with a body part's own decoder `part` = (its
    /// decoder, the first of the part's Gaussians, which run to the avatar's last): the body's
    /// decoder then covers the Gaussians before it. A part needs a body decoder.
    pub fn with_decoders(
        ctx: &Arc<Context>,
        model: &AvatarModel,
        rig: &Rig,
        decoder: Option<&DecoderModel>,
        part: Option<(&DecoderModel, u32)>,
        deterministic: bool,
    ) -> Result<Self> {
        if model.canonical.is_empty() {
            return Err(Error::InvalidArgument("the avatar has no Gaussians".into()));
        }
        let n = model.canonical.len();
        let split = match part {
            Some((_, first)) if decoder.is_none() => {
                return Err(Error::InvalidArgument(format!(
                    "avatar: a part decoder (from Gaussian {first}) without a body decoder"
                )))
            }
            Some((_, first)) if first == 0 || first as usize >= n => {
                return Err(Error::InvalidArgument(format!(
                    "avatar: the part's Gaussians start at {first}, the avatar has {n} (the part is its last \
                     Gaussians, the body at least one)"
                )))
            }
            Some((_, first)) => first as usize,
            None => n,
        };
        let dominant = dominant_joints(&model.joints, &model.weights);
        let skin = GpuSkinWeights::upload(ctx, &model.joints, &model.weights, rig.joints.len() as u32)?;
        let bind = rig.skin_matrices_world(&rig.world_matrices(&rig.bind_pose()));
        let eff = match decoder {
            Some(_) => Some((
                Buffer::from_slice(ctx, "effective canonical means", model.canonical.means.as_flattened())?,
                Buffer::from_slice(ctx, "effective canonical quats", model.canonical.quats.as_flattened())?,
            )),
            None => None,
        };
        Ok(Self {
            skinning: Skinning::new(ctx)?,
            skin,
            pose: GpuJointPose::upload(ctx, &bind)?,
            canonical: GpuScene::upload(ctx, &model.canonical)?,
            posed: GpuScene::upload(ctx, &model.canonical)?,
            decoder: decoder.map(|d| GpuDecoder::new(ctx, d, &dominant[..split], deterministic)).transpose()?,
            part_decoder: part
                .map(|(d, first)| GpuDecoder::for_rows(ctx, d, first, &dominant[first as usize..], deterministic))
                .transpose()?,
            eff,
        })
    }

    /// The decoder, if the avatar has one.
    pub fn decoder(&self) -> Option<&GpuDecoder> {
        self.decoder.as_ref()
    }

    /// The body part's decoder, if the avatar has one.
    pub fn part_decoder(&self) -> Option<&GpuDecoder> {
        self.part_decoder.as_ref()
    }

    /// The canonical means and rotations the skinning poses: the decoders' effective ones, or
    /// the canonical scene's.
    fn skinned_canonical(&self) -> (&Buffer, &Buffer) {
        match &self.eff {
            Some((m, q)) => (m, q),
            None => (self.canonical.means(), self.canonical.quats()),
        }
    }

    /// Uploads world-space joint matrices `skin` as the pose the next recorded passes use (no
    /// recording of this avatar may be in flight).
    pub fn set_pose(&self, skin: &[glam::Mat4]) -> Result<()> {
        self.pose.update(skin)
    }

    /// Records the avatar's forward at frame time `time` (in [0, 1]; only a hexplane decoder
    /// reads it): the decoder's residuals if it has one, then the skinning: the posed means and
    /// rotations from the canonical ones.
    pub fn record_forward<'a>(&'a self, rec: &mut Recorder<'a>, time: f32) -> Result<()> {
        if let (Some(d), Some((eff_means, eff_quats))) = (&self.decoder, &self.eff) {
            d.record_forward(rec, &self.canonical, &self.pose.rotations, time, &self.posed, eff_means, eff_quats)?;
            if let Some(p) = &self.part_decoder {
                // Other rows of the same buffers: no barrier between the two decoders.
                rec.no_barrier_next();
                p.record_forward(rec, &self.canonical, &self.pose.rotations, time, &self.posed, eff_means, eff_quats)?;
            }
        }
        let (means, quats) = self.skinned_canonical();
        self.skinning.record_forward(rec, &self.skin, &self.pose, means, quats, self.posed.means(), self.posed.quats())
    }

    /// Scratch for [`record_joint_backward`](Self::record_joint_backward).
    pub fn joint_scratch(&self, ctx: &Arc<Context>) -> Result<JointGradScratch> {
        self.skinning.joint_scratch(ctx, &self.skin, self.pose.joint_count())
    }

    /// Records the gradient to the current pose's joints from the posed scene's gradients
    /// (`grad_joints`: [`JOINT_GRAD_WIDTH`] floats per joint, overwritten). Record it before
    /// anything steps the canonical means and rotations.
    pub fn record_joint_backward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        posed_grads: &'a GpuScene,
        scratch: &'a JointGradScratch,
        grad_joints: &'a Buffer,
    ) -> Result<()> {
        let (means, quats) = self.skinned_canonical();
        self.skinning.record_joint_backward(
            rec,
            &self.skin,
            &self.pose,
            means,
            quats,
            posed_grads.means(),
            posed_grads.quats(),
            scratch,
            grad_joints,
        )
    }

    /// Poses the posed scene by world-space joint matrices `skin` at frame time `time` (one
    /// submission, waited).
    pub fn pose(&self, ctx: &Arc<Context>, skin: &[glam::Mat4], time: f32) -> Result<()> {
        self.set_pose(skin)?;
        let mut rec = Recorder::new(ctx)?;
        self.record_forward(&mut rec, time)?;
        rec.submit_and_wait()?;
        Ok(())
    }

    /// The model: canonical means and rotations (with a decoder also log-scales and SH DC),
    /// the posed scene's other attributes. The decoder's residuals are not in it (see
    /// [`GpuDecoder::download`]).
    pub fn download(&self, joints: &[[u32; 4]], weights: &[[f32; 4]]) -> Result<AvatarModel> {
        let mut canonical = self.posed.download()?;
        let c = self.canonical.download()?;
        canonical.means = c.means;
        canonical.quats = c.quats;
        if self.decoder.is_some() {
            canonical.log_scales = c.log_scales;
            let stride = canonical.sh.len() / canonical.len().max(1);
            for (row, base) in canonical.sh.chunks_exact_mut(stride.max(1)).zip(c.sh.chunks_exact(stride.max(1))) {
                row[..3].copy_from_slice(&base[..3]);
            }
        }
        Ok(AvatarModel { canonical, joints: joints.to_vec(), weights: weights.to_vec() })
    }
}

/// One step's Adam settings of an avatar's canonical attributes and decoder.
#[derive(Clone, Copy, Debug)]
pub struct AvatarSteps {
    pub position: AdamStep,
    pub rotation: AdamStep,
    /// With a decoder: the canonical log-scales', SH DC's, planes' and MLP's (the others are
    /// trained in the posed scene by the training step).
    pub scale: AdamStep,
    pub colour: AdamStep,
    pub plane: AdamStep,
    pub mlp: AdamStep,
    pub regularizer: PlaneRegularizer,
}

impl AvatarSteps {
    /// Every step at iteration `step` with the default rates (3DGS's scale and SH DC rates,
    /// [`DecoderConfig::default`]'s plane and MLP rates and regularisers).
    pub fn uniform(position: f32, rotation: f32, step: u32) -> Self {
        let d = DecoderConfig::default();
        Self {
            position: AdamStep::new(position, step),
            rotation: AdamStep::new(rotation, step),
            scale: AdamStep::new(5e-3, step),
            colour: AdamStep::new(2.5e-3, step),
            plane: AdamStep::new(d.plane_lr, step),
            mlp: AdamStep::new(d.mlp_lr, step),
            regularizer: d.regularizer,
        }
    }
}

/// Adam over an avatar's canonical means and rotations: their gradients (from the posed
/// scene's, through the skinning's backward) and moments; with a decoder also over the
/// canonical log-scales and SH DC (the posed scene's gradients: the residuals add to them) and
/// the decoder's backward and Adam.
pub struct CanonicalAdam {
    adam: Adam,
    grad_means: Buffer,
    grad_quats: Buffer,
    moments: [Buffer; 4],
    /// log-scale m, v; SH m, v (a decoder's avatar only).
    decoder_moments: Option<[Buffer; 4]>,
}

impl CanonicalAdam {
    pub fn new(ctx: &Arc<Context>, avatar: &GpuAvatar) -> Result<Self> {
        let n = avatar.posed.len() as usize;
        let zeros = |label: &str, width: usize| Buffer::from_slice(ctx, label, &vec![0.0f32; width * n]);
        Ok(Self {
            adam: Adam::new(ctx)?,
            grad_means: zeros("grad canonical means", 3)?,
            grad_quats: zeros("grad canonical quats", 4)?,
            moments: [
                zeros("canonical means m", 3)?,
                zeros("canonical means v", 3)?,
                zeros("canonical quats m", 4)?,
                zeros("canonical quats v", 4)?,
            ],
            decoder_moments: if avatar.decoder.is_some() {
                let sh = 3 * avatar.posed.sh_coeffs() as usize;
                Some([
                    zeros("canonical log-scales m", 3)?,
                    zeros("canonical log-scales v", 3)?,
                    zeros("canonical sh m", sh)?,
                    zeros("canonical sh v", sh)?,
                ])
            } else {
                None
            },
        })
    }

    fn moment_buffers(&self) -> impl Iterator<Item = &Buffer> {
        self.moments.iter().chain(self.decoder_moments.iter().flatten())
    }

    /// Every moment buffer's values (checkpoints), in a fixed order.
    pub fn moments(&self) -> Result<Vec<Vec<f32>>> {
        self.moment_buffers().map(|b| b.download_all::<f32>()).collect()
    }

    /// Sets the moments [`moments`](Self::moments) gave (no recording in flight).
    pub fn restore_moments(&self, values: &[Vec<f32>]) -> Result<()> {
        let buffers: Vec<&Buffer> = self.moment_buffers().collect();
        if buffers.len() != values.len() || buffers.iter().zip(values).any(|(b, v)| b.size() != 4 * v.len() as u64) {
            return Err(Error::InvalidArgument("avatar checkpoint: canonical moments of another shape".into()));
        }
        buffers.iter().zip(values).try_for_each(|(b, v)| b.upload(v))
    }

    /// Records the skinning's backward of `posed_grads` (gradients shaped like the posed scene)
    /// and Adam on the canonical means and rotations, and with a decoder on the canonical
    /// log-scales and SH DC, and the decoder's backward and Adam; all skipped on the GPU when
    /// `gate` (one u32, the training step's) is nonzero.
    pub fn record<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        avatar: &'a GpuAvatar,
        posed_grads: &'a GpuScene,
        steps: &AvatarSteps,
        gate: &'a Buffer,
    ) -> Result<()> {
        let n = avatar.posed.len();
        avatar.skinning.record_backward(
            rec,
            &avatar.skin,
            &avatar.pose,
            posed_grads.means(),
            posed_grads.quats(),
            &self.grad_means,
            &self.grad_quats,
        )?;
        // The decoder's backward reads the effective means' and rotations' gradients and the
        // plane/MLP state of this frame's forward: before any Adam step.
        for d in avatar.decoder.iter().chain(&avatar.part_decoder) {
            d.record_backward(
                rec,
                &self.grad_means,
                &self.grad_quats,
                posed_grads,
                &steps.regularizer,
                steps.plane,
                steps.mlp,
                gate,
            )?;
        }
        let [m_means, v_means, m_quats, v_quats] = &self.moments;
        let c = &avatar.canonical;
        self.adam.record_gated(rec, c.means(), &self.grad_means, m_means, v_means, 3 * n, steps.position, gate)?;
        rec.no_barrier_next();
        self.adam.record_gated(rec, c.quats(), &self.grad_quats, m_quats, v_quats, 4 * n, steps.rotation, gate)?;
        if let Some([m_scales, v_scales, m_sh, v_sh]) = &self.decoder_moments {
            let g = posed_grads;
            rec.no_barrier_next();
            self.adam.record_gated(
                rec,
                c.log_scales(),
                g.log_scales(),
                m_scales,
                v_scales,
                3 * n,
                steps.scale,
                gate,
            )?;
            // SH DC only: the higher coefficients are the posed scene's own (rate 0 here).
            let row = 3 * c.sh_coeffs();
            let dc = AdamStep { lr: 0.0, head: Some((row, 3, steps.colour.lr)), ..steps.colour };
            rec.no_barrier_next();
            self.adam.record_gated(rec, c.sh(), g.sh(), m_sh, v_sh, row * n, dc, gate)?;
        }
        Ok(())
    }
}

/// Renders and scores `frames` of `data` with `avatar` posed per frame.
pub fn evaluate_avatar(
    ctx: &Arc<Context>,
    avatar: &GpuAvatar,
    data: &AvatarDataset,
    frames: &[&AvatarFrame],
    image_dir: Option<&Path>,
) -> Result<EvalReport> {
    let mut renderer = Renderer::new(ctx)?;
    let mut report = EvalReport::default();
    for frame in frames {
        avatar.pose(ctx, &data.skin_matrices(frame)?, data.frame_time(frame))?;
        let dataset = data.as_dataset(&[frame]);
        let opts = EvalOptions { image_dir, ..EvalOptions::default() };
        let one = evaluate_with_images(ctx, &mut renderer, &avatar.posed, &dataset, dataset.cameras.iter(), &opts)?;
        report.views.extend(one.views);
        report.skipped.extend(one.skipped);
    }
    Ok(report)
}

/// The mean PSNR inside `part`'s box over `frames` (those where the part is in view; `None`
/// when it is in none) of `avatar` posed per frame: how well the part itself is reconstructed.
pub fn part_box_psnr(
    ctx: &Arc<Context>,
    avatar: &GpuAvatar,
    data: &AvatarDataset,
    frames: &[&AvatarFrame],
    part: &BodyPart,
) -> Result<Option<f64>> {
    let Some(mesh) = data.rig.mesh.as_ref() else { return Ok(None) };
    let mut renderer = Renderer::new(ctx)?;
    let (mut sum, mut count) = (0.0, 0usize);
    for frame in frames {
        let skin = data.skin_matrices(frame)?;
        let cam = &frame.view.camera;
        let Some([x0, y0, x1, y1]) = part.pixel_box(mesh, &skin, cam) else { continue };
        avatar.pose(ctx, &skin, data.frame_time(frame))?;
        let out = renderer.render(&avatar.posed, cam, &RenderOptions::default())?;
        let target = crate::dataset::load_image(&frame.view, [0.0; 3])?;
        let (mut se, mut n) = (0.0f64, 0usize);
        for y in y0..y1 {
            for x in x0..x1 {
                let i = 3 * (y * cam.width + x) as usize;
                for c in 0..3 {
                    let d = f64::from(out.rgb[i + c].clamp(0.0, 1.0)) - f64::from(target.rgb[i + c]);
                    se += d * d;
                    n += 1;
                }
            }
        }
        sum += -10.0 * (se / n.max(1) as f64).max(1e-12).log10();
        count += 1;
    }
    Ok((count > 0).then(|| sum / count as f64))
}

/// Trains an avatar on `data`'s training frames; scores the held-out ones.
pub fn train_avatar(
    ctx: &Arc<Context>,
    data: &AvatarDataset,
    config: &AvatarConfig,
    observer: &mut dyn TrainObserver,
) -> Result<AvatarResult> {
    train_avatar_until(ctx, data, config, &AtomicBool::new(false), observer)
}

/// What a resumed run must share with its checkpoint.
fn run_identity(
    config: &AvatarConfig,
    train: &[&AvatarFrame],
    decoder: Option<&DecoderModel>,
    part: Option<(&BodyPart, Option<&DecoderModel>)>,
) -> serde_json::Value {
    let frames: Vec<String> = train.iter().map(|f| f.view.name.clone()).collect();
    let decoder = decoder.map(|d| {
        let l = &d.layout;
        serde_json::json!({
            "channels": l.channels, "resolutions": l.resolutions, "time_resolution": l.time_resolution,
            "product": l.combine == crate::kernels::PlaneCombine::Product, "mlp": d.mlp.dims,
        })
    });
    let part = part.map(|(p, d)| {
        let c = config.part.as_ref();
        serde_json::json!({
            "name": p.name, "joints": p.joints, "gaussians": c.map(|c| c.gaussians),
            "decoder": d.map(|d| (d.layout.channels, d.layout.resolutions.clone(), d.mlp.dims.clone())),
        })
    });
    serde_json::json!({
        "gaussians": config.gaussians, "sh_degree": config.sh_degree, "seed": config.seed,
        "train_frames": frames, "decoder": decoder, "part": part,
    })
}

/// [`train_avatar`] that stops when `stop` is set (after the step under way), writing the
/// checkpoint ([`AvatarConfig::checkpoint`]) and returning the avatar so far unscored.
pub fn train_avatar_until(
    ctx: &Arc<Context>,
    data: &AvatarDataset,
    config: &AvatarConfig,
    stop: &AtomicBool,
    observer: &mut dyn TrainObserver,
) -> Result<AvatarResult> {
    let started = std::time::Instant::now();
    if config.iterations == 0 || config.gaussians == 0 {
        return Err(Error::InvalidArgument("avatar: --iters and --gaussians must be at least 1".into()));
    }
    for (what, v) in [("position", config.position_lr), ("rotation", config.rotation_lr)] {
        if !(v.is_finite() && v >= 0.0) {
            return Err(Error::InvalidArgument(format!("avatar: {what} learning rate {v}")));
        }
    }
    if !(config.lambda_dssim.is_finite() && (0.0..=1.0).contains(&config.lambda_dssim)) {
        return Err(Error::InvalidArgument(format!("avatar: lambda-dssim {} (0..=1)", config.lambda_dssim)));
    }
    let mesh = data.rig.mesh.as_ref().ok_or_else(|| Error::Format {
        path: data.rig_path.clone(),
        reason: "the rig has no skinned mesh to put Gaussians on".into(),
    })?;
    let mut init = gaussians_on_surface(mesh, config.gaussians, config.sh_degree, config.seed)?;
    // A part: its own Gaussians on its surface, then every Gaussian of the part moved last.
    let part = match &config.part {
        Some(pc) => {
            pc.check()?;
            let bp = BodyPart::resolve(&data.rig, &pc.spec)?;
            if pc.gaussians > 0 {
                let pm = bp.mesh(mesh).ok_or_else(|| {
                    Error::InvalidArgument(format!(
                        "--part {}: no triangle of the template is skinned mostly to its joints",
                        bp.name
                    ))
                })?;
                append(&mut init, gaussians_on_surface(&pm, pc.gaussians, config.sh_degree, config.seed ^ 0x7a11)?);
            }
            let member = bp.members(&init.joints, &init.weights);
            let first = order_part_last(&mut init, &member);
            if first == 0 || first == member.len() {
                return Err(Error::InvalidArgument(format!(
                    "--part {}: {} of the {} Gaussians are the part's (it needs some, and the body some)",
                    bp.name,
                    member.len() - first,
                    member.len()
                )));
            }
            if pc.decoder.is_some() && config.decoder.is_none() {
                return Err(Error::InvalidArgument(format!(
                    "--part {}: the part's decoder goes with the body's (--planes)",
                    bp.name
                )));
            }
            Some((bp, pc, first as u32))
        }
        None => None,
    };
    let init_bounds = mesh
        .positions
        .iter()
        .fold((glam::Vec3::splat(f32::INFINITY), glam::Vec3::splat(f32::NEG_INFINITY)), |(lo, hi), p| {
            (lo.min(glam::Vec3::from_array(*p)), hi.max(glam::Vec3::from_array(*p)))
        });
    if !(config.pose_lr.is_finite() && config.pose_lr >= 0.0) {
        return Err(Error::InvalidArgument(format!("avatar: pose learning rate {}", config.pose_lr)));
    }
    let mut model = AvatarModel { canonical: init.scene, joints: init.joints, weights: init.weights };
    let figure_height = f64::from((init_bounds.1 - init_bounds.0).max_element());
    // The planes' box: the template's, 5% of the figure's height wider on every side.
    let pad = glam::Vec3::splat(0.05 * figure_height as f32);
    let decoder = config
        .decoder
        .as_ref()
        .map(|d| {
            let (lo, hi) = (init_bounds.0 - pad, init_bounds.1 + pad);
            DecoderModel::new(d, lo.to_array(), hi.to_array(), figure_height as f32, config.seed)
        })
        .transpose()?;
    // The part's decoder: over the part's Gaussians' box, padded by 2 % of the figure's height.
    let part_decoder = match &part {
        Some((_, pc, first)) => {
            pc.decoder
                .as_ref()
                .map(|d| {
                    let means = &model.canonical.means[*first as usize..];
                    let (lo, hi) = means.iter().fold(
                        (glam::Vec3::splat(f32::INFINITY), glam::Vec3::splat(f32::NEG_INFINITY)),
                        |(lo, hi), p| (lo.min(glam::Vec3::from_array(*p)), hi.max(glam::Vec3::from_array(*p))),
                    );
                    let pad = glam::Vec3::splat(0.02 * figure_height as f32);
                    DecoderModel::new(
                        d,
                        (lo - pad).to_array(),
                        (hi + pad).to_array(),
                        figure_height as f32,
                        config.seed ^ 0x9a,
                    )
                })
                .transpose()?
        }
        None => None,
    };
    let train: Vec<&AvatarFrame> = data.split(FrameSplit::Train).collect();
    if train.is_empty() {
        return Err(Error::InvalidArgument("avatar: the dataset has no training frame".into()));
    }
    let identity =
        run_identity(config, &train, decoder.as_ref(), part.as_ref().map(|(bp, _, _)| (bp, part_decoder.as_ref())));
    let resumed = match &config.resume {
        Some(path) => {
            let c = AvatarCheckpoint::load(path)?;
            c.check_matches(&identity, path)?;
            if c.iteration > config.iterations {
                return Err(Error::InvalidArgument(format!(
                    "{}: the checkpoint is at iteration {}, past --iters {}",
                    path.display(),
                    c.iteration,
                    config.iterations
                )));
            }
            Some(c)
        }
        None => None,
    };
    let decoder = match &resumed {
        Some(c) => c.decoder.as_ref().map(|(d, _)| d.clone()),
        None => decoder,
    };
    let part_decoder = match &resumed {
        Some(c) => c.part_decoder.as_ref().map(|(d, _, _)| d.clone()),
        None => part_decoder,
    };
    if let Some(c) = &resumed {
        model = c.model.clone();
    }
    let part_first = part.as_ref().map(|(_, _, first)| *first);
    let avatar = GpuAvatar::with_decoders(
        ctx,
        &model,
        &data.rig,
        decoder.as_ref(),
        part_decoder.as_ref().zip(part_first),
        config.deterministic,
    )?;
    let mut targets = Vec::with_capacity(train.len());
    let mut max_pixels = 1;
    for frame in &train {
        let image = crate::dataset::load_image(&frame.view, [0.0; 3])?;
        max_pixels = max_pixels.max(image.width as usize * image.height as usize);
        targets.push((frame, data.local_pose(frame)?, Buffer::from_slice(ctx, "target", &image.rgb)?));
    }
    let joints = data.rig.joints.len();
    let mut corrections = vec![PoseCorrection::identity(joints); train.len()];
    let mut pose_adams = vec![PoseAdam::new(PoseCorrection::identity(joints).parameter_count()); train.len()];
    if let Some(c) = &resumed {
        if c.corrections.len() != train.len() || c.pose_adams.len() != train.len() {
            return Err(Error::InvalidArgument("avatar checkpoint: pose corrections of another dataset".into()));
        }
        corrections = c.corrections.clone();
        pose_adams = c.pose_adams.clone();
    }
    let joint_scratch = if config.refine_poses { Some(avatar.joint_scratch(ctx)?) } else { None };
    let grad_joints = Buffer::from_slice(ctx, "grad joints", &vec![0.0f32; joints * JOINT_GRAD_WIDTH as usize])?;
    let refine_from = (f64::from(config.refine_from.clamp(0.0, 1.0)) * f64::from(config.iterations)) as u32;
    let radius = f64::from(data.as_dataset(&train).normalization.radius);
    let mut step = TrainStep::new(ctx, &avatar.posed, max_pixels, config.deterministic)?;
    // The part's boxes in the training frames (from their pose files' poses), and its loss
    // weight: the weighted L1 term adds (w − 1) × the photometric loss's L1 weight inside.
    let part_boxes: Vec<Option<[u32; 4]>> = match &part {
        Some((bp, _, _)) => {
            step.enable_weighted_l1(1.0 - config.lambda_dssim)?;
            train
                .iter()
                .map(|f| Ok(bp.pixel_box(mesh, &data.skin_matrices(f)?, &f.view.camera)))
                .collect::<Result<_>>()?
        }
        None => Vec::new(),
    };
    let (exp_avg, exp_avg_sq) = match &resumed {
        Some(c) => (GpuScene::upload(ctx, &c.exp_avg)?, GpuScene::upload(ctx, &c.exp_avg_sq)?),
        None => (GpuScene::zeros_like(ctx, &avatar.posed)?, GpuScene::zeros_like(ctx, &avatar.posed)?),
    };
    let canonical_adam = CanonicalAdam::new(ctx, &avatar)?;
    if let Some(c) = &resumed {
        canonical_adam.restore_moments(&c.canonical_moments)?;
        if let (Some(d), Some((_, m))) = (avatar.decoder(), &c.decoder) {
            d.restore_moments(m)?;
        }
        if let (Some(d), Some((_, _, m))) = (avatar.part_decoder(), &c.part_decoder) {
            d.restore_moments(m)?;
        }
    }
    let lr0 = f64::from(config.position_lr) * radius;
    let position_lr = ExponentialLr::new(lr0, lr0 / 100.0, config.iterations);
    let mut lrs = LearningRates::new();
    lrs.set(groups::POSITION, 0.0).set(groups::ROTATION, 0.0);
    if decoder.is_some() {
        // The posed scene's log-scales and SH DC are the canonical ones plus the residuals,
        // written each step: the canonical ones are trained instead (CanonicalAdam).
        lrs.set(groups::SCALE, 0.0).set(groups::SH_DC, 0.0);
    }
    let options = RenderOptions::default();
    let mut losses = Vec::with_capacity(config.iterations as usize);
    let mut order = crate::rng::ShuffledEpochs::new(targets.len(), config.seed ^ 0xa7a7);
    let first = match &resumed {
        Some(c) => {
            losses = c.losses.clone();
            // The frame order continues where it stopped.
            for _ in 0..c.iteration {
                order.next_index();
            }
            c.iteration + 1
        }
        None => 1,
    };
    drop(resumed);
    let save_checkpoint =
        |done: u32, losses: &[f32], corrections: &[PoseCorrection], pose_adams: &[PoseAdam]| -> Result<()> {
            let Some(path) = &config.checkpoint else { return Ok(()) };
            let decoder = match avatar.decoder() {
                Some(d) => Some((d.download()?, d.moments()?)),
                None => None,
            };
            let part_decoder = match (avatar.part_decoder(), part_first) {
                (Some(d), Some(first)) => Some((d.download()?, first, d.moments()?)),
                _ => None,
            };
            AvatarCheckpoint {
                iteration: done,
                model: avatar.download(&model.joints, &model.weights)?,
                exp_avg: exp_avg.download()?,
                exp_avg_sq: exp_avg_sq.download()?,
                canonical_moments: canonical_adam.moments()?,
                decoder,
                part_decoder,
                corrections: corrections.to_vec(),
                pose_adams: pose_adams.to_vec(),
                losses: losses.to_vec(),
                identity: identity.clone(),
            }
            .save(path)
        };
    let mut done = first - 1;
    let mut interrupted = false;
    for iteration in first..=config.iterations {
        if stop.load(Ordering::Relaxed) {
            interrupted = true;
            break;
        }
        let k = order.next_index();
        let (frame, local, target) = &targets[k];
        let skin = to_f32(&skin_matrices_f64(&data.rig, local, &corrections[k]));
        avatar.pose(ctx, &skin, data.frame_time(frame))?;
        if let (Some((_, pc, _)), Some(weights)) = (&part, step.weighted_l1_weights()?) {
            let cam = &frame.view.camera;
            let pixels = (cam.width * cam.height) as usize;
            // The term is the extra weight only: w − 1 inside the box, 0 outside.
            box_weights(cam.width, cam.height, part_boxes[k], pc.loss_weight - 1.0, 0.0, &mut weights[..pixels]);
        }
        let view = StepView { camera: &frame.view.camera, target, mask: None, features: None, objects: None };
        let result =
            step.run(&avatar.posed, &exp_avg, &exp_avg_sq, &view, &options, config.lambda_dssim, &lrs, iteration)?;
        losses.push(result.total);
        let mut rec = Recorder::new(ctx)?;
        let refine = joint_scratch.as_ref().filter(|_| iteration > refine_from);
        if let Some(scratch) = refine {
            avatar.record_joint_backward(&mut rec, &step.grads.params, scratch, &grad_joints)?;
        }
        let mut steps = AvatarSteps::uniform(position_lr.at(iteration - 1) as f32, config.rotation_lr, iteration);
        if let Some(d) = &config.decoder {
            steps.plane.lr = d.plane_lr;
            steps.mlp.lr = d.mlp_lr;
            steps.regularizer = d.regularizer;
        }
        canonical_adam.record(&mut rec, &avatar, &step.grads.params, &steps, &step.grads.step_gate)?;
        rec.submit_and_wait()?;
        if refine.is_some() {
            let flat = grad_joints.download::<f32>(joints * JOINT_GRAD_WIDTH as usize)?;
            if flat.iter().all(|v| v.is_finite()) {
                let g: Vec<[f64; 16]> =
                    flat.chunks_exact(16).map(|c| std::array::from_fn(|e| f64::from(c[e]))).collect();
                let grad = correction_gradient(&data.rig, local, &corrections[k], &g);
                let lr = f64::from(config.pose_lr);
                let rotations = 3 * joints;
                let step = pose_adams[k].step(&grad, |p| if p < rotations { lr } else { lr * figure_height });
                corrections[k].retract(&step);
            }
        }
        done = iteration;
        if config.checkpoint_every > 0 && iteration % config.checkpoint_every == 0 && iteration < config.iterations {
            save_checkpoint(iteration, &losses, &corrections, &pose_adams)?;
        }
        if iteration % 100 == 0 || iteration == config.iterations {
            observer.message(&format!(
                "avatar {iteration}/{}: loss {:.5}, PSNR {:.2}",
                config.iterations,
                result.total,
                -10.0 * f64::from(result.mse.max(1e-12)).log10()
            ));
        }
    }
    save_checkpoint(done, &losses, &corrections, &pose_adams)?;
    let model = avatar.download(&model.joints, &model.weights)?;
    let decoder = avatar.decoder().map(|d| d.download()).transpose()?;
    if let Some(i) = decoder.as_ref().and_then(|d| d.planes.iter().chain(&d.mlp.flat).position(|v| !v.is_finite())) {
        return Err(Error::InvalidArgument(format!("avatar: decoder parameter {i} became non-finite")));
    }
    if let Some(i) = model.canonical.means.iter().flatten().position(|v| !v.is_finite()) {
        return Err(Error::InvalidArgument(format!("avatar: canonical position {} became non-finite", i / 3)));
    }
    let (eval, novel): (Vec<&AvatarFrame>, Vec<&AvatarFrame>) = if interrupted {
        (Vec::new(), Vec::new())
    } else {
        (data.split(FrameSplit::EvalView).collect(), data.split(FrameSplit::NovelPose).collect())
    };
    let dir = |sub: &str| config.eval_image_dir.as_ref().map(|d| d.join(sub));
    let eval_views = evaluate_avatar(ctx, &avatar, data, &eval, dir("eval_views").as_deref())?;
    let novel_poses = evaluate_avatar(ctx, &avatar, data, &novel, dir("novel_poses").as_deref())?;
    let part_psnr = match (&part, interrupted) {
        (Some((bp, _, _)), false) => {
            let a = part_box_psnr(ctx, &avatar, data, &eval, bp)?;
            let b = part_box_psnr(ctx, &avatar, data, &novel, bp)?;
            Some((a.unwrap_or(f64::NAN), b.unwrap_or(f64::NAN)))
        }
        _ => None,
    };
    let part_decoder = avatar.part_decoder().map(|d| d.download()).transpose()?;
    let identities = vec![PoseCorrection::identity(joints); train.len()];
    let pose_vertex_error =
        (pose_vertex_error(data, &train, &identities)?, pose_vertex_error(data, &train, &corrections)?);
    Ok(AvatarResult {
        model,
        losses,
        eval_views,
        novel_poses,
        corrections,
        pose_vertex_error,
        decoder,
        part_first,
        part_decoder,
        part_psnr,
        iterations: done,
        interrupted,
        seconds: started.elapsed().as_secs_f64(),
    })
}
