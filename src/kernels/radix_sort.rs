//! `RadixSort`: stable LSD radix sort of u32 keys with optional u32 values over a caller-chosen
//! bit range, 8 bits per pass (glsl/primitives/radix_upsweep.comp, glsl/primitives/radix_scatter.comp and the
//! scan between them). Sorting only the bits that vary is what makes tile sorts cheap: 12 tile
//! bits take 2 passes instead of 4.
//!
//! Keys wider than 32 bits: sort stably by the low key, then stably by the high key, carrying
//! the payload (LSD order). The renderer does exactly this with depth, then tile id, using
//! [`Gather`](super::Gather) to bring the second key into the first sort's order.

use std::sync::Arc;

use super::{check_capacity, check_len, groups_1d, max_subgroups, Scan, ScanKind, ScanScratch};
use crate::error::{Error, Result};
use crate::shaders::{self, spec};
use crate::vk::{serial_sort_workgroup, Buffer, Context, DeviceProfile, Memory, Pass, Recorder, SortVariant};

/// Bits sorted per pass (256 buckets).
pub const DIGIT_BITS: u32 = 8;

crate::bindings! {
    /// glsl/primitives/radix_upsweep.comp.
    struct UpsweepBindings {
        keys: "Keys",
        block_hist: "BlockHist",
    }
}

crate::bindings! {
    /// glsl/primitives/radix_upsweep_serial.comp: `keys` read as u32 and as uvec4.
    struct UpsweepSerialBindings {
        keys: "Keys",
        keys4: "Keys4",
        block_hist: "BlockHist",
        lane_counts: "LaneCounts",
    }
}

crate::bindings! {
    /// glsl/primitives/radix_scatter.comp.
    struct ScatterBindings {
        keys_in: "KeysIn",
        values_in: "ValuesIn",
        block_offsets: "BlockOffsets",
        keys_out: "KeysOut",
        values_out: "ValuesOut",
    }
}

crate::bindings! {
    /// glsl/primitives/radix_scatter_serial.comp: the inputs also as uvec4, and the upsweep's
    /// per-invocation counts.
    struct ScatterSerialBindings {
        keys_in: "KeysIn",
        keys_in4: "KeysIn4",
        values_in: "ValuesIn",
        values_in4: "ValuesIn4",
        block_offsets: "BlockOffsets",
        keys_out: "KeysOut",
        values_out: "ValuesOut",
        lane_counts: "LaneCounts",
    }
}

/// The two passes of one kernel shape.
enum SortPasses {
    Ballot { upsweep: Pass<UpsweepBindings<'static>>, scatter: Pass<ScatterBindings<'static>> },
    Serial { upsweep: Pass<UpsweepSerialBindings<'static>>, scatter: Pass<ScatterSerialBindings<'static>> },
}

pub struct RadixSort {
    variant: SortVariant,
    passes: SortPasses,
    scan: Scan,
    wg: u32,
    items: u32,
    dummy: Buffer,
}

/// Ping-pong and histogram buffers for sorts of up to `capacity` pairs.
pub struct SortScratch {
    capacity: u32,
    keys_tmp: Buffer,
    values_tmp: Buffer,
    block_hist: Buffer,
    block_offsets: Buffer,
    /// Per-invocation digit counts (serial-runs variant only; 4 bytes otherwise).
    lane_counts: Buffer,
    scan: ScanScratch,
}

impl SortScratch {
    pub fn capacity(&self) -> u32 {
        self.capacity
    }
    /// Bytes of GPU memory this scratch holds.
    pub fn bytes(&self) -> u64 {
        self.keys_tmp.size()
            + self.values_tmp.size()
            + self.block_hist.size()
            + self.block_offsets.size()
            + self.lane_counts.size()
            + self.scan.bytes()
    }
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct UpsweepPush {
    n: u32,
    shift: u32,
    bits: u32,
    num_blocks: u32,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct ScatterPush {
    n: u32,
    shift: u32,
    bits: u32,
    num_blocks: u32,
    has_values: u32,
}

impl RadixSort {
    /// The shape of the context's profile (`sort_variant` and its knobs).
    pub fn new(ctx: &Arc<Context>) -> Result<Self> {
        Self::with_profile(ctx, ctx.profile())
    }

    /// The shape of `profile` (`sort_variant`, `sort_ballot_*` / `sort_serial_*`).
    pub fn with_profile(ctx: &Arc<Context>, profile: &DeviceProfile) -> Result<Self> {
        Self::build(ctx, profile, profile.sort_variant)
    }

    /// `variant` with the context profile's knobs for it (tests run both shapes on one device).
    pub fn with_variant(ctx: &Arc<Context>, variant: SortVariant) -> Result<Self> {
        Self::build(ctx, ctx.profile(), variant)
    }

    fn build(ctx: &Arc<Context>, profile: &DeviceProfile, variant: SortVariant) -> Result<Self> {
        match variant {
            SortVariant::Ballot => Self::ballot(ctx, profile),
            SortVariant::SerialRuns => Self::serial_runs(ctx, profile),
        }
    }

    pub fn variant(&self) -> SortVariant {
        self.variant
    }

    /// `sort_serial_subgroups` per workgroup (at most 16 invocations), `sort_serial_items` keys
    /// per invocation.
    fn serial_runs(ctx: &Arc<Context>, profile: &DeviceProfile) -> Result<Self> {
        let info = ctx.info();
        // A [invocation][256] histogram per workgroup: at most 16 invocations (16 KiB).
        let wg = serial_sort_workgroup(info, profile.sort_serial_subgroups);
        let items = profile.sort_serial_items.max(1).div_ceil(4) * 4;
        if wg * 256 * 4 > info.max_shared_memory {
            return Err(Error::NoDevice(format!("{} has too little shared memory for the sort", info.name)));
        }
        let spec = [(spec::WORKGROUP, wg), (spec::ITEMS, items)];
        Ok(Self {
            variant: SortVariant::SerialRuns,
            passes: SortPasses::Serial {
                upsweep: Pass::new(ctx, shaders::RADIX_UPSWEEP_SERIAL, &spec)?,
                scatter: Pass::new(ctx, shaders::RADIX_SCATTER_SERIAL, &spec)?,
            },
            scan: Scan::with_profile(ctx, profile)?,
            wg,
            items,
            dummy: Buffer::new(ctx, "sort dummy", 16, Memory::Device)?,
        })
    }

    /// `sort_ballot_items`: keys per invocation per tile (1..=64); `sort_ballot_subgroups` per
    /// workgroup (at most 16).
    fn ballot(ctx: &Arc<Context>, profile: &DeviceProfile) -> Result<Self> {
        let info = ctx.info();
        let items = profile.sort_ballot_items;
        if !info.has_subgroup_ops(&["basic", "ballot"]) {
            return Err(Error::NoDevice(format!("{} lacks subgroup ballot, which the sort needs", info.name)));
        }
        if items == 0 || items > 64 {
            return Err(Error::InvalidArgument(format!("radix sort items per invocation {items} not in 1..=64")));
        }
        let smallest = if info.subgroup_size_pinned { info.subgroup_size } else { info.min_subgroup_size };
        // At most 16 subgroups: the scatter keeps a 256-bin histogram per subgroup (16 KiB).
        let subgroups = profile.sort_ballot_subgroups.clamp(1, 16);
        let wg = info.workgroup_size((subgroups * smallest.max(1)).min(256));
        let max_sg = max_subgroups(info, wg);
        if max_sg * 256 * 4 > info.max_shared_memory {
            return Err(Error::NoDevice(format!("{} has too little shared memory for the sort", info.name)));
        }
        let spec = [(spec::WORKGROUP, wg), (spec::ITEMS, items), (spec::MAX_SUBGROUPS, max_sg)];
        Ok(Self {
            variant: SortVariant::Ballot,
            passes: SortPasses::Ballot {
                upsweep: Pass::new(ctx, shaders::RADIX_UPSWEEP, &spec[..2])?,
                scatter: Pass::new(ctx, shaders::RADIX_SCATTER, &spec)?,
            },
            scan: Scan::with_profile(ctx, profile)?,
            wg,
            items,
            dummy: Buffer::new(ctx, "sort dummy", 16, Memory::Device)?,
        })
    }

    /// Keys handled by one workgroup in each pass.
    pub fn tile(&self) -> u32 {
        self.wg * self.items
    }

    pub fn scratch(&self, ctx: &Arc<Context>, capacity: usize) -> Result<SortScratch> {
        let capacity = check_len("sort", capacity)?;
        let blocks = capacity.div_ceil(self.tile()).max(1) as usize;
        let hist_len = blocks * (1 << DIGIT_BITS);
        Ok(SortScratch {
            capacity,
            keys_tmp: Buffer::with_len::<u32>(ctx, "sort keys ping-pong", capacity as usize)?,
            values_tmp: Buffer::with_len::<u32>(ctx, "sort values ping-pong", capacity as usize)?,
            block_hist: Buffer::with_len::<u32>(ctx, "sort block_hist", hist_len)?,
            block_offsets: Buffer::with_len::<u32>(ctx, "sort block_offsets", hist_len)?,
            lane_counts: Buffer::with_len::<u32>(
                ctx,
                "sort lane_counts",
                if self.variant == SortVariant::SerialRuns { blocks * self.wg as usize * 256 } else { 1 },
            )?,
            scan: self.scan.scratch(ctx, hist_len)?,
        })
    }

    /// Records a stable sort of `keys[0..n)` (and `values[0..n)` alongside) by the key bits
    /// `bit_offset .. bit_offset + bit_count`; other bits are carried but ignored. The result
    /// is in `keys`/`values`.
    #[allow(clippy::too_many_arguments)]
    pub fn record<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        keys: &'a Buffer,
        values: Option<&'a Buffer>,
        n: u32,
        bit_offset: u32,
        bit_count: u32,
        scratch: &'a SortScratch,
    ) -> Result<()> {
        if bit_offset.checked_add(bit_count).is_none_or(|end| end > 32) {
            return Err(Error::InvalidArgument(format!(
                "sort bit range {bit_offset}..{} is outside a 32-bit key",
                bit_offset as u64 + bit_count as u64
            )));
        }
        if n > scratch.capacity {
            return Err(Error::InvalidArgument(format!("sort of {n} pairs with scratch for {}", scratch.capacity)));
        }
        check_capacity("sort keys", keys, n)?;
        if let Some(v) = values {
            check_capacity("sort values", v, n)?;
        }
        if n <= 1 || bit_count == 0 {
            return Ok(());
        }
        let info = self.dummy.context().info();
        let num_blocks = n.div_ceil(self.tile());
        let groups = groups_1d(info, num_blocks as u64)?;
        let passes = bit_count.div_ceil(DIGIT_BITS);
        let vals = values.unwrap_or(&self.dummy);
        let vals_tmp = if values.is_some() { &scratch.values_tmp } else { &self.dummy };
        for p in 0..passes {
            let shift = bit_offset + p * DIGIT_BITS;
            let bits = DIGIT_BITS.min(bit_offset + bit_count - shift);
            let (src_k, src_v, dst_k, dst_v) = if p % 2 == 0 {
                (keys, vals, &scratch.keys_tmp, vals_tmp)
            } else {
                (&scratch.keys_tmp, vals_tmp, keys, vals)
            };
            let up = UpsweepPush { n, shift, bits, num_blocks };
            let (block_hist, lane_counts) = (&scratch.block_hist, &scratch.lane_counts);
            match &self.passes {
                SortPasses::Ballot { upsweep, .. } => {
                    let bindings = UpsweepBindings { keys: src_k, block_hist };
                    rec.dispatch(upsweep, &bindings, bytemuck::bytes_of(&up), groups)?
                }
                SortPasses::Serial { upsweep, .. } => {
                    let bindings = UpsweepSerialBindings { keys: src_k, keys4: src_k, block_hist, lane_counts };
                    rec.dispatch(upsweep, &bindings, bytemuck::bytes_of(&up), groups)?
                }
            }
            let hist_len = num_blocks << bits;
            self.scan.record(
                rec,
                &scratch.block_hist,
                &scratch.block_offsets,
                hist_len,
                ScanKind::Exclusive,
                None,
                &scratch.scan,
            )?;
            let sc = ScatterPush { n, shift, bits, num_blocks, has_values: u32::from(values.is_some()) };
            let block_offsets = &scratch.block_offsets;
            match &self.passes {
                SortPasses::Ballot { scatter, .. } => {
                    let bindings = ScatterBindings {
                        keys_in: src_k,
                        values_in: src_v,
                        block_offsets,
                        keys_out: dst_k,
                        values_out: dst_v,
                    };
                    rec.dispatch(scatter, &bindings, bytemuck::bytes_of(&sc), groups)?
                }
                SortPasses::Serial { scatter, .. } => {
                    let bindings = ScatterSerialBindings {
                        keys_in: src_k,
                        keys_in4: src_k,
                        values_in: src_v,
                        values_in4: src_v,
                        block_offsets,
                        keys_out: dst_k,
                        values_out: dst_v,
                        lane_counts,
                    };
                    rec.dispatch(scatter, &bindings, bytemuck::bytes_of(&sc), groups)?
                }
            }
        }
        if passes % 2 == 1 {
            rec.copy(&scratch.keys_tmp, keys, n as u64 * 4)?;
            if let Some(v) = values {
                rec.no_barrier_next();
                rec.copy(&scratch.values_tmp, v, n as u64 * 4)?;
            }
        }
        Ok(())
    }

    /// Uploads, sorts on the GPU, downloads. For tests and tools.
    pub fn sort_pairs(
        &self,
        ctx: &Arc<Context>,
        keys: &[u32],
        values: Option<&[u32]>,
        bit_offset: u32,
        bit_count: u32,
    ) -> Result<(Vec<u32>, Option<Vec<u32>>)> {
        let n = check_len("sort", keys.len())?;
        if let Some(v) = values {
            if v.len() != keys.len() {
                return Err(Error::InvalidArgument(format!("{} keys but {} values", keys.len(), v.len())));
            }
        }
        let key_buf = Buffer::from_slice(ctx, "sort keys", keys)?;
        let val_buf = values.map(|v| Buffer::from_slice(ctx, "sort values", v)).transpose()?;
        let scratch = self.scratch(ctx, keys.len())?;
        let mut rec = Recorder::new(ctx)?;
        // Poison the ping-pong buffers so an element a pass forgot to write shows up.
        rec.fill(&scratch.keys_tmp, 0xDEAD_BEEF, None)?;
        rec.fill(&scratch.values_tmp, 0xDEAD_BEEF, None)?;
        self.record(&mut rec, &key_buf, val_buf.as_ref(), n, bit_offset, bit_count, &scratch)?;
        rec.submit_and_wait()?;
        let k = key_buf.download(keys.len())?;
        let v = val_buf.as_ref().map(|b| b.download(keys.len())).transpose()?;
        Ok((k, v))
    }
}
