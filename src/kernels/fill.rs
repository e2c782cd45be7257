//! `Fill`: writes one u32 value over a range (glsl/primitives/fill_u32.comp). The smallest complete pass:
//! a template for new ones (pipeline from embedded SPIR-V, push constants, dispatch size).

use std::sync::Arc;

use super::{check_capacity, groups_1d};
use crate::error::Result;
use crate::shaders::{self, spec};
use crate::vk::{Buffer, Context, Pass, Recorder};

const WANTED_WG: u32 = 64;

crate::bindings! {
    /// glsl/primitives/fill_u32.comp.
    struct FillBindings {
        dst: "Dst",
    }
}

pub struct Fill {
    pipeline: Pass<FillBindings<'static>>,
    wg: u32,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Push {
    n: u32,
    value: u32,
}

impl Fill {
    pub fn new(ctx: &Arc<Context>) -> Result<Self> {
        let wg = ctx.info().workgroup_size(WANTED_WG);
        Ok(Self { pipeline: Pass::new(ctx, shaders::FILL_U32, &[(spec::WORKGROUP, wg)])?, wg })
    }

    /// Records `dst[0..n) = value`.
    pub fn record<'a>(&'a self, rec: &mut Recorder<'a>, dst: &'a Buffer, n: u32, value: u32) -> Result<()> {
        check_capacity("fill", dst, n)?;
        let groups = groups_1d(self.pipeline.context().info(), n.div_ceil(self.wg) as u64)?;
        rec.dispatch(&self.pipeline, &FillBindings { dst }, bytemuck::bytes_of(&Push { n, value }), groups)
    }
}
