//! The only module that touches raw `ash`. Small RAII types, each with one job:
//! [`Context`] (instance, device, queue, allocator), [`Buffer`], [`ComputePipeline`]
//! (reflected from SPIR-V) and [`Recorder`] (command recording, barriers, timestamps,
//! bounded waits).

mod buffer;
mod context;
mod debug;
mod pipeline;
mod recorder;

pub use buffer::{Buffer, Memory};
pub use context::{Context, ContextOptions, DeviceInfo, ExternalDevice};
pub use pipeline::{check_spirv_structure, reflect, BindingInfo, ComputePipeline, Reflection};
pub use recorder::{Recorder, Timings};
