//! The one error type of the library: every Vulkan failure, allocation failure, timeout and
//! bad argument comes back as an `Error`, never as a panic.

use std::path::PathBuf;

use ash::vk;

#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("Vulkan loader not found or unusable: {0}")]
    Loader(String),
    #[error("{what} failed: {result}")]
    Vk { what: &'static str, result: vk::Result },
    #[error("device lost during {0} (driver crash or reset)")]
    DeviceLost(&'static str),
    #[error("out of GPU memory: {0}")]
    OutOfMemory(String),
    #[error("GPU allocation failed: {0}")]
    Alloc(#[from] gpu_allocator::AllocationError),
    #[error("no suitable Vulkan device: {0}")]
    NoDevice(String),
    #[error("GPU work did not finish within {0:?} (hang or far too much work); the context should be dropped")]
    Timeout(std::time::Duration),
    #[error("Vulkan validation reported {} message(s):\n{}", .0.len(), .0.join("\n"))]
    Validation(Vec<String>),
    #[error("shader {name}: {reason}")]
    Shader { name: String, reason: String },
    #[error("invalid argument: {0}")]
    InvalidArgument(String),
    /// The viewer could not open or drive its window (no display, no surface, no swapchain).
    #[error("window: {0}")]
    Window(String),
    /// A file could not be opened, read or written.
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    /// A file was read but its contents are malformed or unsupported.
    #[error("{}: {reason}", path.display())]
    Format { path: PathBuf, reason: String },
}

pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    /// Maps a raw `vk::Result` into the right variant (memory exhaustion and device loss are
    /// distinguished so callers can react to them).
    pub fn vk(what: &'static str, result: vk::Result) -> Self {
        match result {
            vk::Result::ERROR_DEVICE_LOST => Error::DeviceLost(what),
            vk::Result::ERROR_OUT_OF_DEVICE_MEMORY | vk::Result::ERROR_OUT_OF_HOST_MEMORY => {
                Error::OutOfMemory(format!("{what}: {result}"))
            }
            _ => Error::Vk { what, result },
        }
    }
}

/// `result.vk_ctx("vkCreateX")` turns an ash result into ours.
pub(crate) trait VkResultExt<T> {
    fn vk_ctx(self, what: &'static str) -> Result<T>;
}

impl<T> VkResultExt<T> for std::result::Result<T, vk::Result> {
    fn vk_ctx(self, what: &'static str) -> Result<T> {
        self.map_err(|r| Error::vk(what, r))
    }
}
