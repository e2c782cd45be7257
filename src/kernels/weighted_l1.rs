//! `WeightedL1`: a per-pixel weighted L1 term on top of the photometric loss,
//! `L = mean over the 3P elements of w[pixel] · |rendered − target|` (times lambda), its
//! gradient added into the render's gradient: glsl/train/weighted_l1.comp (one invocation per
//! element, per-workgroup partials) and weighted_l1_reduce.comp (a fixed-order sum).
//! Deterministic. The avatar trainer weights a body part's box up with it
//! ([`crate::avatar::part`]); pixels of weight 0 cost a read.

use std::sync::Arc;

use super::{check_capacity, groups_1d};
use crate::error::{Error, Result};
use crate::shaders::{self, spec};
use crate::vk::{Buffer, Context, Pass, Recorder};

const WANTED_WG: u32 = 128;

crate::bindings! {
    /// glsl/train/weighted_l1.comp.
    struct WeightedBindings {
        rendered: "Rendered",
        target: "Target",
        weights: "Weights",
        grad_rendered: "GradRendered",
        partials: "Partials",
    }
}

crate::bindings! {
    /// glsl/train/weighted_l1_reduce.comp.
    struct ReduceBindings {
        partials: "Partials",
        loss_out: "LossOut",
    }
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Push {
    elements: u32,
    coef: f32,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct ReducePush {
    groups: u32,
    inv_elements: f32,
    lambda: f32,
}

pub struct WeightedL1 {
    weighted: Pass<WeightedBindings<'static>>,
    reduce: Pass<ReduceBindings<'static>>,
    wg: u32,
}

impl WeightedL1 {
    pub fn new(ctx: &Arc<Context>) -> Result<Self> {
        let wg = ctx.info().workgroup_size(WANTED_WG);
        Ok(Self {
            weighted: Pass::new(ctx, shaders::WEIGHTED_L1, &[(spec::WORKGROUP, wg)])?,
            reduce: Pass::new(ctx, shaders::WEIGHTED_L1_REDUCE, &[(spec::WORKGROUP, ctx.info().workgroup_size(1))])?,
            wg,
        })
    }

    /// The partial sums for images of up to `max_pixels` pixels.
    pub fn partials(&self, ctx: &Arc<Context>, max_pixels: u32) -> Result<Buffer> {
        let groups = (3 * u64::from(max_pixels.max(1))).div_ceil(u64::from(self.wg));
        Buffer::with_len::<f32>(ctx, "weighted L1 partials", groups as usize)
    }

    /// Records the term of `rendered` against `target` (interleaved RGB, `pixels` pixels) with
    /// per-pixel `weights`: `loss_out` = [lambda · L, L], and `grad_rendered` += lambda · dL/d
    /// rendered (added).
    #[allow(clippy::too_many_arguments)]
    pub fn record<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        rendered: &'a Buffer,
        target: &'a Buffer,
        weights: &'a Buffer,
        pixels: u32,
        lambda: f32,
        partials: &'a Buffer,
        grad_rendered: &'a Buffer,
        loss_out: &'a Buffer,
    ) -> Result<()> {
        if !(lambda.is_finite() && lambda >= 0.0) {
            return Err(Error::InvalidArgument(format!("weighted L1: weight {lambda} (finite, ≥ 0)")));
        }
        let elements = pixels
            .checked_mul(3)
            .filter(|&e| e > 0)
            .ok_or_else(|| Error::InvalidArgument(format!("weighted L1 of {pixels} pixels")))?;
        for (what, b) in [("rendered", rendered), ("target", target), ("grad_rendered", grad_rendered)] {
            check_capacity(&format!("weighted L1 {what}"), b, elements)?;
        }
        check_capacity("weighted L1 weights", weights, pixels)?;
        check_capacity("weighted L1 output", loss_out, 2)?;
        let groups = u64::from(elements).div_ceil(u64::from(self.wg));
        check_capacity("weighted L1 partials", partials, groups as u32)?;
        let inv = 1.0 / elements as f32;
        let push = Push { elements, coef: lambda * inv };
        let info = self.weighted.context().info();
        let bindings = WeightedBindings { rendered, target, weights, grad_rendered, partials };
        rec.dispatch(&self.weighted, &bindings, bytemuck::bytes_of(&push), groups_1d(info, groups)?)?;
        let push = ReducePush { groups: groups as u32, inv_elements: inv, lambda };
        rec.dispatch(&self.reduce, &ReduceBindings { partials, loss_out }, bytemuck::bytes_of(&push), [1, 1, 1])
    }
}
