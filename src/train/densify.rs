//! Adaptive density control on the GPU (Inria's `densify_and_prune`): per-Gaussian decisions
//! (glsl/train/densify_decide.comp), stream compaction of the kept / cloned / split Gaussians, one
//! gather per parameter and moment buffer (glsl/primitives/gather_rows.comp), and the split samples
//! (glsl/train/densify_split.comp). The new scene is laid out `[kept | clones | split samples ×2]`;
//! kept Gaussians keep their Adam moments, new ones start at zero as in 3DGS.
//!
//! Every attribute of the scene's [`Schema`](crate::attributes::Schema) is gathered the same
//! way; its [`DensifyRule`] says what the new rows get: a copy of the parent (`Copy`), the split
//! pass's samples (`SplitSample`: centres) and shrunk scales (`SplitShrink`: log-scales), or a
//! fixed value (`Fill`).

use std::sync::Arc;

use crate::attributes::DensifyRule;
use crate::error::{Error, Result};
use crate::kernels::{groups_1d, Compact, Gather};
use crate::render::{GpuScene, MemoryReport, MemoryScale};
use crate::shaders::{self, spec};
use crate::vk::{Buffer, Context, Memory, Pass, Recorder};

/// Thresholds of one densification step (defaults: the 3DGS paper's).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DensifyParams {
    /// Mean view-space gradient norm that triggers densification (0.0002).
    pub grad_threshold: f32,
    /// Largest scale below which a Gaussian is cloned, above which it is split
    /// (percent_dense 0.01 × scene extent).
    pub dense_scale_limit: f32,
    /// Opacity below which a Gaussian is pruned (0.005).
    pub prune_opacity: f32,
    /// Screen radius (pixels) above which a Gaussian is pruned; 0 = off (3DGS: 20 after the
    /// first opacity reset).
    pub prune_screen_radius: f32,
    /// World scale above which a Gaussian is pruned; 0 = off (3DGS: 0.1 × extent, with the above).
    pub prune_world_scale: f32,
    /// Upper bound on the Gaussian count: clones, then splits, are dropped beyond it.
    pub max_gaussians: u32,
    /// Seed of the split samples.
    pub seed: u32,
}

impl DensifyParams {
    pub fn paper_defaults(scene_extent: f32) -> Self {
        Self {
            grad_threshold: 0.0002,
            dense_scale_limit: 0.01 * scene_extent,
            prune_opacity: 0.005,
            prune_screen_radius: 0.0,
            prune_world_scale: 0.0,
            max_gaussians: u32::MAX,
            seed: 0,
        }
    }
}

/// Per-Gaussian statistics gathered between densifications (the backward's accumulators).
#[derive(Clone, Copy)]
pub struct DensifyStats<'a> {
    /// Σ of view-space mean-gradient norms (f32, Inria's NDC units).
    pub grad_accum: &'a Buffer,
    /// How many views each Gaussian was visible in (u32).
    pub grad_count: &'a Buffer,
    /// Largest screen radius seen (f32); `None` when not tracked (screen-size pruning off).
    pub max_radii: Option<&'a Buffer>,
}

/// What a densification step did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DensifyReport {
    pub before: u32,
    pub kept: u32,
    pub cloned: u32,
    pub split: u32,
    pub pruned: u32,
    pub after: u32,
}

crate::bindings! {
    /// glsl/train/densify_decide.comp.
    struct DecideBindings {
        log_scales: "LogScales",
        opacity_logits: "OpacityLogits",
        grad_accum: "GradAccum",
        grad_count: "GradCount",
        max_radii: "MaxRadii",
        keep_flags: "KeepFlags",
        clone_flags: "CloneFlags",
        split_flags: "SplitFlags",
    }
}

crate::bindings! {
    /// glsl/train/densify_split.comp.
    struct SplitBindings {
        means: "Means",
        log_scales: "LogScales",
        quats: "Quats",
    }
}

pub struct Densifier {
    decide: Pass<DecideBindings<'static>>,
    split: Pass<SplitBindings<'static>>,
    compact: Compact,
    gather: Gather,
    wg: u32,
    /// GPU milliseconds of the last `run` (both submissions).
    last_gpu_ms: std::cell::Cell<f64>,
    /// The buffers the last `run` held only while it ran (flags, id lists, compaction scratch,
    /// source ids), for the training profile's peak.
    last_scratch: std::cell::RefCell<MemoryReport>,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct DecidePush {
    n: u32,
    grad_threshold: f32,
    dense_scale_limit: f32,
    prune_opacity: f32,
    prune_screen_radius: f32,
    prune_world_scale: f32,
    /// Scale axes: 3 for 3D Gaussians, 2 for surfels (the third log-scale is ignored).
    axes: u32,
}

impl Densifier {
    pub fn new(ctx: &Arc<Context>) -> Result<Self> {
        let wg = ctx.info().workgroup_size(128);
        Ok(Self {
            decide: Pass::new(ctx, shaders::DENSIFY_DECIDE, &[(spec::WORKGROUP, wg)])?,
            split: Pass::new(ctx, shaders::DENSIFY_SPLIT, &[(spec::WORKGROUP, wg)])?,
            compact: Compact::new(ctx)?,
            gather: Gather::new(ctx)?,
            wg,
            last_gpu_ms: std::cell::Cell::new(0.0),
            last_scratch: Default::default(),
        })
    }

    /// The transient buffers of the last [`run`](Self::run) (flags, id lists, compaction
    /// scratch, source ids: freed when it returned), for a training profile's peak.
    pub fn last_scratch(&self) -> MemoryReport {
        self.last_scratch.borrow().clone()
    }

    /// GPU milliseconds of the last [`run`](Self::run) (0 before any, or without timestamps).
    pub fn last_gpu_ms(&self) -> f64 {
        self.last_gpu_ms.get()
    }

    /// One densify-and-prune step. Returns the new scene, its moments and a report (the
    /// caller starts fresh statistics for the new scene). Reads back three counts (once per densification, not per frame).
    pub fn run(
        &self,
        ctx: &Arc<Context>,
        scene: &GpuScene,
        exp_avg: &GpuScene,
        exp_avg_sq: &GpuScene,
        stats: &DensifyStats<'_>,
        params: &DensifyParams,
    ) -> Result<(GpuScene, GpuScene, GpuScene, DensifyReport)> {
        self.run_masked(ctx, scene, exp_avg, exp_avg_sq, stats, params, None)
    }

    /// [`run`](Self::run) where only the Gaussians with `eligible[i]` may be kept, cloned or
    /// split: every other one is pruned (target-specific training's semantic densification,
    /// `IdentityTraining::targets`). With a mask the decisions make a round trip through the
    /// host (three flag arrays down, masked, up): densification steps are rare, so this costs
    /// little beside a step.
    #[allow(clippy::too_many_arguments)]
    pub fn run_masked(
        &self,
        ctx: &Arc<Context>,
        scene: &GpuScene,
        exp_avg: &GpuScene,
        exp_avg_sq: &GpuScene,
        stats: &DensifyStats<'_>,
        params: &DensifyParams,
        eligible: Option<&[bool]>,
    ) -> Result<(GpuScene, GpuScene, GpuScene, DensifyReport)> {
        let n = scene.len();
        if let Some(e) = eligible {
            if e.len() != n as usize {
                return Err(Error::InvalidArgument(format!(
                    "densify: an eligibility mask of {} for {n} Gaussians",
                    e.len()
                )));
            }
        }
        // Surfels (2DGS): the largest scale, the split samples and their shrink use the two
        // tangent axes only (the reference samples the split with std 0 along the normal), so
        // the ignored third log-scale is never read nor changed.
        let axes: u32 = match scene.kind() {
            crate::scene::SplatKind::Surfel2d => 2,
            crate::scene::SplatKind::Gaussian3d => 3,
        };
        let zero_radii;
        let max_radii = match stats.max_radii {
            Some(b) => b,
            None => {
                zero_radii = Buffer::from_slice(ctx, "max_radii (untracked)", &vec![0.0f32; n.max(1) as usize])?;
                &zero_radii
            }
        };
        let schema = scene.schema();
        if exp_avg.len() != n || exp_avg_sq.len() != n || exp_avg.schema() != schema || exp_avg_sq.schema() != schema {
            return Err(Error::InvalidArgument("densify: moments do not match the scene".into()));
        }
        let cap = n.max(1) as usize;
        let flags: Vec<Buffer> = ["keep_flags", "clone_flags", "split_flags"]
            .iter()
            .map(|name| Buffer::with_len::<u32>(ctx, name, cap))
            .collect::<Result<_>>()?;
        let lists: Vec<Buffer> = ["kept_ids", "clone_ids", "split_ids"]
            .iter()
            .map(|name| Buffer::with_len::<u32>(ctx, name, cap))
            .collect::<Result<_>>()?;
        let counts: Vec<Buffer> = (0..3)
            .map(|i| Buffer::new(ctx, &format!("densify count {i}"), 4, Memory::Device))
            .collect::<Result<_>>()?;
        let scratch = self.compact.scratch(ctx, cap)?;
        let mut gpu_ns = 0.0;
        {
            let mut rec = Recorder::new(ctx)?;
            rec.timestamp("start")?;
            let push = DecidePush {
                n,
                grad_threshold: params.grad_threshold,
                dense_scale_limit: params.dense_scale_limit,
                prune_opacity: params.prune_opacity,
                prune_screen_radius: params.prune_screen_radius,
                prune_world_scale: params.prune_world_scale,
                axes,
            };
            if n > 0 {
                let groups = groups_1d(ctx.info(), n.div_ceil(self.wg) as u64)?;
                let bindings = DecideBindings {
                    log_scales: scene.log_scales(),
                    opacity_logits: scene.opacity_logits(),
                    grad_accum: stats.grad_accum,
                    grad_count: stats.grad_count,
                    max_radii,
                    keep_flags: &flags[0],
                    clone_flags: &flags[1],
                    split_flags: &flags[2],
                };
                rec.dispatch(&self.decide, &bindings, bytemuck::bytes_of(&push), groups)?;
            }
            if let (Some(mask), true) = (eligible, n > 0) {
                rec.timestamp("end")?;
                gpu_ns += rec.submit_and_wait()?.between("start", "end").unwrap_or(0.0);
                for f in &flags {
                    let mut v = f.download::<u32>(n as usize)?;
                    for (flag, &ok) in v.iter_mut().zip(mask) {
                        if !ok {
                            *flag = 0;
                        }
                    }
                    f.upload(&v)?;
                }
                rec = Recorder::new(ctx)?;
                rec.timestamp("start")?;
            }
            for i in 0..3 {
                self.compact.record(&mut rec, &flags[i], n, &lists[i], &counts[i], &scratch)?;
            }
            rec.timestamp("end")?;
            gpu_ns += rec.submit_and_wait()?.between("start", "end").unwrap_or(0.0);
        }
        let read = |b: &Buffer| -> Result<u32> { Ok(b.download::<u32>(1)?[0]) };
        let (kept_flagged, cloned_flagged, split_flagged) = (read(&counts[0])?, read(&counts[1])?, read(&counts[2])?);
        // Respect the cap: drop clones first, then splits; a split that is dropped keeps its
        // parent unchanged (each split adds one Gaussian net).
        let cap_total = params.max_gaussians.max(kept_flagged + split_flagged);
        let cloned = cloned_flagged.min(cap_total - kept_flagged - split_flagged);
        let split = split_flagged.min(cap_total - kept_flagged - split_flagged - cloned);
        let unsplit = split_flagged - split;
        let kept = kept_flagged + unsplit;
        let after = kept + cloned + 2 * split;
        let report = DensifyReport { before: n, kept, cloned, split, pruned: n - kept_flagged - split_flagged, after };

        // Source index of every new row: [kept | clones | splits | splits].
        let source = Buffer::with_len::<u32>(ctx, "densify source ids", after.max(1) as usize)?;
        let new_scene = GpuScene::buffer_set(ctx, schema, after, "scene")?;
        let new_m = GpuScene::buffer_set(ctx, schema, after, "exp_avg")?;
        let new_v = GpuScene::buffer_set(ctx, schema, after, "exp_avg_sq")?;
        {
            let mut rec = Recorder::new(ctx)?;
            rec.timestamp("start")?;
            // Rows: [kept | unsplit parents | clones | split samples | split samples].
            rec.copy_region(&lists[0], 0, &source, 0, u64::from(kept_flagged) * 4)?;
            rec.no_barrier_next();
            rec.copy_region(
                &lists[2],
                u64::from(split) * 4,
                &source,
                u64::from(kept_flagged) * 4,
                u64::from(unsplit) * 4,
            )?;
            rec.no_barrier_next();
            rec.copy_region(&lists[1], 0, &source, u64::from(kept) * 4, u64::from(cloned) * 4)?;
            for rep in 0..2u64 {
                rec.no_barrier_next();
                let at = u64::from(kept + cloned) + rep * u64::from(split);
                rec.copy_region(&lists[2], 0, &source, at * 4, u64::from(split) * 4)?;
            }
            for (old, new) in [(scene, &new_scene), (exp_avg, &new_m), (exp_avg_sq, &new_v)] {
                for ((spec, src), dst) in old.attributes().zip(new.iter()) {
                    self.gather.record_rows(&mut rec, src, spec.width, &source, dst, after)?;
                }
            }
            // New Gaussians start with zero moments, and at their value where the rule fills.
            let new_rows =
                |width: u32| (u64::from(kept) * u64::from(width) * 4, u64::from(after - kept) * u64::from(width) * 4);
            for set in [&new_m, &new_v] {
                for (dst, spec) in set.iter().zip(schema.attributes()) {
                    let (from, bytes) = new_rows(spec.width);
                    rec.fill_region(dst, from, bytes, 0)?;
                }
            }
            for (dst, spec) in new_scene.iter().zip(schema.attributes()) {
                if let DensifyRule::Fill(value) = spec.densify {
                    let (from, bytes) = new_rows(spec.width);
                    rec.fill_region(dst, from, bytes, value.to_bits())?;
                }
            }
            if split > 0 {
                let push = [kept + cloned, 2 * split, params.seed, axes];
                let groups = groups_1d(ctx.info(), (2 * split).div_ceil(self.wg) as u64)?;
                let bindings = SplitBindings { means: &new_scene[0], log_scales: &new_scene[1], quats: &new_scene[2] };
                rec.dispatch(&self.split, &bindings, bytemuck::bytes_of(&push), groups)?;
            }
            rec.timestamp("end")?;
            gpu_ns += rec.submit_and_wait()?.between("start", "end").unwrap_or(0.0);
        }
        self.last_gpu_ms.set(gpu_ns / 1e6);
        let mut scratch_report = MemoryReport::default();
        let gauss = MemoryScale::Gaussian;
        for b in flags.iter().chain(&lists) {
            scratch_report.add(gauss, format!("densification scratch: {}", b.name()), b.size(), u64::from(n.max(1)));
        }
        scratch_report.add(gauss, "densification scratch: compaction", scratch.bytes(), u64::from(n.max(1)));
        scratch_report.add(gauss, "densification scratch: source ids", source.size(), u64::from(after.max(1)));
        *self.last_scratch.borrow_mut() = scratch_report;
        Ok((
            GpuScene::from_buffers(schema, new_scene, after)?.with_kind(scene.kind()),
            GpuScene::from_buffers(schema, new_m, after)?,
            GpuScene::from_buffers(schema, new_v, after)?,
            report,
        ))
    }
}
