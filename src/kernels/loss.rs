//! `PhotometricLoss`: the 3DGS training loss (1 − λ)·L1 + λ·(1 − SSIM) and its gradient with
//! respect to the rendered image, on the GPU (glsl/train/loss_*.comp): the 11×11 SSIM window
//! forward with the SSIM derivative maps, the adjoint window back, and a fixed-order reduction
//! of per-workgroup partial sums (deterministic: no float atomics). Two shapes, chosen by the
//! device profile's `ssim_fused`: fused (default; one pass each way, an invocation owns an
//! element column of a band of 8 rows, loss_ssim.comp / loss_ssim_back.comp) or separable
//! (`ssim_fused=off`; horizontal and vertical passes each way with intermediate maps). An
//! optional per-pixel mask excludes pixels: the loss is then that of the masked images with means over the kept
//! elements (exactly as [`crate::reference::loss`] defines it), the gradient 0 where excluded.

use std::sync::Arc;

use super::{check_capacity, groups_1d, max_subgroups};
use crate::error::{Error, Result};
use crate::shaders::{self, spec};
use crate::vk::{Buffer, Context, DeviceProfile, Pass, Recorder};

const WANTED_WG: u32 = 128;
/// Rows per invocation of the fused passes (SSIM_BAND_ROWS in glsl/train/loss_common.glsl).
const FUSED_BAND_ROWS: u32 = 8;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    width: u32,
    height: u32,
    lambda: f32,
    inv_count: f32,
    has_mask: u32,
}

/// A per-pixel mask for [`PhotometricLoss::record`]: `width × height` f32, 1.0 = keep, 0.0 =
/// exclude, and how many pixels it keeps (at least one; the means divide by it).
#[derive(Clone, Copy)]
pub struct LossMask<'a> {
    pub buffer: &'a Buffer,
    pub kept_pixels: u32,
}

/// A host mask (`true` = keep) as the f32 values [`LossMask`] holds, and its kept count.
pub fn mask_values(mask: &[bool]) -> (Vec<f32>, u32) {
    (mask.iter().map(|&k| if k { 1.0 } else { 0.0 }).collect(), mask.iter().filter(|&&k| k).count() as u32)
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct ReducePush {
    params: Params,
    num_partials: u32,
}

crate::bindings! {
    /// glsl/train/loss_ssim_h.comp.
    struct SsimHBindings {
        rendered: "Rendered",
        target: "Target",
        h_stats: "HStats",
        mask: "Mask",
    }
}

crate::bindings! {
    /// glsl/train/loss_ssim_v.comp.
    struct SsimVBindings {
        h_stats: "HStats",
        rendered: "Rendered",
        target: "Target",
        ssim_grads: "SsimGrads",
        partials: "Partials",
        mask: "Mask",
    }
}

crate::bindings! {
    /// glsl/train/loss_ssim_back_h.comp.
    struct BackHBindings {
        ssim_grads: "SsimGrads",
        h_grads: "HGrads",
    }
}

crate::bindings! {
    /// glsl/train/loss_ssim_back_v.comp.
    struct BackVBindings {
        h_grads: "HGrads",
        rendered: "Rendered",
        target: "Target",
        grad_rendered: "GradRendered",
        mask: "Mask",
    }
}

crate::bindings! {
    /// glsl/train/loss_ssim.comp.
    struct SsimBindings {
        rendered: "Rendered",
        target: "Target",
        ssim_grads: "SsimGrads",
        partials: "Partials",
        mask: "Mask",
    }
}

crate::bindings! {
    /// glsl/train/loss_ssim_back.comp.
    struct SsimBackBindings {
        ssim_grads: "SsimGrads",
        rendered: "Rendered",
        target: "Target",
        grad_rendered: "GradRendered",
        mask: "Mask",
    }
}

/// The passes of one shape.
enum Shape {
    /// One pass each way over bands of `rows` rows.
    Fused { forward: Pass<SsimBindings<'static>>, backward: Pass<SsimBackBindings<'static>>, rows: u32 },
    /// Horizontal and vertical passes each way.
    Separable {
        ssim_h: Pass<SsimHBindings<'static>>,
        ssim_v: Pass<SsimVBindings<'static>>,
        back_h: Pass<BackHBindings<'static>>,
        back_v: Pass<BackVBindings<'static>>,
    },
}

crate::bindings! {
    /// glsl/train/loss_reduce.comp.
    struct LossReduceBindings {
        partials: "Partials",
        loss_out: "LossOut",
    }
}

pub struct PhotometricLoss {
    shape: Shape,
    reduce: Pass<LossReduceBindings<'static>>,
    wg: u32,
    /// Bound in place of the mask when there is none (never read).
    no_mask: Buffer,
}

/// Intermediate maps for images of up to `capacity` elements (width × height × 3) and up to
/// `max_partials` workgroups.
pub struct LossScratch {
    capacity: usize,
    max_partials: usize,
    /// The separable shape's intermediates (None for the fused shape).
    h_stats: Option<Buffer>,
    h_grads: Option<Buffer>,
    ssim_grads: Buffer,
    partials: Buffer,
}

impl LossScratch {
    /// Bytes of device memory held.
    pub fn bytes(&self) -> u64 {
        let opt = |b: &Option<Buffer>| b.as_ref().map_or(0, Buffer::size);
        opt(&self.h_stats) + self.ssim_grads.size() + opt(&self.h_grads) + self.partials.size()
    }
}

impl PhotometricLoss {
    /// The loss in the shape of the context's profile.
    pub fn new(ctx: &Arc<Context>) -> Result<Self> {
        Self::with_profile(ctx, ctx.profile())
    }

    /// The loss in the shape `profile` names (`ssim_fused`).
    pub fn with_profile(ctx: &Arc<Context>, profile: &DeviceProfile) -> Result<Self> {
        let wg = ctx.info().workgroup_size(WANTED_WG);
        let per_item = [(spec::WORKGROUP, wg)];
        let subgroups = (spec::MAX_SUBGROUPS, max_subgroups(ctx.info(), wg));
        let shape = if !profile.ssim_fused {
            Shape::Separable {
                ssim_h: Pass::new(ctx, shaders::LOSS_SSIM_H, &per_item)?,
                ssim_v: Pass::new(ctx, shaders::LOSS_SSIM_V, &[(spec::WORKGROUP, wg), subgroups])?,
                back_h: Pass::new(ctx, shaders::LOSS_SSIM_BACK_H, &per_item)?,
                back_v: Pass::new(ctx, shaders::LOSS_SSIM_BACK_V, &per_item)?,
            }
        } else {
            Shape::Fused {
                forward: Pass::new(ctx, shaders::LOSS_SSIM, &[(spec::WORKGROUP, wg), subgroups])?,
                backward: Pass::new(ctx, shaders::LOSS_SSIM_BACK, &per_item)?,
                rows: FUSED_BAND_ROWS,
            }
        };
        Ok(Self {
            shape,
            reduce: Pass::new(ctx, shaders::LOSS_REDUCE, &[(spec::WORKGROUP, ctx.info().workgroup_size(1))])?,
            wg,
            no_mask: Buffer::with_len::<f32>(ctx, "loss no mask", 1)?,
        })
    }

    pub fn scratch(&self, ctx: &Arc<Context>, width: u32, height: u32) -> Result<LossScratch> {
        let count = width as usize * height as usize * 3;
        let separable = matches!(self.shape, Shape::Separable { .. });
        // Partials for any image of up to `count` elements, not only this shape of it: the
        // fused grid ceil(3w / wg) × ceil(h / 8) is at most (3w / wg + 1)(h / 8 + 1) ≤
        // 3P / (8 wg) + 3P / wg + P / 8 + 1 for P = w h pixels (the separable grid is smaller).
        let pixels = width as usize * height as usize;
        let wg = self.wg as usize;
        let groups = ((3 * pixels).div_ceil(8 * wg) + (3 * pixels).div_ceil(wg) + pixels.div_ceil(8) + 1)
            .max(self.partial_count(width, height) as usize);
        let map = |name: &str, planes: usize| -> Result<Option<Buffer>> {
            if separable {
                Ok(Some(Buffer::with_len::<f32>(ctx, name, planes * count)?))
            } else {
                Ok(None)
            }
        };
        Ok(LossScratch {
            capacity: count,
            max_partials: groups,
            h_stats: map("loss h_stats", 5)?,
            h_grads: map("loss h_grads", 3)?,
            ssim_grads: Buffer::with_len::<f32>(ctx, "loss ssim_grads", 3 * count)?,
            partials: Buffer::with_len::<f32>(ctx, "loss partials", 3 * groups)?,
        })
    }

    /// The forward's workgroup grid for a `width × height` image (x, y).
    fn grid(&self, width: u32, height: u32) -> (u64, u64) {
        let count = u64::from(width) * u64::from(height) * 3;
        match &self.shape {
            Shape::Fused { rows, .. } => {
                ((u64::from(width) * 3).div_ceil(u64::from(self.wg)), u64::from(height.div_ceil(*rows)))
            }
            Shape::Separable { .. } => (count.div_ceil(u64::from(self.wg)), 1),
        }
    }

    /// Workgroups (partial sums) of the forward for a `width × height` image.
    fn partial_count(&self, width: u32, height: u32) -> u64 {
        let (x, y) = self.grid(width, height);
        x * y
    }

    /// Records the loss of `rendered` against `target` (interleaved RGB f32, `width × height`):
    /// `loss_out` = [L1, SSIM, total, MSE of `rendered` clamped to [0, 1]] (4 floats),
    /// `grad_rendered` = d total / d rendered; with `mask`, over its kept pixels only.
    #[allow(clippy::too_many_arguments)]
    pub fn record<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        rendered: &'a Buffer,
        target: &'a Buffer,
        width: u32,
        height: u32,
        lambda: f32,
        grad_rendered: &'a Buffer,
        loss_out: &'a Buffer,
        scratch: &'a LossScratch,
        mask: Option<LossMask<'a>>,
    ) -> Result<()> {
        let count = width as u64 * height as u64 * 3;
        if count == 0 {
            return Err(Error::InvalidArgument(format!("loss of an empty {width}×{height} image")));
        }
        if count as usize > scratch.capacity {
            return Err(Error::InvalidArgument(format!(
                "loss of {width}×{height} with scratch for {} elements",
                scratch.capacity
            )));
        }
        if !(0.0..=1.0).contains(&lambda) {
            return Err(Error::InvalidArgument(format!("SSIM weight lambda {lambda} not in [0, 1]")));
        }
        let count = count as u32;
        for (what, b) in [("rendered", rendered), ("target", target), ("grad_rendered", grad_rendered)] {
            check_capacity(&format!("loss {what}"), b, count)?;
        }
        check_capacity("loss output", loss_out, 4)?;
        let kept_elements = match mask {
            Some(m) => {
                check_capacity("loss mask", m.buffer, width * height)?;
                if m.kept_pixels == 0 || m.kept_pixels > width * height {
                    return Err(Error::InvalidArgument(format!(
                        "loss mask keeps {} of {width}×{height} pixels (needs 1 to all)",
                        m.kept_pixels
                    )));
                }
                3 * m.kept_pixels
            }
            None => count,
        };
        let mask_buffer = mask.map_or(&self.no_mask, |m| m.buffer);
        let params = Params {
            width,
            height,
            lambda,
            inv_count: 1.0 / kept_elements as f32,
            has_mask: u32::from(mask.is_some()),
        };
        let info = self.reduce.context().info();
        let groups_n = self.partial_count(width, height);
        if groups_n as usize > scratch.max_partials {
            return Err(Error::InvalidArgument(format!(
                "loss of {width}×{height} with scratch for {} partial sums (made by another PhotometricLoss?)",
                scratch.max_partials
            )));
        }
        let push = bytemuck::bytes_of(&params);
        let (ssim_grads, partials) = (&scratch.ssim_grads, &scratch.partials);
        let mask = mask_buffer;
        match &self.shape {
            Shape::Fused { forward, backward, .. } => {
                let (gx, gy) = self.grid(width, height);
                let limit = |g: u64, axis: usize| {
                    u32::try_from(g).ok().filter(|&g| g <= info.max_workgroup_count[axis]).ok_or_else(|| {
                        Error::InvalidArgument(format!("loss of {width}×{height} exceeds the device's dispatch limits"))
                    })
                };
                let groups = [limit(gx, 0)?, limit(gy, 1)?, 1];
                let bindings = SsimBindings { rendered, target, ssim_grads, partials, mask };
                rec.dispatch(forward, &bindings, push, groups)?;
                let bindings = SsimBackBindings { ssim_grads, rendered, target, grad_rendered, mask };
                rec.dispatch(backward, &bindings, push, groups)?;
            }
            Shape::Separable { ssim_h, ssim_v, back_h, back_v } => {
                let missing = || Error::InvalidArgument("loss scratch made for the fused shape".into());
                let h_stats = scratch.h_stats.as_ref().ok_or_else(missing)?;
                let h_grads = scratch.h_grads.as_ref().ok_or_else(missing)?;
                let groups = groups_1d(info, groups_n)?;
                rec.dispatch(ssim_h, &SsimHBindings { rendered, target, h_stats, mask }, push, groups)?;
                let bindings = SsimVBindings { h_stats, rendered, target, ssim_grads, partials, mask };
                rec.dispatch(ssim_v, &bindings, push, groups)?;
                rec.dispatch(back_h, &BackHBindings { ssim_grads, h_grads }, push, groups)?;
                let bindings = BackVBindings { h_grads, rendered, target, grad_rendered, mask };
                rec.dispatch(back_v, &bindings, push, groups)?;
            }
        }
        // The separable grid may round up past groups_n; extra groups wrote nothing, so reduce
        // only groups_n.
        let reduce = ReducePush { params, num_partials: groups_n as u32 };
        rec.no_barrier_next(); // the reduction only reads partials, written passes ago
        rec.dispatch(&self.reduce, &LossReduceBindings { partials, loss_out }, bytemuck::bytes_of(&reduce), [1, 1, 1])
    }

    /// Uploads both images, computes on the GPU, returns ([L1, SSIM, total], gradient).
    pub fn run(
        &self,
        ctx: &Arc<Context>,
        rendered: &[f32],
        target: &[f32],
        width: u32,
        height: u32,
        lambda: f32,
    ) -> Result<([f32; 3], Vec<f32>)> {
        self.run_masked(ctx, rendered, target, None, width, height, lambda)
    }

    /// [`run`](Self::run) with an optional per-pixel mask (`true` = keep).
    #[allow(clippy::too_many_arguments)]
    pub fn run_masked(
        &self,
        ctx: &Arc<Context>,
        rendered: &[f32],
        target: &[f32],
        mask: Option<&[bool]>,
        width: u32,
        height: u32,
        lambda: f32,
    ) -> Result<([f32; 3], Vec<f32>)> {
        let (out, grad) = self.run_all(ctx, rendered, target, mask, width, height, lambda)?;
        Ok(([out[0], out[1], out[2]], grad))
    }

    /// [`run_masked`](Self::run_masked) returning all four outputs: [L1, SSIM, total, MSE of
    /// the clamped render].
    #[allow(clippy::too_many_arguments)]
    pub fn run_all(
        &self,
        ctx: &Arc<Context>,
        rendered: &[f32],
        target: &[f32],
        mask: Option<&[bool]>,
        width: u32,
        height: u32,
        lambda: f32,
    ) -> Result<([f32; 4], Vec<f32>)> {
        let count = width as usize * height as usize * 3;
        if rendered.len() != count || target.len() != count {
            return Err(Error::InvalidArgument(format!(
                "loss of {width}×{height} RGB needs {count} values each; got {} and {}",
                rendered.len(),
                target.len()
            )));
        }
        let r = Buffer::from_slice(ctx, "loss rendered", rendered)?;
        let t = Buffer::from_slice(ctx, "loss target", target)?;
        let grad = Buffer::with_len::<f32>(ctx, "loss grad", count)?;
        let out = Buffer::with_len::<f32>(ctx, "loss out", 4)?;
        let scratch = self.scratch(ctx, width, height)?;
        let mask = match mask {
            Some(m) if m.len() != count / 3 => {
                return Err(Error::InvalidArgument(format!(
                    "loss mask of {} values for a {width}×{height} image",
                    m.len()
                )))
            }
            Some(m) => {
                let (values, kept) = mask_values(m);
                Some((Buffer::from_slice(ctx, "loss mask", &values)?, kept))
            }
            None => None,
        };
        let mut rec = Recorder::new(ctx)?;
        rec.fill(&grad, 0x7FC0_0000, None)?; // NaN: an unwritten element shows
        rec.fill(&out, 0x7FC0_0000, None)?;
        let lm = mask.as_ref().map(|(b, kept)| LossMask { buffer: b, kept_pixels: *kept });
        self.record(&mut rec, &r, &t, width, height, lambda, &grad, &out, &scratch, lm)?;
        rec.submit_and_wait()?;
        let o = out.download::<f32>(4)?;
        Ok(([o[0], o[1], o[2], o[3]], grad.download(count)?))
    }
}
