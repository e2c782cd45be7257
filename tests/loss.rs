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

/// Both shapes of the SSIM passes (`ssim_fused`: one pass each way over bands of 8 rows, or
/// the separable passes) against the f64 reference, masked and not, at sizes around the band
/// height and the 11-tap window (heights under 5, a band's last rows past the image, one
/// column, widths under the window), and against each other: they sum in the same order, so
/// they agree to a few ulp (not bit for bit: the compiler may fuse multiply-adds differently).
#[test]
fn every_ssim_shape_matches_reference_masked_and_not() {
    let ctx = common::ctx();
    let mut rng = common::Rng::for_test("loss_shapes");
    let sizes = [(1u32, 1u32), (1, 23), (23, 1), (5, 4), (13, 11), (40, 17), (9, 33), (70, 45)];
    // (width, height, render, target, mask)
    type Case = (u32, u32, Vec<f32>, Vec<f32>, Vec<bool>);
    let images: Vec<Case> = sizes
        .iter()
        .map(|&(w, h)| {
            let n = (w * h * 3) as usize;
            let r: Vec<f32> = random_image(&mut rng, n).iter().map(|v| v * 1.4 - 0.2).collect();
            let t: Vec<f32> =
                r.iter().map(|v| (v * 0.7 + 0.3 * rng.below(1000) as f32 / 1000.0).clamp(0.0, 1.0)).collect();
            let m = random_mask(&mut rng, (w * h) as usize, 60);
            (w, h, r, t, m)
        })
        .collect();
    let mut by_shape = Vec::new();
    for fused in ["off", "on"] {
        let o = vksplat::vk::ProfileOverride::parse_list(&format!("ssim_fused={fused}")).unwrap();
        let loss = PhotometricLoss::with_profile(&ctx, &ctx.profile_with(&o).unwrap()).unwrap();
        let mut outputs = Vec::new();
        for (w, h, r, t, m) in &images {
            for mask in [None, Some(m.as_slice())] {
                let (out, grad) = loss.run_all(&ctx, r, t, mask, *w, *h, 0.2).unwrap();
                let want = photometric_loss_masked(r, t, mask, *w as usize, *h as usize, 0.2);
                let tag = format!("ssim_fused={fused} {w}×{h} mask {}", mask.is_some());
                assert!((f64::from(out[1]) - want.ssim).abs() < 1e-5, "{tag}: SSIM {} vs {}", out[1], want.ssim);
                assert!((f64::from(out[2]) - want.total).abs() < 1e-5, "{tag}: total {} vs {}", out[2], want.total);
                let scale = want.grad.iter().fold(0.0f64, |a, g| a.max(g.abs())).max(1e-12);
                for (i, (g, wg)) in grad.iter().zip(&want.grad).enumerate() {
                    assert!(g.is_finite(), "{tag}: gradient {i} is {g} (unwritten?)");
                    assert!((f64::from(*g) - wg).abs() / scale < 1e-4, "{tag}: gradient {i}: {g} vs {wg}");
                }
                outputs.push((out, grad));
            }
        }
        by_shape.push((fused, outputs));
    }
    let (_, base) = &by_shape[0];
    for (fused, outputs) in &by_shape[1..] {
        for ((out, grad), (bout, bgrad)) in outputs.iter().zip(base) {
            for (a, b) in out.iter().zip(bout) {
                assert!((a - b).abs() <= 4.0 * f32::EPSILON * b.abs().max(1.0), "ssim_fused={fused}: {a} vs {b}");
            }
            let scale = bgrad.iter().fold(0.0f32, |a, g| a.max(g.abs())).max(1e-12);
            for (a, b) in grad.iter().zip(bgrad) {
                assert!((a - b).abs() <= 1e-5 * scale, "ssim_fused={fused}: gradient {a} vs {b}");
            }
        }
    }
    common::assert_validation_clean(&ctx);
}

/// A scratch made for one image serves any image of at most as many elements, whatever its
/// shape (a tall image after a wide one: the fused grid's partial count differs), and gives
/// the same loss as a scratch of its own; a larger image is refused.
#[test]
fn loss_scratch_serves_any_shape_up_to_its_capacity() {
    use vksplat::vk::{Buffer, Recorder};
    let ctx = common::ctx();
    let loss = PhotometricLoss::new(&ctx).unwrap();
    let mut rng = common::Rng::for_test("loss_scratch_shape");
    let (w, h) = (3u32, 190u32); // 570 pixels, one column band group, 24 bands
    let n = (w * h * 3) as usize;
    let (a, b) = (random_image(&mut rng, n), random_image(&mut rng, n));
    let (ab, bb) = (Buffer::from_slice(&ctx, "a", &a).unwrap(), Buffer::from_slice(&ctx, "b", &b).unwrap());
    let grad = Buffer::with_len::<f32>(&ctx, "grad", n).unwrap();
    let out = Buffer::with_len::<f32>(&ctx, "out", 4).unwrap();
    let wide = loss.scratch(&ctx, 190, 3).unwrap();
    let mut rec = Recorder::new(&ctx).unwrap();
    loss.record(&mut rec, &ab, &bb, w, h, 0.2, &grad, &out, &wide, None).unwrap();
    rec.submit_and_wait().unwrap();
    let got = out.download::<f32>(4).unwrap();
    let (want, _) = loss.run_all(&ctx, &a, &b, None, w, h, 0.2).unwrap();
    assert_eq!(got.iter().map(|v| v.to_bits()).collect::<Vec<_>>(), want.map(f32::to_bits).to_vec());
    let small = loss.scratch(&ctx, 10, 10).unwrap();
    let mut rec = Recorder::new(&ctx).unwrap();
    assert!(loss.record(&mut rec, &ab, &bb, w, h, 0.2, &grad, &out, &small, None).is_err(), "too small a scratch");
    common::assert_validation_clean(&ctx);
}
