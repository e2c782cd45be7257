//! `HighFrequencyLoss`: the L1 between the Haar wavelet detail bands of render and target
//! (`train --lambda-hf`), its gradient added into the render's gradient, on the GPU:
//! hf_analysis once per level (LL band, block validity, per-workgroup sums of |detail|),
//! hf_reduce (fixed-order sums, the loss and each level's gradient scale), hf_backward once per
//! level from the top (the adjoint Haar step). Deterministic (no atomics, no subgroup
//! operations). [`crate::reference::hf_loss`] defines it and is what it is tested against.

use std::sync::Arc;

use super::loss::LossMask;
use super::{check_capacity, groups_1d};
use crate::error::{Error, Result};
use crate::shaders::{self, spec};
use crate::vk::{Buffer, Context, Pass, Recorder};

/// Most pyramid levels.
pub const HF_MAX_LEVELS: u32 = 8;
const WANTED_WG: u32 = 64;

crate::bindings! {
    /// glsl/train/hf_analysis.comp.
    struct AnalysisBindings {
        rendered: "Rendered",
        target: "Target",
        mask: "Mask",
        pyramid: "Pyramid",
        validity: "Validity",
        partials: "Partials",
        partial_counts: "PartialCounts",
    }
}

crate::bindings! {
    /// glsl/train/hf_reduce.comp.
    struct ReduceBindings {
        partials: "Partials",
        partial_counts: "PartialCounts",
        loss_out: "LossOut",
        scales: "Scales",
    }
}

crate::bindings! {
    /// glsl/train/hf_backward.comp.
    struct BackwardBindings {
        rendered: "Rendered",
        target: "Target",
        pyramid: "Pyramid",
        validity: "Validity",
        scales: "Scales",
        grad_pyramid: "GradPyramid",
        grad_rendered: "GradRendered",
    }
}

/// glsl/train/hf_common.glsl's `HfLevel`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
struct LevelPush {
    in_width: u32,
    in_height: u32,
    out_width: u32,
    out_height: u32,
    first: u32,
    has_mask: u32,
    in_offset: u32,
    out_offset: u32,
    partial_offset: u32,
    has_upper: u32,
    level: u32,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct ReducePush {
    levels: u32,
    lambda: f32,
    groups: [u32; HF_MAX_LEVELS as usize],
}

pub struct HighFrequencyLoss {
    analysis: Pass<AnalysisBindings<'static>>,
    reduce: Pass<ReduceBindings<'static>>,
    backward: Pass<BackwardBindings<'static>>,
    wg: u32,
    /// Bound in place of the mask when there is none (never read).
    no_mask: Buffer,
}

/// The pyramid and partial sums for one image size and level count.
pub struct HfScratch {
    width: u32,
    height: u32,
    levels: Vec<LevelPush>,
    /// Analysis workgroups per level.
    groups: Vec<u32>,
    pyramid: Buffer,
    validity: Buffer,
    grad_pyramid: Buffer,
    partials: Buffer,
    partial_counts: Buffer,
    scales: Buffer,
}

impl HfScratch {
    pub fn shape(&self) -> (u32, u32, u32) {
        (self.width, self.height, self.levels.len() as u32)
    }
    pub fn bytes(&self) -> u64 {
        [&self.pyramid, &self.validity, &self.grad_pyramid, &self.partials, &self.partial_counts, &self.scales]
            .iter()
            .map(|b| b.size())
            .sum()
    }
}

impl HighFrequencyLoss {
    pub fn new(ctx: &Arc<Context>) -> Result<Self> {
        let wg = ctx.info().workgroup_size(WANTED_WG);
        let per_item = [(spec::WORKGROUP, wg)];
        Ok(Self {
            analysis: Pass::new(ctx, shaders::HF_ANALYSIS, &per_item)?,
            reduce: Pass::new(ctx, shaders::HF_REDUCE, &[(spec::WORKGROUP, ctx.info().workgroup_size(1))])?,
            backward: Pass::new(ctx, shaders::HF_BACKWARD, &per_item)?,
            wg,
            no_mask: Buffer::with_len::<f32>(ctx, "hf no mask", 1)?,
        })
    }

    /// Scratch for `width` x `height` images and `levels` (1 ..= [`HF_MAX_LEVELS`]) levels.
    pub fn scratch(&self, ctx: &Arc<Context>, width: u32, height: u32, levels: u32) -> Result<HfScratch> {
        if !(1..=HF_MAX_LEVELS).contains(&levels) {
            return Err(Error::InvalidArgument(format!(
                "high-frequency loss: {levels} levels, must be 1..={HF_MAX_LEVELS}"
            )));
        }
        if width == 0 || height == 0 {
            return Err(Error::InvalidArgument(format!("high-frequency loss of an empty {width}x{height} image")));
        }
        let mut pushes = Vec::new();
        let mut groups = Vec::new();
        let (mut w, mut h, mut offset, mut partial_offset) = (width, height, 0u64, 0u32);
        for l in 0..levels {
            let (bw, bh) = (w / 2, h / 2);
            let blocks = u64::from(bw) * u64::from(bh);
            let g = blocks.div_ceil(u64::from(self.wg)) as u32;
            pushes.push(LevelPush {
                in_width: w,
                in_height: h,
                out_width: bw,
                out_height: bh,
                first: u32::from(l == 0),
                has_mask: 0,
                in_offset: pushes.last().map_or(0, |p: &LevelPush| p.out_offset),
                out_offset: offset as u32,
                partial_offset,
                has_upper: u32::from(l + 1 < levels),
                level: l,
            });
            groups.push(g);
            offset += blocks;
            partial_offset += g;
            (w, h) = (bw, bh);
        }
        let texels = offset.max(1) as usize;
        let partials = (partial_offset as usize).max(1);
        Ok(HfScratch {
            width,
            height,
            levels: pushes,
            groups,
            pyramid: Buffer::with_len::<f32>(ctx, "hf pyramid", 3 * texels)?,
            validity: Buffer::with_len::<f32>(ctx, "hf validity", texels)?,
            grad_pyramid: Buffer::with_len::<f32>(ctx, "hf grad pyramid", 3 * texels)?,
            partials: Buffer::with_len::<f32>(ctx, "hf partials", partials)?,
            partial_counts: Buffer::with_len::<u32>(ctx, "hf partial counts", partials)?,
            scales: Buffer::with_len::<f32>(ctx, "hf scales", HF_MAX_LEVELS as usize)?,
        })
    }

    /// Records the loss of `rendered` against `target` (interleaved RGB, the scratch's size):
    /// `loss_out` = [lambda · L_hf, L_hf], and `grad_rendered` += lambda · dL_hf/d rendered
    /// (added: the photometric loss writes it first); with `mask`, blocks touching an excluded
    /// pixel are left out.
    #[allow(clippy::too_many_arguments)]
    pub fn record<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        rendered: &'a Buffer,
        target: &'a Buffer,
        mask: Option<LossMask<'a>>,
        lambda: f32,
        scratch: &'a HfScratch,
        grad_rendered: &'a Buffer,
        loss_out: &'a Buffer,
    ) -> Result<()> {
        if !(lambda.is_finite() && lambda >= 0.0) {
            return Err(Error::InvalidArgument(format!("high-frequency loss weight {lambda}: must be finite and ≥ 0")));
        }
        let (width, height) = (scratch.width, scratch.height);
        let count = width
            .checked_mul(height)
            .and_then(|p| p.checked_mul(3))
            .ok_or_else(|| Error::InvalidArgument(format!("high-frequency loss: {width}x{height} is too large")))?;
        for (what, b) in [("rendered", rendered), ("target", target), ("grad_rendered", grad_rendered)] {
            check_capacity(&format!("high-frequency loss {what}"), b, count)?;
        }
        check_capacity("high-frequency loss output", loss_out, 2)?;
        if let Some(m) = mask {
            check_capacity("high-frequency loss mask", m.buffer, width * height)?;
        }
        let mask_buffer = mask.map_or(&self.no_mask, |m| m.buffer);
        let info = self.analysis.context().info();
        let (pyramid, validity, partials, partial_counts) =
            (&scratch.pyramid, &scratch.validity, &scratch.partials, &scratch.partial_counts);
        for (level, &g) in scratch.levels.iter().zip(&scratch.groups) {
            if g == 0 {
                continue; // no block at this level (nor above)
            }
            let push = LevelPush { has_mask: u32::from(mask.is_some()), ..*level };
            let bindings =
                AnalysisBindings { rendered, target, mask: mask_buffer, pyramid, validity, partials, partial_counts };
            rec.dispatch(&self.analysis, &bindings, bytemuck::bytes_of(&push), groups_1d(info, u64::from(g))?)?;
        }
        let mut groups = [0u32; HF_MAX_LEVELS as usize];
        groups[..scratch.groups.len()].copy_from_slice(&scratch.groups);
        let push = ReducePush { levels: scratch.levels.len() as u32, lambda, groups };
        let scales = &scratch.scales;
        let bindings = ReduceBindings { partials, partial_counts, loss_out, scales };
        rec.dispatch(&self.reduce, &bindings, bytemuck::bytes_of(&push), [1, 1, 1])?;
        let grad_pyramid = &scratch.grad_pyramid;
        for level in scratch.levels.iter().rev() {
            let cells = u64::from(level.in_width.div_ceil(2)) * u64::from(level.in_height.div_ceil(2));
            let bindings =
                BackwardBindings { rendered, target, pyramid, validity, scales, grad_pyramid, grad_rendered };
            let groups = groups_1d(info, cells.div_ceil(u64::from(self.wg)))?;
            rec.dispatch(&self.backward, &bindings, bytemuck::bytes_of(level), groups)?;
        }
        Ok(())
    }
}
