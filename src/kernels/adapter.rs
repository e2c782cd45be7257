//! The residual Gaussian adapter's passes (UFV-Splatter's adapter module; issue 13, item 3): a
//! small per-Gaussian MLP maps fixed per-Gaussian inputs to residuals of the base Gaussians'
//! position, log-scale, rotation, opacity logit and SH DC colour
//! (glsl/train/adapter_forward.comp writes the scene's parameters from them), and its
//! parameter gradient from the scene's parameter gradients
//! (glsl/train/adapter_backward.comp, per-workgroup rows added in order by
//! glsl/train/mlp_grad_reduce.comp: deterministic, no atomics). Semantics:
//! [`crate::reference::adapter`].
//!
//! The network's parameters, their gradient and both Adam moments live in one flat layout
//! ([`MlpParams`], `W_l` row-major then `b_l`, layer by layer), so one [`Adam`] step trains it.

use std::sync::Arc;

use super::{check_capacity, check_len, groups_1d, Adam, AdamStep};
use crate::error::{Error, Result};
use crate::render::GpuScene;
use crate::rng::SplitMix64;
use crate::shaders::{self, spec};
use crate::vk::{Buffer, Context, Pass, Recorder};

/// Outputs of the adapter's network: position 3, log-scale 3, rotation 4, opacity 1, colour 3.
pub const ADAPTER_OUT: u32 = 14;
/// Layers of a network (glsl/lib/mlp.glsl's `MLP_MAX_LAYERS`).
pub const MLP_MAX_LAYERS: usize = 4;
/// Widest hidden or output layer (`MLP_MAX_WIDTH`).
pub const MLP_MAX_WIDTH: u32 = 64;
/// Widest input (`MLP_MAX_INPUT`).
pub const MLP_MAX_INPUT: u32 = 128;
/// Gaussians per workgroup of the backward (glsl `CHUNK`).
const CHUNK: u32 = 32;
/// The backward's workgroups (partial rows, one chunk each) per dispatch at most.
const MAX_ROWS: u32 = 256;
const WANTED_WG: u32 = 64;

/// The residuals' scales per output group: what one unit of the network's output moves.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ResidualScales {
    /// World units (the adapter sets it from the scene's extent).
    pub position: f32,
    pub log_scale: f32,
    pub rotation: f32,
    pub opacity: f32,
    /// SH DC units.
    pub colour: f32,
}

impl ResidualScales {
    pub fn as_array(&self) -> [f32; 5] {
        [self.position, self.log_scale, self.rotation, self.opacity, self.colour]
    }

    fn check(&self) -> Result<()> {
        if self.as_array().iter().any(|s| !s.is_finite()) {
            return Err(Error::InvalidArgument(format!("adapter residual scales {self:?}")));
        }
        Ok(())
    }
}

/// An MLP's parameters on the host: `dims` (input, hidden..., output widths) and the flat
/// parameters, layer by layer `W_l` (`dims[l+1] × dims[l]`, row-major) then `b_l`.
#[derive(Clone, Debug, PartialEq)]
pub struct MlpParams {
    pub dims: Vec<u32>,
    pub flat: Vec<f32>,
}

impl MlpParams {
    /// Parameters of a network of `dims`.
    pub fn count(dims: &[u32]) -> usize {
        dims.windows(2).map(|w| w[1] as usize * (w[0] as usize + 1)).sum()
    }

    /// Checks `dims` against the passes' limits: 1..=4 layers, inputs 1..=128, every layer's
    /// output 1..=64.
    pub fn check_dims(dims: &[u32]) -> Result<()> {
        let layers = dims.len().saturating_sub(1);
        let bad = |why: &str| Err(Error::InvalidArgument(format!("MLP of widths {dims:?}: {why}")));
        if !(1..=MLP_MAX_LAYERS).contains(&layers) {
            return bad("1 to 4 layers");
        }
        if !(1..=MLP_MAX_INPUT).contains(&dims[0]) {
            return bad("1 to 128 inputs");
        }
        if dims[1..].iter().any(|d| !(1..=MLP_MAX_WIDTH).contains(d)) {
            return bad("layers of 1 to 64 outputs");
        }
        Ok(())
    }

    /// A network that starts as the identity residual: every layer but the last initialised
    /// as torch's `nn.Linear` (`U(−1/√in, 1/√in)` for weights and biases, from `seed`,
    /// splitmix64, layer by layer, weights row-major then the bias), the last layer zero, so
    /// the first output is 0 and training moves it from there (as ControlNet's zero layers).
    pub fn zero_output(dims: &[u32], seed: u64) -> Result<Self> {
        Self::check_dims(dims)?;
        let mut rng = SplitMix64(seed);
        let mut flat = Vec::with_capacity(Self::count(dims));
        let layers = dims.len() - 1;
        for l in 0..layers {
            let n = dims[l + 1] as usize * (dims[l] as usize + 1);
            if l + 1 == layers {
                flat.extend(std::iter::repeat_n(0.0f32, n));
            } else {
                let bound = 1.0 / f64::from(dims[l]).sqrt();
                flat.extend((0..n).map(|_| ((2.0 * rng.next_f64() - 1.0) * bound) as f32));
            }
        }
        Ok(Self { dims: dims.to_vec(), flat })
    }

    /// Checks the widths and the parameter count; refuses non-finite parameters.
    pub fn check(&self) -> Result<()> {
        Self::check_dims(&self.dims)?;
        let want = Self::count(&self.dims);
        if self.flat.len() != want {
            return Err(Error::InvalidArgument(format!(
                "MLP of widths {:?} has {want} parameters, {} given",
                self.dims,
                self.flat.len()
            )));
        }
        if let Some(i) = self.flat.iter().position(|v| !v.is_finite()) {
            return Err(Error::InvalidArgument(format!("MLP parameter {i} is {}", self.flat[i])));
        }
        Ok(())
    }
}

/// An MLP on the GPU: parameters, their gradient (written by [`Adapter::record_backward`],
/// overwritten each time) and both Adam moments, all in [`MlpParams`]' flat layout.
pub struct GpuMlp {
    pub dims: Vec<u32>,
    pub params: Buffer,
    pub grads: Buffer,
    pub exp_avg: Buffer,
    pub exp_avg_sq: Buffer,
}

impl GpuMlp {
    /// Uploads `params`; gradient and moments start at zero.
    pub fn upload(ctx: &Arc<Context>, params: &MlpParams) -> Result<Self> {
        params.check()?;
        let n = params.flat.len();
        Ok(Self {
            dims: params.dims.clone(),
            params: Buffer::from_slice(ctx, "mlp params", &params.flat)?,
            grads: Buffer::from_slice(ctx, "mlp grads", &vec![0.0f32; n])?,
            exp_avg: Buffer::from_slice(ctx, "mlp exp_avg", &vec![0.0f32; n])?,
            exp_avg_sq: Buffer::from_slice(ctx, "mlp exp_avg_sq", &vec![0.0f32; n])?,
        })
    }

    pub fn param_count(&self) -> u32 {
        MlpParams::count(&self.dims) as u32
    }

    /// The current parameters.
    pub fn download(&self) -> Result<MlpParams> {
        Ok(MlpParams { dims: self.dims.clone(), flat: self.params.download::<f32>(self.param_count() as usize)? })
    }

    /// The last gradient, flat.
    pub fn download_grads(&self) -> Result<Vec<f32>> {
        self.grads.download::<f32>(self.param_count() as usize)
    }

    /// Records one Adam step of every parameter with the last gradient.
    pub fn record_adam<'a>(&'a self, rec: &mut Recorder<'a>, adam: &'a Adam, step: AdamStep) -> Result<()> {
        adam.record(rec, &self.params, &self.grads, &self.exp_avg, &self.exp_avg_sq, self.param_count(), step)
    }
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct AdapterPush {
    n: u32,
    sh_stride: u32,
    /// The backward's first chunk of this dispatch; unused by the forward.
    chunk_base: u32,
    scale: [f32; 5],
}

/// The specialisation constants of a pass including glsl/lib/mlp.glsl for a network of widths
/// `dims` (checked): its layer count and widths, and the workgroup size when the pass takes one.
pub(super) fn mlp_spec(dims: &[u32], workgroup: Option<u32>) -> Vec<(u32, u32)> {
    let ids = [spec::MLP_D0, spec::MLP_D1, spec::MLP_D2, spec::MLP_D3, spec::MLP_D4];
    let mut v: Vec<(u32, u32)> = workgroup.map(|w| (spec::WORKGROUP, w)).into_iter().collect();
    v.push((spec::MLP_LAYERS, dims.len() as u32 - 1));
    v.extend(ids.iter().zip(dims).map(|(&id, &d)| (id, d)));
    v
}

/// glsl/train/mlp_grad_reduce.comp's push constants: add `rows` partial rows of `params`
/// floats in order into the gradient (overwriting it unless `accumulate`). The adapter's and
/// the skinning joint gradient's deterministic reductions share the pass.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub(super) struct ReducePush {
    pub(super) params: u32,
    pub(super) rows: u32,
    pub(super) accumulate: u32,
}

crate::bindings! {
    /// glsl/train/adapter_forward.comp.
    struct ForwardBindings {
        inputs: "Inputs",
        weights: "MlpWeights",
        base: "Base",
        means: "Means",
        log_scales: "LogScales",
        quats: "Quats",
        opacity_logits: "OpacityLogits",
        sh: "Sh",
    }
}

crate::bindings! {
    /// glsl/train/adapter_backward.comp.
    struct BackwardBindings {
        inputs: "Inputs",
        weights: "MlpWeights",
        grad_means: "GradMeans",
        grad_log_scales: "GradLogScales",
        grad_quats: "GradQuats",
        grad_opacity_logits: "GradOpacityLogits",
        grad_sh: "GradSh",
        partials: "Partials",
    }
}

crate::bindings! {
    /// glsl/train/mlp_grad_reduce.comp.
    pub(super) struct ReduceBindings {
        partials: "Partials",
        grad_params: "GradParams",
    }
}

/// The backward's per-workgroup partial rows for one network over one Gaussian count.
pub struct AdapterScratch {
    n: u32,
    rows: u32,
    params: u32,
    partials: Buffer,
}

impl AdapterScratch {
    pub fn bytes(&self) -> u64 {
        self.partials.size()
    }
}

/// The adapter's three passes for one network shape (the widths are specialisation constants
/// of the forward and the backward: glsl/lib/mlp.glsl).
pub struct Adapter {
    dims: Vec<u32>,
    forward: Pass<ForwardBindings<'static>>,
    backward: Pass<BackwardBindings<'static>>,
    reduce: Pass<ReduceBindings<'static>>,
    wg: u32,
}

impl Adapter {
    /// The passes for networks of widths `dims` (input, hidden..., 14 outputs).
    pub fn new(ctx: &Arc<Context>, dims: &[u32]) -> Result<Self> {
        MlpParams::check_dims(dims)?;
        if dims.last() != Some(&ADAPTER_OUT) {
            return Err(Error::InvalidArgument(format!(
                "adapter network of widths {dims:?}: the last layer must have {ADAPTER_OUT} outputs"
            )));
        }
        let wg = ctx.info().workgroup_size(WANTED_WG);
        let with = |workgroup: u32| mlp_spec(dims, Some(workgroup));
        Ok(Self {
            dims: dims.to_vec(),
            forward: Pass::new(ctx, shaders::ADAPTER_FORWARD, &with(wg))?,
            backward: Pass::new(ctx, shaders::ADAPTER_BACKWARD, &with(CHUNK))?,
            reduce: Pass::new(ctx, shaders::MLP_GRAD_REDUCE, &[(spec::WORKGROUP, wg)])?,
            wg,
        })
    }

    /// The network widths these passes were built for.
    pub fn dims(&self) -> &[u32] {
        &self.dims
    }

    /// Scratch for [`record_backward`](Self::record_backward) of `mlp` over `n` Gaussians.
    pub fn scratch(&self, ctx: &Arc<Context>, mlp: &GpuMlp, n: u32) -> Result<AdapterScratch> {
        let rows = n.div_ceil(CHUNK).clamp(1, MAX_ROWS);
        let params = mlp.param_count();
        let len = check_len("adapter partials", params as usize * rows as usize)?;
        Ok(AdapterScratch {
            n,
            rows,
            params,
            partials: Buffer::with_len::<f32>(ctx, "adapter partials", len as usize)?,
        })
    }

    fn push(&self, mlp: &GpuMlp, scene: &GpuScene, scales: &ResidualScales, chunk_base: u32) -> Result<AdapterPush> {
        scales.check()?;
        if mlp.dims != self.dims {
            return Err(Error::InvalidArgument(format!(
                "adapter passes for a network of widths {:?}, given one of {:?}",
                self.dims, mlp.dims
            )));
        }
        Ok(AdapterPush { n: scene.len(), sh_stride: 3 * scene.sh_coeffs(), chunk_base, scale: scales.as_array() })
    }

    fn check_inputs(mlp: &GpuMlp, scene: &GpuScene, inputs: &Buffer) -> Result<()> {
        let n = scene.len() as usize;
        check_capacity("adapter inputs", inputs, check_len("adapter inputs", n * mlp.dims[0] as usize)?)?;
        check_capacity("adapter params", &mlp.params, mlp.param_count())?;
        Ok(())
    }

    /// Records `scene = base + residuals(MLP(inputs))`: the scene's means, log-scales, quats,
    /// opacity logits and SH DC from `base` (`[n × 14]`: means, log-scales, quat, opacity
    /// logit, SH DC per Gaussian) and the network's output at `inputs` (`[n × dims[0]]`). The
    /// scene's higher SH coefficients are left as they are.
    pub fn record_forward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        mlp: &'a GpuMlp,
        inputs: &'a Buffer,
        base: &'a Buffer,
        scene: &'a GpuScene,
        scales: &ResidualScales,
    ) -> Result<()> {
        let push = self.push(mlp, scene, scales, 0)?;
        Self::check_inputs(mlp, scene, inputs)?;
        check_capacity("adapter base", base, check_len("adapter base", scene.len() as usize * 14)?)?;
        if scene.is_empty() {
            return Ok(());
        }
        let groups = groups_1d(self.forward.context().info(), u64::from(scene.len()).div_ceil(u64::from(self.wg)))?;
        let bindings = ForwardBindings {
            inputs,
            weights: &mlp.params,
            base,
            means: scene.means(),
            log_scales: scene.log_scales(),
            quats: scene.quats(),
            opacity_logits: scene.opacity_logits(),
            sh: scene.sh(),
        };
        rec.dispatch(&self.forward, &bindings, bytemuck::bytes_of(&push), groups)
    }

    /// Records the backward of [`record_forward`](Self::record_forward) given the scene's
    /// parameter gradients `grads` (shaped like the scene): `mlp.grads` (overwritten).
    #[allow(clippy::too_many_arguments)]
    pub fn record_backward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        mlp: &'a GpuMlp,
        inputs: &'a Buffer,
        grads: &'a GpuScene,
        scales: &ResidualScales,
        scratch: &'a AdapterScratch,
    ) -> Result<()> {
        if (scratch.n, scratch.params) != (grads.len(), mlp.param_count()) {
            return Err(Error::InvalidArgument(format!(
                "adapter scratch for {} Gaussians and {} parameters, used for {} and {}",
                scratch.n,
                scratch.params,
                grads.len(),
                mlp.param_count()
            )));
        }
        self.push(mlp, grads, scales, 0)?;
        Self::check_inputs(mlp, grads, inputs)?;
        check_capacity("adapter grads", &mlp.grads, mlp.param_count())?;
        let reduce_groups =
            groups_1d(self.reduce.context().info(), u64::from(mlp.param_count()).div_ceil(u64::from(self.wg)))?;
        if grads.is_empty() {
            return rec.fill(&mlp.grads, 0, None);
        }
        let bindings = BackwardBindings {
            inputs,
            weights: &mlp.params,
            grad_means: grads.means(),
            grad_log_scales: grads.log_scales(),
            grad_quats: grads.quats(),
            grad_opacity_logits: grads.opacity_logits(),
            grad_sh: grads.sh(),
            partials: &scratch.partials,
        };
        // The chunks in dispatches of `rows` workgroups, each reduced into the gradient (the
        // first overwriting it), in chunk order.
        let chunks = grads.len().div_ceil(CHUNK);
        let mut base = 0;
        while base < chunks {
            let push = self.push(mlp, grads, scales, base)?;
            rec.dispatch(&self.backward, &bindings, bytemuck::bytes_of(&push), [scratch.rows, 1, 1])?;
            let reduce = ReducePush { params: mlp.param_count(), rows: scratch.rows, accumulate: u32::from(base > 0) };
            let reduce_bindings = ReduceBindings { partials: &scratch.partials, grad_params: &mlp.grads };
            rec.dispatch(&self.reduce, &reduce_bindings, bytemuck::bytes_of(&reduce), reduce_groups)?;
            base += scratch.rows;
        }
        Ok(())
    }
}
