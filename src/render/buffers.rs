//! The per-frame buffers ([`FrameBuffers`]): per-Gaussian intermediates (DESIGN names), the
//! intersection list, per-pixel outputs and their readbacks, the frame parameters and the
//! intersection count, each kind's own buffers ([`KindSpec`]), sized from
//! capacities, reused across frames and grown when a frame needs more; and [`FrameView`], the
//! buffers of one prepared frame as the passes borrow them.

use std::sync::Arc;

use super::frame::{
    frame_params, grown, grown_wide, Frame, RenderOptions, CHANNELS, MAX_GAUSSIAN_ELEMENT, MAX_NARROW_GAUSSIAN_ELEMENT,
    TILE_SIZE,
};
use super::frame_params::FrameParams;
use super::gpu_scene::{check_storage_range, check_wide_range};
use super::kind::{KindSpec, PixelOutputs};
use super::{GpuScene, MemoryReport, MemoryScale};
use crate::camera::Camera;
use crate::error::{Error, Result};
use crate::kernels::{check_len, RadixSort, Scan, ScanScratch, SortScratch};
use crate::scene::SplatKind;
use crate::vk::{Buffer, Context, Memory};

/// Per-Gaussian intermediates (DESIGN names) and the depth sort / scan scratch.
pub(super) struct GaussianBuffers {
    pub(super) capacity: u32,
    pub(super) depths: Buffer,
    pub(super) means2d: Buffer,
    /// 3DGS: conic and opacity; 2DGS: camera-frame normal and opacity.
    pub(super) conic_opacity: Buffer,
    pub(super) radii: Buffer,
    pub(super) tile_rects: Buffer,
    pub(super) tiles_touched: Buffer,
    pub(super) cull_reasons: Buffer,
    pub(super) features: Buffer,
    pub(super) clamped_mask: Buffer,
    pub(super) depth_keys: Buffer,
    pub(super) depth_keys_lo: Buffer,
    pub(super) depth_keys_lo_sorted: Buffer,
    pub(super) depth_keys_sorted: Buffer,
    pub(super) depth_ids: Buffer,
    pub(super) tiles_touched_sorted: Buffer,
    pub(super) isect_offsets: Buffer,
    /// The kind's own per-splat buffer, allocated on its first frame (2DGS: `transforms [N×9]`,
    /// rows Tu, Tv, Tw of the ray-splat transform).
    pub(super) splat_extra: Option<Buffer>,
    pub(super) sort: SortScratch,
    pub(super) scan: ScanScratch,
}

impl GaussianBuffers {
    fn new(ctx: &Arc<Context>, sort: &RadixSort, scan: &Scan, capacity: u32) -> Result<Self> {
        let n = capacity.max(1) as usize;
        // Rows of more than MAX_NARROW_GAUSSIAN_ELEMENT bytes (conic_opacity, tile_rects, colour
        // features) have wide forms in every pass (vk::wide); the others must fit the range.
        let b = |name: &str, words: usize| -> Result<Buffer> {
            if 4 * words as u64 > MAX_NARROW_GAUSSIAN_ELEMENT * n as u64 {
                check_wide_range(ctx, name, 4 * words as u64)?;
            } else {
                check_storage_range(ctx, name, 4 * words as u64)?;
            }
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
            splat_extra: None,
            sort: sort.scratch(ctx, n)?,
            scan: scan.scratch(ctx, n)?,
        })
    }

    /// The buffers every kind has (not the kind's own).
    pub(super) fn all(&self) -> [&Buffer; 16] {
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
pub(super) struct IsectBuffers {
    pub(super) capacity: u32,
    pub(super) tile_keys: Buffer,
    pub(super) gaussian_ids: Buffer,
    pub(super) sort: SortScratch,
}

impl IsectBuffers {
    fn new(ctx: &Arc<Context>, sort: &RadixSort, capacity: u32) -> Result<Self> {
        let m = capacity.max(1) as usize;
        // Every pass over the intersection lists has a wide variant (vk::wide).
        check_wide_range(ctx, "isect_tile_keys", 4 * m as u64)?;
        Ok(Self {
            capacity,
            tile_keys: Buffer::with_len::<u32>(ctx, "isect_tile_keys", m)?,
            gaussian_ids: Buffer::with_len::<u32>(ctx, "isect_gaussian_ids", m)?,
            sort: sort.scratch(ctx, m)?,
        })
    }
}

/// Per-pixel outputs, the tile ranges and the host-visible readback of the outputs.
pub(super) struct PixelBuffers {
    pub(super) pixels: u32,
    pub(super) tiles: u32,
    pub(super) color: Buffer,
    pub(super) alpha: Buffer,
    pub(super) depth: Buffer,
    pub(super) median_depth: Buffer,
    pub(super) n_contrib: Buffer,
    pub(super) final_t: Buffer,
    /// (z_r, Σ w (z − z_r), Σ w) per pixel, z_r the first contributor's depth: written by the
    /// blend for the blend backward's depth gradient (never read back).
    pub(super) depth_sums: Buffer,
    pub(super) tile_ranges: Buffer,
    pub(super) readback: Buffer,
    /// The kind's own outputs, allocated on its first frame.
    pub(super) extra: Option<ExtraPixelBuffers>,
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
            depth_sums: b("out_depth_sums", 3 * p)?,
            tile_ranges: b("tile_ranges", 2 * t)?,
            readback: Buffer::new(ctx, "render readback", 4 * (CHANNELS as u64 + 5) * p as u64, Memory::Download)?,
            extra: None,
        })
    }

    /// The six outputs every kind writes, in blend binding order: colour, alpha, depth,
    /// median depth, n_contrib, final T.
    pub(super) fn outputs(&self) -> [&Buffer; 6] {
        [&self.color, &self.alpha, &self.depth, &self.median_depth, &self.n_contrib, &self.final_t]
    }
}

/// A kind's own per-pixel outputs ([`PixelOutputs`]) and their readback.
pub(super) struct ExtraPixelBuffers {
    /// In [`PixelOutputs::buffers`] order.
    pub(super) buffers: Vec<Buffer>,
    pub(super) words: Vec<u64>,
    pub(super) readback: Buffer,
}

impl ExtraPixelBuffers {
    fn new(ctx: &Arc<Context>, outputs: &PixelOutputs, pixels: u32) -> Result<Self> {
        let p = pixels.max(1) as usize;
        let mut buffers = Vec::with_capacity(outputs.buffers.len());
        for &(name, words) in outputs.buffers {
            check_storage_range(ctx, name, 4 * words * p as u64)?;
            buffers.push(Buffer::with_len::<u32>(ctx, name, words as usize * p)?);
        }
        let total: u64 = outputs.buffers.iter().map(|(_, w)| w).sum();
        Ok(Self {
            buffers,
            words: outputs.buffers.iter().map(|(_, w)| *w).collect(),
            readback: Buffer::new(ctx, outputs.readback, 4 * total * p as u64, Memory::Download)?,
        })
    }
}

/// Every per-frame buffer of a renderer and what its last frame was.
pub(super) struct FrameBuffers {
    /// The frame parameters every pass reads (`FrameParams`).
    pub(super) params: Buffer,
    /// The intersection count (host-visible: the frame's one readback).
    pub(super) count: Buffer,
    gaussians: Option<GaussianBuffers>,
    isect: Option<IsectBuffers>,
    pixels: Option<PixelBuffers>,
    /// Gaussians of the last frame (what `download_projection` reads).
    pub(super) last_n: Option<u32>,
    /// What the last prepared frame rendered.
    pub(super) last_kind: SplatKind,
    /// The last frame's camera model.
    pub(super) last_camera_model: crate::camera::CameraModel,
    /// The last frame `render` completed and its intersection count (what `backward` reads).
    pub(super) last_raster: Option<(Frame, u32)>,
}

impl FrameBuffers {
    pub(super) fn new(ctx: &Arc<Context>) -> Result<Self> {
        Ok(Self {
            params: Buffer::new(ctx, "frame params", std::mem::size_of::<FrameParams>() as u64, Memory::Upload)?,
            count: Buffer::new(ctx, "intersection count", 4, Memory::Download)?,
            gaussians: None,
            isect: None,
            pixels: None,
            last_n: None,
            last_kind: SplatKind::Gaussian3d,
            last_camera_model: crate::camera::CameraModel::Pinhole,
            last_raster: None,
        })
    }

    /// Checks the camera, writes the frame parameters and grows the per-Gaussian and
    /// per-pixel buffers (and the kind's own) as needed.
    pub(super) fn prepare(
        &mut self,
        ctx: &Arc<Context>,
        kernels: (&RadixSort, &Scan),
        scene: &GpuScene,
        camera: &Camera,
        options: &RenderOptions,
    ) -> Result<Frame> {
        let params = frame_params(camera, scene, options)?;
        let (width, height) = (camera.width, camera.height);
        let pixels = u64::from(width) * u64::from(height);
        let pixels = check_len("image pixels", pixels as usize)?;
        let tiles = [width.div_ceil(TILE_SIZE), height.div_ceil(TILE_SIZE)];
        let max = ctx.info().max_workgroup_count;
        if tiles[0] > max[0] || tiles[1] > max[1] {
            return Err(Error::InvalidArgument(format!(
                "image {width}x{height} has {}x{} tiles, over the device's workgroup-count limits {}x{}",
                tiles[0], tiles[1], max[0], max[1]
            )));
        }
        let frame = Frame { n: scene.len(), kind: scene.kind(), width, height, tiles };
        let max_range = u64::from(ctx.info().max_storage_buffer_range);
        if self.gaussians.as_ref().is_none_or(|g| g.capacity < frame.n) {
            // Free the old buffers before allocating larger ones.
            self.gaussians = None;
            // Within the range of every buffer while the frame fits it (descriptors only), else,
            // with addresses, up to the range of the buffers without wide forms.
            let wide = ctx.info().buffer_device_address && u64::from(frame.n) * MAX_GAUSSIAN_ELEMENT > max_range;
            let element = if wide { MAX_NARROW_GAUSSIAN_ELEMENT } else { MAX_GAUSSIAN_ELEMENT };
            let cap = grown(frame.n, element, max_range);
            self.gaussians = Some(GaussianBuffers::new(ctx, kernels.0, kernels.1, cap)?);
        }
        let num_tiles = frame.num_tiles();
        if self.pixels.as_ref().is_none_or(|p| p.pixels < pixels || p.tiles < num_tiles) {
            self.pixels = None;
            // Exact sizes: images rarely grow a little at a time.
            self.pixels = Some(PixelBuffers::new(ctx, pixels, num_tiles)?);
        }
        self.prepare_kind(ctx, &frame)?;
        self.params.mapped_mut()?.copy_from_slice(bytemuck::bytes_of(&params));
        self.last_n = None;
        self.last_kind = frame.kind;
        self.last_camera_model = camera.model;
        self.last_raster = None;
        Ok(frame)
    }

    /// Allocates the frame's kind's own buffers on its first frame (the per-Gaussian and
    /// per-pixel buffers already have room for the frame).
    fn prepare_kind(&mut self, ctx: &Arc<Context>, frame: &Frame) -> Result<()> {
        let spec = KindSpec::of(frame.kind);
        let missing = || Error::InvalidArgument("buffers not prepared".into());
        let g = self.gaussians.as_mut().ok_or_else(missing)?;
        if let Some((name, per_splat)) = spec.splat_extra {
            if g.splat_extra.is_none() {
                let words = per_splat * u64::from(g.capacity.max(frame.n).max(1));
                // 2DGS transforms (36 B per surfel): their passes have wide variants (vk::wide).
                check_wide_range(ctx, name, 4 * words)?;
                g.splat_extra = Some(Buffer::with_len::<f32>(ctx, name, words as usize)?);
            }
        }
        let px = self.pixels.as_mut().ok_or_else(missing)?;
        if let Some(outputs) = &spec.pixel_outputs {
            if px.extra.is_none() {
                px.extra = Some(ExtraPixelBuffers::new(ctx, outputs, px.pixels.max(frame.pixels()))?);
            }
        }
        Ok(())
    }

    /// Makes room for `num_isect` intersections (grown by half again when too small).
    pub(super) fn ensure_isect(&mut self, ctx: &Arc<Context>, sort: &RadixSort, num_isect: u32) -> Result<()> {
        if self.isect.as_ref().is_none_or(|b| b.capacity < num_isect) {
            self.isect = None;
            let cap = grown_wide(ctx, num_isect, 4);
            self.isect = Some(IsectBuffers::new(ctx, sort, cap)?);
        }
        Ok(())
    }

    /// Makes room for exactly `capacity` intersections where there is less (embedding).
    pub(super) fn ensure_isect_capacity(&mut self, ctx: &Arc<Context>, sort: &RadixSort, capacity: u32) -> Result<()> {
        if self.isect.as_ref().is_none_or(|b| b.capacity < capacity) {
            self.isect = None;
            self.isect = Some(IsectBuffers::new(ctx, sort, capacity)?);
        }
        Ok(())
    }

    /// The buffers of `frame` (prepared by [`prepare`](Self::prepare)).
    pub(super) fn view(&self, frame: Frame) -> Result<FrameView<'_>> {
        let missing = || Error::InvalidArgument("buffers not prepared".into());
        Ok(FrameView {
            frame,
            params: &self.params,
            gaussians: self.gaussians.as_ref().ok_or_else(missing)?,
            pixels: self.pixels.as_ref().ok_or_else(missing)?,
            isect: self.isect.as_ref(),
        })
    }

    pub(super) fn gaussians(&self) -> Option<&GaussianBuffers> {
        self.gaussians.as_ref()
    }

    pub(super) fn pixels(&self) -> Option<&PixelBuffers> {
        self.pixels.as_ref()
    }

    pub(super) fn isect(&self) -> Option<&IsectBuffers> {
        self.isect.as_ref()
    }

    /// The intersection count the last projection (or recorded frame) wrote.
    pub(super) fn read_count(&self) -> Result<u32> {
        let count = self.count.mapped()?;
        Ok(u32::from_ne_bytes([count[0], count[1], count[2], count[3]]))
    }

    /// The forward's buffers at their current capacities.
    pub(super) fn memory_report(&self, r: &mut MemoryReport) {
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
            for b in px.outputs().into_iter().chain([&px.depth_sums, &px.tile_ranges, &px.readback]) {
                r.add(MemoryScale::Pixel, format!("render: {}", b.name()), b.size(), cap);
            }
        }
        r.add(MemoryScale::Fixed, "render: frame params + count", self.params.size() + self.count.size(), 0);
    }
}

/// The buffers of one prepared frame, borrowed by the passes that record over it (forward,
/// features, backward).
#[derive(Clone, Copy)]
pub(super) struct FrameView<'a> {
    pub(super) frame: Frame,
    pub(super) params: &'a Buffer,
    pub(super) gaussians: &'a GaussianBuffers,
    pub(super) pixels: &'a PixelBuffers,
    /// Absent until the frame's first intersection list.
    pub(super) isect: Option<&'a IsectBuffers>,
}

impl<'a> FrameView<'a> {
    pub(super) fn isect(&self) -> Result<&'a IsectBuffers> {
        self.isect.ok_or_else(|| Error::InvalidArgument("intersection buffers not prepared".into()))
    }

    fn kind_missing(&self) -> Error {
        Error::InvalidArgument(format!("{} buffers not prepared", KindSpec::of(self.frame.kind).label))
    }

    /// The frame's kind's own per-splat buffer ([`KindSpec::splat_extra`]).
    pub(super) fn splat_extra(&self) -> Result<&'a Buffer> {
        self.gaussians.splat_extra.as_ref().ok_or_else(|| self.kind_missing())
    }

    /// The frame's kind's own per-pixel outputs ([`KindSpec::pixel_outputs`]), if it has any.
    pub(super) fn pixel_extras(&self) -> Result<Option<&'a ExtraPixelBuffers>> {
        if KindSpec::of(self.frame.kind).pixel_outputs.is_none() {
            return Ok(None);
        }
        self.pixels.extra.as_ref().map(Some).ok_or_else(|| self.kind_missing())
    }

    /// Output `i` of the kind's own per-pixel outputs.
    pub(super) fn pixel_extra(&self, i: usize) -> Result<&'a Buffer> {
        self.pixel_extras()?.and_then(|e| e.buffers.get(i)).ok_or_else(|| self.kind_missing())
    }
}
