//! `GaussianScene`: a 3DGS scene on the host, in the engine's raw (pre-activation) SoA layout,
//! the same layout the GPU buffers, gradients and Adam moments use (see DESIGN in README).

use crate::error::{Error, Result};

/// Number of SH coefficients per colour channel for `degree` (0..=3): (degree + 1)².
pub fn sh_coeffs(degree: u32) -> usize {
    ((degree + 1) * (degree + 1)) as usize
}

/// Per-Gaussian parameters, before activation:
/// - `means`: world-space centres.
/// - `log_scales`: per-axis log standard deviations (scale = exp).
/// - `quats`: rotation as (w, x, y, z), not necessarily normalised.
/// - `opacity_logits`: opacity = sigmoid(logit).
/// - `sh`: `len() * sh_coeffs(sh_degree) * 3` floats, laid out `[gaussian][coefficient][rgb]`;
///   coefficient 0 is the DC term (colour = SH · basis + 0.5, clamped at 0).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GaussianScene {
    pub means: Vec<[f32; 3]>,
    pub log_scales: Vec<[f32; 3]>,
    pub quats: Vec<[f32; 4]>,
    pub opacity_logits: Vec<f32>,
    pub sh_degree: u32,
    pub sh: Vec<f32>,
}

impl GaussianScene {
    pub fn len(&self) -> usize {
        self.means.len()
    }

    pub fn is_empty(&self) -> bool {
        self.means.is_empty()
    }

    /// SH coefficients per channel.
    pub fn coeffs(&self) -> usize {
        sh_coeffs(self.sh_degree)
    }

    /// The `[coefficient][rgb]` block of Gaussian `i`.
    pub fn sh_of(&self, i: usize) -> &[f32] {
        let k = self.coeffs() * 3;
        &self.sh[i * k..(i + 1) * k]
    }

    /// Checks that all arrays agree in length and the SH degree is 0..=3. Values are not
    /// checked here (non-finite Gaussians are culled by the renderer).
    pub fn validate(&self) -> Result<()> {
        let n = self.len();
        if self.sh_degree > 3 {
            return Err(Error::InvalidArgument(format!("SH degree {} (0..=3 supported)", self.sh_degree)));
        }
        let lens = [
            ("log_scales", self.log_scales.len(), n),
            ("quats", self.quats.len(), n),
            ("opacity_logits", self.opacity_logits.len(), n),
            ("sh", self.sh.len(), n * self.coeffs() * 3),
        ];
        for (name, got, want) in lens {
            if got != want {
                return Err(Error::InvalidArgument(format!(
                    "scene: {name} has {got} values, {want} expected for {n} Gaussians"
                )));
            }
        }
        Ok(())
    }
}
