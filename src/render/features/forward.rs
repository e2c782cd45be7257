//! The forward feature chunks: checking a frame's [`FeatureInput`], building the kind's feature
//! blend for the chunk size, recording the chunks after the colour blend and reading the image
//! back.

use std::sync::Arc;

use super::{FeatureBlendPass, FeatureInput, FeatureState, MAX_FEATURE_CHANNELS};
use crate::error::{Error, Result};
use crate::render::buffers::FrameView;
use crate::render::frame::{Frame, BATCH, POISON};
use crate::render::gpu_scene::check_storage_range;
use crate::render::kind::KindSpec;
use crate::render::shapes::{blend_list_bytes, blend_specialisation, Shapes};
use crate::scene::SplatKind;
use crate::shaders::spec;
use crate::vk::{Buffer, Context, DeviceInfo, Memory, Recorder};

/// Splats per batch of a forward feature pass staging `staged` bytes each.
fn forward_batch(info: &DeviceInfo, staged: u32) -> Result<u32> {
    let batch = BATCH.min(info.max_shared_memory.saturating_sub(64) / staged);
    if batch == 0 {
        return Err(Error::NoDevice(format!(
            "{}: {} bytes of shared memory are too few for a feature pass",
            info.name, info.max_shared_memory
        )));
    }
    Ok(batch)
}

impl FeatureState {
    /// Checks `input` against the frame and makes the feature pass (`chunk` channels, at most
    /// the input's) and buffers exist.
    pub(in crate::render) fn prepare_forward(
        &mut self,
        ctx: &Arc<Context>,
        shapes: &Shapes,
        frame: &Frame,
        input: &FeatureInput,
        chunk: u32,
    ) -> Result<()> {
        let c = input.channels;
        if c == 0 || c > MAX_FEATURE_CHANNELS {
            return Err(Error::InvalidArgument(format!(
                "features: {c} channels (1 ..= {MAX_FEATURE_CHANNELS} supported)"
            )));
        }
        if !Arc::ptr_eq(input.features.context(), ctx) {
            return Err(Error::InvalidArgument("features: the buffer belongs to another context".into()));
        }
        let words = u64::from(frame.n) * u64::from(c);
        if input.features.size() / 4 < words {
            return Err(Error::InvalidArgument(format!(
                "features: buffer {:?} holds {} floats, {} splats × {c} channels need {words}",
                input.features.name(),
                input.features.size() / 4,
                frame.n
            )));
        }
        if !input.background.is_empty() && input.background.len() != c as usize {
            return Err(Error::InvalidArgument(format!(
                "features: {} background values for {c} channels",
                input.background.len()
            )));
        }
        if let Some(v) = input.background.iter().find(|v| !v.is_finite()) {
            return Err(Error::InvalidArgument(format!("features: background value {v} is not finite")));
        }
        self.forward_pass(ctx, shapes, frame.kind, chunk.min(c))?;
        let out_words = u64::from(c) * u64::from(frame.pixels());
        check_storage_range(ctx, "out_features", 4 * out_words)?;
        if self.out.as_ref().is_none_or(|(cap, _)| *cap < out_words) {
            self.out = None;
            self.out = Some((out_words, Buffer::with_len::<f32>(ctx, "out_features", out_words as usize)?));
        }
        if self.readback.as_ref().is_none_or(|(cap, _)| *cap < out_words) {
            self.readback = None;
            let b = Buffer::new(ctx, "feature readback", 4 * out_words, Memory::Download)?;
            self.readback = Some((out_words, b));
        }
        let background: Vec<f32> =
            if input.background.is_empty() { vec![0.0; c as usize] } else { input.background.to_vec() };
        if self.background.as_ref().is_none_or(|(cap, _)| *cap < c) {
            self.background = None;
            self.background = Some((c, Buffer::new(ctx, "feature background", 4 * u64::from(c), Memory::Upload)?));
        }
        let (_, bg) = self.background.as_mut().ok_or_else(|| Error::InvalidArgument("feature background".into()))?;
        bg.mapped_mut()?[..4 * c as usize].copy_from_slice(bytemuck::cast_slice(&background));
        Ok(())
    }

    /// Builds (once per kind and chunk) the forward feature blend, in the colour blend's shape
    /// with the chunk in place of the colour and the batch that fits the device.
    fn forward_pass(&mut self, ctx: &Arc<Context>, shapes: &Shapes, kind: SplatKind, chunk: u32) -> Result<()> {
        if self.forward.iter().any(|(k, c, _)| *k == kind && *c == chunk) {
            return Ok(());
        }
        let info = ctx.info();
        let kind_spec = KindSpec::of(kind);
        let wg = shapes.blend_workgroup(info);
        let bounds = kind_spec.alpha_bounds && shapes.alpha_bounds;
        let mut constants = blend_specialisation(wg, bounds);
        let list = blend_list_bytes(&constants) / BATCH; // bytes per staged splat of the slot walks
        let batch = forward_batch(info, kind_spec.feature_staged_bytes + 4 * chunk + list)?;
        for (id, value) in constants.iter_mut() {
            if *id == spec::CHANNELS {
                *value = chunk;
            } else if *id == spec::BATCH {
                *value = batch;
            }
        }
        self.forward.push((kind, chunk, FeatureBlendPass::new(ctx, kind, &constants)?));
        Ok(())
    }

    /// Records the feature chunks of the frame (after its blend) and, with `read_back`, the copy
    /// of their image to the readback buffer.
    pub(in crate::render) fn record_forward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        v: &FrameView<'a>,
        input: &FeatureInput<'a>,
        chunk: u32,
        read_back: bool,
        poison: bool,
    ) -> Result<()> {
        let missing = || Error::InvalidArgument("feature buffers not prepared".into());
        let out = &self.out.as_ref().ok_or_else(missing)?.1;
        let bg = &self.background.as_ref().ok_or_else(missing)?.1;
        let c = input.channels;
        let chunk = chunk.min(c);
        let kind = v.frame.kind;
        let pass = &self.forward.iter().find(|(k, ch, _)| *k == kind && *ch == chunk).ok_or_else(missing)?.2;
        let words = u64::from(c) * u64::from(v.frame.pixels());
        if poison {
            rec.fill(out, POISON, Some(4 * words))?;
        }
        for c0 in (0..c).step_by(chunk as usize) {
            let push = [c, c0];
            pass.record(rec, v, input.features, bg, out, bytemuck::cast_slice(&push))?;
            // Chunks write disjoint channels of one image.
            rec.no_barrier_next();
        }
        rec.timestamp("features")?;
        if read_back {
            let rb = &self.readback.as_ref().ok_or_else(missing)?.1;
            if poison {
                rec.fill(rb, POISON, Some(4 * words))?;
            }
            rec.copy_region(out, 0, rb, 0, 4 * words)?;
        }
        Ok(())
    }

    /// The last feature frame's image from the readback buffer.
    pub(in crate::render) fn read(&self, frame: &Frame, channels: u32) -> Result<Vec<f32>> {
        let rb = &self.readback.as_ref().ok_or_else(|| Error::InvalidArgument("feature readback".into()))?.1;
        let bytes = rb.mapped()?;
        let n = 4 * channels as usize * frame.pixels() as usize;
        Ok(bytemuck::pod_collect_to_vec(&bytes[..n]))
    }
}
