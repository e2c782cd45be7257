//! The backward's public types: how gradients accumulate ([`BackwardMode`]), the loss
//! gradient w.r.t. the frame ([`PixelGradients`], [`HostPixelGradients`]), the gradients in the
//! scene's layout with the densification statistics ([`GpuGradients`]) and the screen-space
//! record lengths.

use std::sync::Arc;

use crate::error::Result;
use crate::render::gpu_scene::check_storage_range;
use crate::render::{GpuScene, MemoryReport, MemoryScale};
use crate::scene::GaussianScene;
use crate::shaders::records;
use crate::vk::{Buffer, Context, Recorder};

/// Floats per Gaussian in the screen-space gradient record
/// ([`Renderer::download_screen_gradients`](crate::render::Renderer::download_screen_gradients)): mean2d x, y (pixels), conic a, b, c (of
/// `power = −½(a dx² + c dy²) − b dx dy`), opacity, colour r, g, b, depth, absgrad x, y; the
/// offsets are [`records`]`::GAUSS_*`, generated from their definition in `glsl/lib/records.glsl`.
pub const SCREEN_GRADIENT_LEN: usize = records::GAUSS_LEN as usize;

/// Floats per surfel in the 2DGS screen-space gradient record
/// ([`Renderer::download_surfel_screen_gradients`](crate::render::Renderer::download_surfel_screen_gradients)): mean2d x, y (pixels; only the low-pass
/// fallback depends on it, as in diff-surfel-rasterization, whose densification signal it is),
/// normal x, y, z (camera frame, the facing-flipped normal), opacity, colour r, g, b, the
/// ray-splat transform rows Tu (3), Tv (3), Tw (3), absgrad x, y; offsets [`records`]`::SURFEL_*`.
pub const SURFEL_SCREEN_GRADIENT_LEN: usize = records::SURFEL_LEN as usize;

/// How per-Gaussian gradients are accumulated across pixels.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum BackwardMode {
    /// Float atomics where the device has `shaderBufferFloat32AtomicAdd`, else the CAS loop (on
    /// lavapipe, with the CPU-shaped blend backward, float atomics measured 2.4x faster than the
    /// CAS loop: benches/backward.rs).
    #[default]
    Auto,
    /// `GL_EXT_shader_atomic_float` adds (an error on a device without them).
    FloatAtomic,
    /// A compare-and-swap loop on the bits (any device).
    CasLoop,
    /// No atomics: per-intersection partials reduced per Gaussian in a fixed order, so two
    /// runs on the same device give bit-identical gradients. Slower, and needs
    /// 48 bytes per intersection.
    Deterministic,
}

/// Options of [`Renderer::backward`](crate::render::Renderer::backward).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct BackwardOptions {
    pub mode: BackwardMode,
}

/// The loss gradient w.r.t. the rendered frame, row-major like [`RenderOutputs`](crate::render::RenderOutputs): `rgb` holds
/// `3 · width · height` floats (interleaved), `depth` (w.r.t. the expected depth Σwz/Σw) and
/// `alpha` (w.r.t. 1 − T_final) `width · height` each. Surfel (2DGS) frames only: `normal`
/// (w.r.t. the rendered camera-frame normal Σwn, `3 · width · height` interleaved, the layout
/// of `kernels::SurfaceLoss`'s normal gradient), `distortion` and `median_depth` (w.r.t. the
/// median depth, `width · height` each: it flows to the median contributor's intersection
/// depth at that pixel; the choice of contributor is piecewise constant and has none).
#[derive(Clone, Copy)]
pub struct PixelGradients<'a> {
    pub rgb: &'a Buffer,
    pub depth: Option<&'a Buffer>,
    pub alpha: Option<&'a Buffer>,
    pub normal: Option<&'a Buffer>,
    pub distortion: Option<&'a Buffer>,
    pub median_depth: Option<&'a Buffer>,
}

impl<'a> PixelGradients<'a> {
    /// Only an RGB gradient.
    pub fn rgb(rgb: &'a Buffer) -> Self {
        Self { rgb, depth: None, alpha: None, normal: None, distortion: None, median_depth: None }
    }
}

/// [`PixelGradients`] on the host ([`Renderer::backward_host_with`](crate::render::Renderer::backward_host_with)), same layouts.
#[derive(Clone, Copy, Default)]
pub struct HostPixelGradients<'a> {
    pub rgb: &'a [f32],
    pub depth: Option<&'a [f32]>,
    pub alpha: Option<&'a [f32]>,
    pub normal: Option<&'a [f32]>,
    pub distortion: Option<&'a [f32]>,
    pub median_depth: Option<&'a [f32]>,
}

/// Gradients in the [`GpuScene`] layout (one buffer per attribute of the scene's schema:
/// `means [N×3]`, `log_scales [N×3]`, `quats [N×4]`, `opacity_logits [N]`, `sh [N×K×3]`, then
/// the extra attributes), overwritten by every [`Renderer::backward`](crate::render::Renderer::backward) (an extra attribute no
/// backward pass writes stays 0), and the densification accumulators, which `backward` adds to
/// until [`reset_accumulators`](Self::reset_accumulators): per Gaussian `grad2d_accum` (Σ over
/// steps of ‖dL/dmean2d‖), `absgrad_accum` (Σ ‖Σ_pixels |dL/dmean2d|‖), both in Inria's NDC
/// units (pixel gradient × (width/2, height/2)), `visible_count` (u32, steps in which the
/// Gaussian was visible) and `max_radii` (f32, the largest screen radius in pixels of those
/// steps: Inria's `max_radii2D`, for the max-screen-size pruning). `step_gate` (one u32, 0)
/// is the training step's gate: while it is nonzero the project backward (and with it the
/// accumulators) and the training step's Adam skip their work (`train::TrainStep` sets it
/// inside its one submission when the frame overflowed or the loss is not finite, and clears
/// it at the end of that submission).
pub struct GpuGradients {
    /// dL/d(each attribute), shaped like the scene.
    pub params: GpuScene,
    pub grad2d_accum: Buffer,
    pub absgrad_accum: Buffer,
    pub visible_count: Buffer,
    pub max_radii: Buffer,
    pub step_gate: Buffer,
}

impl GpuGradients {
    /// Gradient buffers shaped like `scene` (zero), accumulators zeroed.
    pub fn new(ctx: &Arc<Context>, scene: &GpuScene) -> Result<Self> {
        Self::from_params(ctx, GpuScene::zeros_like(ctx, scene)?)
    }

    /// Gradients written into `params`' buffers (one per attribute, the scene's layout: e.g. an
    /// application's own buffers wrapped with [`Buffer::from_external`] and
    /// [`GpuScene::from_buffers`]); only the densification accumulators are allocated (zeroed).
    pub fn from_params(ctx: &Arc<Context>, params: GpuScene) -> Result<Self> {
        let n = params.len() as usize;
        let b = |name: &str, words: usize| -> Result<Buffer> {
            check_storage_range(ctx, name, 4 * words as u64)?;
            Buffer::with_len::<f32>(ctx, name, words.max(1))
        };
        let grads = Self {
            params,
            grad2d_accum: b("grad2d_accum", n)?,
            absgrad_accum: b("absgrad_accum", n)?,
            visible_count: b("visible_count", n)?,
            max_radii: b("max_radii2d", n)?,
            step_gate: b("step gate", 1)?,
        };
        grads.reset_accumulators()?;
        Ok(grads)
    }

    pub fn len(&self) -> u32 {
        self.params.len()
    }

    pub fn is_empty(&self) -> bool {
        self.params.is_empty()
    }

    /// dL/dmeans.
    pub fn means(&self) -> &Buffer {
        self.params.means()
    }
    /// dL/dlog_scales.
    pub fn log_scales(&self) -> &Buffer {
        self.params.log_scales()
    }
    /// dL/dquats.
    pub fn quats(&self) -> &Buffer {
        self.params.quats()
    }
    /// dL/dopacity_logits.
    pub fn opacity_logits(&self) -> &Buffer {
        self.params.opacity_logits()
    }
    /// dL/dsh.
    pub fn sh(&self) -> &Buffer {
        self.params.sh()
    }
    /// dL/d(attribute `name`).
    pub fn attribute(&self, name: &str) -> Option<&Buffer> {
        self.params.attribute(name)
    }

    /// Zeroes the densification accumulators.
    pub fn reset_accumulators(&self) -> Result<()> {
        let mut rec = Recorder::new(self.grad2d_accum.context())?;
        for b in [&self.grad2d_accum, &self.absgrad_accum, &self.visible_count, &self.max_radii, &self.step_gate] {
            rec.fill(b, 0, None)?;
        }
        rec.submit_and_wait()?;
        Ok(())
    }

    /// The gradients, in a [`GaussianScene`]'s layout (each attribute holds dL/d that attribute).
    pub fn download(&self) -> Result<GaussianScene> {
        self.params.download()
    }

    /// `(grad2d_accum, absgrad_accum, visible_count)`.
    pub fn download_accumulators(&self) -> Result<(Vec<f32>, Vec<f32>, Vec<u32>)> {
        let n = self.len() as usize;
        Ok((self.grad2d_accum.download(n)?, self.absgrad_accum.download(n)?, self.visible_count.download(n)?))
    }

    /// `max_radii`: per Gaussian the largest screen radius (pixels) since the last reset.
    pub fn download_max_radii(&self) -> Result<Vec<f32>> {
        self.max_radii.download(self.len() as usize)
    }
}

impl GpuGradients {
    /// The gradient and densification-statistic buffers, from their sizes.
    pub fn memory_report(&self) -> MemoryReport {
        let mut r = self.params.memory_report("gradients");
        let cap = u64::from(self.len().max(1));
        for b in [&self.grad2d_accum, &self.absgrad_accum, &self.visible_count, &self.max_radii] {
            r.add(MemoryScale::Gaussian, format!("densification stats: {}", b.name()), b.size(), cap);
        }
        r
    }
}
