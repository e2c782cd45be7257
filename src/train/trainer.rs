//! The 3DGS / 2DGS training loop: per step a training view is rendered, the photometric loss
//! (for surfels also the 2DGS surface losses) and its image gradient are computed on the GPU,
//! the backward passes give parameter gradients, Adam steps every parameter group; on schedule
//! the SH degree is raised, Gaussians are densified and pruned, opacities are reset, and the
//! scene is evaluated, saved and checkpointed. Defaults are the 3DGS paper's
//! ([`TrainConfig::surfels`]: hbb1/2d-gaussian-splatting's). With [`TrainConfig::features`]
//! (Feature 3DGS distillation, [`super::features`]) every step also renders the `features`
//! attribute and adds the feature loss against the view's target. With
//! [`TrainConfig::identity`] (Gaussian Grouping, [`super::identity`]) every step renders the
//! `identity` codes instead and adds the identity loss of a trained 1×1 classifier against the
//! view's object mask.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use crate::camera::Camera;
use crate::dataset::{load_image, load_mask, random_points_in_frusta, Dataset};
use crate::error::{Error, Result};
use crate::kernels::{mask_values, LossMask};
use crate::render::{GpuScene, MemoryReport, MemoryScale, RenderOptions, Renderer};
/// The trainer's only randomness (view order), kept in checkpoints.
use crate::rng::SplitMix64 as Rng;
use crate::scene::{GaussianScene, SplatKind};
use crate::vk::{Buffer, Context, Recorder};

use super::features::{
    decoder_state_from_json, decoder_state_json, load_feature_targets, save_feature_decoder, FeatureTraining,
    FEATURE_DECODER_FILE,
};
use super::identity::{
    background_non_targets, initial_identity, load_object_masks, save_classifier, IdentityTraining, CLASSIFIER_FILE,
    TARGET_PROBABILITY,
};
use super::step::{StepFeatureTarget, StepView, SurfaceStep, TrainStep};
use crate::attributes::{groups, AttributeSpec, LearningRates, Optimizer, FEATURES, FILTER_3D, IDENTITY};
use crate::kernels::{ClassifierParams, FeatureDecoderParams, FeatureLossConfig, GpuClassifier, GpuFeatureDecoder};

use super::checkpoint::Checkpoint;
use super::densify::{Densifier, DensifyParams, DensifyStats};
use super::eval::{evaluate_with_images, EvalOptions, EvalReport};
use super::filter_3d::compute_filter_3d;
use super::init::{scene_from_points, surfels_from_points};
use super::output::{write_cameras, write_cfg_args, write_point_cloud_as};
use super::resume::{check_resume, dataset_identity, kind_name};
use super::schedule::ExponentialLr;

/// Everything that shapes a run. `Default` is the 3DGS paper's schedule for 30k iterations.
#[derive(Clone, Debug)]
pub struct TrainConfig {
    pub iterations: u32,
    pub sh_degree: u32,
    /// Raise the active SH degree by one every this many iterations.
    pub sh_increase_every: u32,
    pub ssim_lambda: f32,
    pub lr_position_init: f64,
    pub lr_position_final: f64,
    pub lr_position_max_steps: u32,
    pub lr_scale: f32,
    pub lr_rotation: f32,
    pub lr_opacity: f32,
    pub lr_sh_dc: f32,
    pub lr_sh_rest: f32,
    /// Densify at multiples of `densify_every` strictly between `densify_from` and
    /// `densify_until` (Inria's `>` / `<`); opacity resets also stop before `densify_until`.
    pub densify_from: u32,
    pub densify_until: u32,
    pub densify_every: u32,
    pub densify_grad_threshold: f32,
    pub percent_dense: f32,
    pub opacity_reset_every: u32,
    pub prune_opacity: f32,
    /// After the first opacity reset, prune Gaussians whose screen radius (pixels, the largest
    /// since the last densification) exceeds this; 0 = off (the default). The paper states 20 px,
    /// but Inria's released code zeroes the radii just before the test, so it never prunes by
    /// it (their issue #123, also how the paper's numbers were made); gsplat's default does not
    /// either. 0 reproduces that; 20 is the paper's stated rule.
    pub max_screen_size: f32,
    pub max_gaussians: u32,
    /// Random initial points when the dataset has none.
    pub random_init_points: usize,
    pub seed: u64,
    /// Evaluate on the held-out views every this many iterations (0 = only at the end).
    pub eval_every: u32,
    /// Write each evaluation's side-by-side PNGs (render | ground truth) to
    /// `OUTDIR/eval/iteration_<N>/<view>.png`.
    pub eval_images: bool,
    /// Save a PLY and a checkpoint every this many iterations (0 = only at the end).
    pub save_every: u32,
    /// Bit-identical runs: fixed-order gradient reduction instead of float atomics.
    pub deterministic: bool,
    pub white_background: bool,
    /// Per-pass GPU timestamps (every loss and backward dispatch) and memory accounting,
    /// returned in `TrainSummary::profile`. Results are the same with it on.
    pub profile: bool,
    /// What is trained: 3D Gaussians (3DGS) or 2DGS surfels ([`TrainConfig::surfels`]).
    pub mode: SplatKind,
    /// Antialiased mode (Mip-Splatting, gsplat's "antialiased"): the 2D filter's opacity
    /// compensation (`RenderOptions::antialiased`) in every training and evaluation render, and
    /// Mip-Splatting's 3D filter (`super::filter_3d`, the `filter_3d` attribute, saved in the PLY
    /// as `filter_3D`) computed from the training cameras at the start, after every
    /// densification and every 100 iterations after `densify_until` (not in the last 100);
    /// 3DGS only.
    pub antialiased: bool,
    /// 2DGS: weight of the normal-consistency loss, on after iteration `normal_from` (0.05).
    pub lambda_normal: f32,
    /// 2DGS: weight of the depth-distortion loss, on after iteration `dist_from` (0: the
    /// reference's default for unbounded scenes; its scripts use 100 to 1000 for objects).
    pub lambda_dist: f32,
    /// 2DGS: the normal loss is on for iterations > this (7000), as `train.py`'s
    /// `iteration > 7000`.
    pub normal_from: u32,
    /// 2DGS: the distortion loss is on for iterations > this (3000).
    pub dist_from: u32,
    /// 2DGS `depth_ratio`: the surface depth the normal from depth is computed on is
    /// `(1 − r)·expected + r·median` (0: expected, for unbounded scenes, the default; 1:
    /// median, for objects). Both parts get their share of the gradient (the median's goes to
    /// the median contributor).
    pub depth_ratio: f32,
    /// Extra per-Gaussian attributes ([`crate::attributes`]) the scene carries beside the core
    /// five: a new run starts them at their `init` value; a resumed run must find the same
    /// names and widths in the checkpoint. Each trains with its spec's Adam group and rate.
    pub extra_attributes: Vec<AttributeSpec>,
    /// Feature distillation (Feature 3DGS): per-view feature targets, the feature loss and an
    /// optional decoder. The trainer adds the `features` attribute
    /// ([`AttributeSpec::features`], starting at 0, lr 1e-3) itself, as wide as the targets (or
    /// the decoder's input); `extra_attributes` need not list it.
    pub features: Option<FeatureTraining>,
    /// Identity training (Gaussian Grouping): per-view object masks, the identity codes
    /// ([`AttributeSpec::identity`], added by the trainer, drawn as
    /// [`super::identity::initial_identity`]) and a 1×1 classifier trained beside them. Not
    /// together with `features`.
    pub identity: Option<IdentityTraining>,
    /// Depth priors (`super::depth`): per-view maps and the depth loss; with 3DGS or 2DGS
    /// (summed with the surface losses' depth gradient), features or identity training.
    pub depth: Option<super::depth::DepthTraining>,
    /// MCMC densification (`super::mcmc`, `--strategy mcmc`) instead of the 3DGS clone / split
    /// / prune: at the densification schedule's iterations dead Gaussians are relocated and
    /// the scene grows by 5 % up to `max_gaussians`; every step adds the opacity and scale
    /// regularisers and the position noise; no opacity resets. A new run starts at the
    /// strategy's initial opacity and scale.
    pub mcmc: Option<super::mcmc::McmcTraining>,
    /// A new run's initial opacity (3DGS: 0.1; gsplat's MCMC preset: 0.5).
    pub init_opacity: f32,
    /// A new run's initial scales as a factor of the kNN distance (3DGS: 1; MCMC preset: 0.1).
    pub init_scale: f32,
    /// Weight of the high-frequency loss (`reference::hf_loss`: L1 between the Haar detail
    /// bands of render and target), 0 = off (the default).
    pub lambda_hf: f32,
    /// Levels of its Haar pyramid (1 ..= 8; default 3).
    pub hf_levels: u32,
}

impl TrainConfig {
    /// hbb1/2d-gaussian-splatting's defaults: the 3DGS schedule with surfels, opacity
    /// learning rate 0.05, opacity pruning below 0.05 (`opacity_cull`), λ_normal 0.05 after
    /// 7000, λ_dist 0 after 3000, depth ratio 0.
    pub fn surfels() -> Self {
        Self { mode: SplatKind::Surfel2d, lr_opacity: 0.05, prune_opacity: 0.05, ..Self::default() }
    }

    /// `self` with MCMC densification (gsplat's `MCMCStrategy` defaults: refinement up to
    /// iteration 25,000, a budget of 1,000,000 Gaussians, its `cap_max`; its simple_trainer's
    /// MCMC preset: initial opacity 0.5 and scales 0.1 × the kNN distance).
    pub fn with_mcmc(self) -> Self {
        Self {
            mcmc: Some(super::mcmc::McmcTraining::default()),
            densify_until: 25_000,
            max_gaussians: 1_000_000,
            init_opacity: 0.5,
            init_scale: 0.1,
            ..self
        }
    }
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            iterations: 30_000,
            sh_degree: 3,
            sh_increase_every: 1000,
            ssim_lambda: 0.2,
            lambda_hf: 0.0,
            hf_levels: 3,
            lr_position_init: 1.6e-4,
            lr_position_final: 1.6e-6,
            lr_position_max_steps: 30_000,
            lr_scale: 5e-3,
            lr_rotation: 1e-3,
            lr_opacity: 2.5e-2,
            lr_sh_dc: 2.5e-3,
            lr_sh_rest: 2.5e-3 / 20.0,
            densify_from: 500,
            densify_until: 15_000,
            densify_every: 100,
            densify_grad_threshold: 2e-4,
            percent_dense: 0.01,
            opacity_reset_every: 3000,
            prune_opacity: 0.005,
            max_screen_size: 0.0,
            max_gaussians: 3_000_000,
            random_init_points: 100_000,
            seed: 0,
            eval_every: 0,
            eval_images: true,
            save_every: 0,
            deterministic: false,
            white_background: false,
            profile: false,
            mode: SplatKind::Gaussian3d,
            antialiased: false,
            lambda_normal: 0.05,
            lambda_dist: 0.0,
            normal_from: 7000,
            dist_from: 3000,
            depth_ratio: 0.0,
            extra_attributes: Vec::new(),
            features: None,
            identity: None,
            depth: None,
            mcmc: None,
            init_opacity: 0.1,
            init_scale: 1.0,
        }
    }
}

impl TrainConfig {
    /// Every option checked against what it means, before anything is loaded or written (the
    /// CLI calls it before it looks at the output folder; [`train`] calls it again).
    pub fn validate(&self) -> Result<()> {
        if self.iterations == 0 {
            return Err(Error::InvalidArgument("--iters must be at least 1".into()));
        }
        if self.antialiased && self.mode == SplatKind::Surfel2d {
            return Err(Error::InvalidArgument("--antialiased is for 3DGS; it does not go with --mode 2dgs".into()));
        }
        if self.sh_increase_every == 0 {
            return Err(Error::InvalidArgument("--sh-increase-every must be at least 1".into()));
        }
        if !(0.0..=1.0).contains(&self.ssim_lambda) {
            return Err(Error::InvalidArgument(format!("--lambda-dssim {} must be in [0, 1]", self.ssim_lambda)));
        }
        if !(self.lambda_hf.is_finite() && self.lambda_hf >= 0.0) {
            return Err(Error::InvalidArgument(format!("--lambda-hf {} must be finite and ≥ 0", self.lambda_hf)));
        }
        if !(1..=crate::kernels::HF_MAX_LEVELS).contains(&self.hf_levels) {
            return Err(Error::InvalidArgument(format!(
                "--hf-levels {} must be 1..={}",
                self.hf_levels,
                crate::kernels::HF_MAX_LEVELS
            )));
        }
        let lrs = [self.lr_position_init, self.lr_position_final];
        let both_zero = lrs.iter().all(|&lr| lr == 0.0);
        if !both_zero && lrs.iter().any(|lr| !lr.is_finite() || *lr <= 0.0) {
            return Err(Error::InvalidArgument(format!(
                "position learning rates {} -> {}: both must be positive and finite (or both 0), the decay is \
             log-linear",
                self.lr_position_init, self.lr_position_final
            )));
        }
        if self.max_screen_size.is_nan() || self.max_screen_size < 0.0 {
            return Err(Error::InvalidArgument(format!(
                "--max-screen-size {}: must be 0 (off) or a positive number of pixels",
                self.max_screen_size
            )));
        }
        if self.mode == SplatKind::Surfel2d {
            for (what, v) in [("--lambda-normal", self.lambda_normal), ("--lambda-dist", self.lambda_dist)] {
                if !(v.is_finite() && v >= 0.0) {
                    return Err(Error::InvalidArgument(format!("{what} {v}: must be a finite number ≥ 0")));
                }
            }
            if !(0.0..=1.0).contains(&self.depth_ratio) {
                return Err(Error::InvalidArgument(format!(
                    "--depth-ratio {}: must be in [0, 1] (0 = expected depth, 1 = median depth)",
                    self.depth_ratio
                )));
            }
        }
        if self.sh_degree > 3 {
            return Err(Error::InvalidArgument(format!("--sh-degree {}: must be 0..=3", self.sh_degree)));
        }
        if self.max_gaussians == 0 {
            return Err(Error::InvalidArgument("--max-gaussians must be at least 1".into()));
        }
        if self.lr_position_max_steps == 0 {
            return Err(Error::InvalidArgument("--position-lr-max-steps must be at least 1".into()));
        }
        for (what, v) in [
            ("lr_scale", self.lr_scale),
            ("lr_rotation", self.lr_rotation),
            ("lr_opacity", self.lr_opacity),
            ("lr_sh_dc", self.lr_sh_dc),
            ("lr_sh_rest", self.lr_sh_rest),
            ("densify_grad_threshold", self.densify_grad_threshold),
            ("percent_dense", self.percent_dense),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Error::InvalidArgument(format!("{what} {v}: must be a finite number >= 0")));
            }
        }
        if !(0.0..1.0).contains(&self.prune_opacity) {
            return Err(Error::InvalidArgument(format!("prune_opacity {}: must be in [0, 1)", self.prune_opacity)));
        }
        if let Some(f) = &self.features {
            f.validate()?;
        }
        if let Some(i) = &self.identity {
            i.validate()?;
            if self.features.is_some() {
                return Err(Error::InvalidArgument(
                    "--features and --objects cannot be combined yet (one feature render per step)".into(),
                ));
            }
        }
        if !(self.init_opacity > 0.0 && self.init_opacity < 1.0) {
            return Err(Error::InvalidArgument(format!("--init-opacity {}: must be in (0, 1)", self.init_opacity)));
        }
        if !(self.init_scale.is_finite() && self.init_scale > 0.0) {
            return Err(Error::InvalidArgument(format!("--init-scale {}: must be a positive number", self.init_scale)));
        }
        if let Some(m) = &self.mcmc {
            m.validate()?;
            if self.identity.as_ref().is_some_and(|i| !i.targets.is_empty()) {
                return Err(Error::InvalidArgument(
                    "--targets (semantic densification) goes with the default strategy, not --strategy mcmc".into(),
                ));
            }
        }
        if let Some(d) = &self.depth {
            d.validate()?;
        }
        Ok(())
    }

    /// The extra attributes of a run whose feature targets have `target_channels` channels
    /// (`None`: features off): `extra_attributes`, plus the `features` attribute when features
    /// are on and it is not listed (listed, it must have the rendered width).
    pub fn run_attributes(&self, target_channels: Option<u32>) -> Result<Vec<AttributeSpec>> {
        let mut specs = self.extra_attributes.clone();
        if let (Some(f), Some(k)) = (&self.features, target_channels) {
            let c = f.rendered_channels(k);
            match specs.iter().find(|a| a.name == FEATURES) {
                None => specs.push(AttributeSpec::features(c)),
                Some(a) if a.width == c => {}
                Some(a) => {
                    return Err(Error::InvalidArgument(format!(
                        "extra attribute features is {} wide, the feature targets need {c} rendered channels",
                        a.width
                    )))
                }
            }
        }
        if let Some(i) = &self.identity {
            match specs.iter().find(|a| a.name == IDENTITY) {
                None => specs.push(AttributeSpec::identity(i.dim)),
                Some(a) if a.width == i.dim => {}
                Some(a) => {
                    return Err(Error::InvalidArgument(format!(
                        "extra attribute identity is {} wide, --identity-dim is {}",
                        a.width, i.dim
                    )))
                }
            }
        }
        if self.antialiased && !specs.iter().any(|a| a.name == FILTER_3D) {
            specs.push(AttributeSpec::filter_3d());
        }
        Ok(specs)
    }

    /// The checks that depend on the dataset: a dataset without SfM points starts from
    /// `random_init_points` random points, which must be 1..=`max_gaussians`.
    pub fn validate_for(&self, dataset: &Dataset) -> Result<()> {
        let random_init = dataset.points.as_ref().is_none_or(|p| p.is_empty());
        if random_init && (self.random_init_points == 0 || self.random_init_points > self.max_gaussians as usize) {
            return Err(Error::InvalidArgument(format!(
                "--init-points {}: must be 1..=--max-gaussians ({}), the dataset has no SfM points to start from",
                self.random_init_points, self.max_gaussians
            )));
        }
        if self.mode == SplatKind::Surfel2d {
            if let Some(v) = dataset.cameras.iter().find(|v| v.camera.model != crate::camera::CameraModel::Pinhole) {
                return Err(Error::InvalidArgument(format!(
                    "--mode 2dgs trains with pinhole cameras only (its depth-normal loss unprojects through one); view {:?} has a {} camera (train it with --mode 3dgs, or undistort the images)",
                    v.name,
                    v.camera.model.name()
                )));
            }
        }
        Ok(())
    }

    /// Whether iteration `iteration` densifies: a multiple of `densify_every` (0 = never)
    /// strictly between `densify_from` and `densify_until` (capped at the run's end).
    pub fn densifies_at(&self, iteration: u32) -> bool {
        let until = self.densify_until.min(self.iterations);
        self.densify_every > 0
            && iteration > self.densify_from
            && iteration < until
            && iteration.is_multiple_of(self.densify_every)
    }
}

/// Progress of one iteration, for the caller's progress display.
#[derive(Clone, Copy, Debug, Default)]
pub struct StepInfo {
    pub iteration: u32,
    pub loss: f32,
    pub l1: f32,
    pub psnr: f64,
    pub gaussians: u32,
    /// 2DGS: the unweighted normal-consistency and distortion losses (0 while off).
    pub normal_loss: f32,
    pub dist_loss: f32,
    /// With features: the unweighted feature loss of the step (`loss` includes λ times it).
    pub feature_loss: Option<f32>,
    /// With identity training: the unweighted identity loss of the step (`loss` includes λ
    /// times it).
    pub identity_loss: Option<f32>,
    /// With identity training, at the iterations the 3D consistency term ran: its weighted
    /// value (in `loss`).
    pub identity_3d_loss: Option<f32>,
    /// With the high-frequency loss on: its unweighted value (`loss` includes λ times it).
    pub hf_loss: Option<f32>,
    /// With depth priors: the unweighted depth loss of the step (`loss` includes its weight
    /// times it).
    pub depth_loss: Option<f32>,
}

/// What the caller hears about while training.
pub trait TrainObserver {
    fn step(&mut self, _info: &StepInfo) {}
    fn message(&mut self, _text: &str) {}
    fn eval(&mut self, _iteration: u32, _report: &EvalReport) {}
}

/// An observer that prints nothing.
pub struct Quiet;
impl TrainObserver for Quiet {}

/// Outcome of [`train`].
#[derive(Clone, Debug)]
pub struct TrainSummary {
    pub iterations: u32,
    pub gaussians: u32,
    pub final_ply: PathBuf,
    pub eval: Option<EvalReport>,
    pub interrupted: bool,
    pub seconds: f64,
    /// With `TrainConfig::profile`: GPU time per pass and the memory held.
    pub profile: Option<TrainProfile>,
    /// With features: the mean unweighted feature loss of the run's last pass over the training
    /// views (the last `views` steps of this call; `None` when no step ran).
    pub feature_loss: Option<f32>,
    /// With a feature decoder: its file beside the final PLY.
    pub feature_decoder: Option<PathBuf>,
    /// With identity training: the mean unweighted identity loss of the run's last pass over
    /// the training views (`None` when no step ran).
    pub identity_loss: Option<f32>,
    /// With identity training: the classifier file beside the final PLY.
    pub classifier: Option<PathBuf>,
}

/// Per-pass GPU times summed over a run and the device memory at the run's largest point.
#[derive(Clone, Debug, Default)]
pub struct TrainProfile {
    pub iterations: u32,
    /// `(pass, total ms, calls)` in first-seen order.
    pub passes: Vec<(String, f64, u32)>,
    /// The memory report with the most bytes held, seen after a step, and its Gaussian count.
    pub peak_memory: MemoryReport,
    pub peak_gaussians: u32,
}

impl TrainProfile {
    pub fn add(&mut self, pass: &str, ms: f64) {
        match self.passes.iter_mut().find(|(k, _, _)| k == pass) {
            Some(e) => {
                e.1 += ms;
                e.2 += 1;
            }
            None => self.passes.push((pass.to_string(), ms, 1)),
        }
    }

    fn add_step(&mut self, passes: &[(String, f64)]) {
        self.iterations += 1;
        for (k, ms) in passes {
            self.add(k, *ms);
        }
    }

    fn observe_memory(&mut self, memory: MemoryReport, gaussians: u32) {
        if memory.total_bytes() >= self.peak_memory.total_bytes() {
            self.peak_memory = memory;
            self.peak_gaussians = gaussians;
        }
    }

    /// Mean GPU ms per iteration of each pass (densification: its total over the run / the
    /// iterations, so the column sums to the mean GPU time of an iteration).
    pub fn mean_ms_per_iteration(&self) -> Vec<(String, f64)> {
        let it = f64::from(self.iterations.max(1));
        self.passes.iter().map(|(k, total, _)| (k.clone(), total / it)).collect()
    }
}

/// A training view's feature target on the GPU, `[channels × height × width]`.
struct FeatureTargetData {
    buffer: Buffer,
    channels: u32,
    height: u32,
    width: u32,
}

struct ViewData {
    index: usize,
    target: Buffer,
    features: Option<FeatureTargetData>,
    /// The object ids (`u32` per pixel) of identity training.
    objects: Option<Buffer>,
    /// The loss mask (1.0 keep / 0.0 exclude per pixel) and its kept pixel count.
    mask: Option<(Buffer, u32)>,
    width: u32,
    height: u32,
}

fn inverse_sigmoid(x: f32) -> f32 {
    (x / (1.0 - x)).ln()
}

/// Trains on `dataset`, writing the 3DGS output layout into `out_dir`. `resume`: a checkpoint
/// to continue from (checked against the run by [`check_resume`]). `stop`: set it (e.g. from a
/// signal) to save a checkpoint and a PLY and return early (`TrainSummary::interrupted`). The
/// folder itself is the caller's to check first ([`super::plan_output_dir`]: the CLI refuses
/// one holding another run); this function writes into whatever `out_dir` holds.
pub fn train(
    ctx: &Arc<Context>,
    dataset: &Dataset,
    out_dir: &Path,
    config: &TrainConfig,
    resume: Option<&Path>,
    stop: &AtomicBool,
    observer: &mut dyn TrainObserver,
) -> Result<TrainSummary> {
    let started = std::time::Instant::now();
    config.validate()?;
    config.validate_for(dataset)?;
    let train_views: Vec<usize> =
        dataset.cameras.iter().enumerate().filter(|(_, v)| !v.is_eval).map(|(i, _)| i).collect();
    if train_views.is_empty() {
        return Err(Error::InvalidArgument("the dataset has no training views".into()));
    }
    std::fs::create_dir_all(out_dir).map_err(|e| Error::Io { path: out_dir.to_path_buf(), source: e })?;
    let background = if config.white_background { [1.0; 3] } else { [0.0; 3] };
    let extent = dataset.normalization.radius;
    let train_cameras: Vec<Camera> = train_views.iter().map(|&i| dataset.cameras[i].camera).collect();

    // Targets live on the GPU for the whole run (every image is read up front, so a broken
    // one fails before training starts).
    observer.message(&format!("loading {} training images", train_views.len()));
    let mut views = Vec::with_capacity(train_views.len());
    for &index in &train_views {
        let view = &dataset.cameras[index];
        let image = load_image(view, background)?;
        let mask = match &load_mask(view, &image, dataset.alpha_mask)? {
            Some(m) => {
                let (values, kept) = mask_values(m);
                Some((Buffer::from_slice(ctx, "loss mask", &values)?, kept))
            }
            None => None,
        };
        views.push(ViewData {
            index,
            target: Buffer::from_slice(ctx, "target", &image.rgb)?,
            features: None,
            objects: None,
            mask,
            width: image.width,
            height: image.height,
        });
    }

    // Depth priors: every map read whole up front (super::depth), in the views' order.
    let depth_priors = match &config.depth {
        Some(d) => {
            observer.message(&format!("loading {} depth maps from {}", views.len(), d.dir.display()));
            Some(super::depth::load_depth_priors(d, dataset)?.into_iter().map(Arc::new).collect::<Vec<_>>())
        }
        None => None,
    };

    // Feature targets: every file read whole up front (a missing, mis-shaped or non-finite one
    // fails here, naming it), on the GPU for the run.
    let target_channels = match &config.features {
        Some(f) => {
            observer.message(&format!("loading {} feature targets from {}", views.len(), f.dir.display()));
            let maps = load_feature_targets(&f.dir, dataset)?;
            let k = maps.first().map_or(0, |m| m.channels);
            for (view, map) in views.iter_mut().zip(maps) {
                view.features = Some(FeatureTargetData {
                    buffer: Buffer::from_slice(ctx, "feature target", &map.data)?,
                    channels: map.channels,
                    height: map.height,
                    width: map.width,
                });
            }
            Some(k)
        }
        None => None,
    };
    // Object masks: every file read up front (missing, wrong size or format, an id ≥ K fail
    // here, naming the file), on the GPU as u32 ids for the run.
    let classes = match &config.identity {
        Some(opts) => {
            observer.message(&format!("loading {} object masks from {}", views.len(), opts.dir.display()));
            let masks = load_object_masks(opts, dataset)?;
            for (view, mask) in views.iter_mut().zip(&masks.masks) {
                if (mask.width, mask.height) != (view.width, view.height) {
                    return Err(Error::InvalidArgument(format!(
                        "object mask of {}×{} for a training image of {}×{}",
                        mask.width, mask.height, view.width, view.height
                    )));
                }
                view.objects = Some(Buffer::from_slice(ctx, "object ids", &mask.ids)?);
                if !opts.targets.is_empty() {
                    // Target-specific training: the masks hold only the targets' ids (the rest
                    // is 0), and the image keeps only their pixels, the rest the background.
                    let pixels = mask.ids.len();
                    let mut rgb = view.target.download::<f32>(3 * pixels)?;
                    background_non_targets(&mut rgb, &mask.ids, background)?;
                    view.target.upload(&rgb)?;
                }
            }
            if !opts.targets.is_empty() {
                observer.message(&format!(
                    "targets {:?}: other ids are background, their pixels the background colour; semantic \
                     densification from iteration {}",
                    opts.targets, opts.semantic_densify_from
                ));
            }
            observer.message(&format!("identity: {} classes, {}-dimensional codes", masks.classes, opts.dim));
            Some(masks.classes)
        }
        None => None,
    };
    let extra_specs = config.run_attributes(target_channels)?;

    // Scene, moments, step: from a checkpoint or from the dataset's points.
    let mut order: Vec<usize> = Vec::new();
    let mut saved_decoder: Option<(FeatureDecoderParams, Vec<f32>, Vec<f32>)> = None;
    let mut saved_classifier: Option<(ClassifierParams, Vec<f32>, Vec<f32>)> = None;
    let (mut host_scene, mut step, m_host, v_host, mut rng) = match resume {
        Some(path) => {
            let c = Checkpoint::load(path)?;
            if let Some(d) = c.extra.get("feature_decoder") {
                saved_decoder = Some(decoder_state_from_json(path, d)?);
            }
            if let Some(d) = c.extra.get("identity_classifier") {
                saved_classifier = Some(decoder_state_from_json(path, d)?);
            }
            let state = check_resume(path, c.step, &c.extra, dataset, config)?;
            for note in &state.notes {
                observer.message(&format!("note: {note}"));
            }
            let rng = state.rng;
            // The rest of the current pass over the views, so a resumed run sees the same views.
            order = state.order;
            observer.message(&format!(
                "resuming {} at iteration {} ({} Gaussians)",
                path.display(),
                c.step,
                c.scene.len()
            ));
            (c.scene, c.step, Some(c.exp_avg), Some(c.exp_avg_sq), Rng(rng))
        }
        None => {
            let points = match &dataset.points {
                Some(p) if p.len() > config.max_gaussians as usize => {
                    // Every k-th point, so the start obeys --max-gaussians.
                    let keep = config.max_gaussians as usize;
                    observer.message(&format!(
                        "note: {} SfM points, over --max-gaussians {keep}: starting from every {:.2}th",
                        p.len(),
                        p.len() as f64 / keep as f64
                    ));
                    let pick: Vec<usize> = (0..keep).map(|i| i * p.len() / keep).collect();
                    crate::dataset::PointCloud {
                        positions: pick.iter().map(|&i| p.positions[i]).collect(),
                        colors: pick.iter().map(|&i| p.colors[i]).collect(),
                    }
                }
                Some(p) if !p.is_empty() => p.clone(),
                _ => {
                    observer.message(&format!(
                        "no SfM points: {} random points in the camera frusta",
                        config.random_init_points
                    ));
                    random_points_in_frusta(dataset, config.random_init_points, config.seed)
                }
            };
            let mut scene = match config.mode {
                SplatKind::Gaussian3d => scene_from_points(&points, config.sh_degree)?,
                SplatKind::Surfel2d => surfels_from_points(&points, config.sh_degree, config.seed)?,
            };
            // gsplat's init_opa / init_scale (the defaults leave the 3DGS initialisation as is).
            if config.init_opacity != 0.1 {
                scene.opacity_logits.fill(inverse_sigmoid(config.init_opacity));
            }
            if config.init_scale != 1.0 {
                let log_factor = config.init_scale.ln();
                let axes = if config.mode == SplatKind::Surfel2d { 2 } else { 3 };
                for s in &mut scene.log_scales {
                    for v in &mut s[..axes] {
                        *v += log_factor;
                    }
                }
            }
            for spec in &extra_specs {
                let values = if spec.name == IDENTITY && config.identity.is_some() {
                    initial_identity(scene.len(), spec.width, config.seed ^ 0x1D_C0DE)
                } else if spec.name == FILTER_3D && config.antialiased {
                    compute_filter_3d(&scene.means, &train_cameras)
                } else {
                    vec![spec.init; scene.len() * spec.width as usize]
                };
                scene.add_attribute(spec.clone(), values)?;
            }
            (scene, 0, None, None, Rng(config.seed ^ 0x5EED))
        }
    };
    let shape = |specs: &[AttributeSpec]| specs.iter().map(|a| format!("{} ({})", a.name, a.width)).collect::<Vec<_>>();
    let (have, want) = (shape(host_scene.schema().extra()), shape(&extra_specs));
    if have != want {
        return Err(Error::InvalidArgument(format!(
            "the checkpoint's extra attributes are [{}], this run asks for [{}]",
            have.join(", "),
            want.join(", ")
        )));
    }
    if host_scene.sh_degree != config.sh_degree {
        return Err(Error::InvalidArgument(format!(
            "checkpoint has SH degree {}, --sh-degree is {}",
            host_scene.sh_degree, config.sh_degree
        )));
    }
    let mut scene = GpuScene::upload_as(ctx, &host_scene, config.mode)?;
    let mut exp_avg = match &m_host {
        Some(m) => GpuScene::upload(ctx, m)?,
        None => GpuScene::zeros_like(ctx, &scene)?,
    };
    let mut exp_avg_sq = match &v_host {
        Some(v) => GpuScene::upload(ctx, v)?,
        None => GpuScene::zeros_like(ctx, &scene)?,
    };
    write_cameras(out_dir, dataset)?;
    write_cfg_args(out_dir, dataset, config.sh_degree, config.white_background)?;

    let densifier = Densifier::new(ctx)?;
    let max_pixels = views.iter().map(|v| v.width as usize * v.height as usize).max().unwrap_or(1);
    let mut stepper = TrainStep::new(ctx, &scene, max_pixels, config.deterministic)?;
    if config.lambda_hf > 0.0 {
        stepper.enable_high_frequency(config.lambda_hf, config.hf_levels)?;
    }
    if let Some(d) = &config.depth {
        stepper.depth = Some(super::depth::DepthStep::new(ctx, d.clone(), config.iterations, config.seed, max_pixels)?);
    }
    stepper.set_profile(config.profile);
    if let Some(m) = &config.mcmc {
        stepper.mcmc = Some(super::step::McmcStep {
            passes: super::mcmc::Mcmc::new(ctx)?,
            opts: *m,
            seed: config.seed as u32,
            extent: extent.max(1e-6),
        });
    }
    if let (Some(f), Some(k)) = (&config.features, target_channels) {
        let c = f.rendered_channels(k);
        let decoder = match (f.decoder_channels, saved_decoder) {
            (None, None) => None,
            (None, Some(_)) => {
                return Err(Error::InvalidArgument(
                    "the checkpoint holds a feature decoder; resume it with --feature-decoder".into(),
                ))
            }
            (Some(_), None) if resume.is_some() => {
                return Err(Error::InvalidArgument(
                    "the checkpoint holds no feature decoder; resume it without --feature-decoder".into(),
                ))
            }
            (Some(_), None) => {
                // torch's Conv2d(C, K, 1) initialisation, seeded by the run's seed.
                let params = FeatureDecoderParams::kaiming_uniform(c, k, config.seed ^ 0xDEC0_DE00)?;
                Some(GpuFeatureDecoder::upload(ctx, &params)?)
            }
            (Some(_), Some((params, m, v))) => {
                if (params.in_channels, params.out_channels) != (c, k) {
                    return Err(Error::InvalidArgument(format!(
                        "the checkpoint's feature decoder maps {} → {} channels, this run needs {c} → {k} \
                         (--feature-decoder {c}, targets of {k} channels)",
                        params.in_channels, params.out_channels
                    )));
                }
                let d = GpuFeatureDecoder::upload(ctx, &params)?;
                d.exp_avg.upload(&m)?;
                d.exp_avg_sq.upload(&v)?;
                Some(d)
            }
        };
        stepper.enable_features(c, FeatureLossConfig { kind: f.loss, lambda: f.lambda }, decoder)?;
    }
    if let (Some(opts), Some(k)) = (&config.identity, classes) {
        let classifier = match saved_classifier {
            None if resume.is_some() => {
                return Err(Error::InvalidArgument("the checkpoint holds no identity classifier".into()))
            }
            None => {
                // torch's Conv2d(D, K, 1) initialisation, seeded by the run's seed.
                let params = ClassifierParams::kaiming_uniform(opts.dim, k, config.seed ^ 0xC1A5_5000)?;
                GpuClassifier::upload(ctx, &params)?
            }
            Some((params, m, v)) => {
                if (params.in_channels, params.out_channels) != (opts.dim, k) {
                    return Err(Error::InvalidArgument(format!(
                        "the checkpoint's classifier maps {} → {} classes, this run needs {} → {k} (--identity-dim,                          the masks' ids or --num-classes)",
                        params.in_channels, params.out_channels, opts.dim
                    )));
                }
                let c = GpuClassifier::upload(ctx, &params)?;
                c.exp_avg.upload(&m)?;
                c.exp_avg_sq.upload(&v)?;
                c
            }
        };
        stepper.enable_identity(opts.lambda, classifier)?;
        if opts.every_3d > 0 {
            let term = super::identity_3d::Consistency3d::new(ctx, opts.every_3d, opts.lambda_3d, config.seed)?;
            stepper.enable_identity_consistency(term)?;
        }
    }
    let mut profile = config.profile.then(TrainProfile::default);
    let targets_memory = {
        let mut r = MemoryReport::default();
        let pixels: u64 = views.iter().map(|v| u64::from(v.width) * u64::from(v.height)).sum();
        let targets: u64 = views.iter().map(|v| v.target.size()).sum();
        let masks: u64 = views.iter().filter_map(|v| v.mask.as_ref()).map(|(m, _)| m.size()).sum();
        r.add(MemoryScale::DatasetPixel, "training targets", targets, pixels);
        if masks > 0 {
            r.add(MemoryScale::DatasetPixel, "training masks", masks, pixels);
        }
        let features: u64 = views.iter().filter_map(|v| v.features.as_ref()).map(|f| f.buffer.size()).sum();
        if features > 0 {
            r.add(MemoryScale::DatasetPixel, "feature targets", features, pixels);
        }
        let objects: u64 = views.iter().filter_map(|v| v.objects.as_ref()).map(Buffer::size).sum();
        if objects > 0 {
            r.add(MemoryScale::DatasetPixel, "object masks", objects, pixels);
        }
        r
    };
    let position_lr = ExponentialLr::new(
        config.lr_position_init * f64::from(extent),
        config.lr_position_final * f64::from(extent),
        config.lr_position_max_steps,
    );
    let mut interrupted = false;
    // The unweighted feature losses of the last pass over the views.
    let mut recent_feature_losses: std::collections::VecDeque<f32> = std::collections::VecDeque::new();
    let mut recent_identity_losses: std::collections::VecDeque<f32> = std::collections::VecDeque::new();

    while step < config.iterations {
        if stop.load(Ordering::Relaxed) {
            interrupted = true;
            break;
        }
        let iteration = step + 1;
        let active_sh = (step / config.sh_increase_every.max(1)).min(config.sh_degree);
        if order.is_empty() {
            order = (0..views.len()).collect();
            for i in (1..order.len()).rev() {
                let j = (rng.next_u64() % (i as u64 + 1)) as usize;
                order.swap(i, j);
            }
        }
        let view_index = order.pop().unwrap_or(0);
        let view = &views[view_index];
        if let (Some(ds), Some(p)) = (stepper.depth.as_mut(), &depth_priors) {
            ds.prior = p.get(view_index).cloned();
        }
        let camera = &dataset.cameras[view.index].camera;

        // Forward, loss, backward, Adam.
        let options = RenderOptions {
            background,
            active_sh_degree: Some(active_sh),
            antialiased: config.antialiased,
            ..RenderOptions::default()
        };
        let mut lrs = LearningRates::new();
        lrs.set(groups::POSITION, position_lr.at(step) as f32)
            .set(groups::SCALE, config.lr_scale)
            .set(groups::ROTATION, config.lr_rotation)
            .set(groups::OPACITY, config.lr_opacity)
            .set(groups::SH_DC, config.lr_sh_dc)
            .set(groups::SH_REST, config.lr_sh_rest);
        for spec in &extra_specs {
            match &spec.optimizer {
                Optimizer::Frozen => {}
                Optimizer::Adam { group, lr } => {
                    lrs.set(group, *lr);
                }
                Optimizer::AdamHead { head_group, head_lr, group, lr, .. } => {
                    lrs.set(head_group, *head_lr).set(group, *lr);
                }
            }
        }
        if let Some(opts) = &config.identity {
            lrs.set(super::step::CLASSIFIER_GROUP, opts.classifier_lr);
        }
        if config.mode == SplatKind::Surfel2d {
            stepper.surface_step = SurfaceStep {
                lambda_normal: if iteration > config.normal_from { config.lambda_normal } else { 0.0 },
                lambda_dist: if iteration > config.dist_from { config.lambda_dist } else { 0.0 },
                depth_ratio: config.depth_ratio,
            };
        }
        let step_view = StepView {
            camera,
            target: &view.target,
            mask: view.mask.as_ref().map(|(buffer, kept)| LossMask { buffer, kept_pixels: *kept }),
            features: view.features.as_ref().map(|f| StepFeatureTarget {
                target: &f.buffer,
                channels: f.channels,
                height: f.height,
                width: f.width,
            }),
            objects: view.objects.as_ref(),
        };
        let result =
            stepper.run(&scene, &exp_avg, &exp_avg_sq, &step_view, &options, config.ssim_lambda, &lrs, iteration)?;
        let (l1, total) = (result.l1, result.total);
        if let Some(p) = profile.as_mut() {
            p.add_step(&result.passes);
            let mut memory = stepper.memory_report();
            memory.extend(scene.memory_report("parameters"));
            memory.extend(exp_avg.memory_report("Adam exp_avg"));
            memory.extend(exp_avg_sq.memory_report("Adam exp_avg_sq"));
            memory.extend(targets_memory.clone());
            p.observe_memory(memory, scene.len());
        }
        step = iteration;
        observer.step(&StepInfo {
            iteration,
            loss: total,
            l1,
            psnr: if result.mse > 0.0 { 10.0 * (1.0 / f64::from(result.mse)).log10() } else { f64::INFINITY },
            gaussians: scene.len(),
            normal_loss: result.normal_loss,
            dist_loss: result.dist_loss,
            feature_loss: config.features.is_some().then_some(result.feature_loss),
            identity_3d_loss: result.identity_3d_loss,
            identity_loss: config.identity.is_some().then_some(result.identity_loss),
            hf_loss: (config.lambda_hf > 0.0).then_some(result.hf_loss),
            depth_loss: stepper.depth.as_ref().map(|d| d.last_loss),
        });
        if config.identity.is_some() {
            if recent_identity_losses.len() == views.len() {
                recent_identity_losses.pop_front();
            }
            recent_identity_losses.push_back(result.identity_loss);
        }
        if config.features.is_some() {
            if recent_feature_losses.len() == views.len() {
                recent_feature_losses.pop_front();
            }
            recent_feature_losses.push_back(result.feature_loss);
        }

        // Densify and prune; reset opacities.
        // Inria's window (train.py): `iteration < densify_until_iter` and
        // `iteration > densify_from_iter`, both strict (from 500: first at 600, last at 14900).
        let densify_until = config.densify_until.min(config.iterations);
        // Either strategy gives the new scene, its moments, its GPU time and a progress line.
        let densified = if let (true, Some(ms)) = (config.densifies_at(iteration), stepper.mcmc.as_ref()) {
            let mut params = super::mcmc::McmcParams::new(config.max_gaussians, (config.seed as u32) ^ iteration);
            params.min_opacity = ms.opts.min_opacity;
            params.growth = ms.opts.growth;
            let (s, m, v, report) = ms.passes.refine(ctx, &scene, &exp_avg, &exp_avg_sq, &params)?;
            let message = format!(
                "iteration {iteration}: mcmc: relocated {} dead, added {}: {} -> {}",
                report.relocated, report.added, report.before, report.after
            );
            Some((s, m, v, ms.passes.last_gpu_ms(), message, MemoryReport::default()))
        } else if config.densifies_at(iteration) {
            let after_reset = iteration > config.opacity_reset_every;
            let params = DensifyParams {
                grad_threshold: config.densify_grad_threshold,
                dense_scale_limit: config.percent_dense * extent,
                prune_opacity: config.prune_opacity,
                prune_screen_radius: if after_reset { config.max_screen_size } else { 0.0 },
                prune_world_scale: if after_reset { 0.1 * extent } else { 0.0 },
                max_gaussians: config.max_gaussians,
                seed: (config.seed as u32) ^ iteration,
            };
            let grads = &stepper.grads;
            let stats = DensifyStats {
                grad_accum: &grads.grad2d_accum,
                grad_count: &grads.visible_count,
                max_radii: Some(&grads.max_radii),
            };
            // Target-specific training: from `semantic_densify_from`, only the Gaussians with
            // max over targets of p(id) > 0.3 may be kept, cloned or split; the others are pruned.
            // Computed on the host from the downloaded codes and classifier (f64, as `extract`):
            // densification steps are rare, so the readback costs little.
            let eligible = match (&config.identity, stepper.identity_classifier()) {
                (Some(opts), Some(c)) if !opts.targets.is_empty() && iteration >= opts.semantic_densify_from => {
                    let (spec, codes) = scene.attributes().find(|(a, _)| a.name == IDENTITY).ok_or_else(|| {
                        Error::InvalidArgument("target-specific training: the scene has no identity codes".into())
                    })?;
                    let codes = codes.download::<f32>(scene.len() as usize * spec.width as usize)?;
                    let p = super::extract::target_probabilities(&codes, spec.width, &c.download()?, &opts.targets)?;
                    let eligible: Vec<bool> = p.iter().map(|&p| p > TARGET_PROBABILITY).collect();
                    let kept = eligible.iter().filter(|&&e| e).count();
                    if kept == 0 {
                        observer.message(&format!(
                            "iteration {iteration}: semantic densification: no Gaussian has p(target) > \
                             {TARGET_PROBABILITY} yet; nothing pruned for it"
                        ));
                        None
                    } else {
                        observer.message(&format!(
                            "iteration {iteration}: semantic densification: {kept} of {} Gaussians with p(target) > \
                             {TARGET_PROBABILITY}, {} others pruned",
                            eligible.len(),
                            eligible.len() - kept
                        ));
                        Some(eligible)
                    }
                }
                _ => None,
            };
            let (s, m, v, report) =
                densifier.run_masked(ctx, &scene, &exp_avg, &exp_avg_sq, &stats, &params, eligible.as_deref())?;
            let message = format!(
                "iteration {iteration}: densified {} -> {} (cloned {}, split {}, pruned {})",
                report.before, report.after, report.cloned, report.split, report.pruned
            );
            Some((s, m, v, densifier.last_gpu_ms(), message, densifier.last_scratch()))
        } else {
            None
        };
        if let Some((s, m, v, gpu_ms, message, scratch)) = densified {
            if let Some(p) = profile.as_mut() {
                // The run's largest point is here: the old scene and moments, the new ones and
                // (classic densification) its scratch, beside the step's buffers.
                let mut memory = stepper.memory_report();
                memory.extend(scene.memory_report("parameters"));
                memory.extend(exp_avg.memory_report("Adam exp_avg"));
                memory.extend(exp_avg_sq.memory_report("Adam exp_avg_sq"));
                memory.extend(targets_memory.clone());
                memory.extend(s.memory_report("densification: new parameters"));
                memory.extend(m.memory_report("densification: new exp_avg"));
                memory.extend(v.memory_report("densification: new exp_avg_sq"));
                memory.extend(scratch);
                p.observe_memory(memory, scene.len());
            }
            scene = s;
            exp_avg = m;
            exp_avg_sq = v;
            if config.antialiased {
                refresh_filter_3d(&scene, &train_cameras)?;
            }
            stepper.reset_for(&scene)?;
            if let Some(p) = profile.as_mut() {
                p.add("densify", gpu_ms);
            }
            observer.message(&message);
        }
        // Mip-Splatting's train.py: after densification ends, the 3D filter follows the centres
        // every 100 iterations, but not in the last 100.
        if config.antialiased
            && iteration.is_multiple_of(100)
            && iteration > densify_until
            && iteration + 100 < config.iterations
        {
            refresh_filter_3d(&scene, &train_cameras)?;
        }
        // Never on the last iteration: a run that ends on a reset would save washed-out opacities.
        // As Inria's train.py: every `opacity_reset_every` while densifying, and once at
        // `densify_from` over a white background.
        let periodic = config.opacity_reset_every > 0 && iteration % config.opacity_reset_every == 0;
        let white_start = config.white_background && iteration == config.densify_from;
        // MCMC has no opacity resets (its regulariser and relocation take their place).
        if (periodic || white_start)
            && config.mcmc.is_none()
            && iteration < densify_until
            && iteration < config.iterations
        {
            let mut logits = scene.opacity_logits().download::<f32>(scene.len() as usize)?;
            let cap = inverse_sigmoid(0.01);
            for l in &mut logits {
                *l = l.min(cap);
            }
            scene.opacity_logits().upload(&logits)?;
            let mut rec = Recorder::new(ctx)?;
            rec.fill(exp_avg.opacity_logits(), 0, None)?;
            rec.fill(exp_avg_sq.opacity_logits(), 0, None)?;
            rec.submit_and_wait()?;
        }

        let last = iteration == config.iterations;
        if config.eval_every > 0 && iteration % config.eval_every == 0 && !last {
            if let Some(report) = eval_views(ctx, &mut stepper.renderer, &scene, dataset, out_dir, iteration, config)? {
                observer.eval(iteration, &report);
            }
        }
        if config.save_every > 0 && iteration % config.save_every == 0 && !last {
            let state = SaveState::of(config, rng, &order, dataset, &stepper);
            save(out_dir, iteration, &scene, &exp_avg, &exp_avg_sq, &state)?;
            observer.message(&format!("iteration {iteration}: saved"));
        }
    }

    if interrupted {
        observer.message(&format!("interrupted at iteration {step}: saving the checkpoint and the PLY"));
    }
    let state = SaveState::of(config, rng, &order, dataset, &stepper);
    let final_ply = save(out_dir, step, &scene, &exp_avg, &exp_avg_sq, &state)?;
    let feature_decoder =
        stepper.feature_decoder().map(|_| final_ply.with_file_name(FEATURE_DECODER_FILE)).filter(|p| p.is_file());
    let classifier =
        stepper.identity_classifier().map(|_| final_ply.with_file_name(CLASSIFIER_FILE)).filter(|p| p.is_file());
    host_scene = scene.download()?;
    // A stop request after the last step (a signal during the final save) skips the evaluation.
    let eval = if interrupted || stop.load(Ordering::Relaxed) {
        None
    } else {
        eval_views(ctx, &mut stepper.renderer, &scene, dataset, out_dir, step, config)?
    };
    if let Some(r) = &eval {
        observer.eval(step, r);
    }
    Ok(TrainSummary {
        iterations: step,
        gaussians: host_scene.len() as u32,
        final_ply,
        eval,
        interrupted,
        seconds: started.elapsed().as_secs_f64(),
        profile,
        feature_loss: (!recent_feature_losses.is_empty())
            .then(|| recent_feature_losses.iter().sum::<f32>() / recent_feature_losses.len() as f32),
        feature_decoder,
        identity_loss: (!recent_identity_losses.is_empty())
            .then(|| recent_identity_losses.iter().sum::<f32>() / recent_identity_losses.len() as f32),
        classifier,
    })
}

/// Recomputes the scene's 3D filter (its `filter_3d` attribute) from its current centres.
fn refresh_filter_3d(scene: &GpuScene, cameras: &[Camera]) -> Result<()> {
    let buffer = scene
        .attribute(FILTER_3D)
        .ok_or_else(|| Error::InvalidArgument("antialiased training: the scene has no filter_3d attribute".into()))?;
    let means: Vec<[f32; 3]> = scene.means().download(scene.len() as usize)?;
    buffer.upload(&compute_filter_3d(&means, cameras))
}

/// Evaluates on the held-out views (antialiased if the run is); with `config.eval_images`, writes the side-by-side PNGs under
/// `out_dir/eval/iteration_<N>/`.
fn eval_views(
    ctx: &Arc<Context>,
    renderer: &mut Renderer,
    scene: &GpuScene,
    dataset: &Dataset,
    out_dir: &Path,
    iteration: u32,
    config: &TrainConfig,
) -> Result<Option<EvalReport>> {
    if dataset.eval_views().next().is_none() {
        return Ok(None);
    }
    let dir = config.eval_images.then(|| out_dir.join("eval").join(format!("iteration_{iteration}")));
    let eval = EvalOptions { image_dir: dir.as_deref(), antialiased: config.antialiased, keep: None };
    Ok(Some(evaluate_with_images(ctx, renderer, scene, dataset, dataset.eval_views(), &eval)?))
}

/// What a save needs beside the scene and its moments.
struct SaveState<'a> {
    rng: Rng,
    order: &'a [usize],
    kind: &'static str,
    /// Trained in antialiased mode: recorded (`"antialiased": true`) so a resume must agree.
    antialiased: bool,
    /// Trained with MCMC densification: recorded (`"strategy": "mcmc"`) so a resume must agree.
    mcmc: bool,
    dataset: &'a Dataset,
    /// Its feature decoder (if any) is saved beside the PLY and in the checkpoint.
    stepper: &'a TrainStep,
}

impl<'a> SaveState<'a> {
    fn of(config: &TrainConfig, rng: Rng, order: &'a [usize], dataset: &'a Dataset, stepper: &'a TrainStep) -> Self {
        Self {
            rng,
            order,
            kind: kind_name(config.mode),
            antialiased: config.antialiased,
            mcmc: config.mcmc.is_some(),
            dataset,
            stepper,
        }
    }
}

/// Writes the PLY of `iteration` (with a feature decoder, also `feature_decoder.npy` beside it;
/// with identity training, `classifier.npz`)
/// and `out_dir/ckpt` (the checkpoint `--resume` reads; it holds the decoder and its moments).
/// The densification accumulators are not saved: a resumed run continues bit-compatibly when
/// the checkpoint was taken at a densification step or outside the densification window (saves
/// every multiple of `densify_every` are), otherwise the statistics restart from zero.
fn save(
    out_dir: &Path,
    iteration: u32,
    scene: &GpuScene,
    exp_avg: &GpuScene,
    exp_avg_sq: &GpuScene,
    state: &SaveState<'_>,
) -> Result<PathBuf> {
    let host: GaussianScene = scene.download()?;
    let ply = write_point_cloud_as(out_dir, iteration, &host, scene.kind())?;
    let mut extra = serde_json::json!({
        "rng": state.rng.0,
        "order": state.order,
        "kind": state.kind,
        "dataset": dataset_identity(state.dataset),
    });
    if state.antialiased {
        extra["antialiased"] = serde_json::json!(true);
    }
    if state.mcmc {
        extra["strategy"] = serde_json::json!("mcmc");
    }
    if let Some(c) = state.stepper.feature_channels() {
        extra["features"] = serde_json::json!({ "channels": c });
    }
    if let Some(d) = state.stepper.feature_decoder() {
        let params = d.download()?;
        let n = d.param_count() as usize;
        let (m, v) = (d.exp_avg.download::<f32>(n)?, d.exp_avg_sq.download::<f32>(n)?);
        save_feature_decoder(ply.with_file_name(FEATURE_DECODER_FILE), &params)?;
        extra["features"]["target_channels"] = serde_json::json!(params.out_channels);
        extra["feature_decoder"] = decoder_state_json(&params, &m, &v);
    }
    if let Some(c) = state.stepper.identity_classifier() {
        let params = c.download()?;
        let n = c.param_count() as usize;
        let (m, v) = (c.exp_avg.download::<f32>(n)?, c.exp_avg_sq.download::<f32>(n)?);
        save_classifier(ply.with_file_name(CLASSIFIER_FILE), &params)?;
        extra["identity"] = serde_json::json!({ "dim": params.in_channels, "classes": params.out_channels });
        extra["identity_classifier"] = decoder_state_json(&params, &m, &v);
    }
    Checkpoint {
        step: iteration,
        scene: host,
        exp_avg: exp_avg.download()?,
        exp_avg_sq: exp_avg_sq.download()?,
        extra,
    }
    .save(out_dir.join("ckpt"))?;
    Ok(ply)
}
