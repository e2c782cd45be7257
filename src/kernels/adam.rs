//! `Adam`: one optimizer step over a flat f32 parameter buffer (glsl/train/adam.comp), with
//! torch.optim.Adam's bias correction. The trainer calls it once per parameter group
//! (means, scales, quats, opacity, SH DC, SH rest) with that group's learning rate.

use std::sync::Arc;

use super::{check_capacity, groups_1d};
use crate::error::{Error, Result};
use crate::shaders::{self, spec};
use crate::vk::{Buffer, Context, Pass, Recorder};

const WANTED_WG: u32 = 256;

/// Hyper-parameters of one step. `step` counts from 1. With `head = Some((row_len, head_len,
/// lr_head))` the first `head_len` values of every row of `row_len` use `lr_head` instead.
#[derive(Clone, Copy, Debug)]
pub struct AdamStep {
    pub lr: f32,
    pub head: Option<(u32, u32, f32)>,
    pub beta1: f32,
    pub beta2: f32,
    pub eps: f32,
    pub step: u32,
}

impl AdamStep {
    /// 3DGS's settings: betas (0.9, 0.999), eps 1e-15.
    pub fn new(lr: f32, step: u32) -> Self {
        Self { lr, head: None, beta1: 0.9, beta2: 0.999, eps: 1e-15, step }
    }
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Push {
    n: u32,
    lr: f32,
    beta1: f32,
    beta2: f32,
    eps: f32,
    bias_correction1: f32,
    bias_correction2_sqrt: f32,
    row_len: u32,
    head_len: u32,
    lr_head: f32,
}

crate::bindings! {
    /// glsl/train/adam.comp.
    struct AdamBindings {
        params: "Params",
        grads: "Grads",
        exp_avg: "ExpAvg",
        exp_avg_sq: "ExpAvgSq",
        step_gate: "StepGate",
    }
}

pub struct Adam {
    pipeline: Pass<AdamBindings<'static>>,
    wg: u32,
    /// A gate that is always 0 ([`record`](Adam::record): never skip).
    open_gate: Buffer,
}

impl Adam {
    pub fn new(ctx: &Arc<Context>) -> Result<Self> {
        let wg = ctx.info().workgroup_size(WANTED_WG);
        let open_gate = Buffer::from_slice(ctx, "adam open gate", &[0u32])?;
        Ok(Self { pipeline: Pass::new(ctx, shaders::ADAM, &[(spec::WORKGROUP, wg)])?, wg, open_gate })
    }

    /// Records one step over `params[0..n)` with `grads`, updating the moments in place.
    #[allow(clippy::too_many_arguments)]
    pub fn record<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        params: &'a Buffer,
        grads: &'a Buffer,
        exp_avg: &'a Buffer,
        exp_avg_sq: &'a Buffer,
        n: u32,
        step: AdamStep,
    ) -> Result<()> {
        self.record_gated(rec, params, grads, exp_avg, exp_avg_sq, n, step, &self.open_gate)
    }

    /// [`record`](Self::record), skipped on the GPU when `gate` (one u32) is nonzero when the
    /// pass runs (the training step's gate, `GpuGradients::step_gate`).
    #[allow(clippy::too_many_arguments)]
    pub fn record_gated<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        params: &'a Buffer,
        grads: &'a Buffer,
        exp_avg: &'a Buffer,
        exp_avg_sq: &'a Buffer,
        n: u32,
        step: AdamStep,
        gate: &'a Buffer,
    ) -> Result<()> {
        if step.step == 0 {
            return Err(Error::InvalidArgument("Adam steps count from 1".into()));
        }
        if !(step.lr.is_finite() && step.lr >= 0.0) {
            return Err(Error::InvalidArgument(format!("Adam learning rate {}", step.lr)));
        }
        for (what, b) in [("params", params), ("grads", grads), ("exp_avg", exp_avg), ("exp_avg_sq", exp_avg_sq)] {
            check_capacity(&format!("adam {what}"), b, n)?;
        }
        if n == 0 {
            return Ok(());
        }
        let (row_len, head_len, lr_head) = step.head.unwrap_or((1, 0, step.lr));
        if row_len == 0 || head_len > row_len || !(lr_head.is_finite() && lr_head >= 0.0) {
            return Err(Error::InvalidArgument(format!("Adam head rate {:?}", step.head)));
        }
        let t = step.step as f64;
        let push = Push {
            n,
            lr: step.lr,
            beta1: step.beta1,
            beta2: step.beta2,
            eps: step.eps,
            bias_correction1: (1.0 - f64::from(step.beta1).powf(t)) as f32,
            bias_correction2_sqrt: (1.0 - f64::from(step.beta2).powf(t)).sqrt() as f32,
            row_len,
            head_len,
            lr_head,
        };
        let groups = groups_1d(self.pipeline.context().info(), n.div_ceil(self.wg) as u64)?;
        let bindings = AdamBindings { params, grads, exp_avg, exp_avg_sq, step_gate: gate };
        rec.dispatch(&self.pipeline, &bindings, bytemuck::bytes_of(&push), groups)
    }
}
