//! `Recorder`: records dispatches, copies, fills and timestamps into one command buffer and
//! submits it with a bounded fence wait. It borrows every buffer and pipeline it records
//! (`'a`), so nothing it uses can be dropped while it lives; it is reusable: record once,
//! `submit_and_wait` many times (benchmarks do this). Its command pool, command buffer,
//! fence, query pool and descriptor pools come from the context's cache and go back to it
//! when it drops (`vk::reuse`), so a new recorder per submission creates nothing.
//!
//! Every command is separated from the previous one by a full compute/transfer memory
//! barrier. Passes in this engine are almost always dependent, so the simple rule costs
//! little and removes a whole class of synchronisation bugs; `no_barrier_next` opts out.

use std::marker::PhantomData;
use std::sync::Arc;

use ash::vk;

use super::{BindingLayout, Buffer, ComputePipeline, Context, Pass};
use crate::error::{Error, Result, VkResultExt};

const MAX_TIMESTAMPS: u32 = 512;
const SETS_PER_POOL: u32 = 256;
/// Most storage-buffer bindings one pass may have (the 2DGS blend backward has 19). Pipelines
/// over the device's `maxPerStageDescriptorStorageBuffers` are refused when built (lavapipe
/// allows 32, desktop drivers far more; Vulkan's guaranteed floor is only 4).
pub const MAX_BINDINGS: u32 = 24;

/// GPU timestamps of one submission, in nanoseconds since the first stamp.
#[derive(Clone, Debug, Default)]
pub struct Timings {
    pub stamps: Vec<(String, f64)>,
}

impl Timings {
    /// Nanoseconds from the stamp labelled `from` to the stamp labelled `to`.
    pub fn between(&self, from: &str, to: &str) -> Option<f64> {
        let a = self.stamps.iter().find(|(l, _)| l == from)?.1;
        let b = self.stamps.iter().find(|(l, _)| l == to)?.1;
        Some(b - a)
    }
    /// Nanoseconds from the first to the last stamp.
    pub fn total_ns(&self) -> f64 {
        match (self.stamps.first(), self.stamps.last()) {
            (Some(a), Some(b)) => b.1 - a.1,
            _ => 0.0,
        }
    }
    /// (label of the stamp that ends the interval, ns) for each consecutive pair.
    pub fn intervals(&self) -> Vec<(String, f64)> {
        self.stamps.windows(2).map(|w| (w[1].0.clone(), w[1].1 - w[0].1)).collect()
    }
}

pub struct Recorder<'a> {
    ctx: Arc<Context>,
    pool: vk::CommandPool,
    cmd: vk::CommandBuffer,
    fence: vk::Fence,
    /// Descriptor pools: the first `pools_used` hold this recording's sets (the last of them
    /// `sets_in_last_pool`), the rest are reset and ready (kept from earlier recordings).
    descriptor_pools: Vec<vk::DescriptorPool>,
    pools_used: usize,
    sets_in_last_pool: u32,
    query_pool: vk::QueryPool,
    labels: Vec<String>,
    recording: bool,
    commands: u32,
    skip_next_barrier: bool,
    dispatches: u32,
    profile: bool,
    /// Records into the application's command buffer ([`Recorder::for_command_buffer`]): the
    /// application begins, ends and submits it; `pool` and `fence` are null.
    external: bool,
    /// Submitted and not yet seen finished (its objects must not be reset or reused).
    in_flight: bool,
    /// Address tables of the wide dispatches recorded ([`super::wide`]).
    wide_tables: super::wide::AddressTables,
    _borrows: PhantomData<&'a ()>,
}

impl<'a> Recorder<'a> {
    pub fn new(ctx: &Arc<Context>) -> Result<Self> {
        let mut r = Self::new_unbegun(ctx, false)?;
        r.begin()?;
        Ok(r)
    }

    /// The recorder's objects: the query pool, and unless `external` its command pool, command
    /// buffer and fence.
    fn new_unbegun(ctx: &Arc<Context>, external: bool) -> Result<Self> {
        ctx.register_validation_thread();
        let device = &ctx.device;
        let mut r = Recorder {
            ctx: ctx.clone(),
            pool: vk::CommandPool::null(),
            cmd: vk::CommandBuffer::null(),
            fence: vk::Fence::null(),
            descriptor_pools: Vec::new(),
            pools_used: 0,
            sets_in_last_pool: SETS_PER_POOL,
            query_pool: vk::QueryPool::null(),
            labels: Vec::new(),
            recording: false,
            commands: 0,
            skip_next_barrier: false,
            dispatches: 0,
            profile: ctx.profile().profile_dispatches,
            external,
            in_flight: false,
            wide_tables: Default::default(),
            _borrows: PhantomData,
        };
        if !external {
            if let Some(slot) = ctx.reuse.take_slot() {
                r.pool = slot.pool;
                r.cmd = slot.cmd;
                r.fence = slot.fence;
                r.query_pool = slot.query_pool;
                r.descriptor_pools = slot.descriptor_pools;
                return Ok(r);
            }
            ctx.reuse.count_slot_creation();
        }
        // SAFETY (this block): plain object creation on a valid device; `r`'s Drop destroys
        // whatever was created if a later step fails.
        unsafe {
            if !external {
                r.pool = device
                    .create_command_pool(
                        &vk::CommandPoolCreateInfo::default()
                            .queue_family_index(ctx.info().queue_family)
                            .flags(vk::CommandPoolCreateFlags::RESET_COMMAND_BUFFER),
                        None,
                    )
                    .vk_ctx("vkCreateCommandPool")?;
                r.cmd = device
                    .allocate_command_buffers(
                        &vk::CommandBufferAllocateInfo::default()
                            .command_pool(r.pool)
                            .level(vk::CommandBufferLevel::PRIMARY)
                            .command_buffer_count(1),
                    )
                    .vk_ctx("vkAllocateCommandBuffers")?[0];
                r.fence = device.create_fence(&vk::FenceCreateInfo::default(), None).vk_ctx("vkCreateFence")?;
            }
            if ctx.info().timestamp_valid_bits > 0 {
                r.query_pool = device
                    .create_query_pool(
                        &vk::QueryPoolCreateInfo::default()
                            .query_type(vk::QueryType::TIMESTAMP)
                            .query_count(MAX_TIMESTAMPS),
                        None,
                    )
                    .vk_ctx("vkCreateQueryPool")?;
            }
        }
        Ok(r)
    }

    /// A recorder that records into `cmd`, the application's command buffer, instead of one of
    /// its own (an embedding renderer's frame: its semaphores, its fence, its submission).
    /// The application begins `cmd` before and ends and submits it after; [`submit_and_wait`]
    /// and [`reset`] are refused. Call [`barrier_after`](Self::barrier_after) before the
    /// application's own commands that read what was recorded, and read [`timings`](Self::timings)
    /// once the submission has finished.
    ///
    /// # Safety
    /// `cmd` must be a primary command buffer of `ctx`'s device, allocated from a pool of
    /// `ctx`'s queue family, in the recording state, and not be submitted before this recorder
    /// has recorded into it. The submission must have finished before the recorder is dropped
    /// (the descriptor sets it allocated are destroyed then), and before any buffer it recorded
    /// is written by the host or dropped. One recorder per frame: it borrows what it records
    /// (a `Renderer` among them) until it is dropped.
    pub unsafe fn for_command_buffer(ctx: &Arc<Context>, cmd: vk::CommandBuffer) -> Result<Self> {
        let mut r = Self::new_unbegun(ctx, true)?;
        r.cmd = cmd;
        r.begin()?;
        Ok(r)
    }

    /// A barrier after everything recorded so far: its shader and transfer writes become
    /// visible to later compute, transfer and host reads (an external recorder's application
    /// commands, copies into its images, reading `frame_status` after its fence).
    pub fn barrier_after(&mut self) -> Result<()> {
        self.ensure_recording()?;
        let barrier = vk::MemoryBarrier::default()
            .src_access_mask(vk::AccessFlags::SHADER_WRITE | vk::AccessFlags::TRANSFER_WRITE)
            .dst_access_mask(
                vk::AccessFlags::SHADER_READ
                    | vk::AccessFlags::TRANSFER_READ
                    | vk::AccessFlags::TRANSFER_WRITE
                    | vk::AccessFlags::HOST_READ,
            );
        let src = vk::PipelineStageFlags::COMPUTE_SHADER | vk::PipelineStageFlags::TRANSFER;
        let dst = src | vk::PipelineStageFlags::HOST;
        // SAFETY: recording; the barrier struct outlives the call.
        unsafe {
            self.ctx.device.cmd_pipeline_barrier(self.cmd, src, dst, vk::DependencyFlags::empty(), &[barrier], &[], &[])
        };
        Ok(())
    }

    /// The timestamps of the last finished submission (for an external recorder, after the
    /// application's fence signalled).
    pub fn timings(&self) -> Result<Timings> {
        self.read_timestamps()
    }

    fn begin(&mut self) -> Result<()> {
        // SAFETY: the command buffer is not pending (we always wait before re-recording; an
        // external one is in the recording state, its owner's promise).
        unsafe {
            if !self.external {
                self.ctx
                    .device
                    .begin_command_buffer(self.cmd, &vk::CommandBufferBeginInfo::default())
                    .vk_ctx("vkBeginCommandBuffer")?;
            }
            if self.query_pool != vk::QueryPool::null() {
                self.ctx.device.cmd_reset_query_pool(self.cmd, self.query_pool, 0, MAX_TIMESTAMPS);
            }
        }
        self.recording = true;
        self.commands = 0;
        self.labels.clear();
        Ok(())
    }

    /// Throws away what was recorded and starts a new recording.
    pub fn reset(&mut self) -> Result<()> {
        if self.external {
            return Err(Error::InvalidArgument(
                "reset: this recorder records into the application's command buffer; make a new one per frame".into(),
            ));
        }
        if self.recording {
            // SAFETY: ending an open recording so the buffer can be reset.
            unsafe { self.ctx.device.end_command_buffer(self.cmd) }.vk_ctx("vkEndCommandBuffer")?;
        }
        // SAFETY: not pending (submissions are waited for), pool allows reset.
        unsafe {
            self.ctx
                .device
                .reset_command_buffer(self.cmd, vk::CommandBufferResetFlags::empty())
                .vk_ctx("vkResetCommandBuffer")?;
            for p in &self.descriptor_pools[..self.pools_used] {
                self.ctx
                    .device
                    .reset_descriptor_pool(*p, vk::DescriptorPoolResetFlags::empty())
                    .vk_ctx("vkResetDescriptorPool")?;
            }
        }
        self.pools_used = 0;
        self.sets_in_last_pool = SETS_PER_POOL;
        self.dispatches = 0;
        self.wide_tables.reset();
        self.begin()
    }

    fn ensure_recording(&self) -> Result<()> {
        if self.recording {
            Ok(())
        } else {
            Err(Error::InvalidArgument("recorder was already submitted; call reset() to record again".into()))
        }
    }

    fn barrier_before_command(&mut self) {
        if self.commands > 0 && !self.skip_next_barrier {
            let barrier = vk::MemoryBarrier::default()
                .src_access_mask(vk::AccessFlags::SHADER_WRITE | vk::AccessFlags::TRANSFER_WRITE)
                .dst_access_mask(
                    vk::AccessFlags::SHADER_READ
                        | vk::AccessFlags::SHADER_WRITE
                        | vk::AccessFlags::TRANSFER_READ
                        | vk::AccessFlags::TRANSFER_WRITE
                        | vk::AccessFlags::INDIRECT_COMMAND_READ,
                );
            let stages = vk::PipelineStageFlags::COMPUTE_SHADER
                | vk::PipelineStageFlags::TRANSFER
                | vk::PipelineStageFlags::DRAW_INDIRECT;
            // SAFETY: recording; the barrier struct outlives the call.
            unsafe {
                self.ctx.device.cmd_pipeline_barrier(
                    self.cmd,
                    stages,
                    stages,
                    vk::DependencyFlags::empty(),
                    &[barrier],
                    &[],
                    &[],
                )
            };
        }
        self.skip_next_barrier = false;
        self.commands += 1;
    }

    /// The next command may run concurrently with the previous one (they touch disjoint data).
    pub fn no_barrier_next(&mut self) {
        self.skip_next_barrier = true;
    }

    fn allocate_set(&mut self, layout: vk::DescriptorSetLayout, n_bindings: u32) -> Result<vk::DescriptorSet> {
        let device = &self.ctx.device;
        if self.sets_in_last_pool >= SETS_PER_POOL {
            if self.pools_used == self.descriptor_pools.len() {
                let sizes = [
                    vk::DescriptorPoolSize::default()
                        .ty(vk::DescriptorType::STORAGE_BUFFER)
                        .descriptor_count(SETS_PER_POOL * MAX_BINDINGS),
                    vk::DescriptorPoolSize::default()
                        .ty(vk::DescriptorType::UNIFORM_BUFFER)
                        .descriptor_count(SETS_PER_POOL),
                ];
                // SAFETY: valid device and create info.
                let pool = unsafe {
                    device.create_descriptor_pool(
                        &vk::DescriptorPoolCreateInfo::default().max_sets(SETS_PER_POOL).pool_sizes(&sizes),
                        None,
                    )
                }
                .vk_ctx("vkCreateDescriptorPool")?;
                self.descriptor_pools.push(pool);
            }
            self.pools_used += 1;
            self.sets_in_last_pool = 0;
        }
        if n_bindings > MAX_BINDINGS {
            return Err(Error::InvalidArgument(format!(
                "{n_bindings} bindings in one pass; at most {MAX_BINDINGS} are supported"
            )));
        }
        let pool = self.descriptor_pools[self.pools_used - 1];
        let layouts = [layout];
        // SAFETY: pool has room (max_sets and descriptor counts sized above).
        let set = unsafe {
            device.allocate_descriptor_sets(
                &vk::DescriptorSetAllocateInfo::default().descriptor_pool(pool).set_layouts(&layouts),
            )
        }
        .vk_ctx("vkAllocateDescriptorSets")?[0];
        self.sets_in_last_pool += 1;
        Ok(set)
    }

    /// Checks `buffers` against `pipeline`'s bindings and writes a descriptor set for them: each
    /// binding the pipeline has gets its buffer (at most the storage-buffer range); a wide
    /// variant's address table gets a slot holding the addresses of the others.
    fn bind_set(&mut self, pipeline: &ComputePipeline, buffers: &[&'a Buffer]) -> Result<vk::DescriptorSet> {
        let name = pipeline.name();
        let bindings = pipeline.bindings();
        let max_range = u64::from(self.ctx.info().max_storage_buffer_range);
        for b in bindings {
            let buf = buffers[b.binding as usize];
            if buf.size() > max_range {
                let how = if pipeline.is_wide() {
                    "this binding has no wide form (lib/wide.glsl)"
                } else if self.ctx.info().buffer_device_address {
                    "the pass has no wide variant (lib/wide.glsl)"
                } else {
                    "the device has no buffer device addresses"
                };
                return Err(Error::InvalidArgument(format!(
                    "pass {name}: buffer {:?} for binding {} ({}) is {} bytes, over the device's \
                     storage-buffer range of {max_range} bytes, and {how}; split the work",
                    buf.name(),
                    b.binding,
                    b.name,
                    buf.size()
                )));
            }
        }
        let table = if pipeline.is_wide() {
            let mut addresses = vec![0u64; buffers.len()];
            for (i, buf) in buffers.iter().enumerate() {
                if !bindings.iter().any(|b| b.binding as usize == i) {
                    let a = buf.device_address()?;
                    if a % 16 != 0 {
                        return Err(Error::InvalidArgument(format!(
                            "pass {name}: buffer {:?} is at device address {a:#x}, not 16-byte aligned",
                            buf.name()
                        )));
                    }
                    addresses[i] = a;
                }
            }
            self.ctx.reuse.count_wide_dispatch();
            Some(self.wide_tables.write(&self.ctx, &addresses)?)
        } else {
            None
        };
        let set = self.allocate_set(pipeline.set_layout, bindings.len() as u32 + u32::from(table.is_some()))?;
        let mut infos: Vec<[vk::DescriptorBufferInfo; 1]> = bindings
            .iter()
            .map(|b| {
                let buf = buffers[b.binding as usize];
                [vk::DescriptorBufferInfo::default().buffer(buf.raw()).offset(0).range(vk::WHOLE_SIZE)]
            })
            .collect();
        let mut targets: Vec<(u32, vk::DescriptorType)> =
            bindings.iter().map(|b| (b.binding, b.descriptor_type)).collect();
        if let Some((raw, offset, range)) = table {
            infos.push([vk::DescriptorBufferInfo::default().buffer(raw).offset(offset).range(range)]);
            targets.push((super::wide::ADDRESS_BINDING, vk::DescriptorType::STORAGE_BUFFER));
        }
        let writes: Vec<vk::WriteDescriptorSet> = targets
            .iter()
            .zip(&infos)
            .map(|((binding, ty), info)| {
                vk::WriteDescriptorSet::default()
                    .dst_set(set)
                    .dst_binding(*binding)
                    .descriptor_type(*ty)
                    .buffer_info(info)
            })
            .collect();
        // SAFETY: the set was just allocated from this recorder's pool; the buffers are alive
        // for 'a (borrowed) and the table blocks for the recorder's life.
        unsafe { self.ctx.device.update_descriptor_sets(&writes, &[]) };
        Ok(set)
    }

    /// Records one dispatch of `pass` with the buffers of `bindings` (its bindings struct),
    /// `push` as push constants (size must equal the shader's block) and `groups` workgroups.
    pub fn dispatch<L: BindingLayout>(
        &mut self,
        pass: &'a Pass<L>,
        bindings: &L::Buffers<'a>,
        push: &[u8],
        groups: [u32; 3],
    ) -> Result<()> {
        let buffers = L::buffers(bindings);
        self.dispatch_buffers(pass.pipeline_for(&buffers)?, &buffers, push, groups)
    }

    /// Records one dispatch of `pipeline` with `buffers[i]` bound to binding i (every binding
    /// the pipeline uses needs one; [`dispatch`](Self::dispatch) is the checked, named form).
    pub(crate) fn dispatch_buffers(
        &mut self,
        pipeline: &'a ComputePipeline,
        buffers: &[&'a Buffer],
        push: &[u8],
        groups: [u32; 3],
    ) -> Result<()> {
        self.ensure_recording()?;
        let name = pipeline.name().to_string();
        let name = name.as_str();
        let bindings = pipeline.bindings();
        if buffers.len() < pipeline.binding_slots() {
            return Err(Error::InvalidArgument(format!(
                "pass {name} has {} bindings ({}), {} buffers were given",
                pipeline.binding_slots(),
                bindings
                    .iter()
                    .map(|b| if b.name.is_empty() {
                        b.binding.to_string()
                    } else {
                        format!("{} {}", b.binding, b.name)
                    })
                    .collect::<Vec<_>>()
                    .join(", "),
                buffers.len()
            )));
        }
        if push.len() as u32 != pipeline.push_constant_size() {
            return Err(Error::InvalidArgument(format!(
                "pass {name} takes {} bytes of push constants, {} were given",
                pipeline.push_constant_size(),
                push.len()
            )));
        }
        let info = self.ctx.info();
        for (i, g) in groups.iter().enumerate() {
            if *g > info.max_workgroup_count[i] {
                return Err(Error::InvalidArgument(format!(
                    "pass {name}: {g} workgroups in dimension {i} exceed the device limit {}",
                    info.max_workgroup_count[i]
                )));
            }
        }
        let set = self.bind_set(pipeline, buffers)?;
        self.barrier_before_command();
        let device = &self.ctx.device;
        // SAFETY: recording; the set, pipeline and buffers are alive for 'a (borrowed).
        unsafe {
            device.cmd_bind_pipeline(self.cmd, vk::PipelineBindPoint::COMPUTE, pipeline.pipeline);
            device.cmd_bind_descriptor_sets(self.cmd, vk::PipelineBindPoint::COMPUTE, pipeline.layout, 0, &[set], &[]);
            if !push.is_empty() {
                device.cmd_push_constants(self.cmd, pipeline.layout, vk::ShaderStageFlags::COMPUTE, 0, push);
            }
            if groups.iter().all(|g| *g > 0) {
                device.cmd_dispatch(self.cmd, groups[0], groups[1], groups[2]);
            }
        }
        self.dispatches += 1;
        if self.profile {
            self.timestamp(name)?;
        }
        Ok(())
    }

    /// With profiling on, every dispatch is followed by a timestamp labelled with its pass
    /// name, so `Timings::intervals` gives per-pass GPU times (default: the context profile's
    /// `profile_dispatches`, `--tune profile_dispatches=on`).
    pub fn set_profile(&mut self, on: bool) {
        self.profile = on;
    }

    /// Like `dispatch`, with the workgroup count read from `args` (3 u32) at `offset` bytes.
    pub fn dispatch_indirect<L: BindingLayout>(
        &mut self,
        pass: &'a Pass<L>,
        bindings: &L::Buffers<'a>,
        push: &[u8],
        args: &'a Buffer,
        offset: u64,
    ) -> Result<()> {
        if !offset.is_multiple_of(4) || offset + 12 > args.size() {
            return Err(Error::InvalidArgument(format!(
                "indirect args at offset {offset} do not fit buffer {:?} of {} bytes",
                args.name(),
                args.size()
            )));
        }
        // Record as a dispatch of zero groups for validation and binding, then the indirect.
        self.dispatch(pass, bindings, push, [0, 0, 0])?;
        // SAFETY: recording; `args` lives for 'a and holds 3 u32 at `offset`.
        unsafe { self.ctx.device.cmd_dispatch_indirect(self.cmd, args.raw(), offset) };
        Ok(())
    }

    /// Copies `bytes` from the start of `src` to the start of `dst`.
    pub fn copy(&mut self, src: &'a Buffer, dst: &'a Buffer, bytes: u64) -> Result<()> {
        self.copy_region(src, 0, dst, 0, bytes)
    }

    pub fn copy_region(
        &mut self,
        src: &'a Buffer,
        src_offset: u64,
        dst: &'a Buffer,
        dst_offset: u64,
        bytes: u64,
    ) -> Result<()> {
        self.ensure_recording()?;
        if src_offset + bytes > src.size() || dst_offset + bytes > dst.size() {
            return Err(Error::InvalidArgument(format!(
                "copy of {bytes} bytes from {:?}+{src_offset} ({} bytes) to {:?}+{dst_offset} ({} bytes) is out of range",
                src.name(),
                src.size(),
                dst.name(),
                dst.size()
            )));
        }
        if bytes == 0 {
            return Ok(());
        }
        self.barrier_before_command();
        let region = [vk::BufferCopy::default().src_offset(src_offset).dst_offset(dst_offset).size(bytes)];
        // SAFETY: recording; ranges checked above; buffers borrowed for 'a.
        unsafe { self.ctx.device.cmd_copy_buffer(self.cmd, src.raw(), dst.raw(), &region) };
        Ok(())
    }

    /// Fills the first `bytes` (a multiple of 4; `None` = whole buffer) with the u32 `value`.
    pub fn fill(&mut self, dst: &'a Buffer, value: u32, bytes: Option<u64>) -> Result<()> {
        self.ensure_recording()?;
        let bytes = bytes.unwrap_or(dst.size() & !3);
        if !bytes.is_multiple_of(4) || bytes > dst.size() {
            return Err(Error::InvalidArgument(format!(
                "fill of {bytes} bytes on buffer {:?} of {} bytes",
                dst.name(),
                dst.size()
            )));
        }
        if bytes == 0 {
            return Ok(());
        }
        self.barrier_before_command();
        // SAFETY: recording; range checked; buffer borrowed for 'a.
        unsafe { self.ctx.device.cmd_fill_buffer(self.cmd, dst.raw(), 0, bytes, value) };
        Ok(())
    }

    /// Fills `bytes` bytes at `offset` (both multiples of 4) with the u32 `value`.
    pub fn fill_region(&mut self, dst: &'a Buffer, offset: u64, bytes: u64, value: u32) -> Result<()> {
        self.ensure_recording()?;
        if !offset.is_multiple_of(4) || !bytes.is_multiple_of(4) || offset + bytes > dst.size() {
            return Err(Error::InvalidArgument(format!(
                "fill of {bytes} bytes at {offset} on buffer {:?} of {} bytes",
                dst.name(),
                dst.size()
            )));
        }
        if bytes == 0 {
            return Ok(());
        }
        self.barrier_before_command();
        // SAFETY: recording; range checked; buffer borrowed for 'a.
        unsafe { self.ctx.device.cmd_fill_buffer(self.cmd, dst.raw(), offset, bytes, value) };
        Ok(())
    }

    /// Writes a GPU timestamp after all previously recorded work has finished.
    pub fn timestamp(&mut self, label: &str) -> Result<()> {
        self.ensure_recording()?;
        if self.query_pool == vk::QueryPool::null() {
            return Ok(());
        }
        let index = self.labels.len() as u32;
        if index >= MAX_TIMESTAMPS {
            return Err(Error::InvalidArgument(format!("more than {MAX_TIMESTAMPS} timestamps in one recording")));
        }
        // A barrier makes "after previous work" explicit for the timestamp as well.
        self.barrier_before_command();
        self.commands -= 1; // a timestamp is not a command that later work depends on
                            // SAFETY: recording; query index < pool size; the pool was reset at begin.
        unsafe {
            self.ctx.device.cmd_write_timestamp(
                self.cmd,
                vk::PipelineStageFlags::BOTTOM_OF_PIPE,
                self.query_pool,
                index,
            )
        };
        self.labels.push(label.to_string());
        Ok(())
    }

    /// Number of dispatches recorded so far.
    pub fn dispatch_count(&self) -> u32 {
        self.dispatches
    }

    /// Ends recording (first time), submits, waits at most the context's fence timeout and
    /// returns the timestamps. Validation messages raised while recording or executing make
    /// this return `Err(Error::Validation)`.
    pub fn submit_and_wait(&mut self) -> Result<Timings> {
        if self.external {
            return Err(Error::InvalidArgument(
                "submit_and_wait: this recorder records into the application's command buffer, which the application \
                 submits"
                    .into(),
            ));
        }
        let device = &self.ctx.device;
        if self.recording {
            if self.commands > 0 {
                // Make every write visible to the host: a fence alone only makes device writes
                // available to the device domain, and callers read mapped buffers right after.
                let barrier = vk::MemoryBarrier::default()
                    .src_access_mask(vk::AccessFlags::SHADER_WRITE | vk::AccessFlags::TRANSFER_WRITE)
                    .dst_access_mask(vk::AccessFlags::HOST_READ);
                // SAFETY: recording; the barrier struct outlives the call.
                unsafe {
                    device.cmd_pipeline_barrier(
                        self.cmd,
                        vk::PipelineStageFlags::COMPUTE_SHADER | vk::PipelineStageFlags::TRANSFER,
                        vk::PipelineStageFlags::HOST,
                        vk::DependencyFlags::empty(),
                        &[barrier],
                        &[],
                        &[],
                    )
                };
            }
            // SAFETY: ending our own recording.
            unsafe { device.end_command_buffer(self.cmd) }.vk_ctx("vkEndCommandBuffer")?;
            self.recording = false;
        }
        let cmds = [self.cmd];
        let submit = [vk::SubmitInfo::default().command_buffers(&cmds)];
        {
            let queue = self.ctx.queue();
            // SAFETY: the queue is externally synchronised by its mutex; the fence is unsignaled.
            unsafe { device.queue_submit(*queue, &submit, self.fence) }.vk_ctx("vkQueueSubmit")?;
        }
        self.in_flight = true;
        self.ctx.reuse.count_submission();
        let timeout = self.ctx.fence_timeout;
        // SAFETY: waiting on our own fence.
        let waited =
            unsafe { device.wait_for_fences(&[self.fence], true, timeout.as_nanos().min(u64::MAX as u128) as u64) };
        match waited {
            Ok(()) => {}
            Err(vk::Result::TIMEOUT) => {
                // The work is still in flight: the context keeps this recorder's objects until
                // its fence signals, and leaks every buffer and pipeline dropped before then.
                self.ctx.defer_timed_out(super::context::PendingSubmission {
                    fence: std::mem::replace(&mut self.fence, vk::Fence::null()),
                    pool: std::mem::replace(&mut self.pool, vk::CommandPool::null()),
                    query_pool: std::mem::replace(&mut self.query_pool, vk::QueryPool::null()),
                    descriptor_pools: std::mem::take(&mut self.descriptor_pools),
                });
                self.pools_used = 0;
                self.in_flight = false; // nothing of it is left here
                return Err(Error::Timeout(timeout));
            }
            Err(r) => return Err(Error::vk("vkWaitForFences", r)),
        }
        self.in_flight = false;
        // SAFETY: the fence is signaled and owned by us.
        unsafe { device.reset_fences(&[self.fence]) }.vk_ctx("vkResetFences")?;
        self.ctx.check_validation()?;
        self.read_timestamps()
    }

    fn read_timestamps(&self) -> Result<Timings> {
        if self.labels.is_empty() || self.query_pool == vk::QueryPool::null() {
            return Ok(Timings::default());
        }
        let mut raw = vec![0u64; self.labels.len()];
        // SAFETY: the submission finished; queries 0..len were written.
        unsafe {
            self.ctx.device.get_query_pool_results(
                self.query_pool,
                0,
                &mut raw,
                vk::QueryResultFlags::TYPE_64 | vk::QueryResultFlags::WAIT,
            )
        }
        .vk_ctx("vkGetQueryPoolResults")?;
        let bits = self.ctx.info().timestamp_valid_bits;
        let mask = if bits >= 64 { u64::MAX } else { (1u64 << bits) - 1 };
        let period = self.ctx.info().timestamp_period_ns as f64;
        let t0 = raw[0] & mask;
        let stamps = self
            .labels
            .iter()
            .zip(&raw)
            .map(|(l, t)| (l.clone(), ((t & mask).wrapping_sub(t0) & mask) as f64 * period))
            .collect();
        Ok(Timings { stamps })
    }
}

impl Drop for Recorder<'_> {
    fn drop(&mut self) {
        let device = &self.ctx.device;
        if !self.external && !self.in_flight && self.fence != vk::Fence::null() {
            // Back to the context for the next recorder: command buffer and descriptor pools
            // reset (the query pool is reset when the next recording begins; the fence is
            // unsignaled: reset after every wait, or never submitted).
            // SAFETY: nothing of this recorder is pending (never submitted, or waited for).
            let reset = unsafe {
                device.reset_command_pool(self.pool, vk::CommandPoolResetFlags::empty()).and_then(|()| {
                    self.descriptor_pools[..self.pools_used]
                        .iter()
                        .try_for_each(|p| device.reset_descriptor_pool(*p, vk::DescriptorPoolResetFlags::empty()))
                })
            };
            if reset.is_ok() {
                let slot = super::reuse::SubmitSlot {
                    pool: std::mem::replace(&mut self.pool, vk::CommandPool::null()),
                    cmd: std::mem::replace(&mut self.cmd, vk::CommandBuffer::null()),
                    fence: std::mem::replace(&mut self.fence, vk::Fence::null()),
                    query_pool: std::mem::replace(&mut self.query_pool, vk::QueryPool::null()),
                    descriptor_pools: std::mem::take(&mut self.descriptor_pools),
                };
                if let Some(back) = self.ctx.reuse.put_slot(slot) {
                    (self.pool, self.fence, self.query_pool, self.descriptor_pools) =
                        (back.pool, back.fence, back.query_pool, back.descriptor_pools);
                }
            }
        }
        // SAFETY: every submission was waited for (or its objects leaked on timeout), so none
        // of these objects is in use. Null handles are ignored by Vulkan.
        unsafe {
            for p in self.descriptor_pools.drain(..) {
                device.destroy_descriptor_pool(p, None);
            }
            device.destroy_query_pool(self.query_pool, None);
            device.destroy_fence(self.fence, None);
            device.destroy_command_pool(self.pool, None);
        }
    }
}
