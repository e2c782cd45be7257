//! N-channel feature splatting: any number of channels per splat (1 ..= [`MAX_FEATURE_CHANNELS`])
//! blended with the frame's own sorted intersections and weights, forward and backward, for
//! both splat kinds (gsplat's `rasterization` with arbitrary channels; Feature 3DGS).
//!
//! Forward ([`Renderer::render_features`]): after the colour blend, one pass per chunk of at
//! most [`Renderer::feature_chunk`] channels (glsl/render/blend_features.comp,
//! blend_2dgs_features.comp: the colour blend's code with the chunk in place of the colour),
//! all in the frame's raster submission and over the same sort. The chunk bounds what an
//! invocation keeps per pixel and what a batch stages in shared memory, so every device fits
//! (lavapipe's CPU shape blends 32 pixels per invocation: 8 channels there, 32 on a GPU).
//! Output: `[C × H × W]` f32, channel-major, `F_c = Σ f_c w + T_final · background_c`.
//!
//! Backward ([`Renderer::backward_with_features`]): per chunk the kind's blend backward with
//! the chunk in place of the colour (glsl/backward/blend_features_backward*.comp: the same T
//! recovery and evaluation) writes per-splat records (dL/d the screen-space parameters through
//! alpha and dL/d the chunk's features; float atomics, the CAS loop, or per-intersection partials
//! reduced in a fixed order), then glsl/backward/feature_records.comp adds their screen part to
//! the splat's own record, before sh_backward and project_backward map it to the parameters: the
//! features' loss moves opacity, means and covariance exactly as colour does, and the
//! densification statistics see it (absgrad does not: it stays the colour's). The deterministic
//! mode stays bit-identical.

use super::*;
use crate::shaders::records;
use crate::vk::MAX_FEATURE_CHUNK;

/// Most channels one frame may blend (the bound; chunks keep each pass small).
pub const MAX_FEATURE_CHANNELS: u32 = 512;
/// Most floats one invocation keeps per per-pixel array (pixels per invocation × chunk). The
/// driver unrolls the per-pixel and per-channel loops of the specialised pass, so the array lives
/// in registers: on lavapipe (Mesa 22.3, CPU shape of 32 pixels per invocation) a 32-channel
/// chunk (1024 floats) took minutes to compile at its first dispatch (past the 300 s fence
/// timeout on a loaded machine), 8 channels (256 floats) about 15 s; a 33-channel chunk (4224
/// bytes per array) also came out wrong in thousands of pixels. A GPU (one pixel per
/// invocation) still gets 32-channel chunks.
const MAX_PIXEL_ARRAY_FLOATS: u32 = 256;

/// Per-splat features to blend with a frame.
#[derive(Clone, Copy)]
pub struct FeatureInput<'a> {
    /// `[N × channels]` f32, row-major per splat (the layout of the `features` attribute,
    /// [`crate::attributes::AttributeSpec::features`]).
    pub features: &'a Buffer,
    pub channels: u32,
    /// Composited behind the splats, one value per channel; empty: 0 for every channel.
    pub background: &'a [f32],
}

impl<'a> FeatureInput<'a> {
    /// The scene's `features` attribute over a zero background.
    pub fn of_scene(scene: &'a GpuScene) -> Result<Self> {
        let (spec, buffer) = scene
            .attributes()
            .find(|(a, _)| a.name == crate::attributes::FEATURES)
            .ok_or_else(|| Error::InvalidArgument("the scene has no features attribute".into()))?;
        Ok(Self { features: buffer, channels: spec.width, background: &[] })
    }
}

/// The backward's feature inputs and output ([`Renderer::backward_with_features`]).
#[derive(Clone, Copy)]
pub struct FeatureGradients<'a> {
    /// The features the frame was rendered with (`[N × C]`, as [`FeatureInput::features`]).
    pub features: &'a Buffer,
    /// dL/d(rendered features), `[C × width × height]` channel-major (the forward's layout).
    pub pixels: &'a Buffer,
    /// Receives dL/d(features), `[N × C]` (overwritten).
    pub out: &'a Buffer,
}

/// The forward feature blend of one kind and chunk size.
enum FeatureBlend {
    Gaussian(Pass<BlendFeaturesBindings<'static>>),
    Surfel(Pass<Blend2dgsFeaturesBindings<'static>>),
}

/// The backward feature passes of one kind and chunk size.
enum FeatureBlendBackward {
    Gaussian(backward::BlendPipelines<BlendFeaturesBackwardBindings<'static>>),
    Surfel(backward::BlendPipelines<Blend2dgsFeaturesBackwardBindings<'static>>),
}

/// Pipelines (by kind and chunk) and buffers of the feature passes, built on first use.
#[derive(Default)]
pub(super) struct FeatureState {
    /// Chunk asked for by [`Renderer::set_feature_chunk`] (`None`: the device's default).
    pub(super) chunk_override: Option<u32>,
    forward: Vec<(SplatKind, u32, FeatureBlend)>,
    backward: Vec<(SplatKind, u32, FeatureBlendBackward)>,
    reduce: Vec<(u32, Pass<BackwardReduceBindings<'static>>)>,
    records: Vec<(u32, Pass<FeatureRecordsBindings<'static>>)>,
    /// `[C × P]` output, its capacity in floats.
    out: Option<(u64, Buffer)>,
    readback: Option<(u64, Buffer)>,
    /// The last frame's per-channel background (`[C]`).
    background: Option<(u32, Buffer)>,
    /// The backward's per-splat records `[N × KF]` and deterministic partials `[M × KF]`.
    records_buf: Option<(u64, Buffer)>,
    partials: Option<(u64, Buffer)>,
    /// Channels of the last frame rendered with features (what the backward checks).
    pub(super) last_channels: Option<u32>,
}

/// Floats of a feature record's screen part for `kind` (lib/records.glsl).
fn screen_len(kind: SplatKind) -> u32 {
    match kind {
        SplatKind::Gaussian3d => records::FGAUSS_FEATURES,
        SplatKind::Surfel2d => records::FSURFEL_FEATURES,
    }
}

/// Bytes a feature blend (forward or backward) stages per splat: position, conic or normal and
/// opacity, the surfel's transform rows, the chunk's channels, the slot range.
fn staged_bytes(kind: SplatKind, chunk: u32) -> u32 {
    let splat = match kind {
        SplatKind::Gaussian3d => 8 + 16 + 4,
        SplatKind::Surfel2d => 8 + 16 + 48,
    };
    splat + 4 * chunk
}

/// Splats per batch of a forward feature pass staging `staged` bytes each.
fn forward_batch(info: &crate::vk::DeviceInfo, staged: u32) -> Result<u32> {
    let batch = BATCH.min(info.max_shared_memory.saturating_sub(64) / staged);
    if batch == 0 {
        return Err(Error::NoDevice(format!(
            "{}: {} bytes of shared memory are too few for a feature pass",
            info.name, info.max_shared_memory
        )));
    }
    Ok(batch)
}

impl Renderer {
    /// Channels per feature pass: [`set_feature_chunk`](Self::set_feature_chunk)'s, else the
    /// device profile's `feature_chunk` (32 on a GPU shape, 8 on lavapipe's CPU shape); never more than
    /// [`MAX_FEATURE_CHUNK`], nor than keeps an invocation's per-pixel arrays within 256 floats
    /// (forward and backward blends: pixels per invocation × chunk).
    pub fn feature_chunk(&self) -> u32 {
        let info = self.ctx.info();
        let pixels = |wg: u32| (TILE_SIZE * TILE_SIZE).div_ceil(wg.max(1));
        let forward = pixels(blend_workgroup(info, &self.device_profile, self.blend_wg_override));
        let backward = self.backward.as_ref().map_or(1, |b| pixels(b.blend_workgroup()));
        let most = (MAX_PIXEL_ARRAY_FLOATS / forward.max(backward)).clamp(1, MAX_FEATURE_CHUNK);
        self.features.chunk_override.unwrap_or(self.device_profile.feature_chunk).clamp(1, most)
    }

    /// Sets the channels per feature pass (`None`: the device's default; at most
    /// [`MAX_FEATURE_CHUNK`]). The results do not depend on it (each channel is blended the same
    /// way in any chunk): tests compare chunked and unchunked frames.
    pub fn set_feature_chunk(&mut self, chunk: Option<u32>) {
        self.features.chunk_override = chunk.map(|c| c.clamp(1, MAX_FEATURE_CHUNK));
    }

    /// Renders `scene` as [`render`](Self::render) does, plus `features` (`C` channels per
    /// splat) blended with the same intersections and weights: [`RenderOutputs::features`]
    /// holds them, `[C × H × W]` channel-major.
    pub fn render_features(
        &mut self,
        scene: &GpuScene,
        camera: &Camera,
        options: &RenderOptions,
        features: &FeatureInput,
    ) -> Result<RenderOutputs> {
        self.render_frame(scene, camera, options, true, Some(features))
    }

    /// [`render_features`](Self::render_features) leaving every image on the GPU
    /// ([`color_buffer`](Self::color_buffer), [`feature_buffer`](Self::feature_buffer)).
    pub fn render_features_on_gpu(
        &mut self,
        scene: &GpuScene,
        camera: &Camera,
        options: &RenderOptions,
        features: &FeatureInput,
    ) -> Result<RenderOutputs> {
        self.render_frame(scene, camera, options, false, Some(features))
    }

    /// The `[C × width × height]` features of the last frame rendered with features.
    pub fn feature_buffer(&self) -> Result<&Buffer> {
        match (&self.last_raster, self.features.last_channels, &self.features.out) {
            (Some(_), Some(_), Some((_, b))) => Ok(b),
            _ => Err(Error::InvalidArgument("feature_buffer: no frame was rendered with features".into())),
        }
    }

    /// Checks `input` against the frame and makes the feature passes and buffers exist.
    pub(super) fn prepare_features(&mut self, frame: &Frame, input: &FeatureInput) -> Result<()> {
        let c = input.channels;
        if c == 0 || c > MAX_FEATURE_CHANNELS {
            return Err(Error::InvalidArgument(format!(
                "features: {c} channels (1 ..= {MAX_FEATURE_CHANNELS} supported)"
            )));
        }
        if !Arc::ptr_eq(input.features.context(), &self.ctx) {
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
        let chunk = self.feature_chunk().min(c);
        self.feature_forward_pass(frame.kind, chunk)?;
        let out_words = u64::from(c) * u64::from(frame.pixels());
        check_storage_range(&self.ctx, "out_features", 4 * out_words)?;
        let fs = &mut self.features;
        if fs.out.as_ref().is_none_or(|(cap, _)| *cap < out_words) {
            fs.out = None;
            fs.out = Some((out_words, Buffer::with_len::<f32>(&self.ctx, "out_features", out_words as usize)?));
        }
        if fs.readback.as_ref().is_none_or(|(cap, _)| *cap < out_words) {
            fs.readback = None;
            let b = Buffer::new(&self.ctx, "feature readback", 4 * out_words, Memory::Download)?;
            fs.readback = Some((out_words, b));
        }
        let background: Vec<f32> =
            if input.background.is_empty() { vec![0.0; c as usize] } else { input.background.to_vec() };
        if fs.background.as_ref().is_none_or(|(cap, _)| *cap < c) {
            fs.background = None;
            fs.background = Some((c, Buffer::new(&self.ctx, "feature background", 4 * u64::from(c), Memory::Upload)?));
        }
        let (_, bg) = fs.background.as_mut().ok_or_else(|| Error::InvalidArgument("feature background".into()))?;
        bg.mapped_mut()?[..4 * c as usize].copy_from_slice(bytemuck::cast_slice(&background));
        Ok(())
    }

    /// Builds (once per kind and chunk) the forward feature blend.
    fn feature_forward_pass(&mut self, kind: SplatKind, chunk: u32) -> Result<()> {
        if self.features.forward.iter().any(|(k, c, _)| *k == kind && *c == chunk) {
            return Ok(());
        }
        let info = self.ctx.info();
        let wg = blend_workgroup(info, &self.device_profile, self.blend_wg_override);
        let bounds = kind == SplatKind::Gaussian3d && self.alpha_bounds;
        let mut constants = blend_specialisation(wg, bounds, info.subgroup_size);
        let list = blend_list_bytes(&constants) / BATCH; // bytes per staged splat of the slot walks
        let batch = forward_batch(info, staged_bytes(kind, chunk) + list)?;
        for (id, value) in constants.iter_mut() {
            if *id == spec::CHANNELS {
                *value = chunk;
            } else if *id == spec::BATCH {
                *value = batch;
            }
        }
        let pass = match kind {
            SplatKind::Gaussian3d => FeatureBlend::Gaussian(Pass::new(&self.ctx, shaders::BLEND_FEATURES, &constants)?),
            SplatKind::Surfel2d => {
                FeatureBlend::Surfel(Pass::new(&self.ctx, shaders::BLEND_2DGS_FEATURES, &constants)?)
            }
        };
        self.features.forward.push((kind, chunk, pass));
        Ok(())
    }

    /// Records the feature chunks of the frame (after its blend) and, with `read_back`, the copy
    /// of their image to the readback buffer.
    pub(super) fn record_features<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        frame: &Frame,
        input: &FeatureInput<'a>,
        read_back: bool,
        poison: bool,
    ) -> Result<()> {
        let missing = || Error::InvalidArgument("feature buffers not prepared".into());
        let g = self.gaussians.as_ref().ok_or_else(missing)?;
        let px = self.pixels.as_ref().ok_or_else(missing)?;
        let is = self.isect.as_ref().ok_or_else(missing)?;
        let fs = &self.features;
        let out = &fs.out.as_ref().ok_or_else(missing)?.1;
        let bg = &fs.background.as_ref().ok_or_else(missing)?.1;
        let c = input.channels;
        let chunk = self.feature_chunk().min(c);
        let pass = fs.forward.iter().find(|(k, ch, _)| *k == frame.kind && *ch == chunk).ok_or_else(missing)?;
        let words = u64::from(c) * u64::from(frame.pixels());
        if poison {
            rec.fill(out, POISON, Some(4 * words))?;
        }
        let groups = [frame.tiles[0], frame.tiles[1], 1];
        for c0 in (0..c).step_by(chunk as usize) {
            let push = [c, c0];
            let push = bytemuck::cast_slice(&push);
            match &pass.2 {
                FeatureBlend::Gaussian(p) => {
                    let bindings = BlendFeaturesBindings {
                        params: &self.params,
                        tile_ranges: &px.tile_ranges,
                        isect_gaussian_ids: &is.gaussian_ids,
                        means2d: &g.means2d,
                        conic_opacity: &g.conic_opacity,
                        features: input.features,
                        feature_background: bg,
                        out_features: out,
                    };
                    rec.dispatch(p, &bindings, push, groups)?;
                }
                FeatureBlend::Surfel(p) => {
                    let bindings = Blend2dgsFeaturesBindings {
                        params: &self.params,
                        tile_ranges: &px.tile_ranges,
                        isect_gaussian_ids: &is.gaussian_ids,
                        means2d: &g.means2d,
                        normal_opacity: &g.conic_opacity,
                        transforms: g.transforms.as_ref().ok_or_else(missing)?,
                        features: input.features,
                        feature_background: bg,
                        out_features: out,
                    };
                    rec.dispatch(p, &bindings, push, groups)?;
                }
            }
            // Chunks write disjoint channels of one image.
            rec.no_barrier_next();
        }
        rec.timestamp("features")?;
        if read_back {
            let rb = &fs.readback.as_ref().ok_or_else(missing)?.1;
            if poison {
                rec.fill(rb, POISON, Some(4 * words))?;
            }
            rec.copy_region(out, 0, rb, 0, 4 * words)?;
        }
        Ok(())
    }

    /// The last feature frame's image from the readback buffer.
    pub(super) fn read_features(&self, frame: &Frame, channels: u32) -> Result<Vec<f32>> {
        let rb = &self.features.readback.as_ref().ok_or_else(|| Error::InvalidArgument("feature readback".into()))?.1;
        let bytes = rb.mapped()?;
        let n = 4 * channels as usize * frame.pixels() as usize;
        Ok(bytemuck::pod_collect_to_vec(&bytes[..n]))
    }

    /// [`backward`](Self::backward) of a frame rendered with features
    /// ([`render_features`](Self::render_features)), adding `features.pixels` (dL/d the rendered
    /// features) to the loss: the feature gradients go to `features.out`, and what they send
    /// through alpha to the same parameter gradients as the colour's.
    pub fn backward_with_features(
        &mut self,
        scene: &GpuScene,
        pixel_grads: &PixelGradients,
        features: &FeatureGradients,
        grads: &GpuGradients,
        options: &BackwardOptions,
    ) -> Result<f64> {
        self.backward_inner(scene, pixel_grads, Some(features), grads, options)
    }

    /// Checks the backward's feature inputs against the last frame and builds the passes and
    /// scratch for `num_isect` intersections.
    pub(super) fn prepare_feature_backward(
        &mut self,
        frame: &Frame,
        num_isect: u32,
        features: &FeatureGradients,
        deterministic: bool,
    ) -> Result<()> {
        let Some(c) = self.features.last_channels else {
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
        let chunk = self.feature_chunk().min(c);
        let kf = screen_len(frame.kind) + chunk;
        let info = self.ctx.info();
        let wg = info.workgroup_size(128);
        if !self.features.backward.iter().any(|(k, ch, _)| *k == frame.kind && *ch == chunk) {
            let staged = staged_bytes(frame.kind, chunk);
            let blend_wg =
                self.backward.as_ref().map_or(self.device_profile.blend_backward_wg, |b| b.blend_workgroup());
            let extra = [(spec::CHANNELS, chunk), (spec::RECORD_LEN, kf)];
            let pipelines = match frame.kind {
                SplatKind::Gaussian3d => FeatureBlendBackward::Gaussian(backward::blend_pipelines_with(
                    &self.ctx,
                    shaders::BLEND_FEATURES_BACKWARD,
                    shaders::BLEND_FEATURES_BACKWARD_CAS,
                    staged,
                    kf,
                    blend_wg,
                    self.alpha_bounds,
                    &extra,
                )?),
                SplatKind::Surfel2d => FeatureBlendBackward::Surfel(backward::blend_pipelines_with(
                    &self.ctx,
                    shaders::BLEND_2DGS_FEATURES_BACKWARD,
                    shaders::BLEND_2DGS_FEATURES_BACKWARD_CAS,
                    staged,
                    kf,
                    blend_wg,
                    false,
                    &extra,
                )?),
            };
            self.features.backward.push((frame.kind, chunk, pipelines));
        }
        if !self.features.reduce.iter().any(|(k, _)| *k == kf) {
            let constants = [(spec::WORKGROUP, wg), (spec::RECORD_LEN, kf)];
            self.features.reduce.push((kf, Pass::new(&self.ctx, shaders::BACKWARD_REDUCE, &constants)?));
        }
        if !self.features.records.iter().any(|(k, _)| *k == chunk) {
            let constants = [(spec::WORKGROUP, wg), (spec::CHANNELS, chunk)];
            self.features.records.push((chunk, Pass::new(&self.ctx, shaders::FEATURE_RECORDS, &constants)?));
        }
        let max_range = u64::from(info.max_storage_buffer_range);
        let rec_words = u64::from(kf) * u64::from(frame.n.max(1));
        if self.features.records_buf.as_ref().is_none_or(|(cap, _)| *cap < rec_words) {
            self.features.records_buf = None;
            let cap = u64::from(grown(frame.n.max(1), 4 * u64::from(kf), max_range)) * u64::from(kf);
            check_storage_range(&self.ctx, "feature records", 4 * cap)?;
            self.features.records_buf =
                Some((cap, Buffer::with_len::<f32>(&self.ctx, "feature records", cap as usize)?));
        }
        if deterministic {
            let words = u64::from(kf) * u64::from(num_isect.max(1));
            if self.features.partials.as_ref().is_none_or(|(cap, _)| *cap < words) {
                self.features.partials = None;
                let cap = u64::from(grown(num_isect.max(1), 4 * u64::from(kf), max_range)) * u64::from(kf);
                check_storage_range(&self.ctx, "feature isect_partials", 4 * cap)?;
                let b = Buffer::with_len::<f32>(&self.ctx, "feature isect_partials", cap as usize)?;
                self.features.partials = Some((cap, b));
            }
        }
        Ok(())
    }

    /// Records every feature chunk's backward: records, (deterministic) the fixed-order reduce
    /// over `sorted` (Gaussian ids and intersection indices sorted by Gaussian, from the colour's
    /// reduce), then the fold into `grad2d` and `features.out`.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn record_feature_backward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        frame: &Frame,
        num_isect: u32,
        features: &FeatureGradients<'a>,
        mode: BackwardMode,
        grad2d: &'a Buffer,
        sorted: Option<(&'a Buffer, &'a Buffer)>,
        dummy: &'a Buffer,
    ) -> Result<()> {
        let missing = || Error::InvalidArgument("feature backward not prepared".into());
        let g = self.gaussians.as_ref().ok_or_else(missing)?;
        let px = self.pixels.as_ref().ok_or_else(missing)?;
        let is = self.isect.as_ref().ok_or_else(missing)?;
        let fs = &self.features;
        let c = fs.last_channels.ok_or_else(missing)?;
        let chunk = self.feature_chunk().min(c);
        let kf = screen_len(frame.kind) + chunk;
        let n = frame.n;
        let bg = &fs.background.as_ref().ok_or_else(missing)?.1;
        let records = &fs.records_buf.as_ref().ok_or_else(missing)?.1;
        let pipelines = &fs.backward.iter().find(|(k, ch, _)| *k == frame.kind && *ch == chunk).ok_or_else(missing)?.2;
        let reduce = &fs.reduce.iter().find(|(k, _)| *k == kf).ok_or_else(missing)?.1;
        let fold = &fs.records.iter().find(|(k, _)| *k == chunk).ok_or_else(missing)?.1;
        let deterministic = mode == BackwardMode::Deterministic;
        let partials = match (deterministic, &fs.partials) {
            (true, Some((_, b))) => b,
            (true, None) => return Err(missing()),
            (false, _) => dummy,
        };
        let info = self.ctx.info();
        let wg = info.workgroup_size(128);
        let per_splat = groups_1d(info, n.div_ceil(wg).max(1) as u64)?;
        let tiles = [frame.tiles[0], frame.tiles[1], 1];
        for c0 in (0..c).step_by(chunk as usize) {
            rec.fill(records, 0, Some(4 * u64::from(kf) * u64::from(n.max(1))))?;
            if deterministic && num_isect > 0 {
                rec.no_barrier_next();
                rec.fill(partials, 0, Some(4 * u64::from(kf) * u64::from(num_isect)))?;
            }
            let push = [c, c0];
            let push = bytemuck::cast_slice(&push);
            if num_isect > 0 {
                match pipelines {
                    FeatureBlendBackward::Gaussian(p) => {
                        let bindings = BlendFeaturesBackwardBindings {
                            params: &self.params,
                            tile_ranges: &px.tile_ranges,
                            isect_gaussian_ids: &is.gaussian_ids,
                            means2d: &g.means2d,
                            conic_opacity: &g.conic_opacity,
                            features: features.features,
                            n_contrib: &px.n_contrib,
                            final_t: &px.final_t,
                            grad_features: features.pixels,
                            feature_background: bg,
                            feature_records: records,
                            isect_partials: partials,
                        };
                        rec.dispatch(p.pick(mode).ok_or_else(missing)?, &bindings, push, tiles)?;
                    }
                    FeatureBlendBackward::Surfel(p) => {
                        let bindings = Blend2dgsFeaturesBackwardBindings {
                            params: &self.params,
                            tile_ranges: &px.tile_ranges,
                            isect_gaussian_ids: &is.gaussian_ids,
                            means2d: &g.means2d,
                            normal_opacity: &g.conic_opacity,
                            transforms: g.transforms.as_ref().ok_or_else(missing)?,
                            features: features.features,
                            n_contrib: &px.n_contrib,
                            final_t: &px.final_t,
                            grad_features: features.pixels,
                            feature_background: bg,
                            feature_records: records,
                            isect_partials: partials,
                        };
                        rec.dispatch(p.pick(mode).ok_or_else(missing)?, &bindings, push, tiles)?;
                    }
                }
                if deterministic {
                    let (sorted_gids, sorted_isect) = sorted.ok_or_else(missing)?;
                    let bindings =
                        BackwardReduceBindings { sorted_gids, sorted_isect, isect_partials: partials, grad2d: records };
                    let push = [num_isect, n];
                    rec.dispatch(reduce, &bindings, bytemuck::cast_slice(&push), per_splat)?;
                }
            }
            if n > 0 {
                let push = [n, u32::from(frame.kind == SplatKind::Surfel2d), c, c0];
                let bindings = FeatureRecordsBindings { feature_records: records, grad2d, grad_features: features.out };
                rec.dispatch(fold, &bindings, bytemuck::cast_slice(&push), per_splat)?;
            }
        }
        rec.timestamp("features_backward")?;
        Ok(())
    }
}
