//! The differentiable backward: gradients of a loss w.r.t. the scene's raw SoA parameters,
//! from the buffers the last [`Renderer::render`] left behind and the loss gradient w.r.t. the
//! rendered image (and optionally its depth and alpha; for 2DGS surfels also its normal,
//! distortion and median depth).
//!
//! One submission, each step a GLSL pass (see each file's header); the splat kind supplies the
//! blend backward and the project backward ([`crate::render`]'s `kind` module), the rest is
//! shared:
//!
//! ```text
//! fill grad2d 0 ─► blend backward (per tile, back to front; float atomics or a CAS loop)
//!                  ── or, deterministic: its CAS twin (DETERMINISTIC, per-intersection
//!                     partials) ─► stable sort of the intersections' Gaussian ids carrying
//!                     intersection indices ─► backward_reduce (per Gaussian, fixed order)
//!              ─► (feature frames: the feature chunks' backward, render/features)
//!              ─► sh_backward (colour → SH, → mean via the view direction)
//!              ─► project backward (screen-space record → mean, log-scales, quaternion;
//!                 opacity → logit; densification accumulators)
//! ```
//!
//! 3DGS: `blend_backward` (`_cas`) writes [`SCREEN_GRADIENT_LEN`]-float records (mean2d, conic,
//! opacity, colour, depth), `project_backward` maps them through the EWA projection. 2DGS:
//! `blend_2dgs_backward` (`_cas`; the same body, glsl/backward/blend_backward_body.glsl with
//! `SURFEL`) writes [`SURFEL_SCREEN_GRADIENT_LEN`]-float records (also from dL/d(normal),
//! dL/d(distortion) and dL/d(median depth)), backward_reduce and sh_backward run with that record
//! length, and `project_2dgs_backward` maps the ray-splat transform, box-centre and normal
//! gradients to centre, log scales and quaternion (and adds the densification statistics,
//! `max_radii` included, as `project_backward`).
//!
//! [`BackwardState`](state::BackwardState) holds the pipelines and scratch; this module checks a
//! call against the last frame and records the stages over that frame's buffers.

mod gradients;
mod pipelines;
mod state;

pub use gradients::{
    BackwardMode, BackwardOptions, GpuGradients, HostPixelGradients, PixelGradients, SCREEN_GRADIENT_LEN,
    SURFEL_SCREEN_GRADIENT_LEN,
};
pub use pipelines::BlendBackwardShape;
pub(in crate::render) use pipelines::{blend_pipelines, BlendPipelines};

use state::BackwardState;

use super::kind::KindSpec;
use super::{FeatureGradients, GpuScene, MemoryReport, Renderer};
use crate::error::{Error, Result};
use crate::scene::SplatKind;
use crate::vk::{Buffer, Context, Recorder};
use std::sync::Arc;

/// What [`Renderer::prepare_backward`] checked and prepared for [`Renderer::record_backward`]:
/// the frame, its intersection count (or capacity), the resolved accumulation mode and the
/// feature chunk.
#[derive(Clone, Copy, Debug)]
pub struct BackwardPlan {
    frame: super::frame::Frame,
    num_isect: u32,
    mode: BackwardMode,
    chunk: u32,
}

/// The backward's stages in recording order, as timed by [`Renderer::backward_stage_ms`]:
/// zeroing grad2d, the blend backward, (deterministic mode only: the sort of the intersections
/// by Gaussian and the per-Gaussian reduce of the partials), (frames with feature gradients:
/// the feature chunks' backward, render/features), sh_backward, project_backward (which also
/// adds the densification accumulators).
pub const BACKWARD_STAGES: [&str; 7] =
    ["zero", "blend_backward", "det_sort", "det_reduce", "features_backward", "sh_backward", "project_backward"];

/// The renderer's backward: its state (pipelines and scratch, built on the first backward and
/// rebuilt when a shape changes) and the profiling setting and result, which outlive it.
#[derive(Default)]
pub(in crate::render) struct Backward {
    state: Option<BackwardState>,
    /// `set_profile`: a timestamp after every backward dispatch.
    profile: bool,
    /// GPU milliseconds per pass of the last profiled backward.
    passes: Vec<(String, f64)>,
}

impl Backward {
    /// The blend backward's workgroup size as built (`None` before the first backward).
    pub(in crate::render) fn blend_workgroup(&self) -> Option<u32> {
        self.state.as_ref().map(|s| s.blend_workgroup())
    }

    /// The workgroup size the blend backward was asked for (`None` before the first backward).
    pub(in crate::render) fn asked_workgroup(&self) -> Option<u32> {
        self.state.as_ref().map(|s| s.blend_wg)
    }

    /// Builds the state now (dropping the old one first), in workgroups of `blend_wg`.
    pub(in crate::render) fn rebuild(&mut self, ctx: &Arc<Context>, blend_wg: u32, bounds: bool) -> Result<()> {
        self.state = None;
        self.state = Some(BackwardState::new(ctx, blend_wg, bounds)?);
        Ok(())
    }

    /// Builds the state unless it exists.
    fn ensure(&mut self, ctx: &Arc<Context>, blend_wg: u32, bounds: bool) -> Result<&mut BackwardState> {
        if self.state.is_none() {
            self.state = Some(BackwardState::new(ctx, blend_wg, bounds)?);
        }
        self.state.as_mut().ok_or_else(|| Error::InvalidArgument("backward state".into()))
    }

    pub(in crate::render) fn memory_report(&self, r: &mut MemoryReport) {
        if let Some(state) = &self.state {
            state.memory_report(r);
        }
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
    pub(in crate::render) fn backward_inner(
        &mut self,
        scene: &GpuScene,
        pixel_grads: &PixelGradients,
        features: Option<&FeatureGradients>,
        grads: &GpuGradients,
        options: &BackwardOptions,
    ) -> Result<f64> {
        let plan = self.plan_backward(scene, pixel_grads, features, grads, options)?;
        let mut rec = Recorder::new(&self.ctx)?;
        if self.backward.profile {
            rec.set_profile(true); // else as the context profile's `profile_dispatches` says
        }
        rec.timestamp("start")?;
        self.record_backward(&mut rec, &plan, scene, pixel_grads, features, grads)?;
        rec.timestamp("end")?;
        let timings = rec.submit_and_wait()?;
        drop(rec);
        self.keep_backward_timings(&timings);
        Ok(timings.between("start", "end").unwrap_or(0.0) / 1e6)
    }

    /// The stage times of a submission that recorded a backward ([`record_backward`] between
    /// a "start" stamp and an "end" one), and with profiling on its per-dispatch passes.
    pub(crate) fn keep_backward_timings(&mut self, timings: &crate::vk::Timings) {
        if let Some(state) = self.backward.state.as_mut() {
            state.keep_stage_ms(timings);
        }
        if self.backward.profile {
            let mut passes: Vec<(String, f64)> = Vec::new();
            for (label, ns) in timings.intervals().into_iter().filter(|(l, _)| l != "end") {
                match passes.iter_mut().find(|(k, _)| *k == label) {
                    Some(e) => e.1 += ns / 1e6,
                    None => passes.push((label, ns / 1e6)),
                }
            }
            self.backward.passes = passes;
        }
    }

    /// Embedding: the backward of the frame last prepared ([`prepare_frame`](Self::prepare_frame),
    /// to be recorded with [`record_frame`](Self::record_frame)) or rendered, as
    /// [`backward`](Self::backward) checks it, with its pipelines and scratch built or grown
    /// now; nothing is recorded. [`record_backward`](Self::record_backward) then records it
    /// into the caller's recorder after the frame and after the pass that writes
    /// `pixel_grads` (a loss on the GPU), so frame, loss and backward are one submission.
    pub fn prepare_backward(
        &mut self,
        scene: &GpuScene,
        pixel_grads: &PixelGradients,
        grads: &GpuGradients,
        options: &BackwardOptions,
    ) -> Result<BackwardPlan> {
        self.plan_backward(scene, pixel_grads, None, grads, options)
    }

    /// The checks of a backward over the last frame and the state it needs (pipelines,
    /// scratch sized for the frame's intersections), built or grown now; nothing is recorded.
    /// [`record_backward`](Self::record_backward) records it into a caller's submission.
    pub(crate) fn plan_backward(
        &mut self,
        scene: &GpuScene,
        pixel_grads: &PixelGradients,
        features: Option<&FeatureGradients>,
        grads: &GpuGradients,
        options: &BackwardOptions,
    ) -> Result<BackwardPlan> {
        let Some((frame, num_isect)) = self.frames.last_raster else {
            return Err(Error::InvalidArgument("backward: no rendered frame (call render first)".into()));
        };
        if frame.kind != scene.kind() {
            return Err(Error::InvalidArgument(format!(
                "backward: the last frame rendered {:?} splats, the scene holds {:?}",
                frame.kind,
                scene.kind()
            )));
        }
        if !KindSpec::of(frame.kind).surface_gradients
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
        let state = self.backward.ensure(&self.ctx, self.shapes.profile.blend_backward_wg, self.shapes.alpha_bounds)?;
        state.prepare(&self.ctx, &frame, num_isect, mode)?;
        let blend_wg = state.blend_workgroup();
        let chunk = self.feature_chunk();
        if let Some(f) = features {
            let deterministic = mode == BackwardMode::Deterministic;
            let (ctx, bounds) = (&self.ctx, self.shapes.alpha_bounds);
            self.features.prepare_backward(ctx, &frame, num_isect, f, deterministic, chunk, blend_wg, bounds)?;
        }

        Ok(BackwardPlan { frame, num_isect, mode, chunk })
    }

    /// Records the backward [`prepare_backward`](Self::prepare_backward) prepared (with the
    /// same scene, gradients and pixel gradients) into `rec`: `grads` is overwritten (its
    /// accumulators added to) when the submission runs. Stamps "zero", "blend_backward", ...,
    /// "project_backward" ([`BACKWARD_STAGES`]); with profiling on, one per dispatch.
    pub fn record_backward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        plan: &BackwardPlan,
        scene: &'a GpuScene,
        pixel_grads: &PixelGradients<'a>,
        features: Option<&FeatureGradients<'a>>,
        grads: &'a GpuGradients,
    ) -> Result<()> {
        let BackwardPlan { frame, num_isect, mode, chunk } = *plan;
        let state = self.backward.state.as_ref().ok_or_else(|| Error::InvalidArgument("backward state".into()))?;
        let v = self.frames.view(frame)?;
        state.record_screen(rec, &self.ctx, &v, &self.forward.sort, pixel_grads, mode, num_isect)?;
        if let Some(f) = features {
            let sorted = state.sorted(mode, num_isect);
            let (grad2d, dummy) = (state.grad2d()?, state.dummy());
            self.features.record_backward(rec, &self.ctx, &v, num_isect, f, mode, chunk, grad2d, sorted, dummy)?;
        }
        state.record_params(rec, &self.ctx, &v, scene, grads)?;
        rec.timestamp("project_backward")
    }

    /// With profiling on, [`backward`](Self::backward) stamps every dispatch and keeps the GPU
    /// time per pass ([`last_backward_passes`](Self::last_backward_passes)). Results are the same.
    pub fn set_profile(&mut self, on: bool) {
        self.backward.profile = on;
    }

    /// `(pass, ms)` of the last backward run with profiling on, in recording order (the
    /// interval ending at each dispatch, so a fill or copy before a dispatch counts with it).
    pub fn last_backward_passes(&self) -> &[(String, f64)] {
        &self.backward.passes
    }

    /// Rebuilds the backward's pipelines with the blend backward's workgroup size `wg` (the
    /// invocations per 16×16 tile, rounded to whole subgroups; each covers 256 / `wg` pixels)
    /// instead of the profile's `blend_backward_wg` (by default 256 on a GPU, a subgroup or 8 on
    /// a CPU device; `None` restores it). The gradients are the same up to rounding (a
    /// different summation order); tests use this to check both shapes on one device.
    pub fn set_blend_backward_workgroup(&mut self, wg: Option<u32>) -> Result<()> {
        let wg = wg.unwrap_or(self.shapes.profile.blend_backward_wg);
        self.backward.rebuild(&self.ctx, wg, self.shapes.alpha_bounds)
    }

    /// The launch shape of `kind`'s blend backward pipelines (`None` until they are built: the
    /// 3DGS ones at the first backward or [`set_blend_backward_workgroup`](Self::set_blend_backward_workgroup),
    /// the others at their kind's first backward after that). Benchmarks print it.
    pub fn blend_backward_shape(&self, kind: SplatKind) -> Option<BlendBackwardShape> {
        self.backward.state.as_ref()?.shape(kind)
    }

    /// GPU milliseconds of each of [`BACKWARD_STAGES`] in the last [`backward`](Self::backward)
    /// (empty before the first; 0 for a stage that did not run or without timestamps).
    pub fn backward_stage_ms(&self) -> &[(&'static str, f64)] {
        self.backward.state.as_ref().map_or(&[], |s| s.stage_ms.as_slice())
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
        let Some((frame, _)) = self.frames.last_raster else {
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
        let state = self.backward.ensure(&self.ctx, self.shapes.profile.blend_backward_wg, self.shapes.alpha_bounds)?;
        state.ensure_host(&self.ctx, frame.pixels())?;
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
        // The buffers live in the backward state; take them out for the call.
        let uploads = state.host.take();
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
        if let Some(state) = self.backward.state.as_mut() {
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
        let not_run = || Error::InvalidArgument("download screen gradients: no backward has run".into());
        let (Some((frame, _)), Some(state)) = (self.frames.last_raster, self.backward.state.as_ref()) else {
            return Err(not_run());
        };
        let grad2d = state.grad2d().map_err(|_| not_run())?;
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
