//! The depth-prior losses on the GPU (`kernels::DepthPriorLoss`) against the f64 reference
//! (`reference::depth_loss`, whose gradients tests/depth_loss.rs checks against finite
//! differences): loss and per-pixel gradients (dL/d depth, dL/d alpha) of every loss and prior
//! kind at odd sizes (1×1 to a few thousand pixels), random patch grids, invalid and empty
//! pixels (depth 0: nothing rendered), all or no pixel valid, a constant prior (loss and
//! gradient 0), a scratch larger than the image, poisoned gradient buffers (every pixel is
//! written), NaN in the render never hidden, bit-identical reruns, bad arguments.

mod common;

use common::Gen;
use vksplat::kernels::{
    DepthPriorInput, DepthPriorLoss, DepthPriorLossKind, DepthPriorLossSettings, DepthPriorScratch,
};
use vksplat::reference::depth_loss::{
    aligned, patch_layout, patch_pearson, pearson, rendered, rendered_backward, PriorKind,
};
use vksplat::vk::{Buffer, Recorder};

struct Case {
    width: u32,
    height: u32,
    depth: Vec<f32>,
    alpha: Vec<f32>,
    /// 0 where the pixel is not in the term.
    prior: Vec<f32>,
}

fn random_case(g: &mut Gen, width: u32, height: u32, invalid: f32) -> Case {
    let n = (width * height) as usize;
    let mut c = Case { width, height, depth: Vec::new(), alpha: Vec::new(), prior: Vec::new() };
    for _ in 0..n {
        // Some pixels render nothing (depth 0, alpha 0), the way the renderer leaves them.
        let empty = g.unit() < 0.05;
        c.depth.push(if empty { 0.0 } else { g.range(0.5, 4.0) });
        c.alpha.push(if empty { 0.0 } else { g.range(0.05, 1.0) });
        c.prior.push(if g.unit() < invalid { 0.0 } else { g.range(0.05, 2.0) });
    }
    c
}

/// The reference's loss and `(dL/dD, dL/dA)`, lambda applied.
fn reference(c: &Case, s: &DepthPriorLossSettings) -> (f64, Vec<f64>, Vec<f64>) {
    let f = |v: &[f32]| v.iter().map(|&x| f64::from(x)).collect::<Vec<f64>>();
    let (depth, alpha, prior) = (f(&c.depth), f(&c.alpha), f(&c.prior));
    let valid: Vec<bool> = prior.iter().map(|&p| p > 0.0).collect();
    let kind = match (s.kind, s.disparity) {
        (DepthPriorLossKind::Aligned { .. }, _) | (_, true) => PriorKind::Disparity,
        _ => PriorKind::Depth,
    };
    let r = rendered(kind, &depth, &alpha);
    let (loss, grad) = match s.kind {
        DepthPriorLossKind::Pearson => pearson(&r, &prior, &valid),
        DepthPriorLossKind::PatchPearson { layout, global, local } => {
            patch_pearson(&r, &prior, &valid, c.width, c.height, layout, f64::from(global), f64::from(local))
        }
        DepthPriorLossKind::Aligned { scale, offset } => {
            aligned(&r, &prior, &valid, f64::from(scale), f64::from(offset))
        }
    };
    let (gd, ga) = rendered_backward(kind, &depth, &alpha, &grad);
    let l = f64::from(s.lambda);
    (l * loss, gd.iter().map(|v| l * v).collect(), ga.iter().map(|v| l * v).collect())
}

struct Gpu {
    loss: [f32; 2],
    grad_depth: Vec<f32>,
    grad_alpha: Vec<f32>,
}

fn run(dl: &DepthPriorLoss, scratch: &DepthPriorScratch, c: &Case, s: &DepthPriorLossSettings) -> Gpu {
    run_onto(dl, scratch, c, s, None)
}

/// [`run`] with `grad_depth` holding `start` (an accumulating run) instead of poison.
fn run_onto(
    dl: &DepthPriorLoss,
    scratch: &DepthPriorScratch,
    c: &Case,
    s: &DepthPriorLossSettings,
    start: Option<&[f32]>,
) -> Gpu {
    let ctx = common::ctx();
    let n = c.depth.len();
    let depth = Buffer::from_slice(&ctx, "depth", &c.depth).unwrap();
    let alpha = Buffer::from_slice(&ctx, "alpha", &c.alpha).unwrap();
    let prior = Buffer::from_slice(&ctx, "prior", &c.prior).unwrap();
    // Poisoned, one element longer than the image: every pixel must be written, none past it.
    let mut gd_start = vec![f32::NAN; n + 1];
    if let Some(v) = start {
        gd_start[..n].copy_from_slice(v);
    }
    let grad_depth = Buffer::from_slice(&ctx, "gd", &gd_start).unwrap();
    let grad_alpha = Buffer::from_slice(&ctx, "ga", &vec![f32::NAN; n + 1]).unwrap();
    let out = Buffer::from_slice(&ctx, "out", &[f32::NAN; 2]).unwrap();
    let input = DepthPriorInput { depth: &depth, alpha: &alpha, prior: &prior, width: c.width, height: c.height };
    let mut rec = Recorder::new(&ctx).unwrap();
    dl.record(&mut rec, input, s, scratch, &grad_depth, &grad_alpha, &out).unwrap();
    rec.submit_and_wait().unwrap();
    let v = out.download::<f32>(2).unwrap();
    let gd = grad_depth.download::<f32>(n + 1).unwrap();
    let ga = grad_alpha.download::<f32>(n + 1).unwrap();
    assert!(gd[n].is_nan() && ga[n].is_nan(), "a gradient was written past the image");
    Gpu { loss: [v[0], v[1]], grad_depth: gd[..n].to_vec(), grad_alpha: ga[..n].to_vec() }
}

fn settings(g: &mut Gen, which: u32, disparity: bool) -> DepthPriorLossSettings {
    let kind = match which {
        0 => DepthPriorLossKind::Pearson,
        1 => DepthPriorLossKind::PatchPearson {
            layout: patch_layout(u64::from(g.below(1 << 30)), g.below(30_000)),
            global: 0.05,
            local: 0.15,
        },
        _ => DepthPriorLossKind::Aligned { scale: g.range(0.3, 1.5), offset: g.range(-0.2, 0.2) },
    };
    DepthPriorLossSettings { kind, disparity, lambda: g.range(0.1, 2.0), accumulate_depth: false }
}

/// Compares a GPU run with the reference: the loss within 1e-4 relative (of the loss, at least
/// 1e-2), each gradient within 1e-3 of the largest of its kind (at least 1e-5; f32 sums over
/// thousands of pixels against f64).
fn compare(what: &str, gpu: &Gpu, want: &(f64, Vec<f64>, Vec<f64>), lambda: f32) {
    let (loss, gd, ga) = want;
    assert!(gpu.loss.iter().all(|v| v.is_finite()), "{what}: loss {:?}", gpu.loss);
    let err = (f64::from(gpu.loss[0]) - loss).abs();
    assert!(err <= 1e-4 * loss.abs().max(1e-2), "{what}: loss {} vs {loss}", gpu.loss[0]);
    let unweighted = f64::from(gpu.loss[1]) * f64::from(lambda);
    assert!((unweighted - loss).abs() <= 1e-4 * loss.abs().max(1e-2), "{what}: unweighted loss {}", gpu.loss[1]);
    for (name, got, want) in [("dL/ddepth", &gpu.grad_depth, gd), ("dL/dalpha", &gpu.grad_alpha, ga)] {
        let largest = want.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        for (i, (&g, &w)) in got.iter().zip(want).enumerate() {
            assert!(g.is_finite(), "{what}: {name}[{i}] = {g}");
            let e = (f64::from(g) - w).abs();
            // The floor: two valid pixels correlate perfectly, where the exact gradient is 0
            // and the reference's is rounding (~1e-12).
            assert!(e <= 1e-3 * largest.max(1e-5), "{what}: {name}[{i}] {g:e} vs {w:e} (largest {largest:e})");
        }
    }
}

#[test]
fn depth_prior_losses_match_the_reference() {
    let ctx = common::ctx();
    let mut rng = common::Rng::for_test("depth_prior_losses_match_the_reference");
    let mut g = Gen(&mut rng);
    let dl = DepthPriorLoss::new(&ctx).unwrap();
    // A scratch larger than every image, as the training step keeps one for its largest view.
    let scratch = dl.scratch(&ctx, 80 * 61).unwrap();
    let sizes = [(1u32, 1u32), (3, 2), (7, 5), (17, 17), (33, 9), (64, 48), (80, 61)];
    let mut compared = 0;
    for (w, h) in sizes {
        for which in 0..3 {
            for disparity in [false, true] {
                if which == 2 && !disparity {
                    continue; // aligned compares inverse depth whatever the prior holds
                }
                // Tiny images keep every pixel: two valid pixels correlate perfectly, where the
                // exact gradient is 0 and f32 leaves the cancellation of two O(1/q) terms
                // (~1e-5 of them), which no other term dwarfs there.
                let invalid = if w * h < 50 { 0.0 } else { [0.0, 0.1, 0.6][g.below(3) as usize] };
                let case = random_case(&mut g, w, h, invalid);
                let s = settings(&mut g, which, disparity);
                let gpu = run(&dl, &scratch, &case, &s);
                compare(&format!("{w}x{h} {s:?}"), &gpu, &reference(&case, &s), s.lambda);
                compared += 1;
            }
        }
    }
    assert_eq!(compared, sizes.len() * 5);
    common::assert_validation_clean(&ctx);
}

#[test]
fn degenerate_priors_and_renders() {
    let ctx = common::ctx();
    let mut rng = common::Rng::for_test("depth_prior_degenerate");
    let mut g = Gen(&mut rng);
    let dl = DepthPriorLoss::new(&ctx).unwrap();
    let (w, h) = (37, 23);
    let scratch = dl.scratch(&ctx, w * h).unwrap();
    for which in 0..3 {
        let s = settings(&mut g, which, true);
        // No valid pixel: loss 0, gradients 0.
        let mut c = random_case(&mut g, w, h, 0.0);
        c.prior.iter_mut().for_each(|p| *p = 0.0);
        let gpu = run(&dl, &scratch, &c, &s);
        assert_eq!(gpu.loss, [0.0, 0.0], "{s:?}: no valid pixel");
        assert!(gpu.grad_depth.iter().chain(&gpu.grad_alpha).all(|&v| v == 0.0), "{s:?}: no valid pixel");
        // One valid pixel: Pearson undefined (0), aligned defined.
        c.prior[100] = 0.7;
        compare(&format!("one valid pixel {s:?}"), &run(&dl, &scratch, &c, &s), &reference(&c, &s), s.lambda);
        // A constant prior carries no information for the Pearson losses: 0 and 0.
        let mut c = random_case(&mut g, w, h, 0.2);
        c.prior.iter_mut().filter(|p| **p > 0.0).for_each(|p| *p = 0.8);
        let gpu = run(&dl, &scratch, &c, &s);
        if which < 2 {
            assert!(gpu.loss[1].abs() <= 1e-6, "{s:?}: constant prior, loss {:?}", gpu.loss);
            let largest = gpu.grad_depth.iter().chain(&gpu.grad_alpha).fold(0.0f32, |m, v| m.max(v.abs()));
            assert!(largest <= 1e-6, "{s:?}: constant prior, gradient {largest}");
        }
        compare(&format!("constant prior {s:?}"), &gpu, &reference(&c, &s), s.lambda);
        // NaN in the render is never hidden: the loss is not finite. (A NaN depth reads as
        // "nothing rendered" for inverse depth, A / D where D > 0, in the reference too; a
        // NaN alpha over a rendered depth reaches the loss.)
        let mut c = random_case(&mut g, w, h, 0.1);
        let i = c.prior.iter().zip(&c.depth).position(|(&p, &d)| p > 0.0 && d > 0.0).unwrap();
        c.alpha[i] = f32::NAN;
        let gpu = run(&dl, &scratch, &c, &s);
        assert!(!gpu.loss[1].is_finite(), "{s:?}: NaN depth gave loss {:?}", gpu.loss);
    }
    common::assert_validation_clean(&ctx);
}

#[test]
fn reruns_are_bit_identical_and_bad_arguments_are_errors() {
    let ctx = common::ctx();
    let mut rng = common::Rng::for_test("depth_prior_bits");
    let mut g = Gen(&mut rng);
    let dl = DepthPriorLoss::new(&ctx).unwrap();
    let (w, h) = (90, 70);
    let scratch = dl.scratch(&ctx, w * h).unwrap();
    let c = random_case(&mut g, w, h, 0.2);
    for which in 0..3 {
        let s = settings(&mut g, which, which != 0);
        let a = run(&dl, &scratch, &c, &s);
        let b = run(&dl, &scratch, &c, &s);
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&a.loss), bits(&b.loss), "{s:?}");
        assert_eq!(bits(&a.grad_depth), bits(&b.grad_depth), "{s:?}");
        assert_eq!(bits(&a.grad_alpha), bits(&b.grad_alpha), "{s:?}");
        // Accumulating (a 2DGS step's surface-loss gradient already in grad_depth): the
        // depth gradient added to what was there (to rounding: the add may fuse with the
        // weight's multiply), alpha's overwritten as before.
        let start: Vec<f32> = (0..c.depth.len()).map(|_| g.range(-1.0, 1.0) * 1e-3).collect();
        let acc = run_onto(&dl, &scratch, &c, &DepthPriorLossSettings { accumulate_depth: true, ..s }, Some(&start));
        assert_eq!(bits(&a.loss), bits(&acc.loss), "{s:?} accumulating: loss");
        assert_eq!(bits(&a.grad_alpha), bits(&acc.grad_alpha), "{s:?} accumulating: dL/dalpha");
        for (i, ((&got, &x), &s0)) in acc.grad_depth.iter().zip(&a.grad_depth).zip(&start).enumerate() {
            let want = f64::from(x) + f64::from(s0);
            let tol = 2.0 * f64::from(f32::EPSILON) * (f64::from(x).abs() + f64::from(s0).abs());
            assert!((f64::from(got) - want).abs() <= tol, "{s:?} accumulating: dL/ddepth[{i}] {got} vs {want}");
        }
    }
    let buf = |n: usize| Buffer::from_slice(&ctx, "b", &vec![0.0f32; n]).unwrap();
    let (d, a, p, gd, ga, out) = (buf(100), buf(100), buf(100), buf(100), buf(100), buf(2));
    let small = dl.scratch(&ctx, 100).unwrap();
    let good = DepthPriorLossSettings {
        kind: DepthPriorLossKind::Pearson,
        disparity: false,
        lambda: 1.0,
        accumulate_depth: false,
    };
    let try_ = |input: DepthPriorInput, s: DepthPriorLossSettings| {
        let mut rec = Recorder::new(&ctx).unwrap();
        dl.record(&mut rec, input, &s, &small, &gd, &ga, &out).is_err()
    };
    let input = DepthPriorInput { depth: &d, alpha: &a, prior: &p, width: 10, height: 10 };
    assert!(!try_(input, good), "a good call was refused");
    assert!(try_(DepthPriorInput { width: 11, ..input }, good), "image past the scratch and buffers");
    assert!(try_(DepthPriorInput { width: 0, ..input }, good), "empty image");
    assert!(try_(input, DepthPriorLossSettings { lambda: f32::NAN, ..good }), "NaN weight");
    let patch = |layout| DepthPriorLossSettings {
        kind: DepthPriorLossKind::PatchPearson { layout, global: 0.05, local: 0.15 },
        ..good
    };
    assert!(try_(input, patch((4, 0, 0))), "patch side 4");
    assert!(try_(input, patch((5, 5, 0))), "offset of a whole side");
    let aligned =
        DepthPriorLossSettings { kind: DepthPriorLossKind::Aligned { scale: f32::INFINITY, offset: 0.0 }, ..good };
    assert!(try_(input, aligned), "infinite scale");
    assert!(dl.scratch(&ctx, 0).is_err());
    common::assert_validation_clean(&ctx);
}
