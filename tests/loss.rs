//! Photometric loss (L1 + SSIM) on the GPU against the f64 reference, and the reference's
//! analytic gradient against f64 finite differences.

mod common;

use vksplat::kernels::PhotometricLoss;
use vksplat::reference::loss::{
    photometric_loss, photometric_loss_f64, photometric_loss_masked, photometric_loss_masked_f64,
};

fn random_image(rng: &mut common::Rng, n: usize) -> Vec<f32> {
    (0..n).map(|_| rng.below(1 << 24) as f32 / (1 << 24) as f32).collect()
}

/// A random mask keeping about `keep_percent` % of the pixels, at least one.
fn random_mask(rng: &mut common::Rng, pixels: usize, keep_percent: u32) -> Vec<bool> {
    let mut m: Vec<bool> = (0..pixels).map(|_| rng.below(100) < keep_percent).collect();
    if !m.iter().any(|&k| k) {
        let i = rng.below(pixels as u32) as usize;
        m[i] = true;
    }
    m
}

#[test]
fn reference_gradient_matches_finite_differences() {
    let mut rng = common::Rng::for_test("loss_fd");
    for &(w, h) in &[(1usize, 1usize), (7, 5), (13, 12)] {
        let n = w * h * 3;
        let r: Vec<f64> = random_image(&mut rng, n).into_iter().map(f64::from).collect();
        let t: Vec<f64> = random_image(&mut rng, n).into_iter().map(f64::from).collect();
        let lambda = 0.2;
        let base = photometric_loss_f64(&r, &t, w, h, lambda);
        let eps = 1e-6;
        let mut worst: f64 = 0.0;
        // As in the masked test below: tiny gradients against 1e-3 of the largest.
        let floor = 1e-3 * base.grad.iter().fold(0.0f64, |m, g| m.max(g.abs()));
        for i in (0..n).step_by(1 + n / 40) {
            if (r[i] - t[i]).abs() < 10.0 * eps {
                continue; // L1 is not differentiable there
            }
            let mut plus = r.clone();
            plus[i] += eps;
            let mut minus = r.clone();
            minus[i] -= eps;
            let fd = (photometric_loss_f64(&plus, &t, w, h, lambda).total
                - photometric_loss_f64(&minus, &t, w, h, lambda).total)
                / (2.0 * eps);
            let err = (fd - base.grad[i]).abs() / fd.abs().max(base.grad[i].abs()).max(floor).max(1e-12);
            worst = worst.max(err);
        }
        assert!(worst < 1e-5, "{w}×{h}: worst relative gradient error {worst:e}");
    }
}

#[test]
fn gpu_loss_matches_reference() {
    let ctx = common::ctx();
    let loss = PhotometricLoss::new(&ctx).unwrap();
    let mut rng = common::Rng::for_test("loss_gpu");
    for &(w, h) in &[(1u32, 1u32), (7, 5), (16, 16), (64, 48), (100, 37)] {
        let n = (w * h * 3) as usize;
        let r = random_image(&mut rng, n);
        // A target correlated with the render, like a real training pair.
        let t: Vec<f32> = r.iter().map(|v| (v * 0.7 + 0.3 * rng.below(1000) as f32 / 1000.0).min(1.0)).collect();
        for lambda in [0.0f32, 0.2, 1.0] {
            let ([l1, ssim, total], grad) = loss.run(&ctx, &r, &t, w, h, lambda).unwrap();
            let want = photometric_loss(&r, &t, w as usize, h as usize, f64::from(lambda));
            assert!((f64::from(l1) - want.l1).abs() < 1e-5, "{w}×{h} L1 {l1} vs {}", want.l1);
            assert!((f64::from(ssim) - want.ssim).abs() < 1e-5, "{w}×{h} SSIM {ssim} vs {}", want.ssim);
            assert!((f64::from(total) - want.total).abs() < 1e-5, "{w}×{h} total {total} vs {}", want.total);
            let scale = want.grad.iter().fold(0.0f64, |m, g| m.max(g.abs())).max(1e-12);
            let worst = grad
                .iter()
                .zip(&want.grad)
                .map(|(g, w)| if g.is_finite() { (f64::from(*g) - w).abs() / scale } else { f64::INFINITY })
                .fold(0.0f64, f64::max);
            assert!(worst < 1e-4, "{w}×{h} λ={lambda}: gradient error {worst:e} of max |grad| {scale:e}");
        }
    }
    common::assert_validation_clean(&ctx);
}

#[test]
fn identical_images_have_zero_loss_and_gradient() {
    let ctx = common::ctx();
    let loss = PhotometricLoss::new(&ctx).unwrap();
    let mut rng = common::Rng::for_test("loss_identical");
    let img = random_image(&mut rng, 40 * 30 * 3);
    let ([l1, ssim, total], grad) = loss.run(&ctx, &img, &img, 40, 30, 0.2).unwrap();
    assert_eq!(l1, 0.0);
    assert!((ssim - 1.0).abs() < 1e-5, "SSIM of identical images {ssim}");
    assert!(total.abs() < 1e-5);
    assert!(grad.iter().all(|g| g.abs() < 1e-6), "max |grad| {}", grad.iter().fold(0.0f32, |m, g| m.max(g.abs())));
}

#[test]
fn gpu_loss_is_deterministic_and_checks_arguments() {
    let ctx = common::ctx();
    let loss = PhotometricLoss::new(&ctx).unwrap();
    let mut rng = common::Rng::for_test("loss_deterministic");
    let (w, h) = (57u32, 33u32);
    let a = random_image(&mut rng, (w * h * 3) as usize);
    let b = random_image(&mut rng, (w * h * 3) as usize);
    let first = loss.run(&ctx, &a, &b, w, h, 0.2).unwrap();
    let second = loss.run(&ctx, &a, &b, w, h, 0.2).unwrap();
    assert_eq!(first.0.map(f32::to_bits), second.0.map(f32::to_bits));
    assert!(first.1.iter().zip(&second.1).all(|(x, y)| x.to_bits() == y.to_bits()));
    assert!(loss.run(&ctx, &a, &b, w, h + 1, 0.2).is_err(), "size mismatch");
    assert!(loss.run(&ctx, &a, &b, w, h, 1.5).is_err(), "lambda out of range");
    assert!(loss.run(&ctx, &[], &[], 0, 0, 0.2).is_err(), "empty image");
    common::assert_validation_clean(&ctx);
}

#[test]
fn masked_reference_gradient_matches_finite_differences() {
    let mut rng = common::Rng::for_test("loss_masked_fd");
    for &(w, h, keep) in &[(1usize, 1usize, 100u32), (7, 5, 50), (13, 12, 30), (12, 11, 90)] {
        let n = w * h * 3;
        let r: Vec<f64> = random_image(&mut rng, n).into_iter().map(f64::from).collect();
        let t: Vec<f64> = random_image(&mut rng, n).into_iter().map(f64::from).collect();
        let mask = random_mask(&mut rng, w * h, keep);
        let lambda = 0.3;
        let total = |r: &[f64]| photometric_loss_masked_f64(r, &t, Some(&mask), w, h, lambda).total;
        let base = photometric_loss_masked_f64(&r, &t, Some(&mask), w, h, lambda);
        let eps = 1e-6;
        let mut worst: f64 = 0.0;
        // A gradient far below the image's largest (L1 and SSIM terms cancelling) is measured
        // against 1e-3 of the largest: the f64 central difference carries ~1e-10 absolute,
        // which is no relative error at all for such an element (seed 1797391976121585115 gave
        // 1.2e-5 relative on one).
        let floor = 1e-3 * base.grad.iter().fold(0.0f64, |m, g| m.max(g.abs()));
        for i in 0..n {
            if !mask[i / 3] {
                assert_eq!(base.grad[i], 0.0, "{w}×{h}: gradient at excluded element {i}");
            }
            if (r[i] - t[i]).abs() < 10.0 * eps {
                continue; // L1 is not differentiable there
            }
            let (mut plus, mut minus) = (r.clone(), r.clone());
            plus[i] += eps;
            minus[i] -= eps;
            let fd = (total(&plus) - total(&minus)) / (2.0 * eps);
            let err = (fd - base.grad[i]).abs() / fd.abs().max(base.grad[i].abs()).max(floor).max(1e-12);
            worst = worst.max(if base.grad[i] == 0.0 && fd == 0.0 { 0.0 } else { err });
        }
        assert!(worst < 1e-5, "{w}×{h} keep {keep}%: worst relative gradient error {worst:e}");
        // Means over the kept elements: the L1 is the mean |x - y| there.
        let kept: Vec<usize> = (0..n).filter(|i| mask[i / 3]).collect();
        let l1 = kept.iter().map(|&i| (r[i] - t[i]).abs()).sum::<f64>() / kept.len() as f64;
        assert!((base.l1 - l1).abs() < 1e-12, "L1 {} vs {l1}", base.l1);
    }
}

#[test]
fn gpu_masked_loss_matches_reference_and_ignores_excluded_pixels() {
    let ctx = common::ctx();
    let loss = PhotometricLoss::new(&ctx).unwrap();
    let mut rng = common::Rng::for_test("loss_masked_gpu");
    for &(w, h, keep) in &[(1u32, 1u32, 100u32), (7, 5, 40), (64, 48, 70), (100, 37, 5), (33, 17, 100)] {
        let pixels = (w * h) as usize;
        let n = 3 * pixels;
        // Renders stray outside [0, 1] (the MSE clamps them, the loss does not).
        let r: Vec<f32> = random_image(&mut rng, n).iter().map(|v| v * 1.4 - 0.2).collect();
        let t: Vec<f32> = r.iter().map(|v| (v * 0.7 + 0.3 * rng.below(1000) as f32 / 1000.0).min(1.0)).collect();
        let mask = random_mask(&mut rng, pixels, keep);
        for lambda in [0.0f32, 0.2, 1.0] {
            let ([l1, ssim, total, mse], grad) = loss.run_all(&ctx, &r, &t, Some(&mask), w, h, lambda).unwrap();
            let want = photometric_loss_masked(&r, &t, Some(&mask), w as usize, h as usize, f64::from(lambda));
            let tag = format!("{w}×{h} keep {keep}% λ={lambda}");
            // The fourth output: MSE of the clamped render over the kept elements (for PSNR).
            let kept: Vec<usize> = (0..n).filter(|i| mask[i / 3]).collect();
            let want_mse =
                kept.iter().map(|&i| (f64::from(r[i].clamp(0.0, 1.0)) - f64::from(t[i])).powi(2)).sum::<f64>()
                    / kept.len() as f64;
            assert!((f64::from(mse) - want_mse).abs() < 1e-6, "{tag}: MSE {mse} vs {want_mse}");
            assert!((f64::from(l1) - want.l1).abs() < 1e-5, "{tag}: L1 {l1} vs {}", want.l1);
            assert!((f64::from(ssim) - want.ssim).abs() < 1e-5, "{tag}: SSIM {ssim} vs {}", want.ssim);
            assert!((f64::from(total) - want.total).abs() < 1e-5, "{tag}: total {total} vs {}", want.total);
            let scale = want.grad.iter().fold(0.0f64, |m, g| m.max(g.abs())).max(1e-12);
            for (i, (g, wg)) in grad.iter().zip(&want.grad).enumerate() {
                assert!(g.is_finite(), "{tag}: gradient {i} is {g}");
                if !mask[i / 3] {
                    assert_eq!(g.to_bits(), 0, "{tag}: gradient {g} at excluded element {i}");
                }
                assert!((f64::from(*g) - wg).abs() / scale < 1e-4, "{tag}: gradient {i}: {g} vs {wg}");
            }
            // Whatever the excluded pixels hold, nothing changes.
            let scramble = |img: &[f32], rng: &mut common::Rng| -> Vec<f32> {
                img.iter().enumerate().map(|(i, &v)| if mask[i / 3] { v } else { rng.below(1000) as f32 }).collect()
            };
            let (r2, t2) = (scramble(&r, &mut rng), scramble(&t, &mut rng));
            let (out2, grad2) = loss.run_masked(&ctx, &r2, &t2, Some(&mask), w, h, lambda).unwrap();
            assert_eq!(out2.map(f32::to_bits), [l1, ssim, total].map(f32::to_bits), "{tag}: excluded values leaked");
            assert!(grad.iter().zip(&grad2).all(|(a, b)| a.to_bits() == b.to_bits()), "{tag}: gradient changed");
        }
    }
    common::assert_validation_clean(&ctx);
}

#[test]
fn all_keeping_mask_is_bit_identical_to_no_mask_and_bad_masks_are_refused() {
    let ctx = common::ctx();
    let loss = PhotometricLoss::new(&ctx).unwrap();
    let mut rng = common::Rng::for_test("loss_mask_identity");
    let (w, h) = (41u32, 23u32);
    let pixels = (w * h) as usize;
    let a = random_image(&mut rng, 3 * pixels);
    let b = random_image(&mut rng, 3 * pixels);
    let plain = loss.run(&ctx, &a, &b, w, h, 0.2).unwrap();
    let all = loss.run_masked(&ctx, &a, &b, Some(&vec![true; pixels]), w, h, 0.2).unwrap();
    assert_eq!(plain.0.map(f32::to_bits), all.0.map(f32::to_bits));
    assert!(plain.1.iter().zip(&all.1).all(|(x, y)| x.to_bits() == y.to_bits()));
    let none = loss.run_masked(&ctx, &a, &b, Some(&vec![false; pixels]), w, h, 0.2);
    assert!(none.is_err(), "a mask that keeps nothing");
    let short = loss.run_masked(&ctx, &a, &b, Some(&vec![true; pixels - 1]), w, h, 0.2);
    assert!(short.is_err(), "a mask of the wrong size");
    // The f64 reference agrees with itself: an all-keeping mask is the plain loss.
    let r = photometric_loss(&a, &b, w as usize, h as usize, 0.2);
    let m = photometric_loss_masked(&a, &b, Some(&vec![true; pixels]), w as usize, h as usize, 0.2);
    assert_eq!((r.l1, r.ssim, r.total), (m.l1, m.ssim, m.total));
    common::assert_validation_clean(&ctx);
}
