//! The GPU renderer: 3DGS and 2DGS (surfel) forward and backward, N-channel features.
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
//! Once a frame has been counted, the next ones are one submission: both halves recorded
//! together with an intersection capacity (the largest count of the last 64 frames and a
//! quarter, at least 1,024 more, `Renderer::next_capacity`; entries past
//! the real count are sentinel keys sorted behind every tile, Gaussian ids n), the count read
//! after the fence; a frame that overflowed is rendered again the two-submission way. The
//! images are the same bits ([`Renderer::set_single_submission`] turns it off).
//!
//! Modules, one job each:
//! - `frame`: the constants ([`TILE_SIZE`], [`LOW_PASS`], [`FRUSTUM_GUARD`]), [`RenderOptions`],
//!   what a frame is and its camera parameters (`frame_params`: the GLSL `FrameParams`);
//!   `buffers`: every per-frame buffer, grown as needed, and the view the passes borrow;
//!   `shapes`: the blends' workgroups, specialisation and alpha-box slot walks.
//! - `kind`: the splat kinds behind one interface (their data, and their project, blend, blend
//!   backward, project backward and feature passes with their bindings, `bindings`); every
//!   other stage is shared.
//! - `forward`: the shared forward stages around the kind's project and blend; `renderer`: the
//!   [`Renderer`] and its frame (one submission, or two with one readback).
//! - `outputs`: [`RenderOutputs`], [`GpuProjection`], [`SurfelFrameBuffers`] and their reads.
//! - `embed`: recording a frame into a caller's [`Recorder`](crate::vk::Recorder)
//!   ([`Renderer::prepare_frame`] + [`Renderer::record_frame`], with a caller-chosen
//!   intersection capacity instead of the readback; [`Renderer::frame_status`] reports the true
//!   count and any overflow after the submission).
//! - `backward`: [`Renderer::backward`] differentiates the last rendered frame: it turns
//!   dL/d(rgb, depth, alpha) (and, for 2DGS surfel frames, dL/d(normal, distortion, median
//!   depth)) into [`GpuGradients`] in the [`GpuScene`] layout; its own state and pipelines.
//! - `features`: N-channel feature blends over the frame's sort, forward and backward.
//! - `contributors`: [`Renderer::contributors`], the first K contributors of every pixel of
//!   the last frame and their weights (top-K contributor maps).
//! - `memory`: [`MemoryReport`].
//!
//! The semantics are exactly those of the f64 reference (`reference::render3dgs`, Inria's
//! diff-gaussian-rasterization); the tests compare every stage against it. 2DGS surfels
//! ([`GpuScene::kind`] = `SplatKind::Surfel2d`) swap the kind's passes and keep the rest:
//! `project_2dgs` (ray-splat transform into `transforms [N×9]`, camera-facing normal + opacity in
//! `conic_opacity`, the 3σ screen box) in place of `project`, and `blend_2dgs` (ray-splat
//! intersection; extra outputs normal, distortion, median contributor, final prefix sums) in
//! place of `blend`; semantics of `reference::render2dgs`.
//!
//! `render` depends on neither `io` nor `reference` (a unit test below holds it): images are
//! saved by `io::save_render`, and the reference converts GPU projections itself
//! (`reference::gaussians_from_gpu`, `reference::surfels_from_gpu`).

mod backward;
mod bindings;
mod buffers;
mod contributors;
mod embed;
mod features;
mod forward;
mod frame;
mod frame_params;
mod gpu_scene;
mod kind;
mod memory;
mod outputs;
mod renderer;
mod shapes;

pub use backward::{
    BackwardMode, BackwardOptions, BackwardPlan, BlendBackwardShape, GpuGradients, HostPixelGradients, PixelGradients,
    BACKWARD_STAGES, SCREEN_GRADIENT_LEN, SURFEL_SCREEN_GRADIENT_LEN,
};
pub use contributors::{ContributorMaps, MAX_CONTRIBUTORS, NO_CONTRIBUTOR};
pub use embed::{FramePlan, FrameStatus};
pub use features::{FeatureGradients, FeatureInput, MAX_FEATURE_CHANNELS};
pub use frame::{RenderOptions, FRUSTUM_GUARD, LOW_PASS, STAGES, TILE_SIZE};
pub use gpu_scene::GpuScene;
pub use memory::{MemoryEntry, MemoryReport, MemoryScale};
pub use outputs::{GpuProjection, RenderOutputs, SurfelFrameBuffers};
pub use renderer::Renderer;

#[cfg(test)]
mod layering {
    use std::path::{Path, PathBuf};

    /// The modules `render` must not use (it sits below them or beside them).
    const FORBIDDEN: [&str; 2] = ["io", "reference"];

    fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
        for entry in std::fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                rust_files(&path, out);
            } else if path.extension().is_some_and(|e| e == "rs") {
                out.push(path);
            }
        }
    }

    /// The code of `source` without comments (line, doc and block comments) and without the
    /// contents of string literals.
    fn code(source: &str) -> String {
        let mut out = String::new();
        let mut rest = source;
        while !rest.is_empty() {
            if let Some(after) = rest.strip_prefix("//") {
                rest = after.find('\n').map_or("", |i| &after[i..]);
            } else if let Some(after) = rest.strip_prefix("/*") {
                rest = after.find("*/").map_or("", |i| &after[i + 2..]);
            } else if let Some(after) = rest.strip_prefix("'\"'") {
                rest = after; // the quote character, not a string
            } else if let Some(after) = rest.strip_prefix('"') {
                let mut chars = after.char_indices();
                let mut end = after.len();
                while let Some((i, c)) = chars.next() {
                    match c {
                        '\\' => {
                            chars.next();
                        }
                        '"' => {
                            end = i + 1;
                            break;
                        }
                        _ => {}
                    }
                }
                out.push_str("\"\"");
                rest = &after[end..];
            } else {
                let c = rest.chars().next().unwrap_or(' ');
                out.push(c);
                rest = &rest[c.len_utf8()..];
            }
        }
        out
    }

    /// Every path `render`'s code names through `crate::` or `vksplat::` (a `use crate::{a, b::c}`
    /// group counts each of its top-level names), as the first segment after the root.
    fn crate_roots(code: &str) -> Vec<String> {
        let squeezed: String = code.split_whitespace().collect::<Vec<_>>().join("");
        let mut roots = Vec::new();
        for root in ["crate::", "vksplat::", "super::super::"] {
            let mut at = 0;
            while let Some(i) = squeezed[at..].find(root) {
                let start = at + i + root.len();
                let tail = &squeezed[start..];
                if let Some(group) = tail.strip_prefix('{') {
                    // Top-level names of the group: split at commas outside nested braces.
                    let mut depth = 0;
                    let mut name = String::new();
                    for c in group.chars() {
                        match c {
                            '{' => depth += 1,
                            '}' if depth == 0 => break,
                            '}' => depth -= 1,
                            ',' if depth == 0 => roots.push(std::mem::take(&mut name)),
                            _ if depth == 0 => name.push(c),
                            _ => {}
                        }
                    }
                    roots.push(name);
                } else {
                    roots.push(tail.chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect());
                }
                at = start;
            }
        }
        roots.into_iter().map(|r| r.split("::").next().unwrap_or("").to_string()).filter(|r| !r.is_empty()).collect()
    }

    /// `render` depends on neither `io` nor `reference`: no file under src/render names them.
    #[test]
    fn render_does_not_use_io_or_reference() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("src/render");
        let mut files = Vec::new();
        rust_files(&dir, &mut files);
        assert!(files.len() > 10, "found only {files:?}");
        let mut offences = Vec::new();
        for file in &files {
            let source = std::fs::read_to_string(file).unwrap();
            for root in crate_roots(&code(&source)) {
                if FORBIDDEN.contains(&root.as_str()) {
                    offences.push(format!("{}: uses crate::{root}", file.display()));
                }
            }
        }
        assert!(offences.is_empty(), "render must not depend on io or reference:\n{}", offences.join("\n"));
    }

    /// The scan sees the forms a use can take.
    #[test]
    fn the_scan_finds_every_form() {
        let src = "use crate::{camera::Camera, io::save_exr};\n// crate::reference in a comment\n\
                   let x = crate::reference::render(a);\nuse crate::{\n    error::Result,\n    reference,\n};";
        let roots = crate_roots(&code(src));
        assert_eq!(roots, ["camera", "io", "reference", "error", "reference"]);
        assert_eq!(crate_roots(&code("/* crate::io */ use crate::vk::Buffer; f(\"crate::io\\\"\");")), ["vk"]);
    }
}
