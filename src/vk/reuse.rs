//! What a [`Context`](super::Context) keeps between submissions so that a submission costs no
//! object creation: the recorders' command pools, command buffers, fences, query pools and
//! descriptor pools ([`SubmitSlot`]), and small host-visible staging buffers
//! ([`StagingBlock`]) for uploads and downloads. A training step or a rendered frame makes
//! several submissions; creating a command pool, a fence and a 512-entry query pool for each,
//! and a staging buffer for each readback, is host time a real GPU would otherwise sit idle
//! through. Both caches are bounded; what does not fit is destroyed as before.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

use ash::vk;
use gpu_allocator::vulkan::Allocation;

use super::Memory;

/// Most recorder objects kept for reuse (recorders alive at once beyond this create their own).
const MAX_SLOTS: usize = 8;
/// Staging buffers at most this large are kept for reuse (larger transfers allocate their own).
pub(crate) const MAX_STAGING_BLOCK: u64 = 4 << 20;
/// Smallest staging block: every small readback (a count, four loss values) shares one size.
pub(crate) const MIN_STAGING_BLOCK: u64 = 4 << 10;
/// Most staging blocks kept.
const MAX_STAGING_BLOCKS: usize = 16;

/// A recorder's own objects: a command pool with its one primary command buffer, an
/// unsignaled fence, a timestamp query pool (null without timestamps) and the descriptor
/// pools it grew, all reset and ready to record.
pub(crate) struct SubmitSlot {
    pub(crate) pool: vk::CommandPool,
    pub(crate) cmd: vk::CommandBuffer,
    pub(crate) fence: vk::Fence,
    pub(crate) query_pool: vk::QueryPool,
    pub(crate) descriptor_pools: Vec<vk::DescriptorPool>,
}

/// A host-visible staging buffer's handle and memory, `size` bytes, not in use.
pub(crate) struct StagingBlock {
    pub(crate) raw: vk::Buffer,
    pub(crate) allocation: Allocation,
    pub(crate) size: u64,
    pub(crate) memory: Memory,
}

/// The staging block size for a transfer of `bytes`: a power of two, at least
/// [`MIN_STAGING_BLOCK`]; `None` above [`MAX_STAGING_BLOCK`] (such transfers are not pooled).
pub(crate) fn staging_block_size(bytes: u64) -> Option<u64> {
    let size = bytes.max(MIN_STAGING_BLOCK).next_power_of_two();
    (size <= MAX_STAGING_BLOCK).then_some(size)
}

#[derive(Default)]
pub(crate) struct Reuse {
    slots: Mutex<Vec<SubmitSlot>>,
    staging: Mutex<Vec<StagingBlock>>,
    submissions: AtomicU64,
    slot_creations: AtomicU64,
    staging_creations: AtomicU64,
    wide_dispatches: AtomicU64,
}

impl Reuse {
    pub(crate) fn take_slot(&self) -> Option<SubmitSlot> {
        self.slots.lock().unwrap_or_else(|e| e.into_inner()).pop()
    }

    /// Keeps `slot` (already reset) for the next recorder; gives it back if the cache is full.
    pub(crate) fn put_slot(&self, slot: SubmitSlot) -> Option<SubmitSlot> {
        let mut slots = self.slots.lock().unwrap_or_else(|e| e.into_inner());
        if slots.len() < MAX_SLOTS {
            slots.push(slot);
            None
        } else {
            Some(slot)
        }
    }

    /// A kept staging block of exactly `size` bytes and kind `memory`, if there is one.
    pub(crate) fn take_staging(&self, size: u64, memory: Memory) -> Option<StagingBlock> {
        let mut staging = self.staging.lock().unwrap_or_else(|e| e.into_inner());
        let i = staging.iter().position(|b| b.size == size && b.memory == memory)?;
        Some(staging.swap_remove(i))
    }

    /// Keeps `block` for a later transfer; gives it back if the cache is full.
    pub(crate) fn put_staging(&self, block: StagingBlock) -> Option<StagingBlock> {
        let mut staging = self.staging.lock().unwrap_or_else(|e| e.into_inner());
        if staging.len() < MAX_STAGING_BLOCKS {
            staging.push(block);
            None
        } else {
            Some(block)
        }
    }

    pub(crate) fn count_submission(&self) {
        self.submissions.fetch_add(1, Ordering::Relaxed);
    }
    pub(crate) fn count_slot_creation(&self) {
        self.slot_creations.fetch_add(1, Ordering::Relaxed);
    }
    pub(crate) fn count_wide_dispatch(&self) {
        self.wide_dispatches.fetch_add(1, Ordering::Relaxed);
    }
    pub(crate) fn count_staging_creation(&self) {
        self.staging_creations.fetch_add(1, Ordering::Relaxed);
    }

    pub(crate) fn counters(&self) -> SubmissionCounters {
        SubmissionCounters {
            submissions: self.submissions.load(Ordering::Relaxed),
            recorder_objects_created: self.slot_creations.load(Ordering::Relaxed),
            staging_buffers_created: self.staging_creations.load(Ordering::Relaxed),
            wide_dispatches: self.wide_dispatches.load(Ordering::Relaxed),
        }
    }

    /// Everything kept, for the context to destroy (at its drop, before the allocator).
    pub(crate) fn drain(&self) -> (Vec<SubmitSlot>, Vec<StagingBlock>) {
        let slots = std::mem::take(&mut *self.slots.lock().unwrap_or_else(|e| e.into_inner()));
        let staging = std::mem::take(&mut *self.staging.lock().unwrap_or_else(|e| e.into_inner()));
        (slots, staging)
    }
}

/// Running totals of a context's submissions (from every thread using it) and of the objects made for them
/// ([`Context::submission_counters`](super::Context::submission_counters)); the difference of
/// two readings counts what happened between them (submissions per training step).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SubmissionCounters {
    /// Queue submissions made by [`Recorder::submit_and_wait`](super::Recorder::submit_and_wait).
    pub submissions: u64,
    /// Command pool + command buffer + fence + query pool sets created (not reused).
    pub recorder_objects_created: u64,
    /// Staging buffers created for uploads and downloads (not reused).
    pub staging_buffers_created: u64,
    /// Dispatches recorded with a pass's wide variant (buffers through device addresses,
    /// [`vk::wide`](super::wide)).
    pub wide_dispatches: u64,
}

impl std::ops::Sub for SubmissionCounters {
    type Output = SubmissionCounters;
    fn sub(self, o: Self) -> Self {
        SubmissionCounters {
            submissions: self.submissions - o.submissions,
            recorder_objects_created: self.recorder_objects_created - o.recorder_objects_created,
            staging_buffers_created: self.staging_buffers_created - o.staging_buffers_created,
            wide_dispatches: self.wide_dispatches - o.wide_dispatches,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn staging_sizes_are_powers_of_two_within_bounds() {
        assert_eq!(staging_block_size(0), Some(MIN_STAGING_BLOCK));
        assert_eq!(staging_block_size(16), Some(MIN_STAGING_BLOCK));
        assert_eq!(staging_block_size(MIN_STAGING_BLOCK + 1), Some(2 * MIN_STAGING_BLOCK));
        assert_eq!(staging_block_size(MAX_STAGING_BLOCK), Some(MAX_STAGING_BLOCK));
        assert_eq!(staging_block_size(MAX_STAGING_BLOCK + 1), None);
    }
}
