//! The GPU renderer: 3DGS forward and backward, 2DGS (surfel) forward.
//!
//! - [`GpuScene`]: a [`GaussianScene`](crate::scene::GaussianScene) uploaded into the raw SoA
//!   buffers of DESIGN (`means`, `log_scales`, `quats`, `opacity_logits`, `sh`).
//! - [`Renderer`]: owns the pipelines, the sort/scan/gather kernels and the per-frame buffers
//!   (sized from capacities, reused across frames, grown when too small), and renders a
//!   [`Camera`](crate::camera::Camera) view into [`RenderOutputs`].
//!
//! Frame pipeline (one GLSL pass per step, see each file's header):
//!
//! ```text
//! submission 1: project ─► sh_color (colour, last cull, depth keys) ─► stable radix sorts by
//!               the sub-ulp depth bits (16), then the f32 depth bits (32) ─► gather
//!               tiles_touched into depth order ─► exclusive scan (+ total)
//!   host: read the intersection count (the one readback of the frame), grow buffers
//! submission 2: emit_intersections ─► stable radix sort by tile id (ceil(log2 tiles) bits)
//!               ─► fill 0 + tile_ranges ─► blend (one workgroup per 16×16 tile) ─► copy out
//! ```
//!
//! Embedding: [`Renderer::prepare_frame`] + [`Renderer::record_frame`] record the same passes
//! into a caller's [`Recorder`](crate::vk::Recorder), writing colour (and depth) into caller
//! buffers, with a caller-chosen intersection capacity instead of the readback;
//! [`Renderer::frame_status`] reports the true count and any overflow after the submission.
//!
//! [`Renderer::backward`] (render/backward.rs) differentiates the last rendered frame: it
//! turns dL/d(rgb, depth, alpha) (and, for 2DGS surfel frames, dL/d(normal, distortion)) into
//! [`GpuGradients`] in the [`GpuScene`] layout.
//!
//! The semantics are exactly those of [`crate::reference::render3dgs`] (Inria's
//! diff-gaussian-rasterization); the tests compare every stage against it.
//!
//! 2DGS surfels ([`GpuScene::kind`] = `SplatKind::Surfel2d`) swap two passes and keep the rest:
//! `project_2dgs` (ray-splat transform into `transforms [N×9]`, camera-facing normal + opacity in
//! `conic_opacity`, the 3σ screen box) in place of `project`, and `blend_2dgs` (ray-splat
//! intersection; extra outputs normal, distortion, median contributor, final prefix sums) in
//! place of `blend`; semantics of [`crate::reference::render2dgs`]. The backward
//! covers both (`blend_2dgs_backward`, `project_2dgs_backward`).

mod bindings;
mod frame_params;
mod gpu_scene;
mod memory;
mod renderer;

pub use gpu_scene::GpuScene;
pub use memory::{MemoryEntry, MemoryReport, MemoryScale};
pub use renderer::{
    BackwardMode, BackwardOptions, BlendBackwardShape, FeatureGradients, FeatureInput, FramePlan, FrameStatus,
    GpuGradients, GpuProjection, HostPixelGradients, PixelGradients, RenderOptions, RenderOutputs, Renderer,
    SurfelFrameBuffers, BACKWARD_STAGES, MAX_FEATURE_CHANNELS, SCREEN_GRADIENT_LEN, STAGES, SURFEL_SCREEN_GRADIENT_LEN,
    TILE_SIZE,
};
