//! `StepGate`: the training step's gate (glsl/train/step_gate.comp), so loss, backward and
//! Adam can share one submission: recorded after the loss, it sets a word that the passes
//! changing persistent state (the project backward's densification statistics, Adam) read and
//! obey, when the frame overflowed its intersection capacity or a loss value is not finite.

use std::sync::Arc;

use crate::error::{Error, Result};
use crate::shaders::{self, spec};
use crate::vk::{Buffer, Context, Pass, Recorder};

/// Gate bit: the frame's intersections exceeded the capacity it was recorded with.
pub const GATE_OVERFLOW: u32 = 1;
/// Gate bit: a loss value was NaN or Inf.
pub const GATE_NOT_FINITE: u32 = 2;

crate::bindings! {
    /// glsl/train/step_gate.comp.
    struct StepGateBindings {
        count: "Count",
        values: "Values",
        step_gate: "StepGate",
    }
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Push {
    capacity: u32,
    check_count: u32,
    n_values: u32,
    first: u32,
}

pub struct StepGate {
    pass: Pass<StepGateBindings<'static>>,
}

impl StepGate {
    pub fn new(ctx: &Arc<Context>) -> Result<Self> {
        // One subgroup: a workgroup of full subgroups, of which one invocation works.
        let wg = ctx.info().subgroup_size.max(1);
        Ok(Self { pass: Pass::new(ctx, shaders::STEP_GATE, &[(spec::WORKGROUP, wg)])? })
    }

    /// Records `gate[0] = (count[0] > capacity ? GATE_OVERFLOW : 0) | (any of the first `n`
    /// floats of each `(buffer, n)` of `values` is NaN/Inf ? GATE_NOT_FINITE : 0)`: one
    /// one-invocation dispatch per values buffer (at least one, the count check with the first).
    pub fn record<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        count: &'a Buffer,
        capacity: u32,
        values: &[(&'a Buffer, u32)],
        gate: &'a Buffer,
    ) -> Result<()> {
        if values.is_empty() {
            return Err(Error::InvalidArgument("step gate: no loss values to check".into()));
        }
        for (b, n) in values {
            if b.size() < 4 * u64::from(*n) {
                return Err(Error::InvalidArgument(format!(
                    "step gate: buffer {:?} of {} bytes holds fewer than {n} floats",
                    b.name(),
                    b.size()
                )));
            }
        }
        for (i, (b, n)) in values.iter().enumerate() {
            let push = Push { capacity, check_count: u32::from(i == 0), n_values: *n, first: u32::from(i == 0) };
            let bindings = StepGateBindings { count, values: b, step_gate: gate };
            rec.dispatch(&self.pass, &bindings, bytemuck::bytes_of(&push), [1, 1, 1])?;
        }
        Ok(())
    }
}
