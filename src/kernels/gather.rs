//! `Gather`: `out[i] = values[indices[i]]` (glsl/gather_u32.comp).

use std::sync::Arc;

use super::{check_capacity, groups_1d};
use crate::error::Result;
use crate::vk::{Buffer, ComputePipeline, Context, Recorder};

const WANTED_WG: u32 = 128;

pub struct Gather {
    pipeline: ComputePipeline,
    wg: u32,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Push {
    n: u32,
    values_len: u32,
}

impl Gather {
    pub fn new(ctx: &Arc<Context>) -> Result<Self> {
        let wg = ctx.info().workgroup_size(WANTED_WG);
        Ok(Self { pipeline: ComputePipeline::embedded(ctx, "gather_u32", &[(0, wg)])?, wg })
    }

    /// Records `out[0..n) = values[indices[0..n)]`; an index past `values` yields 0xFFFFFFFF.
    pub fn record<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        values: &'a Buffer,
        indices: &'a Buffer,
        out: &'a Buffer,
        n: u32,
    ) -> Result<()> {
        check_capacity("gather indices", indices, n)?;
        check_capacity("gather out", out, n)?;
        if n == 0 {
            return Ok(());
        }
        let values_len = (values.size() / 4).min(u32::MAX as u64) as u32;
        let groups = groups_1d(self.pipeline.context().info(), n.div_ceil(self.wg) as u64)?;
        rec.dispatch(&self.pipeline, &[values, indices, out], bytemuck::bytes_of(&Push { n, values_len }), groups)
    }
}
