//! The residual Gaussian adapter (UFV-Splatter's adapter module; issue 13, item 3): base
//! Gaussians (e.g. a feed-forward model's prediction) stay fixed, and a small per-Gaussian MLP
//! ([`crate::kernels::Adapter`]) maps each Gaussian's inputs to residuals of its position,
//! log-scale, rotation, opacity logit and SH DC colour, trained with the photometric loss on
//! the given views. A trained adapter ([`AdapterModel`], `adapter.npz`) applies to other base
//! scenes without training.
//!
//! Inputs per Gaussian ([`adapter_inputs`]), all relative to the base scene itself so one
//! adapter fits many predictions: the position about the scene's centre over its radius
//! ([`SceneFrame`]), its positional encoding (sin, cos of 2^f π p, f < `frequencies`), the
//! log-scales about the scene's median log-scale, the normalised quaternion (w ≥ 0), the
//! opacity, the SH DC colour, and any `features` attribute of the base (lifted features,
//! `vksplat lift-features`).
//!
//! A step: the adapter's forward writes the scene's parameters, the training step renders and
//! back-propagates with the scene left alone ([`TrainStep::run_gradients`]), then the
//! adapter's backward turns the scene's gradients into the network's, Adam steps it and the
//! next forward follows in the same submission.

use std::path::Path;
use std::sync::Arc;

use super::step::{StepView, TrainStep};
use super::trainer::TrainObserver;
use super::ExponentialLr;
use crate::attributes::{LearningRates, FEATURES};
use crate::camera::Camera;
use crate::dataset::{load_image, load_mask, Dataset};
use crate::error::{Error, Result};
use crate::io::{load_npz, save_npz_f32};
use crate::kernels::{mask_values, Adam, AdamStep, Adapter, GpuMlp, LossMask, MlpParams, ResidualScales, ADAPTER_OUT};
use crate::render::{GpuScene, RenderOptions};
use crate::scene::{GaussianScene, SplatKind};
use crate::vk::{Buffer, Context, Recorder};

/// Inputs besides the features: position 3, log-scale 3, rotation 4, opacity 1, colour 3.
const OWN_INPUTS: u32 = 14;
/// The `adapter.npz` layout version.
const NPZ_VERSION: f32 = 1.0;

/// A trained adapter: the network and what its inputs and outputs mean.
#[derive(Clone, Debug, PartialEq)]
pub struct AdapterModel {
    pub params: MlpParams,
    /// Positional-encoding frequencies of the inputs.
    pub frequencies: u32,
    /// Feature channels the inputs end with (the base's `features` attribute; 0: none).
    pub feature_channels: u32,
    /// Residual scales, the position's as a fraction of the scene's radius ([`SceneFrame`]).
    pub scales: ResidualScales,
}

impl AdapterModel {
    /// Input width: 14 + 6 `frequencies` + `feature_channels`.
    pub fn input_width(frequencies: u32, feature_channels: u32) -> u32 {
        OWN_INPUTS + 6 * frequencies + feature_channels
    }

    /// A fresh network (last layer zero: the adapter starts as no change).
    pub fn new(config: &AdaptConfig, feature_channels: u32) -> Result<Self> {
        let mut dims = vec![Self::input_width(config.frequencies, feature_channels)];
        dims.extend(&config.hidden);
        dims.push(ADAPTER_OUT);
        let params = MlpParams::zero_output(&dims, config.seed)
            .map_err(|e| Error::InvalidArgument(format!("adapter: {e} (fewer frequencies or feature channels?)")))?;
        Ok(Self { params, frequencies: config.frequencies, feature_channels, scales: config.scales })
    }

    /// Writes `adapter.npz` (float32 arrays `dims`, `params`, `frequencies`,
    /// `feature_channels`, `scales`, `version`), atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        let dims: Vec<f32> = self.params.dims.iter().map(|&d| d as f32).collect();
        let scales = self.scales.as_array();
        save_npz_f32(
            path,
            &[
                ("dims", &[dims.len()], &dims),
                ("params", &[self.params.flat.len()], &self.params.flat),
                ("frequencies", &[1], &[self.frequencies as f32]),
                ("feature_channels", &[1], &[self.feature_channels as f32]),
                ("scales", &[5], &scales),
                ("version", &[1], &[NPZ_VERSION]),
            ],
        )
    }

    /// Reads an `adapter.npz` written by [`save`](Self::save), checking every array.
    pub fn load(path: &Path) -> Result<Self> {
        let npz = load_npz(path)?;
        let bad = |why: String| Error::InvalidArgument(format!("{}: {why}", path.display()));
        let array = |name: &str| -> Result<Vec<f64>> {
            Ok(npz.get(name).ok_or_else(|| bad(format!("no array {name:?} (not an adapter.npz?)")))?.to_f64())
        };
        let whole = |name: &str, v: f64| -> Result<u32> {
            if v.fract() != 0.0 || !(0.0..=1e6).contains(&v) {
                return Err(bad(format!("{name} holds {v}, not a count")));
            }
            Ok(v as u32)
        };
        let one = |name: &str| -> Result<u32> {
            match array(name)?.as_slice() {
                [v] => whole(name, *v),
                other => Err(bad(format!("{name} holds {} values, 1 expected", other.len()))),
            }
        };
        if one("version")? != NPZ_VERSION as u32 {
            return Err(bad(format!("adapter layout version {}, this build reads {NPZ_VERSION}", one("version")?)));
        }
        let dims = array("dims")?.iter().map(|&v| whole("dims", v)).collect::<Result<Vec<_>>>()?;
        let params = MlpParams { dims, flat: array("params")?.iter().map(|&v| v as f32).collect() };
        params.check().map_err(|e| bad(e.to_string()))?;
        let frequencies = one("frequencies")?;
        let feature_channels = one("feature_channels")?;
        let s = array("scales")?;
        let [position, log_scale, rotation, opacity, colour] = s.as_slice() else {
            return Err(bad(format!("scales holds {} values, 5 expected", s.len())));
        };
        let scales = ResidualScales {
            position: *position as f32,
            log_scale: *log_scale as f32,
            rotation: *rotation as f32,
            opacity: *opacity as f32,
            colour: *colour as f32,
        };
        if scales.as_array().iter().any(|v| !v.is_finite()) {
            return Err(bad(format!("scales {scales:?}")));
        }
        if params.dims[0] != Self::input_width(frequencies, feature_channels)
            || params.dims.last() != Some(&ADAPTER_OUT)
        {
            return Err(bad(format!(
                "network widths {:?} do not fit {frequencies} frequencies and {feature_channels} feature channels \
                 ({} inputs, {ADAPTER_OUT} outputs)",
                params.dims,
                Self::input_width(frequencies, feature_channels)
            )));
        }
        Ok(Self { params, frequencies, feature_channels, scales })
    }
}

/// `vksplat adapt`'s settings.
#[derive(Clone, Debug)]
pub struct AdaptConfig {
    pub iterations: u32,
    /// Hidden layer widths (1 to 3 layers of at most 64).
    pub hidden: Vec<u32>,
    /// Adam's learning rate, decaying exponentially to a tenth by the last iteration.
    pub lr: f32,
    /// Weight of 1 − SSIM in the photometric loss.
    pub lambda_dssim: f32,
    /// Weight of the high-frequency loss (`TrainStep::enable_high_frequency`; 0: off) and its
    /// Haar levels.
    pub lambda_hf: f32,
    pub hf_levels: u32,
    pub frequencies: u32,
    /// Residual scales (the position's a fraction of the scene's radius).
    pub scales: ResidualScales,
    pub seed: u64,
    pub white_background: bool,
    /// The deterministic backward (run-to-run identical results).
    pub deterministic: bool,
}

impl Default for AdaptConfig {
    fn default() -> Self {
        Self {
            iterations: 1000,
            hidden: vec![64, 64],
            lr: 1e-3,
            lambda_dssim: 0.2,
            lambda_hf: 0.0,
            hf_levels: 3,
            frequencies: 4,
            scales: ResidualScales { position: 0.01, log_scale: 0.1, rotation: 0.1, opacity: 0.5, colour: 0.3 },
            seed: 0,
            white_background: false,
            deterministic: false,
        }
    }
}

/// The base scene's centre (per-axis median of the means) and radius (the 90th percentile of
/// the means' distances from it): the frame the adapter's position inputs and residuals are
/// measured in.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SceneFrame {
    pub centre: [f64; 3],
    pub radius: f64,
}

impl SceneFrame {
    pub fn of(scene: &GaussianScene) -> Self {
        let median = |mut v: Vec<f64>| -> f64 {
            if v.is_empty() {
                return 0.0;
            }
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        let centre = [0, 1, 2].map(|a| median(scene.means.iter().map(|m| f64::from(m[a])).collect()));
        let mut d: Vec<f64> = scene
            .means
            .iter()
            .map(|m| (0..3).map(|a| (f64::from(m[a]) - centre[a]).powi(2)).sum::<f64>().sqrt())
            .collect();
        d.sort_by(f64::total_cmp);
        let radius = d.get(d.len() * 9 / 10).copied().unwrap_or(1.0);
        Self { centre, radius: if radius > 1e-12 { radius } else { 1.0 } }
    }
}

/// The adapter's per-Gaussian inputs (`[n × input_width]`, row-major) and base rows
/// (`[n × 14]`: means, log-scales, quat, opacity logit, SH DC) of `base`. A base with a
/// non-finite parameter is refused (it would turn the network's gradient into NaN).
pub fn adapter_inputs(base: &GaussianScene, frequencies: u32, feature_channels: u32) -> Result<(Vec<f32>, Vec<f32>)> {
    base.validate()?;
    let n = base.len();
    let features = if feature_channels > 0 {
        let (spec, data) =
            base.extra.iter().find(|a| a.spec.name == FEATURES).map(|a| (&a.spec, &a.values)).ok_or_else(|| {
                Error::InvalidArgument(format!(
                    "the adapter reads {feature_channels} feature channels, the base scene has no features \
                     (feat_0 ...; vksplat lift-features adds them)"
                ))
            })?;
        if spec.width != feature_channels {
            return Err(Error::InvalidArgument(format!(
                "the adapter reads {feature_channels} feature channels, the base scene's features are {} wide",
                spec.width
            )));
        }
        Some(data.as_slice())
    } else {
        None
    };
    let frame = SceneFrame::of(base);
    let median_log_scale = {
        let mut v: Vec<f64> = base.log_scales.iter().flatten().map(|&s| f64::from(s)).collect();
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied().unwrap_or(0.0)
    };
    let k3 = 3 * crate::scene::sh_coeffs(base.sh_degree);
    let width = AdapterModel::input_width(frequencies, feature_channels) as usize;
    let mut inputs = Vec::with_capacity(n * width);
    let mut rows = Vec::with_capacity(n * 14);
    for i in 0..n {
        let dc = &base.sh[i * k3..i * k3 + 3];
        let row: Vec<f32> = base.means[i]
            .iter()
            .chain(&base.log_scales[i])
            .chain(&base.quats[i])
            .chain(std::iter::once(&base.opacity_logits[i]))
            .chain(dc)
            .copied()
            .collect();
        if let Some(k) = row.iter().position(|v| !v.is_finite()) {
            return Err(Error::InvalidArgument(format!(
                "base Gaussian {i} has a non-finite parameter ({} at {k} of means, log-scales, quat, opacity, SH DC); \
                 the adapter needs finite bases",
                row[k]
            )));
        }
        rows.extend(&row);
        let p = [0, 1, 2].map(|a| (f64::from(base.means[i][a]) - frame.centre[a]) / frame.radius);
        inputs.extend(p.iter().map(|&v| v as f32));
        for f in 0..frequencies {
            let w = std::f64::consts::PI * f64::from(1u32 << f.min(30));
            inputs.extend(p.iter().map(|&v| (w * v).sin() as f32));
            inputs.extend(p.iter().map(|&v| (w * v).cos() as f32));
        }
        inputs.extend(base.log_scales[i].iter().map(|&s| (f64::from(s) - median_log_scale) as f32));
        let q = base.quats[i];
        let norm = q.iter().map(|&v| f64::from(v).powi(2)).sum::<f64>().sqrt().max(1e-12);
        let sign = if q[0] < 0.0 { -1.0 } else { 1.0 };
        inputs.extend(q.iter().map(|&v| (sign * f64::from(v) / norm) as f32));
        inputs.push((1.0 / (1.0 + (-f64::from(base.opacity_logits[i])).exp())) as f32);
        inputs.extend(dc);
        if let Some(data) = features {
            let c = feature_channels as usize;
            let f = &data[i * c..(i + 1) * c];
            if let Some(k) = f.iter().position(|v| !v.is_finite()) {
                return Err(Error::InvalidArgument(format!("base Gaussian {i}'s feature {k} is {}", f[k])));
            }
            inputs.extend(f);
        }
    }
    Ok((inputs, rows))
}

/// The GPU side of an adapter over one base scene.
struct AdapterState {
    passes: Adapter,
    mlp: GpuMlp,
    inputs: Buffer,
    base_rows: Buffer,
    scene: GpuScene,
    scales: ResidualScales,
}

impl AdapterState {
    fn new(ctx: &Arc<Context>, base: &GaussianScene, kind: SplatKind, model: &AdapterModel) -> Result<Self> {
        if base.is_empty() {
            return Err(Error::InvalidArgument("the base scene has no Gaussians".into()));
        }
        let (inputs, rows) = adapter_inputs(base, model.frequencies, model.feature_channels)?;
        let frame = SceneFrame::of(base);
        let scales =
            ResidualScales { position: (f64::from(model.scales.position) * frame.radius) as f32, ..model.scales };
        Ok(Self {
            passes: Adapter::new(ctx, &model.params.dims)?,
            mlp: GpuMlp::upload(ctx, &model.params)?,
            inputs: Buffer::from_slice(ctx, "adapter inputs", &inputs)?,
            base_rows: Buffer::from_slice(ctx, "adapter base", &rows)?,
            scene: GpuScene::upload_as(ctx, base, kind)?,
            scales,
        })
    }

    fn record_forward<'a>(&'a self, rec: &mut Recorder<'a>) -> Result<()> {
        self.passes.record_forward(rec, &self.mlp, &self.inputs, &self.base_rows, &self.scene, &self.scales)
    }
}

/// `base` with a trained adapter applied (no views needed).
pub fn apply_adapter(
    ctx: &Arc<Context>,
    base: &GaussianScene,
    kind: SplatKind,
    model: &AdapterModel,
) -> Result<GaussianScene> {
    let state = AdapterState::new(ctx, base, kind, model)?;
    let mut rec = Recorder::new(ctx)?;
    state.record_forward(&mut rec)?;
    rec.submit_and_wait()?;
    state.scene.download()
}

/// What [`adapt`] returns.
#[derive(Clone, Debug)]
pub struct AdaptResult {
    pub scene: GaussianScene,
    pub model: AdapterModel,
    /// The training loss of every iteration.
    pub losses: Vec<f32>,
    pub seconds: f64,
}

/// One training view of [`adapt`]: a camera, its image (`width × height × 3`, 0..1) and an
/// optional loss mask (true: scored).
#[derive(Clone, Debug)]
pub struct AdaptView {
    pub camera: Camera,
    pub rgb: Vec<f32>,
    pub mask: Option<Vec<bool>>,
}

/// `dataset`'s training views as [`AdaptView`]s (images over `background`; its masks).
pub fn adapt_views(dataset: &Dataset, background: [f32; 3]) -> Result<Vec<AdaptView>> {
    dataset
        .train_views()
        .map(|view| {
            let image = load_image(view, background)?;
            let mask = load_mask(view, &image, dataset.alpha_mask)?;
            Ok(AdaptView { camera: view.camera, rgb: image.rgb, mask })
        })
        .collect()
}

/// Trains an adapter over `base` on `views` (from `start`'s weights, or a fresh network) and
/// returns the refined scene and the adapter.
pub fn adapt(
    ctx: &Arc<Context>,
    base: &GaussianScene,
    kind: SplatKind,
    views: &[AdaptView],
    config: &AdaptConfig,
    start: Option<AdapterModel>,
    observer: &mut dyn TrainObserver,
) -> Result<AdaptResult> {
    let started = std::time::Instant::now();
    if config.iterations == 0 {
        return Err(Error::InvalidArgument("adapt: --iters must be at least 1".into()));
    }
    if !(config.lr.is_finite() && config.lr > 0.0) {
        return Err(Error::InvalidArgument(format!("adapt: learning rate {}", config.lr)));
    }
    if !(config.lambda_dssim.is_finite() && (0.0..=1.0).contains(&config.lambda_dssim)) {
        return Err(Error::InvalidArgument(format!("adapt: lambda-dssim {} (0..=1)", config.lambda_dssim)));
    }
    if !(config.lambda_hf.is_finite() && config.lambda_hf >= 0.0) {
        return Err(Error::InvalidArgument(format!("adapt: lambda-hf {}", config.lambda_hf)));
    }
    let feature_channels = base.extra.iter().find(|a| a.spec.name == FEATURES).map(|a| a.spec.width).unwrap_or(0);
    let model = match start {
        Some(m) => m,
        None => AdapterModel::new(config, feature_channels)?,
    };
    let background = if config.white_background { [1.0; 3] } else { [0.0; 3] };
    if views.is_empty() {
        return Err(Error::InvalidArgument("adapt: no training views".into()));
    }
    let mut targets = Vec::with_capacity(views.len());
    for (k, view) in views.iter().enumerate() {
        let pixels = view.camera.width as usize * view.camera.height as usize;
        if view.rgb.len() != 3 * pixels || view.mask.as_ref().is_some_and(|m| m.len() != pixels) {
            return Err(Error::InvalidArgument(format!(
                "adapt: view {k} is {}×{} but has {} colour values{}",
                view.camera.width,
                view.camera.height,
                view.rgb.len(),
                view.mask.as_ref().map(|m| format!(" and a mask of {}", m.len())).unwrap_or_default()
            )));
        }
        let mask = match &view.mask {
            Some(m) => {
                let (values, kept) = mask_values(m);
                Some((Buffer::from_slice(ctx, "loss mask", &values)?, kept))
            }
            None => None,
        };
        targets.push((view.camera, Buffer::from_slice(ctx, "target", &view.rgb)?, mask));
    }
    let max_pixels = views.iter().map(|v| v.camera.width as usize * v.camera.height as usize).max().unwrap_or(1);
    let state = AdapterState::new(ctx, base, kind, &model)?;
    let mut step = TrainStep::new(ctx, &state.scene, max_pixels, config.deterministic)?;
    if config.lambda_hf > 0.0 {
        step.enable_high_frequency(config.lambda_hf, config.hf_levels)?;
    }
    let scratch = state.passes.scratch(ctx, &state.mlp, state.scene.len())?;
    let adam = Adam::new(ctx)?;
    let lrs = LearningRates::new();
    let schedule = ExponentialLr::new(f64::from(config.lr), f64::from(config.lr) / 10.0, config.iterations);
    let options = RenderOptions { background, ..RenderOptions::default() };
    {
        let mut rec = Recorder::new(ctx)?;
        state.record_forward(&mut rec)?;
        rec.submit_and_wait()?;
    }
    let mut losses = Vec::with_capacity(config.iterations as usize);
    let mut order = crate::rng::ShuffledEpochs::new(targets.len(), config.seed ^ 0x5eed);
    for iteration in 1..=config.iterations {
        let k = order.next_index();
        let (camera, target, mask) = &targets[k];
        let view = StepView {
            camera,
            target,
            mask: mask.as_ref().map(|(buffer, kept)| LossMask { buffer, kept_pixels: *kept }),
            features: None,
            objects: None,
        };
        let result = step.run_gradients(&state.scene, &view, &options, config.lambda_dssim, &lrs, iteration)?;
        losses.push(result.total);
        let mut rec = Recorder::new(ctx)?;
        state.passes.record_backward(
            &mut rec,
            &state.mlp,
            &state.inputs,
            &step.grads.params,
            &state.scales,
            &scratch,
        )?;
        state.mlp.record_adam(&mut rec, &adam, AdamStep::new(schedule.at(iteration - 1) as f32, iteration))?;
        state.record_forward(&mut rec)?;
        rec.submit_and_wait()?;
        if iteration % 100 == 0 || iteration == config.iterations {
            observer.message(&format!("adapt {iteration}/{}: loss {:.5}", config.iterations, result.total));
        }
    }
    let trained = state.mlp.download()?;
    if let Some(i) = trained.flat.iter().position(|v| !v.is_finite()) {
        return Err(Error::InvalidArgument(format!("adapt: the network's parameter {i} became {}", trained.flat[i])));
    }
    Ok(AdaptResult {
        scene: state.scene.download()?,
        model: AdapterModel { params: trained, ..model },
        losses,
        seconds: started.elapsed().as_secs_f64(),
    })
}
