//! Top-K contributor maps (GeoNVS's `max_contrib_per_pixel`): per pixel of the last rendered
//! frame, the indices and blend weights `w = α·T` of its first K contributing splats in blend
//! order, for host-side fusion ([`Renderer::contributors`]).
//!
//! The pass (`glsl/render/contributors.comp`, `contributors_2dgs.comp`) is the kind's colour
//! blend with its accumulation replaced by writing the contributor (`render/contributor_pass.glsl`):
//! the same sorted intersections, evaluation, thresholds, early stop and alpha boxes, so the
//! weights are the colour's (`Σ w · colour` over all contributors is the image). A pixel stops
//! once it has K. The output is `P × K` ids and weights, 315 MB each at K = 256 for 640×480,
//! beyond a 128 MiB storage-buffer range: the frame is done in bands of whole tile rows, each as
//! large as the range allows, one submission per band, read back and concatenated.

use std::sync::Arc;

use super::bindings::{Contributors2dgsBindings, ContributorsBindings};
use super::frame::{BATCH, TILE_SIZE};
use super::kind::KindSpec;
use super::shapes::{blend_list_bytes, blend_specialisation};
use super::Renderer;
use crate::error::{Error, Result};
use crate::scene::SplatKind;
use crate::shaders::{self, spec};
use crate::vk::{Buffer, Context, Memory, Pass, Recorder};

/// Most contributors per pixel a map holds (GeoNVS's `max_contrib_per_pixel` goes to 256).
pub const MAX_CONTRIBUTORS: u32 = 256;
/// The id of an empty slot (past a pixel's last contributor); its weight is 0.
pub const NO_CONTRIBUTOR: u32 = u32::MAX;

/// Per pixel (row-major), the first `k` contributors of a frame in blend order.
#[derive(Clone, Debug, PartialEq)]
pub struct ContributorMaps {
    pub width: u32,
    pub height: u32,
    pub k: u32,
    /// `[height × width × k]`: the splat's index in the scene, [`NO_CONTRIBUTOR`] past the
    /// pixel's last contributor.
    pub ids: Vec<u32>,
    /// `[height × width × k]`: the blend weight `w = α·T` (0 in empty slots).
    pub weights: Vec<f32>,
    /// GPU time of the pass over all bands (clearing the outputs and the walk; not the copies
    /// to the host), in milliseconds.
    pub gpu_ms: f64,
}

impl ContributorMaps {
    /// Slot `s` of pixel `(x, y)`: `(id, weight)`.
    pub fn at(&self, x: u32, y: u32, s: u32) -> (u32, f32) {
        let i = ((y as usize * self.width as usize + x as usize) * self.k as usize) + s as usize;
        (self.ids[i], self.weights[i])
    }
}

enum ContributorPass {
    Gaussian(Pass<ContributorsBindings<'static>>),
    Surfel(Pass<Contributors2dgsBindings<'static>>),
}

/// The contributor pipelines (by kind and blend shape, built on first use) and the band buffers
/// (kept for the next call, grown when a band needs more).
#[derive(Default)]
pub(super) struct ContributorState {
    passes: Vec<((SplatKind, u32, bool), ContributorPass)>,
    buffers: Option<BandBuffers>,
}

/// One band's outputs and their readbacks, `bytes` each.
struct BandBuffers {
    bytes: u64,
    ids: Buffer,
    weights: Buffer,
    ids_readback: Buffer,
    weights_readback: Buffer,
}

impl BandBuffers {
    fn new(ctx: &Arc<Context>, bytes: u64) -> Result<Self> {
        Ok(Self {
            bytes,
            ids: Buffer::new(ctx, "contributor ids", bytes, Memory::Device)?,
            weights: Buffer::new(ctx, "contributor weights", bytes, Memory::Device)?,
            ids_readback: Buffer::new(ctx, "contributor ids readback", bytes, Memory::Download)?,
            weights_readback: Buffer::new(ctx, "contributor weights readback", bytes, Memory::Download)?,
        })
    }
}

impl ContributorState {
    /// The kind's pass in the colour blend's shape (one zero channel, the batch the device's
    /// shared memory holds with the staged ids).
    fn ensure_pass(&mut self, ctx: &Arc<Context>, renderer_wg: u32, bounds: bool, kind: SplatKind) -> Result<()> {
        if self.passes.iter().any(|(key, _)| *key == (kind, renderer_wg, bounds)) {
            return Ok(());
        }
        let info = ctx.info();
        let kind_spec = KindSpec::of(kind);
        let mut constants = blend_specialisation(renderer_wg, kind_spec.alpha_bounds && bounds);
        let list = blend_list_bytes(&constants) / BATCH;
        let staged = kind_spec.feature_staged_bytes + 4 + 4 + list; // + one channel + the id
        let batch = BATCH.min(info.max_shared_memory.saturating_sub(64) / staged);
        if batch == 0 {
            return Err(Error::NoDevice(format!(
                "{}: {} bytes of shared memory are too few for the contributor pass",
                info.name, info.max_shared_memory
            )));
        }
        for (id, value) in constants.iter_mut() {
            if *id == spec::CHANNELS {
                *value = 1;
            } else if *id == spec::BATCH {
                *value = batch;
            }
        }
        let pass = match kind {
            SplatKind::Gaussian3d => ContributorPass::Gaussian(Pass::new(ctx, shaders::CONTRIBUTORS, &constants)?),
            SplatKind::Surfel2d => ContributorPass::Surfel(Pass::new(ctx, shaders::CONTRIBUTORS_2DGS, &constants)?),
        };
        self.passes.push(((kind, renderer_wg, bounds), pass));
        Ok(())
    }

    /// Band buffers of at least `bytes` each.
    fn ensure_buffers(&mut self, ctx: &Arc<Context>, bytes: u64) -> Result<()> {
        if self.buffers.as_ref().is_none_or(|b| b.bytes < bytes) {
            self.buffers = None; // free the old ones first
            self.buffers = Some(BandBuffers::new(ctx, bytes)?);
        }
        Ok(())
    }
}

impl Renderer {
    /// The first `k` (1 ..= [`MAX_CONTRIBUTORS`]) contributors of every pixel of the last frame
    /// rendered ([`render`](Self::render) or [`render_on_gpu`](Self::render_on_gpu)), in blend
    /// order, with their blend weights (module docs). Errors without a rendered frame, for `k`
    /// out of range, or where one row of 16-pixel tiles × `k` exceeds the device's
    /// storage-buffer range. The band buffers (two outputs and their readbacks, each at most
    /// the storage-buffer range) stay with the renderer for the next call.
    pub fn contributors(&mut self, k: u32) -> Result<ContributorMaps> {
        if !(1..=MAX_CONTRIBUTORS).contains(&k) {
            return Err(Error::InvalidArgument(format!("contributors: k = {k} (1 ..= {MAX_CONTRIBUTORS})")));
        }
        let Some((frame, _)) = self.frames.last_raster else {
            return Err(Error::InvalidArgument("contributors: no frame has been rendered yet".into()));
        };
        let (width, height) = (frame.width, frame.height);
        let pixels = width as usize * height as usize * k as usize;
        let mut maps = ContributorMaps {
            width,
            height,
            k,
            ids: Vec::with_capacity(pixels),
            weights: Vec::with_capacity(pixels),
            gpu_ms: 0.0,
        };
        if frame.pixels() == 0 || frame.n == 0 {
            maps.ids.resize(pixels, NO_CONTRIBUTOR);
            maps.weights.resize(pixels, 0.0);
            return Ok(maps);
        }
        let info = self.ctx.info();
        let tile_row_bytes = u64::from(width) * u64::from(TILE_SIZE) * u64::from(k) * 4;
        let max_range = u64::from(info.max_storage_buffer_range);
        if tile_row_bytes > max_range {
            return Err(Error::InvalidArgument(format!(
                "contributors: a row of tiles of a {width}-pixel-wide image at k = {k} needs {tile_row_bytes} bytes, over the device's {max_range}-byte storage-buffer range"
            )));
        }
        let tiles_y = frame.tiles[1];
        let band_rows = u32::try_from(max_range / tile_row_bytes).unwrap_or(u32::MAX).clamp(1, tiles_y);
        let band_bytes = tile_row_bytes * u64::from(band_rows);
        let wg = self.shapes.blend_workgroup(info);
        let bounds = self.shapes.alpha_bounds;
        self.contributors.ensure_pass(&self.ctx, wg, bounds, frame.kind)?;
        self.contributors.ensure_buffers(&self.ctx, band_bytes)?;
        let state = &self.contributors;
        let missing = || Error::InvalidArgument("contributor pass not prepared".into());
        let pass = &state.passes.iter().find(|(key, _)| *key == (frame.kind, wg, bounds)).ok_or_else(missing)?.1;
        let b = state.buffers.as_ref().ok_or_else(missing)?;
        let (ids, weights, ids_rb, weights_rb) = (&b.ids, &b.weights, &b.ids_readback, &b.weights_readback);
        let v = self.frames.view(frame)?;
        let is = v.isect()?;
        let mut row0 = 0u32;
        while row0 < tiles_y {
            let rows = band_rows.min(tiles_y - row0);
            let pixel_rows = (TILE_SIZE * (row0 + rows)).min(height) - TILE_SIZE * row0;
            let bytes = u64::from(width) * u64::from(pixel_rows) * u64::from(k) * 4;
            let mut rec = Recorder::new(&self.ctx)?;
            rec.timestamp("start")?;
            rec.fill(ids, NO_CONTRIBUTOR, Some(bytes))?;
            rec.no_barrier_next();
            rec.fill(weights, 0, Some(bytes))?;
            let push = [k, row0];
            let push = bytemuck::cast_slice(&push);
            let groups = [frame.tiles[0], rows, 1];
            match pass {
                ContributorPass::Gaussian(p) => {
                    let b = ContributorsBindings {
                        params: v.params,
                        tile_ranges: &v.pixels.tile_ranges,
                        isect_gaussian_ids: &is.gaussian_ids,
                        means2d: &v.gaussians.means2d,
                        conic_opacity: &v.gaussians.conic_opacity,
                        out_contrib_ids: ids,
                        out_contrib_weights: weights,
                    };
                    rec.dispatch(p, &b, push, groups)?;
                }
                ContributorPass::Surfel(p) => {
                    let b = Contributors2dgsBindings {
                        params: v.params,
                        tile_ranges: &v.pixels.tile_ranges,
                        isect_gaussian_ids: &is.gaussian_ids,
                        means2d: &v.gaussians.means2d,
                        normal_opacity: &v.gaussians.conic_opacity,
                        transforms: v.splat_extra()?,
                        out_contrib_ids: ids,
                        out_contrib_weights: weights,
                    };
                    rec.dispatch(p, &b, push, groups)?;
                }
            }
            rec.timestamp("contributors")?;
            rec.copy_region(ids, 0, ids_rb, 0, bytes)?;
            rec.no_barrier_next();
            rec.copy_region(weights, 0, weights_rb, 0, bytes)?;
            let timings = rec.submit_and_wait()?;
            maps.gpu_ms += timings.between("start", "contributors").unwrap_or(0.0) / 1e6;
            drop(rec);
            let n = bytes as usize;
            maps.ids.extend_from_slice(bytemuck::cast_slice::<u8, u32>(&ids_rb.mapped()?[..n]));
            maps.weights.extend_from_slice(bytemuck::cast_slice::<u8, f32>(&weights_rb.mapped()?[..n]));
            row0 += rows;
        }
        Ok(maps)
    }
}
