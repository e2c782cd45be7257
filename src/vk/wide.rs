//! Wide bindings: reaching buffers larger than the device's `maxStorageBufferRange` (128 MiB on
//! lavapipe; a scene of 700k Gaussians at SH degree 3 has 134 MB of SH coefficients) through
//! buffer device addresses, so one pass covers the whole buffer with no split of the work.
//!
//! A pass opts in by including `glsl/lib/wide.glsl` and declaring its large buffers with the
//! macros there; build.rs then also compiles its wide variant ([`Shader::wide`]), which has no
//! descriptor for those bindings and reads their addresses from a small table at binding
//! [`ADDRESS_BINDING`]. [`Pass`](super::Pass) builds the wide variant when it is first needed,
//! and [`Recorder::dispatch`](super::Recorder::dispatch) takes it when the device has
//! `bufferDeviceAddress` and a bound buffer is over the range (or the profile's `wide_always`
//! is on, which tests use to run the wide variants on small scenes): it writes every binding's
//! address into a slot of a mapped table block (pooled staging memory) and binds the slot.
//! Otherwise the narrow variant runs, with descriptors, unchanged (on lavapipe a streaming copy
//! through addresses took 1.19× as long as through descriptors, measured 2026-12-18).
//!
//! [`Shader::wide`]: crate::shaders::Shader::wide

use std::sync::Arc;

use ash::vk;

use super::{BindingInfo, Buffer, Context, Memory, MAX_BINDINGS};
use crate::error::{Error, Result};

/// The wide variants' address-table binding (from `glsl/lib/wide_binding.glsl`).
pub const ADDRESS_BINDING: u32 = crate::shaders::wide::ADDRESS_BINDING;
/// The table's block name in `glsl/lib/wide.glsl`.
const ADDRESS_BLOCK: &str = "WideAddresses";
/// Bytes of one table block (16 KiB: 64 dispatches of 256 B slots before a new block).
const BLOCK_BYTES: u64 = 16 << 10;

const _: () = assert!(ADDRESS_BINDING == MAX_BINDINGS, "the table sits one past the last binding");

/// Whether `b` is a wide variant's address table.
pub(crate) fn is_address_table(b: &BindingInfo) -> bool {
    b.binding == ADDRESS_BINDING && b.name == ADDRESS_BLOCK
}

/// Whether a dispatch with `buffers` takes a pass's wide variant on `ctx`.
pub(crate) fn wanted(ctx: &Context, buffers: &[&Buffer]) -> bool {
    let info = ctx.info();
    let range = u64::from(info.max_storage_buffer_range);
    info.buffer_device_address && (ctx.profile().wide_always || buffers.iter().any(|b| b.size() > range))
}

/// The largest buffer a pass can bind: the storage-buffer range, or with buffer device
/// addresses the device's largest buffer (for passes with a wide variant).
pub fn max_buffer_bytes(ctx: &Context) -> u64 {
    let info = ctx.info();
    if info.buffer_device_address {
        info.max_buffer_bytes.max(u64::from(info.max_storage_buffer_range))
    } else {
        u64::from(info.max_storage_buffer_range)
    }
}

/// A recorder's address tables: mapped blocks cut into one slot per wide dispatch. Blocks stay
/// until the recorder is dropped (its submissions read them); `reset` reuses them.
#[derive(Default)]
pub(crate) struct AddressTables {
    blocks: Vec<Buffer>,
    /// Slots used in the last block.
    used: u64,
}

impl AddressTables {
    fn slot_bytes(ctx: &Context) -> u64 {
        let align = ctx.info().min_storage_buffer_offset_alignment.max(16);
        (8 * u64::from(MAX_BINDINGS)).div_ceil(align) * align
    }

    /// Writes `addresses` (binding order; 0 where the pass binds a descriptor) into a fresh
    /// slot: `(buffer, offset, range)` to bind at [`ADDRESS_BINDING`].
    pub(crate) fn write(&mut self, ctx: &Arc<Context>, addresses: &[u64]) -> Result<(vk::Buffer, u64, u64)> {
        let slot = Self::slot_bytes(ctx);
        if addresses.len() > MAX_BINDINGS as usize {
            return Err(Error::InvalidArgument(format!("{} bindings in one wide pass", addresses.len())));
        }
        let per_block = BLOCK_BYTES / slot;
        let index = self.used;
        if index == per_block * self.blocks.len() as u64 {
            self.blocks.push(Buffer::staging(ctx, BLOCK_BYTES, Memory::Upload)?);
        }
        let (block, at) = ((index / per_block) as usize, (index % per_block) * slot);
        let buffer = &mut self.blocks[block];
        let mapped = buffer.mapped_mut()?;
        let dst = &mut mapped[at as usize..(at + slot) as usize];
        dst.fill(0);
        for (i, a) in addresses.iter().enumerate() {
            dst[8 * i..8 * i + 8].copy_from_slice(&a.to_ne_bytes());
        }
        self.used += 1;
        Ok((buffer.raw(), at, slot))
    }

    /// Forgets the slots (the recorder's submissions are finished); keeps the blocks.
    pub(crate) fn reset(&mut self) {
        self.used = 0;
    }
}
