//! `DepthPriorLoss`: the depth-prior losses of `train --depth` (Pearson, patch Pearson,
//! aligned inverse depth) and their gradients with respect to the frame's expected depth and
//! alpha, on the GPU, so a step with depth priors reads nothing back but the loss value:
//! depth_loss_stats (per segment of pixels: count, means, centred sums, one workgroup each;
//! the segments are runs of the image for the global terms and the patch grid's patches),
//! depth_loss_reduce (the runs merged in a fixed order, the loss and the gradient's
//! coefficients), depth_loss_backward (one invocation per pixel). Deterministic (no atomics,
//! no subgroup operations). [`crate::reference::depth_loss`] defines the losses and is what it
//! is tested against (tests/depth_loss.rs).

use std::sync::Arc;

use super::{check_capacity, groups_1d};
use crate::error::{Error, Result};
use crate::reference::depth_loss::PATCH_SIDES;
use crate::shaders::{self, spec};
use crate::vk::{Buffer, Context, Pass, Recorder};

const WANTED_WG: u32 = 64;
/// Pixels per run of the global statistics, per invocation of the stats pass.
const PIXELS_PER_INVOCATION: u32 = 8;
/// glsl/train/depth_loss_common.glsl's SEGMENT_FLOATS and COEF_FLOATS.
const SEGMENT_FLOATS: u64 = 10;
const COEF_FLOATS: u64 = 8;

/// Which loss ([`crate::reference::depth_loss`]'s functions).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum DepthPriorLossKind {
    /// `1 − r` over the valid pixels.
    Pearson,
    /// `global · (1 − r) + local · mean over the patches of (1 − r_patch)` on the patch grid
    /// `layout` = (side, offset x, offset y) ([`crate::reference::depth_loss::patch_layout`]).
    PatchPearson { layout: (u32, u32, u32), global: f32, local: f32 },
    /// Mean over all pixels of `valid · |R − (scale · P + offset)|`, R the inverse depth.
    Aligned { scale: f32, offset: f32 },
}

/// One evaluation: the loss, what the prior holds and the weight of the term.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DepthPriorLossSettings {
    pub kind: DepthPriorLossKind,
    /// The prior is a disparity (compare `A / D`) rather than a depth (compare `D`); the
    /// aligned loss always compares inverse depth.
    pub disparity: bool,
    /// Multiplies the loss and the gradients.
    pub lambda: f32,
    /// The depth gradient is added to what `grad_depth` holds (another term's gradient with
    /// respect to the same depth: a 2DGS step's surface losses) instead of overwriting it;
    /// `grad_alpha` is always overwritten.
    pub accumulate_depth: bool,
}

crate::bindings! {
    /// glsl/train/depth_loss_stats.comp.
    struct StatsBindings {
        depth: "Depth",
        alpha: "Alpha",
        prior: "Prior",
        stats: "Stats",
    }
}

crate::bindings! {
    /// glsl/train/depth_loss_reduce.comp.
    struct ReduceBindings {
        stats: "Stats",
        loss_out: "LossOut",
        coef: "Coef",
    }
}

crate::bindings! {
    /// glsl/train/depth_loss_backward.comp.
    struct BackwardBindings {
        depth: "Depth",
        alpha: "Alpha",
        prior: "Prior",
        stats: "Stats",
        coef: "Coef",
        grad_depth: "GradDepth",
        grad_alpha: "GradAlpha",
    }
}

/// glsl/train/depth_loss_common.glsl's `DepthLossParams`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    width: u32,
    height: u32,
    disparity: u32,
    loss: u32,
    chunks: u32,
    chunk_pixels: u32,
    side: u32,
    ox: u32,
    oy: u32,
    nx: u32,
    ny: u32,
    global_weight: f32,
    local_weight: f32,
    lambda: f32,
    scale: f32,
    offset: f32,
    accumulate: u32,
}

/// The frame's buffers the loss reads: `[P]` f32 each, `P = width · height`; `prior` is 0 (or
/// below) where a pixel is not in the term (no prior there, or masked out).
#[derive(Clone, Copy)]
pub struct DepthPriorInput<'a> {
    pub depth: &'a Buffer,
    pub alpha: &'a Buffer,
    pub prior: &'a Buffer,
    pub width: u32,
    pub height: u32,
}

pub struct DepthPriorLoss {
    stats: Pass<StatsBindings<'static>>,
    reduce: Pass<ReduceBindings<'static>>,
    backward: Pass<BackwardBindings<'static>>,
    wg: u32,
}

/// The segment statistics and coefficients for images of up to `max_pixels` pixels.
pub struct DepthPriorScratch {
    max_pixels: u32,
    stats: Buffer,
    coef: Buffer,
}

impl DepthPriorScratch {
    pub fn max_pixels(&self) -> u32 {
        self.max_pixels
    }
}

impl DepthPriorLoss {
    pub fn new(ctx: &Arc<Context>) -> Result<Self> {
        let wg = ctx.info().workgroup_size(WANTED_WG);
        let per_item = [(spec::WORKGROUP, wg)];
        Ok(Self {
            stats: Pass::new(ctx, shaders::DEPTH_LOSS_STATS, &per_item)?,
            reduce: Pass::new(ctx, shaders::DEPTH_LOSS_REDUCE, &[(spec::WORKGROUP, ctx.info().workgroup_size(1))])?,
            backward: Pass::new(ctx, shaders::DEPTH_LOSS_BACKWARD, &per_item)?,
            wg,
        })
    }

    fn chunk_pixels(&self) -> u32 {
        self.wg * PIXELS_PER_INVOCATION
    }

    /// Scratch for images of up to `max_pixels` pixels (any patch grid).
    pub fn scratch(&self, ctx: &Arc<Context>, max_pixels: u32) -> Result<DepthPriorScratch> {
        if max_pixels == 0 {
            return Err(Error::InvalidArgument("depth prior loss of an empty image".into()));
        }
        let side = u64::from(*PATCH_SIDES.start());
        let segments = u64::from(max_pixels.div_ceil(self.chunk_pixels())) + u64::from(max_pixels) / (side * side);
        Ok(DepthPriorScratch {
            max_pixels,
            stats: Buffer::with_len::<f32>(ctx, "depth prior segment stats", (SEGMENT_FLOATS * segments) as usize)?,
            coef: Buffer::with_len::<f32>(ctx, "depth prior coefficients", COEF_FLOATS as usize)?,
        })
    }

    /// Records the loss of `input` with `settings`: `loss_out` = [lambda · L, L], and
    /// `grad_depth`, `grad_alpha` = lambda · dL/d(depth, alpha) at every pixel (overwritten;
    /// `grad_depth` added to with `settings.accumulate_depth`).
    #[allow(clippy::too_many_arguments)]
    pub fn record<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        input: DepthPriorInput<'a>,
        settings: &DepthPriorLossSettings,
        scratch: &'a DepthPriorScratch,
        grad_depth: &'a Buffer,
        grad_alpha: &'a Buffer,
        loss_out: &'a Buffer,
    ) -> Result<()> {
        let (width, height) = (input.width, input.height);
        let pixels = width.checked_mul(height).filter(|&p| p > 0 && p <= scratch.max_pixels).ok_or_else(|| {
            Error::InvalidArgument(format!(
                "depth prior loss: a {width}x{height} image, the scratch holds {} pixels",
                scratch.max_pixels
            ))
        })?;
        if !(settings.lambda.is_finite() && settings.lambda >= 0.0) {
            return Err(Error::InvalidArgument(format!("depth prior loss weight {}", settings.lambda)));
        }
        for (what, b) in [
            ("depth", input.depth),
            ("alpha", input.alpha),
            ("prior", input.prior),
            ("grad_depth", grad_depth),
            ("grad_alpha", grad_alpha),
        ] {
            check_capacity(&format!("depth prior loss {what}"), b, pixels)?;
        }
        check_capacity("depth prior loss output", loss_out, 2)?;
        let chunk_pixels = self.chunk_pixels();
        let mut p = Params {
            width,
            height,
            disparity: u32::from(settings.disparity),
            chunks: pixels.div_ceil(chunk_pixels),
            chunk_pixels,
            global_weight: 1.0,
            lambda: settings.lambda,
            accumulate: u32::from(settings.accumulate_depth),
            ..Params::default()
        };
        match settings.kind {
            DepthPriorLossKind::Pearson => p.loss = 0,
            DepthPriorLossKind::PatchPearson { layout: (side, ox, oy), global, local } => {
                if !PATCH_SIDES.contains(&side) || ox >= side || oy >= side {
                    return Err(Error::InvalidArgument(format!(
                        "depth prior loss: patch grid side {side} offsets ({ox}, {oy}) (side {PATCH_SIDES:?}, offsets below it)"
                    )));
                }
                if !(global.is_finite() && local.is_finite() && global >= 0.0 && local >= 0.0) {
                    return Err(Error::InvalidArgument(format!("depth prior loss: patch weights {global}, {local}")));
                }
                let fit = |size: u32, o: u32| if size >= o { (size - o) / side } else { 0 };
                p = Params {
                    loss: 1,
                    side,
                    ox,
                    oy,
                    nx: fit(width, ox),
                    ny: fit(height, oy),
                    global_weight: global,
                    local_weight: local,
                    ..p
                };
            }
            DepthPriorLossKind::Aligned { scale, offset } => {
                if !(scale.is_finite() && offset.is_finite()) {
                    return Err(Error::InvalidArgument(format!("depth prior loss: scale {scale}, offset {offset}")));
                }
                p = Params { loss: 2, disparity: 1, scale, offset, ..p };
            }
        }
        let segments = u64::from(p.chunks) + u64::from(p.nx) * u64::from(p.ny);
        check_capacity("depth prior segment stats", &scratch.stats, (SEGMENT_FLOATS * segments) as u32)?;
        let info = self.stats.context().info();
        let push = bytemuck::bytes_of(&p);
        let (stats, coef) = (&scratch.stats, &scratch.coef);
        let (depth, alpha, prior) = (input.depth, input.alpha, input.prior);
        rec.dispatch(&self.stats, &StatsBindings { depth, alpha, prior, stats }, push, groups_1d(info, segments)?)?;
        rec.dispatch(&self.reduce, &ReduceBindings { stats, loss_out, coef }, push, [1, 1, 1])?;
        let bindings = BackwardBindings { depth, alpha, prior, stats, coef, grad_depth, grad_alpha };
        let groups = groups_1d(info, u64::from(pixels).div_ceil(u64::from(self.wg)))?;
        rec.dispatch(&self.backward, &bindings, push, groups)
    }
}
