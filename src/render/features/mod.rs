//! N-channel feature splatting: any number of channels per splat (1 ..= [`MAX_FEATURE_CHANNELS`])
//! blended with the frame's own sorted intersections and weights, forward and backward, for
//! both splat kinds (gsplat's `rasterization` with arbitrary channels; Feature 3DGS).
//!
//! Forward ([`Renderer::render_features`], `forward.rs`): after the colour blend, one pass per
//! chunk of at most [`Renderer::feature_chunk`] channels (glsl/render/blend_features.comp,
//! blend_2dgs_features.comp: the colour blend's code with the chunk in place of the colour),
//! all in the frame's raster submission and over the same sort. The chunk bounds what an
//! invocation keeps per pixel and what a batch stages in shared memory, so every device fits
//! (lavapipe's CPU shape blends 32 pixels per invocation: 8 channels there, 32 on a GPU).
//! Output: `[C × H × W]` f32, channel-major, `F_c = Σ f_c w + T_final · background_c`.
//!
//! Backward ([`Renderer::backward_with_features`], `backward.rs`): per chunk the kind's blend
//! backward with the chunk in place of the colour (glsl/backward/blend_features_backward*.comp:
//! the same T recovery and evaluation) writes per-splat records (dL/d the screen-space parameters
//! through alpha and dL/d the chunk's features; float atomics, the CAS loop, or per-intersection
//! partials reduced in a fixed order), then glsl/backward/feature_records.comp adds their screen
//! part to the splat's own record, before sh_backward and project_backward map it to the
//! parameters: the features' loss moves opacity, means and covariance exactly as colour does, and
//! the densification statistics see it (absgrad does not: it stays the colour's). The
//! deterministic mode stays bit-identical.
//!
//! The kind supplies the passes and the record and staging sizes (`kind.rs`); [`FeatureState`]
//! holds the pipelines (by kind and chunk) and buffers.

mod backward;
mod forward;

use super::bindings::{BackwardReduceBindings, FeatureRecordsBindings};
use super::kind::{FeatureBackwardPasses, FeatureBlendPass};
use super::{BackwardOptions, GpuGradients, GpuScene, PixelGradients, RenderOptions, RenderOutputs, Renderer};
use crate::camera::Camera;
use crate::error::{Error, Result};
use crate::render::frame::TILE_SIZE;
use crate::scene::SplatKind;
use crate::vk::{Buffer, Pass, MAX_FEATURE_CHUNK};

/// Most channels one frame may blend (the bound; chunks keep each pass small).
pub const MAX_FEATURE_CHANNELS: u32 = 512;
/// Most floats one invocation keeps per per-pixel array (pixels per invocation × chunk). The
/// driver unrolls the per-pixel and per-channel loops of the specialised pass, so the array lives
/// in registers: on lavapipe (Mesa 22.3, CPU shape of 32 pixels per invocation) a 32-channel
/// chunk (1024 floats) took minutes to compile at its first dispatch (past the 300 s fence
/// timeout on a loaded machine), 8 channels (256 floats) about 15 s; a 33-channel chunk (4224
/// bytes per array) also came out wrong in thousands of pixels. A GPU (one pixel per
/// invocation) still gets 32-channel chunks.
const MAX_PIXEL_ARRAY_FLOATS: u32 = 256;

/// Per-splat features to blend with a frame.
#[derive(Clone, Copy)]
pub struct FeatureInput<'a> {
    /// `[N × channels]` f32, row-major per splat (the layout of the `features` attribute,
    /// [`crate::attributes::AttributeSpec::features`]).
    pub features: &'a Buffer,
    pub channels: u32,
    /// Composited behind the splats, one value per channel; empty: 0 for every channel.
    pub background: &'a [f32],
}

impl<'a> FeatureInput<'a> {
    /// The scene's `features` attribute over a zero background.
    pub fn of_scene(scene: &'a GpuScene) -> Result<Self> {
        let (spec, buffer) = scene
            .attributes()
            .find(|(a, _)| a.name == crate::attributes::FEATURES)
            .ok_or_else(|| Error::InvalidArgument("the scene has no features attribute".into()))?;
        Ok(Self { features: buffer, channels: spec.width, background: &[] })
    }
}

/// The backward's feature inputs and output ([`Renderer::backward_with_features`]).
#[derive(Clone, Copy)]
pub struct FeatureGradients<'a> {
    /// The features the frame was rendered with (`[N × C]`, as [`FeatureInput::features`]).
    pub features: &'a Buffer,
    /// dL/d(rendered features), `[C × width × height]` channel-major (the forward's layout).
    pub pixels: &'a Buffer,
    /// Receives dL/d(features), `[N × C]` (overwritten).
    pub out: &'a Buffer,
}

/// Pipelines (by kind and chunk) and buffers of the feature passes, built on first use.
#[derive(Default)]
pub(super) struct FeatureState {
    /// Chunk asked for by [`Renderer::set_feature_chunk`] (`None`: the device's default).
    chunk_override: Option<u32>,
    forward: Vec<(SplatKind, u32, FeatureBlendPass)>,
    backward: Vec<(SplatKind, u32, FeatureBackwardPasses)>,
    reduce: Vec<(u32, Pass<BackwardReduceBindings<'static>>)>,
    records: Vec<(u32, Pass<FeatureRecordsBindings<'static>>)>,
    /// `[C × P]` output, its capacity in floats.
    out: Option<(u64, Buffer)>,
    readback: Option<(u64, Buffer)>,
    /// The last frame's per-channel background (`[C]`).
    background: Option<(u32, Buffer)>,
    /// The backward's per-splat records `[N × KF]` and deterministic partials `[M × KF]`.
    records_buf: Option<(u64, Buffer)>,
    partials: Option<(u64, Buffer)>,
    /// Channels of the last frame rendered with features (what the backward checks).
    pub(super) last_channels: Option<u32>,
}

impl Renderer {
    /// Channels per feature pass: [`set_feature_chunk`](Self::set_feature_chunk)'s, else the
    /// device profile's `feature_chunk` (32 on a GPU shape, 8 on lavapipe's CPU shape); never more than
    /// [`MAX_FEATURE_CHUNK`], nor than keeps an invocation's per-pixel arrays within 256 floats
    /// (forward and backward blends: pixels per invocation × chunk).
    pub fn feature_chunk(&self) -> u32 {
        let pixels = |wg: u32| (TILE_SIZE * TILE_SIZE).div_ceil(wg.max(1));
        let forward = pixels(self.shapes.blend_workgroup(self.ctx.info()));
        let backward = self.backward.blend_workgroup().map_or(1, pixels);
        let most = (MAX_PIXEL_ARRAY_FLOATS / forward.max(backward)).clamp(1, MAX_FEATURE_CHUNK);
        self.features.chunk_override.unwrap_or(self.shapes.profile.feature_chunk).clamp(1, most)
    }

    /// Sets the channels per feature pass (`None`: the device's default; at most
    /// [`MAX_FEATURE_CHUNK`]). The results do not depend on it (each channel is blended the same
    /// way in any chunk): tests compare chunked and unchunked frames.
    pub fn set_feature_chunk(&mut self, chunk: Option<u32>) {
        self.features.chunk_override = chunk.map(|c| c.clamp(1, MAX_FEATURE_CHUNK));
    }

    /// Renders `scene` as [`render`](Self::render) does, plus `features` (`C` channels per
    /// splat) blended with the same intersections and weights: [`RenderOutputs::features`]
    /// holds them, `[C × H × W]` channel-major.
    pub fn render_features(
        &mut self,
        scene: &GpuScene,
        camera: &Camera,
        options: &RenderOptions,
        features: &FeatureInput,
    ) -> Result<RenderOutputs> {
        self.render_frame(scene, camera, options, true, Some(features))
    }

    /// [`render_features`](Self::render_features) leaving every image on the GPU
    /// ([`color_buffer`](Self::color_buffer), [`feature_buffer`](Self::feature_buffer)).
    pub fn render_features_on_gpu(
        &mut self,
        scene: &GpuScene,
        camera: &Camera,
        options: &RenderOptions,
        features: &FeatureInput,
    ) -> Result<RenderOutputs> {
        self.render_frame(scene, camera, options, false, Some(features))
    }

    /// The `[C × width × height]` features of the last frame rendered with features.
    pub fn feature_buffer(&self) -> Result<&Buffer> {
        match (&self.frames.last_raster, self.features.last_channels, &self.features.out) {
            (Some(_), Some(_), Some((_, b))) => Ok(b),
            _ => Err(Error::InvalidArgument("feature_buffer: no frame was rendered with features".into())),
        }
    }

    /// [`backward`](Self::backward) of a frame rendered with features
    /// ([`render_features`](Self::render_features)), adding `features.pixels` (dL/d the rendered
    /// features) to the loss: the feature gradients go to `features.out`, and what they send
    /// through alpha to the same parameter gradients as the colour's.
    pub fn backward_with_features(
        &mut self,
        scene: &GpuScene,
        pixel_grads: &PixelGradients,
        features: &FeatureGradients,
        grads: &GpuGradients,
        options: &BackwardOptions,
    ) -> Result<f64> {
        self.backward_inner(scene, pixel_grads, Some(features), grads, options)
    }
}
