//! `FeatureDecoder`: Feature 3DGS's 1×1 feature decoder (speed-up mode) on the GPU: a
//! per-pixel linear map from the `C` rendered channels to the target's `K`
//! (glsl/feature_decode.comp), its backward to the rendered features
//! (glsl/feature_decode_backward.comp) and to its own weight and bias, reduced over the pixels
//! in a fixed order (glsl/feature_decode_grad_{partial,reduce}.comp: deterministic, no atomics).
//!
//! The weight `[K × C]` and bias `[K]` live in **one** parameter buffer `[W | b]`
//! ([`GpuFeatureDecoder::params`]) with its gradient and Adam moments in the same layout, so
//! one [`Adam`] step (lr [`DECODER_LR`]) trains both. Semantics:
//! [`crate::reference::feature_loss::decode`] / `decode_backward`.

use std::sync::Arc;

use super::{check_capacity, check_len, groups_1d, Adam, AdamStep};
use crate::error::{Error, Result};
use crate::rng::SplitMix64;
use crate::shaders::{self, spec};
use crate::vk::{Buffer, Context, Pass, Recorder};

const WANTED_WG: u32 = 128;
/// The parameter reduction cuts the pixels into at most this many chunks.
const MAX_CHUNKS: u32 = 256;
/// ... each at least this long.
const MIN_CHUNK: u32 = 256;

/// Feature 3DGS's learning rate for the decoder.
pub const DECODER_LR: f32 = 1e-4;

/// Decoder parameters on the host: `weight[k·C + c]` (`K × C`, row-major) and `bias[k]`.
#[derive(Clone, Debug, PartialEq)]
pub struct FeatureDecoderParams {
    pub in_channels: u32,
    pub out_channels: u32,
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
}

impl FeatureDecoderParams {
    /// Initialised as torch's `nn.Conv2d(C, K, 1)` does (kaiming-uniform with `a = √5`, which
    /// for a 1×1 kernel is `U(−1/√C, 1/√C)` for the weight and the same for the bias), from
    /// `seed` (splitmix64, weight values first, row-major, then the bias).
    pub fn kaiming_uniform(in_channels: u32, out_channels: u32, seed: u64) -> Result<Self> {
        check_channels(in_channels, out_channels)?;
        let bound = 1.0 / f64::from(in_channels).sqrt();
        let mut rng = SplitMix64(seed);
        let mut draw = move || ((2.0 * rng.next_f64() - 1.0) * bound) as f32;
        let weight = (0..in_channels as usize * out_channels as usize).map(|_| draw()).collect();
        let bias = (0..out_channels).map(|_| draw()).collect();
        Ok(Self { in_channels, out_channels, weight, bias })
    }

    /// Parameters from the flat `[W | b]` layout.
    pub fn from_flat(in_channels: u32, out_channels: u32, flat: &[f32]) -> Result<Self> {
        check_channels(in_channels, out_channels)?;
        let nw = in_channels as usize * out_channels as usize;
        if flat.len() != nw + out_channels as usize {
            return Err(Error::InvalidArgument(format!(
                "decoder {in_channels}→{out_channels} has {} parameters, {} given",
                nw + out_channels as usize,
                flat.len()
            )));
        }
        Ok(Self { in_channels, out_channels, weight: flat[..nw].to_vec(), bias: flat[nw..].to_vec() })
    }

    /// `[W | b]`, the GPU layout.
    pub fn flat(&self) -> Vec<f32> {
        let mut v = self.weight.clone();
        v.extend_from_slice(&self.bias);
        v
    }

    /// Number of parameters, `K·C + K`.
    pub fn len(&self) -> usize {
        self.weight.len() + self.bias.len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn check(&self) -> Result<()> {
        check_channels(self.in_channels, self.out_channels)?;
        if self.weight.len() != self.in_channels as usize * self.out_channels as usize
            || self.bias.len() != self.out_channels as usize
        {
            return Err(Error::InvalidArgument(format!(
                "decoder {}→{}: weight of {} and bias of {} values",
                self.in_channels,
                self.out_channels,
                self.weight.len(),
                self.bias.len()
            )));
        }
        Ok(())
    }
}

fn check_channels(in_channels: u32, out_channels: u32) -> Result<()> {
    if in_channels == 0 || out_channels == 0 {
        return Err(Error::InvalidArgument(format!("decoder {in_channels}→{out_channels}: channels must be ≥ 1")));
    }
    check_len("decoder parameters", (in_channels as usize + 1) * out_channels as usize)?;
    Ok(())
}

/// A decoder on the GPU: parameters `[W | b]`, their gradient (written by
/// [`FeatureDecoder::record_backward`], overwritten each time) and both Adam moments.
pub struct GpuFeatureDecoder {
    pub in_channels: u32,
    pub out_channels: u32,
    pub params: Buffer,
    pub grads: Buffer,
    pub exp_avg: Buffer,
    pub exp_avg_sq: Buffer,
}

impl GpuFeatureDecoder {
    /// Uploads `params`; gradient and moments start at zero.
    pub fn upload(ctx: &Arc<Context>, params: &FeatureDecoderParams) -> Result<Self> {
        params.check()?;
        let n = params.len();
        Ok(Self {
            in_channels: params.in_channels,
            out_channels: params.out_channels,
            params: Buffer::from_slice(ctx, "decoder params", &params.flat())?,
            grads: Buffer::from_slice(ctx, "decoder grads", &vec![0.0f32; n])?,
            exp_avg: Buffer::from_slice(ctx, "decoder exp_avg", &vec![0.0f32; n])?,
            exp_avg_sq: Buffer::from_slice(ctx, "decoder exp_avg_sq", &vec![0.0f32; n])?,
        })
    }

    /// `K·C + K`.
    pub fn param_count(&self) -> u32 {
        (self.in_channels + 1) * self.out_channels
    }

    /// The current parameters.
    pub fn download(&self) -> Result<FeatureDecoderParams> {
        let flat = self.params.download::<f32>(self.param_count() as usize)?;
        FeatureDecoderParams::from_flat(self.in_channels, self.out_channels, &flat)
    }

    /// The last gradient, as `(dW [K × C], db [K])`.
    pub fn download_grads(&self) -> Result<(Vec<f32>, Vec<f32>)> {
        let flat = self.grads.download::<f32>(self.param_count() as usize)?;
        let nw = (self.in_channels * self.out_channels) as usize;
        Ok((flat[..nw].to_vec(), flat[nw..].to_vec()))
    }

    /// Records one Adam step of weight and bias with the last gradient (`step.lr`: usually
    /// [`DECODER_LR`]).
    pub fn record_adam<'a>(&'a self, rec: &mut Recorder<'a>, adam: &'a Adam, step: AdamStep) -> Result<()> {
        adam.record(rec, &self.params, &self.grads, &self.exp_avg, &self.exp_avg_sq, self.param_count(), step)
    }
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct MapPush {
    pixels: u32,
    in_channels: u32,
    out_channels: u32,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct GradPush {
    pixels: u32,
    in_channels: u32,
    out_channels: u32,
    chunk_len: u32,
    num_chunks: u32,
}

/// The parameter-gradient partial sums of one decoder at one pixel count.
pub struct DecoderScratch {
    pixels: u32,
    in_channels: u32,
    out_channels: u32,
    chunk_len: u32,
    num_chunks: u32,
    partials: Buffer,
}

impl DecoderScratch {
    /// Bytes of device memory held.
    pub fn bytes(&self) -> u64 {
        self.partials.size()
    }
}

crate::bindings! {
    /// glsl/train/feature_decode.comp.
    struct DecodeBindings {
        features: "Features",
        params: "Params",
        decoded: "Decoded",
    }
}

crate::bindings! {
    /// glsl/train/feature_decode_backward.comp.
    struct DecodeBackwardBindings {
        grad_decoded: "GradDecoded",
        params: "Params",
        grad_features: "GradFeatures",
    }
}

crate::bindings! {
    /// glsl/train/feature_decode_grad_partial.comp.
    struct GradPartialBindings {
        features: "Features",
        grad_decoded: "GradDecoded",
        partials: "Partials",
    }
}

crate::bindings! {
    /// glsl/train/feature_decode_grad_reduce.comp.
    struct GradReduceBindings {
        partials: "Partials",
        grad_params: "GradParams",
    }
}

pub struct FeatureDecoder {
    forward: Pass<DecodeBindings<'static>>,
    backward: Pass<DecodeBackwardBindings<'static>>,
    grad_partial: Pass<GradPartialBindings<'static>>,
    grad_reduce: Pass<GradReduceBindings<'static>>,
    wg: u32,
}

impl FeatureDecoder {
    pub fn new(ctx: &Arc<Context>) -> Result<Self> {
        let wg = ctx.info().workgroup_size(WANTED_WG);
        let spec = [(spec::WORKGROUP, wg)];
        Ok(Self {
            forward: Pass::new(ctx, shaders::FEATURE_DECODE, &spec)?,
            backward: Pass::new(ctx, shaders::FEATURE_DECODE_BACKWARD, &spec)?,
            grad_partial: Pass::new(ctx, shaders::FEATURE_DECODE_GRAD_PARTIAL, &spec)?,
            grad_reduce: Pass::new(ctx, shaders::FEATURE_DECODE_GRAD_REDUCE, &spec)?,
            wg,
        })
    }

    /// Scratch for [`record_backward`](Self::record_backward) of `decoder` over `pixels` pixels.
    pub fn scratch(&self, ctx: &Arc<Context>, decoder: &GpuFeatureDecoder, pixels: u32) -> Result<DecoderScratch> {
        if pixels == 0 {
            return Err(Error::InvalidArgument("decoder over 0 pixels".into()));
        }
        let chunk_len = pixels.div_ceil(MAX_CHUNKS).max(MIN_CHUNK);
        let num_chunks = pixels.div_ceil(chunk_len);
        let n = check_len("decoder partials", decoder.param_count() as usize * num_chunks as usize)?;
        Ok(DecoderScratch {
            pixels,
            in_channels: decoder.in_channels,
            out_channels: decoder.out_channels,
            chunk_len,
            num_chunks,
            partials: Buffer::with_len::<f32>(ctx, "decoder partials", n as usize)?,
        })
    }

    fn groups(&self, n: u64) -> Result<[u32; 3]> {
        groups_1d(self.forward.context().info(), n.div_ceil(u64::from(self.wg)))
    }

    fn check_sizes(decoder: &GpuFeatureDecoder, pixels: u32) -> Result<(u32, u32)> {
        let inputs = check_len("decoder input", decoder.in_channels as usize * pixels as usize)?;
        let outputs = check_len("decoder output", decoder.out_channels as usize * pixels as usize)?;
        check_capacity("decoder params", &decoder.params, decoder.param_count())?;
        check_capacity("decoder grads", &decoder.grads, decoder.param_count())?;
        Ok((inputs, outputs))
    }

    /// Records `decoded [K × P] = W·features [C × P] + b`.
    pub fn record_forward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        decoder: &'a GpuFeatureDecoder,
        features: &'a Buffer,
        decoded: &'a Buffer,
        pixels: u32,
    ) -> Result<()> {
        let (inputs, outputs) = Self::check_sizes(decoder, pixels)?;
        check_capacity("decoder features", features, inputs)?;
        check_capacity("decoder decoded", decoded, outputs)?;
        if pixels == 0 {
            return Ok(());
        }
        let push = MapPush { pixels, in_channels: decoder.in_channels, out_channels: decoder.out_channels };
        let groups = self.groups(u64::from(outputs))?;
        let bindings = DecodeBindings { features, params: &decoder.params, decoded };
        rec.dispatch(&self.forward, &bindings, bytemuck::bytes_of(&push), groups)
    }

    /// Records the backward of [`record_forward`](Self::record_forward) given
    /// `grad_decoded = dL/d decoded [K × P]`: `grad_features [C × P]` and `decoder.grads`
    /// (`[dW | db]`, overwritten).
    #[allow(clippy::too_many_arguments)]
    pub fn record_backward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        decoder: &'a GpuFeatureDecoder,
        features: &'a Buffer,
        grad_decoded: &'a Buffer,
        grad_features: &'a Buffer,
        scratch: &'a DecoderScratch,
    ) -> Result<()> {
        let pixels = scratch.pixels;
        if (scratch.in_channels, scratch.out_channels) != (decoder.in_channels, decoder.out_channels) {
            return Err(Error::InvalidArgument(format!(
                "decoder scratch for {}→{}, decoder {}→{}",
                scratch.in_channels, scratch.out_channels, decoder.in_channels, decoder.out_channels
            )));
        }
        let (inputs, outputs) = Self::check_sizes(decoder, pixels)?;
        check_capacity("decoder features", features, inputs)?;
        check_capacity("decoder grad_decoded", grad_decoded, outputs)?;
        check_capacity("decoder grad_features", grad_features, inputs)?;
        let map = MapPush { pixels, in_channels: decoder.in_channels, out_channels: decoder.out_channels };
        let grad = GradPush {
            pixels,
            in_channels: decoder.in_channels,
            out_channels: decoder.out_channels,
            chunk_len: scratch.chunk_len,
            num_chunks: scratch.num_chunks,
        };
        let pairs = u64::from(decoder.param_count());
        let bindings = DecodeBackwardBindings { grad_decoded, params: &decoder.params, grad_features };
        rec.dispatch(&self.backward, &bindings, bytemuck::bytes_of(&map), self.groups(u64::from(inputs))?)?;
        rec.no_barrier_next(); // both only read grad_decoded; they write disjoint buffers
        let bindings = GradPartialBindings { features, grad_decoded, partials: &scratch.partials };
        let groups = self.groups(pairs * u64::from(scratch.num_chunks))?;
        rec.dispatch(&self.grad_partial, &bindings, bytemuck::bytes_of(&grad), groups)?;
        let bindings = GradReduceBindings { partials: &scratch.partials, grad_params: &decoder.grads };
        rec.dispatch(&self.grad_reduce, &bindings, bytemuck::bytes_of(&grad), self.groups(pairs)?)
    }
}
