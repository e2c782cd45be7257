//! MCMC densification's per-Gaussian arithmetic in f64 (3DGS as Markov chain Monte Carlo,
//! gsplat's `compute_relocation`, `inject_noise_to_position` and its simple_trainer's
//! regularisers), for the GPU passes of `train::mcmc`.

use super::projection::rotation_from_quat;

/// The opacity (clamped to `[min_opacity, 1 − 2⁻²³]`, as gsplat) and the scale factor of a
/// Gaussian of opacity `o` shared among `copies` (its own row and `copies − 1` copies; clamped
/// to 1..=51): o' = 1 − (1 − o)^(1/n), s'/s = o / Σ_{i=1..n} Σ_{k=0..i−1} C(i−1, k) (−1)^k
/// o'^(k+1) / √(k+1).
pub fn relocation(o: f64, copies: u32, min_opacity: f64) -> (f64, f64) {
    let n = copies.clamp(1, 51);
    let o_new = 1.0 - (1.0 - o).powf(1.0 / f64::from(n));
    let mut denom = 0.0;
    for i in 1..=n {
        for k in 0..i {
            let sign = if k % 2 == 0 { 1.0 } else { -1.0 };
            denom += binomial(i - 1, k) * sign * o_new.powi(k as i32 + 1) / f64::from(k + 1).sqrt();
        }
    }
    (o_new.clamp(min_opacity, 1.0 - f64::from(f32::EPSILON)), o / denom)
}

/// C(n, k) in f64.
pub fn binomial(n: u32, k: u32) -> f64 {
    (0..k).fold(1.0, |acc, j| acc * f64::from(n - j) / f64::from(j + 1))
}

/// The position noise of one Gaussian: Σ · (z · σ_k(1 − o) · scaler) with Σ = R diag(s²) Rᵀ
/// over `axes` scales (2 for surfels: the third is 0), σ_k(x) = 1 / (1 + e^(−100 (x − 0.995))).
pub fn noise_offset(
    opacity_logit: f64,
    log_scales: [f64; 3],
    quat: [f64; 4],
    z: [f64; 3],
    scaler: f64,
    axes: usize,
) -> [f64; 3] {
    let o = 1.0 / (1.0 + (-opacity_logit).exp());
    let gate = 1.0 / (1.0 + (-100.0 * ((1.0 - o) - 0.995)).exp());
    let r = rotation_from_quat(quat).unwrap_or([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);
    let s2: Vec<f64> = (0..3).map(|a| if a < axes { (2.0 * log_scales[a]).exp() } else { 0.0 }).collect();
    let w: Vec<f64> = z.iter().map(|v| v * gate * scaler).collect();
    // Rᵀ w, scaled by s², rotated back.
    let local: Vec<f64> = (0..3).map(|a| (0..3).map(|b| r[b][a] * w[b]).sum::<f64>() * s2[a]).collect();
    [0, 1, 2].map(|a| (0..3).map(|b| r[a][b] * local[b]).sum())
}

/// The regularisers' loss over `n` Gaussians: opacity_reg · mean σ(logit) + scale_reg · mean
/// exp(log_scale) (the mean over the `axes` scales of every Gaussian).
pub fn regularizer_loss(
    opacity_logits: &[f64],
    log_scales: &[[f64; 3]],
    opacity_reg: f64,
    scale_reg: f64,
    axes: usize,
) -> f64 {
    let n = opacity_logits.len() as f64;
    let o: f64 = opacity_logits.iter().map(|l| 1.0 / (1.0 + (-l).exp())).sum::<f64>() / n;
    let s: f64 =
        log_scales.iter().map(|s| s[..axes].iter().map(|v| v.exp()).sum::<f64>()).sum::<f64>() / (n * axes as f64);
    opacity_reg * o + scale_reg * s
}
