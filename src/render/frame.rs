//! Frame planning: the renderer's constants, [`RenderOptions`], what one frame is ([`Frame`]:
//! sizes from the scene, camera and options), the camera parameters every pass reads
//! ([`frame_params`]) and how buffers grow.

use super::frame_params::FrameParams;
use super::GpuScene;
use crate::camera::{Camera, CameraModel};
use crate::error::{Error, Result};
use crate::scene::SplatKind;

/// Tile edge in pixels (Inria's BLOCK_X = BLOCK_Y = 16); the blend runs one workgroup per tile.
pub const TILE_SIZE: u32 = 16;
/// Added to both diagonal entries of the 2D covariance (Inria's low-pass filter, 0.3).
/// `reference::ReferenceOptions::default()` has the same value (a unit test there holds them
/// together).
pub const LOW_PASS: f64 = 0.3;
/// The EWA Jacobian is evaluated at `x/z` clamped to `± FRUSTUM_GUARD · tan(fov_x / 2)`
/// (likewise y): Inria's 1.3.
pub const FRUSTUM_GUARD: f64 = 1.3;
/// Feature channels blended per Gaussian (RGB). The blend pass takes it as a specialisation
/// constant; other channel counts run as feature passes (render/features).
pub(super) const CHANNELS: u32 = 3;
/// Gaussians staged in shared memory per blend batch.
pub(super) const BATCH: u32 = 256;
/// Workgroup size of the per-Gaussian and per-intersection passes.
pub(super) const WANTED_WG: u32 = 128;
/// NaN bits used to poison buffers (`RenderOptions::poison`).
pub(super) const POISON: u32 = 0x7FC0_0000;
/// Per-Gaussian buffers hold at most this many bytes per element (conic_opacity, tile_rects).
pub(super) const MAX_GAUSSIAN_ELEMENT: u64 = 16;
/// The largest element of a per-Gaussian frame buffer without a wide form (means2d): past the
/// storage-buffer range of this, a frame needs more than one dispatch per pass.
pub(super) const MAX_NARROW_GAUSSIAN_ELEMENT: u64 = 8;

/// The frame's stages in recording order, as timed in
/// [`RenderOutputs::stage_ms`](super::RenderOutputs::stage_ms): project, SH colour, depth sort
/// (two radix sorts and a gather), scan (gather of tiles_touched into depth order and the
/// exclusive scan: the binning count), emit (the binning itself), tile sort, tile ranges, blend.
pub const STAGES: [&str; 8] =
    ["project", "sh_color", "depth_sort", "scan", "emit", "tile_sort", "tile_ranges", "blend"];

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
    /// Antialiased mode (Mip-Splatting's 2D filter, gsplat's `rasterize_mode="antialiased"`):
    /// each Gaussian's opacity is multiplied by `sqrt(det(Σ₂ᴅ) / det(Σ₂ᴅ + 0.3·I))`, so the
    /// low-pass dilation no longer makes small or distant Gaussians bigger and brighter than they
    /// are. A scene trained with it must be rendered with it. 3D Gaussians only (an error for
    /// surfels); the backward differentiates it.
    pub antialiased: bool,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self { background: [0.0; 3], active_sh_degree: None, poison: false, antialiased: false }
    }
}

/// What one frame is: sizes derived from the scene, camera and options.
#[derive(Clone, Copy, Debug)]
pub(super) struct Frame {
    pub(super) n: u32,
    pub(super) kind: SplatKind,
    pub(super) width: u32,
    pub(super) height: u32,
    pub(super) tiles: [u32; 2],
}

impl Frame {
    pub(super) fn num_tiles(&self) -> u32 {
        self.tiles[0] * self.tiles[1]
    }
    pub(super) fn pixels(&self) -> u32 {
        self.width * self.height
    }
    /// One workgroup per tile.
    pub(super) fn tile_groups(&self) -> [u32; 3] {
        [self.tiles[0], self.tiles[1], 1]
    }
}

/// Capacity to allocate for `needed` elements: half again as many, capped so a buffer of
/// `element_bytes` elements stays within `max_range`, never below `needed`.
pub(super) fn grown(needed: u32, element_bytes: u64, max_range: u64) -> u32 {
    let want = (u64::from(needed) * 3 / 2).max(256);
    let limit = (max_range / element_bytes).min(u64::from(u32::MAX));
    want.min(limit).max(u64::from(needed)) as u32
}

/// [`grown`] for buffers whose passes have wide forms (`vk::wide`): while `needed` fits the
/// storage-buffer range, the capacity stays within it too (the passes then bind it with
/// descriptors, which are faster on some devices: lavapipe's emit 2.7x, tile sort 1.8x);
/// beyond it, half again up to the device's largest buffer.
pub(crate) fn grown_wide(ctx: &crate::vk::Context, needed: u32, element_bytes: u64) -> u32 {
    let range = u64::from(ctx.info().max_storage_buffer_range);
    if u64::from(needed) * element_bytes <= range {
        grown(needed, element_bytes, range)
    } else {
        grown(needed, element_bytes, crate::vk::wide::max_buffer_bytes(ctx))
    }
}

/// Bits needed to hold every tile id below `num_tiles` (ceil(log2(num_tiles)), 0 for one tile).
pub(super) fn tile_bits(num_tiles: u32) -> u32 {
    if num_tiles <= 1 {
        0
    } else {
        32 - (num_tiles - 1).leading_zeros()
    }
}

/// The camera in the layout the passes read, computed in f64 like the reference's `View`
/// (camera centre from the inverse of the full matrix), then rounded to f32.
pub(super) fn frame_params(camera: &Camera, scene: &GpuScene, options: &RenderOptions) -> Result<FrameParams> {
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
    if options.antialiased && scene.kind() == SplatKind::Surfel2d {
        return Err(Error::InvalidArgument(
            "antialiased mode is for 3D Gaussians; a 2DGS surfel scene cannot be rendered antialiased".into(),
        ));
    }
    if matches!(camera.model, CameraModel::Fisheye { .. }) && scene.kind() == SplatKind::Surfel2d {
        return Err(Error::InvalidArgument(format!(
            "2DGS surfels are rendered with pinhole and orthographic cameras only; this camera is {}",
            camera.model.name()
        )));
    }
    if let CameraModel::Fisheye { k } = camera.model {
        if !k.iter().all(|v| v.is_finite()) {
            return Err(Error::InvalidArgument(format!("camera: fisheye coefficients {k:?} are not finite")));
        }
    }
    let filter_3d = scene.attribute(crate::attributes::FILTER_3D).is_some();
    if filter_3d && scene.kind() == SplatKind::Surfel2d {
        return Err(Error::InvalidArgument(
            "the scene has a Mip-Splatting 3D filter (filter_3D), which is for 3D Gaussians, not surfels".into(),
        ));
    }
    let w = camera.world_to_camera.as_dmat4();
    let centre = w.inverse().w_axis;
    if !centre.is_finite() {
        return Err(Error::InvalidArgument("camera: world_to_camera is not invertible".into()));
    }
    let row = |r: usize| [0, 1, 2, 3].map(|c| w.col(c)[r] as f32);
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
        clip: [camera.near, (FRUSTUM_GUARD * tan_x) as f32, (FRUSTUM_GUARD * tan_y) as f32, LOW_PASS as f32],
        background: [bg[0], bg[1], bg[2], 0.0],
        image: [camera.width, camera.height, camera.width.div_ceil(TILE_SIZE), camera.height.div_ceil(TILE_SIZE)],
        counts: [scene.len(), degree, scene.sh_coeffs(), CHANNELS],
        modes: [u32::from(options.antialiased), u32::from(filter_3d), camera.model.code(), 0],
        distortion: camera.model.distortion(),
    })
}
