//! Feature-map loss (bilinear align_corners resize, L1 / cosine) and the 1×1 feature decoder:
//! the f64 reference against hand values and finite differences, the GPU against the reference.

mod common;

use common::Rng;
use vksplat::kernels::{
    finite_loss, resize_taps_f32, Adam, AdamStep, FeatureDecoderParams, FeatureLoss, FeatureLossConfig,
    FeatureLossKind, FeatureLossShape, GpuFeatureDecoder, DECODER_LR,
};
use vksplat::reference::feature_loss::{
    cosine_and_gradient, decode, decode_backward, decoded_feature_loss, feature_loss, resize_bilinear,
    resize_bilinear_adjoint, resize_taps, FeatureLossSizes, COSINE_EPS,
};
use vksplat::vk::{Buffer, Recorder};

const KINDS: [FeatureLossKind; 2] = [FeatureLossKind::L1, FeatureLossKind::Cosine];

/// Uniform in [lo, hi).
fn uniform(rng: &mut Rng, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64
}

fn random_vec(rng: &mut Rng, n: usize, lo: f64, hi: f64) -> Vec<f64> {
    (0..n).map(|_| uniform(rng, lo, hi)).collect()
}

/// f32-representable f64 values (so the GPU and the reference see the same inputs).
fn f32_vec(rng: &mut Rng, n: usize, lo: f64, hi: f64) -> Vec<f64> {
    random_vec(rng, n, lo, hi).into_iter().map(|v| f64::from(v as f32)).collect()
}

fn to_f32(v: &[f64]) -> Vec<f32> {
    v.iter().map(|&x| x as f32).collect()
}

/// A target for `render` resized to the target size: for L1, the resized render plus offsets of
/// 0.02..1 in magnitude (no element near the |r − t| kink, where f32 and f64 may disagree on the
/// sign); for cosine, a noisy copy (correlated, like a real pair) or independent values.
fn target_for(rng: &mut Rng, kind: FeatureLossKind, resized: &[f64]) -> Vec<f64> {
    match kind {
        FeatureLossKind::L1 => resized
            .iter()
            .map(|&r| {
                let off = uniform(rng, 0.02, 1.0) * if rng.below(2) == 0 { 1.0 } else { -1.0 };
                f64::from((r + off) as f32)
            })
            .collect(),
        FeatureLossKind::Cosine if rng.below(2) == 0 => {
            resized.iter().map(|&r| f64::from((r + uniform(rng, -0.5, 0.5)) as f32)).collect()
        }
        FeatureLossKind::Cosine => f32_vec(rng, resized.len(), -1.0, 1.0),
    }
}

/// `(C render, K target, H, W, h, w)`: odd sizes, 1×1, identity, up- and downsampling, h or w = 1.
const SHAPES: [(u32, u32, u32, u32, u32, u32); 12] = [
    (3, 3, 1, 1, 1, 1),
    (4, 4, 7, 5, 7, 5),
    (1, 1, 5, 7, 11, 13),
    (5, 5, 13, 9, 4, 3),
    (3, 3, 6, 8, 1, 5),
    (2, 2, 6, 8, 4, 1),
    (3, 3, 1, 9, 3, 4),
    (6, 6, 9, 1, 1, 1),
    (8, 8, 40, 30, 23, 61),
    (16, 16, 64, 48, 32, 24),
    (3, 3, 33, 17, 100, 51),
    (7, 7, 1, 1, 5, 6),
];

// ---------------------------------------------------------------------------------------------
// The reference.

#[test]
fn resize_hand_values() {
    // 1×4 → 1×7: every half step.
    let r = resize_bilinear(&[0.0, 1.0, 2.0, 3.0], 1, 1, 4, 1, 7);
    assert_eq!(r, vec![0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0]);
    // 2×2 → 3×3: corners kept, edges and centre averaged.
    let r = resize_bilinear(&[0.0, 2.0, 4.0, 6.0], 1, 2, 2, 3, 3);
    assert_eq!(r, vec![0.0, 1.0, 2.0, 2.0, 3.0, 4.0, 4.0, 5.0, 6.0]);
    // Down to one sample: align_corners takes the first (scale 0), like PyTorch.
    let r = resize_bilinear(&[5.0, 1.0, 2.0, 3.0, 4.0, 9.0], 2, 1, 3, 1, 1);
    assert_eq!(r, vec![5.0, 3.0]);
    // 1×1 → 2×3: constant.
    assert_eq!(resize_bilinear(&[7.5], 1, 1, 1, 2, 3), vec![7.5; 6]);
    // 5 → 3: samples 0, 2, 4.
    assert_eq!(resize_bilinear(&[1.0, 2.0, 3.0, 4.0, 5.0], 1, 1, 5, 1, 3), vec![1.0, 3.0, 5.0]);
    // The identity is exact, and its taps have zero second weight.
    let mut rng = Rng::for_test("resize_identity");
    let img = random_vec(&mut rng, 3 * 7 * 5, -1.0, 1.0);
    assert_eq!(resize_bilinear(&img, 3, 7, 5, 7, 5), img);
    assert!(resize_taps(9, 9).iter().enumerate().all(|(i, t)| t.i0 == i && t.w1 == 0.0 && t.w0 == 1.0));
    for (i, t) in resize_taps_f32(9, 9).into_iter().enumerate() {
        assert_eq!(t, (i as u32, (i as u32 + 1).min(8), 1.0, 0.0));
    }
    // The GPU's f32 taps are PyTorch's: scale (in − 1)/(out − 1) in f32, times the index.
    for (input, output) in [(7u32, 3u32), (3, 7), (100, 51), (33, 100), (1, 5), (5, 1), (17, 17)] {
        let (t32, t64) = (resize_taps_f32(input, output), resize_taps(input as usize, output as usize));
        for (a, b) in t32.iter().zip(&t64) {
            let same_cell = a.0 as usize == b.i0 && a.1 as usize == b.i1;
            // Where f32 rounds s just below an integer, the tap moves one cell with w1 ≈ 1.
            let moved = a.0 as usize + 1 == b.i0 && (1.0 - f64::from(a.3)).abs() < 1e-5 && b.w1 < 1e-5;
            assert!(same_cell || moved, "{input}→{output}: f32 tap {a:?} vs f64 {b:?}");
            if same_cell {
                assert!((f64::from(a.3) - b.w1).abs() < 1e-5, "{input}→{output}: {a:?} vs {b:?}");
            }
        }
    }
}

#[test]
fn resize_adjoint_is_the_transpose() {
    let mut rng = Rng::for_test("resize_adjoint");
    for &(_, k, hh, ww, h, w) in &SHAPES {
        let (k, hh, ww, h, w) = (k as usize, hh as usize, ww as usize, h as usize, w as usize);
        let x = random_vec(&mut rng, k * hh * ww, -1.0, 1.0);
        let y = random_vec(&mut rng, k * h * w, -1.0, 1.0);
        let rx = resize_bilinear(&x, k, hh, ww, h, w);
        let aty = resize_bilinear_adjoint(&y, k, hh, ww, h, w);
        let lhs: f64 = rx.iter().zip(&y).map(|(a, b)| a * b).sum();
        let rhs: f64 = x.iter().zip(&aty).map(|(a, b)| a * b).sum();
        assert!((lhs - rhs).abs() <= 1e-12 * lhs.abs().max(1.0), "{hh}×{ww}→{h}×{w}: {lhs} vs {rhs}");
    }
}

/// Worst relative error of `grad` against central differences of `f` at `x` (every element
/// when there are few, else a sample).
/// `floor` bounds the scale below (a cosine over one channel has a gradient of ~0 everywhere).
fn fd_error(x: &[f64], grad: &[f64], floor: f64, f: impl Fn(&[f64]) -> f64) -> f64 {
    let eps = 1e-6;
    let scale = grad.iter().fold(0.0f64, |m, g| m.max(g.abs())).max(floor).max(1e-300);
    let mut worst: f64 = 0.0;
    for i in (0..x.len()).step_by(1 + x.len() / 60) {
        let (mut plus, mut minus) = (x.to_vec(), x.to_vec());
        plus[i] += eps;
        minus[i] -= eps;
        let fd = (f(&plus) - f(&minus)) / (2.0 * eps);
        worst = worst.max((fd - grad[i]).abs() / scale);
    }
    worst
}

#[test]
fn reference_gradients_match_finite_differences() {
    let mut rng = Rng::for_test("feature_loss_fd");
    let mut worst_all: f64 = 0.0;
    for &(_, k, hh, ww, h, w) in &SHAPES[..8] {
        let sizes = FeatureLossSizes {
            channels: k as usize,
            height: hh as usize,
            width: ww as usize,
            target_height: h as usize,
            target_width: w as usize,
        };
        for kind in KINDS {
            let render = random_vec(&mut rng, sizes.channels * sizes.height * sizes.width, -1.0, 1.0);
            let resized = resize_bilinear(&render, sizes.channels, sizes.height, sizes.width, h as usize, w as usize);
            let target = target_for(&mut rng, kind, &resized);
            let lambda = uniform(&mut rng, 0.1, 2.0);
            let base = feature_loss(&render, &target, sizes, kind, lambda);
            assert!((base.loss - lambda * base.raw).abs() <= 1e-15 * base.loss.abs());
            let floor = lambda / (h * w) as f64;
            let err = fd_error(&render, &base.grad, floor, |r| feature_loss(r, &target, sizes, kind, lambda).loss);
            assert!(err < 1e-6, "{kind:?} {hh}×{ww}→{h}×{w}: gradient error {err:e} of max |grad|");
            worst_all = worst_all.max(err);
        }
    }
    eprintln!("feature loss reference vs finite differences: worst error {worst_all:e} of max |grad|");
}

#[test]
fn cosine_matches_its_definition_and_eps() {
    let mut rng = Rng::for_test("cosine_eps");
    let r = random_vec(&mut rng, 9, -1.0, 1.0);
    let t = random_vec(&mut rng, 9, -1.0, 1.0);
    let (cos, grad) = cosine_and_gradient(&r, &t, COSINE_EPS);
    let dot: f64 = r.iter().zip(&t).map(|(a, b)| a * b).sum();
    let n = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
    assert!((cos - dot / (n(&r) * n(&t))).abs() < 1e-15);
    let err = fd_error(&r, &grad, 0.0, |r| cosine_and_gradient(r, &t, COSINE_EPS).0);
    assert!(err < 1e-7, "{err:e}");
    // Parallel vectors: cos 1, gradient 0. A zero render vector: cos 0 (eps), finite gradient.
    let (c, g) = cosine_and_gradient(&[2.0, 4.0], &[1.0, 2.0], COSINE_EPS);
    assert!((c - 1.0).abs() < 1e-15 && g.iter().all(|v| v.abs() < 1e-15), "{c} {g:?}");
    let (c, g) = cosine_and_gradient(&[0.0, 0.0], &[1.0, 2.0], COSINE_EPS);
    assert_eq!(c, 0.0);
    assert!(g.iter().all(|v| v.is_finite()));
    // Below eps the norm is clamped: cos = r·t / (eps |t|).
    let (c, _) = cosine_and_gradient(&[1e-9, 0.0], &[1.0, 0.0], COSINE_EPS);
    assert!((c - 0.1).abs() < 1e-12, "{c}");
}

#[test]
fn decoder_reference_gradients_match_finite_differences() {
    let mut rng = Rng::for_test("decoder_fd");
    let mut worst_all: f64 = 0.0;
    for &(c_in, k, hh, ww, h, w) in
        &[(3usize, 5usize, 4usize, 6usize, 3usize, 7usize), (1, 4, 5, 3, 5, 3), (6, 2, 1, 1, 2, 2)]
    {
        let sizes = FeatureLossSizes { channels: k, height: hh, width: ww, target_height: h, target_width: w };
        let pixels = hh * ww;
        for kind in KINDS {
            let render = random_vec(&mut rng, c_in * pixels, -1.0, 1.0);
            let weight = random_vec(&mut rng, k * c_in, -0.8, 0.8);
            let bias = random_vec(&mut rng, k, -0.3, 0.3);
            let decoded = decode(&weight, &bias, &render, c_in, pixels);
            let target = target_for(&mut rng, kind, &resize_bilinear(&decoded, k, hh, ww, h, w));
            let lambda = 0.7;
            let full = |r: &[f64], wt: &[f64], b: &[f64]| {
                decoded_feature_loss(r, c_in, Some((wt, b)), &target, sizes, kind, lambda).loss
            };
            let base = decoded_feature_loss(&render, c_in, Some((&weight, &bias)), &target, sizes, kind, lambda);
            let floor = lambda / (h * w) as f64;
            let e_r = fd_error(&render, &base.grad_render, floor, |r| full(r, &weight, &bias));
            let e_w = fd_error(&weight, &base.grad_weight, floor, |wt| full(&render, wt, &bias));
            let e_b = fd_error(&bias, &base.grad_bias, floor, |b| full(&render, &weight, b));
            for (what, e) in [("render", e_r), ("weight", e_w), ("bias", e_b)] {
                assert!(e < 1e-6, "{kind:?} decoder {c_in}→{k} {hh}×{ww}→{h}×{w}: d/d{what} error {e:e}");
                worst_all = worst_all.max(e);
            }
        }
    }
    // decode_backward is the transpose of decode in the features.
    let (c_in, k, p) = (4, 3, 10);
    let weight = random_vec(&mut rng, k * c_in, -1.0, 1.0);
    let x = random_vec(&mut rng, c_in * p, -1.0, 1.0);
    let y = random_vec(&mut rng, k * p, -1.0, 1.0);
    let dx = decode(&weight, &vec![0.0; k], &x, c_in, p);
    let g = decode_backward(&weight, &x, &y, c_in, k, p);
    let lhs: f64 = dx.iter().zip(&y).map(|(a, b)| a * b).sum();
    let rhs: f64 = x.iter().zip(&g.features).map(|(a, b)| a * b).sum();
    assert!((lhs - rhs).abs() < 1e-12);
    eprintln!("decoder reference vs finite differences: worst error {worst_all:e} of max |grad|");
}

// ---------------------------------------------------------------------------------------------
// The GPU.

struct Case {
    shape: FeatureLossShape,
    render: Vec<f64>,
    target: Vec<f64>,
    decoder: Option<FeatureDecoderParams>,
    config: FeatureLossConfig,
}

impl Case {
    fn random(rng: &mut Rng, dims: (u32, u32, u32, u32, u32, u32), kind: FeatureLossKind, decoder: bool) -> Self {
        let (c, k, hh, ww, h, w) = dims;
        let k = if decoder { k + 1 + rng.below(4) } else { k };
        let shape = FeatureLossShape {
            channels: c,
            height: hh,
            width: ww,
            target_channels: k,
            target_height: h,
            target_width: w,
        };
        let mut render = f32_vec(rng, shape.render_len(), -1.0, 1.0);
        if kind == FeatureLossKind::Cosine {
            // Keep the resized vectors away from 0, where the cosine's gradient (∝ 1/|r|) loses
            // f32 digits to cancellation (most with one channel, where it is 0 in exact
            // arithmetic): channel 0 in [0.3, 1).
            let plane = (hh * ww) as usize;
            render[..plane].iter_mut().for_each(|v| *v = f64::from(uniform(rng, 0.3, 1.0) as f32));
        }
        let decoder = decoder.then(|| FeatureDecoderParams::kaiming_uniform(c, k, rng.next_u64()).unwrap());
        let decoded = match &decoder {
            Some(d) => decode(&f64s(&d.weight), &f64s(&d.bias), &render, c as usize, (hh * ww) as usize),
            None => render.clone(),
        };
        let resized = resize_bilinear(&decoded, k as usize, hh as usize, ww as usize, h as usize, w as usize);
        let target = target_for(rng, kind, &resized);
        let lambda = [1.0f32, 0.5, 0.05][rng.below(3) as usize];
        Case { shape, render, target, decoder, config: FeatureLossConfig { kind, lambda } }
    }

    fn reference(&self) -> vksplat::reference::feature_loss::DecodedLossReference {
        let s = self.shape;
        let sizes = FeatureLossSizes {
            channels: s.target_channels as usize,
            height: s.height as usize,
            width: s.width as usize,
            target_height: s.target_height as usize,
            target_width: s.target_width as usize,
        };
        let (w, b) = match &self.decoder {
            Some(d) => (f64s(&d.weight), f64s(&d.bias)),
            None => (Vec::new(), Vec::new()),
        };
        let dec = self.decoder.as_ref().map(|_| (w.as_slice(), b.as_slice()));
        decoded_feature_loss(
            &self.render,
            s.channels as usize,
            dec,
            &self.target,
            sizes,
            self.config.kind,
            f64::from(self.config.lambda),
        )
    }
}

fn f64s(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| f64::from(x)).collect()
}

/// Max |got − want| / max(max |want|, floor) (∞ if anything is not finite).
fn scaled_error(got: &[f32], want: &[f64], floor: f64) -> f64 {
    assert_eq!(got.len(), want.len());
    let scale = want.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(floor).max(1e-30);
    got.iter()
        .zip(want)
        .map(|(g, w)| if g.is_finite() { (f64::from(*g) - w).abs() / scale } else { f64::INFINITY })
        .fold(0.0, f64::max)
}

fn loss() -> &'static FeatureLoss {
    static LOSS: common::PerContext<FeatureLoss> = common::PerContext::new();
    LOSS.get(|ctx| FeatureLoss::new(ctx).expect("feature loss pipelines"))
}

#[test]
fn gpu_loss_matches_reference() {
    let ctx = common::ctx();
    let mut rng = Rng::for_test("feature_loss_gpu");
    let (mut worst_loss, mut worst_grad, mut worst_dw, mut worst_db) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for &dims in &SHAPES {
        for kind in KINDS {
            for decoder in [false, true] {
                let case = Case::random(&mut rng, dims, kind, decoder);
                let tag = format!("{:?} {kind:?} decoder {decoder} λ {}", case.shape, case.config.lambda);
                let want = case.reference();
                let got = loss()
                    .run(
                        &ctx,
                        &to_f32(&case.render),
                        &to_f32(&case.target),
                        case.shape,
                        case.config,
                        case.decoder.as_ref(),
                    )
                    .unwrap_or_else(|e| panic!("{tag}: {e}"));
                // Relative error, floored at 1e-3 of the loss's scale (λ; raw: 1): a cosine loss
                // of nearly parallel features is 1 − cos, which f32 computes with an absolute
                // error of ~1e-8 (seen: 1.72377e-5 vs 1.72381e-5 at λ 0.05).
                let lambda = f64::from(case.config.lambda);
                let e_loss = (f64::from(got.loss) - want.loss).abs() / want.loss.abs().max(1e-3 * lambda).max(1e-30);
                assert!(e_loss < 2e-5, "{tag}: loss {} vs {} ({e_loss:e})", got.loss, want.loss);
                assert!(
                    (f64::from(got.raw) - want.raw).abs() <= 2e-5 * want.raw.abs().max(1e-3),
                    "{tag}: raw {} vs {}",
                    got.raw,
                    want.raw
                );
                // The natural size of a gradient element: λ / (elements or pixels averaged).
                let s = case.shape;
                let floor = f64::from(case.config.lambda) / f64::from(s.target_height * s.target_width);
                let e_grad = scaled_error(&got.grad_render, &want.grad_render, floor);
                assert!(e_grad < 1e-4, "{tag}: d/d render error {e_grad:e} of max |grad|");
                if e_grad > 1e-5 {
                    eprintln!("{tag}: d/d render error {e_grad:e}");
                }
                worst_loss = worst_loss.max(e_loss);
                worst_grad = worst_grad.max(e_grad);
                if decoder {
                    let (e_w, e_b) = (
                        scaled_error(&got.grad_weight, &want.grad_weight, floor),
                        scaled_error(&got.grad_bias, &want.grad_bias, floor),
                    );
                    assert!(e_w < 1e-4 && e_b < 1e-4, "{tag}: dW error {e_w:e}, db error {e_b:e}");
                    worst_dw = worst_dw.max(e_w);
                    worst_db = worst_db.max(e_b);
                } else {
                    assert!(got.grad_weight.is_empty() && got.grad_bias.is_empty());
                }
            }
        }
    }
    eprintln!(
        "GPU vs reference, worst: loss rel {worst_loss:e}, d/d render {worst_grad:e}, dW {worst_dw:e}, db {worst_db:e} \
         (of max |grad|)"
    );
    common::assert_validation_clean(&ctx);
}

#[test]
fn identity_resize_gradient_is_the_pixel_gradient() {
    // H = h, W = w: the resize and its adjoint are exact copies, so d/d render is exactly the
    // per-pixel loss gradient (L1: ±λ/count or 0 bit for bit).
    let ctx = common::ctx();
    let mut rng = Rng::for_test("feature_loss_identity");
    let (c, hh, ww) = (5u32, 19u32, 23u32);
    let shape = FeatureLossShape {
        channels: c,
        height: hh,
        width: ww,
        target_channels: c,
        target_height: hh,
        target_width: ww,
    };
    let render = f32_vec(&mut rng, shape.render_len(), -1.0, 1.0);
    let mut target = target_for(&mut rng, FeatureLossKind::L1, &render);
    target[7] = render[7]; // |r − t| = 0: gradient exactly 0
    let lambda = 0.25f32;
    let got = loss()
        .run(
            &ctx,
            &to_f32(&render),
            &to_f32(&target),
            shape,
            FeatureLossConfig { kind: FeatureLossKind::L1, lambda },
            None,
        )
        .unwrap();
    let step = lambda * (1.0 / f64::from(shape.render_len() as u32)) as f32;
    for (i, g) in got.grad_render.iter().enumerate() {
        let d = render[i] - target[i];
        let want = if d > 0.0 {
            step
        } else if d < 0.0 {
            -step
        } else {
            0.0
        };
        assert_eq!(g.to_bits(), want.to_bits(), "element {i}: {g} vs {want}");
    }
    common::assert_validation_clean(&ctx);
}

#[test]
fn gpu_loss_is_deterministic() {
    let ctx = common::ctx();
    let mut rng = Rng::for_test("feature_loss_deterministic");
    for kind in KINDS {
        let case = Case::random(&mut rng, (6, 6, 37, 29, 61, 45), kind, true);
        let run = || {
            loss()
                .run(&ctx, &to_f32(&case.render), &to_f32(&case.target), case.shape, case.config, case.decoder.as_ref())
                .unwrap()
        };
        let (a, b) = (run(), run());
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!((a.loss.to_bits(), a.raw.to_bits()), (b.loss.to_bits(), b.raw.to_bits()));
        assert_eq!(bits(&a.grad_render), bits(&b.grad_render));
        assert_eq!(bits(&a.grad_weight), bits(&b.grad_weight));
        assert_eq!(bits(&a.grad_bias), bits(&b.grad_bias));
    }
    common::assert_validation_clean(&ctx);
}

#[test]
fn nan_input_makes_the_loss_nan_and_run_errors() {
    let ctx = common::ctx();
    let mut rng = Rng::for_test("feature_loss_nan");
    for kind in KINDS {
        for decoder in [false, true] {
            for (in_render, bad) in [(true, f32::NAN), (false, f32::NAN), (true, f32::INFINITY)] {
                let case = Case::random(&mut rng, (3, 3, 9, 7, 5, 4), kind, decoder);
                let (mut r, mut t) = (to_f32(&case.render), to_f32(&case.target));
                if in_render {
                    let i = rng.below(r.len() as u32) as usize;
                    r[i] = bad;
                } else {
                    let i = rng.below(t.len() as u32) as usize;
                    t[i] = bad;
                }
                let tag =
                    format!("{kind:?} decoder {decoder} {bad} in the {}", if in_render { "render" } else { "target" });
                let (values, _) =
                    loss().run_unchecked(&ctx, &r, &t, case.shape, case.config, case.decoder.as_ref()).unwrap();
                assert!(!values[0].is_finite() && !values[1].is_finite(), "{tag}: loss {values:?}");
                let err = loss().run(&ctx, &r, &t, case.shape, case.config, case.decoder.as_ref());
                assert!(err.is_err(), "{tag}: run accepted a non-finite loss");
                assert!(finite_loss(&values).is_err());
            }
        }
    }
    assert_eq!(finite_loss(&[0.5, 1.0]).unwrap(), (0.5, 1.0));
    assert!(finite_loss(&[0.5]).is_err());
    common::assert_validation_clean(&ctx);
}

#[test]
fn bad_arguments_are_errors() {
    let ctx = common::ctx();
    let l = loss();
    let shape =
        FeatureLossShape { channels: 3, height: 4, width: 5, target_channels: 3, target_height: 2, target_width: 2 };
    let r = vec![0.5f32; shape.render_len()];
    let t = vec![0.25f32; shape.target_len()];
    let cfg = FeatureLossConfig::default();
    assert!(l.run(&ctx, &r, &t, shape, cfg, None).is_ok());
    assert!(l.run(&ctx, &r[1..], &t, shape, cfg, None).is_err(), "short render");
    assert!(l.run(&ctx, &r, &t[1..], shape, cfg, None).is_err(), "short target");
    for bad in [
        FeatureLossShape { target_channels: 4, ..shape },
        FeatureLossShape { width: 0, ..shape },
        FeatureLossShape { target_height: 0, ..shape },
        FeatureLossShape { channels: 0, target_channels: 0, ..shape },
    ] {
        let (r, t) = (vec![0.5f32; bad.render_len()], vec![0.25f32; bad.target_len()]);
        assert!(l.run(&ctx, &r, &t, bad, cfg, None).is_err(), "{bad:?}");
    }
    for lambda in [-1.0f32, f32::NAN, f32::INFINITY] {
        assert!(l.run(&ctx, &r, &t, shape, FeatureLossConfig { lambda, ..cfg }, None).is_err(), "λ {lambda}");
    }
    // A decoder whose channels do not fit the shape.
    let d = FeatureDecoderParams::kaiming_uniform(3, 4, 1).unwrap();
    assert!(l.run(&ctx, &r, &t, shape, cfg, Some(&d)).is_err(), "decoder 3→4 against 3 target channels");
    let s4 = FeatureLossShape { target_channels: 4, ..shape };
    let t4 = vec![0.25f32; s4.target_len()];
    assert!(l.run(&ctx, &r, &t4, s4, cfg, Some(&d)).is_ok());
    assert!(FeatureDecoderParams::kaiming_uniform(0, 4, 1).is_err());
    assert!(FeatureDecoderParams::from_flat(3, 4, &[0.0; 15]).is_err());
    assert!(FeatureLossKind::parse("l2").is_err());
    assert_eq!(FeatureLossKind::parse("cosine").unwrap(), FeatureLossKind::Cosine);
    // Scratch made without a decoder, recorded with one.
    let gd = GpuFeatureDecoder::upload(&ctx, &d).unwrap();
    let scratch = l.scratch(&ctx, s4, None);
    assert!(scratch.is_err(), "no decoder but 3 → 4 channels");
    let scratch = l.scratch(&ctx, s4, Some(&gd)).unwrap();
    let (rb, tb) = (Buffer::from_slice(&ctx, "r", &r).unwrap(), Buffer::from_slice(&ctx, "t", &t4).unwrap());
    let (gb, ob) =
        (Buffer::with_len::<f32>(&ctx, "g", r.len()).unwrap(), Buffer::with_len::<f32>(&ctx, "o", 2).unwrap());
    let small = Buffer::with_len::<f32>(&ctx, "small", 3).unwrap();
    let one = Buffer::with_len::<f32>(&ctx, "one", 1).unwrap();
    let mut rec = Recorder::new(&ctx).unwrap();
    assert!(l.record(&mut rec, &rb, &tb, cfg, None, &scratch, &gb, &ob).is_err(), "decoder missing at record time");
    assert!(l.record(&mut rec, &small, &tb, cfg, Some(&gd), &scratch, &gb, &ob).is_err(), "short render buffer");
    assert!(l.record(&mut rec, &rb, &tb, cfg, Some(&gd), &scratch, &gb, &small).is_ok(), "3 floats hold the loss");
    assert!(l.record(&mut rec, &rb, &tb, cfg, Some(&gd), &scratch, &gb, &one).is_err(), "1-float loss buffer");
    drop(rec);
    common::assert_validation_clean(&ctx);
}

#[test]
fn decoder_init_forward_and_adam_step() {
    let ctx = common::ctx();
    let mut rng = Rng::for_test("decoder_adam");
    // Kaiming-uniform: U(−1/√C, 1/√C), deterministic per seed.
    let (c_in, k) = (64u32, 48u32);
    let seed = rng.next_u64();
    let d = FeatureDecoderParams::kaiming_uniform(c_in, k, seed).unwrap();
    assert_eq!(d, FeatureDecoderParams::kaiming_uniform(c_in, k, seed).unwrap());
    assert_ne!(d, FeatureDecoderParams::kaiming_uniform(c_in, k, seed ^ 1).unwrap());
    let bound = 1.0 / (c_in as f32).sqrt();
    assert!(d.weight.iter().chain(&d.bias).all(|v| v.abs() <= bound));
    let mean = d.weight.iter().map(|&v| f64::from(v)).sum::<f64>() / d.weight.len() as f64;
    let var = d.weight.iter().map(|&v| (f64::from(v) - mean).powi(2)).sum::<f64>() / d.weight.len() as f64;
    let want_var = f64::from(bound * bound) / 3.0;
    assert!(mean.abs() < 0.05 * f64::from(bound) && (var / want_var - 1.0).abs() < 0.1, "mean {mean}, var {var}");
    assert_eq!(FeatureDecoderParams::from_flat(c_in, k, &d.flat()).unwrap(), d);

    // Forward on the GPU against the reference.
    let (c_in, k, pixels) = (5u32, 7u32, 1000u32);
    let d = FeatureDecoderParams::kaiming_uniform(c_in, k, seed).unwrap();
    let features = f32_vec(&mut rng, (c_in * pixels) as usize, -2.0, 2.0);
    let gd = GpuFeatureDecoder::upload(&ctx, &d).unwrap();
    let fb = Buffer::from_slice(&ctx, "features", &to_f32(&features)).unwrap();
    let out = Buffer::with_len::<f32>(&ctx, "decoded", (k * pixels) as usize).unwrap();
    let mut rec = Recorder::new(&ctx).unwrap();
    rec.fill(&out, 0x7FC0_0000, None).unwrap();
    loss().decoder().record_forward(&mut rec, &gd, &fb, &out, pixels).unwrap();
    rec.submit_and_wait().unwrap();
    let want = decode(&f64s(&d.weight), &f64s(&d.bias), &features, c_in as usize, pixels as usize);
    let e = scaled_error(&out.download::<f32>((k * pixels) as usize).unwrap(), &want, 0.0);
    assert!(e < 1e-6, "decoder forward error {e:e}");

    // One training step: the loss gradient, then Adam at the decoder rate. Adam's first step
    // moves every parameter with a nonzero gradient by lr against its sign.
    let shape = FeatureLossShape {
        channels: c_in,
        height: 20,
        width: 50,
        target_channels: k,
        target_height: 10,
        target_width: 25,
    };
    let target = to_f32(&f32_vec(&mut rng, shape.target_len(), -1.0, 1.0));
    let cfg = FeatureLossConfig { kind: FeatureLossKind::Cosine, lambda: 1.0 };
    let scratch = loss().scratch(&ctx, shape, Some(&gd)).unwrap();
    let tb = Buffer::from_slice(&ctx, "target", &target).unwrap();
    let grad = Buffer::with_len::<f32>(&ctx, "grad", shape.render_len()).unwrap();
    let lb = Buffer::with_len::<f32>(&ctx, "loss", 2).unwrap();
    let adam = Adam::new(&ctx).unwrap();
    let mut losses = Vec::new();
    for step in 1..=3u32 {
        let before = gd.download().unwrap().flat();
        let mut rec = Recorder::new(&ctx).unwrap();
        loss().record(&mut rec, &fb, &tb, cfg, Some(&gd), &scratch, &grad, &lb).unwrap();
        gd.record_adam(&mut rec, &adam, AdamStep::new(DECODER_LR, step)).unwrap();
        rec.submit_and_wait().unwrap();
        let (loss_value, _) = finite_loss(&lb.download::<f32>(2).unwrap()).unwrap();
        losses.push(loss_value);
        let after = gd.download().unwrap().flat();
        if step == 1 {
            let (gw, gb) = gd.download_grads().unwrap();
            for (i, g) in gw.iter().chain(&gb).enumerate() {
                let moved = f64::from(after[i]) - f64::from(before[i]);
                let want = -f64::from(DECODER_LR) * f64::from(g.signum());
                assert!(*g == 0.0 || (moved - want).abs() < 1e-6, "parameter {i}: moved {moved:e}, gradient {g:e}");
            }
        }
    }
    assert!(losses[2] < losses[0], "the decoder's loss does not fall: {losses:?}");
    common::assert_validation_clean(&ctx);
}
