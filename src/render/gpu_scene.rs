//! `GpuScene`: a scene's raw (pre-activation) parameters in device buffers, one buffer per
//! parameter (DESIGN's SoA layout, the layout gradients and Adam moments will share).

use std::sync::Arc;

use crate::error::{Error, Result};
use crate::kernels::check_len;
use crate::scene::{GaussianScene, SplatKind};
use crate::vk::{Buffer, Context};

/// The Gaussians of a [`GaussianScene`] on the GPU:
/// `means [N×3]`, `log_scales [N×3]`, `quats [N×4]` (w, x, y, z), `opacity_logits [N]`,
/// `sh [N×K×3]` (`[gaussian][coefficient][rgb]`, K = (sh_degree + 1)²), all f32.
/// [`kind`](Self::kind) says whether they are 3D Gaussians or 2DGS surfels (same buffers; a
/// surfel ignores the third log-scale); the renderer picks its project and blend passes by it.
pub struct GpuScene {
    pub means: Buffer,
    pub log_scales: Buffer,
    pub quats: Buffer,
    pub opacity_logits: Buffer,
    pub sh: Buffer,
    len: u32,
    sh_degree: u32,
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

impl GpuScene {
    /// Validates `scene` (array lengths, SH degree) and uploads it. Values are not checked:
    /// non-finite Gaussians are culled by the renderer, as by the reference.
    pub fn upload(ctx: &Arc<Context>, scene: &GaussianScene) -> Result<Self> {
        scene.validate()?;
        let len = check_len("scene", scene.len())?;
        let flat3: &[f32] = bytemuck::cast_slice(&scene.means);
        let scales: &[f32] = bytemuck::cast_slice(&scene.log_scales);
        let quats: &[f32] = bytemuck::cast_slice(&scene.quats);
        let parts: [(&str, &[f32]); 5] = [
            ("means", flat3),
            ("log_scales", scales),
            ("quats", quats),
            ("opacity_logits", &scene.opacity_logits),
            ("sh", &scene.sh),
        ];
        for (name, data) in &parts {
            check_storage_range(ctx, name, std::mem::size_of_val(*data) as u64)?;
        }
        let [means, log_scales, quats, opacity_logits, sh] =
            parts.map(|(name, data)| Buffer::from_slice(ctx, name, data));
        Ok(Self {
            means: means?,
            log_scales: log_scales?,
            quats: quats?,
            opacity_logits: opacity_logits?,
            sh: sh?,
            len,
            sh_degree: scene.sh_degree,
            kind: SplatKind::Gaussian3d,
        })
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

    /// A scene of `len` Gaussians with every parameter 0 (the layout of Adam moments and
    /// gradients, which mirror the parameters).
    pub fn zeros(ctx: &Arc<Context>, len: u32, sh_degree: u32) -> Result<Self> {
        let n = len as usize;
        let k = ((sh_degree + 1) * (sh_degree + 1)) as usize;
        let make = |name: &str, count: usize| -> Result<Buffer> {
            check_storage_range(ctx, name, count as u64 * 4)?;
            Buffer::from_slice(ctx, name, &vec![0.0f32; count])
        };
        Ok(Self {
            means: make("means", 3 * n)?,
            log_scales: make("log_scales", 3 * n)?,
            quats: make("quats", 4 * n)?,
            opacity_logits: make("opacity_logits", n)?,
            sh: make("sh", k * 3 * n)?,
            len,
            sh_degree,
            kind: SplatKind::Gaussian3d,
        })
    }

    /// Wraps existing buffers (e.g. produced by densification) as a scene of `len` Gaussians;
    /// each buffer must hold at least its share.
    pub fn from_buffers(buffers: [Buffer; 5], len: u32, sh_degree: u32) -> Result<Self> {
        let k = (sh_degree + 1) * (sh_degree + 1);
        let [means, log_scales, quats, opacity_logits, sh] = buffers;
        for (b, per) in [(&means, 3), (&log_scales, 3), (&quats, 4), (&opacity_logits, 1), (&sh, 3 * k)] {
            if b.size() < u64::from(len) * u64::from(per) * 4 {
                return Err(Error::InvalidArgument(format!(
                    "buffer {:?} of {} bytes is too small for {len} Gaussians",
                    b.name(),
                    b.size()
                )));
            }
        }
        Ok(Self { means, log_scales, quats, opacity_logits, sh, len, sh_degree, kind: SplatKind::Gaussian3d })
    }

    /// The five parameter buffers with their 32-bit words per Gaussian, in SoA order.
    pub fn buffers(&self) -> [(&Buffer, u32); 5] {
        [
            (&self.means, 3),
            (&self.log_scales, 3),
            (&self.quats, 4),
            (&self.opacity_logits, 1),
            (&self.sh, 3 * self.sh_coeffs()),
        ]
    }

    /// Number of Gaussians.
    pub fn len(&self) -> u32 {
        self.len
    }

    /// Its five buffers as per-Gaussian memory, labelled `label` (e.g. "parameters", "Adam m").
    pub fn memory_report(&self, label: &str) -> super::MemoryReport {
        let mut r = super::MemoryReport::default();
        for (b, _) in self.buffers() {
            r.add(super::MemoryScale::Gaussian, format!("{label}: {}", b.name()), b.size(), u64::from(self.len.max(1)));
        }
        r
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// SH degree the coefficients were stored for (0..=3).
    pub fn sh_degree(&self) -> u32 {
        self.sh_degree
    }

    /// SH coefficients per channel and Gaussian, (sh_degree + 1)².
    pub fn sh_coeffs(&self) -> u32 {
        (self.sh_degree + 1) * (self.sh_degree + 1)
    }

    /// Reads the scene back (tests, checkpoints).
    pub fn download(&self) -> Result<GaussianScene> {
        let n = self.len as usize;
        let means: Vec<f32> = self.means.download(3 * n)?;
        let log_scales: Vec<f32> = self.log_scales.download(3 * n)?;
        let quats: Vec<f32> = self.quats.download(4 * n)?;
        Ok(GaussianScene::from_flat(
            &means,
            &log_scales,
            &quats,
            self.opacity_logits.download(n)?,
            self.sh.download(n * self.sh_coeffs() as usize * 3)?,
            self.sh_degree,
        ))
    }
}
