//! What a frame leaves for its caller: [`RenderOutputs`] (the images, read back), [`GpuProjection`]
//! (the per-Gaussian projection, downloaded for tests and tools), [`SurfelFrameBuffers`] (a
//! surfel frame's maps left on the GPU), and the renderer calls that read them. Saving images is
//! `io`'s (`io::save_render`); comparing with the reference is the reference's
//! (`reference::gaussians_from_gpu`).

use super::buffers::{FrameBuffers, PixelBuffers};
use super::frame::{Frame, CHANNELS};
use super::kind::{self, KindSpec};
use super::Renderer;
use crate::error::{Error, Result};
use crate::scene::{CullReason, SplatKind};
use crate::vk::Buffer;

/// A rendered frame, row-major (`index = y · width + x`), as the reference's `ReferenceImage`
/// but in f32 (`io::save_render` writes it: EXR with every channel, or PNG).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RenderOutputs {
    pub width: u32,
    pub height: u32,
    /// Interleaved RGB, `3 · width · height` values: `Σ cᵢ wᵢ + T_final · background`.
    pub rgb: Vec<f32>,
    /// `1 − T_final`.
    pub alpha: Vec<f32>,
    /// Expected depth normalised by the accumulated weight, `Σ wᵢ zᵢ / Σ wᵢ` (0 where nothing
    /// contributed), like the reference.
    pub depth: Vec<f32>,
    /// Depth of the Gaussian after which the transmittance first drops below 0.5 (0 if never).
    pub median_depth: Vec<f32>,
    /// Inria's `n_contrib`: tile-list position + 1 of the last Gaussian blended (0 if none).
    pub n_contrib: Vec<u32>,
    /// Transmittance after the last contribution.
    pub final_t: Vec<f32>,
    /// What was rendered; the fields below are filled for `Surfel2d` frames only (empty for
    /// 3DGS).
    pub kind: SplatKind,
    /// 2DGS: rendered normal `Σ w n`, camera frame, not normalised, interleaved xyz
    /// (`3 · width · height`).
    pub normal: Vec<f32>,
    /// 2DGS: depth distortion `Σᵢ Σ_{j<i} wᵢ wⱼ (mᵢ − mⱼ)²` (see `reference::render2dgs`).
    pub distortion: Vec<f32>,
    /// 2DGS: list position + 1 of the median-depth contributor (0 if none).
    pub median_contrib: Vec<u32>,
    /// 2DGS: final per-pixel sums for a backward, `(Σw, Σw(m − m₀), Σw(m − m₀)², m₀)` with m₀
    /// the first contributor's NDC-like depth, `4 · width · height`.
    pub surfel_state: Vec<f32>,
    /// Frames rendered with features ([`Renderer::render_features`]): their channel count and
    /// the image, `[C × width × height]` channel-major (`c · W · H + y · W + x`); else 0 and empty.
    pub feature_channels: u32,
    pub features: Vec<f32>,
    /// Number of (tile, Gaussian) intersections of the frame.
    pub num_intersections: u32,
    /// GPU time of the frame's two submissions in milliseconds (0 without timestamps).
    pub gpu_ms: f64,
    /// GPU milliseconds of each of [`STAGES`](super::STAGES) (0 without timestamps).
    pub stage_ms: Vec<(&'static str, f64)>,
}

impl RenderOutputs {
    /// Row-major index of pixel `(x, y)`.
    pub fn index(&self, x: u32, y: u32) -> usize {
        y as usize * self.width as usize + x as usize
    }

    /// RGB of pixel `(x, y)`.
    pub fn rgb_at(&self, x: u32, y: u32) -> [f32; 3] {
        let i = 3 * self.index(x, y);
        [self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]]
    }

    pub(super) fn empty(width: u32, height: u32) -> Self {
        Self { width, height, ..Self::default() }
    }
}

/// The per-Gaussian outputs of the projection stage (project + sh_color), downloaded for tests
/// and tools. A culled Gaussian has zeros everywhere and a nonzero `cull_reasons` entry.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GpuProjection {
    pub depths: Vec<f32>,
    pub means2d: Vec<[f32; 2]>,
    /// Inverse 2D covariance `(a, b, c)` = `[[a, b], [b, c]]`.
    pub conics: Vec<[f32; 3]>,
    pub opacities: Vec<f32>,
    pub radii: Vec<u32>,
    /// `[min_x, min_y, max_x, max_y]`, tiles `[min, max)`.
    pub tile_rects: Vec<[u32; 4]>,
    pub tiles_touched: Vec<u32>,
    /// Sub-ulp position of the exact depth around `depths[i]` (16 bits, 0x8000 = exactly on
    /// it): the low half of the depth sort key, which orders f32 depth ties like the f64 depth.
    pub depth_keys_lo: Vec<u32>,
    pub colors: Vec<[f32; 3]>,
    /// Bit c set where colour channel c was clamped at 0.
    pub clamped: Vec<u32>,
    /// 0 visible, else 1 + the index of the [`CullReason`] (non-finite, near plane,
    /// degenerate covariance, outside the image).
    pub cull_reasons: Vec<u32>,
    /// What was projected. For `Surfel2d`, `conics` is empty and the two fields below hold the
    /// surfel records (`means2d` is the 3σ box centre).
    pub kind: SplatKind,
    /// The camera model the frame was projected with.
    pub camera_model: crate::camera::CameraModel,
    /// 2DGS: camera-frame unit normals facing the camera.
    pub normals: Vec<[f32; 3]>,
    /// 2DGS: rows `Tu, Tv, Tw` of the ray-splat transform, row-major (`transforms` buffer).
    pub transforms: Vec<[f32; 9]>,
}

impl GpuProjection {
    pub fn len(&self) -> usize {
        self.depths.len()
    }

    pub fn is_empty(&self) -> bool {
        self.depths.is_empty()
    }

    pub fn visible(&self, i: usize) -> bool {
        self.cull_reasons[i] == 0 && self.tiles_touched[i] > 0
    }

    /// Why Gaussian `i` was culled (`None` if visible; an unknown code reads as non-finite).
    pub fn cull_reason(&self, i: usize) -> Option<CullReason> {
        match self.cull_reasons[i] {
            0 => None,
            2 => Some(CullReason::NearPlane),
            3 => Some(CullReason::DegenerateCovariance),
            4 => Some(CullReason::OutsideImage),
            _ => Some(CullReason::NonFinite),
        }
    }

    /// The depth the GPU sorted by, as one f64: `depths[i]` plus the sub-ulp residual of the
    /// low key (so ties in f32 order as on the GPU).
    pub fn sort_depth(&self, i: usize) -> f64 {
        let z = self.depths[i];
        let ulp = f64::from(f32::from_bits(z.to_bits() & 0x7f80_0000)) * f64::from(f32::EPSILON);
        f64::from(z) + ((f64::from(self.depth_keys_lo[i]) + 0.5) / 65536.0 - 0.5) * ulp
    }
}

/// The last surfel frame's per-pixel maps on the GPU: [`Renderer::surfel_frame_buffers`].
#[derive(Clone, Copy)]
pub struct SurfelFrameBuffers<'a> {
    pub normal_distortion: &'a Buffer,
    pub depth: &'a Buffer,
    pub median_depth: &'a Buffer,
    pub alpha: &'a Buffer,
}

/// The outputs of `frame` from the readbacks its raster submission filled: the six every
/// kind has, then the kind's own.
pub(super) fn read_outputs(frames: &FrameBuffers, frame: &Frame) -> Result<RenderOutputs> {
    let px = frames.pixels().ok_or_else(|| Error::InvalidArgument("buffers not prepared".into()))?;
    let bytes = px.readback.mapped()?;
    let p = frame.pixels() as usize * 4;
    let mut at = 0;
    let mut take = |len: usize| {
        let s = &bytes[at..at + len];
        at += len;
        s
    };
    let rgb: Vec<f32> = bytemuck::pod_collect_to_vec(take(p * CHANNELS as usize));
    let alpha = bytemuck::pod_collect_to_vec(take(p));
    let depth = bytemuck::pod_collect_to_vec(take(p));
    let median_depth = bytemuck::pod_collect_to_vec(take(p));
    let n_contrib = bytemuck::pod_collect_to_vec(take(p));
    let final_t = bytemuck::pod_collect_to_vec(take(p));
    let mut out = RenderOutputs {
        width: frame.width,
        height: frame.height,
        rgb,
        alpha,
        depth,
        median_depth,
        n_contrib,
        final_t,
        kind: frame.kind,
        ..RenderOutputs::default()
    };
    if KindSpec::of(frame.kind).pixel_outputs.is_some() {
        let extra = px.extra.as_ref().ok_or_else(|| Error::InvalidArgument("buffers not prepared".into()))?;
        kind::read_pixel_extras(frame.kind, extra.readback.mapped()?, p, &mut out);
    }
    Ok(out)
}

impl Renderer {
    /// The interleaved RGB (`3 · width · height` f32, as `RenderOutputs::rgb`) of the last
    /// frame [`render`](Self::render) or [`render_on_gpu`](Self::render_on_gpu) drew (a frame
    /// recorded with [`record_frame`](Self::record_frame) wrote its colour to the caller's
    /// buffer instead: this one then holds an older frame).
    pub fn color_buffer(&self) -> Result<&Buffer> {
        match (&self.frames.last_raster, self.frames.pixels()) {
            (Some(_), Some(px)) => Ok(&px.color),
            _ => Err(Error::InvalidArgument("color_buffer: no rendered frame".into())),
        }
    }

    /// The last frame's expected depth and alpha on the GPU (`[P]` f32 each, as
    /// `RenderOutputs::depth` and `alpha`), for losses that read them without a download (the
    /// training step's depth priors).
    pub fn depth_alpha_buffers(&self) -> Result<(&Buffer, &Buffer)> {
        match (&self.frames.last_raster, self.frames.pixels()) {
            (Some(_), Some(px)) => Ok((&px.depth, &px.alpha)),
            _ => Err(Error::InvalidArgument("depth_alpha_buffers: no rendered frame".into())),
        }
    }

    /// The buffer the frame's (tile, Gaussian) intersection count is written to (one u32,
    /// host-visible), for passes that read it on the GPU (the training step's gate).
    pub(crate) fn intersection_count_buffer(&self) -> &Buffer {
        &self.frames.count
    }

    /// The last surfel frame's maps on the GPU, for losses that read them without a download
    /// (the 2DGS training step): `[P×4]` Σwn + distortion, expected depth, median depth and
    /// alpha (`[P]` each), `P = width · height` of that frame.
    pub fn surfel_frame_buffers(&self) -> Result<SurfelFrameBuffers<'_>> {
        match (&self.frames.last_raster, self.frames.pixels(), self.frames.last_kind) {
            (Some(_), Some(px), SplatKind::Surfel2d) => match px.extra.as_ref().and_then(|e| e.buffers.first()) {
                Some(normal_distortion) => Ok(surfel_maps(px, normal_distortion)),
                None => Err(Error::InvalidArgument("surfel_frame_buffers: no surfel outputs".into())),
            },
            _ => Err(Error::InvalidArgument("surfel_frame_buffers: no rendered surfel frame".into())),
        }
    }

    /// The per-Gaussian projection outputs of the last frame (`render` or `project`).
    pub fn download_projection(&self) -> Result<GpuProjection> {
        let (Some(n), Some(g)) = (self.frames.last_n, self.frames.gaussians()) else {
            return Err(Error::InvalidArgument("download_projection: no frame has been rendered yet".into()));
        };
        let n = n as usize;
        let f32s = |b: &Buffer, k: usize| b.download::<f32>(k * n);
        let u32s = |b: &Buffer, k: usize| b.download::<u32>(k * n);
        let means2d = f32s(&g.means2d, 2)?;
        let conic_opacity = f32s(&g.conic_opacity, 4)?;
        let rects = u32s(&g.tile_rects, 4)?;
        let features = f32s(&g.features, CHANNELS as usize)?;
        let kind = self.frames.last_kind;
        let xyz: Vec<[f32; 3]> = conic_opacity.chunks_exact(4).map(|c| [c[0], c[1], c[2]]).collect();
        let (conics, normals, transforms) = kind::split_projection(kind, xyz, g.splat_extra.as_ref(), n)?;
        Ok(GpuProjection {
            depths: f32s(&g.depths, 1)?,
            means2d: means2d.chunks_exact(2).map(|c| [c[0], c[1]]).collect(),
            conics,
            opacities: conic_opacity.chunks_exact(4).map(|c| c[3]).collect(),
            radii: u32s(&g.radii, 1)?,
            tile_rects: rects.chunks_exact(4).map(|c| [c[0], c[1], c[2], c[3]]).collect(),
            tiles_touched: u32s(&g.tiles_touched, 1)?,
            depth_keys_lo: u32s(&g.depth_keys_lo, 1)?,
            colors: features.chunks_exact(CHANNELS as usize).map(|c| [c[0], c[1], c[2]]).collect(),
            clamped: u32s(&g.clamped_mask, 1)?,
            cull_reasons: u32s(&g.cull_reasons, 1)?,
            kind,
            camera_model: self.frames.last_camera_model,
            normals,
            transforms,
        })
    }
}

fn surfel_maps<'a>(px: &'a PixelBuffers, normal_distortion: &'a Buffer) -> SurfelFrameBuffers<'a> {
    SurfelFrameBuffers { normal_distortion, depth: &px.depth, median_depth: &px.median_depth, alpha: &px.alpha }
}
