//! The feature chunks' backward: checking the [`FeatureGradients`] against the last feature
//! frame, building the kind's feature blend backward, the reduce and the record fold for the
//! chunk size, and recording every chunk inside the backward's submission.

use std::sync::Arc;

use super::{BackwardReduceBindings, FeatureBackwardPasses, FeatureGradients, FeatureRecordsBindings, FeatureState};
use crate::error::{Error, Result};
use crate::kernels::groups_1d;
use crate::render::buffers::FrameView;
use crate::render::frame::{grown_wide, Frame};
use crate::render::gpu_scene::check_wide_range;
use crate::render::kind::KindSpec;
use crate::render::BackwardMode;
use crate::shaders::{self, spec};
use crate::vk::{Buffer, Context, Pass, Recorder};

impl FeatureState {
    /// Checks the backward's feature inputs against the last frame and builds the passes and
    /// scratch for `num_isect` intersections, `chunk` channels per pass (at most the frame's),
    /// the blend backward in workgroups of `blend_wg` with the alpha boxes `bounds`.
    #[allow(clippy::too_many_arguments)]
    pub(in crate::render) fn prepare_backward(
        &mut self,
        ctx: &Arc<Context>,
        frame: &Frame,
        num_isect: u32,
        features: &FeatureGradients,
        deterministic: bool,
        chunk: u32,
        blend_wg: u32,
        bounds: bool,
    ) -> Result<()> {
        let Some(c) = self.last_channels else {
            return Err(Error::InvalidArgument(
                "backward: feature gradients given, but the last frame was rendered without features".into(),
            ));
        };
        let need = [
            ("rendered-feature gradient", features.pixels, u64::from(c) * u64::from(frame.pixels())),
            ("features", features.features, u64::from(c) * u64::from(frame.n)),
            ("feature gradient output", features.out, u64::from(c) * u64::from(frame.n)),
        ];
        for (what, b, words) in need {
            if b.size() / 4 < words {
                return Err(Error::InvalidArgument(format!(
                    "backward: {what} buffer {:?} holds {} floats, {words} needed ({c} channels)",
                    b.name(),
                    b.size() / 4
                )));
            }
        }
        let chunk = chunk.min(c);
        let kind_spec = KindSpec::of(frame.kind);
        let kf = kind_spec.feature_screen_len + chunk;
        let info = ctx.info();
        let wg = info.workgroup_size(128);
        if !self.backward.iter().any(|(k, ch, _)| *k == frame.kind && *ch == chunk) {
            let staged = kind_spec.feature_staged_bytes + 4 * chunk;
            let extra = [(spec::CHANNELS, chunk), (spec::RECORD_LEN, kf)];
            let passes = FeatureBackwardPasses::new(ctx, frame.kind, staged, kf, blend_wg, bounds, &extra)?;
            self.backward.push((frame.kind, chunk, passes));
        }
        if !self.reduce.iter().any(|(k, _)| *k == kf) {
            let constants = [(spec::WORKGROUP, wg), (spec::RECORD_LEN, kf)];
            self.reduce.push((kf, Pass::new(ctx, shaders::BACKWARD_REDUCE, &constants)?));
        }
        if !self.records.iter().any(|(k, _)| *k == chunk) {
            let constants = [(spec::WORKGROUP, wg), (spec::CHANNELS, chunk)];
            self.records.push((chunk, Pass::new(ctx, shaders::FEATURE_RECORDS, &constants)?));
        }
        // Records and partials go through device addresses past the range (vk::wide).
        let rec_words = u64::from(kf) * u64::from(frame.n.max(1));
        if self.records_buf.as_ref().is_none_or(|(cap, _)| *cap < rec_words) {
            self.records_buf = None;
            let cap = u64::from(grown_wide(ctx, frame.n.max(1), 4 * u64::from(kf))) * u64::from(kf);
            check_wide_range(ctx, "feature records", 4 * cap)?;
            self.records_buf = Some((cap, Buffer::with_len::<f32>(ctx, "feature records", cap as usize)?));
        }
        if deterministic {
            let words = u64::from(kf) * u64::from(num_isect.max(1));
            if self.partials.as_ref().is_none_or(|(cap, _)| *cap < words) {
                self.partials = None;
                let cap = u64::from(grown_wide(ctx, num_isect.max(1), 4 * u64::from(kf))) * u64::from(kf);
                check_wide_range(ctx, "feature isect_partials", 4 * cap)?;
                let b = Buffer::with_len::<f32>(ctx, "feature isect_partials", cap as usize)?;
                self.partials = Some((cap, b));
            }
        }
        Ok(())
    }

    /// Records every feature chunk's backward: records, (deterministic) the fixed-order reduce
    /// over `sorted` (Gaussian ids and intersection indices sorted by Gaussian, from the colour's
    /// reduce), then the fold into `grad2d` and `features.out`.
    #[allow(clippy::too_many_arguments)]
    pub(in crate::render) fn record_backward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        ctx: &Context,
        v: &FrameView<'a>,
        num_isect: u32,
        features: &FeatureGradients<'a>,
        mode: BackwardMode,
        chunk: u32,
        grad2d: &'a Buffer,
        sorted: Option<(&'a Buffer, &'a Buffer)>,
        dummy: &'a Buffer,
    ) -> Result<()> {
        let missing = || Error::InvalidArgument("feature backward not prepared".into());
        let frame = &v.frame;
        let c = self.last_channels.ok_or_else(missing)?;
        let chunk = chunk.min(c);
        let kind_spec = KindSpec::of(frame.kind);
        let kf = kind_spec.feature_screen_len + chunk;
        let n = frame.n;
        let bg = &self.background.as_ref().ok_or_else(missing)?.1;
        let records = &self.records_buf.as_ref().ok_or_else(missing)?.1;
        let passes = &self.backward.iter().find(|(k, ch, _)| *k == frame.kind && *ch == chunk).ok_or_else(missing)?.2;
        let reduce = &self.reduce.iter().find(|(k, _)| *k == kf).ok_or_else(missing)?.1;
        let fold = &self.records.iter().find(|(k, _)| *k == chunk).ok_or_else(missing)?.1;
        let deterministic = mode == BackwardMode::Deterministic;
        let partials = match (deterministic, &self.partials) {
            (true, Some((_, b))) => b,
            (true, None) => return Err(missing()),
            (false, _) => dummy,
        };
        let info = ctx.info();
        let wg = info.workgroup_size(128);
        let per_splat = groups_1d(info, n.div_ceil(wg).max(1) as u64)?;
        for c0 in (0..c).step_by(chunk as usize) {
            rec.fill(records, 0, Some(4 * u64::from(kf) * u64::from(n.max(1))))?;
            if deterministic && num_isect > 0 {
                rec.no_barrier_next();
                rec.fill(partials, 0, Some(4 * u64::from(kf) * u64::from(num_isect)))?;
            }
            let push = [c, c0];
            if num_isect > 0 {
                passes.record(rec, v, features, bg, records, partials, mode, bytemuck::cast_slice(&push))?;
                if deterministic {
                    let (sorted_gids, sorted_isect) = sorted.ok_or_else(missing)?;
                    let bindings =
                        BackwardReduceBindings { sorted_gids, sorted_isect, isect_partials: partials, grad2d: records };
                    let push = [num_isect, n];
                    rec.dispatch(reduce, &bindings, bytemuck::cast_slice(&push), per_splat)?;
                }
            }
            if n > 0 {
                let push = [n, kind_spec.feature_records_flag, c, c0];
                let bindings = FeatureRecordsBindings { feature_records: records, grad2d, grad_features: features.out };
                rec.dispatch(fold, &bindings, bytemuck::cast_slice(&push), per_splat)?;
            }
        }
        rec.timestamp("features_backward")?;
        Ok(())
    }
}
