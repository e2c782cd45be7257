//! The high-frequency (Haar detail band) loss on the GPU against the f64 reference
//! (`reference::hf_loss`, whose own gradient its unit tests check against finite differences):
//! loss and gradient at odd sizes and every level count, with and without masks, the gradient
//! added to what the buffer held (poisoned with random values first), 0/1-pixel and 1-wide
//! images, NaN never passing, bit-identical reruns, bad arguments.

mod common;

use vksplat::kernels::{mask_values, HighFrequencyLoss, LossMask, HF_MAX_LEVELS};
use vksplat::reference::hf_loss::hf_loss;
use vksplat::vk::{Buffer, Recorder};

fn random_image(rng: &mut common::Rng, n: usize) -> Vec<f32> {
    (0..n).map(|_| rng.below(1 << 24) as f32 / (1 << 24) as f32).collect()
}

struct Run {
    loss: [f32; 2],
    grad: Vec<f32>,
}

#[allow(clippy::too_many_arguments)]
fn run(
    hf: &HighFrequencyLoss,
    r: &[f32],
    t: &[f32],
    mask: Option<&[bool]>,
    w: u32,
    h: u32,
    levels: u32,
    lambda: f32,
    grad_in: &[f32],
) -> Run {
    let ctx = common::ctx();
    let scratch = hf.scratch(&ctx, w, h, levels).unwrap();
    let rendered = Buffer::from_slice(&ctx, "r", r).unwrap();
    let target = Buffer::from_slice(&ctx, "t", t).unwrap();
    let grad = Buffer::from_slice(&ctx, "grad", grad_in).unwrap();
    let out = Buffer::from_slice(&ctx, "out", &[f32::NAN; 2]).unwrap();
    let mask_buf = mask.map(|m| {
        let (values, kept) = mask_values(m);
        (Buffer::from_slice(&ctx, "mask", &values).unwrap(), kept)
    });
    let mut rec = Recorder::new(&ctx).unwrap();
    let m = mask_buf.as_ref().map(|(b, kept)| LossMask { buffer: b, kept_pixels: *kept });
    hf.record(&mut rec, &rendered, &target, m, lambda, &scratch, &grad, &out).unwrap();
    rec.submit_and_wait().unwrap();
    let loss: Vec<f32> = out.download(2).unwrap();
    Run { loss: [loss[0], loss[1]], grad: grad.download(grad_in.len()).unwrap() }
}

#[test]
fn gpu_matches_reference() {
    let ctx = common::ctx();
    let hf = HighFrequencyLoss::new(&ctx).unwrap();
    let mut rng = common::Rng::for_test("hf_loss_gpu");
    let sizes = [(1u32, 1u32), (2, 2), (1, 9), (3, 5), (16, 16), (65, 33), (100, 37), (257, 130)];
    for &(w, h) in &sizes {
        let n = (w * h * 3) as usize;
        let r = random_image(&mut rng, n);
        let t: Vec<f32> = r.iter().map(|v| (v * 0.6 + 0.4 * rng.below(1000) as f32 / 1000.0).min(1.0)).collect();
        let keep: Vec<bool> = (0..w * h).map(|_| rng.below(100) < 85).collect();
        for levels in [1, 2, 3, HF_MAX_LEVELS] {
            for masked in [false, true] {
                let lambda = 0.25;
                let poison = random_image(&mut rng, n);
                let m = masked.then_some(keep.as_slice());
                let got = run(&hf, &r, &t, m, w, h, levels, lambda, &poison);
                let want = hf_loss(&r, &t, m, w as usize, h as usize, levels);
                let what = format!("{w}x{h} L{levels} mask {masked}");
                assert!(
                    (f64::from(got.loss[1]) - want.loss).abs() <= 1e-5 * want.loss.max(1e-3),
                    "{what}: loss {} vs {}",
                    got.loss[1],
                    want.loss
                );
                assert!((got.loss[0] - lambda * got.loss[1]).abs() <= 1e-7, "{what}: weighted {}", got.loss[0]);
                let scale = want.grad.iter().fold(0.0f64, |a, g| a.max(g.abs())).max(1e-12) * f64::from(lambda);
                for (i, &p) in poison.iter().enumerate() {
                    let want_g = f64::from(p) + f64::from(lambda) * want.grad[i];
                    let err = (f64::from(got.grad[i]) - want_g).abs();
                    assert!(
                        err <= 1e-4 * scale + 1e-7,
                        "{what}: grad[{i}] {} vs {want_g} (added to {}; max |grad| {scale:e})",
                        got.grad[i],
                        p
                    );
                }
            }
        }
    }
    common::assert_validation_clean(&ctx);
}

#[test]
fn reruns_are_bit_identical_and_nan_never_passes() {
    let ctx = common::ctx();
    let hf = HighFrequencyLoss::new(&ctx).unwrap();
    let mut rng = common::Rng::for_test("hf_loss_repeat");
    let (w, h) = (97u32, 61u32);
    let n = (w * h * 3) as usize;
    let r = random_image(&mut rng, n);
    let t = random_image(&mut rng, n);
    let zero = vec![0.0f32; n];
    let a = run(&hf, &r, &t, None, w, h, 4, 1.0, &zero);
    let b = run(&hf, &r, &t, None, w, h, 4, 1.0, &zero);
    assert_eq!(a.loss.map(f32::to_bits), b.loss.map(f32::to_bits));
    assert!(a.grad.iter().zip(&b.grad).all(|(x, y)| x.to_bits() == y.to_bits()));
    let mut bad = r.clone();
    bad[3 * (w as usize * 10 + 20) + 1] = f32::NAN;
    let c = run(&hf, &bad, &t, None, w, h, 2, 1.0, &zero);
    assert!(c.loss[1].is_nan(), "a NaN in the render must make the loss NaN, got {}", c.loss[1]);
    // Lambda 0: loss weighted 0, gradient untouched.
    let poison = random_image(&mut rng, n);
    let d = run(&hf, &r, &t, None, w, h, 3, 0.0, &poison);
    assert_eq!(d.loss[0], 0.0);
    assert!(d.grad.iter().zip(&poison).all(|(g, p)| g.to_bits() == p.to_bits()));
    common::assert_validation_clean(&ctx);
}

#[test]
fn bad_arguments_are_errors() {
    let ctx = common::ctx();
    let hf = HighFrequencyLoss::new(&ctx).unwrap();
    for levels in [0, HF_MAX_LEVELS + 1] {
        let e = hf.scratch(&ctx, 8, 8, levels).err().expect("levels out of range").to_string();
        assert!(e.contains("levels"), "{e}");
    }
    assert!(hf.scratch(&ctx, 0, 8, 1).is_err());
    let scratch = hf.scratch(&ctx, 8, 8, 2).unwrap();
    let small = Buffer::with_len::<f32>(&ctx, "small", 10).unwrap();
    let ok = Buffer::with_len::<f32>(&ctx, "ok", 3 * 64).unwrap();
    let out = Buffer::with_len::<f32>(&ctx, "out", 2).unwrap();
    let mut rec = Recorder::new(&ctx).unwrap();
    let e = hf.record(&mut rec, &small, &ok, None, 1.0, &scratch, &ok, &out).unwrap_err().to_string();
    assert!(e.contains("rendered"), "{e}");
    let e = hf.record(&mut rec, &ok, &ok, None, f32::NAN, &scratch, &ok, &out).unwrap_err().to_string();
    assert!(e.contains("weight"), "{e}");
    common::assert_validation_clean(&ctx);
}
