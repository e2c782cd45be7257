//! The avatar's structure-aware decoder (issue 12 items 4 and 5): feature planes (a triplane,
//! or a time-aware hexplane) sampled at each canonical Gaussian's position (and the frame's
//! time), with its dominant joint's skinning rotation, decoded by a small MLP into offsets of
//! its canonical position, log-scale and rotation and a colour residual, applied before the
//! skinning. Trained with the avatar: the skinning's backward gives the effective canonical
//! means' and rotations' gradients, the posed scene's give the log-scales' and the colour's;
//! glsl/avatar/avatar_residual_backward.comp scales them into the MLP's output gradient, the
//! MLP's backward gives the plane features' gradient, the planes' backward and regularisers the
//! planes', and Adam steps the planes and the MLP.
//!
//! Passes per frame: avatar_decoder_inputs (pose inputs), plane_locate + plane_sample (plane
//! inputs), mlp_forward, avatar_residual; backward: avatar_residual_backward, mlp_backward,
//! the planes' backward and regularisers, two Adam steps.

use std::path::Path;
use std::sync::Arc;

use crate::error::{Error, Result};
use crate::io::{load_npz, save_npz_f32, Npz};
use crate::kernels::{
    groups_1d, Adam, AdamStep, FeaturePlanes, FeatureRows, GpuMlp, GpuPlanes, Mlp, MlpParams, MlpScratch, PlaneCombine,
    PlaneLayout, PlaneRegularizer, PlaneScratch,
};
use crate::render::{BackwardMode, GpuScene};
use crate::shaders::{self, spec};
use crate::vk::{Buffer, Context, Pass, Recorder};

/// Outputs of the decoder per Gaussian: position 3, log-scale 3, rotation 4, colour 3.
pub const DECODER_OUT: u32 = 13;
/// The pose part of its input: the dominant joint's rotation (w, x, y, z).
pub const POSE_INPUTS: u32 = 4;
/// `decoder.npz` beside an avatar's canonical PLY.
pub const DECODER_NPZ: &str = "decoder.npz";

/// Which planes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PlaneKind {
    /// xy, xz, yz, summed per level.
    Triplane,
    /// Also xt, yt, zt, multiplied per level (K-Planes); `time_resolution` texels along time.
    Hexplane { time_resolution: u32 },
}

/// What one unit of the MLP's outputs moves.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DecoderScales {
    /// Times the figure's height.
    pub position: f32,
    pub log_scale: f32,
    /// Quaternion components (before normalisation).
    pub rotation: f32,
    /// SH DC units.
    pub colour: f32,
}

/// The decoder's shape and training.
#[derive(Clone, Debug, PartialEq)]
pub struct DecoderConfig {
    pub planes: PlaneKind,
    pub channels: u32,
    /// Spatial resolution per level.
    pub resolutions: Vec<u32>,
    /// Hidden layer widths of the MLP (1 to 3 layers).
    pub hidden: Vec<u32>,
    pub plane_lr: f32,
    pub mlp_lr: f32,
    pub regularizer: PlaneRegularizer,
    pub scales: DecoderScales,
}

impl Default for DecoderConfig {
    /// A triplane of 16 channels at 32 and 64 texels, an MLP of two hidden layers of 32, plane
    /// rate 2e-3 and MLP rate 1e-3, 4DGaussians' regulariser weights (TV 1e-4, time smoothness
    /// 1e-3, time L1 1e-4).
    fn default() -> Self {
        Self {
            planes: PlaneKind::Triplane,
            channels: 16,
            resolutions: vec![32, 64],
            hidden: vec![32, 32],
            plane_lr: 2e-3,
            mlp_lr: 1e-3,
            regularizer: PlaneRegularizer { tv: 1e-4, time_smoothness: 1e-3, time_l1: 1e-4 },
            scales: DecoderScales { position: 0.02, log_scale: 0.2, rotation: 0.2, colour: 0.5 },
        }
    }
}

impl DecoderConfig {
    /// The plane layout over the box `lo..hi`.
    pub fn layout(&self, lo: [f32; 3], hi: [f32; 3]) -> Result<PlaneLayout> {
        match self.planes {
            PlaneKind::Triplane => PlaneLayout::triplane(self.channels, &self.resolutions, lo, hi),
            PlaneKind::Hexplane { time_resolution } => {
                PlaneLayout::hexplane(self.channels, &self.resolutions, time_resolution, lo, hi)
            }
        }
    }

    /// The MLP's widths for `layout`: plane features and the pose inputs, the hidden layers,
    /// [`DECODER_OUT`].
    pub fn mlp_dims(&self, layout: &PlaneLayout) -> Result<Vec<u32>> {
        let mut dims = vec![layout.features() + POSE_INPUTS];
        dims.extend(&self.hidden);
        dims.push(DECODER_OUT);
        MlpParams::check_dims(&dims)?;
        Ok(dims)
    }

    fn check(&self) -> Result<()> {
        let s = &self.scales;
        let rates = [self.plane_lr, self.mlp_lr, s.position, s.log_scale, s.rotation, s.colour];
        if rates.iter().any(|v| !(v.is_finite() && *v >= 0.0)) {
            return Err(Error::InvalidArgument(format!("avatar decoder: rates or scales of {self:?} (finite, ≥ 0)")));
        }
        Ok(())
    }
}

/// A trained decoder on the host (what [`DECODER_NPZ`] holds).
#[derive(Clone, Debug, PartialEq)]
pub struct DecoderModel {
    pub layout: PlaneLayout,
    pub planes: Vec<f32>,
    pub mlp: MlpParams,
    /// Resolved scales: position in world units, then log-scale, rotation, colour.
    pub scales: [f32; 4],
}

impl DecoderModel {
    /// A fresh decoder: the planes at their layout's start, the MLP's last layer zero (the
    /// avatar starts as without it).
    pub fn new(config: &DecoderConfig, lo: [f32; 3], hi: [f32; 3], figure_height: f32, seed: u64) -> Result<Self> {
        config.check()?;
        let layout = config.layout(lo, hi)?;
        let dims = config.mlp_dims(&layout)?;
        let s = &config.scales;
        Ok(Self {
            planes: layout.initial_values(seed ^ 0x9e37),
            mlp: MlpParams::zero_output(&dims, seed ^ 0x51ed)?,
            layout,
            scales: [s.position * figure_height, s.log_scale, s.rotation, s.colour],
        })
    }

    /// Writes [`DECODER_NPZ`] (atomically): `planes`, `mlp`, `mlp_dims`, `scales`, `box`
    /// (lo, hi) and `layout` (channels, combine 0 sum / 1 product, time resolution or 0, the
    /// resolutions), integers as float32.
    pub fn save(&self, path: &Path) -> Result<()> {
        let arrays = self.arrays("");
        let refs: Vec<(&str, &[usize], &[f32])> =
            arrays.iter().map(|(a, s, v)| (a.as_str(), s.as_slice(), v.as_slice())).collect();
        save_npz_f32(path, &refs)
    }

    /// The arrays [`save`](Self::save) writes, each name after `prefix` (a checkpoint nests
    /// them).
    pub fn arrays(&self, prefix: &str) -> Vec<(String, Vec<usize>, Vec<f32>)> {
        let l = &self.layout;
        let mut layout = vec![
            l.channels as f32,
            if l.combine == PlaneCombine::Product { 1.0 } else { 0.0 },
            l.time_resolution.unwrap_or(0) as f32,
        ];
        layout.extend(l.resolutions.iter().map(|&r| r as f32));
        let dims: Vec<f32> = self.mlp.dims.iter().map(|&d| d as f32).collect();
        let bounds: Vec<f32> = l.lo.iter().chain(&l.hi).copied().collect();
        let one = |name: &str, v: Vec<f32>| (format!("{prefix}{name}"), vec![v.len()], v);
        vec![
            one("planes", self.planes.clone()),
            one("mlp", self.mlp.flat.clone()),
            one("mlp_dims", dims),
            one("scales", self.scales.to_vec()),
            one("box", bounds),
            one("layout", layout),
        ]
    }

    /// Reads [`DECODER_NPZ`]; errors name the file and the array.
    pub fn load(path: &Path) -> Result<Self> {
        Self::from_npz(&load_npz(path)?, "", path)
    }

    /// The decoder of the arrays named after `prefix` in `npz` (read from `path`, which errors
    /// name).
    pub fn from_npz(npz: &Npz, prefix: &str, path: &Path) -> Result<Self> {
        let bad = |why: String| Error::Format { path: path.to_path_buf(), reason: why };
        let get = |name: &str| -> Result<Vec<f64>> {
            let full = format!("{prefix}{name}");
            Ok(npz.get(&full).ok_or_else(|| bad(format!("no array {full:?}")))?.to_f64())
        };
        let int = |v: f64, what: &str| -> Result<u32> {
            if v >= 0.0 && v.fract() == 0.0 && v <= f64::from(u32::MAX) {
                Ok(v as u32)
            } else {
                Err(bad(format!("{what} {v} is not a count")))
            }
        };
        let layout = get("layout")?;
        if layout.len() < 4 {
            return Err(bad(format!("layout has {} numbers (at least 4)", layout.len())));
        }
        let bounds = get("box")?;
        if bounds.len() != 6 {
            return Err(bad(format!("box has {} numbers (6)", bounds.len())));
        }
        let lo = [bounds[0] as f32, bounds[1] as f32, bounds[2] as f32];
        let hi = [bounds[3] as f32, bounds[4] as f32, bounds[5] as f32];
        let channels = int(layout[0], "channels")?;
        let resolutions = layout[3..].iter().map(|&r| int(r, "resolution")).collect::<Result<Vec<_>>>()?;
        let time = int(layout[2], "time resolution")?;
        let l = if time == 0 {
            PlaneLayout::triplane(channels, &resolutions, lo, hi)
        } else {
            PlaneLayout::hexplane(channels, &resolutions, time, lo, hi)
        }
        .map_err(|e| bad(e.to_string()))?;
        let l = l.with_combine(if layout[1] == 1.0 { PlaneCombine::Product } else { PlaneCombine::Sum });
        let planes: Vec<f32> = get("planes")?.iter().map(|&v| v as f32).collect();
        if planes.len() != l.params() as usize {
            return Err(bad(format!("planes has {} values, its layout {}", planes.len(), l.params())));
        }
        let dims = get("mlp_dims")?.iter().map(|&d| int(d, "mlp width")).collect::<Result<Vec<_>>>()?;
        let mlp = MlpParams { dims, flat: get("mlp")?.iter().map(|&v| v as f32).collect() };
        mlp.check().map_err(|e| bad(e.to_string()))?;
        if mlp.dims[0] != l.features() + POSE_INPUTS || mlp.dims.last() != Some(&DECODER_OUT) {
            return Err(bad(format!("mlp widths {:?} do not fit planes of {} features", mlp.dims, l.features())));
        }
        let s = get("scales")?;
        if s.len() != 4 || s.iter().any(|v| !v.is_finite()) {
            return Err(bad(format!("scales {s:?} (4 finite numbers)")));
        }
        if planes.iter().any(|v| !v.is_finite()) {
            return Err(bad("a plane value is not finite".into()));
        }
        Ok(Self { layout: l, planes, mlp, scales: [s[0] as f32, s[1] as f32, s[2] as f32, s[3] as f32] })
    }
}

crate::bindings! {
    /// glsl/avatar/avatar_decoder_inputs.comp.
    struct InputsBindings {
        dominant_joints: "DominantJoints",
        joint_quats: "JointQuats",
        inputs: "Inputs",
    }
}

crate::bindings! {
    /// glsl/avatar/avatar_residual.comp.
    struct ResidualBindings {
        outputs: "Outputs",
        means: "Means",
        quats: "Quats",
        log_scales: "LogScales",
        sh: "Sh",
        eff_means: "EffMeans",
        eff_quats: "EffQuats",
        posed_log_scales: "PosedLogScales",
        posed_sh: "PosedSh",
    }
}

crate::bindings! {
    /// glsl/avatar/avatar_residual_backward.comp.
    struct ResidualBackwardBindings {
        grad_eff_means: "GradEffMeans",
        grad_eff_quats: "GradEffQuats",
        grad_log_scales: "GradLogScales",
        grad_sh: "GradSh",
        grad_outputs: "GradOutputs",
    }
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct InputsPush {
    n: u32,
    stride: u32,
    offset: u32,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct ResidualPush {
    n: u32,
    sh_stride: u32,
    scales: [f32; 4],
    first: u32,
}

/// Two Adam moments and a gradient for `len` floats.
struct AdamState {
    grads: Buffer,
    m: Buffer,
    v: Buffer,
}

impl AdamState {
    fn new(ctx: &Arc<Context>, what: &str, len: usize) -> Result<Self> {
        let zeros = vec![0.0f32; len.max(1)];
        Ok(Self {
            grads: Buffer::from_slice(ctx, &format!("{what} gradient"), &zeros)?,
            m: Buffer::from_slice(ctx, &format!("{what} exp_avg"), &zeros)?,
            v: Buffer::from_slice(ctx, &format!("{what} exp_avg_sq"), &zeros)?,
        })
    }
}

/// The decoder on the GPU for `n` consecutive Gaussians of an avatar (from `first`: a body
/// part's decoder covers the avatar's last rows, the body's the others): its planes and MLP
/// with their Adam state and the rows between its passes. The effective canonical means and
/// rotations it writes (its rows of them) are the avatar's ([`GpuAvatar`](super::GpuAvatar)).
pub struct GpuDecoder {
    plane_passes: FeaturePlanes,
    planes: GpuPlanes,
    plane_adam: AdamState,
    plane_scratch: PlaneScratch,
    mlp_passes: Mlp,
    mlp: GpuMlp,
    mlp_scratch: MlpScratch,
    inputs_pass: Pass<InputsBindings<'static>>,
    residual: Pass<ResidualBindings<'static>>,
    residual_backward: Pass<ResidualBackwardBindings<'static>>,
    adam: Adam,
    n: u32,
    /// The avatar's row of the decoder's row 0.
    first: u32,
    wg: u32,
    scales: [f32; 4],
    dominant: Buffer,
    inputs: Buffer,
    outputs: Buffer,
    grad_outputs: Buffer,
    grad_inputs: Buffer,
    /// The canonical means of its rows where `first` > 0 (copied each forward: the plane
    /// passes read positions from row 0).
    positions: Option<Buffer>,
    deterministic: bool,
}

impl GpuDecoder {
    /// Uploads `model` for `n` Gaussians whose largest skinning weights are on joints
    /// `dominant`; `deterministic`: the planes' deterministic backward.
    pub fn new(ctx: &Arc<Context>, model: &DecoderModel, dominant: &[u32], deterministic: bool) -> Result<Self> {
        Self::for_rows(ctx, model, 0, dominant, deterministic)
    }

    /// [`new`](Self::new) for the avatar's Gaussians `first ..` `first + dominant.len()`.
    pub fn for_rows(
        ctx: &Arc<Context>,
        model: &DecoderModel,
        first: u32,
        dominant: &[u32],
        deterministic: bool,
    ) -> Result<Self> {
        let n = crate::kernels::check_len("avatar decoder", dominant.len())?;
        if n == 0 {
            return Err(Error::InvalidArgument("avatar decoder: no Gaussians".into()));
        }
        let wg = ctx.info().workgroup_size(64);
        let plane_passes = FeaturePlanes::new(ctx)?;
        let mlp_passes = Mlp::new(ctx, &model.mlp.dims)?;
        let mlp = GpuMlp::upload(ctx, &model.mlp)?;
        let d0 = model.mlp.dims[0] as usize;
        let len = |w: usize| vec![0.0f32; w * n as usize];
        let spec = [(spec::WORKGROUP, wg)];
        Ok(Self {
            planes: GpuPlanes::upload(ctx, &model.layout, &model.planes)?,
            plane_adam: AdamState::new(ctx, "planes", model.planes.len())?,
            plane_scratch: plane_passes.scratch(ctx, &model.layout, n as usize, deterministic)?,
            plane_passes,
            mlp_scratch: mlp_passes.scratch(ctx, n)?,
            mlp_passes,
            mlp,
            inputs_pass: Pass::new(ctx, shaders::AVATAR_DECODER_INPUTS, &spec)?,
            residual: Pass::new(ctx, shaders::AVATAR_RESIDUAL, &spec)?,
            residual_backward: Pass::new(ctx, shaders::AVATAR_RESIDUAL_BACKWARD, &spec)?,
            adam: Adam::new(ctx)?,
            n,
            first,
            wg,
            scales: model.scales,
            dominant: Buffer::from_slice(ctx, "dominant joints", dominant)?,
            inputs: Buffer::from_slice(ctx, "decoder inputs", &len(d0))?,
            outputs: Buffer::from_slice(ctx, "decoder outputs", &len(DECODER_OUT as usize))?,
            grad_outputs: Buffer::from_slice(ctx, "decoder output gradients", &len(DECODER_OUT as usize))?,
            grad_inputs: Buffer::from_slice(ctx, "decoder input gradients", &len(d0))?,
            positions: if first > 0 { Some(Buffer::from_slice(ctx, "decoder positions", &len(3))?) } else { None },
            deterministic,
        })
    }

    fn d0(&self) -> u32 {
        self.mlp.dims[0]
    }

    fn features(&self) -> u32 {
        self.planes.layout().features()
    }

    fn groups(&self) -> Result<[u32; 3]> {
        groups_1d(self.inputs_pass.context().info(), u64::from(self.n).div_ceil(u64::from(self.wg)))
    }

    fn residual_push(&self, posed: &GpuScene) -> ResidualPush {
        ResidualPush { n: self.n, sh_stride: 3 * posed.sh_coeffs(), scales: self.scales, first: self.first }
    }

    /// The decoder's rows of the avatar: `first .. first + n`.
    pub fn rows(&self) -> std::ops::Range<u32> {
        self.first..self.first + self.n
    }

    /// Records the decoder's forward at `time` (in [0, 1]) for the pose whose joint rotations
    /// are `joint_quats`, for its rows: the effective canonical means and rotations
    /// (`eff_means`, `eff_quats`, shaped like the scenes') from `canonical`'s, and `posed`'s
    /// log-scales and SH DC from `canonical`'s.
    #[allow(clippy::too_many_arguments)]
    pub fn record_forward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        canonical: &'a GpuScene,
        joint_quats: &'a Buffer,
        time: f32,
        posed: &'a GpuScene,
        eff_means: &'a Buffer,
        eff_quats: &'a Buffer,
    ) -> Result<()> {
        let end = u64::from(self.first) + u64::from(self.n);
        if u64::from(canonical.len()) < end || posed.len() != canonical.len() {
            return Err(Error::InvalidArgument(format!(
                "avatar decoder for Gaussians {}..{end}, given scenes of {} and {}",
                self.first,
                canonical.len(),
                posed.len()
            )));
        }
        if eff_means.size() < 12 * end || eff_quats.size() < 16 * end {
            return Err(Error::InvalidArgument("avatar decoder: effective means or rotations too short".into()));
        }
        let positions = match &self.positions {
            Some(p) => {
                rec.copy_region(canonical.means(), 12 * u64::from(self.first), p, 0, 12 * u64::from(self.n))?;
                p
            }
            None => canonical.means(),
        };
        let groups = self.groups()?;
        let push = InputsPush { n: self.n, stride: self.d0(), offset: self.features() };
        let bindings = InputsBindings { dominant_joints: &self.dominant, joint_quats, inputs: &self.inputs };
        rec.dispatch(&self.inputs_pass, &bindings, bytemuck::bytes_of(&push), groups)?;
        rec.no_barrier_next();
        let plane_rows = FeatureRows { buffer: &self.inputs, stride: self.d0(), offset: 0 };
        self.plane_passes.record_forward(
            rec,
            &self.planes,
            positions,
            self.n,
            time,
            plane_rows,
            &self.plane_scratch,
        )?;
        let inputs = FeatureRows::packed(&self.inputs, self.d0());
        let outputs = FeatureRows::packed(&self.outputs, DECODER_OUT);
        self.mlp_passes.record_forward(rec, &self.mlp, self.n, inputs, outputs)?;
        let bindings = ResidualBindings {
            outputs: &self.outputs,
            means: canonical.means(),
            quats: canonical.quats(),
            log_scales: canonical.log_scales(),
            sh: canonical.sh(),
            eff_means,
            eff_quats,
            posed_log_scales: posed.log_scales(),
            posed_sh: posed.sh(),
        };
        rec.dispatch(&self.residual, &bindings, bytemuck::bytes_of(&self.residual_push(posed)), groups)
    }

    /// Records the decoder's backward from the effective canonical means' and rotations'
    /// gradients (the skinning's backward) and the posed scene's gradients, then Adam on the
    /// planes and the MLP (`plane`, `mlp` steps), skipped on the GPU when `gate` is nonzero.
    /// Call after [`record_forward`](Self::record_forward) of the same frame.
    #[allow(clippy::too_many_arguments)]
    pub fn record_backward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        grad_eff_means: &'a Buffer,
        grad_eff_quats: &'a Buffer,
        posed_grads: &'a GpuScene,
        regularizer: &PlaneRegularizer,
        plane: AdamStep,
        mlp: AdamStep,
        gate: &'a Buffer,
    ) -> Result<()> {
        let bindings = ResidualBackwardBindings {
            grad_eff_means,
            grad_eff_quats,
            grad_log_scales: posed_grads.log_scales(),
            grad_sh: posed_grads.sh(),
            grad_outputs: &self.grad_outputs,
        };
        let push = self.residual_push(posed_grads);
        rec.dispatch(&self.residual_backward, &bindings, bytemuck::bytes_of(&push), self.groups()?)?;
        let inputs = FeatureRows::packed(&self.inputs, self.d0());
        let grad_out = FeatureRows::packed(&self.grad_outputs, DECODER_OUT);
        let grad_in = FeatureRows::packed(&self.grad_inputs, self.d0());
        self.mlp_passes.record_backward(rec, &self.mlp, self.n, inputs, grad_out, Some(grad_in), &self.mlp_scratch)?;
        let mode = if self.deterministic { BackwardMode::Deterministic } else { BackwardMode::Auto };
        let plane_rows = FeatureRows { buffer: &self.grad_inputs, stride: self.d0(), offset: 0 };
        self.plane_passes.record_backward(
            rec,
            &self.planes,
            self.n,
            plane_rows,
            &self.plane_adam.grads,
            mode,
            &self.plane_scratch,
        )?;
        self.plane_passes.record_regularizer(
            rec,
            &self.planes,
            &self.plane_adam.grads,
            regularizer,
            &self.plane_scratch,
        )?;
        let params = self.planes.layout().params();
        let a = &self.plane_adam;
        self.adam.record_gated(rec, &self.planes.values, &a.grads, &a.m, &a.v, params, plane, gate)?;
        rec.no_barrier_next();
        let count = self.mlp.param_count();
        self.adam.record_gated(
            rec,
            &self.mlp.params,
            &self.mlp.grads,
            &self.mlp.exp_avg,
            &self.mlp.exp_avg_sq,
            count,
            mlp,
            gate,
        )
    }

    /// The decoder as it is now.
    pub fn download(&self) -> Result<DecoderModel> {
        let layout = self.planes.layout().clone();
        Ok(DecoderModel {
            planes: self.planes.values.download(layout.params() as usize)?,
            mlp: self.mlp.download()?,
            layout,
            scales: self.scales,
        })
    }

    /// The last backward's gradients: (planes, MLP parameters). Download: after the submission
    /// completes (for tests and tools; training never reads them back).
    pub fn gradients(&self) -> Result<(Vec<f32>, Vec<f32>)> {
        Ok((self.plane_adam.grads.download(self.planes.layout().params() as usize)?, self.mlp.download_grads()?))
    }

    /// The Adam moments (planes m, v; MLP m, v), for checkpoints.
    pub fn moments(&self) -> Result<Vec<Vec<f32>>> {
        self.moment_buffers().iter().map(|b| b.download_all::<f32>()).collect()
    }

    /// Sets the moments [`moments`](Self::moments) gave (no recording in flight).
    pub fn restore_moments(&self, values: &[Vec<f32>]) -> Result<()> {
        let buffers = self.moment_buffers();
        if buffers.len() != values.len() || buffers.iter().zip(values).any(|(b, v)| b.size() < 4 * v.len() as u64) {
            return Err(Error::InvalidArgument("avatar checkpoint: decoder moments of another shape".into()));
        }
        buffers.iter().zip(values).try_for_each(|(b, v)| b.upload(v))
    }

    fn moment_buffers(&self) -> [&Buffer; 4] {
        [&self.plane_adam.m, &self.plane_adam.v, &self.mlp.exp_avg, &self.mlp.exp_avg_sq]
    }

    /// The planes' regularisers' value at the last recorded backward.
    pub fn regularizer_loss(&self) -> Result<f64> {
        self.plane_scratch.regularizer_loss()
    }
}

/// Writes [`DECODER_NPZ`] (atomically) with the body's decoder `body` and, when given, a body
/// part's decoder and the first of its Gaussians (arrays `part_*` and `part_first`).
pub fn save_decoders(path: &Path, body: &DecoderModel, part: Option<(&DecoderModel, u32)>) -> Result<()> {
    let mut arrays = body.arrays("");
    if let Some((d, first)) = part {
        if first >= 1 << 24 {
            return Err(Error::InvalidArgument(format!("avatar decoder: the part's first Gaussian {first} ≥ 2^24")));
        }
        arrays.extend(d.arrays("part_"));
        arrays.push(("part_first".into(), vec![1], vec![first as f32]));
    }
    let refs: Vec<(&str, &[usize], &[f32])> =
        arrays.iter().map(|(a, s, v)| (a.as_str(), s.as_slice(), v.as_slice())).collect();
    save_npz_f32(path, &refs)
}

/// The body part's decoder of a [`DECODER_NPZ`] and the first of its Gaussians, if it has one
/// (exactly representable: `part_first` is below 2^24, checked).
pub fn load_part_decoder(path: &Path) -> Result<Option<(DecoderModel, u32)>> {
    let npz = load_npz(path)?;
    let Some(first) = npz.get("part_first") else { return Ok(None) };
    let v = first.to_f64();
    let bad = |why: String| Error::Format { path: path.to_path_buf(), reason: why };
    let first = match v.as_slice() {
        [f] if *f >= 1.0 && f.fract() == 0.0 && *f < f64::from(1u32 << 24) => *f as u32,
        _ => return Err(bad(format!("part_first {v:?} is not one Gaussian index"))),
    };
    Ok(Some((DecoderModel::from_npz(&npz, "part_", path)?, first)))
}

/// Each Gaussian's joint of largest weight (the first of equals).
pub fn dominant_joints(joints: &[[u32; 4]], weights: &[[f32; 4]]) -> Vec<u32> {
    joints
        .iter()
        .zip(weights)
        .map(|(j, w)| {
            let k = (0..4).fold(0, |best, k| if w[k] > w[best] { k } else { best });
            j[k]
        })
        .collect()
}
