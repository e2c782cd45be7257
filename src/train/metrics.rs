//! Image metrics as the 3DGS trainer reports them: PSNR on the render clamped to [0, 1]
//! (SSIM comes from the GPU loss pass, `kernels::PhotometricLoss`).

/// PSNR in dB of `rendered` (clamped to [0, 1] first) against `target`, over all values;
/// `f64::INFINITY` for identical images.
pub fn psnr(rendered: &[f32], target: &[f32]) -> f64 {
    assert_eq!(rendered.len(), target.len(), "psnr of images of different sizes");
    if rendered.is_empty() {
        return f64::NAN;
    }
    let mse = rendered
        .iter()
        .zip(target)
        .map(|(r, t)| {
            let d = f64::from(r.clamp(0.0, 1.0)) - f64::from(*t);
            d * d
        })
        .sum::<f64>()
        / rendered.len() as f64;
    if mse == 0.0 {
        f64::INFINITY
    } else {
        10.0 * (1.0 / mse).log10()
    }
}

#[cfg(test)]
mod tests {
    use super::psnr;

    #[test]
    fn psnr_of_known_errors() {
        assert_eq!(psnr(&[0.5, 0.5], &[0.5, 0.5]), f64::INFINITY);
        // MSE 0.01 → 20 dB.
        assert!((psnr(&[0.6, 0.4], &[0.5, 0.5]) - 20.0).abs() < 1e-5);
        // Values above 1 are clamped like the 3DGS trainer does.
        assert!((psnr(&[1.7], &[0.9]) - psnr(&[1.0], &[0.9])).abs() < 1e-12);
    }
}
