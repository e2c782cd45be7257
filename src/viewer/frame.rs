//! One frame of the viewer, recorded as an embedding renderer records vksplat into its own
//! frame: the application's command buffer ([`Recorder::for_command_buffer`]) gets
//! `Renderer::record_frame` (project … blend into the colour buffer), the present pass
//! (colour → 8-bit texels) and the application's own copy of the texels into the acquired
//! swapchain image; the submission waits on the acquire semaphore and signals the semaphore the
//! present waits on, and a fence tells the host when the frame's buffers may be reused.
//!
//! One frame is in flight at a time: the renderer's per-frame buffers (projection, sort, tile
//! ranges) are single, so the host waits for the frame before it prepares the next one.

use std::sync::Arc;

use ash::vk;

use super::swapchain::Swapchain;
use crate::camera::Camera;
use crate::error::{Error, Result, VkResultExt};
use crate::kernels::PresentPack;
use crate::render::{FrameStatus, GpuScene, RenderOptions, Renderer};
use crate::vk::{Buffer, Context, Memory, Recorder};

/// The application's own frame objects: command pool and buffer, fence, semaphores.
pub(crate) struct FrameSync {
    device: ash::Device,
    pool: vk::CommandPool,
    pub(crate) cmd: vk::CommandBuffer,
    pub(crate) done: vk::Fence,
    pub(crate) acquired: vk::Semaphore,
    /// One per swapchain image: a present may still wait on the previous one of its image.
    pub(crate) rendered: Vec<vk::Semaphore>,
}

impl FrameSync {
    pub(crate) fn new(device: &ash::Device, family: u32, images: usize) -> Result<Self> {
        let mut s = Self {
            device: device.clone(),
            pool: vk::CommandPool::null(),
            cmd: vk::CommandBuffer::null(),
            done: vk::Fence::null(),
            acquired: vk::Semaphore::null(),
            rendered: Vec::new(),
        };
        // SAFETY (block): plain object creation on a live device; `s`'s Drop destroys what was
        // made if a step fails.
        unsafe {
            s.pool = device
                .create_command_pool(
                    &vk::CommandPoolCreateInfo::default()
                        .queue_family_index(family)
                        .flags(vk::CommandPoolCreateFlags::RESET_COMMAND_BUFFER),
                    None,
                )
                .vk_ctx("vkCreateCommandPool")?;
            s.cmd = device
                .allocate_command_buffers(
                    &vk::CommandBufferAllocateInfo::default()
                        .command_pool(s.pool)
                        .level(vk::CommandBufferLevel::PRIMARY)
                        .command_buffer_count(1),
                )
                .vk_ctx("vkAllocateCommandBuffers")?[0];
            s.done = device.create_fence(&vk::FenceCreateInfo::default(), None).vk_ctx("vkCreateFence")?;
            s.acquired =
                device.create_semaphore(&vk::SemaphoreCreateInfo::default(), None).vk_ctx("vkCreateSemaphore")?;
        }
        s.resize_rendered(images)?;
        Ok(s)
    }

    /// One `rendered` semaphore per swapchain image (after a swapchain change; the device is idle).
    pub(crate) fn resize_rendered(&mut self, images: usize) -> Result<()> {
        // SAFETY: the device is idle (callers wait), so no semaphore is pending.
        unsafe {
            for s in self.rendered.drain(..) {
                self.device.destroy_semaphore(s, None);
            }
            for _ in 0..images {
                let s = self
                    .device
                    .create_semaphore(&vk::SemaphoreCreateInfo::default(), None)
                    .vk_ctx("vkCreateSemaphore")?;
                self.rendered.push(s);
            }
        }
        Ok(())
    }
}

impl Drop for FrameSync {
    fn drop(&mut self) {
        // SAFETY: the viewer waits for the device to be idle before dropping; null handles are
        // ignored.
        unsafe {
            for s in self.rendered.drain(..) {
                self.device.destroy_semaphore(s, None);
            }
            self.device.destroy_semaphore(self.acquired, None);
            self.device.destroy_fence(self.done, None);
            self.device.destroy_command_pool(self.pool, None);
        }
    }
}

/// vksplat's side of the viewer: the scene on the GPU, the renderer, the present pass and the
/// frame's buffers. Field order is drop order; the context goes last.
pub(crate) struct FrameGpu {
    pub(crate) scene: GpuScene,
    pub(crate) renderer: Renderer,
    pack: PresentPack,
    color: Option<Buffer>,
    texels: Option<Buffer>,
    pub(crate) options: RenderOptions,
    /// Intersections the next frame has room for.
    pub(crate) capacity: u32,
    size: (u32, u32),
    pub(crate) ctx: Arc<Context>,
}

/// What one drawn frame found.
pub(crate) struct Drawn {
    pub(crate) status: FrameStatus,
    /// GPU time of the frame's passes (None without timestamps).
    pub(crate) gpu_ms: Option<f64>,
    /// The image as shown, 8-bit RGB rows top to bottom (when asked for and `overflowed` is false).
    pub(crate) screenshot: Option<Vec<u8>>,
}

/// Smallest intersection capacity; the capacity follows the last frame's count with headroom.
const MIN_CAPACITY: u32 = 1 << 16;

impl FrameGpu {
    pub(crate) fn new(ctx: Arc<Context>, scene: GpuScene, options: RenderOptions) -> Result<Self> {
        let renderer = Renderer::new(&ctx)?;
        let pack = PresentPack::new(&ctx)?;
        let capacity = (u64::from(scene.len()) * 4).clamp(MIN_CAPACITY as u64, 1 << 24) as u32;
        Ok(Self { scene, renderer, pack, color: None, texels: None, options, capacity, size: (0, 0), ctx })
    }

    fn ensure_size(&mut self, width: u32, height: u32) -> Result<()> {
        if self.size != (width, height) || self.color.is_none() {
            let pixels = width as usize * height as usize;
            self.color = None;
            self.texels = None;
            self.color = Some(Buffer::with_len::<f32>(&self.ctx, "view colour", 3 * pixels)?);
            self.texels = Some(Buffer::with_len::<u32>(&self.ctx, "view texels", pixels)?);
            self.size = (width, height);
        }
        Ok(())
    }

    /// Next capacity after a frame with `needed` intersections: grow past it on overflow, and
    /// shrink when far above it (the tile sort runs over the whole capacity).
    pub(crate) fn follow(&mut self, needed: u32) {
        let target = (u64::from(needed) * 5 / 4).max(u64::from(MIN_CAPACITY)).min(u64::from(u32::MAX)) as u32;
        if needed > self.capacity || self.capacity / 4 > target {
            self.capacity = target;
        }
    }
}

/// Records and submits one frame of `camera` into swapchain image `index` and waits for it.
/// `screenshot`: also copy the image back.
#[allow(clippy::too_many_arguments)]
pub(crate) fn draw(
    device: &ash::Device,
    sync: &FrameSync,
    swapchain: &Swapchain,
    gpu: &mut FrameGpu,
    camera: &Camera,
    index: u32,
    screenshot: bool,
) -> Result<(Drawn, bool)> {
    let (width, height) = (swapchain.extent.width, swapchain.extent.height);
    gpu.ensure_size(width, height)?;
    let plan = gpu.renderer.prepare_frame(&gpu.scene, camera, &gpu.options, gpu.capacity)?;
    let readback = if screenshot && swapchain.readable {
        Some(Buffer::new(&gpu.ctx, "screenshot", u64::from(width) * u64::from(height) * 4, Memory::Download)?)
    } else if screenshot {
        return Err(Error::Window("the surface's images cannot be read back (no TRANSFER_SRC usage)".into()));
    } else {
        None
    };
    let image = swapchain.images[index as usize];
    let (color, texels) = (gpu.color.as_ref().expect("sized"), gpu.texels.as_ref().expect("sized"));
    // SAFETY: not pending (the previous frame was waited for); the pool allows resets.
    unsafe {
        device.reset_command_buffer(sync.cmd, vk::CommandBufferResetFlags::empty()).vk_ctx("vkResetCommandBuffer")?;
        device
            .begin_command_buffer(
                sync.cmd,
                &vk::CommandBufferBeginInfo::default().flags(vk::CommandBufferUsageFlags::ONE_TIME_SUBMIT),
            )
            .vk_ctx("vkBeginCommandBuffer")?;
    }
    // SAFETY: `sync.cmd` is this device's, of the context's queue family, recording; the
    // submission below is waited for before `rec` is dropped and before any buffer it used is
    // touched by the host or dropped.
    let mut rec = unsafe { Recorder::for_command_buffer(&gpu.ctx, sync.cmd) }?;
    rec.timestamp("frame start")?;
    gpu.renderer.record_frame(&mut rec, &gpu.scene, &plan, color, None)?;
    gpu.pack.record(&mut rec, color, texels, width * height, swapchain.order)?;
    rec.timestamp("frame end")?;
    rec.barrier_after()?;
    record_copy_to_image(device, sync.cmd, texels, image, width, height, readback.as_ref());
    // SAFETY: ending our own recording.
    unsafe { device.end_command_buffer(sync.cmd) }.vk_ctx("vkEndCommandBuffer")?;

    let (cmds, waits, stages, signals) =
        ([sync.cmd], [sync.acquired], [vk::PipelineStageFlags::TRANSFER], [sync.rendered[index as usize]]);
    let submit = [vk::SubmitInfo::default()
        .command_buffers(&cmds)
        .wait_semaphores(&waits)
        .wait_dst_stage_mask(&stages)
        .signal_semaphores(&signals)];
    let presented = {
        let queue = gpu.ctx.queue();
        // SAFETY: the queue is ours and locked; the fence is unsignalled; every array outlives the call.
        unsafe { device.queue_submit(*queue, &submit, sync.done) }.vk_ctx("vkQueueSubmit")?;
        swapchain.present(*queue, index, signals[0])?
    };
    let timeout = gpu.ctx.fence_timeout;
    // SAFETY: our fence, submitted above.
    match unsafe { device.wait_for_fences(&[sync.done], true, timeout.as_nanos().min(u64::MAX as u128) as u64) } {
        Ok(()) => {}
        // The frame's buffers may still be in use: leaking is the safe way out.
        Err(vk::Result::TIMEOUT) => {
            std::mem::forget(rec);
            std::mem::forget(readback);
            return Err(Error::Timeout(timeout));
        }
        Err(e) => return Err(Error::vk("vkWaitForFences", e)),
    }
    // SAFETY: signalled and ours.
    unsafe { device.reset_fences(&[sync.done]) }.vk_ctx("vkResetFences")?;
    let status = gpu.renderer.frame_status(&plan)?;
    let timings = rec.timings()?;
    drop(rec);
    let gpu_ms = timings.between("frame start", "frame end").map(|ns| ns / 1e6);
    let shot = match readback {
        Some(buf) if !status.overflowed => Some(rgb_rows(buf.mapped()?, swapchain.order)),
        _ => None,
    };
    gpu.follow(status.num_intersections);
    Ok((Drawn { status, gpu_ms, screenshot: shot }, presented))
}

/// 8-bit RGB from the image's packed texels.
fn rgb_rows(texels: &[u8], order: crate::kernels::TexelOrder) -> Vec<u8> {
    texels
        .chunks_exact(4)
        .flat_map(|t| if order == crate::kernels::TexelOrder::Bgra { [t[2], t[1], t[0]] } else { [t[0], t[1], t[2]] })
        .collect()
}

/// The application's own commands after vksplat's: the texels into the swapchain image
/// (UNDEFINED → TRANSFER_DST → PRESENT_SRC; the whole image is overwritten, so its old content
/// need not be kept), and with `readback` the image back into that buffer for the host.
fn record_copy_to_image(
    device: &ash::Device,
    cmd: vk::CommandBuffer,
    texels: &Buffer,
    image: vk::Image,
    width: u32,
    height: u32,
    readback: Option<&Buffer>,
) {
    let range =
        vk::ImageSubresourceRange::default().aspect_mask(vk::ImageAspectFlags::COLOR).level_count(1).layer_count(1);
    let layers = vk::ImageSubresourceLayers::default().aspect_mask(vk::ImageAspectFlags::COLOR).layer_count(1);
    let region = [vk::BufferImageCopy::default().image_subresource(layers).image_extent(vk::Extent3D {
        width,
        height,
        depth: 1,
    })];
    let transition =
        |from: vk::ImageLayout, to: vk::ImageLayout, src_access: vk::AccessFlags, dst_access: vk::AccessFlags| {
            vk::ImageMemoryBarrier::default()
                .old_layout(from)
                .new_layout(to)
                .src_access_mask(src_access)
                .dst_access_mask(dst_access)
                .src_queue_family_index(vk::QUEUE_FAMILY_IGNORED)
                .dst_queue_family_index(vk::QUEUE_FAMILY_IGNORED)
                .image(image)
                .subresource_range(range)
        };
    let to_present = |from: vk::ImageLayout, src_access: vk::AccessFlags| {
        transition(from, vk::ImageLayout::PRESENT_SRC_KHR, src_access, vk::AccessFlags::empty())
    };
    let t = vk::PipelineStageFlags::TRANSFER;
    // SAFETY (block): recording the application's own command buffer; the image is the acquired
    // swapchain image (its acquire semaphore is waited on at the transfer stage), the buffers
    // live until the frame's fence is waited for.
    unsafe {
        let to_dst = transition(
            vk::ImageLayout::UNDEFINED,
            vk::ImageLayout::TRANSFER_DST_OPTIMAL,
            vk::AccessFlags::empty(),
            vk::AccessFlags::TRANSFER_WRITE,
        );
        device.cmd_pipeline_barrier(cmd, t, t, vk::DependencyFlags::empty(), &[], &[], &[to_dst]);
        device.cmd_copy_buffer_to_image(cmd, texels.raw(), image, vk::ImageLayout::TRANSFER_DST_OPTIMAL, &region);
        match readback {
            None => {
                let b = to_present(vk::ImageLayout::TRANSFER_DST_OPTIMAL, vk::AccessFlags::TRANSFER_WRITE);
                device.cmd_pipeline_barrier(
                    cmd,
                    t,
                    vk::PipelineStageFlags::BOTTOM_OF_PIPE,
                    vk::DependencyFlags::empty(),
                    &[],
                    &[],
                    &[b],
                );
            }
            Some(buf) => {
                let to_src = transition(
                    vk::ImageLayout::TRANSFER_DST_OPTIMAL,
                    vk::ImageLayout::TRANSFER_SRC_OPTIMAL,
                    vk::AccessFlags::TRANSFER_WRITE,
                    vk::AccessFlags::TRANSFER_READ,
                );
                device.cmd_pipeline_barrier(cmd, t, t, vk::DependencyFlags::empty(), &[], &[], &[to_src]);
                device.cmd_copy_image_to_buffer(cmd, image, vk::ImageLayout::TRANSFER_SRC_OPTIMAL, buf.raw(), &region);
                let host = vk::MemoryBarrier::default()
                    .src_access_mask(vk::AccessFlags::TRANSFER_WRITE)
                    .dst_access_mask(vk::AccessFlags::HOST_READ);
                let b = to_present(vk::ImageLayout::TRANSFER_SRC_OPTIMAL, vk::AccessFlags::empty());
                device.cmd_pipeline_barrier(
                    cmd,
                    t,
                    vk::PipelineStageFlags::HOST | vk::PipelineStageFlags::BOTTOM_OF_PIPE,
                    vk::DependencyFlags::empty(),
                    &[host],
                    &[],
                    &[b],
                );
            }
        }
    }
}
