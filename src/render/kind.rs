//! Splat kinds behind one interface. Every stage of a frame but four is shared (SH colour, the
//! depth sort, scan, binning, tile sort, tile ranges; forward and, in reverse, backward); the
//! kinds differ in
//!
//! - what they are as data ([`KindSpec`]): bytes staged per splat by each blend, the record
//!   lengths of the backward, their own per-splat buffer and per-pixel outputs, which pixel
//!   gradients they take, whether their blends take alpha boxes;
//! - their passes and bindings: project and blend ([`ForwardPasses`]), blend backward and project
//!   backward ([`BackwardPasses`]), and the feature blends ([`FeatureBlendPass`],
//!   [`FeatureBackwardPasses`]): one enum per set of pipelines, one match per operation, so the
//!   frame code runs the shared stages once and asks the kind for the rest;
//! - how their own outputs read back ([`read_pixel_extras`], [`split_projection`]).
//!
//! 3D Gaussians (3DGS: `glsl/render/project.comp`, `blend.comp`, `glsl/backward/blend_backward*`,
//! `project_backward.comp`) and 2D surfels (2DGS: the `_2dgs` twins, which keep the 3DGS
//! bindings where they share a buffer and add the ray-splat transforms and the surfel outputs).

use std::sync::Arc;

use super::backward::{blend_pipelines, BlendBackwardShape, BlendPipelines};
use super::bindings::*;
use super::buffers::FrameView;
use super::frame::{BATCH, CHANNELS};
use super::shapes::{blend_list_bytes, blend_specialisation, Shapes};
use super::{BackwardMode, FeatureGradients, GpuGradients, GpuScene, PixelGradients, RenderOutputs};
use crate::error::{Error, Result};
use crate::scene::SplatKind;
use crate::shaders::{self, records};
use crate::vk::{Buffer, Context, Pass, Recorder};

/// A kind's own per-pixel outputs (written by its blend, read back with the frame).
pub(super) struct PixelOutputs {
    /// `(name, words per pixel)` of each output buffer, in binding order.
    pub(super) buffers: &'static [(&'static str, u64)],
    /// Name of their readback buffer.
    pub(super) readback: &'static str,
}

/// What a splat kind is to the renderer, as data.
pub(super) struct KindSpec {
    /// Name in messages.
    pub(super) label: &'static str,
    /// Floats per splat the forward blend stages besides the colour (xy, conic or normal and
    /// opacity, then the depth (3DGS) or the three transform rows (2DGS)).
    pub(super) blend_staged_floats: u32,
    /// Bytes per splat the blend backward stages (xy, conic or normal and opacity, colour and
    /// depth or normal, the 2DGS transform rows counted at 16 bytes each, the 3DGS slot range).
    pub(super) backward_staged_bytes: u32,
    /// Bytes per splat a feature blend stages besides the chunk's channels (position, conic or
    /// normal and opacity, the 2DGS transform rows or the 3DGS slot range).
    pub(super) feature_staged_bytes: u32,
    /// Floats of the per-splat screen-space gradient record (`glsl/lib/records.glsl`).
    pub(super) record_len: u32,
    /// Floats of a feature record's screen part (`glsl/lib/records.glsl`).
    pub(super) feature_screen_len: u32,
    /// `glsl/backward/feature_records.comp`'s kind flag.
    pub(super) feature_records_flag: u32,
    /// Its blends take alpha boxes (slot walks) when the renderer's are on.
    pub(super) alpha_bounds: bool,
    /// Its own per-splat buffer: `(name, floats per splat)`.
    pub(super) splat_extra: Option<(&'static str, u64)>,
    /// Its own per-pixel outputs.
    pub(super) pixel_outputs: Option<PixelOutputs>,
    /// It takes pixel gradients of the normal, the distortion and the median depth.
    pub(super) surface_gradients: bool,
}

const GAUSSIAN: KindSpec = KindSpec {
    label: "3DGS",
    blend_staged_floats: 2 + 4 + 1,
    backward_staged_bytes: 8 + 16 + 16 + 4,
    feature_staged_bytes: 8 + 16 + 4,
    record_len: records::GAUSS_LEN,
    feature_screen_len: records::FGAUSS_FEATURES,
    feature_records_flag: 0,
    alpha_bounds: true,
    splat_extra: None,
    pixel_outputs: None,
    surface_gradients: false,
};

const SURFEL: KindSpec = KindSpec {
    label: "2DGS",
    blend_staged_floats: 2 + 4 + 9,
    backward_staged_bytes: 8 + 16 + 24 + 48,
    feature_staged_bytes: 8 + 16 + 48,
    record_len: records::SURFEL_LEN,
    feature_screen_len: records::FSURFEL_FEATURES,
    feature_records_flag: 1,
    alpha_bounds: false,
    splat_extra: Some(("transforms", 9)),
    pixel_outputs: Some(PixelOutputs {
        // normal Σwn (camera frame) + distortion; list position + 1 of the median
        // contributor; the final sums (Σw, Σw(m − m₀), Σw(m − m₀)², m₀).
        buffers: &[("out_normal_distortion", 4), ("out_median_contrib", 1), ("out_surfel_state", 4)],
        readback: "surfel readback",
    }),
    surface_gradients: true,
};

// sh_backward reads the colour gradient at one offset for both record kinds, and each record
// ends with its two absgrad floats.
const _: () = assert!(records::GAUSS_RGB == records::SURFEL_RGB);
const _: () = assert!(records::GAUSS_ABSGRAD + 2 == records::GAUSS_LEN);
const _: () = assert!(records::SURFEL_ABSGRAD + 2 == records::SURFEL_LEN);

impl KindSpec {
    pub(super) fn of(kind: SplatKind) -> &'static KindSpec {
        match kind {
            SplatKind::Gaussian3d => &GAUSSIAN,
            SplatKind::Surfel2d => &SURFEL,
        }
    }
}

/// Index of `kind` in per-kind arrays.
pub(super) fn index(kind: SplatKind) -> usize {
    match kind {
        SplatKind::Gaussian3d => 0,
        SplatKind::Surfel2d => 1,
    }
}

fn missing() -> Error {
    Error::InvalidArgument("frame buffers not prepared".into())
}

/// One kind's project and blend.
pub(super) enum ForwardPasses {
    Gaussian { project: Pass<ProjectBindings<'static>>, blend: Pass<BlendBindings<'static>> },
    Surfel { project: Pass<Project2dgsBindings<'static>>, blend: Pass<Blend2dgsBindings<'static>> },
}

impl ForwardPasses {
    /// The passes of `kind`: project with workgroup `wg`, the blend in `shapes`' shape (checked
    /// against the device's shared memory).
    pub(super) fn new(ctx: &Arc<Context>, kind: SplatKind, wg: u32, shapes: &Shapes) -> Result<Self> {
        let info = ctx.info();
        let spec = KindSpec::of(kind);
        let blend_wg = shapes.blend_workgroup(info);
        let constants = if spec.alpha_bounds {
            blend_specialisation(blend_wg, shapes.alpha_bounds)
        } else {
            blend_specialisation(blend_wg, false)
        };
        let shared = BATCH * (spec.blend_staged_floats + CHANNELS) * 4 + 8 + blend_list_bytes(&constants);
        if shared > info.max_shared_memory {
            return Err(Error::NoDevice(format!(
                "{}: the {} blend needs {shared} bytes of shared memory, the device has {}",
                info.name, spec.label, info.max_shared_memory
            )));
        }
        let per_item = [(shaders::spec::WORKGROUP, wg)];
        Ok(match kind {
            SplatKind::Gaussian3d => Self::Gaussian {
                project: Pass::new(ctx, shaders::PROJECT, &per_item)?,
                blend: Pass::new(ctx, shaders::BLEND, &constants)?,
            },
            SplatKind::Surfel2d => Self::Surfel {
                project: Pass::new(ctx, shaders::PROJECT_2DGS, &per_item)?,
                blend: Pass::new(ctx, shaders::BLEND_2DGS, &constants)?,
            },
        })
    }

    /// Records the projection: every kind writes the shared per-Gaussian buffers (the 2DGS
    /// `conic_opacity` holding normal + opacity), 2DGS also its transforms.
    pub(super) fn record_project<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        v: &FrameView<'a>,
        scene: &'a GpuScene,
        groups: [u32; 3],
    ) -> Result<()> {
        let g = v.gaussians;
        match self {
            Self::Gaussian { project, .. } => {
                let bindings = ProjectBindings {
                    params: v.params,
                    means: scene.means(),
                    log_scales: scene.log_scales(),
                    quats: scene.quats(),
                    opacity_logits: scene.opacity_logits(),
                    depths: &g.depths,
                    means2d: &g.means2d,
                    conic_opacity: &g.conic_opacity,
                    radii: &g.radii,
                    tile_rects: &g.tile_rects,
                    tiles_touched: &g.tiles_touched,
                    cull_reasons: &g.cull_reasons,
                    depth_keys_lo: &g.depth_keys_lo,
                    // Read only when the scene has one (FrameParams::modes.y).
                    filter_3d: scene.attribute(crate::attributes::FILTER_3D).unwrap_or(scene.opacity_logits()),
                };
                rec.dispatch(project, &bindings, &[], groups)
            }
            Self::Surfel { project, .. } => {
                let bindings = Project2dgsBindings {
                    params: v.params,
                    means: scene.means(),
                    log_scales: scene.log_scales(),
                    quats: scene.quats(),
                    opacity_logits: scene.opacity_logits(),
                    depths: &g.depths,
                    means2d: &g.means2d,
                    normal_opacity: &g.conic_opacity,
                    radii: &g.radii,
                    tile_rects: &g.tile_rects,
                    tiles_touched: &g.tiles_touched,
                    cull_reasons: &g.cull_reasons,
                    depth_keys_lo: &g.depth_keys_lo,
                    transforms: v.splat_extra()?,
                };
                rec.dispatch(project, &bindings, &[], groups)
            }
        }
    }

    /// Records the blend into `outputs` (colour, alpha, depth, median depth, n_contrib, final
    /// T) and the kind's own per-pixel outputs, one workgroup per tile.
    pub(super) fn record_blend<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        v: &FrameView<'a>,
        outputs: [&'a Buffer; 6],
    ) -> Result<()> {
        let (g, px, is) = (v.gaussians, v.pixels, v.isect()?);
        let [out_color, out_alpha, out_depth, out_median_depth, out_n_contrib, out_final_t] = outputs;
        let groups = v.frame.tile_groups();
        match self {
            Self::Gaussian { blend, .. } => {
                let bindings = BlendBindings {
                    params: v.params,
                    tile_ranges: &px.tile_ranges,
                    isect_gaussian_ids: &is.gaussian_ids,
                    means2d: &g.means2d,
                    conic_opacity: &g.conic_opacity,
                    depths: &g.depths,
                    features: &g.features,
                    out_color,
                    out_alpha,
                    out_depth,
                    out_median_depth,
                    out_n_contrib,
                    out_final_t,
                    out_depth_sums: &px.depth_sums,
                };
                rec.dispatch(blend, &bindings, &[], groups)
            }
            Self::Surfel { blend, .. } => {
                let bindings = Blend2dgsBindings {
                    params: v.params,
                    tile_ranges: &px.tile_ranges,
                    isect_gaussian_ids: &is.gaussian_ids,
                    means2d: &g.means2d,
                    normal_opacity: &g.conic_opacity,
                    transforms: v.splat_extra()?,
                    features: &g.features,
                    out_color,
                    out_alpha,
                    out_depth,
                    out_median_depth,
                    out_n_contrib,
                    out_final_t,
                    out_normal_distortion: v.pixel_extra(0)?,
                    out_median_contrib: v.pixel_extra(1)?,
                    out_state: v.pixel_extra(2)?,
                    out_depth_sums: &px.depth_sums,
                };
                rec.dispatch(blend, &bindings, &[], groups)
            }
        }
    }
}

/// One kind's blend backward (atomic, CAS and deterministic pipelines) and project backward.
pub(super) enum BackwardPasses {
    Gaussian {
        blend: BlendPipelines<BlendBackwardBindings<'static>>,
        project: Pass<ProjectBackwardBindings<'static>>,
    },
    Surfel {
        blend: BlendPipelines<Blend2dgsBackwardBindings<'static>>,
        project: Pass<Project2dgsBackwardBindings<'static>>,
    },
}

impl BackwardPasses {
    /// `blend_wg`: the blend backward's workgroup size as asked for; `bounds`: the renderer's
    /// alpha boxes (for the kinds that have them); `wg`: the project backward's workgroup.
    pub(super) fn new(ctx: &Arc<Context>, kind: SplatKind, blend_wg: u32, bounds: bool, wg: u32) -> Result<Self> {
        let spec = KindSpec::of(kind);
        let (staged, kg, bounds) = (spec.backward_staged_bytes, spec.record_len, bounds && spec.alpha_bounds);
        let per_item = [(shaders::spec::WORKGROUP, wg)];
        Ok(match kind {
            SplatKind::Gaussian3d => Self::Gaussian {
                blend: blend_pipelines(
                    ctx,
                    shaders::BLEND_BACKWARD,
                    shaders::BLEND_BACKWARD_CAS,
                    staged,
                    kg,
                    blend_wg,
                    bounds,
                    &[],
                )?,
                project: Pass::new(ctx, shaders::PROJECT_BACKWARD, &per_item)?,
            },
            SplatKind::Surfel2d => Self::Surfel {
                blend: blend_pipelines(
                    ctx,
                    shaders::BLEND_2DGS_BACKWARD,
                    shaders::BLEND_2DGS_BACKWARD_CAS,
                    staged,
                    kg,
                    blend_wg,
                    bounds,
                    &[],
                )?,
                project: Pass::new(ctx, shaders::PROJECT_2DGS_BACKWARD, &per_item)?,
            },
        })
    }

    /// The blend backward's launch shape.
    pub(super) fn shape(&self) -> BlendBackwardShape {
        match self {
            Self::Gaussian { blend, .. } => blend.shape,
            Self::Surfel { blend, .. } => blend.shape,
        }
    }

    /// Records the blend backward of `mode` into `grad2d` (records) or, deterministic,
    /// `partials` (per intersection). A pixel gradient that is not given is bound to the rgb
    /// one (`push`, the flags, says it is absent).
    #[allow(clippy::too_many_arguments)]
    pub(super) fn record_blend<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        v: &FrameView<'a>,
        pixel_grads: &PixelGradients<'a>,
        grad2d: &'a Buffer,
        partials: &'a Buffer,
        mode: BackwardMode,
        push: &[u8],
    ) -> Result<()> {
        let (g, px, is) = (v.gaussians, v.pixels, v.isect()?);
        let rgb = pixel_grads.rgb;
        let groups = v.frame.tile_groups();
        match self {
            Self::Gaussian { blend, .. } => {
                let bindings = BlendBackwardBindings {
                    params: v.params,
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
                    depth_sums: &px.depth_sums,
                };
                rec.dispatch(blend.pick(mode).ok_or_else(missing)?, &bindings, push, groups)
            }
            Self::Surfel { blend, .. } => {
                let bindings = Blend2dgsBackwardBindings {
                    params: v.params,
                    tile_ranges: &px.tile_ranges,
                    isect_gaussian_ids: &is.gaussian_ids,
                    means2d: &g.means2d,
                    normal_opacity: &g.conic_opacity,
                    transforms: v.splat_extra()?,
                    features: &g.features,
                    n_contrib: &px.n_contrib,
                    final_t: &px.final_t,
                    grad_rgb: rgb,
                    grad_depth: pixel_grads.depth.unwrap_or(rgb),
                    grad_alpha: pixel_grads.alpha.unwrap_or(rgb),
                    grad2d,
                    isect_partials: partials,
                    surfel_state: v.pixel_extra(2)?,
                    grad_normal: pixel_grads.normal.unwrap_or(rgb),
                    grad_distortion: pixel_grads.distortion.unwrap_or(rgb),
                    median_contrib: v.pixel_extra(1)?,
                    grad_median_depth: pixel_grads.median_depth.unwrap_or(rgb),
                    depth_sums: &px.depth_sums,
                };
                rec.dispatch(blend.pick(mode).ok_or_else(missing)?, &bindings, push, groups)
            }
        }
    }

    /// Records the project backward: the records in `grad2d` to the parameter gradients and
    /// the densification statistics of `grads`.
    pub(super) fn record_project<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        v: &FrameView<'a>,
        scene: &'a GpuScene,
        grads: &'a GpuGradients,
        grad2d: &'a Buffer,
        groups: [u32; 3],
    ) -> Result<()> {
        let g = v.gaussians;
        match self {
            Self::Gaussian { project, .. } => {
                let bindings = ProjectBackwardBindings {
                    params: v.params,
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
                    opacity_logits: scene.opacity_logits(),
                    filter_3d: scene.attribute(crate::attributes::FILTER_3D).unwrap_or(scene.opacity_logits()),
                    step_gate: &grads.step_gate,
                };
                rec.dispatch(project, &bindings, &[], groups)
            }
            Self::Surfel { project, .. } => {
                let bindings = Project2dgsBackwardBindings {
                    params: v.params,
                    means: scene.means(),
                    log_scales: scene.log_scales(),
                    quats: scene.quats(),
                    normal_opacity: &g.conic_opacity,
                    radii: &g.radii,
                    transforms: v.splat_extra()?,
                    grad2d,
                    grad_means: grads.means(),
                    grad_log_scales: grads.log_scales(),
                    grad_quats: grads.quats(),
                    grad_opacity_logits: grads.opacity_logits(),
                    grad2d_accum: &grads.grad2d_accum,
                    absgrad_accum: &grads.absgrad_accum,
                    visible_count: &grads.visible_count,
                    max_radii: &grads.max_radii,
                    step_gate: &grads.step_gate,
                };
                rec.dispatch(project, &bindings, &[], groups)
            }
        }
    }
}

/// One kind's forward feature blend (one chunk size).
pub(super) enum FeatureBlendPass {
    Gaussian(Pass<BlendFeaturesBindings<'static>>),
    Surfel(Pass<Blend2dgsFeaturesBindings<'static>>),
}

impl FeatureBlendPass {
    pub(super) fn new(ctx: &Arc<Context>, kind: SplatKind, constants: &[(u32, u32)]) -> Result<Self> {
        Ok(match kind {
            SplatKind::Gaussian3d => Self::Gaussian(Pass::new(ctx, shaders::BLEND_FEATURES, constants)?),
            SplatKind::Surfel2d => Self::Surfel(Pass::new(ctx, shaders::BLEND_2DGS_FEATURES, constants)?),
        })
    }

    /// Records one chunk (`push`: channels, first channel) of `features` into `out`.
    pub(super) fn record<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        v: &FrameView<'a>,
        features: &'a Buffer,
        feature_background: &'a Buffer,
        out_features: &'a Buffer,
        push: &[u8],
    ) -> Result<()> {
        let (g, px, is) = (v.gaussians, v.pixels, v.isect()?);
        let groups = v.frame.tile_groups();
        match self {
            Self::Gaussian(pass) => {
                let bindings = BlendFeaturesBindings {
                    params: v.params,
                    tile_ranges: &px.tile_ranges,
                    isect_gaussian_ids: &is.gaussian_ids,
                    means2d: &g.means2d,
                    conic_opacity: &g.conic_opacity,
                    features,
                    feature_background,
                    out_features,
                };
                rec.dispatch(pass, &bindings, push, groups)
            }
            Self::Surfel(pass) => {
                let bindings = Blend2dgsFeaturesBindings {
                    params: v.params,
                    tile_ranges: &px.tile_ranges,
                    isect_gaussian_ids: &is.gaussian_ids,
                    means2d: &g.means2d,
                    normal_opacity: &g.conic_opacity,
                    transforms: v.splat_extra()?,
                    features,
                    feature_background,
                    out_features,
                };
                rec.dispatch(pass, &bindings, push, groups)
            }
        }
    }
}

/// One kind's feature blend backward pipelines (one chunk size).
pub(super) enum FeatureBackwardPasses {
    Gaussian(BlendPipelines<BlendFeaturesBackwardBindings<'static>>),
    Surfel(BlendPipelines<Blend2dgsFeaturesBackwardBindings<'static>>),
}

impl FeatureBackwardPasses {
    /// The pipelines of `kind` for `kf`-float feature records (`extra`: the channels and record
    /// length constants).
    pub(super) fn new(
        ctx: &Arc<Context>,
        kind: SplatKind,
        staged: u32,
        kf: u32,
        blend_wg: u32,
        bounds: bool,
        extra: &[(u32, u32)],
    ) -> Result<Self> {
        let bounds = bounds && KindSpec::of(kind).alpha_bounds;
        Ok(match kind {
            SplatKind::Gaussian3d => Self::Gaussian(blend_pipelines(
                ctx,
                shaders::BLEND_FEATURES_BACKWARD,
                shaders::BLEND_FEATURES_BACKWARD_CAS,
                staged,
                kf,
                blend_wg,
                bounds,
                extra,
            )?),
            SplatKind::Surfel2d => Self::Surfel(blend_pipelines(
                ctx,
                shaders::BLEND_2DGS_FEATURES_BACKWARD,
                shaders::BLEND_2DGS_FEATURES_BACKWARD_CAS,
                staged,
                kf,
                blend_wg,
                bounds,
                extra,
            )?),
        })
    }

    /// Records one chunk's blend backward (`push`: channels, first channel) into
    /// `feature_records` or, deterministic, `isect_partials`.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn record<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        v: &FrameView<'a>,
        grads: &FeatureGradients<'a>,
        feature_background: &'a Buffer,
        feature_records: &'a Buffer,
        isect_partials: &'a Buffer,
        mode: BackwardMode,
        push: &[u8],
    ) -> Result<()> {
        let (g, px, is) = (v.gaussians, v.pixels, v.isect()?);
        let groups = v.frame.tile_groups();
        match self {
            Self::Gaussian(p) => {
                let bindings = BlendFeaturesBackwardBindings {
                    params: v.params,
                    tile_ranges: &px.tile_ranges,
                    isect_gaussian_ids: &is.gaussian_ids,
                    means2d: &g.means2d,
                    conic_opacity: &g.conic_opacity,
                    features: grads.features,
                    n_contrib: &px.n_contrib,
                    final_t: &px.final_t,
                    grad_features: grads.pixels,
                    feature_background,
                    feature_records,
                    isect_partials,
                };
                rec.dispatch(p.pick(mode).ok_or_else(missing)?, &bindings, push, groups)
            }
            Self::Surfel(p) => {
                let bindings = Blend2dgsFeaturesBackwardBindings {
                    params: v.params,
                    tile_ranges: &px.tile_ranges,
                    isect_gaussian_ids: &is.gaussian_ids,
                    means2d: &g.means2d,
                    normal_opacity: &g.conic_opacity,
                    transforms: v.splat_extra()?,
                    features: grads.features,
                    n_contrib: &px.n_contrib,
                    final_t: &px.final_t,
                    grad_features: grads.pixels,
                    feature_background,
                    feature_records,
                    isect_partials,
                };
                rec.dispatch(p.pick(mode).ok_or_else(missing)?, &bindings, push, groups)
            }
        }
    }
}

/// Decodes `kind`'s own per-pixel outputs from their readback (`bytes`: each output's
/// `p · words` bytes in turn, `p` = 4 · pixels) into `out`.
pub(super) fn read_pixel_extras(kind: SplatKind, bytes: &[u8], p: usize, out: &mut RenderOutputs) {
    match kind {
        SplatKind::Gaussian3d => {}
        SplatKind::Surfel2d => {
            let mut at = 0;
            let mut take = |words: u64| {
                let len = p * words as usize;
                let s = &bytes[at..at + len];
                at += len;
                s
            };
            let words = SURFEL.pixel_outputs.as_ref().map_or(&[][..], |o| o.buffers);
            let normal_distortion: Vec<f32> = bytemuck::pod_collect_to_vec(take(words[0].1));
            out.normal = normal_distortion.chunks_exact(4).flat_map(|c| [c[0], c[1], c[2]]).collect();
            out.distortion = normal_distortion.chunks_exact(4).map(|c| c[3]).collect();
            out.median_contrib = bytemuck::pod_collect_to_vec(take(words[1].1));
            out.surfel_state = bytemuck::pod_collect_to_vec(take(words[2].1));
        }
    }
}

/// Conics (3DGS) or normals and transforms (2DGS) of a downloaded projection: `xyz` is the
/// first three floats of each `conic_opacity` entry, `extra` the kind's own per-splat buffer
/// (its `n` records), if allocated.
#[allow(clippy::type_complexity)]
pub(super) fn split_projection(
    kind: SplatKind,
    xyz: Vec<[f32; 3]>,
    extra: Option<&Buffer>,
    n: usize,
) -> Result<(Vec<[f32; 3]>, Vec<[f32; 3]>, Vec<[f32; 9]>)> {
    match (kind, extra) {
        (SplatKind::Surfel2d, Some(t)) => {
            let t = t.download::<f32>(9 * n)?;
            Ok((Vec::new(), xyz, t.chunks_exact(9).map(|c| std::array::from_fn(|k| c[k])).collect()))
        }
        _ => Ok((xyz, Vec::new(), Vec::new())),
    }
}
