//! The differentiable 3DGS backward: gradients of a loss w.r.t. the scene's raw SoA parameters,
//! from the buffers the last [`Renderer::render`] left behind and the loss gradient w.r.t. the
//! rendered image (and optionally its depth and alpha).
//!
//! One submission, each step a GLSL pass (see each file's header):
//!
//! ```text
//! fill grad2d 0 ─► blend_backward (per tile, back to front; float atomics or a CAS loop)
//!                  ── or, deterministic: blend_backward_cas (DETERMINISTIC, per-intersection
//!                     partials) ─► stable sort of the intersections' Gaussian ids carrying
//!                     intersection indices ─► backward_reduce (per Gaussian, fixed order)
//!              ─► sh_backward (colour → SH, → mean via the view direction)
//!              ─► project_backward (mean2d, conic, depth → mean, log-scales, quaternion;
//!                 opacity → logit; densification accumulators)
//! ```
//!
//! A 2DGS (surfel) frame runs the same chain with the surfel passes: blend_2dgs_backward
//! (or its `_cas` twin; the same body, glsl/backward/blend_backward_body.glsl with `SURFEL`) writes
//! [`SURFEL_SCREEN_GRADIENT_LEN`]-float records (also from dL/d(normal), dL/d(distortion) and
//! dL/d(median depth)),
//! backward_reduce and sh_backward run with that record length, and project_2dgs_backward
//! maps the ray-splat transform, box-centre and normal gradients to centre, log scales and
//! quaternion (and adds the densification statistics, `max_radii` included, as
//! project_backward).

use super::*;
use crate::kernels::max_subgroups;
use crate::scene::{GaussianScene, SplatKind};
use crate::shaders::{records, Shader};
use crate::vk::BindingLayout;

/// Floats per Gaussian in the screen-space gradient record
/// ([`Renderer::download_screen_gradients`]): mean2d x, y (pixels), conic a, b, c (of
/// `power = −½(a dx² + c dy²) − b dx dy`), opacity, colour r, g, b, depth, absgrad x, y; the
/// offsets are [`records`]`::GAUSS_*`, generated from their definition in `glsl/lib/records.glsl`.
pub const SCREEN_GRADIENT_LEN: usize = records::GAUSS_LEN as usize;

/// Floats per surfel in the 2DGS screen-space gradient record
/// ([`Renderer::download_surfel_screen_gradients`]): mean2d x, y (pixels; only the low-pass
/// fallback depends on it, as in diff-surfel-rasterization, whose densification signal it is),
/// normal x, y, z (camera frame, the facing-flipped normal), opacity, colour r, g, b, the
/// ray-splat transform rows Tu (3), Tv (3), Tw (3), absgrad x, y; offsets [`records`]`::SURFEL_*`.
pub const SURFEL_SCREEN_GRADIENT_LEN: usize = records::SURFEL_LEN as usize;

// sh_backward reads the colour gradient at one offset for both record kinds, and each record
// ends with its two absgrad floats.
const _: () = assert!(records::GAUSS_RGB == records::SURFEL_RGB);
const _: () = assert!(records::GAUSS_ABSGRAD + 2 == records::GAUSS_LEN);
const _: () = assert!(records::SURFEL_ABSGRAD + 2 == records::SURFEL_LEN);

/// How per-Gaussian gradients are accumulated across pixels.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum BackwardMode {
    /// Float atomics where the device has `shaderBufferFloat32AtomicAdd`, else the CAS loop (on
    /// lavapipe, with the CPU-shaped blend backward, float atomics measured 2.4x faster than the
    /// CAS loop: benches/backward.rs).
    #[default]
    Auto,
    /// `GL_EXT_shader_atomic_float` adds (an error on a device without them).
    FloatAtomic,
    /// A compare-and-swap loop on the bits (any device).
    CasLoop,
    /// No atomics: per-intersection partials reduced per Gaussian in a fixed order, so two
    /// runs on the same device give bit-identical gradients. Slower, and needs
    /// 48 bytes per intersection.
    Deterministic,
}

/// Options of [`Renderer::backward`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct BackwardOptions {
    pub mode: BackwardMode,
}

/// The loss gradient w.r.t. the rendered frame, row-major like [`RenderOutputs`]: `rgb` holds
/// `3 · width · height` floats (interleaved), `depth` (w.r.t. the expected depth Σwz/Σw) and
/// `alpha` (w.r.t. 1 − T_final) `width · height` each. Surfel (2DGS) frames only: `normal`
/// (w.r.t. the rendered camera-frame normal Σwn, `3 · width · height` interleaved, the layout
/// of `kernels::SurfaceLoss`'s normal gradient), `distortion` and `median_depth` (w.r.t. the
/// median depth, `width · height` each: it flows to the median contributor's intersection
/// depth at that pixel; the choice of contributor is piecewise constant and has none).
#[derive(Clone, Copy)]
pub struct PixelGradients<'a> {
    pub rgb: &'a Buffer,
    pub depth: Option<&'a Buffer>,
    pub alpha: Option<&'a Buffer>,
    pub normal: Option<&'a Buffer>,
    pub distortion: Option<&'a Buffer>,
    pub median_depth: Option<&'a Buffer>,
}

impl<'a> PixelGradients<'a> {
    /// Only an RGB gradient.
    pub fn rgb(rgb: &'a Buffer) -> Self {
        Self { rgb, depth: None, alpha: None, normal: None, distortion: None, median_depth: None }
    }
}

/// [`PixelGradients`] on the host ([`Renderer::backward_host_with`]), same layouts.
#[derive(Clone, Copy, Default)]
pub struct HostPixelGradients<'a> {
    pub rgb: &'a [f32],
    pub depth: Option<&'a [f32]>,
    pub alpha: Option<&'a [f32]>,
    pub normal: Option<&'a [f32]>,
    pub distortion: Option<&'a [f32]>,
    pub median_depth: Option<&'a [f32]>,
}

/// Gradients in the [`GpuScene`] layout (one buffer per attribute of the scene's schema:
/// `means [N×3]`, `log_scales [N×3]`, `quats [N×4]`, `opacity_logits [N]`, `sh [N×K×3]`, then
/// the extra attributes), overwritten by every [`Renderer::backward`] (an extra attribute no
/// backward pass writes stays 0), and the densification accumulators, which `backward` adds to
/// until [`reset_accumulators`](Self::reset_accumulators): per Gaussian `grad2d_accum` (Σ over
/// steps of ‖dL/dmean2d‖), `absgrad_accum` (Σ ‖Σ_pixels |dL/dmean2d|‖), both in Inria's NDC
/// units (pixel gradient × (width/2, height/2)), `visible_count` (u32, steps in which the
/// Gaussian was visible) and `max_radii` (f32, the largest screen radius in pixels of those
/// steps: Inria's `max_radii2D`, for the max-screen-size pruning).
pub struct GpuGradients {
    /// dL/d(each attribute), shaped like the scene.
    pub params: GpuScene,
    pub grad2d_accum: Buffer,
    pub absgrad_accum: Buffer,
    pub visible_count: Buffer,
    pub max_radii: Buffer,
}

impl GpuGradients {
    /// Gradient buffers shaped like `scene` (zero), accumulators zeroed.
    pub fn new(ctx: &Arc<Context>, scene: &GpuScene) -> Result<Self> {
        Self::from_params(ctx, GpuScene::zeros_like(ctx, scene)?)
    }

    /// Gradients written into `params`' buffers (one per attribute, the scene's layout: e.g. an
    /// application's own buffers wrapped with [`Buffer::from_external`] and
    /// [`GpuScene::from_buffers`]); only the densification accumulators are allocated (zeroed).
    pub fn from_params(ctx: &Arc<Context>, params: GpuScene) -> Result<Self> {
        let n = params.len() as usize;
        let b = |name: &str, words: usize| -> Result<Buffer> {
            check_storage_range(ctx, name, 4 * words as u64)?;
            Buffer::with_len::<f32>(ctx, name, words.max(1))
        };
        let grads = Self {
            params,
            grad2d_accum: b("grad2d_accum", n)?,
            absgrad_accum: b("absgrad_accum", n)?,
            visible_count: b("visible_count", n)?,
            max_radii: b("max_radii2d", n)?,
        };
        grads.reset_accumulators()?;
        Ok(grads)
    }

    pub fn len(&self) -> u32 {
        self.params.len()
    }

    pub fn is_empty(&self) -> bool {
        self.params.is_empty()
    }

    /// dL/dmeans.
    pub fn means(&self) -> &Buffer {
        self.params.means()
    }
    /// dL/dlog_scales.
    pub fn log_scales(&self) -> &Buffer {
        self.params.log_scales()
    }
    /// dL/dquats.
    pub fn quats(&self) -> &Buffer {
        self.params.quats()
    }
    /// dL/dopacity_logits.
    pub fn opacity_logits(&self) -> &Buffer {
        self.params.opacity_logits()
    }
    /// dL/dsh.
    pub fn sh(&self) -> &Buffer {
        self.params.sh()
    }
    /// dL/d(attribute `name`).
    pub fn attribute(&self, name: &str) -> Option<&Buffer> {
        self.params.attribute(name)
    }

    /// Zeroes the densification accumulators.
    pub fn reset_accumulators(&self) -> Result<()> {
        let mut rec = Recorder::new(self.grad2d_accum.context())?;
        for b in [&self.grad2d_accum, &self.absgrad_accum, &self.visible_count, &self.max_radii] {
            rec.fill(b, 0, None)?;
        }
        rec.submit_and_wait()?;
        Ok(())
    }

    /// The gradients, in a [`GaussianScene`]'s layout (each attribute holds dL/d that attribute).
    pub fn download(&self) -> Result<GaussianScene> {
        self.params.download()
    }

    /// `(grad2d_accum, absgrad_accum, visible_count)`.
    pub fn download_accumulators(&self) -> Result<(Vec<f32>, Vec<f32>, Vec<u32>)> {
        let n = self.len() as usize;
        Ok((self.grad2d_accum.download(n)?, self.absgrad_accum.download(n)?, self.visible_count.download(n)?))
    }

    /// `max_radii`: per Gaussian the largest screen radius (pixels) since the last reset.
    pub fn download_max_radii(&self) -> Result<Vec<f32>> {
        self.max_radii.download(self.len() as usize)
    }
}

/// Workgroup size of the per-Gaussian backward passes.
const BACKWARD_WG: u32 = 128;
/// Bytes of shared memory per staged Gaussian in blend_backward (xy, conic+opacity, rgb+depth,
/// slot range).
const STAGED_BYTES: u32 = 8 + 16 + 16 + 4;
/// Bytes per staged surfel in blend_2dgs_backward (xy, normal+opacity, rgb+normal, three
/// transform rows counted at 16 bytes each).
const SURFEL_STAGED_BYTES: u32 = 8 + 16 + 24 + 48;

/// The 2DGS backward's pipelines, built on the first surfel backward.
struct SurfelBackward {
    blend: BlendPipelines<Blend2dgsBackwardBindings<'static>>,
    reduce: Pass<BackwardReduceBindings<'static>>,
    sh_backward: Pass<ShBackwardBindings<'static>>,
    project_backward: Pass<Project2dgsBackwardBindings<'static>>,
}

impl SurfelBackward {
    fn new(ctx: &Arc<Context>, blend_wg: u32) -> Result<Self> {
        let info = ctx.info();
        let kg = SURFEL_SCREEN_GRADIENT_LEN as u32;
        let blend = blend_pipelines(
            ctx,
            shaders::BLEND_2DGS_BACKWARD,
            shaders::BLEND_2DGS_BACKWARD_CAS,
            SURFEL_STAGED_BYTES,
            kg,
            blend_wg,
            false,
        )?;
        let wg = info.workgroup_size(BACKWARD_WG);
        let per_record = [(spec::WORKGROUP, wg), (spec::RECORD_LEN, kg)];
        Ok(Self {
            blend,
            reduce: Pass::new(ctx, shaders::BACKWARD_REDUCE, &per_record)?,
            sh_backward: Pass::new(ctx, shaders::SH_BACKWARD, &per_record)?,
            project_backward: Pass::new(ctx, shaders::PROJECT_2DGS_BACKWARD, &[(spec::WORKGROUP, wg)])?,
        })
    }
}

/// The launch shape of a blend backward pipeline ([`Renderer::blend_backward_shape`]): one
/// workgroup per 16×16 tile.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BlendBackwardShape {
    /// Invocations per workgroup (whole subgroups).
    pub workgroup: u32,
    /// Pixels each invocation walks (`256 / workgroup`, rounded up).
    pub pixels_per_invocation: u32,
    /// Splats staged in shared memory per batch (atomic and CAS pipelines).
    pub batch: u32,
    /// Splats per batch of the deterministic pipeline (which also keeps per-subgroup partials
    /// in shared memory).
    pub det_batch: u32,
    /// Most subgroups per workgroup (the deterministic partials' rows).
    pub subgroups: u32,
}

/// The shape of a blend backward staging `staged` bytes per splat with `kg`-float records.
///
/// A GPU runs one pixel per invocation. A CPU device (lavapipe) runs a workgroup's subgroups one
/// after another on one thread, so the per-Gaussian cost of the pass (KG subgroup reductions and
/// the atomics, per subgroup) is paid once per subgroup: few invocations with many pixels each
/// pay it once or twice per tile instead of 256 / subgroup size times (5-7x faster there). The
/// default is the profile's `blend_backward_wg`; `blend_wg` is what the caller asked for.
fn blend_shape(ctx: &Arc<Context>, staged: u32, kg: u32, blend_wg: u32) -> Result<BlendBackwardShape> {
    let info = ctx.info();
    let workgroup = info.workgroup_size(blend_wg.clamp(1, TILE_SIZE * TILE_SIZE));
    let pixels_per_invocation = (TILE_SIZE * TILE_SIZE).div_ceil(workgroup);
    let budget = info.max_shared_memory.saturating_sub(64);
    let batch = BATCH.min(budget / staged);
    let subgroups = max_subgroups(info, workgroup);
    let part_row = subgroups * kg * 4;
    let det_batch = BATCH.min(budget / (staged + part_row));
    if det_batch == 0 {
        return Err(Error::NoDevice(format!(
            "{}: {} bytes of shared memory are too few for the blend backward",
            info.name, info.max_shared_memory
        )));
    }
    Ok(BlendBackwardShape { workgroup, pixels_per_invocation, batch, det_batch, subgroups })
}

/// One splat kind's blend backward pipelines: float atomics (when the device has them), the
/// CAS loop, and the deterministic variant (the CAS shader with per-intersection partials), all
/// in the shape [`blend_shape`] picks.
pub(super) struct BlendPipelines<L: BindingLayout> {
    atomic: Option<Pass<L>>,
    cas: Pass<L>,
    det: Pass<L>,
    shape: BlendBackwardShape,
}

fn blend_pipelines<L: BindingLayout>(
    ctx: &Arc<Context>,
    atomic: Shader,
    cas: Shader,
    staged: u32,
    kg: u32,
    blend_wg: u32,
    bounds: bool,
) -> Result<BlendPipelines<L>> {
    blend_pipelines_with(ctx, atomic, cas, staged, kg, blend_wg, bounds, &[])
}

/// [`blend_pipelines`] with more specialisation constants (the feature passes' channels and
/// record length).
#[allow(clippy::too_many_arguments)]
pub(super) fn blend_pipelines_with<L: BindingLayout>(
    ctx: &Arc<Context>,
    atomic: Shader,
    cas: Shader,
    staged: u32,
    kg: u32,
    blend_wg: u32,
    bounds: bool,
    extra: &[(u32, u32)],
) -> Result<BlendPipelines<L>> {
    let shape = blend_shape(ctx, staged, kg, blend_wg)?;
    let BlendBackwardShape { workgroup, pixels_per_invocation, batch, det_batch, subgroups } = shape;
    // Slot walks (`Renderer::set_alpha_bounds`) where an invocation has several pixels (the CPU
    // shape; the 2DGS passes ignore the constants), in workgroups of one subgroup (see
    // renderer.rs `blend_specialisation`: lavapipe got several subgroups wrong in the forward).
    let bounds = u32::from(bounds && pixels_per_invocation > 1 && subgroups == 1);
    let spr = super::slots_per_row(workgroup, bounds == 1);
    let constants = |batch: u32, det: u32, part: u32| {
        let mut c = vec![
            (spec::WORKGROUP, workgroup),
            (spec::PIXELS, pixels_per_invocation),
            (spec::BATCH, batch),
            (spec::DETERMINISTIC, det),
            (spec::PART_SIZE, part),
            (spec::BOUNDS, bounds),
            (spec::SPR, spr),
        ];
        c.extend_from_slice(extra);
        c
    };
    let atomic =
        if ctx.info().float32_atomic_add { Some(Pass::new(ctx, atomic, &constants(batch, 0, 1))?) } else { None };
    let cas_pipeline = Pass::new(ctx, cas, &constants(batch, 0, 1))?;
    let det = Pass::new(ctx, cas, &constants(det_batch, 1, det_batch * subgroups * kg))?;
    Ok(BlendPipelines { atomic, cas: cas_pipeline, det, shape })
}

impl<L: BindingLayout> BlendPipelines<L> {
    /// The pipeline of `mode` (Auto already resolved; `None`: float atomics on a device
    /// without them).
    pub(super) fn pick(&self, mode: BackwardMode) -> Option<&Pass<L>> {
        match mode {
            BackwardMode::Deterministic => Some(&self.det),
            BackwardMode::FloatAtomic => self.atomic.as_ref(),
            _ => Some(&self.cas),
        }
    }
}

/// Pipelines and scratch of the backward, built on first use.
pub(super) struct BackwardState {
    blend: BlendPipelines<BlendBackwardBindings<'static>>,
    iota: Pass<IotaBindings<'static>>,
    reduce: Pass<BackwardReduceBindings<'static>>,
    sh_backward: Pass<ShBackwardBindings<'static>>,
    project_backward: Pass<ProjectBackwardBindings<'static>>,
    surfel: Option<SurfelBackward>,
    wg: u32,
    /// Capacity in floats, buffer.
    grad2d: Option<(u64, Buffer, u32)>,
    /// Deterministic mode: capacity, sort keys, sort values, per-intersection partials.
    det: Option<(u32, Buffer, Buffer, Buffer)>,
    /// `backward_host` uploads.
    host: Option<HostUploads>,
    dummy: Buffer,
    /// GPU ms of each of [`BACKWARD_STAGES`] in the last backward.
    stage_ms: Vec<(&'static str, f64)>,
    /// The blend backward's workgroup size as asked for (the profile's `blend_backward_wg`
    /// unless `set_blend_backward_workgroup` chose another); the surfel passes, built later,
    /// take the same.
    pub(super) blend_wg: u32,
}

/// The host-side pixel gradients' upload buffers (capacity in pixels).
struct HostUploads {
    pixels: u32,
    rgb: Buffer,
    depth: Buffer,
    alpha: Buffer,
    normal: Buffer,
    distortion: Buffer,
    median_depth: Buffer,
}

/// The backward's stages in recording order, as timed by [`Renderer::backward_stage_ms`]:
/// zeroing grad2d, the blend backward, (deterministic mode only: the sort of the intersections
/// by Gaussian and the per-Gaussian reduce of the partials), (frames with feature gradients:
/// the feature chunks' backward, render/features.rs), sh_backward, project_backward (which also
/// adds the densification accumulators).
pub const BACKWARD_STAGES: [&str; 7] =
    ["zero", "blend_backward", "det_sort", "det_reduce", "features_backward", "sh_backward", "project_backward"];

impl BackwardState {
    /// `blend_wg`: the blend backward's workgroup size (rounded to the device);
    /// `bounds`: the 3DGS blend backward's slot ranges (`Renderer::set_alpha_bounds`).
    fn new(ctx: &Arc<Context>, blend_wg: u32, bounds: bool) -> Result<Self> {
        let info = ctx.info();
        if !info.has_subgroup_ops(&["basic", "arithmetic", "vote"]) {
            return Err(Error::NoDevice(format!(
                "{} lacks subgroup arithmetic/vote, which the blend backward needs",
                info.name
            )));
        }
        let blend = blend_pipelines(
            ctx,
            shaders::BLEND_BACKWARD,
            shaders::BLEND_BACKWARD_CAS,
            STAGED_BYTES,
            SCREEN_GRADIENT_LEN as u32,
            blend_wg,
            bounds,
        )?;
        let wg = info.workgroup_size(BACKWARD_WG);
        let per_item = [(spec::WORKGROUP, wg)];
        let per_record = [(spec::WORKGROUP, wg), (spec::RECORD_LEN, records::GAUSS_LEN)];
        Ok(Self {
            blend,
            iota: Pass::new(ctx, shaders::IOTA_U32, &per_item)?,
            reduce: Pass::new(ctx, shaders::BACKWARD_REDUCE, &per_record)?,
            sh_backward: Pass::new(ctx, shaders::SH_BACKWARD, &per_record)?,
            project_backward: Pass::new(ctx, shaders::PROJECT_BACKWARD, &per_item)?,
            surfel: None,
            wg,
            grad2d: None,
            det: None,
            host: None,
            dummy: Buffer::with_len::<u32>(ctx, "backward dummy", 1)?,
            stage_ms: Vec::new(),
            blend_wg,
        })
    }
}

impl BackwardState {
    /// The 3DGS blend backward's workgroup size (the surfel one's is the same).
    pub(super) fn blend_workgroup(&self) -> u32 {
        self.blend.shape.workgroup
    }

    pub(super) fn memory_report(&self, r: &mut MemoryReport) {
        if let Some((_, b, gaussians)) = &self.grad2d {
            r.add(MemoryScale::Gaussian, "backward: grad2d", b.size(), u64::from(*gaussians));
        }
        if let Some((cap, keys, values, partials)) = &self.det {
            for b in [keys, values, partials] {
                r.add(MemoryScale::Intersection, format!("backward: {}", b.name()), b.size(), u64::from(*cap));
            }
        }
        if let Some(h) = &self.host {
            for b in [&h.rgb, &h.depth, &h.alpha, &h.normal, &h.distortion, &h.median_depth] {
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

impl GpuGradients {
    /// The gradient and densification-statistic buffers, from their sizes.
    pub fn memory_report(&self) -> MemoryReport {
        let mut r = self.params.memory_report("gradients");
        let cap = u64::from(self.len().max(1));
        for b in [&self.grad2d_accum, &self.absgrad_accum, &self.visible_count, &self.max_radii] {
            r.add(MemoryScale::Gaussian, format!("densification stats: {}", b.name()), b.size(), cap);
        }
        r
    }
}

fn check_words(what: &str, buffer: &Buffer, words: u64) -> Result<()> {
    if buffer.size() / 4 < words {
        return Err(Error::InvalidArgument(format!(
            "{what}: buffer {:?} holds {} floats, the frame needs {words}",
            buffer.name(),
            buffer.size() / 4
        )));
    }
    Ok(())
}

impl Renderer {
    /// Gradients of the loss w.r.t. `scene`'s parameters for the frame the last
    /// [`render`](Self::render) drew (of this same `scene`; any `render`/`project` in between
    /// replaces that frame). `pixel_grads` is dL/d(outputs); `grads` is overwritten (its
    /// accumulators are added to). 3DGS and 2DGS (surfel) frames; `normal`, `distortion` and
    /// `median_depth` gradients only for surfel frames. Returns the GPU time in ms (0 without timestamps).
    pub fn backward(
        &mut self,
        scene: &GpuScene,
        pixel_grads: &PixelGradients,
        grads: &GpuGradients,
        options: &BackwardOptions,
    ) -> Result<f64> {
        self.backward_inner(scene, pixel_grads, None, grads, options)
    }

    /// [`backward`](Self::backward), with the feature gradients of
    /// [`backward_with_features`](Self::backward_with_features) when given.
    pub(super) fn backward_inner(
        &mut self,
        scene: &GpuScene,
        pixel_grads: &PixelGradients,
        features: Option<&FeatureGradients>,
        grads: &GpuGradients,
        options: &BackwardOptions,
    ) -> Result<f64> {
        let Some((frame, num_isect)) = self.last_raster else {
            return Err(Error::InvalidArgument("backward: no rendered frame (call render first)".into()));
        };
        if frame.kind != scene.kind() {
            return Err(Error::InvalidArgument(format!(
                "backward: the last frame rendered {:?} splats, the scene holds {:?}",
                frame.kind,
                scene.kind()
            )));
        }
        let surfel = frame.kind == SplatKind::Surfel2d;
        if !surfel
            && (pixel_grads.normal.is_some() || pixel_grads.distortion.is_some() || pixel_grads.median_depth.is_some())
        {
            return Err(Error::InvalidArgument(
                "backward: normal, distortion and median depth gradients apply to 2DGS (surfel) frames only".into(),
            ));
        }
        if scene.len() != frame.n || grads.len() != frame.n || grads.params.schema() != scene.schema() {
            return Err(Error::InvalidArgument(format!(
                "backward: scene of {} Gaussians (SH degree {}, {} attributes) and gradients of {} (degree {}, {} \
                 attributes), the frame rendered {}",
                scene.len(),
                scene.sh_degree(),
                scene.schema().len(),
                grads.len(),
                grads.params.sh_degree(),
                grads.params.schema().len(),
                frame.n
            )));
        }
        let p = u64::from(frame.pixels());
        check_words("backward rgb gradient", pixel_grads.rgb, 3 * p)?;
        for (what, b, words) in [
            ("depth", pixel_grads.depth, p),
            ("alpha", pixel_grads.alpha, p),
            ("normal", pixel_grads.normal, 3 * p),
            ("distortion", pixel_grads.distortion, p),
            ("median depth", pixel_grads.median_depth, p),
        ] {
            if let Some(b) = b {
                check_words(&format!("backward {what} gradient"), b, words)?;
            }
        }
        let info = self.ctx.info();
        let mode = match options.mode {
            BackwardMode::Auto if info.float32_atomic_add => BackwardMode::FloatAtomic,
            BackwardMode::Auto => BackwardMode::CasLoop,
            BackwardMode::FloatAtomic if !info.float32_atomic_add => {
                return Err(Error::InvalidArgument(format!(
                    "backward: {} has no float32 atomic add (use BackwardMode::CasLoop or Auto)",
                    info.name
                )))
            }
            m => m,
        };
        if self.backward.is_none() {
            self.backward =
                Some(BackwardState::new(&self.ctx, self.device_profile.blend_backward_wg, self.alpha_bounds)?);
        }
        let max_range = u64::from(info.max_storage_buffer_range);
        let kg = if surfel { SURFEL_SCREEN_GRADIENT_LEN } else { SCREEN_GRADIENT_LEN } as u64;
        let state = self.backward.as_mut().ok_or_else(|| Error::InvalidArgument("backward state".into()))?;
        if surfel && state.surfel.is_none() {
            state.surfel = Some(SurfelBackward::new(&self.ctx, state.blend_wg)?);
        }
        let want = kg * u64::from(frame.n.max(1));
        if state.grad2d.as_ref().is_none_or(|(cap, _, _)| *cap < want) {
            state.grad2d = None;
            let gaussians = grown(frame.n, 4 * kg, max_range).max(1);
            let cap = u64::from(gaussians) * kg;
            check_storage_range(&self.ctx, "grad2d", 4 * cap)?;
            state.grad2d = Some((cap, Buffer::with_len::<f32>(&self.ctx, "grad2d", cap as usize)?, gaussians));
        }
        let want = kg * u64::from(num_isect.max(1));
        if mode == BackwardMode::Deterministic
            && state.det.as_ref().is_none_or(|d| d.0 < num_isect || d.3.size() / 4 < want)
        {
            state.det = None;
            let cap = grown(num_isect, 4 * kg, max_range).max(1);
            check_storage_range(&self.ctx, "isect_partials", 4 * kg * u64::from(cap))?;
            state.det = Some((
                cap,
                Buffer::with_len::<u32>(&self.ctx, "backward sorted gaussian ids", cap as usize)?,
                Buffer::with_len::<u32>(&self.ctx, "backward sorted intersections", cap as usize)?,
                Buffer::with_len::<f32>(&self.ctx, "isect_partials", kg as usize * cap as usize)?,
            ));
        }

        if let Some(f) = features {
            self.prepare_feature_backward(&frame, num_isect, f, mode == BackwardMode::Deterministic)?;
        }
        let info = self.ctx.info();

        let missing = || Error::InvalidArgument("backward: frame buffers missing".into());
        let state = self.backward.as_ref().ok_or_else(missing)?;
        let g = self.gaussians.as_ref().ok_or_else(missing)?;
        let px = self.pixels.as_ref().ok_or_else(missing)?;
        let is = self.isect.as_ref();
        let grad2d = &state.grad2d.as_ref().ok_or_else(missing)?.1;
        let surfel_parts = if surfel {
            Some((
                state.surfel.as_ref().ok_or_else(missing)?,
                g.transforms.as_ref().ok_or_else(missing)?,
                px.surfel.as_ref().ok_or_else(missing)?,
            ))
        } else {
            None
        };
        let n = frame.n;
        let mut rec = Recorder::new(&self.ctx)?;
        if self.profile {
            rec.set_profile(true); // else as the context profile's `profile_dispatches` says
        }
        rec.timestamp("start")?;
        rec.fill(grad2d, 0, Some(4 * kg * u64::from(n.max(1))))?;
        if mode == BackwardMode::Deterministic && num_isect > 0 {
            let det = state.det.as_ref().ok_or_else(missing)?;
            rec.no_barrier_next();
            rec.fill(&det.3, 0, Some(4 * kg * u64::from(num_isect)))?;
        }
        rec.timestamp("zero")?;
        if num_isect > 0 {
            let is = is.ok_or_else(missing)?;
            let flags = u32::from(pixel_grads.depth.is_some())
                | (u32::from(pixel_grads.alpha.is_some()) << 1)
                | (u32::from(pixel_grads.normal.is_some()) << 2)
                | (u32::from(pixel_grads.distortion.is_some()) << 3)
                | (u32::from(pixel_grads.median_depth.is_some()) << 4);
            let partials = match mode {
                BackwardMode::Deterministic => &state.det.as_ref().ok_or_else(missing)?.3,
                _ => &state.dummy,
            };
            let push = bytemuck::bytes_of(&flags);
            let groups = [frame.tiles[0], frame.tiles[1], 1];
            // A gradient that is not given is bound to the rgb one (the flags say it is absent).
            let rgb = pixel_grads.rgb;
            match surfel_parts {
                Some((sb, transforms, sp)) => {
                    let bindings = Blend2dgsBackwardBindings {
                        params: &self.params,
                        tile_ranges: &px.tile_ranges,
                        isect_gaussian_ids: &is.gaussian_ids,
                        means2d: &g.means2d,
                        normal_opacity: &g.conic_opacity,
                        transforms,
                        features: &g.features,
                        n_contrib: &px.n_contrib,
                        final_t: &px.final_t,
                        grad_rgb: rgb,
                        grad_depth: pixel_grads.depth.unwrap_or(rgb),
                        grad_alpha: pixel_grads.alpha.unwrap_or(rgb),
                        grad2d,
                        isect_partials: partials,
                        surfel_state: &sp.state,
                        grad_normal: pixel_grads.normal.unwrap_or(rgb),
                        grad_distortion: pixel_grads.distortion.unwrap_or(rgb),
                        median_contrib: &sp.median_contrib,
                        grad_median_depth: pixel_grads.median_depth.unwrap_or(rgb),
                    };
                    rec.dispatch(sb.blend.pick(mode).ok_or_else(missing)?, &bindings, push, groups)?;
                }
                None => {
                    let bindings = BlendBackwardBindings {
                        params: &self.params,
                        tile_ranges: &px.tile_ranges,
                        isect_gaussian_ids: &is.gaussian_ids,
                        means2d: &g.means2d,
                        conic_opacity: &g.conic_opacity,
                        depths: &g.depths,
                        features: &g.features,
                        n_contrib: &px.n_contrib,
                        final_t: &px.final_t,
                        grad_rgb: rgb,
                        grad_depth: pixel_grads.depth.unwrap_or(rgb),
                        grad_alpha: pixel_grads.alpha.unwrap_or(rgb),
                        grad2d,
                        isect_partials: partials,
                    };
                    rec.dispatch(state.blend.pick(mode).ok_or_else(missing)?, &bindings, push, groups)?;
                }
            }
            rec.timestamp("blend_backward")?;
            if mode == BackwardMode::Deterministic {
                let det = state.det.as_ref().ok_or_else(missing)?;
                let groups = groups_1d(info, num_isect.div_ceil(state.wg) as u64)?;
                let reduce = surfel_parts.map_or(&state.reduce, |(sb, _, _)| &sb.reduce);
                rec.copy(&is.gaussian_ids, &det.1, 4 * u64::from(num_isect))?;
                rec.dispatch(&state.iota, &IotaBindings { dst: &det.2 }, bytemuck::bytes_of(&num_isect), groups)?;
                self.sort.record(&mut rec, &det.1, Some(&det.2), num_isect, 0, tile_bits(n).max(1), &is.sort)?;
                rec.timestamp("det_sort")?;
                let push = [num_isect, n];
                let per_gaussian = groups_1d(info, n.div_ceil(state.wg) as u64)?;
                let bindings = BackwardReduceBindings {
                    sorted_gids: &det.1,
                    sorted_isect: &det.2,
                    isect_partials: &det.3,
                    grad2d,
                };
                rec.dispatch(reduce, &bindings, bytemuck::cast_slice(&push), per_gaussian)?;
                rec.timestamp("det_reduce")?;
            }
        }
        if let Some(f) = features {
            let sorted = match (mode, state.det.as_ref()) {
                (BackwardMode::Deterministic, Some(det)) if num_isect > 0 => Some((&det.1, &det.2)),
                _ => None,
            };
            self.record_feature_backward(&mut rec, &frame, num_isect, f, mode, grad2d, sorted, &state.dummy)?;
        }
        if n > 0 {
            let groups = groups_1d(info, n.div_ceil(state.wg) as u64)?;
            let sh_backward = surfel_parts.map_or(&state.sh_backward, |(sb, _, _)| &sb.sh_backward);
            let bindings = ShBackwardBindings {
                params: &self.params,
                means: scene.means(),
                sh: scene.sh(),
                tiles_touched: &g.tiles_touched,
                clamped_mask: &g.clamped_mask,
                grad2d,
                grad_sh: grads.sh(),
                grad_means: grads.means(),
            };
            rec.dispatch(sh_backward, &bindings, &[], groups)?;
            rec.timestamp("sh_backward")?;
            match surfel_parts {
                Some((sb, transforms, _)) => {
                    let bindings = Project2dgsBackwardBindings {
                        params: &self.params,
                        means: scene.means(),
                        log_scales: scene.log_scales(),
                        quats: scene.quats(),
                        normal_opacity: &g.conic_opacity,
                        radii: &g.radii,
                        transforms,
                        grad2d,
                        grad_means: grads.means(),
                        grad_log_scales: grads.log_scales(),
                        grad_quats: grads.quats(),
                        grad_opacity_logits: grads.opacity_logits(),
                        grad2d_accum: &grads.grad2d_accum,
                        absgrad_accum: &grads.absgrad_accum,
                        visible_count: &grads.visible_count,
                        max_radii: &grads.max_radii,
                    };
                    rec.dispatch(&sb.project_backward, &bindings, &[], groups)?
                }
                None => {
                    let bindings = ProjectBackwardBindings {
                        params: &self.params,
                        means: scene.means(),
                        log_scales: scene.log_scales(),
                        quats: scene.quats(),
                        conic_opacity: &g.conic_opacity,
                        radii: &g.radii,
                        tiles_touched: &g.tiles_touched,
                        grad2d,
                        grad_means: grads.means(),
                        grad_log_scales: grads.log_scales(),
                        grad_quats: grads.quats(),
                        grad_opacity_logits: grads.opacity_logits(),
                        grad2d_accum: &grads.grad2d_accum,
                        absgrad_accum: &grads.absgrad_accum,
                        visible_count: &grads.visible_count,
                        max_radii: &grads.max_radii,
                    };
                    rec.dispatch(&state.project_backward, &bindings, &[], groups)?
                }
            }
        }
        rec.timestamp("project_backward")?;
        rec.timestamp("end")?;
        let timings = rec.submit_and_wait()?;
        drop(rec);
        // A stage that did not run (deterministic only, empty frame) reads 0.
        let mut stage_ms = Vec::with_capacity(BACKWARD_STAGES.len());
        let mut prev = "start";
        for stage in BACKWARD_STAGES {
            let ms = timings.between(prev, stage).map(|ns| ns / 1e6);
            stage_ms.push((stage, ms.unwrap_or(0.0)));
            if ms.is_some() {
                prev = stage;
            }
        }
        if let Some(state) = self.backward.as_mut() {
            state.stage_ms = stage_ms;
        }
        if self.profile {
            let mut passes: Vec<(String, f64)> = Vec::new();
            for (label, ns) in timings.intervals().into_iter().filter(|(l, _)| l != "end") {
                match passes.iter_mut().find(|(k, _)| *k == label) {
                    Some(e) => e.1 += ns / 1e6,
                    None => passes.push((label, ns / 1e6)),
                }
            }
            self.backward_passes = passes;
        }
        Ok(timings.between("start", "end").unwrap_or(0.0) / 1e6)
    }

    /// Rebuilds the backward's pipelines with the blend backward's workgroup size `wg` (the
    /// invocations per 16×16 tile, rounded to whole subgroups; each covers 256 / `wg` pixels)
    /// instead of the profile's `blend_backward_wg` (by default 256 on a GPU, a subgroup or 8 on
    /// a CPU device; `None` restores it). The gradients are the same up to rounding (a
    /// different summation order); tests use this to check both shapes on one device.
    pub fn set_blend_backward_workgroup(&mut self, wg: Option<u32>) -> Result<()> {
        self.backward = None;
        let wg = wg.unwrap_or(self.device_profile.blend_backward_wg);
        self.backward = Some(BackwardState::new(&self.ctx, wg, self.alpha_bounds)?);
        Ok(())
    }

    /// The launch shape of `kind`'s blend backward pipelines (`None` until they are built: the
    /// 3DGS ones at the first backward or [`set_blend_backward_workgroup`](Self::set_blend_backward_workgroup),
    /// the surfel ones at the first surfel backward after that). Benchmarks print it.
    pub fn blend_backward_shape(&self, kind: SplatKind) -> Option<BlendBackwardShape> {
        let state = self.backward.as_ref()?;
        match kind {
            SplatKind::Gaussian3d => Some(state.blend.shape),
            SplatKind::Surfel2d => state.surfel.as_ref().map(|s| s.blend.shape),
        }
    }

    /// GPU milliseconds of each of [`BACKWARD_STAGES`] in the last [`backward`](Self::backward)
    /// (empty before the first; 0 for a stage that did not run or without timestamps).
    pub fn backward_stage_ms(&self) -> &[(&'static str, f64)] {
        self.backward.as_ref().map_or(&[], |s| s.stage_ms.as_slice())
    }

    /// [`backward`](Self::backward) with the pixel gradients given on the host (`rgb`
    /// interleaved, `3 · width · height`; `depth`, `alpha` `width · height`).
    pub fn backward_host(
        &mut self,
        scene: &GpuScene,
        rgb: &[f32],
        depth: Option<&[f32]>,
        alpha: Option<&[f32]>,
        grads: &GpuGradients,
        options: &BackwardOptions,
    ) -> Result<f64> {
        let host = HostPixelGradients { rgb, depth, alpha, ..Default::default() };
        self.backward_host_with(scene, &host, grads, options)
    }

    /// [`backward`](Self::backward) with every pixel gradient on the host (layouts as
    /// [`PixelGradients`]).
    pub fn backward_host_with(
        &mut self,
        scene: &GpuScene,
        host: &HostPixelGradients,
        grads: &GpuGradients,
        options: &BackwardOptions,
    ) -> Result<f64> {
        let Some((frame, _)) = self.last_raster else {
            return Err(Error::InvalidArgument("backward: no rendered frame (call render first)".into()));
        };
        let p = frame.pixels() as usize;
        let lens = [
            ("rgb", Some(host.rgb.len()), 3 * p),
            ("depth", host.depth.map(<[f32]>::len), p),
            ("alpha", host.alpha.map(<[f32]>::len), p),
            ("normal", host.normal.map(<[f32]>::len), 3 * p),
            ("distortion", host.distortion.map(<[f32]>::len), p),
            ("median depth", host.median_depth.map(<[f32]>::len), p),
        ];
        for (what, len, want) in lens {
            if let Some(len) = len.filter(|l| *l != want) {
                return Err(Error::InvalidArgument(format!(
                    "backward: {what} gradient has {len} values, the {}x{} frame needs {want}",
                    frame.width, frame.height
                )));
            }
        }
        if self.backward.is_none() {
            self.backward =
                Some(BackwardState::new(&self.ctx, self.device_profile.blend_backward_wg, self.alpha_bounds)?);
        }
        let state = self.backward.as_mut().ok_or_else(|| Error::InvalidArgument("backward state".into()))?;
        if state.host.as_ref().is_none_or(|h| (h.pixels as usize) < p) {
            state.host = None;
            let b = |name: &str, words: usize| -> Result<Buffer> {
                check_storage_range(&self.ctx, name, 4 * words as u64)?;
                Buffer::with_len::<f32>(&self.ctx, name, words.max(1))
            };
            state.host = Some(HostUploads {
                pixels: frame.pixels(),
                rgb: b("grad rgb", 3 * p)?,
                depth: b("grad depth", p)?,
                alpha: b("grad alpha", p)?,
                normal: b("grad normal", 3 * p)?,
                distortion: b("grad distortion", p)?,
                median_depth: b("grad median depth", p)?,
            });
        }
        let up = state.host.as_ref().ok_or_else(|| Error::InvalidArgument("backward state".into()))?;
        up.rgb.upload(host.rgb)?;
        for (data, buffer) in [
            (host.depth, &up.depth),
            (host.alpha, &up.alpha),
            (host.normal, &up.normal),
            (host.distortion, &up.distortion),
            (host.median_depth, &up.median_depth),
        ] {
            if let Some(d) = data {
                buffer.upload(d)?;
            }
        }
        // The buffers live in `self.backward`; take them out for the call.
        let mut state = self.backward.take().ok_or_else(|| Error::InvalidArgument("backward state".into()))?;
        let uploads = state.host.take();
        self.backward = Some(state);
        let result = match &uploads {
            Some(up) => {
                let pg = PixelGradients {
                    rgb: &up.rgb,
                    depth: host.depth.map(|_| &up.depth),
                    alpha: host.alpha.map(|_| &up.alpha),
                    normal: host.normal.map(|_| &up.normal),
                    distortion: host.distortion.map(|_| &up.distortion),
                    median_depth: host.median_depth.map(|_| &up.median_depth),
                };
                self.backward(scene, &pg, grads, options)
            }
            None => Err(Error::InvalidArgument("backward state".into())),
        };
        if let Some(state) = self.backward.as_mut() {
            state.host = uploads;
        }
        result
    }

    /// The per-Gaussian screen-space gradients of the last (3DGS) backward,
    /// [`SCREEN_GRADIENT_LEN`] floats each (tests, tools).
    pub fn download_screen_gradients(&self) -> Result<Vec<[f32; SCREEN_GRADIENT_LEN]>> {
        self.download_records::<SCREEN_GRADIENT_LEN>(SplatKind::Gaussian3d)
    }

    /// The per-surfel screen-space gradients of the last 2DGS backward,
    /// [`SURFEL_SCREEN_GRADIENT_LEN`] floats each (tests, tools).
    pub fn download_surfel_screen_gradients(&self) -> Result<Vec<[f32; SURFEL_SCREEN_GRADIENT_LEN]>> {
        self.download_records::<SURFEL_SCREEN_GRADIENT_LEN>(SplatKind::Surfel2d)
    }

    fn download_records<const K: usize>(&self, kind: SplatKind) -> Result<Vec<[f32; K]>> {
        let (Some((frame, _)), Some(state)) = (self.last_raster, self.backward.as_ref()) else {
            return Err(Error::InvalidArgument("download screen gradients: no backward has run".into()));
        };
        let Some((_, grad2d, _)) = state.grad2d.as_ref() else {
            return Err(Error::InvalidArgument("download screen gradients: no backward has run".into()));
        };
        if frame.kind != kind {
            return Err(Error::InvalidArgument(format!(
                "download screen gradients: the last frame rendered {:?} splats, not {kind:?}",
                frame.kind
            )));
        }
        let flat: Vec<f32> = grad2d.download(K * frame.n as usize)?;
        Ok(flat.chunks_exact(K).map(|c| std::array::from_fn(|i| c[i])).collect())
    }
}
