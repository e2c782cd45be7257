//! A small MLP per row, for any consumer (the avatar's plane decoder, issue 12 item 5): rows of
//! a strided input buffer through a [`GpuMlp`] (ReLU hidden layers, a linear last layer;
//! glsl/lib/mlp.glsl) into rows of an output buffer, and the backward: the parameter gradient
//! summed over rows in a fixed order and each row's input gradient. Two shapes
//! ([`MlpVariant`]): row tiles with the activations in shared memory (glsl/train/
//! mlp_forward_tiled.comp, mlp_backward_tiled.comp), or one invocation per row
//! (mlp_forward.comp, mlp_forward_shared.comp with the parameters in shared memory,
//! mlp_backward.comp; the default: the fastest measured so far); both backwards end in
//! mlp_grad_reduce. Semantics: `reference::adapter`'s
//! `forward` and `backward` (which also returns the input gradient).

use std::sync::Arc;

use super::adapter::{mlp_spec, ReduceBindings, ReducePush};
use super::{check_capacity, check_len, groups_1d, FeatureRows, GpuMlp, MlpParams};
use crate::error::{Error, Result};
use crate::shaders::{self, spec};
use crate::vk::{Buffer, Context, Pass, Recorder};

const WANTED_WG: u32 = 64;
/// Rows per workgroup of the per-row backward (glsl `CHUNK`).
const CHUNK: u32 = 32;
/// Rows per workgroup of the tiled passes (glsl `MLP_TILE`).
const TILE: u32 = 16;
/// The backward's workgroups (partial rows, one chunk or tile each) per dispatch at most.
const MAX_ROWS: u32 = 256;
const MAX_TILED_ROWS: u32 = 1024;

/// The passes' shape.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum MlpVariant {
    /// `PerRow`, the fastest measured on lavapipe (benches/avatar.rs, 10,000 rows: 36-32-32-13
    /// forward 24.9 ms against 26.9 ms with shared weights and 83.3 ms tiled, backward 217 /
    /// 217 / 234 ms); no GPU measurement yet.
    #[default]
    Auto,
    /// A workgroup per tile of 16 rows, the activations in shared memory, each invocation a
    /// share of the (row, output) pairs of a layer (mlp_forward_tiled, mlp_backward_tiled).
    Tiled,
    /// One invocation per row, its activations in its own arrays, the parameters read from
    /// their buffer (mlp_forward, mlp_backward).
    PerRow,
    /// As `PerRow`, the forward's parameters copied into shared memory first (where they fit
    /// the device's shared memory; the backward is `PerRow`'s).
    PerRowSharedWeights,
}

crate::bindings! {
    /// glsl/train/mlp_forward.comp and mlp_forward_shared.comp.
    struct ForwardBindings {
        inputs: "Inputs",
        weights: "MlpWeights",
        outputs: "Outputs",
    }
}

crate::bindings! {
    /// glsl/train/mlp_backward.comp.
    struct BackwardBindings {
        inputs: "Inputs",
        weights: "MlpWeights",
        grad_outputs: "GradOutputs",
        grad_inputs: "GradInputs",
        partials: "Partials",
    }
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct ForwardPush {
    n: u32,
    in_stride: u32,
    in_offset: u32,
    out_stride: u32,
    out_offset: u32,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct BackwardPush {
    n: u32,
    in_stride: u32,
    in_offset: u32,
    gout_stride: u32,
    gout_offset: u32,
    gin_stride: u32,
    gin_offset: u32,
    chunk_base: u32,
    input_grads: u32,
}

/// The backward's per-workgroup partial rows for one network and up to `rows` rows.
pub struct MlpScratch {
    n: u32,
    rows: u32,
    params: u32,
    tiled: bool,
    partials: Buffer,
    dummy: Buffer,
}

impl MlpScratch {
    pub fn bytes(&self) -> u64 {
        self.partials.size() + self.dummy.size()
    }
}

/// The passes for one network shape (its widths are specialisation constants). The per-row
/// passes are built at once; the other variants' when [`Mlp::set_variant`] first picks them.
pub struct Mlp {
    dims: Vec<u32>,
    forward: Pass<ForwardBindings<'static>>,
    forward_shared: Option<Pass<ForwardBindings<'static>>>,
    tiled: Option<(Pass<ForwardBindings<'static>>, Pass<BackwardBindings<'static>>)>,
    backward: Pass<BackwardBindings<'static>>,
    reduce: Pass<ReduceBindings<'static>>,
    wg: u32,
    variant: MlpVariant,
}

impl Mlp {
    /// The passes for networks of widths `dims` (input, hidden..., output; MlpParams' limits).
    pub fn new(ctx: &Arc<Context>, dims: &[u32]) -> Result<Self> {
        MlpParams::check_dims(dims)?;
        let wg = ctx.info().workgroup_size(WANTED_WG);
        let with = |workgroup: u32| mlp_spec(dims, Some(workgroup));
        Ok(Self {
            dims: dims.to_vec(),
            forward: Pass::new(ctx, shaders::MLP_FORWARD, &with(wg))?,
            forward_shared: None,
            tiled: None,
            backward: Pass::new(ctx, shaders::MLP_BACKWARD, &with(CHUNK))?,
            reduce: Pass::new(ctx, shaders::MLP_GRAD_REDUCE, &[(spec::WORKGROUP, wg)])?,
            wg,
            variant: MlpVariant::PerRow,
        })
    }

    /// The shape the passes record from now on; `PerRowSharedWeights` is refused for a network
    /// too large for the device's shared memory. `Auto` is resolved here.
    pub fn set_variant(&mut self, variant: MlpVariant) -> Result<()> {
        let variant = if variant == MlpVariant::Auto { MlpVariant::PerRow } else { variant };
        let ctx = self.forward.context().clone();
        match variant {
            MlpVariant::PerRowSharedWeights if self.forward_shared.is_none() => {
                let params = MlpParams::count(&self.dims) as u32;
                if u64::from(params) * 4 > u64::from(ctx.info().max_shared_memory) {
                    return Err(Error::InvalidArgument(format!(
                        "an MLP of {params} parameters does not fit the device's shared memory ({} bytes)",
                        ctx.info().max_shared_memory
                    )));
                }
                let mut spec = mlp_spec(&self.dims, Some(self.wg));
                spec.push((spec::MLP_SHARED, params));
                self.forward_shared = Some(Pass::new(&ctx, shaders::MLP_FORWARD_SHARED, &spec)?);
            }
            MlpVariant::Tiled if self.tiled.is_none() => {
                let spec = mlp_spec(&self.dims, None);
                self.tiled = Some((
                    Pass::new(&ctx, shaders::MLP_FORWARD_TILED, &spec)?,
                    Pass::new(&ctx, shaders::MLP_BACKWARD_TILED, &spec)?,
                ));
            }
            _ => {}
        }
        self.variant = variant;
        Ok(())
    }

    /// The variant in use (never `Auto`).
    pub fn variant(&self) -> MlpVariant {
        self.variant
    }

    /// Rows per partial row of the backward, and partial rows per dispatch.
    fn backward_shape(&self, n: u32) -> (u32, u32) {
        match self.variant {
            MlpVariant::Tiled => (TILE, n.div_ceil(TILE).clamp(1, MAX_TILED_ROWS)),
            _ => (CHUNK, n.div_ceil(CHUNK).clamp(1, MAX_ROWS)),
        }
    }

    pub fn dims(&self) -> &[u32] {
        &self.dims
    }

    fn check_mlp(&self, mlp: &GpuMlp) -> Result<()> {
        if mlp.dims != self.dims {
            return Err(Error::InvalidArgument(format!(
                "MLP passes for widths {:?}, given a network of {:?}",
                self.dims, mlp.dims
            )));
        }
        check_capacity("mlp params", &mlp.params, mlp.param_count())
    }

    fn inputs(&self) -> u32 {
        self.dims[0]
    }

    fn outputs(&self) -> u32 {
        self.dims[self.dims.len() - 1]
    }

    /// Scratch for [`record_backward`](Self::record_backward) over up to `n` rows in the
    /// current variant's shape.
    pub fn scratch(&self, ctx: &Arc<Context>, n: u32) -> Result<MlpScratch> {
        let (_, rows) = self.backward_shape(n);
        let params = MlpParams::count(&self.dims) as u32;
        let len = check_len("mlp partials", params as usize * rows as usize)?;
        Ok(MlpScratch {
            n,
            rows,
            params,
            tiled: self.variant == MlpVariant::Tiled,
            partials: Buffer::with_len::<f32>(ctx, "mlp partials", len as usize)?,
            dummy: Buffer::with_len::<f32>(ctx, "mlp no input gradient", 1)?,
        })
    }

    /// Records `outputs` rows = MLP(`inputs` rows) for `n` rows (the output rows' other floats
    /// are left as they are).
    pub fn record_forward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        mlp: &'a GpuMlp,
        n: u32,
        inputs: FeatureRows<'a>,
        outputs: FeatureRows<'a>,
    ) -> Result<()> {
        self.check_mlp(mlp)?;
        inputs.check("mlp inputs", n, self.inputs())?;
        outputs.check("mlp outputs", n, self.outputs())?;
        // set_variant built the variant's passes before selecting it.
        let (pass, rows_per_group) = match (self.variant, &self.tiled, &self.forward_shared) {
            (MlpVariant::Tiled, Some((forward, _)), _) => (forward, TILE),
            (MlpVariant::PerRowSharedWeights, _, Some(forward)) => (forward, self.wg),
            _ => (&self.forward, self.wg),
        };
        if n == 0 {
            return Ok(());
        }
        let push = ForwardPush {
            n,
            in_stride: inputs.stride,
            in_offset: inputs.offset,
            out_stride: outputs.stride,
            out_offset: outputs.offset,
        };
        let bindings = ForwardBindings { inputs: inputs.buffer, weights: &mlp.params, outputs: outputs.buffer };
        let groups = groups_1d(self.forward.context().info(), u64::from(n).div_ceil(u64::from(rows_per_group)))?;
        rec.dispatch(pass, &bindings, bytemuck::bytes_of(&push), groups)
    }

    /// Records the backward of [`record_forward`](Self::record_forward) at the same `inputs`:
    /// `mlp.grads` (overwritten) from `grad_outputs`, summed over the rows in a fixed order (the
    /// same bits run to run), and, with `grad_inputs`, each row's input gradient (overwritten).
    #[allow(clippy::too_many_arguments)]
    pub fn record_backward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        mlp: &'a GpuMlp,
        n: u32,
        inputs: FeatureRows<'a>,
        grad_outputs: FeatureRows<'a>,
        grad_inputs: Option<FeatureRows<'a>>,
        scratch: &'a MlpScratch,
    ) -> Result<()> {
        self.check_mlp(mlp)?;
        let tiled = self.variant == MlpVariant::Tiled;
        if n > scratch.n || scratch.params != mlp.param_count() || scratch.tiled != tiled {
            return Err(Error::InvalidArgument(format!(
                "mlp scratch for {} rows and {} parameters (tiled: {}), used for {n} and {} (tiled: {tiled})",
                scratch.n,
                scratch.params,
                scratch.tiled,
                mlp.param_count()
            )));
        }
        inputs.check("mlp inputs", n, self.inputs())?;
        grad_outputs.check("mlp output gradients", n, self.outputs())?;
        if let Some(g) = &grad_inputs {
            g.check("mlp input gradients", n, self.inputs())?;
        }
        check_capacity("mlp grads", &mlp.grads, mlp.param_count())?;
        if n == 0 {
            return rec.fill(&mlp.grads, 0, None);
        }
        let gin = grad_inputs.unwrap_or(FeatureRows { buffer: &scratch.dummy, stride: 0, offset: 0 });
        let bindings = BackwardBindings {
            inputs: inputs.buffer,
            weights: &mlp.params,
            grad_outputs: grad_outputs.buffer,
            grad_inputs: gin.buffer,
            partials: &scratch.partials,
        };
        let reduce_groups =
            groups_1d(self.reduce.context().info(), u64::from(mlp.param_count()).div_ceil(u64::from(self.wg)))?;
        // The chunks in dispatches of `rows` workgroups, each reduced into the gradient (the
        // first overwriting it), in chunk order.
        let (rows_per_group, _) = self.backward_shape(n);
        let chunks = n.div_ceil(rows_per_group);
        let pass = match &self.tiled {
            Some((_, backward)) if tiled => backward,
            _ => &self.backward,
        };
        let mut base = 0;
        while base < chunks {
            let push = BackwardPush {
                n,
                in_stride: inputs.stride,
                in_offset: inputs.offset,
                gout_stride: grad_outputs.stride,
                gout_offset: grad_outputs.offset,
                gin_stride: gin.stride,
                gin_offset: gin.offset,
                chunk_base: base,
                input_grads: u32::from(grad_inputs.is_some()),
            };
            rec.dispatch(pass, &bindings, bytemuck::bytes_of(&push), [scratch.rows, 1, 1])?;
            let reduce = ReducePush { params: mlp.param_count(), rows: scratch.rows, accumulate: u32::from(base > 0) };
            let reduce_bindings = ReduceBindings { partials: &scratch.partials, grad_params: &mlp.grads };
            rec.dispatch(&self.reduce, &reduce_bindings, bytemuck::bytes_of(&reduce), reduce_groups)?;
            base += scratch.rows;
        }
        Ok(())
    }
}
