//! `Swapchain`: the window's images, (re)created at the window's size. The viewer writes them
//! with a buffer-to-image copy (so it needs only `TRANSFER_DST`, which every surface offers,
//! not storage-image support) in an 8-bit RGBA or BGRA format; `TRANSFER_SRC` is asked for
//! where offered, for screenshots.

use ash::vk;

use super::device::WindowDevice;
use crate::error::{Error, Result, VkResultExt};
use crate::kernels::TexelOrder;

/// Formats the present pass writes, best first (UNORM and SRGB take the same bytes: a copy
/// does not convert).
const FORMATS: [(vk::Format, TexelOrder); 4] = [
    (vk::Format::B8G8R8A8_UNORM, TexelOrder::Bgra),
    (vk::Format::R8G8B8A8_UNORM, TexelOrder::Rgba),
    (vk::Format::B8G8R8A8_SRGB, TexelOrder::Bgra),
    (vk::Format::R8G8B8A8_SRGB, TexelOrder::Rgba),
];

pub(crate) struct Swapchain {
    loader: ash::khr::swapchain::Device,
    pub(crate) swapchain: vk::SwapchainKHR,
    pub(crate) images: Vec<vk::Image>,
    pub(crate) order: TexelOrder,
    pub(crate) extent: vk::Extent2D,
    /// The images can be copied from (screenshots).
    pub(crate) readable: bool,
}

impl Swapchain {
    /// A swapchain for `dev`'s surface at `width` x `height` (the surface's own extent where it
    /// dictates one), replacing `old` (destroyed here) if given. `vsync`: FIFO; else MAILBOX or
    /// IMMEDIATE where offered.
    pub(crate) fn new(
        dev: &WindowDevice,
        width: u32,
        height: u32,
        vsync: bool,
        old: Option<Swapchain>,
    ) -> Result<Self> {
        let (sl, pd, surface) = (&dev.surface_loader, dev.physical, dev.surface);
        // SAFETY (block): plain surface queries on live handles.
        let (caps, formats, modes) = unsafe {
            (
                sl.get_physical_device_surface_capabilities(pd, surface)
                    .vk_ctx("vkGetPhysicalDeviceSurfaceCapabilitiesKHR")?,
                sl.get_physical_device_surface_formats(pd, surface).vk_ctx("vkGetPhysicalDeviceSurfaceFormatsKHR")?,
                sl.get_physical_device_surface_present_modes(pd, surface)
                    .vk_ctx("vkGetPhysicalDeviceSurfacePresentModesKHR")?,
            )
        };
        let (format, order) = FORMATS
            .iter()
            .find_map(|&(f, o)| {
                formats
                    .iter()
                    .find(|s| s.format == f && s.color_space == vk::ColorSpaceKHR::SRGB_NONLINEAR)
                    .map(|s| (*s, o))
            })
            .ok_or_else(|| {
                Error::Window(format!(
                    "the surface offers none of the 8-bit RGBA/BGRA formats the viewer writes (it offers {:?})",
                    formats.iter().map(|f| f.format).collect::<Vec<_>>()
                ))
            })?;
        if !caps.supported_usage_flags.contains(vk::ImageUsageFlags::TRANSFER_DST) {
            return Err(Error::Window("the surface's images cannot be copied into (no TRANSFER_DST usage)".into()));
        }
        let readable = caps.supported_usage_flags.contains(vk::ImageUsageFlags::TRANSFER_SRC);
        let extent = if caps.current_extent.width != u32::MAX {
            caps.current_extent
        } else {
            vk::Extent2D {
                width: width.clamp(caps.min_image_extent.width, caps.max_image_extent.width),
                height: height.clamp(caps.min_image_extent.height, caps.max_image_extent.height),
            }
        };
        let mut count = caps.min_image_count + 1;
        if caps.max_image_count > 0 {
            count = count.min(caps.max_image_count);
        }
        let mode = if vsync {
            vk::PresentModeKHR::FIFO
        } else {
            [vk::PresentModeKHR::MAILBOX, vk::PresentModeKHR::IMMEDIATE]
                .into_iter()
                .find(|m| modes.contains(m))
                .unwrap_or(vk::PresentModeKHR::FIFO)
        };
        let alpha = [vk::CompositeAlphaFlagsKHR::OPAQUE, vk::CompositeAlphaFlagsKHR::INHERIT]
            .into_iter()
            .find(|a| caps.supported_composite_alpha.contains(*a))
            .unwrap_or(vk::CompositeAlphaFlagsKHR::from_raw(caps.supported_composite_alpha.as_raw() & 0xf));
        let mut usage = vk::ImageUsageFlags::TRANSFER_DST;
        if readable {
            usage |= vk::ImageUsageFlags::TRANSFER_SRC;
        }
        let loader = ash::khr::swapchain::Device::new(&dev.instance, &dev.device);
        let create = vk::SwapchainCreateInfoKHR::default()
            .surface(surface)
            .min_image_count(count)
            .image_format(format.format)
            .image_color_space(format.color_space)
            .image_extent(extent)
            .image_array_layers(1)
            .image_usage(usage)
            .image_sharing_mode(vk::SharingMode::EXCLUSIVE)
            .pre_transform(caps.current_transform)
            .composite_alpha(alpha)
            .present_mode(mode)
            .clipped(true)
            .old_swapchain(old.as_ref().map_or(vk::SwapchainKHR::null(), |o| o.swapchain));
        // SAFETY: valid device and surface; `create` outlives the call.
        let swapchain = unsafe { loader.create_swapchain(&create, None) }.vk_ctx("vkCreateSwapchainKHR");
        drop(old); // retired either way
        let swapchain = swapchain?;
        // SAFETY: the swapchain was just created.
        let images = match unsafe { loader.get_swapchain_images(swapchain) } {
            Ok(images) => images,
            Err(e) => {
                // SAFETY: nothing uses the new swapchain yet.
                unsafe { loader.destroy_swapchain(swapchain, None) };
                return Err(Error::vk("vkGetSwapchainImagesKHR", e));
            }
        };
        Ok(Self { loader, swapchain, images, order, extent, readable })
    }

    /// The next image to draw into, signalling `ready` when it may be written; `None` when the
    /// swapchain no longer matches the surface (recreate it).
    pub(crate) fn acquire(&self, ready: vk::Semaphore, timeout_ns: u64) -> Result<Option<(u32, bool)>> {
        // SAFETY: live swapchain and semaphore; the semaphore has no pending signal (each
        // acquire is waited on by the frame's submission before the next one).
        match unsafe { self.loader.acquire_next_image(self.swapchain, timeout_ns, ready, vk::Fence::null()) } {
            Ok((index, suboptimal)) => Ok(Some((index, suboptimal))),
            Err(vk::Result::ERROR_OUT_OF_DATE_KHR) => Ok(None),
            Err(vk::Result::TIMEOUT | vk::Result::NOT_READY) => {
                Err(Error::Window("no swapchain image became available in time".into()))
            }
            Err(e) => Err(Error::vk("vkAcquireNextImageKHR", e)),
        }
    }

    /// Presents image `index` once `done` is signalled; `false` when the swapchain must be
    /// recreated (out of date or suboptimal).
    pub(crate) fn present(&self, queue: vk::Queue, index: u32, done: vk::Semaphore) -> Result<bool> {
        let (swapchains, indices, waits) = ([self.swapchain], [index], [done]);
        let info =
            vk::PresentInfoKHR::default().wait_semaphores(&waits).swapchains(&swapchains).image_indices(&indices);
        // SAFETY: the caller holds the queue's lock; everything `info` points to lives for the call.
        match unsafe { self.loader.queue_present(queue, &info) } {
            Ok(false) => Ok(true),
            Ok(true) | Err(vk::Result::ERROR_OUT_OF_DATE_KHR) => Ok(false),
            Err(e) => Err(Error::vk("vkQueuePresentKHR", e)),
        }
    }
}

impl Drop for Swapchain {
    fn drop(&mut self) {
        // SAFETY: the viewer waits for the device to be idle before dropping or replacing a
        // swapchain, so none of its images is in use.
        unsafe { self.loader.destroy_swapchain(self.swapchain, None) };
    }
}
