//! `GpuScene`: a scene's raw (pre-activation) parameters in device buffers, one buffer per
//! parameter (DESIGN's SoA layout, the layout gradients and Adam moments will share).

use std::sync::Arc;

use crate::attributes::{AttributeSpec, Schema};
use crate::error::{Error, Result};
use crate::kernels::check_len;
use crate::scene::{GaussianScene, SplatKind};
use crate::vk::{Buffer, Context};

/// The Gaussians of a [`GaussianScene`] on the GPU: one f32 buffer per attribute of its
/// [`Schema`] (DESIGN's SoA layout), in schema order: `means [N×3]`, `log_scales [N×3]`,
/// `quats [N×4]` (w, x, y, z), `opacity_logits [N]`, `sh [N×K×3]` (`[gaussian][coefficient][rgb]`,
/// K = (sh_degree + 1)²), then the extra attributes (`[N×width]` each).
/// [`kind`](Self::kind) says whether they are 3D Gaussians or 2DGS surfels (same buffers; a
/// surfel ignores the third log-scale); the renderer picks its project and blend passes by it.
/// Gradients and Adam moments use the same type and layout ([`zeros_like`](Self::zeros_like)).
pub struct GpuScene {
    schema: Schema,
    buffers: Vec<Buffer>,
    len: u32,
    kind: SplatKind,
}

/// Refuses a buffer the device cannot bind as one storage buffer, naming it.
pub(crate) fn check_storage_range(ctx: &Context, name: &str, bytes: u64) -> Result<()> {
    let max = u64::from(ctx.info().max_storage_buffer_range);
    if bytes > max {
        return Err(Error::InvalidArgument(format!(
            "buffer {name:?} would be {bytes} bytes ({:.1} MiB), over the device's maximum storage-buffer \
             range of {max} bytes ({:.1} MiB); render fewer Gaussians or a smaller image on this device",
            bytes as f64 / (1 << 20) as f64,
            max as f64 / (1 << 20) as f64
        )));
    }
    Ok(())
}

/// Refuses a buffer that passes with a wide variant (`vk::wide`) cannot bind either: over the
/// storage-buffer range on a device without buffer device addresses, or over the device's
/// largest buffer. Scene attributes, gradients and moments are checked so: their large
/// consumers (SH colour and backward, Adam, densification's gathers) have wide variants, and
/// a pass without one refuses an over-range buffer at dispatch, naming itself.
pub(crate) fn check_wide_range(ctx: &Context, name: &str, bytes: u64) -> Result<()> {
    if !ctx.info().buffer_device_address {
        return check_storage_range(ctx, name, bytes);
    }
    let max = crate::vk::wide::max_buffer_bytes(ctx);
    if bytes > max {
        return Err(Error::InvalidArgument(format!(
            "buffer {name:?} would be {bytes} bytes ({:.1} MiB), over the device's largest buffer of {max} bytes \
             ({:.1} MiB); train or render fewer Gaussians on this device",
            bytes as f64 / (1 << 20) as f64,
            max as f64 / (1 << 20) as f64
        )));
    }
    Ok(())
}

impl GpuScene {
    /// Validates `scene` (array lengths, SH degree, extra attributes) and uploads it. Values
    /// are not checked: non-finite Gaussians are culled by the renderer, as by the reference.
    pub fn upload(ctx: &Arc<Context>, scene: &GaussianScene) -> Result<Self> {
        scene.validate()?;
        let len = check_len("scene", scene.len())?;
        let schema = scene.schema();
        let values = scene.attribute_values();
        for (spec, data) in schema.attributes().iter().zip(&values) {
            check_wide_range(ctx, &spec.name, std::mem::size_of_val(*data) as u64)?;
        }
        let buffers = schema
            .attributes()
            .iter()
            .zip(values)
            .map(|(spec, data)| Buffer::from_slice(ctx, &spec.name, data))
            .collect::<Result<Vec<_>>>()?;
        Ok(Self { schema, buffers, len, kind: SplatKind::Gaussian3d })
    }

    /// [`upload`](Self::upload) as splats of `kind` (`Surfel2d`: 2DGS surfels).
    pub fn upload_as(ctx: &Arc<Context>, scene: &GaussianScene, kind: SplatKind) -> Result<Self> {
        Ok(Self::upload(ctx, scene)?.with_kind(kind))
    }

    /// The same buffers, rendered as `kind`.
    pub fn with_kind(mut self, kind: SplatKind) -> Self {
        self.kind = kind;
        self
    }

    /// 3D Gaussians or 2DGS surfels.
    pub fn kind(&self) -> SplatKind {
        self.kind
    }

    /// A scene of `len` Gaussians of `schema` with every float 0 (the layout of Adam moments
    /// and gradients, which mirror the parameters).
    /// One buffer per attribute of `schema` for `len` Gaussians, named `"{label} {attribute}"`,
    /// contents unset (for passes that write every row, e.g. densification's gather).
    pub fn buffer_set(ctx: &Arc<Context>, schema: &Schema, len: u32, label: &str) -> Result<Vec<Buffer>> {
        schema
            .attributes()
            .iter()
            .map(|spec| {
                let count = u64::from(len) * u64::from(spec.width);
                check_wide_range(ctx, &spec.name, count * 4)?;
                Buffer::with_len::<f32>(ctx, &format!("{label} {}", spec.name), count.max(1) as usize)
            })
            .collect()
    }

    pub fn zeros_with(ctx: &Arc<Context>, schema: &Schema, len: u32) -> Result<Self> {
        let buffers = schema
            .attributes()
            .iter()
            .map(|spec| {
                let count = u64::from(len) * u64::from(spec.width);
                check_wide_range(ctx, &spec.name, count * 4)?;
                let b = Buffer::with_len::<f32>(ctx, &spec.name, count.max(1) as usize)?;
                zero_buffer(&b)?;
                Ok(b)
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Self { schema: schema.clone(), buffers, len, kind: SplatKind::Gaussian3d })
    }

    /// Zeros shaped like `scene` (its schema and count): Adam moments, gradients.
    pub fn zeros_like(ctx: &Arc<Context>, scene: &GpuScene) -> Result<Self> {
        Self::zeros_with(ctx, &scene.schema, scene.len)
    }

    /// A scene of `len` Gaussians of the core schema of `sh_degree`, every float 0.
    pub fn zeros(ctx: &Arc<Context>, len: u32, sh_degree: u32) -> Result<Self> {
        Self::zeros_with(ctx, &Schema::core(sh_degree), len)
    }

    /// Wraps existing buffers (e.g. produced by densification), one per attribute of `schema`
    /// in its order, as a scene of `len` Gaussians; each buffer must hold at least its share.
    pub fn from_buffers(schema: &Schema, buffers: Vec<Buffer>, len: u32) -> Result<Self> {
        if buffers.len() != schema.len() {
            return Err(Error::InvalidArgument(format!(
                "{} buffers for a schema of {} attributes",
                buffers.len(),
                schema.len()
            )));
        }
        for (b, spec) in buffers.iter().zip(schema.attributes()) {
            if b.size() < u64::from(len) * u64::from(spec.width) * 4 {
                return Err(Error::InvalidArgument(format!(
                    "buffer {:?} of {} bytes is too small for {len} Gaussians of attribute {:?}",
                    b.name(),
                    b.size(),
                    spec.name
                )));
            }
        }
        Ok(Self { schema: schema.clone(), buffers, len, kind: SplatKind::Gaussian3d })
    }

    /// The attributes the buffers hold, in buffer order.
    pub fn schema(&self) -> &Schema {
        &self.schema
    }

    /// Every attribute with its buffer, in schema order.
    pub fn attributes(&self) -> impl Iterator<Item = (&AttributeSpec, &Buffer)> {
        self.schema.attributes().iter().zip(&self.buffers)
    }

    /// Its buffers, one per attribute in schema order.
    pub fn buffers(&self) -> &[Buffer] {
        &self.buffers
    }

    /// The buffer of attribute `name`, if the scene has it.
    pub fn attribute(&self, name: &str) -> Option<&Buffer> {
        self.schema.index(name).map(|i| &self.buffers[i])
    }

    /// `means [N×3]`.
    pub fn means(&self) -> &Buffer {
        &self.buffers[0]
    }
    /// `log_scales [N×3]`.
    pub fn log_scales(&self) -> &Buffer {
        &self.buffers[1]
    }
    /// `quats [N×4]` (w, x, y, z).
    pub fn quats(&self) -> &Buffer {
        &self.buffers[2]
    }
    /// `opacity_logits [N]`.
    pub fn opacity_logits(&self) -> &Buffer {
        &self.buffers[3]
    }
    /// `sh [N×K×3]`.
    pub fn sh(&self) -> &Buffer {
        &self.buffers[4]
    }

    /// Number of Gaussians.
    pub fn len(&self) -> u32 {
        self.len
    }

    /// Its buffers as per-Gaussian memory, labelled `label` (e.g. "parameters", "Adam m").
    pub fn memory_report(&self, label: &str) -> super::MemoryReport {
        let mut r = super::MemoryReport::default();
        for b in &self.buffers {
            r.add(super::MemoryScale::Gaussian, format!("{label}: {}", b.name()), b.size(), u64::from(self.len.max(1)));
        }
        r
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// SH degree the coefficients were stored for (0..=3).
    pub fn sh_degree(&self) -> u32 {
        self.schema.sh_degree()
    }

    /// SH coefficients per channel and Gaussian, (sh_degree + 1)².
    pub fn sh_coeffs(&self) -> u32 {
        let d = self.sh_degree();
        (d + 1) * (d + 1)
    }

    /// Reads the scene back, every attribute (tests, checkpoints).
    pub fn download(&self) -> Result<GaussianScene> {
        let n = self.len as usize;
        let values = self
            .attributes()
            .map(|(spec, b)| b.download::<f32>(n * spec.width as usize))
            .collect::<Result<Vec<_>>>()?;
        GaussianScene::from_attribute_values(&self.schema, values)
    }
}

/// Fills `b` with zero bits (one small submission).
fn zero_buffer(b: &Buffer) -> Result<()> {
    let mut rec = crate::vk::Recorder::new(b.context())?;
    rec.fill(b, 0, None)?;
    rec.submit_and_wait()?;
    Ok(())
}
