//! The forward frame's passes ([`Forward`]): the shared stages (sh_color, the depth sorts, the
//! scan, emit, the tile sort, tile ranges) recorded once for every kind, with the kind's own
//! project and blend ([`ForwardPasses`]) in between.
//!
//! ```text
//! projection: project (kind) ─► sh_color (colour, last cull, depth keys) ─► stable radix sorts
//!             by the sub-ulp depth bits (16), then the f32 depth bits (32) ─► gather
//!             tiles_touched into depth order ─► exclusive scan (+ total into `count`)
//! raster:     emit_intersections ─► stable radix sort by tile id (ceil(log2 tiles) bits)
//!             ─► fill 0 + tile_ranges ─► blend (kind; one workgroup per 16×16 tile)
//! ```

use std::sync::Arc;

use super::bindings::{EmitBindings, IsectWrapCheckBindings, ShColorBindings, TileRangesBindings};
use super::buffers::FrameView;
use super::frame::{tile_bits, RenderOptions, POISON, WANTED_WG};
use super::kind::{self, ForwardPasses, KindSpec};
use super::shapes::Shapes;
use super::GpuScene;
use crate::error::{Error, Result};
use crate::kernels::{groups_1d, Gather, RadixSort, Scan, ScanKind};
use crate::scene::SplatKind;
use crate::shaders::{self, spec};
use crate::vk::{Buffer, Context, DeviceProfile, Pass, Recorder};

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

/// The forward's pipelines and kernels.
pub(super) struct Forward {
    sh_color: Pass<ShColorBindings<'static>>,
    emit: Pass<EmitBindings<'static>>,
    tile_ranges: Pass<TileRangesBindings<'static>>,
    isect_wrap_check: Pass<IsectWrapCheckBindings<'static>>,
    /// Each kind's project and blend, by [`kind::index`]: 3DGS built with the renderer (and
    /// rebuilt when a shape changes), the others at their kind's first frame.
    kinds: [Option<ForwardPasses>; 2],
    pub(super) sort: RadixSort,
    pub(super) scan: Scan,
    gather: Gather,
    /// Workgroup size of the per-Gaussian and per-intersection passes.
    wg: u32,
    ctx: Arc<Context>,
}

impl Forward {
    pub(super) fn new(ctx: &Arc<Context>, profile: &DeviceProfile, shapes: &Shapes) -> Result<Self> {
        let wg = ctx.info().workgroup_size(WANTED_WG);
        let per_item = [(spec::WORKGROUP, wg)];
        Ok(Self {
            kinds: [Some(ForwardPasses::new(ctx, SplatKind::Gaussian3d, wg, shapes)?), None],
            sh_color: Pass::new(ctx, shaders::SH_COLOR, &per_item)?,
            emit: Pass::new(ctx, shaders::EMIT_INTERSECTIONS, &per_item)?,
            tile_ranges: Pass::new(ctx, shaders::TILE_RANGES, &per_item)?,
            isect_wrap_check: Pass::new(ctx, shaders::ISECT_WRAP_CHECK, &per_item)?,
            sort: RadixSort::with_profile(ctx, profile)?,
            scan: Scan::with_profile(ctx, profile)?,
            gather: Gather::new(ctx)?,
            wg,
            ctx: ctx.clone(),
        })
    }

    /// Rebuilds the kinds' passes in `shapes` (3DGS now, the others at their next frame).
    pub(super) fn rebuild(&mut self, ctx: &Arc<Context>, shapes: &Shapes) -> Result<()> {
        let gaussian = ForwardPasses::new(ctx, SplatKind::Gaussian3d, self.wg, shapes)?;
        self.kinds = [Some(gaussian), None];
        Ok(())
    }

    /// Builds `kind`'s passes unless they exist.
    pub(super) fn ensure_kind(&mut self, ctx: &Arc<Context>, shapes: &Shapes, kind: SplatKind) -> Result<()> {
        let slot = &mut self.kinds[kind::index(kind)];
        if slot.is_none() {
            *slot = Some(ForwardPasses::new(ctx, kind, self.wg, shapes)?);
        }
        Ok(())
    }

    fn kind(&self, kind: SplatKind) -> Result<&ForwardPasses> {
        self.kinds[kind::index(kind)]
            .as_ref()
            .ok_or_else(|| Error::InvalidArgument(format!("{} passes not prepared", KindSpec::of(kind).label)))
    }

    /// Records project, sh_color, the depth sorts, the gather and the scan (total into the
    /// host-visible `count`). With `stamps`, timestamps "start" and one after each of the first
    /// four [`STAGES`](super::STAGES).
    pub(super) fn record_projection<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        v: &FrameView<'a>,
        count: &'a Buffer,
        scene: &'a GpuScene,
        options: &RenderOptions,
        stamps: bool,
    ) -> Result<()> {
        let g = v.gaussians;
        let n = v.frame.n;
        let info = self.ctx.info();
        let stamp = |rec: &mut Recorder<'a>, label: &str| if stamps { rec.timestamp(label) } else { Ok(()) };
        let passes = self.kind(v.frame.kind)?;
        if options.poison {
            for b in g.all() {
                rec.fill(b, POISON, None)?;
            }
            if KindSpec::of(v.frame.kind).splat_extra.is_some() {
                rec.fill(v.splat_extra()?, POISON, None)?;
            }
            rec.fill(count, POISON, None)?;
        }
        stamp(rec, "start")?;
        let groups = groups_1d(info, n.div_ceil(self.wg).max(1) as u64)?;
        if n > 0 {
            // Every kind writes the same per-Gaussian buffers (and its own); every later pass
            // of the submission is shared.
            passes.record_project(rec, v, scene, groups)?;
        }
        stamp(rec, "project")?;
        if n > 0 {
            let bindings = ShColorBindings {
                params: v.params,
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
            Some(count),
            &g.scan,
        )?;
        // The u32 count wraps past 2^32 intersections, possible only where n x tiles reaches it:
        // then mark the count "too many" (u32::MAX), which the frame reports as an error.
        if n > 0 && u64::from(n) * u64::from(v.frame.num_tiles()) >= 1 << 32 {
            let bindings = IsectWrapCheckBindings {
                tiles_touched_sorted: &g.tiles_touched_sorted,
                isect_offsets: &g.isect_offsets,
                count,
            };
            let groups = groups_1d(info, n.div_ceil(self.wg) as u64)?;
            rec.dispatch(&self.isect_wrap_check, &bindings, bytemuck::bytes_of(&n), groups)?;
        }
        stamp(rec, "scan")
    }

    /// Records emit, the tile sort, the tile ranges and the blend into `outputs` (colour,
    /// alpha, depth, median depth, n_contrib, final T; and the kind's own). `isect_len`
    /// intersections are sorted; with `capacity_mode` the list is first filled with the sentinel
    /// key `num_tiles` (which sorts behind every real tile and which tile_ranges ignores), so
    /// `isect_len` may exceed the real count, and emit drops entries past it. With `stamps`,
    /// timestamps "raster" and one after each of the last four [`STAGES`](super::STAGES).
    #[allow(clippy::too_many_arguments)]
    pub(super) fn record_raster<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        v: &FrameView<'a>,
        isect_len: u32,
        capacity_mode: bool,
        outputs: [&'a Buffer; 6],
        options: &RenderOptions,
        stamps: bool,
    ) -> Result<()> {
        let (frame, g, px, is) = (&v.frame, v.gaussians, v.pixels, v.isect()?);
        let info = self.ctx.info();
        let num_tiles = frame.num_tiles();
        let stamp = |rec: &mut Recorder<'a>, label: &str| if stamps { rec.timestamp(label) } else { Ok(()) };
        let passes = self.kind(frame.kind)?;
        let extras = v.pixel_extras()?;
        if options.poison {
            for b in [&is.tile_keys, &is.gaussian_ids].into_iter().chain(outputs) {
                rec.fill(b, POISON, None)?;
            }
            for b in extras.iter().flat_map(|e| &e.buffers) {
                rec.fill(b, POISON, None)?;
            }
        }
        stamp(rec, "raster")?;
        let bits = if capacity_mode {
            rec.fill(&is.tile_keys, num_tiles, Some(4 * u64::from(isect_len)))?;
            // Entries past the real count also name Gaussian n, past every real one: the
            // deterministic backward sorts the list by Gaussian and reduces per Gaussian
            // (their partials are 0, and sorted last they disturb no real Gaussian's run).
            rec.no_barrier_next();
            rec.fill(&is.gaussian_ids, frame.n, Some(4 * u64::from(isect_len)))?;
            tile_bits(num_tiles + 1)
        } else {
            tile_bits(num_tiles)
        };
        if isect_len > 0 {
            let push = EmitPush { n: frame.n, num_isect: isect_len };
            let groups = groups_1d(info, frame.n.div_ceil(self.wg) as u64)?;
            let bindings = EmitBindings {
                params: v.params,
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
        passes.record_blend(rec, v, outputs)?;
        stamp(rec, "blend")
    }
}
