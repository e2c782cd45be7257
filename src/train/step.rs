//! `TrainStep`: one 3DGS or 2DGS training iteration on the GPU — render the view, the photometric loss
//! and its image gradient, the backward passes, Adam over every parameter group — shared by the
//! trainer (`train::train`) and `cargo bench --bench train`. Every step reports GPU times per
//! pass (forward stages, loss, backward, Adam; with profiling on, every backward and loss
//! dispatch separately) and the buffers it holds ([`TrainStep::memory_report`]).
//!
//! The render stays on the GPU: the loss reads the renderer's colour buffer, and a step is one
//! submission (frame with an intersection capacity, loss, step gate, backward, Adam; see
//! [`TrainStep::run`]) whose only readbacks are the intersection count and the loss values (L1,
//! SSIM, total, MSE for the PSNR), read from mapped memory after its fence.
//! `set_single_submission(false)` gives the separate submissions, `set_host_roundtrip` the old
//! path (image downloaded, uploaded again as the loss input), for comparison.
//!
//! A surfel (2DGS) scene adds the surface regularizers ([`SurfaceStep`]) in the loss
//! submission, GPU-resident too: `kernels::SurfelMaps` splits the renderer's normal/distortion
//! buffer and mixes the surface depth, `kernels::SurfaceLoss` writes the depth, normal and
//! distortion gradients, and those buffers are the backward's `PixelGradients`; one more
//! readback (the three surface-loss values).
//!
//! With features on ([`TrainStep::enable_features`], Feature 3DGS distillation) the frame also
//! blends the scene's `features` attribute (`Renderer::render_features_on_gpu`), the loss
//! submission adds `kernels::FeatureLoss` (optionally through the 1×1 decoder) on the
//! renderer's feature buffer against the view's target, the backward is
//! `Renderer::backward_with_features` with the feature loss's dL/dF (the features' gradient goes
//! to the `features` attribute's gradient buffer, what they send through alpha to the geometry),
//! and Adam steps the decoder beside the schema's groups. One more readback (the feature loss).
//!
//! With identity training on ([`TrainStep::enable_identity`], Gaussian Grouping) the frame
//! blends the scene's `identity` attribute the same way (background 0), the loss submission adds
//! `kernels::IdentityLoss` (1×1 classifier, softmax cross-entropy against the view's object ids)
//! on the renderer's feature buffer, its dL/dE goes through `backward_with_features` (to the
//! codes and, through alpha, the geometry), and Adam steps the classifier (group
//! [`CLASSIFIER_GROUP`]). Features and identity are one or the other in a step: the renderer
//! blends one feature attribute per frame.

use std::sync::Arc;

use crate::attributes::{groups, LearningRates, Optimizer, FEATURES, IDENTITY};
use crate::camera::Camera;
use crate::error::{Error, Result};
use crate::kernels::{
    finite_loss, Adam, AdamStep, FeatureLoss, FeatureLossConfig, FeatureLossScratch, FeatureLossShape, GpuClassifier,
    GpuFeatureDecoder, HfScratch, HighFrequencyLoss, IdentityLoss, IdentityLossScratch, LossMask, LossScratch,
    PhotometricLoss, StepGate, SurfaceGrads, SurfaceIntrinsics, SurfaceLoss, SurfaceMaps, SurfaceScratch,
    SurfaceWeights, SurfelFrameMaps, SurfelMaps, CLASSIFIER_LR, DECODER_LR, GATE_NOT_FINITE, GATE_OVERFLOW,
    HF_MAX_LEVELS,
};
use crate::render::{
    BackwardMode, BackwardOptions, FeatureGradients, FeatureInput, GpuGradients, GpuScene, MemoryReport, MemoryScale,
    PixelGradients, RenderOptions, Renderer, STAGES,
};
use crate::scene::SplatKind;
use crate::vk::{Buffer, Context, DeviceProfile, Memory, Recorder, Timings};

/// The view one step trains on: its camera, its target image (interleaved RGB f32 on the GPU,
/// `width × height` of the camera), optional loss mask and, for a step with features on, its
/// feature target.
#[derive(Clone, Copy)]
pub struct StepView<'a> {
    pub camera: &'a Camera,
    pub target: &'a Buffer,
    pub mask: Option<LossMask<'a>>,
    /// Required exactly when the step has features on ([`TrainStep::enable_features`]).
    pub features: Option<StepFeatureTarget<'a>>,
    /// The view's object ids, `u32` per pixel at the camera's size, each below the classifier's
    /// `K`: required exactly when identity training is on ([`TrainStep::enable_identity`]).
    pub objects: Option<&'a Buffer>,
}

/// A view's feature target on the GPU: `[channels × height × width]` f32, channel-major, at any
/// resolution (the render is resized to it bilinearly, `align_corners=True`).
#[derive(Clone, Copy, Debug)]
pub struct StepFeatureTarget<'a> {
    pub target: &'a Buffer,
    pub channels: u32,
    pub height: u32,
    pub width: u32,
}

/// The Adam group name of the feature decoder's parameters in [`LearningRates`] (default
/// [`DECODER_LR`]).
pub const DECODER_GROUP: &str = "feature_decoder";

/// The Adam group name of the identity classifier's parameters in [`LearningRates`] (default
/// [`CLASSIFIER_LR`]).
pub const CLASSIFIER_GROUP: &str = "identity_classifier";

/// The identity-training state of a step: the loss, the classifier, dL/d rendered identity, the
/// loss output and a loss scratch per pixel count.
struct IdentityState {
    dim: u32,
    lambda: f32,
    loss: IdentityLoss,
    classifier: GpuClassifier,
    /// dL/d rendered identity, `[D × max_pixels]`.
    grad_render: Buffer,
    out: Buffer,
    scratch: Vec<IdentityLossScratch>,
    /// The 3D consistency term ([`TrainStep::enable_identity_consistency`]).
    consistency: Option<super::identity_3d::Consistency3d>,
}

/// The feature-distillation state of a step: the loss, the optional decoder, the gradient of
/// the rendered features and the loss output, and a loss scratch per (render, target) shape.
struct FeatureState {
    channels: u32,
    config: FeatureLossConfig,
    loss: FeatureLoss,
    decoder: Option<GpuFeatureDecoder>,
    /// dL/d rendered features, `[C × max_pixels]`.
    grad_render: Buffer,
    out: Buffer,
    scratch: Vec<FeatureLossScratch>,
}

/// The 2DGS surface regularizers of a step (surfel scenes only; see `kernels::SurfaceLoss`):
/// weights of the normal-consistency and distortion terms (0 = off: nothing recorded) and the
/// surface depth the normal from depth is computed on, `(1 − depth_ratio)·expected +
/// depth_ratio·median` (2DGS `depth_ratio`: 0 for unbounded scenes, 1 for objects).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SurfaceStep {
    pub lambda_normal: f32,
    pub lambda_dist: f32,
    pub depth_ratio: f32,
}

/// The surface-loss state of a surfel step: the maps it reads (split out of the renderer's
/// buffers), the gradients it writes (the backward's pixel gradients), its output.
struct SurfaceState {
    loss: SurfaceLoss,
    maps: SurfelMaps,
    normal: Buffer,
    distortion: Buffer,
    surf_depth: Buffer,
    grad_depth: Buffer,
    /// d L / d median depth: `depth_ratio` × d L / d surface depth (only for 0 < r < 1; at r = 1
    /// `grad_depth` itself is the median's gradient).
    grad_median: Buffer,
    grad_normal: Buffer,
    grad_distortion: Buffer,
    out: Buffer,
    scratch: Option<(u32, u32, SurfaceScratch)>,
}

impl SurfaceState {
    fn new(ctx: &Arc<Context>, max_pixels: usize, profile: &DeviceProfile) -> Result<Self> {
        let b = |name: &str, per: usize| Buffer::with_len::<f32>(ctx, name, per * max_pixels);
        Ok(Self {
            loss: SurfaceLoss::with_profile(ctx, profile)?,
            maps: SurfelMaps::new(ctx)?,
            normal: b("surface: normal", 3)?,
            distortion: b("surface: distortion", 1)?,
            surf_depth: b("surface: surface depth", 1)?,
            grad_depth: b("surface: dL/ddepth", 1)?,
            grad_median: b("surface: dL/dmedian depth", 1)?,
            grad_normal: b("surface: dL/dnormal", 3)?,
            grad_distortion: b("surface: dL/ddistortion", 1)?,
            out: Buffer::with_len::<f32>(ctx, "surface: loss", 3)?,
            scratch: None,
        })
    }

    fn per_pixel(&self) -> [&Buffer; 7] {
        [
            &self.normal,
            &self.distortion,
            &self.surf_depth,
            &self.grad_depth,
            &self.grad_median,
            &self.grad_normal,
            &self.grad_distortion,
        ]
    }
}

/// What one step measured.
#[derive(Clone, Debug, Default)]
pub struct StepResult {
    pub l1: f32,
    pub ssim: f32,
    /// The photometric loss plus, for surfels, the weighted surface terms.
    pub total: f32,
    /// Surfel scenes: the unweighted normal-consistency and distortion losses of the step (0
    /// when that term is off).
    pub normal_loss: f32,
    pub dist_loss: f32,
    /// MSE of the render clamped to [0, 1] against the target (kept pixels): the PSNR is
    /// `10 log10(1 / mse)`.
    pub mse: f32,
    /// With features on: the unweighted feature loss (`total` holds λ times it); else 0.
    pub feature_loss: f32,
    /// With identity training on: the unweighted identity loss (`total` holds λ times it);
    /// else 0.
    pub identity_loss: f32,
    /// The weighted 3D identity consistency term at the iterations it ran (in `total`).
    pub identity_3d_loss: Option<f32>,
    /// With the high-frequency loss on: its unweighted value (`total` holds λ times it); else 0.
    pub hf_loss: f32,
    /// With the weighted L1 term on ([`TrainStep::enable_weighted_l1`]): its unweighted value
    /// (`total` holds λ times it); else 0.
    pub weighted_l1: f32,
    /// The render (interleaved RGB, as `RenderOutputs::rgb`) with the host round trip on,
    /// else empty.
    pub rgb: Vec<f32>,
    /// GPU milliseconds per pass: `forward: <stage>` (`render::STAGES`), `loss`, `backward`
    /// (with profiling: `loss: <pass>`, `backward: <pass>` per dispatch instead), `adam`.
    pub passes: Vec<(String, f64)>,
}

/// Renderer, loss, optimiser and the per-step buffers of a training run.
pub struct TrainStep {
    ctx: Arc<Context>,
    pub renderer: Renderer,
    loss: PhotometricLoss,
    adam: Adam,
    /// Gradients of the last step and the densification statistics since the last reset.
    pub grads: GpuGradients,
    /// The loss input of the host round trip (allocated when first turned on).
    rendered: Option<Buffer>,
    host_roundtrip: bool,
    pixel_grad: Buffer,
    loss_out: Buffer,
    max_pixels: usize,
    loss_scratch: Option<(u32, u32, LossScratch)>,
    backward: BackwardOptions,
    profile: bool,
    /// Surfel scenes: the surface losses (built in `new` for a surfel scene).
    surface: Option<SurfaceState>,
    /// The surface terms of the next steps (surfel scenes; ignored for 3DGS).
    pub surface_step: SurfaceStep,
    /// Depth priors (`super::depth`): the term the trainer turns on, and the view's prior it
    /// sets before each step.
    pub depth: Option<super::depth::DepthStep>,
    /// Feature distillation (built by [`enable_features`](Self::enable_features)).
    features: Option<FeatureState>,
    /// Identity training (built by [`enable_identity`](Self::enable_identity)).
    identity: Option<IdentityState>,
    /// MCMC densification's per-step terms (regularisers before Adam, position noise after).
    pub mcmc: Option<McmcStep>,
    /// The high-frequency loss (built by [`enable_high_frequency`](Self::enable_high_frequency)).
    high_frequency: Option<HighFrequencyState>,
    /// The weighted L1 term ([`enable_weighted_l1`](Self::enable_weighted_l1)).
    weighted_l1: Option<WeightedL1State>,
    /// One submission per step where it applies ([`set_single_submission`](Self::set_single_submission)).
    single_submission: bool,
    /// Set by [`run_gradients`](Self::run_gradients) for its step: Adam leaves the scene alone.
    gradients_only: bool,
    gate: StepGate,
    /// Mapped: the gate and the loss values of the last single-submission step.
    step_readback: Buffer,
}

/// The loss values a step read back: L1, SSIM, total, MSE; the surface losses' (normal,
/// distortion, weighted sum); the high-frequency loss's (weighted, raw).
struct LossReadings {
    loss: [f32; 4],
    surface: Option<[f32; 3]>,
    hf: Option<[f32; 2]>,
    weighted: Option<[f32; 2]>,
}

impl LossReadings {
    /// The step's losses (`total` = photometric + surface + high-frequency; the rest left to
    /// the caller).
    fn result(&self, iteration: u32) -> Result<StepResult> {
        let [l1, ssim, total, mse] = self.loss;
        let (normal_loss, dist_loss, total) = match self.surface {
            Some(v) => (v[0], v[1], total + v[2]),
            None => (0.0, 0.0, total),
        };
        let (hf_loss, total) = match self.hf {
            Some(v) if !(v[0].is_finite() && v[1].is_finite()) => {
                return Err(Error::InvalidArgument(format!(
                    "iteration {iteration}: the high-frequency loss is {} (the render or the target holds NaN or Inf)",
                    v[1]
                )))
            }
            Some(v) => (v[1], total + v[0]),
            None => (0.0, total),
        };
        let (weighted_l1, total) = match self.weighted {
            Some(v) if !(v[0].is_finite() && v[1].is_finite()) => {
                return Err(Error::InvalidArgument(format!(
                    "iteration {iteration}: the weighted L1 term is {} (the render, the target or a weight holds NaN \
                     or Inf)",
                    v[1]
                )))
            }
            Some(v) => (v[1], total + v[0]),
            None => (0.0, total),
        };
        Ok(StepResult { l1, ssim, total, normal_loss, dist_loss, mse, hf_loss, weighted_l1, ..StepResult::default() })
    }
}

/// The backward's pixel gradients: the loss's image gradient, (surfels with the surface
/// losses on) their depth, normal, distortion and median-depth gradients, and (depth priors)
/// the prior's depth and alpha gradients (its depth gradient summed with the surface
/// losses'). A function of the step's fields (not of the step), so the renderer can be
/// borrowed mutably beside it.
fn pixel_gradients<'s>(
    pixel_grad: &'s Buffer,
    surface: Option<&'s SurfaceState>,
    depth: Option<&'s super::depth::DepthStep>,
    ss: SurfaceStep,
    surface_on: bool,
) -> PixelGradients<'s> {
    match (surface_on, surface) {
        (true, Some(st)) => PixelGradients {
            rgb: pixel_grad,
            // The surface losses' expected-depth gradient, which holds the prior's too
            // (DepthStep::record adds it there), or the prior's alone.
            depth: surface_depth_gradient(surface, ss, surface_on).or(depth.map(|d| &d.grad_depth)),
            alpha: depth.map(|d| &d.grad_alpha),
            normal: (ss.lambda_normal > 0.0).then_some(&st.grad_normal),
            distortion: (ss.lambda_dist > 0.0).then_some(&st.grad_distortion),
            // r = 1: the surface depth is the median depth, its gradient unsplit.
            median_depth: (ss.lambda_normal > 0.0 && ss.depth_ratio > 0.0).then_some(if ss.depth_ratio < 1.0 {
                &st.grad_median
            } else {
                &st.grad_depth
            }),
        },
        _ => PixelGradients {
            depth: depth.map(|d| &d.grad_depth),
            alpha: depth.map(|d| &d.grad_alpha),
            ..PixelGradients::rgb(pixel_grad)
        },
    }
}

/// The surface losses' gradient with respect to the expected depth when this step has one
/// (a surfel step with the normal loss on and `depth_ratio` < 1; at 1 the surface depth is the
/// median's): the buffer the depth priors' gradient is added to, so the backward gets both.
fn surface_depth_gradient(surface: Option<&SurfaceState>, ss: SurfaceStep, surface_on: bool) -> Option<&Buffer> {
    surface.filter(|_| surface_on && ss.lambda_normal > 0.0 && ss.depth_ratio < 1.0).map(|st| &st.grad_depth)
}

/// Adds `ms` to the pass `key` of `passes` (appended if new).
fn merge_pass(passes: &mut Vec<(String, f64)>, key: &str, ms: f64) {
    match passes.iter_mut().find(|(k, _)| k == key) {
        Some(e) => e.1 += ms,
        None => passes.push((key.to_string(), ms)),
    }
}

/// The high-frequency loss of a training step: weight, levels, the pass, its scratch for the
/// current image size and its output.
/// The weighted L1 term of a step ([`TrainStep::enable_weighted_l1`]).
struct WeightedL1State {
    lambda: f32,
    pass: crate::kernels::WeightedL1,
    partials: Buffer,
    /// Per-pixel weights, host-visible: the caller writes them before each step.
    weights: Buffer,
    out: Buffer,
}

struct HighFrequencyState {
    lambda: f32,
    levels: u32,
    loss: HighFrequencyLoss,
    scratch: Option<HfScratch>,
    out: Buffer,
}

/// MCMC's per-step terms in a training step: the opacity and scale regularisers' gradients
/// are added before Adam, the position noise follows Adam, in the same submission.
pub struct McmcStep {
    pub passes: super::mcmc::Mcmc,
    pub opts: super::mcmc::McmcTraining,
    /// Mixed with the iteration into each step's noise seed.
    pub seed: u32,
    /// The scene extent (`Dataset::normalization.radius`): the noise and the scale
    /// regulariser are computed in units of it, as gsplat computes them in its normalised world
    /// (`normalize_world_space`, scene scale ≈ 1), so they do not depend on the capture's units.
    pub extent: f32,
}

fn ms_between(t: &Timings, from: &str, to: &str) -> f64 {
    t.between(from, to).unwrap_or(0.0) / 1e6
}

/// Per-dispatch intervals of a profiled submission, as `(prefix: pass, ms)`, merging repeats.
fn dispatch_passes(prefix: &str, t: &Timings, out: &mut Vec<(String, f64)>) {
    for (label, ns) in t.intervals() {
        if label == "end" {
            continue;
        }
        let key = format!("{prefix}: {label}");
        match out.iter_mut().find(|(k, _)| *k == key) {
            Some(e) => e.1 += ns / 1e6,
            None => out.push((key, ns / 1e6)),
        }
    }
}

impl TrainStep {
    /// For `scene` and views of at most `max_pixels` pixels. `deterministic`: the backward's
    /// fixed-order reduction (bit-identical runs).
    pub fn new(ctx: &Arc<Context>, scene: &GpuScene, max_pixels: usize, deterministic: bool) -> Result<Self> {
        Self::with_profile(ctx, scene, max_pixels, deterministic, ctx.profile())
    }

    /// [`new`](Self::new) with the kernel shapes of `profile` instead of the context's (the
    /// renderer's blends, sorts and scans, the surface loss), e.g. `ctx.profile_with(&overrides)?`
    /// for a same-run comparison (`cargo bench --bench train`).
    pub fn with_profile(
        ctx: &Arc<Context>,
        scene: &GpuScene,
        max_pixels: usize,
        deterministic: bool,
        profile: &DeviceProfile,
    ) -> Result<Self> {
        let max_pixels = max_pixels.max(1);
        Ok(Self {
            ctx: ctx.clone(),
            renderer: Renderer::with_profile(ctx, profile)?,
            loss: PhotometricLoss::with_profile(ctx, profile)?,
            adam: Adam::new(ctx)?,
            grads: GpuGradients::new(ctx, scene)?,
            rendered: None,
            host_roundtrip: false,
            pixel_grad: Buffer::with_len::<f32>(ctx, "dL/drgb", 3 * max_pixels)?,
            loss_out: Buffer::with_len::<f32>(ctx, "loss", 4)?,
            max_pixels,
            loss_scratch: None,
            backward: BackwardOptions {
                mode: if deterministic { BackwardMode::Deterministic } else { BackwardMode::Auto },
            },
            profile: false,
            surface: match scene.kind() {
                SplatKind::Surfel2d => Some(SurfaceState::new(ctx, max_pixels, profile)?),
                SplatKind::Gaussian3d => None,
            },
            surface_step: SurfaceStep::default(),
            depth: None,
            features: None,
            identity: None,
            mcmc: None,
            high_frequency: None,
            weighted_l1: None,
            single_submission: true,
            gradients_only: false,
            gate: StepGate::new(ctx)?,
            step_readback: Buffer::new(ctx, "step readback", 4 * 16, Memory::Download)?,
        })
    }

    /// Turns feature distillation on: every later step renders the scene's `features`
    /// attribute (`channels` wide), adds `config`'s feature loss against the view's
    /// [`StepView::features`] target (through `decoder`, `channels` → the target's, when given)
    /// and steps the decoder's Adam (group [`DECODER_GROUP`]) after the scene's.
    pub fn enable_features(
        &mut self,
        channels: u32,
        config: FeatureLossConfig,
        decoder: Option<GpuFeatureDecoder>,
    ) -> Result<()> {
        if !(config.lambda.is_finite() && config.lambda >= 0.0) {
            return Err(Error::InvalidArgument(format!("training step: feature loss weight {}", config.lambda)));
        }
        if self.identity.is_some() {
            return Err(Error::InvalidArgument(
                "training step: features and identity training cannot both be on (one feature render per frame)".into(),
            ));
        }
        if let Some(d) = &decoder {
            if d.in_channels != channels {
                return Err(Error::InvalidArgument(format!(
                    "training step: a decoder from {} channels for {channels} rendered channels",
                    d.in_channels
                )));
            }
        }
        let words = channels as usize * self.max_pixels;
        self.features = Some(FeatureState {
            channels,
            config,
            loss: FeatureLoss::new(&self.ctx)?,
            decoder,
            grad_render: Buffer::with_len::<f32>(&self.ctx, "features: dL/dF", words)?,
            out: Buffer::with_len::<f32>(&self.ctx, "features: loss", 2)?,
            scratch: Vec::new(),
        });
        Ok(())
    }

    /// Turns identity training on: every later step renders the scene's `identity` attribute
    /// (`classifier.in_channels` wide, background 0), adds the identity loss (weight `lambda`)
    /// of `classifier`'s logits against the view's [`StepView::objects`] and steps the
    /// classifier's Adam (group [`CLASSIFIER_GROUP`]) after the scene's.
    /// Adds a per-pixel weighted L1 term with weight `lambda` (`kernels::WeightedL1`: the mean
    /// over a frame's elements of `w[pixel] · |render − target|`), in the loss submission. The
    /// weights are the caller's to write before each step ([`weighted_l1_weights`]
    /// (Self::weighted_l1_weights)); they start at 0 (the term adds nothing).
    pub fn enable_weighted_l1(&mut self, lambda: f32) -> Result<()> {
        if !(lambda.is_finite() && lambda >= 0.0) {
            return Err(Error::InvalidArgument(format!("training step: weighted L1 weight {lambda}")));
        }
        let pass = crate::kernels::WeightedL1::new(&self.ctx)?;
        let pixels = crate::kernels::check_len("training step", self.max_pixels.max(1))?;
        let mut weights = Buffer::new(&self.ctx, "weighted L1: weights", 4 * u64::from(pixels), Memory::Upload)?;
        weights.mapped_mut()?.fill(0);
        self.weighted_l1 = Some(WeightedL1State {
            lambda,
            partials: pass.partials(&self.ctx, pixels)?,
            pass,
            weights,
            out: Buffer::with_len::<f32>(&self.ctx, "weighted L1: loss", 2)?,
        });
        Ok(())
    }

    /// The weighted L1 term's per-pixel weights (`max_pixels` f32, the next view's first
    /// `width · height` used), to write before a step (none may be in flight); `None` when the
    /// term is off.
    pub fn weighted_l1_weights(&mut self) -> Result<Option<&mut [f32]>> {
        match self.weighted_l1.as_mut() {
            Some(ws) => Ok(Some(bytemuck::cast_slice_mut(ws.weights.mapped_mut()?))),
            None => Ok(None),
        }
    }

    /// Adds the high-frequency loss (`reference::hf_loss`: L1 between the Haar detail bands of
    /// render and target over `levels` levels) with weight `lambda`, in the loss submission.
    pub fn enable_high_frequency(&mut self, lambda: f32, levels: u32) -> Result<()> {
        if !(lambda.is_finite() && lambda >= 0.0) {
            return Err(Error::InvalidArgument(format!("training step: high-frequency loss weight {lambda}")));
        }
        if !(1..=HF_MAX_LEVELS).contains(&levels) {
            return Err(Error::InvalidArgument(format!(
                "training step: {levels} high-frequency levels, must be 1..={HF_MAX_LEVELS}"
            )));
        }
        self.high_frequency = Some(HighFrequencyState {
            lambda,
            levels,
            loss: HighFrequencyLoss::new(&self.ctx)?,
            scratch: None,
            out: Buffer::with_len::<f32>(&self.ctx, "high-frequency: loss", 2)?,
        });
        Ok(())
    }

    pub fn enable_identity(&mut self, lambda: f32, classifier: GpuClassifier) -> Result<()> {
        if !(lambda.is_finite() && lambda >= 0.0) {
            return Err(Error::InvalidArgument(format!("training step: identity loss weight {lambda}")));
        }
        if self.features.is_some() {
            return Err(Error::InvalidArgument(
                "training step: features and identity training cannot both be on (one feature render per frame)".into(),
            ));
        }
        let dim = classifier.in_channels;
        self.identity = Some(IdentityState {
            dim,
            lambda,
            loss: IdentityLoss::new(&self.ctx)?,
            classifier,
            grad_render: Buffer::with_len::<f32>(&self.ctx, "identity: dL/dE", dim as usize * self.max_pixels)?,
            out: Buffer::with_len::<f32>(&self.ctx, "identity: loss", 2)?,
            scratch: Vec::new(),
            consistency: None,
        });
        Ok(())
    }

    /// Adds the 3D identity consistency term (after the backward, before Adam, at the
    /// iterations it is due); identity training must be on.
    pub fn enable_identity_consistency(&mut self, term: super::identity_3d::Consistency3d) -> Result<()> {
        let is = self.identity.as_mut().ok_or_else(|| {
            Error::InvalidArgument(
                "training step: the 3D identity term needs identity training (enable_identity)".into(),
            )
        })?;
        is.consistency = Some(term);
        Ok(())
    }

    /// The identity classifier trained by the steps (identity training only).
    pub fn identity_classifier(&self) -> Option<&GpuClassifier> {
        self.identity.as_ref().map(|i| &i.classifier)
    }

    /// The feature decoder trained by the steps (feature distillation with a decoder only).
    pub fn feature_decoder(&self) -> Option<&GpuFeatureDecoder> {
        self.features.as_ref().and_then(|f| f.decoder.as_ref())
    }

    /// The rendered channels of feature distillation (`None`: off).
    pub fn feature_channels(&self) -> Option<u32> {
        self.features.as_ref().map(|f| f.channels)
    }

    /// The old per-step path (for measurements): download the render and upload it again as
    /// the loss input. Same results.
    pub fn set_host_roundtrip(&mut self, on: bool) -> Result<()> {
        if on && self.rendered.is_none() {
            self.rendered = Some(Buffer::with_len::<f32>(&self.ctx, "rendered rgb", 3 * self.max_pixels)?);
        }
        self.host_roundtrip = on;
        Ok(())
    }

    /// Per-dispatch GPU timestamps in the loss and the backward (`StepResult::passes`).
    pub fn set_profile(&mut self, on: bool) {
        self.profile = on;
        self.renderer.set_profile(on);
    }

    /// Fresh gradients and statistics for a new scene (after densification).
    pub fn reset_for(&mut self, scene: &GpuScene) -> Result<()> {
        self.grads = GpuGradients::new(&self.ctx, scene)?;
        // The count changes with the scene: the next step counts it again.
        self.renderer.set_next_capacity(None);
        Ok(())
    }

    /// One iteration: render `view`, loss (weight `lambda` on 1 − SSIM), backward, and an Adam
    /// step of every parameter group of `scene` with moments `exp_avg`, `exp_avg_sq` at step
    /// `iteration` (from 1).
    ///
    /// In one submission where it can ([`set_single_submission`](Self::set_single_submission),
    /// on by default): the frame recorded with an intersection capacity
    /// ([`Renderer::next_capacity`]: the largest count of the last 64 frames with headroom; a
    /// caller may set it ahead with [`Renderer::set_next_capacity`]) instead of a readback of
    /// the count, then the loss (and the depth priors' term), the step gate, the backward and
    /// Adam, and the loss values copied to mapped memory. When the frame overflowed the
    /// capacity or a loss value is not finite the gate skips the project backward's statistics and Adam on the GPU, so nothing
    /// changed: an overflowed step is run again in separate submissions (with a capacity from
    /// the count it found), a non-finite one is an error as before. The first step, and steps
    /// with features, identity, MCMC or the host round trip, use the separate
    /// submissions (1–2 for the frame, 1 each for the loss, the backward and Adam, plus the
    /// loss readbacks). Both give the same results (bit for bit with the deterministic
    /// backward: the intersection list past the real count holds sentinels that
    /// sort behind every real entry).
    #[allow(clippy::too_many_arguments)]
    pub fn run(
        &mut self,
        scene: &GpuScene,
        exp_avg: &GpuScene,
        exp_avg_sq: &GpuScene,
        view: &StepView<'_>,
        options: &RenderOptions,
        lambda: f32,
        lrs: &LearningRates,
        iteration: u32,
    ) -> Result<StepResult> {
        let (width, height) = (view.camera.width, view.camera.height);
        if width as usize * height as usize > self.max_pixels {
            return Err(Error::InvalidArgument(format!(
                "training step: a {width}×{height} view, the step was sized for {} pixels",
                self.max_pixels
            )));
        }
        let ctx = self.ctx.clone();
        let feature_target = match (&self.features, view.features) {
            (None, None) => None,
            (Some(fs), Some(t)) => {
                let shape = FeatureLossShape {
                    channels: fs.channels,
                    height,
                    width,
                    target_channels: t.channels,
                    target_height: t.height,
                    target_width: t.width,
                };
                Some((shape, t.target))
            }
            (None, Some(_)) => {
                return Err(Error::InvalidArgument(
                    "training step: the view has a feature target, but features are off (enable_features)".into(),
                ))
            }
            (Some(_), None) => {
                return Err(Error::InvalidArgument("training step: features are on, the view has no target".into()))
            }
        };
        match (&self.identity, view.objects) {
            (None, None) | (Some(_), Some(_)) => {}
            (None, Some(_)) => {
                return Err(Error::InvalidArgument(
                    "training step: the view has object ids, but identity training is off (enable_identity)".into(),
                ))
            }
            (Some(_), None) => {
                return Err(Error::InvalidArgument(
                    "training step: identity training is on, the view has no object ids".into(),
                ))
            }
        }
        let feature_input = match (&self.features, &self.identity) {
            (None, Some(is)) => {
                let (spec, buffer) = scene.attributes().find(|(a, _)| a.name == IDENTITY).ok_or_else(|| {
                    Error::InvalidArgument("training step: the scene has no identity attribute".into())
                })?;
                if spec.width != is.dim {
                    return Err(Error::InvalidArgument(format!(
                        "training step: the scene's identity codes are {} wide, the classifier reads {}",
                        spec.width, is.dim
                    )));
                }
                Some(FeatureInput { features: buffer, channels: is.dim, background: &[] })
            }
            (None, None) => None,
            (Some(fs), _) => {
                let input = FeatureInput::of_scene(scene)?;
                if input.channels != fs.channels {
                    return Err(Error::InvalidArgument(format!(
                        "training step: the scene's features are {} wide, the step renders {}",
                        input.channels, fs.channels
                    )));
                }
                Some(input)
            }
        };
        if let (Some(fs), Some((shape, _))) = (self.features.as_mut(), feature_target) {
            if !fs.scratch.iter().any(|s| s.shape() == shape) {
                let scratch = fs.loss.scratch(&ctx, shape, fs.decoder.as_ref())?;
                fs.scratch.push(scratch);
            }
        }
        if let Some(is) = self.identity.as_mut() {
            let pixels = width * height;
            if !is.scratch.iter().any(|s| s.shape().0 == pixels) {
                let scratch = is.loss.scratch(&ctx, &is.classifier, pixels)?;
                is.scratch.push(scratch);
            }
        }
        let surface_on = self.prepare_loss_scratch(scene, width, height)?;
        let single = self.single_submission_applies(feature_input.is_some());
        if let Some(capacity) = single.then(|| self.renderer.take_capacity()).flatten() {
            if let Some(r) =
                self.run_single(scene, exp_avg, exp_avg_sq, view, options, lambda, lrs, iteration, capacity)?
            {
                return Ok(r);
            }
            // Overflowed (nothing was applied): the separate submissions below render the
            // frame with its exact count and size the next capacity from it.
        }
        let host = self.rendered.as_ref().filter(|_| self.host_roundtrip);
        let out = match (host, &feature_input) {
            (Some(rendered), None) => {
                let out = self.renderer.render(scene, view.camera, options)?;
                rendered.upload(&out.rgb)?;
                out
            }
            (Some(rendered), Some(input)) => {
                let out = self.renderer.render_features(scene, view.camera, options, input)?;
                rendered.upload(&out.rgb)?;
                out
            }
            (None, None) => self.renderer.render_on_gpu(scene, view.camera, options)?,
            (None, Some(input)) => self.renderer.render_features_on_gpu(scene, view.camera, options, input)?,
        };
        let mut passes: Vec<(String, f64)> =
            out.stage_ms.iter().map(|(stage, ms)| (format!("forward: {stage}"), *ms)).collect();
        let depth_settings = match self.depth.as_mut() {
            Some(ds) => Some(ds.prepare(width as usize * height as usize, iteration)?),
            None => None,
        };
        {
            let mut rec = Recorder::new(&ctx)?;
            if self.profile {
                rec.set_profile(true);
            }
            rec.timestamp("start")?;
            let rendered = match self.rendered.as_ref().filter(|_| self.host_roundtrip) {
                Some(b) => b,
                None => self.renderer.color_buffer()?,
            };
            self.record_losses(&mut rec, rendered, view, lambda, surface_on)?;
            if let (Some(fs), Some((shape, target))) = (self.features.as_ref(), feature_target) {
                let scratch = fs
                    .scratch
                    .iter()
                    .find(|s| s.shape() == shape)
                    .ok_or_else(|| Error::InvalidArgument("feature loss scratch".into()))?;
                fs.loss.record(
                    &mut rec,
                    self.renderer.feature_buffer()?,
                    target,
                    fs.config,
                    fs.decoder.as_ref(),
                    scratch,
                    &fs.grad_render,
                    &fs.out,
                )?;
            }
            if let (Some(is), Some(objects)) = (self.identity.as_ref(), view.objects) {
                let pixels = width * height;
                let scratch = is
                    .scratch
                    .iter()
                    .find(|s| s.shape().0 == pixels)
                    .ok_or_else(|| Error::InvalidArgument("identity loss scratch".into()))?;
                is.loss.record(
                    &mut rec,
                    self.renderer.feature_buffer()?,
                    objects,
                    &is.classifier,
                    is.lambda,
                    scratch,
                    &is.grad_render,
                    &is.out,
                )?;
            }
            if let (Some(ds), Some(settings)) = (self.depth.as_ref(), depth_settings.as_ref()) {
                let (depth, alpha) = self.renderer.depth_alpha_buffers()?;
                let add_to = surface_depth_gradient(self.surface.as_ref(), self.surface_step, surface_on);
                ds.record(&mut rec, depth, alpha, width, height, settings, add_to)?;
            }
            rec.timestamp("end")?;
            let t = rec.submit_and_wait()?;
            if self.profile {
                dispatch_passes("loss", &t, &mut passes);
            } else {
                passes.push(("loss".into(), ms_between(&t, "start", "end")));
            }
        }
        let readings = LossReadings {
            loss: {
                let v = self.loss_out.download::<f32>(4)?;
                [v[0], v[1], v[2], v[3]]
            },
            surface: match (surface_on, self.surface.as_ref()) {
                (true, Some(st)) => {
                    let v = st.out.download::<f32>(3)?;
                    Some([v[0], v[1], v[2]])
                }
                _ => None,
            },
            hf: match &self.high_frequency {
                Some(hs) => {
                    let v = hs.out.download::<f32>(2)?;
                    Some([v[0], v[1]])
                }
                None => None,
            },
            weighted: match &self.weighted_l1 {
                Some(ws) => {
                    let v = ws.out.download::<f32>(2)?;
                    Some([v[0], v[1]])
                }
                None => None,
            },
        };
        let mut result = readings.result(iteration)?;
        let total = result.total;
        let (feature_loss, total) = match &self.features {
            Some(fs) => {
                let v = fs.out.download::<f32>(2)?;
                let (weighted, raw) =
                    finite_loss(&v).map_err(|e| Error::InvalidArgument(format!("iteration {iteration}: {e}")))?;
                (raw, total + weighted)
            }
            None => (0.0, total),
        };
        let (identity_loss, total) = match &self.identity {
            Some(is) => {
                let v = is.out.download::<f32>(2)?;
                let (weighted, raw) = finite_loss(&v).map_err(|_| {
                    Error::InvalidArgument(format!(
                        "iteration {iteration}: the identity loss is {} (the rendered identity or the classifier holds \
                         NaN or Inf)",
                        v[1]
                    ))
                })?;
                (raw, total + weighted)
            }
            None => (0.0, total),
        };
        let total = match self.depth.as_mut() {
            Some(ds) => total + ds.finish(iteration)?,
            None => total,
        };
        if !total.is_finite() {
            return Err(Error::InvalidArgument(format!("loss became {total} at iteration {iteration}")));
        }
        let pixel_grads = pixel_gradients(
            &self.pixel_grad,
            self.surface.as_ref(),
            self.depth.as_ref(),
            self.surface_step,
            surface_on,
        );
        let backward_ms = match (&self.features, &self.identity) {
            (None, Some(is)) => {
                let missing = || Error::InvalidArgument("training step: the scene has no identity attribute".into());
                let fg = FeatureGradients {
                    features: scene.attribute(IDENTITY).ok_or_else(missing)?,
                    pixels: &is.grad_render,
                    out: self.grads.attribute(IDENTITY).ok_or_else(missing)?,
                };
                self.renderer.backward_with_features(scene, &pixel_grads, &fg, &self.grads, &self.backward)?
            }
            (Some(fs), _) => {
                let missing = || Error::InvalidArgument("training step: the scene has no features attribute".into());
                let fg = FeatureGradients {
                    features: scene.attribute(FEATURES).ok_or_else(missing)?,
                    pixels: &fs.grad_render,
                    out: self.grads.attribute(FEATURES).ok_or_else(missing)?,
                };
                self.renderer.backward_with_features(scene, &pixel_grads, &fg, &self.grads, &self.backward)?
            }
            (None, None) => self.renderer.backward(scene, &pixel_grads, &self.grads, &self.backward)?,
        };
        if self.profile {
            passes.extend(self.renderer.last_backward_passes().iter().map(|(k, v)| (format!("backward: {k}"), *v)));
        } else {
            passes.push(("backward".into(), backward_ms));
        }
        let mut identity_3d_loss = None;
        if let Some((is, c)) = self.identity.as_ref().and_then(|is| Some(is).zip(is.consistency.as_ref())) {
            let t = std::time::Instant::now();
            if let Some(out) = c.apply(&ctx, scene, &self.grads, &is.classifier, iteration)? {
                identity_3d_loss = Some(out.loss);
                passes.push(("identity 3D (host clock)".into(), t.elapsed().as_secs_f64() * 1e3));
            }
        }
        let total = total + identity_3d_loss.unwrap_or(0.0);
        passes.push(("adam".into(), self.adam_step(scene, exp_avg, exp_avg_sq, lrs, iteration)?));
        result.total = total;
        result.feature_loss = feature_loss;
        result.identity_loss = identity_loss;
        result.identity_3d_loss = identity_3d_loss;
        result.rgb = out.rgb;
        result.passes = passes;
        Ok(result)
    }

    /// [`run`](Self::run) without the scene's Adam step: render, loss and backward, leaving the
    /// gradients of every scene attribute in [`grads`](Self::grads)`.params` (overwritten each
    /// step) and the scene as it was, for a caller that trains something upstream of the
    /// scene's parameters (the residual adapter, `crate::train::adapt`; an embedder's own
    /// network). A feature decoder or identity classifier, if enabled, still steps.
    #[allow(clippy::too_many_arguments)]
    pub fn run_gradients(
        &mut self,
        scene: &GpuScene,
        view: &StepView<'_>,
        options: &RenderOptions,
        lambda: f32,
        lrs: &LearningRates,
        iteration: u32,
    ) -> Result<StepResult> {
        if self.mcmc.is_some() {
            return Err(Error::InvalidArgument("training step: gradients only, but MCMC is on".into()));
        }
        self.gradients_only = true;
        let result = self.run(scene, scene, scene, view, options, lambda, lrs, iteration);
        self.gradients_only = false;
        result
    }

    /// Whether this step can be one submission (see [`run`](Self::run)).
    fn single_submission_applies(&self, renders_features: bool) -> bool {
        self.single_submission
            && !renders_features
            && !self.host_roundtrip
            && self.features.is_none()
            && self.identity.is_none()
            && self.mcmc.is_none()
    }

    /// One submission per step where it applies (default on); off: the separate submissions
    /// every step, the renderer's frames too (two submissions and the count readback; the
    /// same results; benchmarks compare the two).
    pub fn set_single_submission(&mut self, on: bool) {
        self.single_submission = on;
        self.renderer.set_single_submission(on);
    }

    /// The step as one submission with the frame recorded for `capacity` intersections.
    /// `Ok(None)`: the frame overflowed the capacity; the gate left everything as it was.
    #[allow(clippy::too_many_arguments)]
    fn run_single(
        &mut self,
        scene: &GpuScene,
        exp_avg: &GpuScene,
        exp_avg_sq: &GpuScene,
        view: &StepView<'_>,
        options: &RenderOptions,
        lambda: f32,
        lrs: &LearningRates,
        iteration: u32,
        capacity: u32,
    ) -> Result<Option<StepResult>> {
        let surface_on = self.surface_on(scene);
        let (width, height) = (view.camera.width, view.camera.height);
        let depth_settings = match self.depth.as_mut() {
            Some(ds) => Some(ds.prepare(width as usize * height as usize, iteration)?),
            None => None,
        };
        let plan = self.renderer.prepare_frame(scene, view.camera, options, capacity)?;
        let backward_plan = {
            let pixel_grads = pixel_gradients(
                &self.pixel_grad,
                self.surface.as_ref(),
                self.depth.as_ref(),
                self.surface_step,
                surface_on,
            );
            self.renderer.plan_backward(scene, &pixel_grads, None, &self.grads, &self.backward)?
        };
        self.check_adam(scene, exp_avg, exp_avg_sq)?;
        let t = {
            let mut rec = Recorder::new(&self.ctx)?;
            self.renderer.record_planned(&mut rec, scene, &plan, None)?;
            rec.set_profile(self.profile || self.ctx.profile().profile_dispatches);
            self.record_losses(&mut rec, self.renderer.color_buffer()?, view, lambda, surface_on)?;
            if let (Some(ds), Some(settings)) = (self.depth.as_ref(), depth_settings.as_ref()) {
                let (depth, alpha) = self.renderer.depth_alpha_buffers()?;
                let add_to = surface_depth_gradient(self.surface.as_ref(), self.surface_step, surface_on);
                ds.record(&mut rec, depth, alpha, width, height, settings, add_to)?;
            }
            rec.timestamp("loss")?;
            let mut values: Vec<(&Buffer, u32)> = vec![(&self.loss_out, 4)];
            if let (true, Some(st)) = (surface_on, self.surface.as_ref()) {
                values.push((&st.out, 3));
            }
            if let Some(hs) = self.high_frequency.as_ref() {
                values.push((&hs.out, 2));
            }
            if let Some(ws) = self.weighted_l1.as_ref() {
                values.push((&ws.out, 2));
            }
            if let Some(ds) = self.depth.as_ref() {
                values.push((ds.loss_buffer(), 2));
            }
            let count = self.renderer.intersection_count_buffer();
            self.gate.record(&mut rec, count, capacity, &values, &self.grads.step_gate)?;
            rec.timestamp("gate")?;
            let pixel_grads = pixel_gradients(
                &self.pixel_grad,
                self.surface.as_ref(),
                self.depth.as_ref(),
                self.surface_step,
                surface_on,
            );
            self.renderer.record_backward(&mut rec, &backward_plan, scene, &pixel_grads, None, &self.grads)?;
            self.record_adam(&mut rec, scene, exp_avg, exp_avg_sq, lrs, iteration)?;
            rec.timestamp("adam")?;
            rec.set_profile(false);
            // The small readbacks, in mapped memory once the fence has signalled: the gate,
            // then each loss output (the intersection count is mapped already).
            let mut offset = 0;
            rec.copy_region(&self.grads.step_gate, 0, &self.step_readback, offset, 4)?;
            offset += 4;
            for (b, n) in &values {
                rec.no_barrier_next();
                rec.copy_region(b, 0, &self.step_readback, offset, 4 * u64::from(*n))?;
                offset += 4 * u64::from(*n);
            }
            // Open the gate for whatever runs next (it was copied above).
            rec.fill(&self.grads.step_gate, 0, None)?;
            rec.timestamp("end")?;
            rec.submit_and_wait()?
        };
        let status = self.renderer.frame_status(&plan)?;
        let words: Vec<f32> = bytemuck::pod_collect_to_vec(&self.step_readback.mapped()?[..4 * 14]);
        let gate = words[0].to_bits();
        // The capacity of the next frames, the rerun's if this one overflowed.
        self.renderer.note_count(status.num_intersections);
        if status.overflowed || gate & GATE_OVERFLOW != 0 {
            return Ok(None);
        }
        let mut next = 1;
        let mut take = |n: usize| {
            let v = words[next..next + n].to_vec();
            next += n;
            v
        };
        let loss = take(4);
        let surface = (surface_on && self.surface.is_some()).then(|| take(3));
        let hf = self.high_frequency.is_some().then(|| take(2));
        let weighted = self.weighted_l1.is_some().then(|| take(2));
        let readings = LossReadings {
            loss: [loss[0], loss[1], loss[2], loss[3]],
            surface: surface.map(|v| [v[0], v[1], v[2]]),
            hf: hf.map(|v| [v[0], v[1]]),
            weighted: weighted.map(|v| [v[0], v[1]]),
        };
        let depth = self.depth.is_some().then(|| take(2));
        let mut result = readings.result(iteration)?;
        if let (Some(ds), Some(d)) = (self.depth.as_mut(), depth) {
            if !(d[0].is_finite() && d[1].is_finite()) {
                return Err(Error::InvalidArgument(format!(
                    "iteration {iteration}: the depth loss is {} (the rendered depth holds NaN or Inf)",
                    d[1]
                )));
            }
            ds.last_loss = d[1];
            result.total += d[0];
        }
        if !result.total.is_finite() || gate & GATE_NOT_FINITE != 0 {
            return Err(Error::InvalidArgument(format!("loss became {} at iteration {iteration}", result.total)));
        }
        let mut passes: Vec<(String, f64)> = Vec::new();
        for (i, stage) in STAGES.into_iter().enumerate() {
            let prev = match i {
                0 => "start",
                4 => "raster",
                _ => STAGES[i - 1],
            };
            passes.push((format!("forward: {stage}"), ms_between(&t, prev, stage)));
        }
        let mut section: Option<&str> = None;
        let mut loss_ms = 0.0;
        let mut backward_ms = 0.0;
        for (label, ns) in t.intervals() {
            let ms = ns / 1e6;
            match (section, label.as_str()) {
                (None, "blend") => section = Some("loss"),
                (Some("loss"), "loss") => {
                    loss_ms += ms;
                    section = Some("gate");
                }
                (Some("gate"), "gate") => section = Some("backward"),
                (Some("backward"), "project_backward") => {
                    backward_ms += ms;
                    if self.profile {
                        merge_pass(&mut passes, "backward: project_backward", ms);
                    }
                    section = Some("adam");
                }
                (Some("loss"), l) => {
                    loss_ms += ms;
                    if self.profile {
                        merge_pass(&mut passes, &format!("loss: {l}"), ms);
                    }
                }
                (Some("backward"), l) => {
                    backward_ms += ms;
                    if self.profile {
                        merge_pass(&mut passes, &format!("backward: {l}"), ms);
                    }
                }
                _ => {}
            }
        }
        if !self.profile {
            passes.push(("loss".into(), loss_ms));
            passes.push(("backward".into(), backward_ms));
        }
        passes.push(("step gate".into(), ms_between(&t, "loss", "gate")));
        passes.push(("adam".into(), ms_between(&t, "project_backward", "adam")));
        result.passes = passes;
        Ok(Some(result))
    }

    /// Whether `scene`'s steps add the surface losses (surfels with a nonzero weight).
    fn surface_on(&self, scene: &GpuScene) -> bool {
        let ss = self.surface_step;
        scene.kind() == SplatKind::Surfel2d && (ss.lambda_normal > 0.0 || ss.lambda_dist > 0.0)
    }

    /// Checks the surface weights and makes the loss, surface and high-frequency scratch fit
    /// a `width × height` view; returns whether the surface losses are on.
    fn prepare_loss_scratch(&mut self, scene: &GpuScene, width: u32, height: u32) -> Result<bool> {
        let ctx = self.ctx.clone();
        if self.loss_scratch.as_ref().is_none_or(|(w, h, _)| (*w, *h) != (width, height)) {
            self.loss_scratch = None;
            self.loss_scratch = Some((width, height, self.loss.scratch(&ctx, width, height)?));
        }
        let ss = self.surface_step;
        let surface_on = self.surface_on(scene);
        if scene.kind() == SplatKind::Surfel2d {
            for (what, v) in [("lambda_normal", ss.lambda_normal), ("lambda_dist", ss.lambda_dist)] {
                if !(v.is_finite() && v >= 0.0) {
                    return Err(Error::InvalidArgument(format!("training step: {what} {v} must be finite and ≥ 0")));
                }
            }
            if !(0.0..=1.0).contains(&ss.depth_ratio) {
                return Err(Error::InvalidArgument(format!(
                    "training step: depth ratio {} must be in [0, 1]",
                    ss.depth_ratio
                )));
            }
        }
        if surface_on {
            let st = match self.surface.as_mut() {
                Some(st) => st,
                None => return Err(Error::InvalidArgument("training step: built for 3DGS, given surfels".into())),
            };
            if st.scratch.as_ref().is_none_or(|(w, h, _)| (*w, *h) != (width, height)) {
                st.scratch = None;
                st.scratch = Some((width, height, st.loss.scratch(&ctx, width, height)?));
            }
        }
        if let Some(hs) = self.high_frequency.as_mut() {
            if hs.scratch.as_ref().is_none_or(|s| s.shape() != (width, height, hs.levels)) {
                hs.scratch = None;
                hs.scratch = Some(hs.loss.scratch(&ctx, width, height, hs.levels)?);
            }
        }
        Ok(surface_on)
    }

    /// Records the photometric loss of `rendered` against the view's target, the
    /// high-frequency loss and (surfels) the surface losses: the pixel gradients of
    /// [`pixel_gradients`] and the loss outputs.
    fn record_losses<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        rendered: &'a Buffer,
        view: &StepView<'a>,
        lambda: f32,
        surface_on: bool,
    ) -> Result<()> {
        let (width, height) = (view.camera.width, view.camera.height);
        let scratch = &self.loss_scratch.as_ref().ok_or_else(|| Error::InvalidArgument("loss scratch".into()))?.2;
        self.loss.record(
            rec,
            rendered,
            view.target,
            width,
            height,
            lambda,
            &self.pixel_grad,
            &self.loss_out,
            scratch,
            view.mask,
        )?;
        if let Some(hs) = self.high_frequency.as_ref() {
            // Adds its gradient to the photometric loss's, which the pass above wrote.
            let hf_scratch = hs.scratch.as_ref().ok_or_else(|| Error::InvalidArgument("hf scratch".into()))?;
            hs.loss.record(rec, rendered, view.target, view.mask, hs.lambda, hf_scratch, &self.pixel_grad, &hs.out)?;
        }
        if let Some(ws) = self.weighted_l1.as_ref() {
            // Adds its gradient to the photometric loss's too.
            let pixels = width * height;
            let (target, lambda) = (view.target, ws.lambda);
            ws.pass.record(
                rec,
                rendered,
                target,
                &ws.weights,
                pixels,
                lambda,
                &ws.partials,
                &self.pixel_grad,
                &ws.out,
            )?;
        }
        let ss = self.surface_step;
        if let (true, Some(st)) = (surface_on, self.surface.as_ref()) {
            // Renderer maps -> surface losses -> pixel gradients, all in this submission.
            let fb = self.renderer.surfel_frame_buffers()?;
            let pixels = width * height;
            let frame_maps = SurfelFrameMaps {
                normal_distortion: fb.normal_distortion,
                depth: fb.depth,
                median_depth: fb.median_depth,
            };
            st.maps.record_split(
                rec,
                &frame_maps,
                pixels,
                ss.depth_ratio,
                &st.normal,
                &st.distortion,
                &st.surf_depth,
            )?;
            let surface_scratch =
                &st.scratch.as_ref().ok_or_else(|| Error::InvalidArgument("surface scratch".into()))?.2;
            let weights = SurfaceWeights { normal: ss.lambda_normal, distortion: ss.lambda_dist, depth_gradient: true };
            let maps = SurfaceMaps {
                depth: &st.surf_depth,
                normal: &st.normal,
                alpha: fb.alpha,
                distortion: Some(&st.distortion),
            };
            let grads =
                SurfaceGrads { depth: &st.grad_depth, normal: &st.grad_normal, distortion: Some(&st.grad_distortion) };
            st.loss.record(
                rec,
                &maps,
                width,
                height,
                &SurfaceIntrinsics::from_camera(view.camera),
                &weights,
                &grads,
                &st.out,
                surface_scratch,
            )?;
            if ss.lambda_normal > 0.0 && ss.depth_ratio > 0.0 && ss.depth_ratio < 1.0 {
                // d L / d surface depth -> (1 - r) to the expected depth, r to the median.
                st.maps.record_split_depth_gradient(
                    rec,
                    &st.grad_depth,
                    &st.grad_median,
                    pixels,
                    ss.depth_ratio,
                    &st.normal,
                )?;
            }
        }
        Ok(())
    }

    fn check_adam(&self, scene: &GpuScene, exp_avg: &GpuScene, exp_avg_sq: &GpuScene) -> Result<()> {
        if exp_avg.schema() != scene.schema() || exp_avg_sq.schema() != scene.schema() {
            return Err(Error::InvalidArgument(
                "training step: Adam moments do not match the scene's attributes".into(),
            ));
        }
        Ok(())
    }

    /// Adam over every trained attribute of the scene's schema, each with its group's rate
    /// from `lrs` (or the rate the attribute declares); returns the GPU milliseconds.
    fn adam_step(
        &self,
        scene: &GpuScene,
        exp_avg: &GpuScene,
        exp_avg_sq: &GpuScene,
        lrs: &LearningRates,
        iteration: u32,
    ) -> Result<f64> {
        self.check_adam(scene, exp_avg, exp_avg_sq)?;
        let mut rec = Recorder::new(&self.ctx)?;
        rec.timestamp("start")?;
        self.record_adam(&mut rec, scene, exp_avg, exp_avg_sq, lrs, iteration)?;
        rec.timestamp("end")?;
        let t = rec.submit_and_wait()?;
        Ok(ms_between(&t, "start", "end"))
    }

    /// Records Adam over every trained attribute (and the decoder's, the classifier's; MCMC's
    /// regularisers before and noise after), gated by `grads.step_gate`.
    fn record_adam<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        scene: &'a GpuScene,
        exp_avg: &'a GpuScene,
        exp_avg_sq: &'a GpuScene,
        lrs: &LearningRates,
        iteration: u32,
    ) -> Result<()> {
        let n = scene.len();
        // MCMC: the regularisers' gradients first. The first Adam dispatch keeps its barrier
        // (after the backward or the regularisers; a timestamp's barrier is not relied on: a
        // queue without timestamps records none); the later ones touch disjoint buffers.
        if let Some(ms) = &self.mcmc {
            let (opacity_reg, scale_reg) = (ms.opts.opacity_reg, ms.opts.scale_reg / ms.extent);
            ms.passes.record_regularize(rec, scene, &self.grads.params, opacity_reg, scale_reg)?;
        }
        let mut first = true;
        let gate = &self.grads.step_gate;
        let moments = exp_avg.attributes().zip(exp_avg_sq.attributes());
        // Gradients only (run_gradients): the scene's attributes are left alone.
        let trained = scene.attributes().zip(self.grads.params.attributes()).zip(moments);
        for (((spec, p), (_, g)), ((_, m), (_, v))) in trained.filter(|_| !self.gradients_only) {
            let step = match &spec.optimizer {
                Optimizer::Frozen => continue,
                Optimizer::Adam { group, lr } => AdamStep::new(lrs.get(group, *lr), iteration),
                Optimizer::AdamHead { head, head_group, head_lr, group, lr } => AdamStep {
                    head: Some((spec.width, *head, lrs.get(head_group, *head_lr))),
                    ..AdamStep::new(lrs.get(group, *lr), iteration)
                },
            };
            if !std::mem::take(&mut first) {
                rec.no_barrier_next();
            }
            self.adam.record_gated(rec, p, g, m, v, spec.width * n, step, gate)?;
        }
        if let Some(d) = self.feature_decoder() {
            if !std::mem::take(&mut first) {
                rec.no_barrier_next();
            }
            d.record_adam(rec, &self.adam, AdamStep::new(lrs.get(DECODER_GROUP, DECODER_LR), iteration))?;
        }
        if let Some(c) = self.identity_classifier() {
            if !std::mem::take(&mut first) {
                rec.no_barrier_next();
            }
            c.record_adam(rec, &self.adam, AdamStep::new(lrs.get(CLASSIFIER_GROUP, CLASSIFIER_LR), iteration))?;
        }
        // MCMC: the position noise on the stepped parameters (gsplat: after optimizer.step()),
        // scaled by this step's position learning rate; in units of the extent (Σ / extent²,
        // the learning rate's own extent factor cancelling gsplat's scene scale), then back.
        if let Some(ms) = &self.mcmc {
            let scaler = lrs.get(groups::POSITION, 0.0) * ms.opts.noise_lr / (ms.extent * ms.extent);
            let seed = crate::train::mcmc::hash_u32(ms.seed ^ crate::train::mcmc::hash_u32(iteration));
            ms.passes.record_noise(rec, scene, scaler, seed)?;
        }
        Ok(())
    }

    /// The device memory of the renderer, the gradients and statistics, and the step's
    /// per-pixel buffers (the scene, its moments and the targets belong to the caller).
    pub fn memory_report(&self) -> MemoryReport {
        let mut r = self.renderer.memory_report();
        r.extend(self.grads.memory_report());
        let px = self.max_pixels as u64;
        for b in self.rendered.iter().chain([&self.pixel_grad]) {
            r.add(MemoryScale::Pixel, format!("loss: {}", b.name()), b.size(), px);
        }
        if let Some((w, h, s)) = &self.loss_scratch {
            r.add(MemoryScale::Pixel, "loss: SSIM maps", s.bytes(), u64::from(*w) * u64::from(*h));
        }
        r.add(MemoryScale::Fixed, "loss: output", self.loss_out.size(), 0);
        if let Some(st) = &self.surface {
            for b in st.per_pixel() {
                r.add(MemoryScale::Pixel, b.name().to_string(), b.size(), px);
            }
            if let Some((w, h, s)) = &st.scratch {
                r.add(MemoryScale::Pixel, "surface: scratch", s.bytes(), u64::from(*w) * u64::from(*h));
            }
            r.add(MemoryScale::Fixed, "surface: output", st.out.size(), 0);
        }
        if let Some(fs) = &self.features {
            r.add(MemoryScale::Pixel, fs.grad_render.name().to_string(), fs.grad_render.size(), px);
            for s in &fs.scratch {
                let shape = s.shape();
                r.add(
                    MemoryScale::Pixel,
                    "features: loss scratch",
                    s.bytes(),
                    u64::from(shape.width) * u64::from(shape.height),
                );
            }
            r.add(MemoryScale::Fixed, "features: loss output", fs.out.size(), 0);
            if let Some(d) = &fs.decoder {
                let bytes = d.params.size() + d.grads.size() + d.exp_avg.size() + d.exp_avg_sq.size();
                r.add(MemoryScale::Fixed, "features: decoder, gradient, moments", bytes, 0);
            }
        }
        if let Some(is) = &self.identity {
            r.add(MemoryScale::Pixel, is.grad_render.name().to_string(), is.grad_render.size(), px);
            for s in &is.scratch {
                r.add(MemoryScale::Pixel, "identity: loss scratch", s.bytes(), u64::from(s.shape().0));
            }
            let c = &is.classifier;
            let bytes = c.params.size() + c.grads.size() + c.exp_avg.size() + c.exp_avg_sq.size();
            r.add(MemoryScale::Fixed, "identity: classifier, gradient, moments, loss output", bytes + is.out.size(), 0);
        }
        r
    }
}
