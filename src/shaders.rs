//! Every pass under `glsl/` as SPIR-V compiled by build.rs, one typed constant per pass
//! (`glsl/render/project.comp` → [`PROJECT`]), and the numbers the GLSL shares with Rust,
//! generated from their one definition in `glsl/lib/`: [`records`] (gradient record layouts)
//! and [`spec`] (specialisation-constant ids).

/// One embedded compute pass: its name (the file stem, unique across `glsl/`), its source path
/// under `glsl/`, its SPIR-V, and for a pass that includes `lib/wide.glsl` the SPIR-V of its
/// wide variant (built with `WIDE` defined; [`crate::vk::wide`]). Build a pipeline with
/// [`ComputePipeline::embedded`](crate::vk::ComputePipeline::embedded) or
/// [`Pass::new`](crate::vk::Pass::new).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shader {
    pub name: &'static str,
    pub path: &'static str,
    pub spirv: &'static [u8],
    pub wide: Option<&'static [u8]>,
}

include!(concat!(env!("OUT_DIR"), "/shaders.rs"));
