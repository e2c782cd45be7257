//! Adam pass against a plain f64 implementation of torch.optim.Adam's update.

mod common;

use vksplat::kernels::{Adam, AdamStep};
use vksplat::vk::{Buffer, Recorder};

#[test]
fn adam_matches_f64_reference_over_several_steps() {
    let ctx = common::ctx();
    let adam = Adam::new(&ctx).unwrap();
    let mut rng = common::Rng::for_test("adam");
    for &n in &[1usize, 255, 4097] {
        let mut p: Vec<f64> = (0..n).map(|_| rng.below(2000) as f64 / 1000.0 - 1.0).collect();
        let mut m = vec![0.0f64; n];
        let mut v = vec![0.0f64; n];
        let to_f32 = |x: &[f64]| x.iter().map(|&a| a as f32).collect::<Vec<f32>>();
        let pb = Buffer::from_slice(&ctx, "params", &to_f32(&p)).unwrap();
        let mb = Buffer::from_slice(&ctx, "m", &vec![0.0f32; n]).unwrap();
        let vb = Buffer::from_slice(&ctx, "v", &vec![0.0f32; n]).unwrap();
        let lr = 1e-2;
        // Rows of 6 whose first 3 values (an "SH DC" head) use another rate.
        let head = (6u32, 3u32, 3e-2f32);
        for step in 1..=5u32 {
            let mut g: Vec<f32> = (0..n).map(|_| rng.below(2000) as f32 / 1000.0 - 1.0).collect();
            if n > 3 {
                g[3] = f32::NAN; // skipped: parameter and moments unchanged
            }
            let gb = Buffer::from_slice(&ctx, "grads", &g).unwrap();
            let mut rec = Recorder::new(&ctx).unwrap();
            let step_params = AdamStep { head: Some(head), ..AdamStep::new(lr, step) };
            adam.record(&mut rec, &pb, &gb, &mb, &vb, n as u32, step_params).unwrap();
            rec.submit_and_wait().unwrap();
            let (b1, b2, eps) = (0.9f64, 0.999f64, 1e-15f64);
            for i in 0..n {
                let gi = f64::from(g[i]);
                if !gi.is_finite() {
                    continue;
                }
                m[i] = b1 * m[i] + (1.0 - b1) * gi;
                v[i] = b2 * v[i] + (1.0 - b2) * gi * gi;
                let bc1 = 1.0 - b1.powi(step as i32);
                let bc2 = 1.0 - b2.powi(step as i32);
                let rate = if (i as u32 % head.0) < head.1 { head.2 } else { lr };
                p[i] -= f64::from(rate) / bc1 * m[i] / (v[i].sqrt() / bc2.sqrt() + eps);
            }
        }
        let got = pb.download::<f32>(n).unwrap();
        for i in 0..n {
            assert!((f64::from(got[i]) - p[i]).abs() < 1e-5, "n={n} i={i}: {} vs {}", got[i], p[i]);
        }
    }
    common::assert_validation_clean(&ctx);
}

#[test]
fn adam_rejects_bad_steps() {
    let ctx = common::ctx();
    let adam = Adam::new(&ctx).unwrap();
    let b = Buffer::with_len::<f32>(&ctx, "b", 8).unwrap();
    let mut rec = Recorder::new(&ctx).unwrap();
    assert!(adam.record(&mut rec, &b, &b, &b, &b, 8, AdamStep::new(1e-3, 0)).is_err());
    assert!(adam.record(&mut rec, &b, &b, &b, &b, 8, AdamStep::new(f32::NAN, 1)).is_err());
    assert!(adam.record(&mut rec, &b, &b, &b, &b, 9, AdamStep::new(1e-3, 1)).is_err());
}
