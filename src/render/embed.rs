//! The embedding API: recording a whole frame into a caller's [`Recorder`] with no host readback
//! ([`Renderer::prepare_frame`] → [`Renderer::record_frame`] → [`Renderer::frame_status`]),
//! writing colour (and depth) into caller buffers, with a caller-chosen intersection capacity in
//! place of the readback of the intersection count.

use std::sync::Arc;

use super::frame::{Frame, RenderOptions, CHANNELS};
use super::{GpuScene, Renderer};
use crate::camera::Camera;
use crate::error::{Error, Result};
use crate::vk::{Buffer, Recorder};

/// A frame prepared for recording into a caller's [`Recorder`] ([`Renderer::prepare_frame`]).
#[derive(Clone, Copy, Debug)]
pub struct FramePlan {
    pub(super) frame: Frame,
    isect_capacity: u32,
    poison: bool,
}

impl FramePlan {
    pub fn width(&self) -> u32 {
        self.frame.width
    }
    pub fn height(&self) -> u32 {
        self.frame.height
    }
    /// Intersections the recorded frame has room for.
    pub fn isect_capacity(&self) -> u32 {
        self.isect_capacity
    }
}

/// What a frame recorded with [`Renderer::record_frame`] found, read after its submission.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FrameStatus {
    /// The frame's (tile, Gaussian) intersections (all of them, also past the capacity);
    /// `u32::MAX` when there were 2^32 or more, which no frame can hold (fewer Gaussians or a
    /// smaller image).
    pub num_intersections: u32,
    pub isect_capacity: u32,
    /// `num_intersections > isect_capacity`: intersections were dropped, the image is
    /// incomplete; prepare again with a capacity of at least `num_intersections`.
    pub overflowed: bool,
}

impl Renderer {
    /// Embedding, step 1 of 3: checks the camera, writes the frame parameters and makes sure
    /// every buffer of the frame exists, with room for `isect_capacity` (tile, Gaussian)
    /// intersections. Nothing is recorded or submitted. The plan stays valid until the next
    /// `prepare_frame`, `render` or `project` on this renderer (they rewrite the parameters).
    ///
    /// A good capacity is the last frame's [`FrameStatus::num_intersections`] with some
    /// headroom; [`Renderer::render`] of the same view also reports it.
    pub fn prepare_frame(
        &mut self,
        scene: &GpuScene,
        camera: &Camera,
        options: &RenderOptions,
        isect_capacity: u32,
    ) -> Result<FramePlan> {
        if isect_capacity == 0 {
            return Err(Error::InvalidArgument("prepare_frame: isect_capacity must be at least 1".into()));
        }
        let frame = self.prepare(scene, camera, options)?;
        if frame.pixels() == 0 {
            return Err(Error::InvalidArgument(format!("prepare_frame: empty image {}x{}", frame.width, frame.height)));
        }
        self.frames.ensure_isect_capacity(&self.ctx, &self.forward.sort, isect_capacity)?;
        self.frames.last_n = Some(frame.n);
        self.features.last_channels = None;
        // The frame a backward differentiates ([`prepare_backward`](Self::prepare_backward)).
        self.frames.last_raster = Some((frame, isect_capacity));
        Ok(FramePlan { frame, isect_capacity, poison: options.poison })
    }

    /// Embedding, step 2 of 3: records the whole frame (projection, depth sort, scan, emit,
    /// tile sort, tile ranges, blend) into the caller's `rec`, with no host readback: the
    /// intersection list is `plan.isect_capacity()` long, entries past the real count are
    /// sentinel keys that sort behind every tile and are ignored, and intersections past the
    /// capacity are dropped on the GPU (then [`frame_status`](Self::frame_status) reports
    /// `overflowed` after the submission and the caller re-plans with at least
    /// `num_intersections`). The tile sort runs over the whole capacity, so a capacity far
    /// above the need costs sort time.
    ///
    /// Writes interleaved RGB f32 (`3 · width · height`, background composited) into `color`
    /// and, if given, the expected depth Σwz/Σw (`width · height` f32) into `depth`; both must
    /// be storage buffers of this renderer's context, at least that large, and stay untouched
    /// until the submission completes (the recorder borrows them). The caller submits `rec`
    /// (and may record its own work before and after: every command is behind a full
    /// compute/transfer barrier).
    pub fn record_frame<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        scene: &'a GpuScene,
        plan: &FramePlan,
        color: &'a Buffer,
        depth: Option<&'a Buffer>,
    ) -> Result<()> {
        self.record_planned(rec, scene, plan, Some((color, depth)))
    }

    /// [`record_frame`](Self::record_frame) into the caller's colour (and depth) buffers, or
    /// with `caller` `None` into the renderer's own outputs (what
    /// [`render_on_gpu`](Self::render_on_gpu) leaves: [`color_buffer`](Self::color_buffer),
    /// the surfel maps, ...) with the stamps of [`render`](Self::render) ("start", the
    /// [`super::STAGES`]): the training step's and `render`'s one-submission frames.
    pub(crate) fn record_planned<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        scene: &'a GpuScene,
        plan: &FramePlan,
        caller: Option<(&'a Buffer, Option<&'a Buffer>)>,
    ) -> Result<()> {
        let frame = plan.frame;
        if scene.len() != frame.n {
            return Err(Error::InvalidArgument(format!(
                "record_frame: the scene has {} Gaussians, the plan was made for {}",
                scene.len(),
                frame.n
            )));
        }
        let missing = || Error::InvalidArgument("record_frame: call prepare_frame first".into());
        let is = self.frames.isect().ok_or_else(missing)?;
        let v = self.frames.view(frame).map_err(|_| missing())?;
        if is.capacity < plan.isect_capacity {
            return Err(Error::InvalidArgument("record_frame: the plan is stale (call prepare_frame again)".into()));
        }
        let options = RenderOptions { poison: plan.poison, ..RenderOptions::default() };
        let Some((color, depth)) = caller else {
            self.forward.record_projection(rec, &v, &self.frames.count, scene, &options, true)?;
            let outputs = v.pixels.outputs();
            return self.forward.record_raster(rec, &v, plan.isect_capacity, true, outputs, &options, true);
        };
        let p = u64::from(frame.pixels()) * 4;
        for (what, b, bytes) in [("color", Some(color), p * u64::from(CHANNELS)), ("depth", depth, p)] {
            let Some(b) = b else { continue };
            if !Arc::ptr_eq(b.context(), &self.ctx) {
                return Err(Error::InvalidArgument(format!(
                    "record_frame: {what} buffer {:?} belongs to another context",
                    b.name()
                )));
            }
            if b.size() < bytes {
                return Err(Error::InvalidArgument(format!(
                    "record_frame: {what} buffer {:?} has {} bytes, the {}x{} frame needs {bytes}",
                    b.name(),
                    b.size(),
                    frame.width,
                    frame.height
                )));
            }
        }
        self.forward.record_projection(rec, &v, &self.frames.count, scene, &options, false)?;
        let px = v.pixels;
        let outputs = [color, &px.alpha, depth.unwrap_or(&px.depth), &px.median_depth, &px.n_contrib, &px.final_t];
        self.forward.record_raster(rec, &v, plan.isect_capacity, true, outputs, &options, false)
    }

    /// Embedding, step 3 of 3 (after the caller's submission has completed): the frame's
    /// intersection count and whether it overflowed the plan's capacity (then the image is
    /// incomplete: re-plan with a capacity of at least `num_intersections` and record again).
    pub fn frame_status(&self, plan: &FramePlan) -> Result<FrameStatus> {
        let num_intersections = self.frames.read_count()?;
        Ok(FrameStatus {
            num_intersections,
            isect_capacity: plan.isect_capacity,
            overflowed: num_intersections > plan.isect_capacity,
        })
    }
}
