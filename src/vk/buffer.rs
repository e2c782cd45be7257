//! `Buffer`: a `VkBuffer` plus its gpu-allocator memory, freed on drop. Device-local buffers
//! are filled and read through a staging copy; host-visible ones are mapped.

use std::sync::Arc;

use ash::vk;
use gpu_allocator::vulkan::{Allocation, AllocationCreateDesc, AllocationScheme};
use gpu_allocator::MemoryLocation;

use super::{Context, Recorder};
use crate::error::{Error, Result, VkResultExt};

/// Where a buffer lives. `Device` is what passes read and write; `Upload`/`Download` are
/// mapped host memory for staging and for small readbacks.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Memory {
    Device,
    Upload,
    Download,
}

pub struct Buffer {
    ctx: Arc<Context>,
    raw: vk::Buffer,
    allocation: Option<Allocation>,
    /// The VkBuffer is this Buffer's to destroy (false: the application's, [`Buffer::from_external`]).
    owned: bool,
    /// Requested size in bytes (the VkBuffer is at least 4 bytes, Vulkan forbids 0).
    size: u64,
    memory: Memory,
    name: String,
    /// A pooled staging buffer ([`Buffer::staging`]): the VkBuffer's real size, and its drop
    /// hands the buffer and its memory back to the context (`vk::reuse`) instead of freeing.
    staging_block: Option<u64>,
}

/// Allocations above this size get their own `VkDeviceMemory`, so one huge buffer does not
/// pin a 256 MiB block of the allocator forever.
const DEDICATED_ABOVE: u64 = 32 << 20;

impl Buffer {
    pub fn new(ctx: &Arc<Context>, name: &str, size: u64, memory: Memory) -> Result<Self> {
        let mut usage = vk::BufferUsageFlags::STORAGE_BUFFER
            | vk::BufferUsageFlags::TRANSFER_SRC
            | vk::BufferUsageFlags::TRANSFER_DST;
        if ctx.info().buffer_device_address {
            // Wide passes reach buffers over the storage-buffer range through addresses (vk::wide).
            usage |= vk::BufferUsageFlags::SHADER_DEVICE_ADDRESS;
        }
        let info =
            vk::BufferCreateInfo::default().size(size.max(4)).usage(usage).sharing_mode(vk::SharingMode::EXCLUSIVE);
        let device = &ctx.device;
        // SAFETY: valid device and create info.
        let raw = unsafe { device.create_buffer(&info, None) }.vk_ctx("vkCreateBuffer")?;
        // SAFETY: `raw` was just created on this device.
        let requirements = unsafe { device.get_buffer_memory_requirements(raw) };
        let location = match memory {
            Memory::Device => MemoryLocation::GpuOnly,
            Memory::Upload => MemoryLocation::CpuToGpu,
            Memory::Download => MemoryLocation::GpuToCpu,
        };
        let scheme = if requirements.size > DEDICATED_ABOVE {
            AllocationScheme::DedicatedBuffer(raw)
        } else {
            AllocationScheme::GpuAllocatorManaged
        };
        let allocation = ctx.allocator().allocate(&AllocationCreateDesc {
            name,
            requirements,
            location,
            linear: true,
            allocation_scheme: scheme,
        });
        let allocation = match allocation {
            Ok(a) => a,
            Err(e) => {
                // SAFETY: the buffer has no memory bound and is not in use.
                unsafe { device.destroy_buffer(raw, None) };
                return Err(match e {
                    gpu_allocator::AllocationError::OutOfMemory => {
                        Error::OutOfMemory(format!("buffer {name:?} of {size} bytes"))
                    }
                    other => other.into(),
                });
            }
        };
        // SAFETY: memory comes from the allocator for these requirements; bound once.
        let bind = unsafe { device.bind_buffer_memory(raw, allocation.memory(), allocation.offset()) };
        if let Err(r) = bind {
            let _ = ctx.allocator().free(allocation);
            // SAFETY: not in use.
            unsafe { device.destroy_buffer(raw, None) };
            return Err(Error::vk("vkBindBufferMemory", r));
        }
        Ok(Self {
            ctx: ctx.clone(),
            raw,
            allocation: Some(allocation),
            owned: true,
            size,
            memory,
            name: name.to_string(),
            staging_block: None,
        })
    }

    /// A mapped staging buffer of `bytes` (`Upload` or `Download`) for a transfer: one the
    /// context kept from an earlier transfer when there is one of the right size class
    /// (powers of two from 4 KiB to 4 MiB), otherwise a new one, which goes back to the
    /// context when dropped. Its contents are undefined.
    pub(crate) fn staging(ctx: &Arc<Context>, bytes: u64, memory: Memory) -> Result<Self> {
        let name = match memory {
            Memory::Upload => "staging upload",
            _ => "staging download",
        };
        let Some(block) = super::reuse::staging_block_size(bytes) else {
            return Self::new(ctx, name, bytes, memory);
        };
        if let Some(b) = ctx.reuse.take_staging(block, memory) {
            return Ok(Self {
                ctx: ctx.clone(),
                raw: b.raw,
                allocation: Some(b.allocation),
                owned: true,
                size: bytes,
                memory,
                name: name.to_string(),
                staging_block: Some(block),
            });
        }
        ctx.reuse.count_staging_creation();
        let mut b = Self::new(ctx, name, block, memory)?;
        b.size = bytes;
        b.staging_block = Some(block);
        Ok(b)
    }

    /// Wraps the application's own device-local `raw` buffer of `size` bytes, so passes can read
    /// and write it in place (features predicted by a network, gradients an ML framework
    /// consumes): vksplat never frees it, maps it or changes its memory. `upload`/`download`
    /// work through staging copies as for any device buffer.
    ///
    /// # Safety
    /// `raw` must be a valid `VkBuffer` of `ctx`'s device (the application's, with
    /// [`Context::from_external`]), bound to memory, at least `size` bytes, created with
    /// `STORAGE_BUFFER | TRANSFER_SRC | TRANSFER_DST` usage (and `SHADER_DEVICE_ADDRESS` when
    /// the context was made with `buffer_device_address_enabled`), and it must outlive this
    /// `Buffer` and every submission that uses it.
    pub unsafe fn from_external(ctx: &Arc<Context>, raw: vk::Buffer, size: u64, name: &str) -> Result<Self> {
        if raw == vk::Buffer::null() || size == 0 || !size.is_multiple_of(4) {
            return Err(Error::InvalidArgument(format!(
                "external buffer {name:?}: a null handle or a size of {size} bytes (a positive multiple of 4 expected)"
            )));
        }
        Ok(Self {
            ctx: ctx.clone(),
            raw,
            allocation: None,
            owned: false,
            size,
            memory: Memory::Device,
            name: name.to_string(),
            staging_block: None,
        })
    }

    /// A device buffer holding `data`.
    pub fn from_slice<T: bytemuck::Pod>(ctx: &Arc<Context>, name: &str, data: &[T]) -> Result<Self> {
        let bytes: &[u8] = bytemuck::cast_slice(data);
        let b = Self::new(ctx, name, bytes.len() as u64, Memory::Device)?;
        b.upload(data)?;
        Ok(b)
    }

    /// A device buffer of `len` elements of `T` (contents undefined).
    pub fn with_len<T: bytemuck::Pod>(ctx: &Arc<Context>, name: &str, len: usize) -> Result<Self> {
        Self::new(ctx, name, (len * std::mem::size_of::<T>()) as u64, Memory::Device)
    }

    pub fn raw(&self) -> vk::Buffer {
        self.raw
    }
    pub fn size(&self) -> u64 {
        self.size
    }
    pub fn name(&self) -> &str {
        &self.name
    }
    pub fn memory(&self) -> Memory {
        self.memory
    }
    pub fn context(&self) -> &Arc<Context> {
        &self.ctx
    }
    /// The buffer's device address (`vkGetBufferDeviceAddress`), for passes that reach it
    /// through a pointer ([`super::wide`]); an error when the context has no buffer device
    /// addresses.
    pub fn device_address(&self) -> Result<u64> {
        if !self.ctx.info().buffer_device_address {
            return Err(Error::InvalidArgument(format!(
                "buffer {:?}: the device has no buffer device addresses (bufferDeviceAddress)",
                self.name
            )));
        }
        // SAFETY: a valid buffer of this device, created with SHADER_DEVICE_ADDRESS usage (ours
        // above; the application's by from_external's contract) on a device with the feature on.
        let address = unsafe {
            self.ctx.device.get_buffer_device_address(&vk::BufferDeviceAddressInfo::default().buffer(self.raw))
        };
        Ok(address)
    }

    /// Number of whole `T` elements that fit.
    pub fn len_of<T>(&self) -> usize {
        (self.size / std::mem::size_of::<T>() as u64) as usize
    }

    /// Mapped bytes of a host-visible buffer.
    pub fn mapped(&self) -> Result<&[u8]> {
        let a = self.allocation.as_ref().and_then(|a| a.mapped_slice());
        a.map(|s| &s[..self.size as usize])
            .ok_or_else(|| Error::InvalidArgument(format!("buffer {:?} is not host-visible", self.name)))
    }

    pub fn mapped_mut(&mut self) -> Result<&mut [u8]> {
        let size = self.size as usize;
        let name = &self.name;
        let a = self.allocation.as_mut().and_then(|a| a.mapped_slice_mut());
        a.map(|s| &mut s[..size]).ok_or_else(|| Error::InvalidArgument(format!("buffer {name:?} is not host-visible")))
    }

    /// Copies `data` to the start of the buffer (through a staging buffer, waits).
    pub fn upload<T: bytemuck::Pod>(&self, data: &[T]) -> Result<()> {
        let bytes: &[u8] = bytemuck::cast_slice(data);
        if bytes.len() as u64 > self.size {
            return Err(Error::InvalidArgument(format!(
                "upload of {} bytes into buffer {:?} of {} bytes",
                bytes.len(),
                self.name,
                self.size
            )));
        }
        if bytes.is_empty() {
            return Ok(());
        }
        let mut staging = Buffer::staging(&self.ctx, bytes.len() as u64, Memory::Upload)?;
        staging.mapped_mut()?.copy_from_slice(bytes);
        let mut rec = Recorder::new(&self.ctx)?;
        rec.copy(&staging, self, bytes.len() as u64)?;
        rec.submit_and_wait()?;
        Ok(())
    }

    /// Reads the first `len` elements of `T` back (through a staging buffer, waits).
    pub fn download<T: bytemuck::Pod>(&self, len: usize) -> Result<Vec<T>> {
        let bytes = (len * std::mem::size_of::<T>()) as u64;
        if bytes > self.size {
            return Err(Error::InvalidArgument(format!(
                "download of {bytes} bytes from buffer {:?} of {} bytes",
                self.name, self.size
            )));
        }
        if bytes == 0 {
            return Ok(Vec::new());
        }
        let staging = Buffer::staging(&self.ctx, bytes, Memory::Download)?;
        let mut rec = Recorder::new(&self.ctx)?;
        rec.copy(self, &staging, bytes)?;
        rec.submit_and_wait()?;
        let mapped = staging.mapped()?;
        let mut out = vec![T::zeroed(); len];
        bytemuck::cast_slice_mut::<T, u8>(&mut out).copy_from_slice(mapped);
        Ok(out)
    }

    /// Reads the whole buffer as `T`.
    pub fn download_all<T: bytemuck::Pod>(&self) -> Result<Vec<T>> {
        self.download(self.len_of::<T>())
    }
}

impl Drop for Buffer {
    fn drop(&mut self) {
        if !self.ctx.settled() {
            // A timed-out submission may still use it: leak the buffer and its memory.
            if let Some(a) = self.allocation.take() {
                std::mem::forget(a);
            }
            return;
        }
        // SAFETY: Recorders borrow buffers for their whole life and wait for their work (a
        // timed-out one is `settled` above), so no GPU work using this buffer is pending when it
        // drops; an external one is not ours.
        // A pooled staging buffer goes back to the context (only such a buffer: the allocation
        // of any other is freed below).
        if let (Some(size), true) = (self.staging_block, self.allocation.is_some()) {
            if let Some(allocation) = self.allocation.take() {
                let block = super::reuse::StagingBlock { raw: self.raw, allocation, size, memory: self.memory };
                match self.ctx.reuse.put_staging(block) {
                    None => return,
                    Some(back) => self.allocation = Some(back.allocation),
                }
            }
        }
        if self.owned {
            unsafe { self.ctx.device.destroy_buffer(self.raw, None) };
        }
        if let Some(a) = self.allocation.take() {
            let _ = self.ctx.allocator().free(a);
        }
    }
}

impl std::fmt::Debug for Buffer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Buffer({:?}, {} bytes, {:?})", self.name, self.size, self.memory)
    }
}
