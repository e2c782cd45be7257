//! `Gather`: `out[i] = values[indices[i]]` (glsl/primitives/gather_u32.comp), and rows of any width
//! (glsl/primitives/gather_rows.comp: `out[i][..] = rows[indices[i]][..]`).

use std::sync::Arc;

use super::{check_capacity, groups_1d};
use crate::error::Result;
use crate::shaders::{self, spec};
use crate::vk::{Buffer, Context, Pass, Recorder};

const WANTED_WG: u32 = 128;

crate::bindings! {
    /// glsl/primitives/gather_u32.comp.
    struct GatherBindings {
        values: "Values",
        indices: "Indices",
        out_values: "OutValues",
    }
}

crate::bindings! {
    /// glsl/primitives/gather_rows.comp.
    struct GatherRowsBindings {
        rows: "Rows",
        indices: "Indices",
        out_rows: "OutRows",
    }
}

pub struct Gather {
    pipeline: Pass<GatherBindings<'static>>,
    rows: Pass<GatherRowsBindings<'static>>,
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
        Ok(Self {
            pipeline: Pass::new(ctx, shaders::GATHER_U32, &[(spec::WORKGROUP, wg)])?,
            rows: Pass::new(ctx, shaders::GATHER_ROWS, &[(spec::WORKGROUP, wg)])?,
            wg,
        })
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
        let bindings = GatherBindings { values, indices, out_values: out };
        rec.dispatch(&self.pipeline, &bindings, bytemuck::bytes_of(&Push { n, values_len }), groups)
    }

    /// Records `out[i][..] = rows[indices[i]][..]` for `i < n` over rows of `row_len` 32-bit
    /// words (f32 or u32); an index past the source rows yields zeros.
    pub fn record_rows<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        rows: &'a Buffer,
        row_len: u32,
        indices: &'a Buffer,
        out: &'a Buffer,
        n: u32,
    ) -> Result<()> {
        if row_len == 0 {
            return Err(crate::Error::InvalidArgument("gather of rows of length 0".into()));
        }
        let words = n.checked_mul(row_len).ok_or_else(|| {
            crate::Error::InvalidArgument(format!("gather of {n} rows of {row_len} words overflows u32"))
        })?;
        check_capacity("gather indices", indices, n)?;
        check_capacity("gather out", out, words)?;
        if n == 0 {
            return Ok(());
        }
        let src_rows = ((rows.size() / 4) / row_len as u64).min(u32::MAX as u64) as u32;
        let groups = groups_1d(self.pipeline.context().info(), words.div_ceil(self.wg) as u64)?;
        let push = [n, row_len, src_rows];
        rec.dispatch(
            &self.rows,
            &GatherRowsBindings { rows, indices, out_rows: out },
            bytemuck::bytes_of(&push),
            groups,
        )
    }
}
