//! [`Renderer`]: owns the renderer's parts (the forward passes, the frame buffers, the backward
//! and the feature passes, each in its module) and runs a forward frame: one submission with an
//! intersection capacity from the last frame's count, or two with one host readback between
//! them (see [`crate::render`] for the pass sequence), then brings the images back.

use std::sync::Arc;

use super::backward::Backward;
use super::buffers::FrameBuffers;
use super::features::{FeatureInput, FeatureState};
use super::forward::Forward;
use super::frame::{Frame, RenderOptions, CHANNELS, POISON, STAGES};
use super::outputs::read_outputs;
use super::shapes::Shapes;
use super::{GpuProjection, GpuScene, MemoryReport, RenderOutputs};
use crate::camera::Camera;
use crate::error::{Error, Result};
use crate::vk::{Context, DeviceProfile, Recorder, Timings};

/// The GPU renderer. Owns the pipelines, the sort/scan/gather kernels and every
/// per-frame buffer; buffers are sized from capacities, reused across frames and grown (by
/// half again, within the device's storage-buffer range) when a frame needs more.
pub struct Renderer {
    pub(super) ctx: Arc<Context>,
    /// The kernel shapes in use (the profile and the `set_*` overrides).
    pub(super) shapes: Shapes,
    /// The forward's passes (shared stages and each kind's) and kernels.
    pub(super) forward: Forward,
    /// Every per-frame buffer and what the last frame was.
    pub(super) frames: FrameBuffers,
    /// The backward's pipelines and scratch (render/backward), built on the first backward.
    pub(super) backward: Backward,
    /// Feature splatting's pipelines and buffers (render/features), built on first use.
    pub(super) features: FeatureState,
    /// The contributor maps' pipelines (render/contributors), built on first use.
    pub(super) contributors: super::contributors::ContributorState,
    /// Frames in one submission ([`set_single_submission`](Self::set_single_submission)).
    single_submission: bool,
    /// The intersection counts of the last frames (at most [`COUNT_WINDOW`]): the next
    /// one-submission frame has room for the largest of them ([`isect_capacity_for`]).
    recent_counts: std::collections::VecDeque<u32>,
    /// A capacity for the next one-submission frame only ([`set_next_capacity`](Self::set_next_capacity)).
    next_capacity: Option<u32>,
}

/// Frames whose intersection counts size the one-submission capacity: a pass over a dataset of
/// up to this many views (so every view's frame was seen), and it follows the counts down as
/// well as up (the tile sort runs over all of the capacity).
const COUNT_WINDOW: usize = 64;

/// The intersection capacity for a frame like one that had `count`: a quarter more, at least
/// 1,024 more (another view of the same scene, a few steps of training).
fn isect_capacity_for(count: u32) -> u32 {
    count.saturating_add((count / 4).max(1024))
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
        let shapes = Shapes::new(profile);
        Ok(Self {
            forward: Forward::new(ctx, profile, &shapes)?,
            frames: FrameBuffers::new(ctx)?,
            shapes,
            backward: Backward::default(),
            features: FeatureState::default(),
            contributors: Default::default(),
            ctx: ctx.clone(),
            single_submission: true,
            recent_counts: Default::default(),
            next_capacity: None,
        })
    }

    pub fn context(&self) -> &Arc<Context> {
        &self.ctx
    }

    /// The kernel profile this renderer was built with (the `set_*` calls below change the
    /// shapes in use, not this).
    pub fn device_profile(&self) -> &DeviceProfile {
        &self.shapes.profile
    }

    /// Rebuilds the forward blends with workgroup size `wg` (rounded to whole subgroups; each
    /// invocation blends 256 / `wg` pixels of its tile) instead of the profile's `blend_wg` (by
    /// default 256 on a GPU, a subgroup or 8 on a CPU device); `None` restores the profile's.
    /// The images are the same bit for bit; tests use this to run both shapes on one device.
    pub fn set_blend_workgroup(&mut self, wg: Option<u32>) -> Result<()> {
        let shapes = Shapes { blend_wg_override: wg, ..self.shapes.clone() };
        self.forward.rebuild(&self.ctx, &shapes)?;
        self.shapes = shapes;
        Ok(())
    }

    /// Turns the 3DGS blends' alpha boxes on (the default) or off and rebuilds those pipelines.
    /// With several pixels per invocation (the CPU shape), the forward blend and the blend
    /// backward visit, per Gaussian, only the pixel slots its box (`glsl/lib/alpha_bound.glsl`:
    /// outside it alpha < 1/255) touches. The pixels left out would skip it anyway: images and
    /// gradients are the same bits (tests compare both settings); off is for tests and same-run
    /// comparisons (the profile's `alpha_bounds` at construction).
    pub fn set_alpha_bounds(&mut self, on: bool) -> Result<()> {
        self.shapes.alpha_bounds = on;
        self.forward.rebuild(&self.ctx, &self.shapes)?;
        if let Some(wg) = self.backward.asked_workgroup() {
            self.backward.rebuild(&self.ctx, wg, on)?;
        }
        Ok(())
    }

    /// The device memory this renderer holds now (forward and backward buffers at their
    /// current capacities), buffer by buffer, from the buffers' sizes.
    pub fn memory_report(&self) -> MemoryReport {
        let mut r = MemoryReport::default();
        self.frames.memory_report(&mut r);
        self.backward.memory_report(&mut r);
        r
    }

    /// Renders `scene` from `camera`. One submission when the frame fits the intersection
    /// capacity the last frames suggest ([`next_capacity`](Self::next_capacity): the largest count
    /// of the last 64 + ¼, at least + 1,024; entries past the real
    /// count are sentinels sorted behind every tile), else (the first frame, or one that
    /// overflowed: rendered again) two submissions with one host readback between them (the
    /// intersection count, which sizes the intersection buffers). The image is the same bits
    /// either way. `RenderOutputs::stage_ms` holds the GPU time of every stage ([`STAGES`]).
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

    /// Runs only the projection stage (project, sh_color, depth sort, scan) and downloads its
    /// per-Gaussian outputs.
    pub fn project(&mut self, scene: &GpuScene, camera: &Camera, options: &RenderOptions) -> Result<GpuProjection> {
        let frame = self.prepare(scene, camera, options)?;
        self.run_projection(scene, &frame, options)?;
        self.download_projection()
    }

    /// A whole frame: prepare, projection, readback, raster (and the feature chunks), outputs.
    pub(super) fn render_frame(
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
            self.frames.last_n = None;
            return Ok(RenderOutputs::empty(frame.width, frame.height));
        }
        if let (true, None, Some(capacity)) = (self.single_submission, features, self.take_capacity()) {
            if let Some(out) = self.render_frame_single(scene, camera, options, read_back, capacity)? {
                return Ok(out);
            }
        }
        if let Some(f) = features {
            let chunk = self.feature_chunk();
            self.features.prepare_forward(&self.ctx, &self.shapes, &frame, f, chunk)?;
        }
        let (num_isect, t1) = self.run_projection(scene, &frame, options)?;
        self.frames.ensure_isect(&self.ctx, &self.forward.sort, num_isect)?;
        let t2 = self.run_raster(&frame, num_isect, options, read_back, features)?;
        let mut out = if read_back {
            read_outputs(&self.frames, &frame)?
        } else {
            RenderOutputs::empty(frame.width, frame.height)
        };
        if let Some(f) = features {
            self.features.last_channels = Some(f.channels);
            out.feature_channels = f.channels;
            if read_back {
                out.features = self.features.read(&frame, f.channels)?;
            }
        }
        self.frames.last_raster = Some((frame, num_isect));
        self.note_count(num_isect);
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

    /// The capacity the next one-submission frame is recorded with: the one
    /// [`set_next_capacity`](Self::set_next_capacity) gave (used once), else room for the
    /// largest count of the last frames (`None` before the first counted frame). While those
    /// counts fit the storage-buffer range, so does the room (the lists are then bound with
    /// descriptors, faster than through addresses on some devices; a frame that outgrows it
    /// overflows and is rendered again, and its count lifts the limit).
    pub fn next_capacity(&self) -> Option<u32> {
        self.next_capacity.or_else(|| {
            let largest = self.recent_counts.iter().copied().max()?;
            let in_range = (u64::from(self.ctx.info().max_storage_buffer_range) / 4).min(u64::from(u32::MAX)) as u32;
            let room = isect_capacity_for(largest);
            Some(if largest < in_range { room.min(in_range) } else { room })
        })
    }

    /// The capacity of the next one-submission frame only, instead of the one the recent
    /// counts give (a caller that knows its frame; too small a capacity makes the frame
    /// overflow and render again); `None` also forgets the recent counts, so the next frame
    /// counts its intersections first (a scene that changed size).
    pub fn set_next_capacity(&mut self, capacity: Option<u32>) {
        self.next_capacity = capacity.map(|c| c.max(1));
        if capacity.is_none() {
            self.recent_counts.clear();
        }
    }

    /// The capacity for this frame (taking a one-off [`set_next_capacity`](Self::set_next_capacity)).
    pub(crate) fn take_capacity(&mut self) -> Option<u32> {
        let c = self.next_capacity();
        self.next_capacity = None;
        c
    }

    /// Notes a frame's intersection count for the next frames' capacity.
    pub(crate) fn note_count(&mut self, count: u32) {
        if count == u32::MAX {
            return; // a count that passed 2^32 (the frame failed): no capacity to learn from
        }
        if self.recent_counts.len() == COUNT_WINDOW {
            self.recent_counts.pop_front();
        }
        self.recent_counts.push_back(count);
    }

    /// Frames in one submission where the last frames' counts give a capacity (default on);
    /// off: two submissions and the count readback every frame (the same images).
    pub fn set_single_submission(&mut self, on: bool) {
        self.single_submission = on;
    }

    /// [`render_frame`](Self::render_frame) as one submission with room for `capacity`
    /// intersections; `None` if the frame overflowed it (the caller renders it again).
    fn render_frame_single(
        &mut self,
        scene: &GpuScene,
        camera: &Camera,
        options: &RenderOptions,
        read_back: bool,
        capacity: u32,
    ) -> Result<Option<RenderOutputs>> {
        let plan = self.prepare_frame(scene, camera, options, capacity)?;
        let t = {
            let mut rec = Recorder::new(&self.ctx)?;
            if options.poison {
                rec.fill(&self.frames.view(plan.frame)?.pixels.readback, POISON, None)?;
            }
            self.record_planned(&mut rec, scene, &plan, None)?;
            self.record_output_copies(&mut rec, plan.frame, read_back)?;
            rec.timestamp("end")?;
            rec.submit_and_wait()?
        };
        let status = self.frame_status(&plan)?;
        let count = status.num_intersections;
        self.note_count(count);
        if status.overflowed {
            return Ok(None);
        }
        let frame = plan.frame;
        let mut out = if read_back {
            read_outputs(&self.frames, &frame)?
        } else {
            RenderOutputs::empty(frame.width, frame.height)
        };
        // The backward differentiates the real list (sentinels past `count` are never read).
        self.frames.last_raster = Some((frame, capacity));
        out.num_intersections = count;
        out.gpu_ms = t.between("start", "end").unwrap_or(0.0) / 1e6;
        for (i, stage) in STAGES.into_iter().enumerate() {
            let prev = match i {
                0 => "start",
                4 => "raster",
                _ => STAGES[i - 1],
            };
            out.stage_ms.push((stage, t.between(prev, stage).unwrap_or(0.0) / 1e6));
        }
        Ok(Some(out))
    }

    /// Checks the camera, writes the frame parameters, grows the buffers and builds the
    /// scene's kind's passes as needed.
    pub(super) fn prepare(&mut self, scene: &GpuScene, camera: &Camera, options: &RenderOptions) -> Result<Frame> {
        let kernels = (&self.forward.sort, &self.forward.scan);
        let frame = self.frames.prepare(&self.ctx, kernels, scene, camera, options)?;
        self.forward.ensure_kind(&self.ctx, &self.shapes, frame.kind)?;
        Ok(frame)
    }

    /// Submission 1: projection, colour, depth sort, tiles_touched in depth order, scan.
    /// Returns the intersection count and the timestamps.
    fn run_projection(&mut self, scene: &GpuScene, frame: &Frame, options: &RenderOptions) -> Result<(u32, Timings)> {
        let mut rec = Recorder::new(&self.ctx)?;
        let v = self.frames.view(*frame)?;
        self.forward.record_projection(&mut rec, &v, &self.frames.count, scene, options, true)?;
        let timings = rec.submit_and_wait()?;
        drop(rec);
        self.frames.last_n = Some(frame.n);
        // THE host readback of the frame: the number of (tile, Gaussian) intersections, which
        // sizes the intersection buffers and the tile sort. Everything else stays on the GPU.
        let count = self.frames.read_count()?;
        if count == u32::MAX {
            // isect_wrap_check's mark: the u32 count passed 2^32.
            return Err(Error::InvalidArgument(format!(
                "the frame has 2^32 or more (tile, Gaussian) intersections ({} Gaussians, {}x{} pixels), more than \
                 the engine can sort; render fewer or smaller Gaussians, or a smaller image",
                frame.n, frame.width, frame.height
            )));
        }
        Ok((count, timings))
    }

    /// Submission 2: intersections, tile sort, tile ranges, blend, (feature chunks,) copy to
    /// the readbacks.
    fn run_raster(
        &self,
        frame: &Frame,
        num_isect: u32,
        options: &RenderOptions,
        read_back: bool,
        features: Option<&FeatureInput>,
    ) -> Result<Timings> {
        let v = self.frames.view(*frame)?;
        let px = v.pixels;
        let mut rec = Recorder::new(&self.ctx)?;
        let outputs = px.outputs();
        if options.poison {
            rec.fill(&px.readback, POISON, None)?;
        }
        self.forward.record_raster(&mut rec, &v, num_isect, false, outputs, options, true)?;
        if let Some(f) = features {
            self.features.record_forward(&mut rec, &v, f, self.feature_chunk(), read_back, options.poison)?;
        }
        self.record_output_copies(&mut rec, *frame, read_back)?;
        rec.timestamp("end")?;
        rec.submit_and_wait()
    }

    /// Records the copies of the frame's outputs to the readback buffer (`read_back`) and of
    /// the kind's own outputs to theirs (always).
    fn record_output_copies<'a>(&'a self, rec: &mut Recorder<'a>, frame: Frame, read_back: bool) -> Result<()> {
        let v = self.frames.view(frame)?;
        let px = v.pixels;
        let outputs = px.outputs();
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
        if let Some(extra) = v.pixel_extras()? {
            // The kind's own outputs (read back even for a frame left on the GPU).
            let mut offset = 0;
            for (b, words) in extra.buffers.iter().zip(&extra.words) {
                rec.no_barrier_next();
                rec.copy_region(b, 0, &extra.readback, offset, p * words)?;
                offset += p * words;
            }
        }
        Ok(())
    }
}
