//! [`BackwardState`]: the backward's pipelines (per splat kind, built on first use) and scratch
//! (the screen-space records, the deterministic mode's sort and partials, the host uploads), and
//! the recording of its stages over a frame's buffers ([`FrameView`]).

use std::sync::Arc;

use super::{BackwardMode, GpuGradients, PixelGradients, BACKWARD_STAGES};
use crate::error::{Error, Result};
use crate::kernels::{groups_1d, RadixSort};
use crate::render::bindings::{BackwardReduceBindings, IotaBindings, ShBackwardBindings};
use crate::render::buffers::FrameView;
use crate::render::frame::{grown_wide, tile_bits, Frame};
use crate::render::gpu_scene::{check_storage_range, check_wide_range};
use crate::render::kind::{self, BackwardPasses, KindSpec};
use crate::render::{BlendBackwardShape, GpuScene, MemoryReport, MemoryScale};
use crate::scene::SplatKind;
use crate::shaders::{self, spec};
use crate::vk::{Buffer, Context, Pass, Recorder};

/// Workgroup size of the per-Gaussian backward passes.
const BACKWARD_WG: u32 = 128;

/// One kind's backward stages: its own passes, and the shared reduce and sh_backward
/// specialised with its record length.
struct KindStages {
    passes: BackwardPasses,
    reduce: Pass<BackwardReduceBindings<'static>>,
    sh_backward: Pass<ShBackwardBindings<'static>>,
}

impl KindStages {
    fn new(ctx: &Arc<Context>, kind: SplatKind, blend_wg: u32, bounds: bool, wg: u32) -> Result<Self> {
        let per_record = [(spec::WORKGROUP, wg), (spec::RECORD_LEN, KindSpec::of(kind).record_len)];
        Ok(Self {
            passes: BackwardPasses::new(ctx, kind, blend_wg, bounds, wg)?,
            reduce: Pass::new(ctx, shaders::BACKWARD_REDUCE, &per_record)?,
            sh_backward: Pass::new(ctx, shaders::SH_BACKWARD, &per_record)?,
        })
    }
}

/// The deterministic mode's scratch: capacity (intersections), the sort keys (Gaussian ids),
/// the sort values (intersection indices) and the per-intersection partials.
struct DetScratch {
    capacity: u32,
    sorted_gids: Buffer,
    sorted_isect: Buffer,
    partials: Buffer,
}

/// The host-side pixel gradients' upload buffers (capacity in pixels).
pub(super) struct HostUploads {
    pub(super) pixels: u32,
    pub(super) rgb: Buffer,
    pub(super) depth: Buffer,
    pub(super) alpha: Buffer,
    pub(super) normal: Buffer,
    pub(super) distortion: Buffer,
    pub(super) median_depth: Buffer,
}

impl HostUploads {
    fn all(&self) -> [&Buffer; 6] {
        [&self.rgb, &self.depth, &self.alpha, &self.normal, &self.distortion, &self.median_depth]
    }
}

/// Pipelines and scratch of the backward, built on first use.
pub(super) struct BackwardState {
    /// By [`kind::index`]; the 3DGS stages are built with the state, the others at their kind's
    /// first backward.
    kinds: [Option<KindStages>; 2],
    iota: Pass<IotaBindings<'static>>,
    wg: u32,
    /// Capacity in floats, buffer, capacity in splats.
    grad2d: Option<(u64, Buffer, u32)>,
    det: Option<DetScratch>,
    /// `backward_host` uploads.
    pub(super) host: Option<HostUploads>,
    dummy: Buffer,
    /// GPU ms of each of [`BACKWARD_STAGES`] in the last backward.
    pub(super) stage_ms: Vec<(&'static str, f64)>,
    /// The blend backward's workgroup size as asked for (the profile's `blend_backward_wg`
    /// unless `set_blend_backward_workgroup` chose another); every kind takes the same.
    pub(super) blend_wg: u32,
    /// The renderer's alpha boxes, for the kinds that have them.
    bounds: bool,
}

impl BackwardState {
    /// `blend_wg`: the blend backward's workgroup size (rounded to the device);
    /// `bounds`: the blend backwards' slot ranges (`Renderer::set_alpha_bounds`).
    pub(super) fn new(ctx: &Arc<Context>, blend_wg: u32, bounds: bool) -> Result<Self> {
        let info = ctx.info();
        if !info.has_subgroup_ops(&["basic", "arithmetic", "vote"]) {
            return Err(Error::NoDevice(format!(
                "{} lacks subgroup arithmetic/vote, which the blend backward needs",
                info.name
            )));
        }
        let wg = info.workgroup_size(BACKWARD_WG);
        let gaussian = KindStages::new(ctx, SplatKind::Gaussian3d, blend_wg, bounds, wg)?;
        Ok(Self {
            kinds: [Some(gaussian), None],
            iota: Pass::new(ctx, shaders::IOTA_U32, &[(spec::WORKGROUP, wg)])?,
            wg,
            grad2d: None,
            det: None,
            host: None,
            dummy: Buffer::with_len::<u32>(ctx, "backward dummy", 1)?,
            stage_ms: Vec::new(),
            blend_wg,
            bounds,
        })
    }

    /// The blend backward's workgroup size as built (every kind's is the same).
    pub(super) fn blend_workgroup(&self) -> u32 {
        self.kinds.iter().flatten().next().map_or(self.blend_wg, |k| k.passes.shape().workgroup)
    }

    /// The launch shape of `kind`'s blend backward (`None` before its first backward).
    pub(super) fn shape(&self, kind: SplatKind) -> Option<BlendBackwardShape> {
        self.kinds[kind::index(kind)].as_ref().map(|k| k.passes.shape())
    }

    fn stages(&self, kind: SplatKind) -> Result<&KindStages> {
        self.kinds[kind::index(kind)].as_ref().ok_or_else(|| Error::InvalidArgument("backward passes missing".into()))
    }

    /// Builds the frame's kind's stages and grows the records (and, deterministic, the
    /// per-intersection scratch) for `frame` with `num_isect` intersections.
    pub(super) fn prepare(
        &mut self,
        ctx: &Arc<Context>,
        frame: &Frame,
        num_isect: u32,
        mode: BackwardMode,
    ) -> Result<()> {
        let slot = &mut self.kinds[kind::index(frame.kind)];
        if slot.is_none() {
            *slot = Some(KindStages::new(ctx, frame.kind, self.blend_wg, self.bounds, self.wg)?);
        }
        // grad2d and the deterministic partials are reached through device addresses past the
        // storage-buffer range (every pass that binds them has a wide variant, vk::wide).
        let kg = u64::from(KindSpec::of(frame.kind).record_len);
        let want = kg * u64::from(frame.n.max(1));
        if self.grad2d.as_ref().is_none_or(|(cap, _, _)| *cap < want) {
            self.grad2d = None;
            let gaussians = grown_wide(ctx, frame.n, 4 * kg).max(1);
            let cap = u64::from(gaussians) * kg;
            check_wide_range(ctx, "grad2d", 4 * cap)?;
            self.grad2d = Some((cap, Buffer::with_len::<f32>(ctx, "grad2d", cap as usize)?, gaussians));
        }
        let want = kg * u64::from(num_isect.max(1));
        if mode == BackwardMode::Deterministic
            && self.det.as_ref().is_none_or(|d| d.capacity < num_isect || d.partials.size() / 4 < want)
        {
            self.det = None;
            let cap = grown_wide(ctx, num_isect, 4 * kg).max(1);
            check_wide_range(ctx, "isect_partials", 4 * kg * u64::from(cap))?;
            self.det = Some(DetScratch {
                capacity: cap,
                sorted_gids: Buffer::with_len::<u32>(ctx, "backward sorted gaussian ids", cap as usize)?,
                sorted_isect: Buffer::with_len::<u32>(ctx, "backward sorted intersections", cap as usize)?,
                partials: Buffer::with_len::<f32>(ctx, "isect_partials", kg as usize * cap as usize)?,
            });
        }
        Ok(())
    }

    /// The screen-space records of the last backward.
    pub(super) fn grad2d(&self) -> Result<&Buffer> {
        self.grad2d.as_ref().map(|(_, b, _)| b).ok_or_else(|| Error::InvalidArgument("backward: no grad2d".into()))
    }

    /// Bound where a pass reads nothing.
    pub(super) fn dummy(&self) -> &Buffer {
        &self.dummy
    }

    /// Deterministic mode with intersections: the Gaussian ids and intersection indices sorted
    /// by Gaussian (what the colour's reduce walked; the feature chunks reduce over the same).
    pub(super) fn sorted(&self, mode: BackwardMode, num_isect: u32) -> Option<(&Buffer, &Buffer)> {
        match (mode, self.det.as_ref()) {
            (BackwardMode::Deterministic, Some(det)) if num_isect > 0 => Some((&det.sorted_gids, &det.sorted_isect)),
            _ => None,
        }
    }

    /// Records zeroing the records, the kind's blend backward and, deterministic, the sort of
    /// the intersections by Gaussian and the fixed-order reduce (timestamps "zero",
    /// "blend_backward", "det_sort", "det_reduce").
    #[allow(clippy::too_many_arguments)]
    pub(super) fn record_screen<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        ctx: &Context,
        v: &FrameView<'a>,
        sort: &'a RadixSort,
        pixel_grads: &PixelGradients<'a>,
        mode: BackwardMode,
        num_isect: u32,
    ) -> Result<()> {
        let missing = || Error::InvalidArgument("backward: frame buffers missing".into());
        let stages = self.stages(v.frame.kind)?;
        let info = ctx.info();
        let n = v.frame.n;
        let kg = u64::from(KindSpec::of(v.frame.kind).record_len);
        let grad2d = self.grad2d()?;
        let det = match mode {
            BackwardMode::Deterministic => Some(self.det.as_ref().ok_or_else(missing)?),
            _ => None,
        };
        rec.fill(grad2d, 0, Some(4 * kg * u64::from(n.max(1))))?;
        if let (Some(det), true) = (det, num_isect > 0) {
            rec.no_barrier_next();
            rec.fill(&det.partials, 0, Some(4 * kg * u64::from(num_isect)))?;
        }
        rec.timestamp("zero")?;
        if num_isect == 0 {
            return Ok(());
        }
        let is = v.isect()?;
        let flags = u32::from(pixel_grads.depth.is_some())
            | (u32::from(pixel_grads.alpha.is_some()) << 1)
            | (u32::from(pixel_grads.normal.is_some()) << 2)
            | (u32::from(pixel_grads.distortion.is_some()) << 3)
            | (u32::from(pixel_grads.median_depth.is_some()) << 4);
        let partials = det.map_or(&self.dummy, |d| &d.partials);
        stages.passes.record_blend(rec, v, pixel_grads, grad2d, partials, mode, bytemuck::bytes_of(&flags))?;
        rec.timestamp("blend_backward")?;
        if let Some(det) = det {
            let groups = groups_1d(info, num_isect.div_ceil(self.wg) as u64)?;
            rec.copy(&is.gaussian_ids, &det.sorted_gids, 4 * u64::from(num_isect))?;
            rec.dispatch(&self.iota, &IotaBindings { dst: &det.sorted_isect }, bytemuck::bytes_of(&num_isect), groups)?;
            // Ids up to n: a frame recorded with a capacity names Gaussian n past its count.
            let bits = tile_bits(n + 1).max(1);
            sort.record(rec, &det.sorted_gids, Some(&det.sorted_isect), num_isect, 0, bits, &is.sort)?;
            rec.timestamp("det_sort")?;
            let push = [num_isect, n];
            let per_gaussian = groups_1d(info, n.div_ceil(self.wg) as u64)?;
            let bindings = BackwardReduceBindings {
                sorted_gids: &det.sorted_gids,
                sorted_isect: &det.sorted_isect,
                isect_partials: &det.partials,
                grad2d,
            };
            rec.dispatch(&stages.reduce, &bindings, bytemuck::cast_slice(&push), per_gaussian)?;
            rec.timestamp("det_reduce")?;
        }
        Ok(())
    }

    /// Records sh_backward and the kind's project backward (timestamp "sh_backward"; nothing
    /// for an empty scene).
    pub(super) fn record_params<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        ctx: &Context,
        v: &FrameView<'a>,
        scene: &'a GpuScene,
        grads: &'a GpuGradients,
    ) -> Result<()> {
        let n = v.frame.n;
        if n == 0 {
            return Ok(());
        }
        let stages = self.stages(v.frame.kind)?;
        let grad2d = self.grad2d()?;
        let g = v.gaussians;
        let groups = groups_1d(ctx.info(), n.div_ceil(self.wg) as u64)?;
        let bindings = ShBackwardBindings {
            params: v.params,
            means: scene.means(),
            sh: scene.sh(),
            tiles_touched: &g.tiles_touched,
            clamped_mask: &g.clamped_mask,
            grad2d,
            grad_sh: grads.sh(),
            grad_means: grads.means(),
        };
        rec.dispatch(&stages.sh_backward, &bindings, &[], groups)?;
        rec.timestamp("sh_backward")?;
        stages.passes.record_project(rec, v, scene, grads, grad2d, groups)
    }

    /// Keeps the GPU time of each of [`BACKWARD_STAGES`] from `timings` (a stage that did not
    /// run reads 0).
    pub(super) fn keep_stage_ms(&mut self, timings: &crate::vk::Timings) {
        let mut stage_ms = Vec::with_capacity(BACKWARD_STAGES.len());
        let mut prev = "start";
        for stage in BACKWARD_STAGES {
            let ms = timings.between(prev, stage).map(|ns| ns / 1e6);
            stage_ms.push((stage, ms.unwrap_or(0.0)));
            if ms.is_some() {
                prev = stage;
            }
        }
        self.stage_ms = stage_ms;
    }

    /// Makes the host uploads hold at least `pixels` pixels.
    pub(super) fn ensure_host(&mut self, ctx: &Arc<Context>, pixels: u32) -> Result<()> {
        if self.host.as_ref().is_some_and(|h| h.pixels >= pixels) {
            return Ok(());
        }
        self.host = None;
        let p = pixels as usize;
        let b = |name: &str, words: usize| -> Result<Buffer> {
            check_storage_range(ctx, name, 4 * words as u64)?;
            Buffer::with_len::<f32>(ctx, name, words.max(1))
        };
        self.host = Some(HostUploads {
            pixels,
            rgb: b("grad rgb", 3 * p)?,
            depth: b("grad depth", p)?,
            alpha: b("grad alpha", p)?,
            normal: b("grad normal", 3 * p)?,
            distortion: b("grad distortion", p)?,
            median_depth: b("grad median depth", p)?,
        });
        Ok(())
    }

    /// The scratch at its current capacities.
    pub(super) fn memory_report(&self, r: &mut MemoryReport) {
        if let Some((_, b, gaussians)) = &self.grad2d {
            r.add(MemoryScale::Gaussian, "backward: grad2d", b.size(), u64::from(*gaussians));
        }
        if let Some(det) = &self.det {
            for b in [&det.sorted_gids, &det.sorted_isect, &det.partials] {
                r.add(MemoryScale::Intersection, format!("backward: {}", b.name()), b.size(), u64::from(det.capacity));
            }
        }
        if let Some(h) = &self.host {
            for b in h.all() {
                r.add(
                    MemoryScale::Pixel,
                    format!("backward: {} (host uploads)", b.name()),
                    b.size(),
                    u64::from(h.pixels.max(1)),
                );
            }
        }
        r.add(MemoryScale::Fixed, "backward: dummy", self.dummy.size(), 0);
    }
}
