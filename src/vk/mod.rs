//! The only module that touches raw `ash`. Small RAII types, each with one job:
//! [`Context`] (instance, device, queue, allocator), [`Buffer`], [`ComputePipeline`]
//! (reflected from SPIR-V), [`DeviceProfile`] (the kernel shapes, as data), [`Pass`] (a pipeline checked against a named bindings struct,
//! [`bindings!`](crate::bindings)) and [`Recorder`] (command recording, barriers, timestamps,
//! bounded waits). [`reflect`](mod@reflect) reads SPIR-V: bindings, push constants, struct
//! layouts ([`GpuStruct`]).

mod bindings;
mod buffer;
mod context;
mod debug;
mod pipeline;
mod profile;
mod recorder;
pub mod reflect;
mod reuse;
pub mod wide;

pub use bindings::{check_bindings, BindingLayout, Pass};
pub use buffer::{Buffer, Memory};
pub use context::{Context, ContextOptions, DeviceInfo, ExternalDevice};
#[cfg(feature = "viewer")]
pub(crate) use debug::DebugMessenger;
pub use pipeline::ComputePipeline;
pub(crate) use profile::{serial_sort_workgroup, tiled_scan_shared_bytes};
pub use profile::{
    DeviceProfile, ProfileOverride, ProfileValue, ScanVariant, SortVariant, MAX_FEATURE_CHUNK, MIN_BLEND_WORKGROUP,
};
pub use recorder::{Recorder, Timings, MAX_BINDINGS};
pub use reflect::{
    check_gpu_struct, check_spirv_structure, reflect, struct_layouts, BindingInfo, GpuStruct, Reflection, StructLayout,
};
pub use reuse::SubmissionCounters;
