//! The blend backward's pipelines ([`BlendPipelines`]: float atomics, CAS loop, deterministic)
//! and the launch shape they are built in ([`BlendBackwardShape`]), for every kind's colour and
//! feature blend backward.

use std::sync::Arc;

use super::BackwardMode;
use crate::error::{Error, Result};
use crate::kernels::max_subgroups;
use crate::render::frame::{BATCH, TILE_SIZE};
use crate::render::shapes::slots_per_row;
use crate::shaders::{spec, Shader};
use crate::vk::{BindingLayout, Context, Pass};

/// The launch shape of a blend backward pipeline
/// ([`Renderer::blend_backward_shape`](crate::render::Renderer::blend_backward_shape)): one
/// workgroup per 16×16 tile.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BlendBackwardShape {
    /// Invocations per workgroup (whole subgroups).
    pub workgroup: u32,
    /// Pixels each invocation walks (`256 / workgroup`, rounded up).
    pub pixels_per_invocation: u32,
    /// Splats staged in shared memory per batch (atomic and CAS pipelines).
    pub batch: u32,
    /// Splats per batch of the deterministic pipeline (which also keeps per-subgroup partials
    /// in shared memory).
    pub det_batch: u32,
    /// Most subgroups per workgroup (the deterministic partials' rows).
    pub subgroups: u32,
}

/// The shape of a blend backward staging `staged` bytes per splat with `kg`-float records.
///
/// A GPU runs one pixel per invocation. A CPU device (lavapipe) runs a workgroup's subgroups one
/// after another on one thread, so the per-Gaussian cost of the pass (KG subgroup reductions and
/// the atomics, per subgroup) is paid once per subgroup: few invocations with many pixels each
/// pay it once or twice per tile instead of 256 / subgroup size times (5-7x faster there). The
/// default is the profile's `blend_backward_wg`; `blend_wg` is what the caller asked for.
fn blend_shape(ctx: &Arc<Context>, staged: u32, kg: u32, blend_wg: u32) -> Result<BlendBackwardShape> {
    let info = ctx.info();
    let workgroup = info.workgroup_size(blend_wg.clamp(crate::vk::MIN_BLEND_WORKGROUP, TILE_SIZE * TILE_SIZE));
    let pixels_per_invocation = (TILE_SIZE * TILE_SIZE).div_ceil(workgroup);
    let budget = info.max_shared_memory.saturating_sub(64);
    let batch = BATCH.min(budget / staged);
    let subgroups = max_subgroups(info, workgroup);
    let part_row = subgroups * kg * 4;
    let det_batch = BATCH.min(budget / (staged + part_row));
    if det_batch == 0 {
        return Err(Error::NoDevice(format!(
            "{}: {} bytes of shared memory are too few for the blend backward",
            info.name, info.max_shared_memory
        )));
    }
    Ok(BlendBackwardShape { workgroup, pixels_per_invocation, batch, det_batch, subgroups })
}

/// One splat kind's blend backward pipelines (colour or features): float atomics (when the
/// device has them), the CAS loop, and the deterministic variant (the CAS shader with
/// per-intersection partials), all in the shape [`blend_shape`] picks.
pub(in crate::render) struct BlendPipelines<L: BindingLayout> {
    atomic: Option<Pass<L>>,
    cas: Pass<L>,
    det: Pass<L>,
    pub(in crate::render) shape: BlendBackwardShape,
}

/// The pipelines of the `atomic` and `cas` shaders staging `staged` bytes per splat with
/// `kg`-float records, `extra`: more specialisation constants (the feature passes' channels
/// and record length).
#[allow(clippy::too_many_arguments)]
pub(in crate::render) fn blend_pipelines<L: BindingLayout>(
    ctx: &Arc<Context>,
    atomic: Shader,
    cas: Shader,
    staged: u32,
    kg: u32,
    blend_wg: u32,
    bounds: bool,
    extra: &[(u32, u32)],
) -> Result<BlendPipelines<L>> {
    let shape = blend_shape(ctx, staged, kg, blend_wg)?;
    let BlendBackwardShape { workgroup, pixels_per_invocation, batch, det_batch, subgroups } = shape;
    // Slot walks (`Renderer::set_alpha_bounds`) where an invocation has several pixels (the CPU
    // shape; the 2DGS passes ignore the constants), at any number of subgroups (see
    // render/shapes.rs `blend_specialisation`).
    let bounds = u32::from(bounds && pixels_per_invocation > 1);
    let spr = slots_per_row(workgroup, bounds == 1);
    let constants = |batch: u32, det: u32, part: u32| {
        let mut c = vec![
            (spec::WORKGROUP, workgroup),
            (spec::PIXELS, pixels_per_invocation),
            (spec::BATCH, batch),
            (spec::DETERMINISTIC, det),
            (spec::PART_SIZE, part),
            (spec::BOUNDS, bounds),
            (spec::SPR, spr),
        ];
        c.extend_from_slice(extra);
        c
    };
    let atomic =
        if ctx.info().float32_atomic_add { Some(Pass::new(ctx, atomic, &constants(batch, 0, 1))?) } else { None };
    let cas_pipeline = Pass::new(ctx, cas, &constants(batch, 0, 1))?;
    let det = Pass::new(ctx, cas, &constants(det_batch, 1, det_batch * subgroups * kg))?;
    Ok(BlendPipelines { atomic, cas: cas_pipeline, det, shape })
}

impl<L: BindingLayout> BlendPipelines<L> {
    /// The pipeline of `mode` (Auto already resolved; `None`: float atomics on a device
    /// without them).
    pub(in crate::render) fn pick(&self, mode: BackwardMode) -> Option<&Pass<L>> {
        match mode {
            BackwardMode::Deterministic => Some(&self.det),
            BackwardMode::FloatAtomic => self.atomic.as_ref(),
            _ => Some(&self.cas),
        }
    }
}
