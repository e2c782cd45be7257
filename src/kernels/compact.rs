//! `Compact`: stream compaction, flags → indices of the kept elements, in order
//! (exclusive flag scan, then glsl/primitives/compact.comp scatters).

use std::sync::Arc;

use super::{check_capacity, check_len, groups_1d, Scan, ScanKind, ScanScratch};
use crate::error::Result;
use crate::shaders::{self, spec};
use crate::vk::{Buffer, Context, Pass, Recorder};

const WANTED_WG: u32 = 128;

crate::bindings! {
    /// glsl/primitives/compact.comp.
    struct CompactBindings {
        flags: "Flags",
        offsets: "Offsets",
        kept_indices: "KeptIndices",
    }
}

pub struct Compact {
    scatter: Pass<CompactBindings<'static>>,
    scan: Scan,
    wg: u32,
}

/// Scratch for compactions of up to `capacity` flags.
pub struct CompactScratch {
    offsets: Buffer,
    scan: ScanScratch,
}

impl CompactScratch {
    /// Bytes of GPU memory this scratch holds.
    pub fn bytes(&self) -> u64 {
        self.offsets.size() + self.scan.bytes()
    }
}

impl Compact {
    pub fn new(ctx: &Arc<Context>) -> Result<Self> {
        let wg = ctx.info().workgroup_size(WANTED_WG);
        Ok(Self { scatter: Pass::new(ctx, shaders::COMPACT, &[(spec::WORKGROUP, wg)])?, scan: Scan::new(ctx)?, wg })
    }

    pub fn scratch(&self, ctx: &Arc<Context>, capacity: usize) -> Result<CompactScratch> {
        Ok(CompactScratch {
            offsets: Buffer::with_len::<u32>(ctx, "compact offsets", capacity)?,
            scan: self.scan.scratch(ctx, capacity)?,
        })
    }

    /// Records: `kept_indices[0..count) = indices i < n with flags[i] != 0`, ascending;
    /// `count[0]` = how many. `kept_indices` must hold `n` elements (the worst case).
    pub fn record<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        flags: &'a Buffer,
        n: u32,
        kept_indices: &'a Buffer,
        count: &'a Buffer,
        scratch: &'a CompactScratch,
    ) -> Result<()> {
        check_capacity("compact kept_indices", kept_indices, n)?;
        self.scan.record(rec, flags, &scratch.offsets, n, ScanKind::ExclusiveFlags, Some(count), &scratch.scan)?;
        if n == 0 {
            return Ok(());
        }
        let groups = groups_1d(self.scatter.context().info(), n.div_ceil(self.wg) as u64)?;
        let bindings = CompactBindings { flags, offsets: &scratch.offsets, kept_indices };
        rec.dispatch(&self.scatter, &bindings, bytemuck::bytes_of(&n), groups)
    }

    /// Uploads `flags`, compacts on the GPU and returns the kept indices. For tests and tools.
    pub fn run(&self, ctx: &Arc<Context>, flags: &[u32]) -> Result<Vec<u32>> {
        let n = check_len("compact", flags.len())?;
        let flag_buf = Buffer::from_slice(ctx, "compact flags", flags)?;
        let kept = Buffer::with_len::<u32>(ctx, "compact kept_indices", flags.len())?;
        let count = Buffer::with_len::<u32>(ctx, "compact count", 1)?;
        let scratch = self.scratch(ctx, flags.len())?;
        let mut rec = Recorder::new(ctx)?;
        rec.fill(&kept, 0xDEAD_BEEF, None)?;
        rec.fill(&count, 0xDEAD_BEEF, None)?;
        self.record(&mut rec, &flag_buf, n, &kept, &count, &scratch)?;
        rec.submit_and_wait()?;
        let count = count.download::<u32>(1)?[0] as usize;
        if count > flags.len() {
            return Err(crate::Error::InvalidArgument(format!("compaction counted {count} of {} flags", flags.len())));
        }
        kept.download(count)
    }
}
