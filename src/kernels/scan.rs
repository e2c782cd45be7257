//! `Scan`: multi-level reduce-then-scan prefix sum of u32 (glsl/primitives/scan_reduce.comp,
//! glsl/primitives/scan_downsweep.comp). Any length; levels are added until one tile holds the rest.

use std::sync::Arc;

use super::{check_capacity, check_len, groups_1d, max_subgroups};

use crate::error::{Error, Result};
use crate::shaders::{self, spec};
use crate::vk::{tiled_scan_shared_bytes, Buffer, Context, DeviceProfile, Memory, Pass, Recorder, ScanVariant};

/// What to compute.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ScanKind {
    /// `out[i] = sum of in[0..i)`
    Exclusive,
    /// `out[i] = sum of in[0..=i)`
    Inclusive,
    /// `out[i]` = number of nonzero `in[0..i)` (the offsets of stream compaction)
    ExclusiveFlags,
}

/// Per-level block-sum buffers for scans of up to `capacity` elements.
pub struct ScanScratch {
    capacity: u32,
    level_sums: Vec<Buffer>,
}

impl ScanScratch {
    pub fn capacity(&self) -> u32 {
        self.capacity
    }

    /// Bytes of device memory held.
    pub fn bytes(&self) -> u64 {
        self.level_sums.iter().map(Buffer::size).sum()
    }
}

crate::bindings! {
    /// glsl/primitives/scan_reduce.comp.
    struct ReduceBindings {
        values: "Values",
        block_sums: "BlockSums",
    }
}

crate::bindings! {
    /// glsl/primitives/scan_reduce_serial.comp: `values` read as u32 and as uvec4.
    struct ReduceSerialBindings {
        values: "Values",
        values4: "Values4",
        block_sums: "BlockSums",
    }
}

crate::bindings! {
    /// glsl/primitives/scan_downsweep.comp.
    struct DownsweepBindings {
        values: "Values",
        out_values: "OutValues",
        block_offsets: "BlockOffsets",
        total: "Total",
    }
}

crate::bindings! {
    /// glsl/primitives/scan_downsweep_serial.comp: `values` and `out_values` also as uvec4.
    struct DownsweepSerialBindings {
        values: "Values",
        values4: "Values4",
        out_values: "OutValues",
        out_values4: "OutValues4",
        block_offsets: "BlockOffsets",
        total: "Total",
    }
}

/// The two passes of one kernel shape.
enum ScanPasses {
    Tiled { reduce: Pass<ReduceBindings<'static>>, downsweep: Pass<DownsweepBindings<'static>> },
    Serial { reduce: Pass<ReduceSerialBindings<'static>>, downsweep: Pass<DownsweepSerialBindings<'static>> },
}

pub struct Scan {
    passes: ScanPasses,
    wg: u32,
    items: u32,
    dummy: Buffer,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct ReducePush {
    n: u32,
    transform_flags: u32,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct DownsweepPush {
    n: u32,
    inclusive: u32,
    has_offsets: u32,
    write_total: u32,
    transform_flags: u32,
}

impl Scan {
    /// The shape of the context's profile (`scan_variant` and its knobs).
    pub fn new(ctx: &Arc<Context>) -> Result<Self> {
        Self::with_profile(ctx, ctx.profile())
    }

    /// The shape of `profile` (`scan_variant`, `scan_tiled_*` / `scan_serial_*`).
    pub fn with_profile(ctx: &Arc<Context>, profile: &DeviceProfile) -> Result<Self> {
        Self::build(ctx, profile, profile.scan_variant)
    }

    /// `variant` with the context profile's knobs for it (tests run both shapes on one device).
    pub fn with_variant(ctx: &Arc<Context>, variant: ScanVariant) -> Result<Self> {
        Self::build(ctx, ctx.profile(), variant)
    }

    fn build(ctx: &Arc<Context>, profile: &DeviceProfile, variant: ScanVariant) -> Result<Self> {
        let info = ctx.info();
        let (wg, items) = match variant {
            ScanVariant::Tiled => (info.workgroup_size(profile.scan_tiled_wg), profile.scan_tiled_items.max(1)),
            ScanVariant::SerialRuns => {
                (info.workgroup_size(profile.scan_serial_wg), profile.scan_serial_items.max(1).div_ceil(4) * 4)
            }
        };
        // The tiled downsweep stages its whole tile in shared memory.
        let shared = tiled_scan_shared_bytes(info, wg, items);
        if variant == ScanVariant::Tiled && shared > u64::from(info.max_shared_memory) {
            return Err(Error::InvalidArgument(format!(
                "tiled scan of {wg} x {items} values needs {shared} bytes of shared memory, {} has {}",
                info.name, info.max_shared_memory
            )));
        }
        let spec = [(spec::WORKGROUP, wg), (spec::ITEMS, items), (spec::MAX_SUBGROUPS, max_subgroups(info, wg))];
        let passes = match variant {
            ScanVariant::Tiled => ScanPasses::Tiled {
                reduce: Pass::new(ctx, shaders::SCAN_REDUCE, &spec)?,
                downsweep: Pass::new(ctx, shaders::SCAN_DOWNSWEEP, &spec)?,
            },
            ScanVariant::SerialRuns => ScanPasses::Serial {
                reduce: Pass::new(ctx, shaders::SCAN_REDUCE_SERIAL, &spec)?,
                downsweep: Pass::new(ctx, shaders::SCAN_DOWNSWEEP_SERIAL, &spec)?,
            },
        };
        Ok(Self { passes, wg, items, dummy: Buffer::new(ctx, "scan dummy", 16, Memory::Device)? })
    }

    pub fn variant(&self) -> ScanVariant {
        match self.passes {
            ScanPasses::Tiled { .. } => ScanVariant::Tiled,
            ScanPasses::Serial { .. } => ScanVariant::SerialRuns,
        }
    }

    /// Elements handled by one workgroup.
    pub fn tile(&self) -> u32 {
        self.wg * self.items
    }

    /// Sizes of every level for `n` elements: [n, ceil(n / tile), ...] down to one tile.
    fn level_sizes(&self, n: u32) -> Vec<u32> {
        let mut sizes = vec![n];
        while *sizes.last().expect("non-empty") > self.tile() {
            let last = *sizes.last().expect("non-empty");
            sizes.push(last.div_ceil(self.tile()));
        }
        sizes
    }

    pub fn scratch(&self, ctx: &Arc<Context>, capacity: usize) -> Result<ScanScratch> {
        let capacity = check_len("scan", capacity)?;
        let sizes = self.level_sizes(capacity);
        let level_sums = sizes[1..]
            .iter()
            .enumerate()
            .map(|(i, &len)| Buffer::with_len::<u32>(ctx, &format!("scan level {} sums", i + 1), len as usize))
            .collect::<Result<Vec<_>>>()?;
        Ok(ScanScratch { capacity, level_sums })
    }

    /// Records a scan of `input[0..n)` into `output[0..n)` (may be the same buffer). If
    /// `total` is given, `total[0]` receives the sum of all (flag) values.
    #[allow(clippy::too_many_arguments)]
    pub fn record<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        input: &'a Buffer,
        output: &'a Buffer,
        n: u32,
        kind: ScanKind,
        total: Option<&'a Buffer>,
        scratch: &'a ScanScratch,
    ) -> Result<()> {
        check_capacity("scan input", input, n)?;
        check_capacity("scan output", output, n)?;
        if let Some(t) = total {
            check_capacity("scan total", t, 1)?;
        }
        if n > scratch.capacity {
            return Err(crate::Error::InvalidArgument(format!(
                "scan of {n} elements with scratch for {}",
                scratch.capacity
            )));
        }
        if n == 0 {
            if let Some(t) = total {
                rec.fill(t, 0, Some(4))?;
            }
            return Ok(());
        }
        let info = self.dummy.context().info();
        let sizes = self.level_sizes(n);
        let top = sizes.len() - 1;
        let flags = u32::from(kind == ScanKind::ExclusiveFlags);
        let inclusive = u32::from(kind == ScanKind::Inclusive);
        // Level i's values: the caller's input at level 0, the block sums above.
        let level_in = |i: usize| {
            if i == 0 {
                input
            } else {
                &scratch.level_sums[i - 1]
            }
        };
        let level_out = |i: usize| {
            if i == 0 {
                output
            } else {
                &scratch.level_sums[i - 1]
            }
        };

        for i in 0..top {
            let push = ReducePush { n: sizes[i], transform_flags: if i == 0 { flags } else { 0 } };
            let groups = groups_1d(info, sizes[i + 1] as u64)?;
            let (values, block_sums, push) = (level_in(i), &scratch.level_sums[i], bytemuck::bytes_of(&push));
            match &self.passes {
                ScanPasses::Tiled { reduce, .. } => {
                    rec.dispatch(reduce, &ReduceBindings { values, block_sums }, push, groups)?
                }
                ScanPasses::Serial { reduce, .. } => {
                    let bindings = ReduceSerialBindings { values, values4: values, block_sums };
                    rec.dispatch(reduce, &bindings, push, groups)?
                }
            }
        }
        let top_push = DownsweepPush {
            n: sizes[top],
            inclusive: if top == 0 { inclusive } else { 0 },
            has_offsets: 0,
            write_total: u32::from(total.is_some()),
            transform_flags: if top == 0 { flags } else { 0 },
        };
        let total_buf = total.unwrap_or(&self.dummy);
        self.dispatch_downsweep(rec, level_in(top), level_out(top), &self.dummy, total_buf, &top_push, [1, 1, 1])?;
        for i in (0..top).rev() {
            let push = DownsweepPush {
                n: sizes[i],
                inclusive: if i == 0 { inclusive } else { 0 },
                has_offsets: 1,
                write_total: 0,
                transform_flags: if i == 0 { flags } else { 0 },
            };
            let groups = groups_1d(info, sizes[i + 1] as u64)?;
            self.dispatch_downsweep(
                rec,
                level_in(i),
                level_out(i),
                &scratch.level_sums[i],
                &self.dummy,
                &push,
                groups,
            )?;
        }
        Ok(())
    }

    #[allow(clippy::too_many_arguments)]
    fn dispatch_downsweep<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        values: &'a Buffer,
        out_values: &'a Buffer,
        block_offsets: &'a Buffer,
        total: &'a Buffer,
        push: &DownsweepPush,
        groups: [u32; 3],
    ) -> Result<()> {
        let push = bytemuck::bytes_of(push);
        match &self.passes {
            ScanPasses::Tiled { downsweep, .. } => {
                let bindings = DownsweepBindings { values, out_values, block_offsets, total };
                rec.dispatch(downsweep, &bindings, push, groups)
            }
            ScanPasses::Serial { downsweep, .. } => {
                let bindings = DownsweepSerialBindings {
                    values,
                    values4: values,
                    out_values,
                    out_values4: out_values,
                    block_offsets,
                    total,
                };
                rec.dispatch(downsweep, &bindings, push, groups)
            }
        }
    }

    /// Uploads `values`, scans them on the GPU and returns (scan, total). For tests and tools.
    pub fn run(&self, ctx: &Arc<Context>, values: &[u32], kind: ScanKind) -> Result<(Vec<u32>, u32)> {
        let n = check_len("scan", values.len())?;
        let input = Buffer::from_slice(ctx, "scan input", values)?;
        let output = Buffer::with_len::<u32>(ctx, "scan output", values.len())?;
        let total = Buffer::with_len::<u32>(ctx, "scan total", 1)?;
        let scratch = self.scratch(ctx, values.len())?;
        let mut rec = Recorder::new(ctx)?;
        rec.fill(&output, 0xDEAD_BEEF, None)?;
        self.record(&mut rec, &input, &output, n, kind, Some(&total), &scratch)?;
        rec.submit_and_wait()?;
        Ok((output.download(values.len())?, total.download::<u32>(1)?[0]))
    }
}
