//! `LoopProbe`: measures whether the device bounds the loop iterations of one invocation
//! (glsl/probe/loop_count.comp). lavapipe (Mesa's gallivm) does: every pass through a loop's
//! back edge, the one that leaves included, spends one of 65,535 passes per shader invocation
//! (`LP_MAX_TGSI_LOOP_ITERATIONS`), shared by all its loops; once they are spent each loop is
//! left after its current pass, with no error. On such a device a blend invocation whose tile
//! list needs more passes stops blending part-way (docs/slot-walks.md); passes that scan long
//! ranges in one invocation split them into dispatches below the bound.

use std::sync::Arc;

use crate::error::Result;
use crate::shaders::{self, spec};
use crate::vk::{Buffer, Context, Pass, Recorder};

crate::bindings! {
    /// glsl/probe/loop_count.comp.
    struct LoopCountBindings {
        iterations: "Iterations",
        completed: "Completed",
    }
}

/// Iterations the probe asks for: well above lavapipe's 65,535, small enough to take
/// milliseconds on a CPU device.
pub const LOOP_PROBE_ITERATIONS: u32 = 200_000;

pub struct LoopProbe {
    pipeline: Pass<LoopCountBindings<'static>>,
}

impl LoopProbe {
    pub fn new(ctx: &Arc<Context>) -> Result<Self> {
        Ok(Self { pipeline: Pass::new(ctx, shaders::LOOP_COUNT, &[(spec::WORKGROUP, ctx.info().workgroup_size(1))])? })
    }

    /// Runs a loop of `first` iterations followed by one of `second` in a single invocation
    /// and returns how many iterations each completed.
    pub fn run(&self, first: u32, second: u32) -> Result<[u32; 2]> {
        let ctx = self.pipeline.context();
        let iterations = Buffer::from_slice(ctx, "loop probe iterations", &[first, second])?;
        let completed = Buffer::from_slice(ctx, "loop probe completed", &[u32::MAX; 2])?;
        let mut rec = Recorder::new(ctx)?;
        rec.dispatch(
            &self.pipeline,
            &LoopCountBindings { iterations: &iterations, completed: &completed },
            &[],
            [1, 1, 1],
        )?;
        rec.submit_and_wait()?;
        let got = completed.download::<u32>(2)?;
        Ok([got[0], got[1]])
    }

    /// The number of loop iterations after which the device ends an invocation's loops, if
    /// it does so below [`LOOP_PROBE_ITERATIONS`]; `None` when a loop of that many completes.
    pub fn iteration_limit(&self) -> Result<Option<u32>> {
        let [done, _] = self.run(LOOP_PROBE_ITERATIONS, 0)?;
        Ok((done < LOOP_PROBE_ITERATIONS).then_some(done))
    }
}
