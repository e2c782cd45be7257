//! `IdentityLoss`: Gaussian Grouping's identity loss on the GPU. The rendered identity image
//! `[D × H × W]` (channel-major, the renderer's feature buffer) goes through the 1×1 linear
//! classifier `D → K` (the [`FeatureDecoder`] passes: `logits = W·E + b` per pixel), then a
//! per-pixel softmax cross-entropy against the object-id mask (`u32` per pixel, each `< K`),
//! averaged over the pixels, divided by `ln K`, times λ. Outputs: the loss (`[λ·raw, raw]`, two
//! floats in a small buffer), `dL/d(rendered identity)` `[D × H × W]` and the classifier's
//! `[dW | db]` (in its gradient buffer).
//!
//! Passes: feature_decode (logits) → identity_cross_entropy (per-pixel loss and dL/dlogits,
//! per-workgroup partial sums) → feature_loss_reduce (fixed-order sum) and the decoder's
//! backward (dL/dE, and dW, db through per-chunk partials reduced in a fixed order). No float
//! atomics: the same inputs give bit-identical outputs run to run.
//!
//! **NaN:** a NaN or Inf logit, or a label `≥ K`, makes the loss NaN (the pass writes a NaN
//! term); [`super::finite_loss`] turns that into an error and [`IdentityLoss::run`] calls it.
//!
//! Semantics: [`crate::reference::identity_loss`].

use std::sync::Arc;

use super::feature_decoder::{DecoderScratch, FeatureDecoder, FeatureDecoderParams, GpuFeatureDecoder};
use super::{check_capacity, check_len, finite_loss, groups_1d, max_subgroups};
use crate::error::{Error, Result};
use crate::shaders::{self, spec};
use crate::vk::{Buffer, Context, Pass, Recorder};

const WANTED_WG: u32 = 128;
const REDUCE_WG: u32 = 64;
/// The most classes (object ids `0..K`) the loss takes: 8-bit masks.
pub const MAX_IDENTITY_CLASSES: u32 = 256;
/// Gaussian Grouping's learning rate for the classifier.
pub const CLASSIFIER_LR: f32 = 5e-4;

/// The classifier's parameters: the decoder's layout, `weight[k·D + d]` (`K × D`) and `bias[k]`.
pub type ClassifierParams = FeatureDecoderParams;
/// The classifier on the GPU (parameters, gradient and Adam moments: [`GpuFeatureDecoder`]).
pub type GpuClassifier = GpuFeatureDecoder;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct CrossEntropyPush {
    pixels: u32,
    classes: u32,
    grad_scale: f32,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub(super) struct ReducePush {
    pub num_partials: u32,
    pub lambda: f32,
    pub inv_count: f32,
}

crate::bindings! {
    /// glsl/train/identity_cross_entropy.comp.
    struct CrossEntropyBindings {
        logits: "Logits",
        labels: "Labels",
        grad_logits: "GradLogits",
        partials: "Partials",
    }
}

crate::bindings! {
    /// glsl/train/feature_loss_reduce.comp.
    pub(super) struct ReduceBindings {
        partials: "Partials",
        loss_out: "LossOut",
    }
}

/// Buffers for one classifier `D → K` over one pixel count.
pub struct IdentityLossScratch {
    pixels: u32,
    dim: u32,
    classes: u32,
    logits: Buffer,
    grad_logits: Buffer,
    partials: Buffer,
    num_partials: u32,
    decoder: DecoderScratch,
}

impl IdentityLossScratch {
    /// `(pixels, D, K)`.
    pub fn shape(&self) -> (u32, u32, u32) {
        (self.pixels, self.dim, self.classes)
    }

    /// The logits `[K × P]` of the last recorded loss.
    pub fn logits(&self) -> &Buffer {
        &self.logits
    }

    /// Bytes of device memory held.
    pub fn bytes(&self) -> u64 {
        self.logits.size() + self.grad_logits.size() + self.partials.size() + self.decoder.bytes()
    }
}

/// What [`IdentityLoss::run`] returns.
#[derive(Clone, Debug)]
pub struct IdentityLossOutput {
    /// `λ · raw`.
    pub loss: f32,
    pub raw: f32,
    /// `dL/d(rendered identity)`, `[D × P]`.
    pub grad_identity: Vec<f32>,
    /// `dL/dW` `[K × D]`, `dL/db` `[K]`.
    pub grad_weight: Vec<f32>,
    pub grad_bias: Vec<f32>,
}

pub struct IdentityLoss {
    cross_entropy: Pass<CrossEntropyBindings<'static>>,
    reduce: Pass<ReduceBindings<'static>>,
    decoder: FeatureDecoder,
    wg: u32,
}

impl IdentityLoss {
    pub fn new(ctx: &Arc<Context>) -> Result<Self> {
        let wg = ctx.info().workgroup_size(WANTED_WG);
        let reduce_wg = ctx.info().workgroup_size(REDUCE_WG);
        Ok(Self {
            cross_entropy: Pass::new(
                ctx,
                shaders::IDENTITY_CROSS_ENTROPY,
                &[(spec::WORKGROUP, wg), (spec::MAX_SUBGROUPS, max_subgroups(ctx.info(), wg))],
            )?,
            reduce: Pass::new(ctx, shaders::FEATURE_LOSS_REDUCE, &[(spec::WORKGROUP, reduce_wg)])?,
            decoder: FeatureDecoder::new(ctx)?,
            wg,
        })
    }

    /// The classifier's passes (its forward gives the logits for segmentation).
    pub fn classifier(&self) -> &FeatureDecoder {
        &self.decoder
    }

    /// Buffers for `classifier` over `pixels` pixels.
    pub fn scratch(&self, ctx: &Arc<Context>, classifier: &GpuClassifier, pixels: u32) -> Result<IdentityLossScratch> {
        let (dim, classes) = (classifier.in_channels, classifier.out_channels);
        check_classes(classes)?;
        if pixels == 0 {
            return Err(Error::InvalidArgument("identity loss over 0 pixels".into()));
        }
        let n = check_len("identity logits", classes as usize * pixels as usize)?;
        check_len("identity render", dim as usize * pixels as usize)?;
        let num_partials = pixels.div_ceil(self.wg);
        Ok(IdentityLossScratch {
            pixels,
            dim,
            classes,
            logits: Buffer::with_len::<f32>(ctx, "identity logits", n as usize)?,
            grad_logits: Buffer::with_len::<f32>(ctx, "identity dL/dlogits", n as usize)?,
            partials: Buffer::with_len::<f32>(ctx, "identity loss partials", num_partials as usize)?,
            num_partials,
            decoder: self.decoder.scratch(ctx, classifier, pixels)?,
        })
    }

    /// Records the loss of `identity` `[D × P]` against `labels` `[P]` through `classifier`
    /// (sizes from `scratch`): `loss_out` = `[λ·raw, raw]`, `grad_identity` = dL/dE (every
    /// element written) and `classifier.grads` = `[dW | db]` (overwritten).
    #[allow(clippy::too_many_arguments)]
    pub fn record<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        identity: &'a Buffer,
        labels: &'a Buffer,
        classifier: &'a GpuClassifier,
        lambda: f32,
        scratch: &'a IdentityLossScratch,
        grad_identity: &'a Buffer,
        loss_out: &'a Buffer,
    ) -> Result<()> {
        let (pixels, dim, classes) = scratch.shape();
        if (classifier.in_channels, classifier.out_channels) != (dim, classes) {
            return Err(Error::InvalidArgument(format!(
                "identity loss scratch for a {dim}→{classes} classifier, given {}→{}",
                classifier.in_channels, classifier.out_channels
            )));
        }
        if !(lambda.is_finite() && lambda >= 0.0) {
            return Err(Error::InvalidArgument(format!("identity loss weight λ = {lambda}")));
        }
        check_capacity("identity labels", labels, pixels)?;
        check_capacity("identity loss output", loss_out, 2)?;
        let inv_count = (1.0 / (f64::from(pixels) * f64::from(classes).ln())) as f32;
        self.decoder.record_forward(rec, classifier, identity, &scratch.logits, pixels)?;
        let push = CrossEntropyPush { pixels, classes, grad_scale: lambda * inv_count };
        let info = self.cross_entropy.pipeline().context().info();
        let bindings = CrossEntropyBindings {
            logits: &scratch.logits,
            labels,
            grad_logits: &scratch.grad_logits,
            partials: &scratch.partials,
        };
        rec.dispatch(
            &self.cross_entropy,
            &bindings,
            bytemuck::bytes_of(&push),
            groups_1d(info, u64::from(scratch.num_partials))?,
        )?;
        let reduce = ReducePush { num_partials: scratch.num_partials, lambda, inv_count };
        let bindings = ReduceBindings { partials: &scratch.partials, loss_out };
        rec.dispatch(&self.reduce, &bindings, bytemuck::bytes_of(&reduce), [1, 1, 1])?;
        rec.no_barrier_next(); // the classifier's backward reads grad_logits, written before the reduction
        self.decoder.record_backward(rec, classifier, identity, &scratch.grad_logits, grad_identity, &scratch.decoder)
    }

    /// Uploads everything, computes on the GPU (outputs poisoned with NaN first) and returns
    /// the loss and gradients; `Err` if the loss is not finite.
    pub fn run(
        &self,
        ctx: &Arc<Context>,
        identity: &[f32],
        labels: &[u32],
        classifier: &ClassifierParams,
        lambda: f32,
    ) -> Result<IdentityLossOutput> {
        let (loss_out, out) = self.run_unchecked(ctx, identity, labels, classifier, lambda)?;
        let (loss, raw) = finite_loss(&loss_out).map_err(|_| {
            Error::InvalidArgument(format!(
                "identity loss is {} (raw {}): the rendered identity or the classifier holds NaN or Inf, or a label \
                 is ≥ K",
                loss_out[0], loss_out[1]
            ))
        })?;
        Ok(IdentityLossOutput { loss, raw, ..out })
    }

    /// [`run`](Self::run) without the finiteness check: the two loss floats as the GPU wrote
    /// them and the outputs.
    pub fn run_unchecked(
        &self,
        ctx: &Arc<Context>,
        identity: &[f32],
        labels: &[u32],
        classifier: &ClassifierParams,
        lambda: f32,
    ) -> Result<([f32; 2], IdentityLossOutput)> {
        let pixels = check_len("identity labels", labels.len())?;
        if identity.len() != classifier.in_channels as usize * labels.len() {
            return Err(Error::InvalidArgument(format!(
                "identity loss: {} values for a {}-dimensional render of {pixels} pixels",
                identity.len(),
                classifier.in_channels
            )));
        }
        let gpu = GpuClassifier::upload(ctx, classifier)?;
        let scratch = self.scratch(ctx, &gpu, pixels)?;
        let e = Buffer::from_slice(ctx, "identity render", identity)?;
        let y = Buffer::from_slice(ctx, "identity labels", labels)?;
        let grad = Buffer::with_len::<f32>(ctx, "identity dL/dE", identity.len())?;
        let out = Buffer::with_len::<f32>(ctx, "identity loss out", 2)?;
        let mut rec = Recorder::new(ctx)?;
        for b in [&grad, &out, &gpu.grads, &scratch.logits, &scratch.grad_logits, &scratch.partials] {
            rec.fill(b, 0x7FC0_0000, None)?; // NaN: an unwritten element shows
        }
        self.record(&mut rec, &e, &y, &gpu, lambda, &scratch, &grad, &out)?;
        rec.submit_and_wait()?;
        let o = out.download::<f32>(2)?;
        let (grad_weight, grad_bias) = gpu.download_grads()?;
        let output = IdentityLossOutput {
            loss: o[0],
            raw: o[1],
            grad_identity: grad.download(identity.len())?,
            grad_weight,
            grad_bias,
        };
        Ok(([o[0], o[1]], output))
    }
}

/// `K` must be `2..=`[`MAX_IDENTITY_CLASSES`] (`ln K > 0`).
pub fn check_classes(classes: u32) -> Result<()> {
    if !(2..=MAX_IDENTITY_CLASSES).contains(&classes) {
        return Err(Error::InvalidArgument(format!(
            "identity classifier of {classes} classes: K must be 2..={MAX_IDENTITY_CLASSES}"
        )));
    }
    Ok(())
}
