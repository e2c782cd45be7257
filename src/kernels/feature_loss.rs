//! `FeatureLoss`: the feature-map loss of Feature 3DGS on the GPU. A rendered feature image
//! `[C × H × W]` (channel-major, a GPU buffer), optionally through the 1×1
//! [`FeatureDecoder`] to the target's `K` channels, is resized bilinearly with
//! `align_corners=True` to the target's `h × w` and compared with the target `[K × h × w]`
//! (`l1` or `cosine`, times λ). Outputs: the loss (`[λ·raw, raw]`, two floats in a small
//! buffer) and `dL/d(render)` `[C × H × W]`, plus the decoder's `[dW | db]`.
//!
//! Passes: (feature_decode) → feature_resize_loss (resize, per-pixel loss and its gradient,
//! per-workgroup partial sums) → feature_loss_reduce (fixed-order sum) and
//! feature_resize_backward (the resize's adjoint as a gather) → (decoder backward). No float
//! atomics anywhere: the same inputs give bit-identical outputs run to run.
//!
//! **NaN:** nothing is guarded on the GPU. A NaN (or Inf) in the render or the target makes the
//! loss NaN; the gradient is then meaningless. [`finite_loss`] is how a caller reading the loss
//! buffer turns that into an error, and [`FeatureLoss::run`] calls it (`Err`, never a NaN
//! loss). Targets read by [`crate::io::load_feature_npy`] are finite by construction.
//!
//! Semantics: [`crate::reference::feature_loss`].

use std::sync::Arc;

use super::feature_decoder::{DecoderScratch, FeatureDecoder, FeatureDecoderParams, GpuFeatureDecoder};
use super::{check_capacity, check_len, groups_1d, max_subgroups};
use crate::error::{Error, Result};
use crate::shaders::{self, spec};
use crate::vk::{Buffer, Context, Pass, Recorder};

pub use crate::reference::feature_loss::FeatureLossKind;

const WANTED_WG: u32 = 128;
const REDUCE_WG: u32 = 64;
/// `ε` of the cosine similarity (PyTorch's default).
pub const FEATURE_COSINE_EPS: f32 = 1e-8;

/// What to compute: the loss kind and its weight λ (≥ 0, finite).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FeatureLossConfig {
    pub kind: FeatureLossKind,
    pub lambda: f32,
}

impl Default for FeatureLossConfig {
    fn default() -> Self {
        Self { kind: FeatureLossKind::L1, lambda: 1.0 }
    }
}

/// Sizes: the rendered feature image (`channels × height × width`) and the target
/// (`target_channels × target_height × target_width`). Without a decoder `channels` must equal
/// `target_channels`; with one, they are its input and output channel counts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FeatureLossShape {
    pub channels: u32,
    pub height: u32,
    pub width: u32,
    pub target_channels: u32,
    pub target_height: u32,
    pub target_width: u32,
}

impl FeatureLossShape {
    /// Elements of the rendered image.
    pub fn render_len(&self) -> usize {
        self.channels as usize * self.height as usize * self.width as usize
    }

    /// Elements of the target.
    pub fn target_len(&self) -> usize {
        self.target_channels as usize * self.target_height as usize * self.target_width as usize
    }

    fn check(&self, decoder: Option<(u32, u32)>) -> Result<()> {
        let dims =
            [self.channels, self.height, self.width, self.target_channels, self.target_height, self.target_width];
        if dims.contains(&0) {
            return Err(Error::InvalidArgument(format!("feature loss of an empty image: {self:?}")));
        }
        match decoder {
            None if self.channels != self.target_channels => {
                return Err(Error::InvalidArgument(format!(
                    "feature loss: {} rendered channels against a target of {} (and no decoder)",
                    self.channels, self.target_channels
                )))
            }
            Some((c_in, c_out)) if (c_in, c_out) != (self.channels, self.target_channels) => {
                return Err(Error::InvalidArgument(format!(
                    "feature loss: decoder {c_in}→{c_out} for {} rendered and {} target channels",
                    self.channels, self.target_channels
                )))
            }
            _ => {}
        }
        check_len("feature render", self.render_len())?;
        check_len("feature target", self.target_len())?;
        check_len("decoded features", self.target_channels as usize * self.height as usize * self.width as usize)?;
        Ok(())
    }
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    channels: u32,
    in_h: u32,
    in_w: u32,
    out_h: u32,
    out_w: u32,
    kind: u32,
    lambda: f32,
    inv_count: f32,
    eps: f32,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct ReducePush {
    num_partials: u32,
    lambda: f32,
    inv_count: f32,
}

/// One axis of the resize, in f32 exactly as PyTorch's CPU kernel computes it:
/// `(i0, i1, w0, w1)` per output index.
pub fn resize_taps_f32(input: u32, output: u32) -> Vec<(u32, u32, f32, f32)> {
    let scale = if output > 1 { (input - 1) as f32 / (output - 1) as f32 } else { 0.0 };
    (0..output)
        .map(|i| {
            let s = scale * i as f32;
            let i0 = (s as u32).min(input - 1);
            let i1 = if i0 + 1 < input { i0 + 1 } else { i0 };
            let w1 = (s - i0 as f32).clamp(0.0, 1.0);
            (i0, i1, 1.0 - w1, w1)
        })
        .collect()
}

/// Per input index, `[lo, hi)` of the output indices that give it a nonzero weight.
fn input_ranges(taps: &[(u32, u32, f32, f32)], input: u32) -> Vec<[u32; 2]> {
    let mut ranges = vec![[u32::MAX, 0u32]; input as usize];
    for (i, &(i0, i1, w0, w1)) in taps.iter().enumerate() {
        for (v, w) in [(i0, w0), (i1, w1)] {
            if w != 0.0 {
                let r = &mut ranges[v as usize];
                r[0] = r[0].min(i as u32);
                r[1] = r[1].max(i as u32 + 1);
            }
        }
    }
    ranges.into_iter().map(|r| if r[0] == u32::MAX { [0, 0] } else { r }).collect()
}

/// The tap tables of glsl/feature_loss_common.glsl.
fn tap_table(in_h: u32, in_w: u32, out_h: u32, out_w: u32) -> Vec<u32> {
    let (ty, tx) = (resize_taps_f32(in_h, out_h), resize_taps_f32(in_w, out_w));
    let mut table = Vec::new();
    for taps in [&ty, &tx] {
        table.extend(taps.iter().map(|t| t.0));
        table.extend(taps.iter().map(|t| t.1));
        table.extend(taps.iter().map(|t| t.2.to_bits()));
        table.extend(taps.iter().map(|t| t.3.to_bits()));
    }
    table.extend(input_ranges(&ty, in_h).into_iter().flatten());
    table.extend(input_ranges(&tx, in_w).into_iter().flatten());
    table
}

/// Buffers for one [`FeatureLossShape`] (with or without a decoder).
pub struct FeatureLossScratch {
    shape: FeatureLossShape,
    decoder: Option<(u32, u32)>,
    taps: Buffer,
    grad_resized: Buffer,
    partials: Buffer,
    num_partials: u32,
    /// Decoder output `[K × H × W]` and its gradient, and the parameter partial sums.
    decoded: Option<(Buffer, Buffer, DecoderScratch)>,
}

impl FeatureLossScratch {
    pub fn shape(&self) -> FeatureLossShape {
        self.shape
    }

    /// The decoded features `[K × H × W]` of the last recorded loss (decoder runs only).
    pub fn decoded(&self) -> Option<&Buffer> {
        self.decoded.as_ref().map(|d| &d.0)
    }

    /// Bytes of device memory held.
    pub fn bytes(&self) -> u64 {
        let d = self.decoded.as_ref().map_or(0, |(a, b, s)| a.size() + b.size() + s.bytes());
        self.taps.size() + self.grad_resized.size() + self.partials.size() + d
    }
}

/// What [`FeatureLoss::run`] returns.
#[derive(Clone, Debug)]
pub struct FeatureLossOutput {
    /// `λ · raw`.
    pub loss: f32,
    /// The unweighted mean.
    pub raw: f32,
    /// `dL/d(render)`, `[C × H × W]`.
    pub grad_render: Vec<f32>,
    /// `dL/dW` `[K × C]` and `dL/db` `[K]` (empty without a decoder).
    pub grad_weight: Vec<f32>,
    pub grad_bias: Vec<f32>,
}

/// `(λ·raw, raw)` from the two floats of a loss buffer, or an error if the loss is NaN or
/// infinite (a non-finite render or target: see the module docs).
pub fn finite_loss(loss_out: &[f32]) -> Result<(f32, f32)> {
    match loss_out {
        [loss, raw, ..] if loss.is_finite() && raw.is_finite() => Ok((*loss, *raw)),
        [loss, raw, ..] => Err(Error::InvalidArgument(format!(
            "feature loss is {loss} (raw {raw}): the rendered features or the target hold NaN or Inf"
        ))),
        _ => Err(Error::InvalidArgument(format!("feature loss buffer of {} values (2 expected)", loss_out.len()))),
    }
}

crate::bindings! {
    /// glsl/train/feature_resize_loss.comp.
    struct ResizeLossBindings {
        src: "Src",
        target: "Target",
        taps: "Taps",
        grad_resized: "GradResized",
        partials: "Partials",
    }
}

crate::bindings! {
    /// glsl/train/feature_loss_reduce.comp.
    struct ReduceBindings {
        partials: "Partials",
        loss_out: "LossOut",
    }
}

crate::bindings! {
    /// glsl/train/feature_resize_backward.comp.
    struct ResizeBackwardBindings {
        grad_resized: "GradResized",
        taps: "Taps",
        grad_src: "GradSrc",
    }
}

pub struct FeatureLoss {
    resize_loss: Pass<ResizeLossBindings<'static>>,
    reduce: Pass<ReduceBindings<'static>>,
    resize_back: Pass<ResizeBackwardBindings<'static>>,
    decoder: FeatureDecoder,
    wg: u32,
}

impl FeatureLoss {
    pub fn new(ctx: &Arc<Context>) -> Result<Self> {
        let wg = ctx.info().workgroup_size(WANTED_WG);
        let reduce_wg = ctx.info().workgroup_size(REDUCE_WG);
        Ok(Self {
            resize_loss: Pass::new(
                ctx,
                shaders::FEATURE_RESIZE_LOSS,
                &[(spec::WORKGROUP, wg), (spec::MAX_SUBGROUPS, max_subgroups(ctx.info(), wg))],
            )?,
            reduce: Pass::new(ctx, shaders::FEATURE_LOSS_REDUCE, &[(spec::WORKGROUP, reduce_wg)])?,
            resize_back: Pass::new(ctx, shaders::FEATURE_RESIZE_BACKWARD, &[(spec::WORKGROUP, wg)])?,
            decoder: FeatureDecoder::new(ctx)?,
            wg,
        })
    }

    /// The decoder passes (forward for renders at eval time, backward as the loss uses them).
    pub fn decoder(&self) -> &FeatureDecoder {
        &self.decoder
    }

    /// Buffers for `shape`, with `decoder`'s channel counts if one will run.
    pub fn scratch(
        &self,
        ctx: &Arc<Context>,
        shape: FeatureLossShape,
        decoder: Option<&GpuFeatureDecoder>,
    ) -> Result<FeatureLossScratch> {
        let channels = decoder.map(|d| (d.in_channels, d.out_channels));
        shape.check(channels)?;
        let table = tap_table(shape.height, shape.width, shape.target_height, shape.target_width);
        let plane = shape.target_height as usize * shape.target_width as usize;
        let num_partials = check_len("feature loss partials", plane.div_ceil(self.wg as usize))?;
        let pixels = shape.height * shape.width;
        let decoded = match decoder {
            Some(d) => {
                let n = shape.target_channels as usize * pixels as usize;
                Some((
                    Buffer::with_len::<f32>(ctx, "feature decoded", n)?,
                    Buffer::with_len::<f32>(ctx, "feature grad_decoded", n)?,
                    self.decoder.scratch(ctx, d, pixels)?,
                ))
            }
            None => None,
        };
        Ok(FeatureLossScratch {
            shape,
            decoder: channels,
            taps: Buffer::from_slice(ctx, "feature resize taps", &table)?,
            grad_resized: Buffer::with_len::<f32>(ctx, "feature grad_resized", shape.target_len())?,
            partials: Buffer::with_len::<f32>(ctx, "feature loss partials", num_partials as usize)?,
            num_partials,
            decoded,
        })
    }

    /// Records the loss of `render` `[C × H × W]` against `target` `[K × h × w]` (sizes from
    /// `scratch`): `loss_out` = `[λ·raw, raw]`, `grad_render` = dL/d render (every element
    /// written), and with `decoder` its `[dW | db]` in `decoder.grads` (overwritten).
    #[allow(clippy::too_many_arguments)]
    pub fn record<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        render: &'a Buffer,
        target: &'a Buffer,
        config: FeatureLossConfig,
        decoder: Option<&'a GpuFeatureDecoder>,
        scratch: &'a FeatureLossScratch,
        grad_render: &'a Buffer,
        loss_out: &'a Buffer,
    ) -> Result<()> {
        let shape = scratch.shape;
        if decoder.map(|d| (d.in_channels, d.out_channels)) != scratch.decoder {
            return Err(Error::InvalidArgument(format!(
                "feature loss scratch made for decoder {:?}, recorded with {:?}",
                scratch.decoder,
                decoder.map(|d| (d.in_channels, d.out_channels))
            )));
        }
        if !(config.lambda.is_finite() && config.lambda >= 0.0) {
            return Err(Error::InvalidArgument(format!("feature loss weight λ = {}", config.lambda)));
        }
        let render_len = shape.render_len() as u32;
        check_capacity("feature render", render, render_len)?;
        check_capacity("feature grad_render", grad_render, render_len)?;
        check_capacity("feature target", target, shape.target_len() as u32)?;
        check_capacity("feature loss output", loss_out, 2)?;
        let plane = shape.target_height * shape.target_width;
        let inv_count = match config.kind {
            FeatureLossKind::L1 => 1.0 / (f64::from(shape.target_channels) * f64::from(plane)),
            FeatureLossKind::Cosine => 1.0 / f64::from(plane),
        } as f32;
        let params = Params {
            channels: shape.target_channels,
            in_h: shape.height,
            in_w: shape.width,
            out_h: shape.target_height,
            out_w: shape.target_width,
            kind: match config.kind {
                FeatureLossKind::L1 => 0,
                FeatureLossKind::Cosine => 1,
            },
            lambda: config.lambda,
            inv_count,
            eps: FEATURE_COSINE_EPS,
        };
        let info = self.resize_loss.pipeline().context().info();
        let pixels = shape.height * shape.width;
        let (src, grad_src) = match (decoder, &scratch.decoded) {
            (Some(d), Some((decoded, grad_decoded, _))) => {
                self.decoder.record_forward(rec, d, render, decoded, pixels)?;
                (decoded, grad_decoded)
            }
            _ => (render, grad_render),
        };
        let push = bytemuck::bytes_of(&params);
        let bindings = ResizeLossBindings {
            src,
            target,
            taps: &scratch.taps,
            grad_resized: &scratch.grad_resized,
            partials: &scratch.partials,
        };
        rec.dispatch(&self.resize_loss, &bindings, push, groups_1d(info, u64::from(scratch.num_partials))?)?;
        let reduce = ReducePush { num_partials: scratch.num_partials, lambda: config.lambda, inv_count };
        let bindings = ReduceBindings { partials: &scratch.partials, loss_out };
        rec.dispatch(&self.reduce, &bindings, bytemuck::bytes_of(&reduce), [1, 1, 1])?;
        rec.no_barrier_next(); // the adjoint reads grad_resized, written before the reduction
        let src_len = u64::from(shape.target_channels) * u64::from(pixels);
        let bindings = ResizeBackwardBindings { grad_resized: &scratch.grad_resized, taps: &scratch.taps, grad_src };
        rec.dispatch(&self.resize_back, &bindings, push, groups_1d(info, src_len.div_ceil(u64::from(self.wg)))?)?;
        if let (Some(d), Some((_, grad_decoded, dscratch))) = (decoder, &scratch.decoded) {
            self.decoder.record_backward(rec, d, render, grad_decoded, grad_render, dscratch)?;
        }
        Ok(())
    }

    /// Uploads everything, computes on the GPU (outputs poisoned with NaN first), and returns
    /// the loss and gradients; `Err` if the loss is not finite ([`finite_loss`]).
    pub fn run(
        &self,
        ctx: &Arc<Context>,
        render: &[f32],
        target: &[f32],
        shape: FeatureLossShape,
        config: FeatureLossConfig,
        decoder: Option<&FeatureDecoderParams>,
    ) -> Result<FeatureLossOutput> {
        let (loss_out, out) = self.run_unchecked(ctx, render, target, shape, config, decoder)?;
        let (loss, raw) = finite_loss(&loss_out)?;
        Ok(FeatureLossOutput { loss, raw, ..out })
    }

    /// [`run`](Self::run) without the finiteness check: the two loss floats as the GPU wrote
    /// them (NaN for a NaN input) and the outputs.
    pub fn run_unchecked(
        &self,
        ctx: &Arc<Context>,
        render: &[f32],
        target: &[f32],
        shape: FeatureLossShape,
        config: FeatureLossConfig,
        decoder: Option<&FeatureDecoderParams>,
    ) -> Result<([f32; 2], FeatureLossOutput)> {
        if render.len() != shape.render_len() || target.len() != shape.target_len() {
            return Err(Error::InvalidArgument(format!(
                "feature loss {shape:?}: render of {} and target of {} values",
                render.len(),
                target.len()
            )));
        }
        let gpu_decoder = decoder.map(|d| GpuFeatureDecoder::upload(ctx, d)).transpose()?;
        let scratch = self.scratch(ctx, shape, gpu_decoder.as_ref())?;
        let r = Buffer::from_slice(ctx, "feature render", render)?;
        let t = Buffer::from_slice(ctx, "feature target", target)?;
        let grad = Buffer::with_len::<f32>(ctx, "feature grad_render", render.len())?;
        let out = Buffer::with_len::<f32>(ctx, "feature loss out", 2)?;
        let mut rec = Recorder::new(ctx)?;
        rec.fill(&grad, 0x7FC0_0000, None)?; // NaN: an unwritten element shows
        rec.fill(&out, 0x7FC0_0000, None)?;
        if let Some(d) = &gpu_decoder {
            rec.fill(&d.grads, 0x7FC0_0000, None)?;
        }
        if let Some((decoded, grad_decoded, _)) = &scratch.decoded {
            rec.fill(decoded, 0x7FC0_0000, None)?;
            rec.fill(grad_decoded, 0x7FC0_0000, None)?;
        }
        rec.fill(&scratch.grad_resized, 0x7FC0_0000, None)?;
        self.record(&mut rec, &r, &t, config, gpu_decoder.as_ref(), &scratch, &grad, &out)?;
        rec.submit_and_wait()?;
        let o = out.download::<f32>(2)?;
        let (grad_weight, grad_bias) = match &gpu_decoder {
            Some(d) => d.download_grads()?,
            None => (Vec::new(), Vec::new()),
        };
        let output = FeatureLossOutput {
            loss: o[0],
            raw: o[1],
            grad_render: grad.download(render.len())?,
            grad_weight,
            grad_bias,
        };
        Ok(([o[0], o[1]], output))
    }
}
