//! Named, checked bindings. A pass's storage buffers are the fields of a struct declared with
//! [`bindings!`](crate::bindings): field order is the binding index, and each field carries the
//! GLSL block type name of its binding (`Means` in `buffer Means { float means[]; }`). A
//! [`Pass`] is a pipeline built for one such struct: building it compares every binding that
//! SPIR-V reflection finds with the struct's field at that index, by name, and refuses the
//! pass with an [`Error::Shader`] naming pass, binding, expected and found block when they
//! differ (a field whose binding the optimiser dropped is fine). [`Recorder::dispatch`]
//! then takes the struct, so a pass can only be dispatched with buffers for its own bindings.
//!
//! [`Recorder::dispatch`]: super::Recorder::dispatch

use std::marker::PhantomData;
use std::sync::{Arc, OnceLock};

use super::{reflect, BindingInfo, Buffer, ComputePipeline, Context};
use crate::error::{Error, Result};
use crate::shaders::Shader;

/// The binding layout of a pass, implemented by [`bindings!`](crate::bindings) on the struct's
/// `'static` instance, whose [`Buffers`](Self::Buffers) is the struct for any lifetime.
pub trait BindingLayout: 'static {
    /// The struct's name (error messages).
    const STRUCT: &'static str;
    /// `(field, GLSL block type name)` of each binding, in binding order.
    const FIELDS: &'static [(&'static str, &'static str)];
    /// The struct, borrowing its buffers for `'a`.
    type Buffers<'a>;
    /// The buffers in binding order.
    fn buffers<'a>(set: &Self::Buffers<'a>) -> Vec<&'a Buffer>;
}

/// Declares a pass's bindings struct: one `&Buffer` field per binding, in binding order, each
/// with the GLSL block type name that binding must have. The struct gets a lifetime parameter
/// and derives `Clone` and `Copy`; its `'static` instance implements [`BindingLayout`], so the
/// pass type is `Pass<Name<'static>>` and a dispatch takes a `Name<'_>` of borrowed buffers.
///
/// ```
/// vksplat::bindings! {
///     /// glsl/primitives/gather_u32.comp: `out_values[i] = values[indices[i]]`.
///     pub struct GatherBindings {
///         values: "Values",
///         indices: "Indices",
///         out_values: "OutValues",
///     }
/// }
/// type GatherPass = vksplat::vk::Pass<GatherBindings<'static>>;
/// ```
#[macro_export]
macro_rules! bindings {
    (
        $(#[$meta:meta])*
        $vis:vis struct $name:ident {
            $($(#[$fmeta:meta])* $field:ident : $block:literal),* $(,)?
        }
    ) => {
        $(#[$meta])*
        #[derive(Clone, Copy)]
        $vis struct $name<'a> {
            $($(#[$fmeta])* pub $field: &'a $crate::vk::Buffer,)*
        }
        impl $crate::vk::BindingLayout for $name<'static> {
            const STRUCT: &'static str = stringify!($name);
            const FIELDS: &'static [(&'static str, &'static str)] = &[$((stringify!($field), $block)),*];
            type Buffers<'a> = $name<'a>;
            fn buffers<'a>(set: &Self::Buffers<'a>) -> Vec<&'a $crate::vk::Buffer> {
                vec![$(set.$field),*]
            }
        }
    };
}

/// Checks reflected `bindings` of pass `pass` against the layout `L` (see the module docs).
pub fn check_bindings<L: BindingLayout>(pass: &str, bindings: &[BindingInfo]) -> Result<()> {
    let err = |reason: String| Error::Shader { name: pass.to_string(), reason };
    for b in bindings.iter().filter(|b| !super::wide::is_address_table(b)) {
        let Some((field, expected)) = L::FIELDS.get(b.binding as usize) else {
            return Err(err(format!(
                "binding {} (block \"{}\") has no field in {}, which has {} ({})",
                b.binding,
                b.name,
                L::STRUCT,
                L::FIELDS.len(),
                L::FIELDS.iter().map(|(f, _)| *f).collect::<Vec<_>>().join(", ")
            )));
        };
        if b.name != *expected {
            return Err(err(format!(
                "binding {}: {}.{field} expects block \"{expected}\", the SPIR-V has \"{}\"",
                b.binding,
                L::STRUCT,
                b.name
            )));
        }
    }
    Ok(())
}

/// A compute pipeline built for the bindings struct `L` (see the module docs).
pub struct Pass<L: BindingLayout> {
    pipeline: ComputePipeline,
    /// For a shader with a wide variant ([`super::wide`]): what builds it, and it once built.
    wide: Option<Box<WideVariant>>,
    _layout: PhantomData<fn() -> L>,
}

/// A pass's wide variant, built when a dispatch first needs it.
struct WideVariant {
    shader: Shader,
    spirv: &'static [u8],
    spec: Vec<(u32, u32)>,
    pipeline: OnceLock<ComputePipeline>,
}

impl<L: BindingLayout> Pass<L> {
    /// Builds the embedded `shader` with specialisation constants `spec` (ids from
    /// [`crate::shaders::spec`]) after checking its bindings against `L`.
    pub fn new(ctx: &Arc<Context>, shader: Shader, spec: &[(u32, u32)]) -> Result<Self> {
        reflect::check_spirv_structure(shader.name, shader.spirv)?;
        let refl = reflect::reflect(shader.name, shader.spirv)?;
        check_bindings::<L>(shader.name, &refl.bindings)?;
        Ok(Self {
            pipeline: ComputePipeline::embedded(ctx, shader, spec)?,
            wide: shader
                .wide
                .map(|spirv| Box::new(WideVariant { shader, spirv, spec: spec.to_vec(), pipeline: OnceLock::new() })),
            _layout: PhantomData,
        })
    }

    /// Wraps a pipeline built elsewhere (e.g. from the application's own SPIR-V with
    /// [`ComputePipeline::new`]) after checking its bindings against `L`.
    pub fn from_pipeline(pipeline: ComputePipeline) -> Result<Self> {
        check_bindings::<L>(pipeline.name(), pipeline.bindings())?;
        Ok(Self { pipeline, wide: None, _layout: PhantomData })
    }

    /// The pipeline a dispatch with `buffers` runs: the wide variant when the shader has one and
    /// [`super::wide`] wants it (built on first use, its bindings checked against `L`), else
    /// the pass's own.
    pub fn pipeline_for(&self, buffers: &[&Buffer]) -> Result<&ComputePipeline> {
        let Some(wide) = &self.wide else { return Ok(&self.pipeline) };
        if !super::wide::wanted(self.context(), buffers) {
            return Ok(&self.pipeline);
        }
        if let Some(p) = wide.pipeline.get() {
            return Ok(p);
        }
        let p = ComputePipeline::new(self.context(), wide.shader.name, wide.spirv, &wide.spec)?;
        check_bindings::<L>(wide.shader.name, p.bindings())?;
        // Another thread may have built it meanwhile: either copy is the same pipeline.
        let _ = wide.pipeline.set(p);
        Ok(wide.pipeline.get().unwrap_or(&self.pipeline))
    }

    pub fn pipeline(&self) -> &ComputePipeline {
        &self.pipeline
    }

    pub fn name(&self) -> &str {
        self.pipeline.name()
    }

    pub fn context(&self) -> &Arc<Context> {
        self.pipeline.context()
    }
}
