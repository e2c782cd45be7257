//! `Renderer`: records and runs the forward 3DGS or 2DGS frame (see the module docs of
//! [`crate::render`] for the pass sequence) and brings the images back.

use std::path::Path;
use std::sync::Arc;

use super::bindings::*;
use super::frame_params::FrameParams;
use super::gpu_scene::check_storage_range;
use super::{GpuScene, MemoryReport, MemoryScale};
use crate::camera::Camera;
use crate::error::{Error, Result};
use crate::io::{save_exr, save_png_rgb, save_png_rgba, ChannelImage};
use crate::kernels::{check_len, groups_1d, Gather, RadixSort, Scan, ScanKind, ScanScratch, SortScratch};
use crate::reference::{CullReason, ProjectedGaussian, ProjectedSurfel, ReferenceOptions};
use crate::scene::SplatKind;
use crate::shaders::{self, spec};
use crate::vk::{Buffer, Context, DeviceProfile, Memory, Pass, Recorder, Timings};

#[path = "backward.rs"]
mod backward;
#[path = "features.rs"]
mod features;
pub use backward::{
    BackwardMode, BackwardOptions, BlendBackwardShape, GpuGradients, HostPixelGradients, PixelGradients,
    BACKWARD_STAGES, SCREEN_GRADIENT_LEN, SURFEL_SCREEN_GRADIENT_LEN,
};
pub use features::{FeatureGradients, FeatureInput, MAX_FEATURE_CHANNELS};

/// Tile edge in pixels (Inria's BLOCK_X = BLOCK_Y = 16); the blend runs one workgroup per tile.
pub const TILE_SIZE: u32 = 16;
/// Feature channels blended per Gaussian (RGB). The blend pass takes it as a specialisation
/// constant; other channel counts are for later feature-field work.
const CHANNELS: u32 = 3;
/// Gaussians staged in shared memory per blend batch.
const BATCH: u32 = 256;
/// Workgroup size of the per-Gaussian and per-intersection passes.
const WANTED_WG: u32 = 128;
/// NaN bits used to poison buffers (`RenderOptions::poison`).
const POISON: u32 = 0x7FC0_0000;
/// Per-Gaussian buffers hold at most this many bytes per element (conic_opacity, tile_rects).
const MAX_GAUSSIAN_ELEMENT: u64 = 16;

/// The frame's stages in recording order, as timed in [`RenderOutputs::stage_ms`]: project,
/// SH colour, depth sort (two radix sorts and a gather), scan (gather of tiles_touched into
/// depth order and the exclusive scan: the binning count), emit (the binning itself), tile sort,
/// tile ranges, blend.
pub const STAGES: [&str; 8] =
    ["project", "sh_color", "depth_sort", "scan", "emit", "tile_sort", "tile_ranges", "blend"];

/// A frame prepared for recording into a caller's [`Recorder`] ([`Renderer::prepare_frame`]).
#[derive(Clone, Copy, Debug)]
pub struct FramePlan {
    frame: Frame,
    isect_capacity: u32,
    poison: bool,
}

impl FramePlan {
    pub fn width(&self) -> u32 {
        self.frame.width
    }
    pub fn height(&self) -> u32 {
        self.frame.height
    }
    /// Intersections the recorded frame has room for.
    pub fn isect_capacity(&self) -> u32 {
        self.isect_capacity
    }
}

/// What a frame recorded with [`Renderer::record_frame`] found, read after its submission.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FrameStatus {
    /// The frame's (tile, Gaussian) intersections (all of them, also past the capacity).
    pub num_intersections: u32,
    pub isect_capacity: u32,
    /// `num_intersections > isect_capacity`: intersections were dropped, the image is
    /// incomplete; prepare again with a capacity of at least `num_intersections`.
    pub overflowed: bool,
}

/// How to render a frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RenderOptions {
    /// Colour composited behind the Gaussians (`rgb + T_final · background`).
    pub background: [f32; 3],
    /// SH degree to evaluate; `None` or anything above the scene's degree uses the scene's.
    pub active_sh_degree: Option<u32>,
    /// Testing aid: fill every per-frame buffer with NaN bits (0x7FC00000) before the passes
    /// run, so any value a pass fails to write shows up in the outputs.
    pub poison: bool,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self { background: [0.0; 3], active_sh_degree: None, poison: false }
    }
}

/// A rendered frame, row-major (`index = y · width + x`), as [`crate::reference::ReferenceImage`]
/// but in f32.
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
    /// GPU milliseconds of each of [`STAGES`] (0 without timestamps).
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

    /// The EXR channels of the frame: R, G, B, A (= 1 − T_final), Z (expected depth), Zmed
    /// (median depth); for a 2DGS frame also N.x, N.y, N.z (rendered camera-frame normal) and
    /// distortion.
    pub fn to_channel_image(&self) -> ChannelImage {
        let rgb = |c: usize| self.rgb.iter().skip(c).step_by(3).copied().collect::<Vec<f32>>();
        let mut image = ChannelImage {
            width: self.width,
            height: self.height,
            channels: vec![
                ("R".into(), rgb(0)),
                ("G".into(), rgb(1)),
                ("B".into(), rgb(2)),
                ("A".into(), self.alpha.clone()),
                ("Z".into(), self.depth.clone()),
                ("Zmed".into(), self.median_depth.clone()),
            ],
        };
        if self.kind == SplatKind::Surfel2d {
            for (c, name) in ["N.x", "N.y", "N.z"].into_iter().enumerate() {
                image.channels.push((name.into(), self.normal.iter().skip(c).step_by(3).copied().collect()));
            }
            image.channels.push(("distortion".into(), self.distortion.clone()));
        }
        let p = self.width as usize * self.height as usize;
        if self.feature_channels > 0 && self.features.len() == self.feature_channels as usize * p {
            for (c, plane) in self.features.chunks_exact(p).enumerate() {
                image.channels.push((format!("feat.{c}"), plane.to_vec()));
            }
        }
        image
    }

    /// Writes the frame atomically: `.exr` with every channel of
    /// [`to_channel_image`](Self::to_channel_image), `.png` as 8-bit RGB (background
    /// composited).
    pub fn save(&self, path: impl AsRef<Path>) -> Result<()> {
        let path = path.as_ref();
        let ext = path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
        match ext.as_deref() {
            Some("exr") => save_exr(path, &self.to_channel_image()),
            Some("png") => save_png_rgb(path, self.width, self.height, &self.rgb),
            _ => Err(Error::InvalidArgument(format!(
                "{}: unknown image format (use .exr for all channels or .png for RGB)",
                path.display()
            ))),
        }
    }

    /// Writes the frame as an 8-bit PNG (atomically): RGB, or with `alpha` RGBA with A =
    /// 1 − T_final. The colour is the rendered one (background composited, clamped to [0, 1],
    /// no gamma); over the default black background that is premultiplied colour.
    pub fn save_png(&self, path: impl AsRef<Path>, alpha: bool) -> Result<()> {
        if !alpha {
            return save_png_rgb(path, self.width, self.height, &self.rgb);
        }
        let rgba: Vec<f32> =
            self.rgb.chunks_exact(3).zip(&self.alpha).flat_map(|(c, &a)| [c[0], c[1], c[2], a]).collect();
        save_png_rgba(path, self.width, self.height, &rgba)
    }

    fn empty(width: u32, height: u32) -> Self {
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

    /// A 2DGS projection as the reference's f64 records, so `reference::rasterize_surfels` can
    /// blend exactly what the GPU blends (depth = [`sort_depth`](Self::sort_depth)). The
    /// extent is not downloaded (0).
    pub fn to_reference_surfels(&self) -> Vec<ProjectedSurfel> {
        (0..self.len())
            .map(|i| {
                if !self.visible(i) || self.transforms.len() <= i {
                    return ProjectedSurfel::culled(self.cull_reason(i).unwrap_or(CullReason::NonFinite));
                }
                let t = self.transforms[i].map(f64::from);
                let r = self.tile_rects[i];
                ProjectedSurfel {
                    visible: true,
                    cull: None,
                    depth: self.sort_depth(i),
                    mean2d: self.means2d[i].map(f64::from),
                    transform: [[t[0], t[1], t[2]], [t[3], t[4], t[5]], [t[6], t[7], t[8]]],
                    normal: self.normals[i].map(f64::from),
                    extent: [0.0; 2],
                    radius: self.radii[i],
                    tile_rect: ([r[0], r[1]], [r[2], r[3]]),
                    tiles_touched: self.tiles_touched[i],
                    color: self.colors[i].map(f64::from),
                    clamped: [0, 1, 2].map(|ch| self.clamped[i] & (1 << ch) != 0),
                    opacity: f64::from(self.opacities[i]),
                }
            })
            .collect()
    }

    /// The same projection as the reference's f64 records, so `reference::rasterize` can blend
    /// exactly what the GPU blends (in the GPU's depth order: `depth` is
    /// [`sort_depth`](Self::sort_depth)). `cov2d` is recomputed as the inverse of the conic.
    pub fn to_reference(&self) -> Vec<ProjectedGaussian> {
        (0..self.len())
            .map(|i| {
                if !self.visible(i) {
                    return ProjectedGaussian::culled(self.cull_reason(i).unwrap_or(CullReason::NonFinite));
                }
                let [a, b, c] = self.conics[i].map(f64::from);
                let det = a * c - b * b;
                let r = self.tile_rects[i];
                let rgb = self.colors[i].map(f64::from);
                ProjectedGaussian {
                    visible: true,
                    cull: None,
                    depth: self.sort_depth(i),
                    mean2d: self.means2d[i].map(f64::from),
                    cov2d: [c / det, -b / det, a / det],
                    conic: [a, b, c],
                    radius: self.radii[i],
                    tile_rect: ([r[0], r[1]], [r[2], r[3]]),
                    tiles_touched: self.tiles_touched[i],
                    color: rgb,
                    clamped: [0, 1, 2].map(|ch| self.clamped[i] & (1 << ch) != 0),
                    opacity: f64::from(self.opacities[i]),
                }
            })
            .collect()
    }
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct EmitPush {
    n: u32,
    num_isect: u32,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct RangesPush {
    num_isect: u32,
    num_tiles: u32,
}

/// What one frame is: sizes derived from the scene, camera and options.
#[derive(Clone, Copy, Debug)]
struct Frame {
    n: u32,
    kind: SplatKind,
    width: u32,
    height: u32,
    tiles: [u32; 2],
}

impl Frame {
    fn num_tiles(&self) -> u32 {
        self.tiles[0] * self.tiles[1]
    }
    fn pixels(&self) -> u32 {
        self.width * self.height
    }
}

/// Per-Gaussian intermediates (DESIGN names) and the depth sort / scan scratch.
struct GaussianBuffers {
    capacity: u32,
    depths: Buffer,
    means2d: Buffer,
    conic_opacity: Buffer,
    radii: Buffer,
    tile_rects: Buffer,
    tiles_touched: Buffer,
    cull_reasons: Buffer,
    features: Buffer,
    clamped_mask: Buffer,
    depth_keys: Buffer,
    depth_keys_lo: Buffer,
    depth_keys_lo_sorted: Buffer,
    depth_keys_sorted: Buffer,
    depth_ids: Buffer,
    tiles_touched_sorted: Buffer,
    isect_offsets: Buffer,
    /// 2DGS only (allocated on the first surfel frame): `[N×9]` rows Tu, Tv, Tw of the
    /// ray-splat transform. For surfels `conic_opacity` holds (camera-frame normal, opacity).
    transforms: Option<Buffer>,
    sort: SortScratch,
    scan: ScanScratch,
}

impl GaussianBuffers {
    fn new(ctx: &Arc<Context>, sort: &RadixSort, scan: &Scan, capacity: u32) -> Result<Self> {
        let n = capacity.max(1) as usize;
        let b = |name: &str, words: usize| -> Result<Buffer> {
            check_storage_range(ctx, name, 4 * words as u64)?;
            Buffer::with_len::<u32>(ctx, name, words)
        };
        Ok(Self {
            capacity,
            depths: b("depths", n)?,
            means2d: b("means2d", 2 * n)?,
            conic_opacity: b("conic_opacity", 4 * n)?,
            radii: b("radii", n)?,
            tile_rects: b("tile_rects", 4 * n)?,
            tiles_touched: b("tiles_touched", n)?,
            cull_reasons: b("cull_reasons", n)?,
            features: b("features", CHANNELS as usize * n)?,
            clamped_mask: b("clamped_mask", n)?,
            depth_keys: b("depth_keys", n)?,
            depth_keys_lo: b("depth_keys_lo", n)?,
            depth_keys_lo_sorted: b("depth_keys_lo (sorted copy)", n)?,
            depth_keys_sorted: b("depth_keys in low-key order", n)?,
            depth_ids: b("depth_ids (gaussian_from_depth_rank)", n)?,
            tiles_touched_sorted: b("tiles_touched in depth order", n)?,
            isect_offsets: b("isect_offsets", n)?,
            transforms: None,
            sort: sort.scratch(ctx, n)?,
            scan: scan.scratch(ctx, n)?,
        })
    }

    fn all(&self) -> [&Buffer; 16] {
        [
            &self.depths,
            &self.means2d,
            &self.conic_opacity,
            &self.radii,
            &self.tile_rects,
            &self.tiles_touched,
            &self.cull_reasons,
            &self.features,
            &self.clamped_mask,
            &self.depth_keys,
            &self.depth_keys_lo,
            &self.depth_keys_lo_sorted,
            &self.depth_keys_sorted,
            &self.depth_ids,
            &self.tiles_touched_sorted,
            &self.isect_offsets,
        ]
    }
}

/// The intersection list and its tile sort scratch.
struct IsectBuffers {
    capacity: u32,
    tile_keys: Buffer,
    gaussian_ids: Buffer,
    sort: SortScratch,
}

impl IsectBuffers {
    fn new(ctx: &Arc<Context>, sort: &RadixSort, capacity: u32) -> Result<Self> {
        let m = capacity.max(1) as usize;
        check_storage_range(ctx, "isect_tile_keys", 4 * m as u64)?;
        Ok(Self {
            capacity,
            tile_keys: Buffer::with_len::<u32>(ctx, "isect_tile_keys", m)?,
            gaussian_ids: Buffer::with_len::<u32>(ctx, "isect_gaussian_ids", m)?,
            sort: sort.scratch(ctx, m)?,
        })
    }
}

/// Per-pixel outputs, the tile ranges and the host-visible readback of the outputs.
struct PixelBuffers {
    pixels: u32,
    tiles: u32,
    color: Buffer,
    alpha: Buffer,
    depth: Buffer,
    median_depth: Buffer,
    n_contrib: Buffer,
    final_t: Buffer,
    tile_ranges: Buffer,
    readback: Buffer,
    /// 2DGS outputs, allocated on the first surfel frame.
    surfel: Option<SurfelPixelBuffers>,
}

/// The 2DGS-only per-pixel outputs and their readback.
struct SurfelPixelBuffers {
    /// `[P×4]`: rendered normal Σwn (camera frame) and the distortion, one vec4 per pixel.
    normal_distortion: Buffer,
    /// `[P]`: list position + 1 of the median contributor.
    median_contrib: Buffer,
    /// `[P×4]`: (Σw, Σw(m − m₀), Σw(m − m₀)², m₀).
    state: Buffer,
    readback: Buffer,
}

/// Words per pixel of [`SurfelPixelBuffers`]: normal + distortion 4, median contributor 1,
/// state 4.
const SURFEL_PIXEL_WORDS: [u64; 3] = [4, 1, 4];

impl SurfelPixelBuffers {
    fn new(ctx: &Arc<Context>, pixels: u32) -> Result<Self> {
        let p = pixels.max(1) as usize;
        let b = |name: &str, words: usize| -> Result<Buffer> {
            check_storage_range(ctx, name, 4 * words as u64)?;
            Buffer::with_len::<u32>(ctx, name, words)
        };
        let total: u64 = SURFEL_PIXEL_WORDS.iter().sum();
        Ok(Self {
            normal_distortion: b("out_normal_distortion", 4 * p)?,
            median_contrib: b("out_median_contrib", p)?,
            state: b("out_surfel_state", 4 * p)?,
            readback: Buffer::new(ctx, "surfel readback", 4 * total * p as u64, Memory::Download)?,
        })
    }

    fn all(&self) -> [&Buffer; 3] {
        [&self.normal_distortion, &self.median_contrib, &self.state]
    }
}

impl PixelBuffers {
    fn new(ctx: &Arc<Context>, pixels: u32, tiles: u32) -> Result<Self> {
        let p = pixels.max(1) as usize;
        let t = tiles.max(1) as usize;
        let b = |name: &str, words: usize| -> Result<Buffer> {
            check_storage_range(ctx, name, 4 * words as u64)?;
            Buffer::with_len::<u32>(ctx, name, words)
        };
        Ok(Self {
            pixels,
            tiles,
            color: b("out_color", CHANNELS as usize * p)?,
            alpha: b("out_alpha", p)?,
            depth: b("out_depth", p)?,
            median_depth: b("out_median_depth", p)?,
            n_contrib: b("out_n_contrib", p)?,
            final_t: b("out_final_t", p)?,
            tile_ranges: b("tile_ranges", 2 * t)?,
            readback: Buffer::new(ctx, "render readback", 4 * (CHANNELS as u64 + 5) * p as u64, Memory::Download)?,
            surfel: None,
        })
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

/// The GPU forward renderer. Owns the pipelines, the sort/scan/gather kernels and every
/// per-frame buffer; buffers are sized from capacities, reused across frames and grown (by
/// half again, within the device's storage-buffer range) when a frame needs more.
pub struct Renderer {
    ctx: Arc<Context>,
    project: Pass<ProjectBindings<'static>>,
    sh_color: Pass<ShColorBindings<'static>>,
    emit: Pass<EmitBindings<'static>>,
    tile_ranges: Pass<TileRangesBindings<'static>>,
    blend: Pass<BlendBindings<'static>>,
    /// 2DGS project and blend, built on the first surfel frame.
    surfel_passes: Option<SurfelPasses>,
    /// The kernel shapes this renderer was built with ([`Renderer::with_profile`]).
    device_profile: DeviceProfile,
    /// The forward blends' workgroup size when set by [`Renderer::set_blend_workgroup`].
    blend_wg_override: Option<u32>,
    /// [`Renderer::set_alpha_bounds`]: the 3DGS blends' alpha boxes (slot walks).
    alpha_bounds: bool,
    sort: RadixSort,
    scan: Scan,
    gather: Gather,
    wg: u32,
    params: Buffer,
    count: Buffer,
    gaussians: Option<GaussianBuffers>,
    isect: Option<IsectBuffers>,
    pixels: Option<PixelBuffers>,
    /// Gaussians of the last frame (what `download_projection` reads).
    last_n: Option<u32>,
    /// What the last prepared frame rendered.
    last_kind: SplatKind,
    /// The last frame `render` completed and its intersection count (what `backward` reads).
    last_raster: Option<(Frame, u32)>,
    /// Backward pipelines and buffers, built on the first `backward` call.
    backward: Option<backward::BackwardState>,
    /// `set_profile`: a timestamp after every backward dispatch.
    profile: bool,
    /// GPU milliseconds per pass of the last profiled backward.
    backward_passes: Vec<(String, f64)>,
    /// Feature splatting's pipelines and buffers (render/features.rs), built on first use.
    features: features::FeatureState,
}

/// The passes that differ for 2DGS surfels; everything else (sh_color, depth sort, scan, emit,
/// tile sort, tile ranges) is shared with 3DGS.
struct SurfelPasses {
    project: Pass<Project2dgsBindings<'static>>,
    blend: Pass<Blend2dgsBindings<'static>>,
}

/// Capacity to allocate for `needed` elements: half again as many, capped so a buffer of
/// `element_bytes` elements stays within `max_range`, never below `needed`.
fn grown(needed: u32, element_bytes: u64, max_range: u64) -> u32 {
    let want = (u64::from(needed) * 3 / 2).max(256);
    let limit = (max_range / element_bytes).min(u64::from(u32::MAX));
    want.min(limit).max(u64::from(needed)) as u32
}

/// Workgroup size of the forward blends (one workgroup per 16×16 tile, each invocation blending
/// 256 / size pixels): `wanted`, else the profile's `blend_wg`. On a GPU the whole tile (256
/// invocations, one pixel each). On a CPU device (lavapipe) one workgroup's subgroups run one
/// after another as coroutines, so the per-batch barriers and the shared-memory staging are paid
/// per subgroup: a small workgroup with many pixels per invocation is faster there (measured in
/// the README). The result per pixel does not depend on it (each pixel is blended by one
/// invocation in list order), which `tests/render.rs` checks.
fn blend_workgroup(info: &crate::vk::DeviceInfo, profile: &DeviceProfile, wanted: Option<u32>) -> u32 {
    let wanted = wanted.unwrap_or(profile.blend_wg);
    info.workgroup_size(wanted.clamp(1, TILE_SIZE * TILE_SIZE))
}

/// Specialisation constants of a forward blend with workgroup size `wg`: workgroup, pixels per
/// invocation, channels, batch, and the slot walks of `glsl/render/blend_skeleton.glsl` (on where the
/// pass has a bound (`bounds`: 3DGS, unless [`Renderer::set_alpha_bounds`] turned them off) and
/// an invocation blends several pixels, the CPU shape): BOUNDS and the slots per tile row.
/// The walks are also kept to workgroups of one subgroup (`subgroup_size` ≥ `wg`): on lavapipe
/// (Mesa 22.3, measured) a workgroup of several subgroups, which it runs as coroutines switching
/// at barriers, came out with the second subgroup's pixels NaN on one golden tile (donut 64×48
/// at wg 8 / subgroup 4 and wg 16 / subgroup 8) while one subgroup per workgroup is right at
/// every width; the walk's dynamically indexed per-pixel arrays are the suspect.
fn blend_specialisation(wg: u32, bounds: bool, subgroup_size: u32) -> [(u32, u32); 6] {
    let pixels = (TILE_SIZE * TILE_SIZE).div_ceil(wg);
    let bounds = bounds && pixels > 1 && wg <= subgroup_size;
    [
        (spec::WORKGROUP, wg),
        (spec::PIXELS, pixels),
        (spec::CHANNELS, CHANNELS),
        (spec::BATCH, BATCH),
        (spec::BOUNDS, u32::from(bounds)),
        (spec::SPR, slots_per_row(wg, bounds)),
    ]
}

/// Pixel slots per tile row of a blend (forward or backward) with workgroup size `wg` and
/// alpha-box slot walks on (`bounds`): 16 / `wg` where a slot is a row segment, else 1.
pub(crate) fn slots_per_row(wg: u32, bounds: bool) -> u32 {
    if bounds && wg < TILE_SIZE && TILE_SIZE.is_multiple_of(wg) {
        TILE_SIZE / wg
    } else {
        1
    }
}

/// Shared-memory bytes of the slot walks of a blend specialised with `constants`
/// ([`blend_specialisation`]): one word per staged splat.
fn blend_list_bytes(constants: &[(u32, u32); 6]) -> u32 {
    if constants.iter().any(|&(id, v)| id == spec::BOUNDS && v != 0) {
        4 * BATCH
    } else {
        0
    }
}

/// Bits needed to hold every tile id below `num_tiles` (ceil(log2(num_tiles)), 0 for one tile).
pub(crate) fn tile_bits(num_tiles: u32) -> u32 {
    if num_tiles <= 1 {
        0
    } else {
        32 - (num_tiles - 1).leading_zeros()
    }
}

impl Renderer {
    /// A renderer with the context's kernel profile (`ctx.profile()`).
    pub fn new(ctx: &Arc<Context>) -> Result<Self> {
        Self::with_profile(ctx, ctx.profile())
    }

    /// A renderer with the kernel shapes of `profile` (blend and blend-backward workgroups,
    /// alpha boxes, sort and scan shapes), e.g. `ctx.profile_with(&overrides)?` for a same-run
    /// comparison on one device. Images are the same bits for every profile; gradients the same
    /// up to summation order.
    pub fn with_profile(ctx: &Arc<Context>, profile: &DeviceProfile) -> Result<Self> {
        let info = ctx.info();
        if !info.has_subgroup_ops(&["basic", "ballot"]) {
            return Err(Error::NoDevice(format!("{} lacks subgroup ballot, which the blend pass needs", info.name)));
        }
        let wg = info.workgroup_size(WANTED_WG);
        let blend_wg = blend_workgroup(info, profile, None);
        let alpha_bounds = profile.alpha_bounds;
        let blend_spec = blend_specialisation(blend_wg, alpha_bounds, info.subgroup_size);
        let shared = BATCH * (2 + 4 + 1 + CHANNELS) * 4 + 8 + blend_list_bytes(&blend_spec);
        if shared > info.max_shared_memory {
            return Err(Error::NoDevice(format!(
                "{}: the blend needs {shared} bytes of shared memory, the device has {}",
                info.name, info.max_shared_memory
            )));
        }
        let per_item = [(spec::WORKGROUP, wg)];
        Ok(Self {
            project: Pass::new(ctx, shaders::PROJECT, &per_item)?,
            sh_color: Pass::new(ctx, shaders::SH_COLOR, &per_item)?,
            emit: Pass::new(ctx, shaders::EMIT_INTERSECTIONS, &per_item)?,
            tile_ranges: Pass::new(ctx, shaders::TILE_RANGES, &per_item)?,
            blend: Pass::new(ctx, shaders::BLEND, &blend_spec)?,
            surfel_passes: None,
            device_profile: profile.clone(),
            blend_wg_override: None,
            alpha_bounds,
            sort: RadixSort::with_profile(ctx, profile)?,
            scan: Scan::with_profile(ctx, profile)?,
            gather: Gather::new(ctx)?,
            wg,
            params: Buffer::new(ctx, "frame params", std::mem::size_of::<FrameParams>() as u64, Memory::Upload)?,
            count: Buffer::new(ctx, "intersection count", 4, Memory::Download)?,
            gaussians: None,
            isect: None,
            pixels: None,
            last_n: None,
            last_kind: SplatKind::Gaussian3d,
            last_raster: None,
            backward: None,
            profile: false,
            backward_passes: Vec::new(),
            features: features::FeatureState::default(),
            ctx: ctx.clone(),
        })
    }

    pub fn context(&self) -> &Arc<Context> {
        &self.ctx
    }

    /// The kernel profile this renderer was built with (the `set_*` calls below change the
    /// shapes in use, not this).
    pub fn device_profile(&self) -> &DeviceProfile {
        &self.device_profile
    }

    /// Rebuilds the forward blends with workgroup size `wg` (rounded to whole subgroups; each
    /// invocation blends 256 / `wg` pixels of its tile) instead of the profile's `blend_wg` (by
    /// default 256 on a GPU, a subgroup or 8 on a CPU device); `None` restores the profile's.
    /// The images are the same bit for bit; tests use this to run both shapes on one device.
    pub fn set_blend_workgroup(&mut self, wg: Option<u32>) -> Result<()> {
        let info = self.ctx.info();
        let blend_wg = blend_workgroup(info, &self.device_profile, wg);
        let constants = blend_specialisation(blend_wg, self.alpha_bounds, self.ctx.info().subgroup_size);
        self.blend = Pass::new(&self.ctx, shaders::BLEND, &constants)?;
        self.blend_wg_override = wg;
        self.surfel_passes = None; // rebuilt with the new shape on the next surfel frame
        Ok(())
    }

    /// Turns the 3DGS blends' alpha boxes on (the default) or off and rebuilds those pipelines.
    /// With several pixels per invocation (the CPU shape), the forward blend and the blend
    /// backward visit, per Gaussian, only the pixel slots its box (`glsl/lib/alpha_bound.glsl`:
    /// outside it alpha < 1/255) touches. The pixels left out would skip it anyway: images and
    /// gradients are the same bits (tests compare both settings); off is for tests and same-run
    /// comparisons (the profile's `alpha_bounds` at construction).
    pub fn set_alpha_bounds(&mut self, on: bool) -> Result<()> {
        self.alpha_bounds = on;
        let blend_wg = blend_workgroup(self.ctx.info(), &self.device_profile, self.blend_wg_override);
        let constants = blend_specialisation(blend_wg, on, self.ctx.info().subgroup_size);
        self.blend = Pass::new(&self.ctx, shaders::BLEND, &constants)?;
        if let Some(wg) = self.backward.as_ref().map(|b| b.blend_wg) {
            self.set_blend_backward_workgroup(Some(wg))?;
        }
        Ok(())
    }

    /// With profiling on, [`backward`](Self::backward) stamps every dispatch and keeps the GPU
    /// time per pass ([`last_backward_passes`](Self::last_backward_passes)). Results are the same.
    pub fn set_profile(&mut self, on: bool) {
        self.profile = on;
    }

    /// `(pass, ms)` of the last backward run with profiling on, in recording order (the
    /// interval ending at each dispatch, so a fill or copy before a dispatch counts with it).
    pub fn last_backward_passes(&self) -> &[(String, f64)] {
        &self.backward_passes
    }

    /// The device memory this renderer holds now (forward and backward buffers at their
    /// current capacities), buffer by buffer, from the buffers' sizes.
    pub fn memory_report(&self) -> MemoryReport {
        let mut r = MemoryReport::default();
        let gauss = MemoryScale::Gaussian;
        if let Some(g) = &self.gaussians {
            let cap = u64::from(g.capacity.max(1));
            for b in g.all() {
                r.add(gauss, format!("render: {}", b.name()), b.size(), cap);
            }
            r.add(gauss, "render: depth sort scratch", g.sort.bytes(), cap);
            r.add(gauss, "render: scan scratch", g.scan.bytes(), cap);
        }
        if let Some(is) = &self.isect {
            let cap = u64::from(is.capacity.max(1));
            let isect = MemoryScale::Intersection;
            r.add(isect, "render: isect_tile_keys", is.tile_keys.size(), cap);
            r.add(isect, "render: isect_gaussian_ids", is.gaussian_ids.size(), cap);
            r.add(isect, "render: tile sort scratch", is.sort.bytes(), cap);
        }
        if let Some(px) = &self.pixels {
            let cap = u64::from(px.pixels.max(1));
            let bufs = [&px.color, &px.alpha, &px.depth, &px.median_depth, &px.n_contrib, &px.final_t];
            for b in bufs.into_iter().chain([&px.tile_ranges, &px.readback]) {
                r.add(MemoryScale::Pixel, format!("render: {}", b.name()), b.size(), cap);
            }
        }
        r.add(MemoryScale::Fixed, "render: frame params + count", self.params.size() + self.count.size(), 0);
        if let Some(state) = &self.backward {
            state.memory_report(&mut r);
        }
        r
    }

    /// Renders `scene` from `camera`. Two submissions with one host readback between them (the
    /// intersection count, which sizes the intersection buffers). `RenderOutputs::stage_ms`
    /// holds the GPU time of every stage ([`STAGES`]).
    pub fn render(&mut self, scene: &GpuScene, camera: &Camera, options: &RenderOptions) -> Result<RenderOutputs> {
        self.render_frame(scene, camera, options, true, None)
    }

    /// [`render`](Self::render) without bringing the images back: the outputs stay in the
    /// renderer's buffers ([`color_buffer`](Self::color_buffer)); the returned
    /// [`RenderOutputs`] has the size, intersection count and timings but empty images. The
    /// training step renders this way and lets the loss read the colour buffer directly.
    pub fn render_on_gpu(
        &mut self,
        scene: &GpuScene,
        camera: &Camera,
        options: &RenderOptions,
    ) -> Result<RenderOutputs> {
        self.render_frame(scene, camera, options, false, None)
    }

    /// The interleaved RGB (`3 · width · height` f32, as `RenderOutputs::rgb`) of the last
    /// frame [`render`](Self::render) or [`render_on_gpu`](Self::render_on_gpu) drew.
    pub fn color_buffer(&self) -> Result<&Buffer> {
        match (&self.last_raster, &self.pixels) {
            (Some(_), Some(px)) => Ok(&px.color),
            _ => Err(Error::InvalidArgument("color_buffer: no rendered frame".into())),
        }
    }

    /// The last surfel frame's maps on the GPU, for losses that read them without a download
    /// (the 2DGS training step): `[P×4]` Σwn + distortion, expected depth, median depth and
    /// alpha (`[P]` each), `P = width · height` of that frame.
    pub fn surfel_frame_buffers(&self) -> Result<SurfelFrameBuffers<'_>> {
        match (&self.last_raster, &self.pixels, self.last_kind) {
            (Some(_), Some(px), SplatKind::Surfel2d) => match &px.surfel {
                Some(sp) => Ok(SurfelFrameBuffers {
                    normal_distortion: &sp.normal_distortion,
                    depth: &px.depth,
                    median_depth: &px.median_depth,
                    alpha: &px.alpha,
                }),
                None => Err(Error::InvalidArgument("surfel_frame_buffers: no surfel outputs".into())),
            },
            _ => Err(Error::InvalidArgument("surfel_frame_buffers: no rendered surfel frame".into())),
        }
    }

    fn render_frame(
        &mut self,
        scene: &GpuScene,
        camera: &Camera,
        options: &RenderOptions,
        read_back: bool,
        features: Option<&FeatureInput>,
    ) -> Result<RenderOutputs> {
        self.features.last_channels = None;
        let frame = self.prepare(scene, camera, options)?;
        if frame.pixels() == 0 {
            self.last_n = None;
            return Ok(RenderOutputs::empty(frame.width, frame.height));
        }
        if let Some(f) = features {
            self.prepare_features(&frame, f)?;
        }
        let (num_isect, t1) = self.run_projection(scene, &frame, options)?;
        self.ensure_isect(num_isect)?;
        let t2 = self.run_raster(&frame, num_isect, options, read_back, features)?;
        let mut out =
            if read_back { self.read_outputs(&frame)? } else { RenderOutputs::empty(frame.width, frame.height) };
        if let Some(f) = features {
            self.features.last_channels = Some(f.channels);
            out.feature_channels = f.channels;
            if read_back {
                out.features = self.read_features(&frame, f.channels)?;
            }
        }
        self.last_raster = Some((frame, num_isect));
        out.num_intersections = num_isect;
        out.gpu_ms = (t1.between("start", "scan").unwrap_or(0.0) + t2.between("raster", "end").unwrap_or(0.0)) / 1e6;
        for (i, stage) in STAGES.into_iter().enumerate() {
            let (t, prev) = match i {
                0 => (&t1, "start"),
                1..=3 => (&t1, STAGES[i - 1]),
                4 => (&t2, "raster"),
                _ => (&t2, STAGES[i - 1]),
            };
            out.stage_ms.push((stage, t.between(prev, stage).unwrap_or(0.0) / 1e6));
        }
        if features.is_some() {
            out.stage_ms.push(("features", t2.between("blend", "features").unwrap_or(0.0) / 1e6));
        }
        Ok(out)
    }

    /// Embedding, step 1 of 3: checks the camera, writes the frame parameters and makes sure
    /// every buffer of the frame exists, with room for `isect_capacity` (tile, Gaussian)
    /// intersections. Nothing is recorded or submitted. The plan stays valid until the next
    /// `prepare_frame`, `render` or `project` on this renderer (they rewrite the parameters).
    ///
    /// A good capacity is the last frame's [`FrameStatus::num_intersections`] with some
    /// headroom; [`Renderer::render`] of the same view also reports it.
    pub fn prepare_frame(
        &mut self,
        scene: &GpuScene,
        camera: &Camera,
        options: &RenderOptions,
        isect_capacity: u32,
    ) -> Result<FramePlan> {
        if isect_capacity == 0 {
            return Err(Error::InvalidArgument("prepare_frame: isect_capacity must be at least 1".into()));
        }
        let frame = self.prepare(scene, camera, options)?;
        if frame.pixels() == 0 {
            return Err(Error::InvalidArgument(format!("prepare_frame: empty image {}x{}", frame.width, frame.height)));
        }
        if self.isect.as_ref().is_none_or(|b| b.capacity < isect_capacity) {
            self.isect = None;
            self.isect = Some(IsectBuffers::new(&self.ctx, &self.sort, isect_capacity)?);
        }
        self.last_n = Some(frame.n);
        Ok(FramePlan { frame, isect_capacity, poison: options.poison })
    }

    /// Embedding, step 2 of 3: records the whole frame (projection, depth sort, scan, emit,
    /// tile sort, tile ranges, blend) into the caller's `rec`, with no host readback: the
    /// intersection list is `plan.isect_capacity()` long, entries past the real count are
    /// sentinel keys that sort behind every tile and are ignored, and intersections past the
    /// capacity are dropped on the GPU (then [`frame_status`](Self::frame_status) reports
    /// `overflowed` after the submission and the caller re-plans with at least
    /// `num_intersections`). The tile sort runs over the whole capacity, so a capacity far
    /// above the need costs sort time.
    ///
    /// Writes interleaved RGB f32 (`3 · width · height`, background composited) into `color`
    /// and, if given, the expected depth Σwz/Σw (`width · height` f32) into `depth`; both must
    /// be storage buffers of this renderer's context, at least that large, and stay untouched
    /// until the submission completes (the recorder borrows them). The caller submits `rec`
    /// (and may record its own work before and after: every command is behind a full
    /// compute/transfer barrier).
    pub fn record_frame<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        scene: &'a GpuScene,
        plan: &FramePlan,
        color: &'a Buffer,
        depth: Option<&'a Buffer>,
    ) -> Result<()> {
        let frame = &plan.frame;
        if scene.len() != frame.n {
            return Err(Error::InvalidArgument(format!(
                "record_frame: the scene has {} Gaussians, the plan was made for {}",
                scene.len(),
                frame.n
            )));
        }
        let missing = || Error::InvalidArgument("record_frame: call prepare_frame first".into());
        let px = self.pixels.as_ref().ok_or_else(missing)?;
        let is = self.isect.as_ref().ok_or_else(missing)?;
        if is.capacity < plan.isect_capacity {
            return Err(Error::InvalidArgument("record_frame: the plan is stale (call prepare_frame again)".into()));
        }
        let p = u64::from(frame.pixels()) * 4;
        for (what, b, bytes) in [("color", Some(color), p * u64::from(CHANNELS)), ("depth", depth, p)] {
            let Some(b) = b else { continue };
            if !Arc::ptr_eq(b.context(), &self.ctx) {
                return Err(Error::InvalidArgument(format!(
                    "record_frame: {what} buffer {:?} belongs to another context",
                    b.name()
                )));
            }
            if b.size() < bytes {
                return Err(Error::InvalidArgument(format!(
                    "record_frame: {what} buffer {:?} has {} bytes, the {}x{} frame needs {bytes}",
                    b.name(),
                    b.size(),
                    frame.width,
                    frame.height
                )));
            }
        }
        let options = RenderOptions { poison: plan.poison, ..RenderOptions::default() };
        self.record_projection(rec, scene, frame, &options, false)?;
        let outputs = [color, &px.alpha, depth.unwrap_or(&px.depth), &px.median_depth, &px.n_contrib, &px.final_t];
        self.record_raster(rec, frame, plan.isect_capacity, true, outputs, &options, false)
    }

    /// Embedding, step 3 of 3 (after the caller's submission has completed): the frame's
    /// intersection count and whether it overflowed the plan's capacity (then the image is
    /// incomplete: re-plan with a capacity of at least `num_intersections` and record again).
    pub fn frame_status(&self, plan: &FramePlan) -> Result<FrameStatus> {
        let num_intersections = self.read_count()?;
        Ok(FrameStatus {
            num_intersections,
            isect_capacity: plan.isect_capacity,
            overflowed: num_intersections > plan.isect_capacity,
        })
    }

    fn read_count(&self) -> Result<u32> {
        let count = self.count.mapped()?;
        Ok(u32::from_ne_bytes([count[0], count[1], count[2], count[3]]))
    }

    /// Runs only the projection stage (project, sh_color, depth sort, scan) and downloads its
    /// per-Gaussian outputs.
    pub fn project(&mut self, scene: &GpuScene, camera: &Camera, options: &RenderOptions) -> Result<GpuProjection> {
        let frame = self.prepare(scene, camera, options)?;
        self.run_projection(scene, &frame, options)?;
        self.download_projection()
    }

    /// The per-Gaussian projection outputs of the last frame (`render` or `project`).
    pub fn download_projection(&self) -> Result<GpuProjection> {
        let (Some(n), Some(g)) = (self.last_n, self.gaussians.as_ref()) else {
            return Err(Error::InvalidArgument("download_projection: no frame has been rendered yet".into()));
        };
        let n = n as usize;
        let f32s = |b: &Buffer, k: usize| b.download::<f32>(k * n);
        let u32s = |b: &Buffer, k: usize| b.download::<u32>(k * n);
        let means2d = f32s(&g.means2d, 2)?;
        let conic_opacity = f32s(&g.conic_opacity, 4)?;
        let rects = u32s(&g.tile_rects, 4)?;
        let features = f32s(&g.features, CHANNELS as usize)?;
        let surfel = self.last_kind == SplatKind::Surfel2d;
        let xyz: Vec<[f32; 3]> = conic_opacity.chunks_exact(4).map(|c| [c[0], c[1], c[2]]).collect();
        let (conics, normals, transforms) = match (surfel, g.transforms.as_ref()) {
            (true, Some(t)) => {
                let t = f32s(t, 9)?;
                (Vec::new(), xyz, t.chunks_exact(9).map(|c| std::array::from_fn(|k| c[k])).collect())
            }
            _ => (xyz, Vec::new(), Vec::new()),
        };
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
            kind: self.last_kind,
            normals,
            transforms,
        })
    }

    /// Checks the camera, writes the frame parameters and grows the per-Gaussian and
    /// per-pixel buffers as needed.
    fn prepare(&mut self, scene: &GpuScene, camera: &Camera, options: &RenderOptions) -> Result<Frame> {
        let params = frame_params(camera, scene, options)?;
        let (width, height) = (camera.width, camera.height);
        let pixels = u64::from(width) * u64::from(height);
        let pixels = check_len("image pixels", pixels as usize)?;
        let tiles = [width.div_ceil(TILE_SIZE), height.div_ceil(TILE_SIZE)];
        let max = self.ctx.info().max_workgroup_count;
        if tiles[0] > max[0] || tiles[1] > max[1] {
            return Err(Error::InvalidArgument(format!(
                "image {width}x{height} has {}x{} tiles, over the device's workgroup-count limits {}x{}",
                tiles[0], tiles[1], max[0], max[1]
            )));
        }
        let frame = Frame { n: scene.len(), kind: scene.kind(), width, height, tiles };
        let max_range = u64::from(self.ctx.info().max_storage_buffer_range);
        if self.gaussians.as_ref().is_none_or(|g| g.capacity < frame.n) {
            self.gaussians = None; // free the old buffers before allocating larger ones
            let cap = grown(frame.n, MAX_GAUSSIAN_ELEMENT, max_range);
            self.gaussians = Some(GaussianBuffers::new(&self.ctx, &self.sort, &self.scan, cap)?);
        }
        let num_tiles = frame.num_tiles();
        if self.pixels.as_ref().is_none_or(|p| p.pixels < pixels || p.tiles < num_tiles) {
            self.pixels = None;
            // Exact sizes: images rarely grow a little at a time.
            self.pixels = Some(PixelBuffers::new(&self.ctx, pixels, num_tiles)?);
        }
        if frame.kind == SplatKind::Surfel2d {
            self.prepare_surfels(frame.n, pixels)?;
        }
        self.params.mapped_mut()?.copy_from_slice(bytemuck::bytes_of(&params));
        self.last_n = None;
        self.last_kind = frame.kind;
        self.last_raster = None;
        Ok(frame)
    }

    /// Builds the 2DGS passes and the surfel-only buffers on the first surfel frame (the
    /// per-Gaussian and per-pixel buffers already have room for the frame).
    fn prepare_surfels(&mut self, n: u32, pixels: u32) -> Result<()> {
        if self.surfel_passes.is_none() {
            let info = self.ctx.info();
            let blend_wg = blend_workgroup(info, &self.device_profile, self.blend_wg_override);
            let constants = blend_specialisation(blend_wg, false, 0);
            let shared = BATCH * (2 + 4 + 9 + CHANNELS) * 4 + 8 + blend_list_bytes(&constants);
            if shared > info.max_shared_memory {
                return Err(Error::NoDevice(format!(
                    "{}: the 2DGS blend needs {shared} bytes of shared memory, the device has {}",
                    info.name, info.max_shared_memory
                )));
            }
            self.surfel_passes = Some(SurfelPasses {
                project: Pass::new(&self.ctx, shaders::PROJECT_2DGS, &[(spec::WORKGROUP, self.wg)])?,
                blend: Pass::new(&self.ctx, shaders::BLEND_2DGS, &constants)?,
            });
        }
        let missing = || Error::InvalidArgument("buffers not prepared".into());
        let g = self.gaussians.as_mut().ok_or_else(missing)?;
        if g.transforms.is_none() {
            let words = 9 * u64::from(g.capacity.max(n).max(1));
            check_storage_range(&self.ctx, "transforms", 4 * words)?;
            g.transforms = Some(Buffer::with_len::<f32>(&self.ctx, "transforms", words as usize)?);
        }
        let px = self.pixels.as_mut().ok_or_else(missing)?;
        if px.surfel.is_none() {
            px.surfel = Some(SurfelPixelBuffers::new(&self.ctx, px.pixels.max(pixels))?);
        }
        Ok(())
    }

    fn ensure_isect(&mut self, num_isect: u32) -> Result<()> {
        if self.isect.as_ref().is_none_or(|b| b.capacity < num_isect) {
            self.isect = None;
            let cap = grown(num_isect, 4, u64::from(self.ctx.info().max_storage_buffer_range));
            self.isect = Some(IsectBuffers::new(&self.ctx, &self.sort, cap)?);
        }
        Ok(())
    }

    /// Submission 1: projection, colour, depth sort, tiles_touched in depth order, scan.
    /// Returns the intersection count and the timestamps.
    fn run_projection(&mut self, scene: &GpuScene, frame: &Frame, options: &RenderOptions) -> Result<(u32, Timings)> {
        let mut rec = Recorder::new(&self.ctx)?;
        self.record_projection(&mut rec, scene, frame, options, true)?;
        let timings = rec.submit_and_wait()?;
        drop(rec);
        self.last_n = Some(frame.n);
        // THE host readback of the frame: the number of (tile, Gaussian) intersections, which
        // sizes the intersection buffers and the tile sort. Everything else stays on the GPU.
        Ok((self.read_count()?, timings))
    }

    /// Records project, sh_color, the depth sorts, the gather and the scan (total into the
    /// host-visible `count`). With `stamps`, timestamps "start" and one after each of the first
    /// four [`STAGES`].
    fn record_projection<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        scene: &'a GpuScene,
        frame: &Frame,
        options: &RenderOptions,
        stamps: bool,
    ) -> Result<()> {
        let g = self.gaussians.as_ref().ok_or_else(|| Error::InvalidArgument("buffers not prepared".into()))?;
        let n = frame.n;
        let info = self.ctx.info();
        let stamp = |rec: &mut Recorder<'a>, label: &str| if stamps { rec.timestamp(label) } else { Ok(()) };
        let surfel = frame.kind == SplatKind::Surfel2d;
        let missing = || Error::InvalidArgument("2DGS passes not prepared".into());
        if options.poison {
            for b in g.all() {
                rec.fill(b, POISON, None)?;
            }
            if let (true, Some(t)) = (surfel, g.transforms.as_ref()) {
                rec.fill(t, POISON, None)?;
            }
            rec.fill(&self.count, POISON, None)?;
        }
        stamp(rec, "start")?;
        let groups = groups_1d(info, n.div_ceil(self.wg).max(1) as u64)?;
        if n > 0 {
            // The 2DGS projection writes the same per-Gaussian buffers (conic_opacity holding
            // normal + opacity) plus the ray-splat transforms; every later pass of the
            // submission is shared.
            if surfel {
                let bindings = Project2dgsBindings {
                    params: &self.params,
                    means: scene.means(),
                    log_scales: scene.log_scales(),
                    quats: scene.quats(),
                    opacity_logits: scene.opacity_logits(),
                    depths: &g.depths,
                    means2d: &g.means2d,
                    normal_opacity: &g.conic_opacity,
                    radii: &g.radii,
                    tile_rects: &g.tile_rects,
                    tiles_touched: &g.tiles_touched,
                    cull_reasons: &g.cull_reasons,
                    depth_keys_lo: &g.depth_keys_lo,
                    transforms: g.transforms.as_ref().ok_or_else(missing)?,
                };
                rec.dispatch(&self.surfel_passes.as_ref().ok_or_else(missing)?.project, &bindings, &[], groups)?;
            } else {
                let bindings = ProjectBindings {
                    params: &self.params,
                    means: scene.means(),
                    log_scales: scene.log_scales(),
                    quats: scene.quats(),
                    opacity_logits: scene.opacity_logits(),
                    depths: &g.depths,
                    means2d: &g.means2d,
                    conic_opacity: &g.conic_opacity,
                    radii: &g.radii,
                    tile_rects: &g.tile_rects,
                    tiles_touched: &g.tiles_touched,
                    cull_reasons: &g.cull_reasons,
                    depth_keys_lo: &g.depth_keys_lo,
                };
                rec.dispatch(&self.project, &bindings, &[], groups)?;
            }
        }
        stamp(rec, "project")?;
        if n > 0 {
            let bindings = ShColorBindings {
                params: &self.params,
                means: scene.means(),
                sh: scene.sh(),
                depths: &g.depths,
                tiles_touched: &g.tiles_touched,
                radii: &g.radii,
                cull_reasons: &g.cull_reasons,
                features: &g.features,
                clamped_mask: &g.clamped_mask,
                depth_keys: &g.depth_keys,
                depth_ids: &g.depth_ids,
            };
            rec.dispatch(&self.sh_color, &bindings, &[], groups)?;
        }
        stamp(rec, "sh_color")?;
        if n > 0 {
            // Depth order by the 48-bit key (f32 depth bits, 16 sub-ulp bits): the documented
            // two-pass scheme, stable throughout so exact ties keep index order.
            // The sorts permute their keys in place: sort a copy, so depth_keys_lo stays per
            // Gaussian (download_projection reads it).
            rec.copy(&g.depth_keys_lo, &g.depth_keys_lo_sorted, 4 * u64::from(n))?;
            self.sort.record(rec, &g.depth_keys_lo_sorted, Some(&g.depth_ids), n, 0, 16, &g.sort)?;
            self.gather.record(rec, &g.depth_keys, &g.depth_ids, &g.depth_keys_sorted, n)?;
            self.sort.record(rec, &g.depth_keys_sorted, Some(&g.depth_ids), n, 0, 32, &g.sort)?;
        }
        stamp(rec, "depth_sort")?;
        if n > 0 {
            self.gather.record(rec, &g.tiles_touched, &g.depth_ids, &g.tiles_touched_sorted, n)?;
        }
        // The scan's total lands in the host-visible `count` buffer.
        self.scan.record(
            rec,
            &g.tiles_touched_sorted,
            &g.isect_offsets,
            n,
            ScanKind::Exclusive,
            Some(&self.count),
            &g.scan,
        )?;
        stamp(rec, "scan")
    }

    /// Submission 2: intersections, tile sort, tile ranges, blend, copy to the readback.
    fn run_raster(
        &self,
        frame: &Frame,
        num_isect: u32,
        options: &RenderOptions,
        read_back: bool,
        features: Option<&FeatureInput>,
    ) -> Result<Timings> {
        let px = self.pixels.as_ref().ok_or_else(|| Error::InvalidArgument("buffers not prepared".into()))?;
        let mut rec = Recorder::new(&self.ctx)?;
        let outputs = [&px.color, &px.alpha, &px.depth, &px.median_depth, &px.n_contrib, &px.final_t];
        if options.poison {
            rec.fill(&px.readback, POISON, None)?;
        }
        self.record_raster(&mut rec, frame, num_isect, false, outputs, options, true)?;
        if let Some(f) = features {
            self.record_features(&mut rec, frame, f, read_back, options.poison)?;
        }
        let p = u64::from(frame.pixels()) * 4;
        let mut offset = 0;
        for (i, b) in outputs.into_iter().enumerate().filter(|_| read_back) {
            let bytes = if i == 0 { p * u64::from(CHANNELS) } else { p };
            if i > 0 {
                rec.no_barrier_next(); // the copies are independent of each other
            }
            rec.copy_region(b, 0, &px.readback, offset, bytes)?;
            offset += bytes;
        }
        if frame.kind == SplatKind::Surfel2d {
            let sp = px.surfel.as_ref().ok_or_else(|| Error::InvalidArgument("2DGS buffers not prepared".into()))?;
            let mut offset = 0;
            for (b, words) in sp.all().into_iter().zip(SURFEL_PIXEL_WORDS) {
                rec.no_barrier_next();
                rec.copy_region(b, 0, &sp.readback, offset, p * words)?;
                offset += p * words;
            }
        }
        rec.timestamp("end")?;
        rec.submit_and_wait()
    }

    /// Records emit, the tile sort, the tile ranges and the blend into `outputs` (colour,
    /// alpha, depth, median depth, n_contrib, final T). `isect_len` intersections are sorted;
    /// with `capacity_mode` the list is first filled with the sentinel key `num_tiles` (which
    /// sorts behind every real tile and which tile_ranges ignores), so `isect_len` may exceed
    /// the real count, and emit drops entries past it. With `stamps`, timestamps "raster" and
    /// one after each of the last four [`STAGES`].
    #[allow(clippy::too_many_arguments)]
    fn record_raster<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        frame: &Frame,
        isect_len: u32,
        capacity_mode: bool,
        outputs: [&'a Buffer; 6],
        options: &RenderOptions,
        stamps: bool,
    ) -> Result<()> {
        let missing = || Error::InvalidArgument("buffers not prepared".into());
        let g = self.gaussians.as_ref().ok_or_else(missing)?;
        let is = self.isect.as_ref().ok_or_else(missing)?;
        let px = self.pixels.as_ref().ok_or_else(missing)?;
        let info = self.ctx.info();
        let num_tiles = frame.num_tiles();
        let stamp = |rec: &mut Recorder<'a>, label: &str| if stamps { rec.timestamp(label) } else { Ok(()) };
        let surfel = frame.kind == SplatKind::Surfel2d;
        let surfel_px = if surfel {
            Some(px.surfel.as_ref().ok_or_else(|| Error::InvalidArgument("2DGS buffers not prepared".into()))?)
        } else {
            None
        };
        if options.poison {
            for b in [&is.tile_keys, &is.gaussian_ids].into_iter().chain(outputs) {
                rec.fill(b, POISON, None)?;
            }
            for b in surfel_px.iter().flat_map(|sp| sp.all()) {
                rec.fill(b, POISON, None)?;
            }
        }
        stamp(rec, "raster")?;
        let bits = if capacity_mode {
            rec.fill(&is.tile_keys, num_tiles, Some(4 * u64::from(isect_len)))?;
            tile_bits(num_tiles + 1)
        } else {
            tile_bits(num_tiles)
        };
        if isect_len > 0 {
            let push = EmitPush { n: frame.n, num_isect: isect_len };
            let groups = groups_1d(info, frame.n.div_ceil(self.wg) as u64)?;
            let bindings = EmitBindings {
                params: &self.params,
                depth_ids: &g.depth_ids,
                tiles_touched: &g.tiles_touched,
                isect_offsets: &g.isect_offsets,
                tile_rects: &g.tile_rects,
                isect_tile_keys: &is.tile_keys,
                isect_gaussian_ids: &is.gaussian_ids,
            };
            rec.dispatch(&self.emit, &bindings, bytemuck::bytes_of(&push), groups)?;
        }
        stamp(rec, "emit")?;
        if isect_len > 0 {
            // Stable: the depth order written by emit survives inside each tile.
            self.sort.record(rec, &is.tile_keys, Some(&is.gaussian_ids), isect_len, 0, bits, &is.sort)?;
        }
        stamp(rec, "tile_sort")?;
        rec.fill(&px.tile_ranges, 0, Some(8 * u64::from(num_tiles)))?;
        if isect_len > 0 {
            let push = RangesPush { num_isect: isect_len, num_tiles };
            let groups = groups_1d(info, isect_len.div_ceil(self.wg) as u64)?;
            let bindings = TileRangesBindings { isect_tile_keys: &is.tile_keys, tile_ranges: &px.tile_ranges };
            rec.dispatch(&self.tile_ranges, &bindings, bytemuck::bytes_of(&push), groups)?;
        }
        stamp(rec, "tile_ranges")?;
        let [color, alpha, depth, median_depth, n_contrib, final_t] = outputs;
        if let Some(sp) = surfel_px {
            let missing = || Error::InvalidArgument("2DGS passes not prepared".into());
            let passes = self.surfel_passes.as_ref().ok_or_else(missing)?;
            let bindings = Blend2dgsBindings {
                params: &self.params,
                tile_ranges: &px.tile_ranges,
                isect_gaussian_ids: &is.gaussian_ids,
                means2d: &g.means2d,
                normal_opacity: &g.conic_opacity,
                transforms: g.transforms.as_ref().ok_or_else(missing)?,
                features: &g.features,
                out_color: color,
                out_alpha: alpha,
                out_depth: depth,
                out_median_depth: median_depth,
                out_n_contrib: n_contrib,
                out_final_t: final_t,
                out_normal_distortion: &sp.normal_distortion,
                out_median_contrib: &sp.median_contrib,
                out_state: &sp.state,
            };
            rec.dispatch(&passes.blend, &bindings, &[], [frame.tiles[0], frame.tiles[1], 1])?;
            return stamp(rec, "blend");
        }
        let bindings = BlendBindings {
            params: &self.params,
            tile_ranges: &px.tile_ranges,
            isect_gaussian_ids: &is.gaussian_ids,
            means2d: &g.means2d,
            conic_opacity: &g.conic_opacity,
            depths: &g.depths,
            features: &g.features,
            out_color: color,
            out_alpha: alpha,
            out_depth: depth,
            out_median_depth: median_depth,
            out_n_contrib: n_contrib,
            out_final_t: final_t,
        };
        rec.dispatch(&self.blend, &bindings, &[], [frame.tiles[0], frame.tiles[1], 1])?;
        stamp(rec, "blend")
    }
    fn read_outputs(&self, frame: &Frame) -> Result<RenderOutputs> {
        let px = self.pixels.as_ref().ok_or_else(|| Error::InvalidArgument("buffers not prepared".into()))?;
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
        if frame.kind == SplatKind::Surfel2d {
            let sp = px.surfel.as_ref().ok_or_else(|| Error::InvalidArgument("2DGS buffers not prepared".into()))?;
            let bytes = sp.readback.mapped()?;
            let mut at = 0;
            let mut take = |words: u64| {
                let len = p * words as usize;
                let s = &bytes[at..at + len];
                at += len;
                s
            };
            let normal_distortion: Vec<f32> = bytemuck::pod_collect_to_vec(take(SURFEL_PIXEL_WORDS[0]));
            out.normal = normal_distortion.chunks_exact(4).flat_map(|c| [c[0], c[1], c[2]]).collect();
            out.distortion = normal_distortion.chunks_exact(4).map(|c| c[3]).collect();
            out.median_contrib = bytemuck::pod_collect_to_vec(take(SURFEL_PIXEL_WORDS[1]));
            out.surfel_state = bytemuck::pod_collect_to_vec(take(SURFEL_PIXEL_WORDS[2]));
        }
        Ok(out)
    }
}

/// The camera in the layout the passes read, computed in f64 like the reference's `View`
/// (camera centre from the inverse of the full matrix), then rounded to f32.
fn frame_params(camera: &Camera, scene: &GpuScene, options: &RenderOptions) -> Result<FrameParams> {
    let scalars = [camera.fx, camera.fy, camera.cx, camera.cy, camera.near];
    if !scalars.iter().all(|v| v.is_finite()) || camera.fx <= 0.0 || camera.fy <= 0.0 {
        return Err(Error::InvalidArgument(format!(
            "camera: fx {} fy {} cx {} cy {} near {} (finite, positive focal lengths expected)",
            camera.fx, camera.fy, camera.cx, camera.cy, camera.near
        )));
    }
    if !camera.world_to_camera.is_finite() {
        return Err(Error::InvalidArgument("camera: world_to_camera is not finite".into()));
    }
    if !options.background.iter().all(|v| v.is_finite()) {
        return Err(Error::InvalidArgument(format!("background {:?} is not finite", options.background)));
    }
    let w = camera.world_to_camera.as_dmat4();
    let centre = w.inverse().w_axis;
    if !centre.is_finite() {
        return Err(Error::InvalidArgument("camera: world_to_camera is not invertible".into()));
    }
    let row = |r: usize| [0, 1, 2, 3].map(|c| w.col(c)[r] as f32);
    let reference = ReferenceOptions::default();
    let tan_x = f64::from(camera.width) / (2.0 * f64::from(camera.fx));
    let tan_y = f64::from(camera.height) / (2.0 * f64::from(camera.fy));
    let degree = options.active_sh_degree.unwrap_or(scene.sh_degree()).min(scene.sh_degree()).min(3);
    let bg = options.background;
    Ok(FrameParams {
        w2c_row0: row(0),
        w2c_row1: row(1),
        w2c_row2: row(2),
        centre: [centre.x as f32, centre.y as f32, centre.z as f32, 0.0],
        focal: [camera.fx, camera.fy, camera.cx, camera.cy],
        clip: [
            camera.near,
            (reference.frustum_guard * tan_x) as f32,
            (reference.frustum_guard * tan_y) as f32,
            reference.low_pass as f32,
        ],
        background: [bg[0], bg[1], bg[2], 0.0],
        image: [camera.width, camera.height, camera.width.div_ceil(TILE_SIZE), camera.height.div_ceil(TILE_SIZE)],
        counts: [scene.len(), degree, scene.sh_coeffs(), CHANNELS],
    })
}
