//! MCMC densification (3D Gaussian Splatting as Markov Chain Monte Carlo, Kheradmand et al.
//! 2024; gsplat's `MCMCStrategy`) on the GPU: instead of cloning and splitting by gradient,
//! every refinement step
//!
//! 1. **relocates** the dead Gaussians (opacity ≤ `min_opacity`) onto live ones drawn with
//!    probability ∝ opacity (glsl/train/mcmc_weights.comp, an integer scan, mcmc_sample.comp),
//!    the drawn source and its copies sharing its opacity and scale so they render like it
//!    did (mcmc_relocate.comp, the paper's equation 9); the sources' and copies' Adam moments
//!    restart at zero;
//! 2. **grows** the scene by `growth` (5 %) up to the Gaussian budget, the new Gaussians drawn
//!    from all by opacity the same way and appended (zero moments);
//!
//! and after every Adam step the position **noise** (mcmc_noise.comp) lets nearly transparent
//! Gaussians wander through the scene, while the **opacity and scale regularisers**
//! (mcmc_regularize.comp) push unused Gaussians towards death, where relocation recycles them.
//!
//! Every draw is exact integer arithmetic on a counter-based hash (the weights are opacities
//! quantised to integers so their inclusive scan is an exact CDF), the counts integer atomics:
//! a refinement is bit-identical for a seed on every device, with or without
//! `--deterministic`. The scene is rebuilt by the same row gather as densification
//! (`kernels::Gather`), one list for the parameters and one for the moments (an index past the
//! rows gathers zeros), so every attribute of the schema follows its Gaussian.

use std::sync::Arc;

use crate::error::{Error, Result};
use crate::kernels::{groups_1d, Compact, Gather, Scan, ScanKind};
use crate::render::GpuScene;
use crate::scene::SplatKind;
use crate::shaders::{self, spec};
use crate::vk::{Buffer, Context, Pass, Recorder};

/// The most copies one relocation shares a Gaussian among (gsplat's `n_max`, the binomial
/// table's size): a Gaussian drawn more often is treated as drawn 50 times.
pub const MAX_COPIES: u32 = 51;

/// One refinement's settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct McmcParams {
    /// The Gaussian budget (`--max-gaussians`; gsplat's `cap_max`).
    pub max_gaussians: u32,
    /// Opacity at or below which a Gaussian is dead and relocated (0.005).
    pub min_opacity: f32,
    /// Growth per refinement: the target count is ⌊growth · N⌋, capped by the budget (1.05).
    pub growth: f64,
    /// Seed of the draws.
    pub seed: u32,
}

impl McmcParams {
    /// gsplat's defaults with budget `max_gaussians`.
    pub fn new(max_gaussians: u32, seed: u32) -> Self {
        Self { max_gaussians, min_opacity: 0.005, growth: 1.05, seed }
    }

    /// How many Gaussians a refinement of `n` adds (gsplat: `min(cap_max, int(1.05 · n)) − n`,
    /// never negative).
    pub fn growth_of(&self, n: u32) -> u32 {
        let target = ((self.growth * f64::from(n)).floor().min(f64::from(u32::MAX)) as u32).min(self.max_gaussians);
        target.saturating_sub(n)
    }
}

/// What a refinement did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct McmcReport {
    pub before: u32,
    /// Dead Gaussians found (all relocated, unless no Gaussian was alive).
    pub dead: u32,
    pub relocated: u32,
    pub added: u32,
    pub after: u32,
}

/// The outcome of one draw ([`Mcmc::draw`], for tests and tools).
#[derive(Clone, Debug)]
pub struct Draw {
    /// The integer weights of the draw (0 = cannot be drawn).
    pub weights: Vec<u32>,
    /// The drawn index of each sample.
    pub sampled: Vec<u32>,
    /// How often each Gaussian was drawn.
    pub counts: Vec<u32>,
    /// The dead flags (opacity ≤ min_opacity or NaN).
    pub dead: Vec<u32>,
}

/// What [`Mcmc::draw`] draws.
#[derive(Clone, Copy, Debug)]
pub struct DrawRequest {
    /// Gaussians to draw from.
    pub n: u32,
    /// Draws (with replacement).
    pub samples: u32,
    /// The relocation draw: only live Gaussians (opacity > `min_opacity`).
    pub exclude_dead: bool,
    pub min_opacity: f32,
    pub seed: u32,
}

crate::bindings! {
    /// glsl/train/mcmc_weights.comp.
    struct WeightBindings {
        opacity_logits: "OpacityLogits",
        weights: "Weights",
        dead_flags: "DeadFlags",
    }
}

crate::bindings! {
    /// glsl/train/mcmc_sample.comp.
    struct SampleBindings {
        cdf: "Cdf",
        total: "Total",
        sampled: "Sampled",
        sample_counts: "SampleCounts",
    }
}

crate::bindings! {
    /// glsl/train/mcmc_lists.comp.
    struct ListBindings {
        sample_counts: "SampleCounts",
        param_src: "ParamSrc",
        moment_src: "MomentSrc",
    }
}

crate::bindings! {
    /// glsl/train/mcmc_copies.comp.
    struct CopyBindings {
        sampled: "Sampled",
        dead_ids: "DeadIds",
        param_src: "ParamSrc",
        moment_src: "MomentSrc",
    }
}

crate::bindings! {
    /// glsl/train/mcmc_relocate.comp.
    struct RelocateBindings {
        param_src: "ParamSrc",
        sample_counts: "SampleCounts",
        opacity_logits: "OpacityLogits",
        log_scales: "LogScales",
    }
}

crate::bindings! {
    /// glsl/train/mcmc_noise.comp.
    struct NoiseBindings {
        opacity_logits: "OpacityLogits",
        log_scales: "LogScales",
        quats: "Quats",
        means: "Means",
    }
}

crate::bindings! {
    /// glsl/train/mcmc_regularize.comp.
    struct RegularizeBindings {
        opacity_logits: "OpacityLogits",
        log_scales: "LogScales",
        grad_opacity: "GradOpacity",
        grad_log_scales: "GradLogScales",
    }
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct WeightPush {
    n: u32,
    min_opacity: f32,
    scale: f32,
    exclude_dead: u32,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct RelocatePush {
    rows: u32,
    min_opacity: f32,
    axes: u32,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct NoisePush {
    n: u32,
    scaler: f32,
    seed: u32,
    axes: u32,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct RegularizePush {
    n: u32,
    opacity_coeff: f32,
    scale_coeff: f32,
    axes: u32,
}

/// The integer scale of the draw weights for `n` Gaussians: weights are round(opacity ·
/// scale) ≥ 1, so their total stays below 2³² (and the scale within f32's exact integers).
pub fn weight_scale(n: u32) -> f32 {
    let s = (u64::from(u32::MAX) / u64::from(n.max(1))).min(1 << 24);
    s as f32
}

/// The counter-based hash of glsl/lib/random.glsl (the host mirror, for exact tests).
pub fn hash_u32(v: u32) -> u32 {
    let state = v.wrapping_mul(747_796_405).wrapping_add(2_891_336_453);
    let word = ((state >> ((state >> 28) + 4)) ^ state).wrapping_mul(277_803_737);
    (word >> 22) ^ word
}

/// The index sample `j` of a draw with `seed` takes from the inclusive CDF `cdf` of integer
/// weights (glsl/train/mcmc_sample.comp's arithmetic on the host).
pub fn sample_index(cdf: &[u32], seed: u32, j: u32) -> Option<u32> {
    let total = *cdf.last()?;
    if total == 0 {
        return None;
    }
    let u = ((u64::from(hash_u32(seed ^ hash_u32(j))) * u64::from(total)) >> 32) as u32;
    Some(cdf.partition_point(|&c| c <= u) as u32)
}

fn axes_of(kind: SplatKind) -> u32 {
    match kind {
        SplatKind::Gaussian3d => 3,
        SplatKind::Surfel2d => 2,
    }
}

/// The MCMC passes and their pipelines.
pub struct Mcmc {
    weights: Pass<WeightBindings<'static>>,
    sample: Pass<SampleBindings<'static>>,
    lists: Pass<ListBindings<'static>>,
    copies: Pass<CopyBindings<'static>>,
    relocate: Pass<RelocateBindings<'static>>,
    noise: Pass<NoiseBindings<'static>>,
    regularize: Pass<RegularizeBindings<'static>>,
    scan: Scan,
    compact: Compact,
    gather: Gather,
    wg: u32,
    last_gpu_ms: std::cell::Cell<f64>,
}

/// The per-draw buffers for `n` Gaussians and `samples` draws.
struct DrawBuffers {
    weights: Buffer,
    dead_flags: Buffer,
    cdf: Buffer,
    total: Buffer,
    sampled: Buffer,
    counts: Buffer,
}

impl DrawBuffers {
    fn new(ctx: &Arc<Context>, n: u32, samples: u32) -> Result<Self> {
        let cap = n.max(1) as usize;
        Ok(Self {
            weights: Buffer::with_len::<u32>(ctx, "mcmc weights", cap)?,
            dead_flags: Buffer::with_len::<u32>(ctx, "mcmc dead flags", cap)?,
            cdf: Buffer::with_len::<u32>(ctx, "mcmc cdf", cap)?,
            total: Buffer::with_len::<u32>(ctx, "mcmc weight total", 1)?,
            sampled: Buffer::with_len::<u32>(ctx, "mcmc sampled ids", samples.max(1) as usize)?,
            counts: Buffer::with_len::<u32>(ctx, "mcmc sample counts", cap)?,
        })
    }
}

impl Mcmc {
    pub fn new(ctx: &Arc<Context>) -> Result<Self> {
        let wg = ctx.info().workgroup_size(128);
        let s = [(spec::WORKGROUP, wg)];
        Ok(Self {
            weights: Pass::new(ctx, shaders::MCMC_WEIGHTS, &s)?,
            sample: Pass::new(ctx, shaders::MCMC_SAMPLE, &s)?,
            lists: Pass::new(ctx, shaders::MCMC_LISTS, &s)?,
            copies: Pass::new(ctx, shaders::MCMC_COPIES, &s)?,
            relocate: Pass::new(ctx, shaders::MCMC_RELOCATE, &s)?,
            noise: Pass::new(ctx, shaders::MCMC_NOISE, &s)?,
            regularize: Pass::new(ctx, shaders::MCMC_REGULARIZE, &s)?,
            scan: Scan::new(ctx)?,
            compact: Compact::new(ctx)?,
            gather: Gather::new(ctx)?,
            wg,
            last_gpu_ms: std::cell::Cell::new(0.0),
        })
    }

    /// GPU milliseconds of the last [`refine`](Self::refine).
    pub fn last_gpu_ms(&self) -> f64 {
        self.last_gpu_ms.get()
    }

    fn groups(&self, ctx: &Arc<Context>, n: u32) -> Result<[u32; 3]> {
        groups_1d(ctx.info(), n.div_ceil(self.wg) as u64)
    }

    /// Records the weights, their scan (total into `b.total`) of `n` Gaussians' opacities.
    #[allow(clippy::too_many_arguments)]
    fn record_weights<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        opacity_logits: &'a Buffer,
        n: u32,
        min_opacity: f32,
        exclude_dead: bool,
        b: &'a DrawBuffers,
        scan_scratch: &'a crate::kernels::ScanScratch,
    ) -> Result<()> {
        let ctx = self.weights.context().clone();
        if n > 0 {
            let push = WeightPush { n, min_opacity, scale: weight_scale(n), exclude_dead: u32::from(exclude_dead) };
            let bindings = WeightBindings { opacity_logits, weights: &b.weights, dead_flags: &b.dead_flags };
            rec.dispatch(&self.weights, &bindings, bytemuck::bytes_of(&push), self.groups(&ctx, n)?)?;
        }
        self.scan.record(rec, &b.weights, &b.cdf, n, ScanKind::Inclusive, Some(&b.total), scan_scratch)
    }

    /// Records `samples` draws from `b.cdf` into `b.sampled`, their counts into `b.counts`.
    fn record_sample<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        n: u32,
        samples: u32,
        seed: u32,
        b: &'a DrawBuffers,
    ) -> Result<()> {
        rec.fill(&b.counts, 0, None)?;
        if samples == 0 {
            return Ok(());
        }
        let ctx = self.sample.context().clone();
        let push = [n, samples, seed];
        let bindings = SampleBindings { cdf: &b.cdf, total: &b.total, sampled: &b.sampled, sample_counts: &b.counts };
        rec.dispatch(&self.sample, &bindings, bytemuck::bytes_of(&push), self.groups(&ctx, samples)?)
    }

    /// One draw of `req.samples` Gaussians among `req.n` whose opacity logits are
    /// `opacity_logits`, read back. For tests and tools.
    pub fn draw(&self, ctx: &Arc<Context>, opacity_logits: &Buffer, req: &DrawRequest) -> Result<Draw> {
        let DrawRequest { n, samples, exclude_dead, min_opacity, seed } = *req;
        let b = DrawBuffers::new(ctx, n, samples)?;
        let scratch = self.scan.scratch(ctx, n.max(1) as usize)?;
        let mut rec = Recorder::new(ctx)?;
        self.record_weights(&mut rec, opacity_logits, n, min_opacity, exclude_dead, &b, &scratch)?;
        self.record_sample(&mut rec, n, samples, seed, &b)?;
        rec.submit_and_wait()?;
        Ok(Draw {
            weights: b.weights.download(n as usize)?,
            sampled: b.sampled.download(samples as usize)?,
            counts: b.counts.download(n as usize)?,
            dead: b.dead_flags.download(n as usize)?,
        })
    }

    /// Records the rebuild of `(scene, m, v)` into `rows` rows by the gather lists, then the
    /// relocation update of every drawn row.
    #[allow(clippy::too_many_arguments)]
    fn record_rebuild<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        old: [&'a GpuScene; 3],
        new: [&'a [Buffer]; 3],
        rows: u32,
        param_src: &'a Buffer,
        moment_src: &'a Buffer,
        counts: &'a Buffer,
        min_opacity: f32,
    ) -> Result<()> {
        for (k, (o, n)) in old.iter().zip(new.iter()).enumerate() {
            let list = if k == 0 { param_src } else { moment_src };
            for ((spec, src), dst) in o.attributes().zip(n.iter()) {
                rec.no_barrier_next();
                self.gather.record_rows(rec, src, spec.width, list, dst, rows)?;
            }
        }
        if rows == 0 {
            return Ok(());
        }
        let ctx = self.relocate.context().clone();
        let push = RelocatePush { rows, min_opacity, axes: axes_of(old[0].kind()) };
        // The core attributes lead every schema: means, log_scales, quats, opacity_logits.
        let bindings =
            RelocateBindings { param_src, sample_counts: counts, opacity_logits: &new[0][3], log_scales: &new[0][1] };
        rec.dispatch(&self.relocate, &bindings, bytemuck::bytes_of(&push), self.groups(&ctx, rows)?)
    }

    /// One MCMC refinement: relocation of the dead, then growth by `params.growth` within the
    /// budget. Returns the new scene, its moments and a report. Two submissions, two small
    /// readbacks (the dead count and the draw totals), once per refinement.
    pub fn refine(
        &self,
        ctx: &Arc<Context>,
        scene: &GpuScene,
        exp_avg: &GpuScene,
        exp_avg_sq: &GpuScene,
        params: &McmcParams,
    ) -> Result<(GpuScene, GpuScene, GpuScene, McmcReport)> {
        let n = scene.len();
        let schema = scene.schema();
        if exp_avg.len() != n || exp_avg_sq.len() != n || exp_avg.schema() != schema || exp_avg_sq.schema() != schema {
            return Err(Error::InvalidArgument("mcmc: moments do not match the scene".into()));
        }
        if !(params.min_opacity.is_finite() && (0.0..1.0).contains(&params.min_opacity)) {
            return Err(Error::InvalidArgument(format!("mcmc: min opacity {} not in [0, 1)", params.min_opacity)));
        }
        let mut gpu_ns = 0.0;

        // 1. The relocation draw's weights and the dead Gaussians.
        let reloc = DrawBuffers::new(ctx, n, n)?;
        let scan_scratch = self.scan.scratch(ctx, n.max(1) as usize)?;
        let compact_scratch = self.compact.scratch(ctx, n.max(1) as usize)?;
        let dead_ids = Buffer::with_len::<u32>(ctx, "mcmc dead ids", n.max(1) as usize)?;
        let dead_count = Buffer::with_len::<u32>(ctx, "mcmc dead count", 1)?;
        {
            let mut rec = Recorder::new(ctx)?;
            rec.timestamp("start")?;
            self.record_weights(&mut rec, scene.opacity_logits(), n, params.min_opacity, true, &reloc, &scan_scratch)?;
            self.compact.record(&mut rec, &reloc.dead_flags, n, &dead_ids, &dead_count, &compact_scratch)?;
            rec.timestamp("end")?;
            gpu_ns += rec.submit_and_wait()?.between("start", "end").unwrap_or(0.0);
        }
        let dead = dead_count.download::<u32>(1)?[0];
        let live_total = reloc.total.download::<u32>(1)?[0];
        // With no live Gaussian there is nothing to relocate to (gsplat would fail to sample).
        let relocated = if live_total > 0 { dead } else { 0 };

        // 2. Relocation into `mid` (rows n), growth into `out` (rows n + added).
        let added = params.growth_of(n);
        let after = n + added;
        let mid_scenes: Option<[GpuScene; 3]> = if relocated > 0 {
            Some([
                GpuScene::from_buffers(schema, GpuScene::buffer_set(ctx, schema, n, "scene")?, n)?
                    .with_kind(scene.kind()),
                GpuScene::from_buffers(schema, GpuScene::buffer_set(ctx, schema, n, "exp_avg")?, n)?,
                GpuScene::from_buffers(schema, GpuScene::buffer_set(ctx, schema, n, "exp_avg_sq")?, n)?,
            ])
        } else {
            None
        };
        let base: [&GpuScene; 3] = match &mid_scenes {
            Some([s, m, v]) => [s, m, v],
            None => [scene, exp_avg, exp_avg_sq],
        };
        let grow = DrawBuffers::new(ctx, n, added)?;
        let reloc_lists = [
            Buffer::with_len::<u32>(ctx, "mcmc relocation param_src", n.max(1) as usize)?,
            Buffer::with_len::<u32>(ctx, "mcmc relocation moment_src", n.max(1) as usize)?,
        ];
        let grow_lists = [
            Buffer::with_len::<u32>(ctx, "mcmc growth param_src", after.max(1) as usize)?,
            Buffer::with_len::<u32>(ctx, "mcmc growth moment_src", after.max(1) as usize)?,
        ];
        let out = [
            GpuScene::buffer_set(ctx, schema, after, "scene")?,
            GpuScene::buffer_set(ctx, schema, after, "exp_avg")?,
            GpuScene::buffer_set(ctx, schema, after, "exp_avg_sq")?,
        ];
        {
            let mut rec = Recorder::new(ctx)?;
            rec.timestamp("start")?;
            if let Some([s, m, v]) = &mid_scenes {
                self.record_sample(&mut rec, n, relocated, params.seed, &reloc)?;
                let push = [n, 1u32];
                let bindings = ListBindings {
                    sample_counts: &reloc.counts,
                    param_src: &reloc_lists[0],
                    moment_src: &reloc_lists[1],
                };
                rec.dispatch(&self.lists, &bindings, bytemuck::bytes_of(&push), self.groups(ctx, n)?)?;
                let push = [relocated, 0, 1u32];
                let bindings = CopyBindings {
                    sampled: &reloc.sampled,
                    dead_ids: &dead_ids,
                    param_src: &reloc_lists[0],
                    moment_src: &reloc_lists[1],
                };
                rec.dispatch(&self.copies, &bindings, bytemuck::bytes_of(&push), self.groups(ctx, relocated)?)?;
                self.record_rebuild(
                    &mut rec,
                    [scene, exp_avg, exp_avg_sq],
                    [s.buffers(), m.buffers(), v.buffers()],
                    n,
                    &reloc_lists[0],
                    &reloc_lists[1],
                    &reloc.counts,
                    params.min_opacity,
                )?;
            }
            let growth_seed = params.seed ^ 0x9E37_79B9;
            self.record_weights(
                &mut rec,
                base[0].opacity_logits(),
                n,
                params.min_opacity,
                false,
                &grow,
                &scan_scratch,
            )?;
            self.record_sample(&mut rec, n, added, growth_seed, &grow)?;
            if n > 0 {
                let push = [n, 0u32];
                let bindings =
                    ListBindings { sample_counts: &grow.counts, param_src: &grow_lists[0], moment_src: &grow_lists[1] };
                rec.dispatch(&self.lists, &bindings, bytemuck::bytes_of(&push), self.groups(ctx, n)?)?;
            }
            if added > 0 {
                let push = [added, n, 0u32];
                let bindings = CopyBindings {
                    sampled: &grow.sampled,
                    dead_ids: &dead_ids,
                    param_src: &grow_lists[0],
                    moment_src: &grow_lists[1],
                };
                rec.dispatch(&self.copies, &bindings, bytemuck::bytes_of(&push), self.groups(ctx, added)?)?;
            }
            self.record_rebuild(
                &mut rec,
                base,
                [&out[0], &out[1], &out[2]],
                after,
                &grow_lists[0],
                &grow_lists[1],
                &grow.counts,
                params.min_opacity,
            )?;
            rec.timestamp("end")?;
            gpu_ns += rec.submit_and_wait()?.between("start", "end").unwrap_or(0.0);
        }
        if added > 0 && grow.total.download::<u32>(1)?[0] == 0 {
            return Err(Error::InvalidArgument(format!(
                "mcmc: every one of the {n} Gaussians has a NaN opacity; nothing to grow from"
            )));
        }
        self.last_gpu_ms.set(gpu_ns / 1e6);
        let [s, m, v] = out;
        Ok((
            GpuScene::from_buffers(schema, s, after)?.with_kind(scene.kind()),
            GpuScene::from_buffers(schema, m, after)?,
            GpuScene::from_buffers(schema, v, after)?,
            McmcReport { before: n, dead, relocated, added, after },
        ))
    }

    /// Records the regularisers' gradients into `grads` (shaped like `scene`): `opacity_reg` ·
    /// mean opacity + `scale_reg` · mean scale.
    pub fn record_regularize<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        scene: &'a GpuScene,
        grads: &'a GpuScene,
        opacity_reg: f32,
        scale_reg: f32,
    ) -> Result<()> {
        let n = scene.len();
        if n == 0 || (opacity_reg == 0.0 && scale_reg == 0.0) {
            return Ok(());
        }
        if grads.len() != n {
            return Err(Error::InvalidArgument("mcmc regularisers: gradients do not match the scene".into()));
        }
        let axes = axes_of(scene.kind());
        let push = RegularizePush {
            n,
            opacity_coeff: opacity_reg / n as f32,
            scale_coeff: scale_reg / (axes as f32 * n as f32),
            axes,
        };
        let bindings = RegularizeBindings {
            opacity_logits: scene.opacity_logits(),
            log_scales: scene.log_scales(),
            grad_opacity: grads.opacity_logits(),
            grad_log_scales: grads.log_scales(),
        };
        let ctx = self.regularize.context().clone();
        rec.dispatch(&self.regularize, &bindings, bytemuck::bytes_of(&push), self.groups(&ctx, n)?)
    }

    /// Records the position noise of one step: `scaler` = the step's position learning rate ×
    /// noise_lr, `seed` distinct per step.
    pub fn record_noise<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        scene: &'a GpuScene,
        scaler: f32,
        seed: u32,
    ) -> Result<()> {
        let n = scene.len();
        if n == 0 || scaler == 0.0 {
            return Ok(());
        }
        let push = NoisePush { n, scaler, seed, axes: axes_of(scene.kind()) };
        let bindings = NoiseBindings {
            opacity_logits: scene.opacity_logits(),
            log_scales: scene.log_scales(),
            quats: scene.quats(),
            means: scene.means(),
        };
        let ctx = self.noise.context().clone();
        rec.dispatch(&self.noise, &bindings, bytemuck::bytes_of(&push), self.groups(&ctx, n)?)
    }
}

/// The MCMC strategy of a training run (`--strategy mcmc`): its refinements run at the
/// densification schedule's iterations (`TrainConfig::densifies_at`), with the budget
/// `TrainConfig::max_gaussians`. Defaults: gsplat's `MCMCStrategy` and its simple_trainer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct McmcTraining {
    /// Position noise: scaler = position lr × this (5e5).
    pub noise_lr: f32,
    /// Weight of the mean opacity in the loss (0.01).
    pub opacity_reg: f32,
    /// Weight of the mean scale in the loss (0.01).
    pub scale_reg: f32,
    /// Dead below or at this opacity (0.005).
    pub min_opacity: f32,
    /// Growth per refinement (1.05).
    pub growth: f64,
}

impl Default for McmcTraining {
    fn default() -> Self {
        Self { noise_lr: 5e5, opacity_reg: 0.01, scale_reg: 0.01, min_opacity: 0.005, growth: 1.05 }
    }
}

impl McmcTraining {
    pub fn validate(&self) -> Result<()> {
        for (what, v) in
            [("--mcmc-noise-lr", self.noise_lr), ("--opacity-reg", self.opacity_reg), ("--scale-reg", self.scale_reg)]
        {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Error::InvalidArgument(format!("{what} {v}: must be a finite number ≥ 0")));
            }
        }
        if !(self.min_opacity.is_finite() && (0.0..1.0).contains(&self.min_opacity)) {
            return Err(Error::InvalidArgument(format!("mcmc min opacity {}: must be in [0, 1)", self.min_opacity)));
        }
        if !(self.growth.is_finite() && self.growth >= 1.0) {
            return Err(Error::InvalidArgument(format!("mcmc growth {}: must be ≥ 1", self.growth)));
        }
        Ok(())
    }
}
