//! Gaussian Grouping's identity loss (1×1 classifier D → K, softmax cross-entropy over ln K):
//! - the GPU pass against the f64 reference at random D, K (K = 2 and 256, D = 1, odd image
//!   sizes, a 1×1 image), outputs poisoned with NaN first so an unwritten element fails;
//! - bit-identical run to run;
//! - NaN / Inf in the render or the classifier, and a label ≥ K, never give a finite loss;
//! - the whole chain through the renderer (identity codes rendered as features, classifier,
//!   loss, backward) against central differences of the f64 reference for a tiny scene:
//!   gradients of the identity codes and of the geometry (means, scales, quaternions, opacity).

mod common;

use common::fd::{self, gpu_values, slots, Difference, KINDS};
use common::{renderer, Gen, Rng};

use vksplat::attributes::{AttributeSpec, IDENTITY};
use vksplat::camera::Camera;
use vksplat::kernels::{ClassifierParams, IdentityLoss};
use vksplat::reference::{self, identity_loss::identity_loss};
use vksplat::render::{
    BackwardMode, BackwardOptions, FeatureGradients, FeatureInput, GpuGradients, GpuScene, PixelGradients,
    RenderOptions,
};
use vksplat::scene::{sh_coeffs, GaussianScene};
use vksplat::vk::Buffer;

fn loss() -> &'static IdentityLoss {
    static LOSS: common::PerContext<IdentityLoss> = common::PerContext::new();
    LOSS.get(|ctx| IdentityLoss::new(ctx).expect("identity loss pipelines"))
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

struct Case {
    dim: u32,
    identity: Vec<f32>,
    labels: Vec<u32>,
    classifier: ClassifierParams,
    lambda: f32,
}

impl Case {
    fn random(rng: &mut Rng, dim: u32, classes: u32, pixels: usize) -> Self {
        let mut g = Gen(rng);
        let identity = (0..dim as usize * pixels).map(|_| g.range(-2.0, 2.0)).collect();
        let labels = (0..pixels).map(|_| g.below(classes)).collect();
        let seed = g.0.next_u64();
        let mut classifier = ClassifierParams::kaiming_uniform(dim, classes, seed).expect("classifier");
        // Larger than the init so the softmax is far from uniform.
        for w in classifier.weight.iter_mut().chain(classifier.bias.iter_mut()) {
            *w *= 3.0;
        }
        Self { dim, identity, labels, classifier, lambda: g.range(0.2, 2.0) }
    }

    fn reference(&self) -> reference::identity_loss::IdentityLossReference {
        identity_loss(
            &f64s(&self.identity),
            self.dim as usize,
            &self.labels,
            &f64s(&self.classifier.weight),
            &f64s(&self.classifier.bias),
            f64::from(self.lambda),
        )
    }
}

/// `(D, K, width, height)`.
const SHAPES: [(u32, u32, u32, u32); 10] = [
    (1, 2, 1, 1),
    (16, 256, 1, 1),
    (1, 2, 7, 5),
    (3, 7, 13, 9),
    (16, 2, 33, 17),
    (16, 256, 31, 7),
    (5, 256, 64, 48),
    (1, 256, 9, 11),
    (32, 3, 40, 30),
    (8, 33, 129, 3),
];

#[test]
fn gpu_loss_matches_reference() {
    let ctx = common::ctx();
    let mut rng = Rng::for_test("identity_loss_gpu");
    let (mut worst_loss, mut worst_grad, mut worst_dw, mut worst_db) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for &(dim, classes, w, h) in &SHAPES {
        let case = Case::random(&mut rng, dim, classes, (w * h) as usize);
        let tag = format!("D {dim} K {classes} {w}×{h} λ {}", case.lambda);
        let want = case.reference();
        let got = loss()
            .run(&ctx, &case.identity, &case.labels, &case.classifier, case.lambda)
            .unwrap_or_else(|e| panic!("{tag}: {e}"));
        let e_loss = (f64::from(got.loss) - want.loss).abs() / want.loss.abs().max(1e-30);
        assert!(e_loss < 1e-5, "{tag}: loss {} vs {} ({e_loss:e})", got.loss, want.loss);
        let e_raw = (f64::from(got.raw) - want.raw).abs() / want.raw.abs().max(1e-30);
        assert!(e_raw < 1e-5, "{tag}: raw {} vs {}", got.raw, want.raw);
        // The natural size of a gradient element: λ / (P ln K).
        let floor = f64::from(case.lambda) / (f64::from(w * h) * f64::from(classes).ln());
        let e_grad = scaled_error(&got.grad_identity, &want.grad_identity, floor);
        let e_w = scaled_error(&got.grad_weight, &want.grad_weight, floor);
        let e_b = scaled_error(&got.grad_bias, &want.grad_bias, floor);
        assert!(e_grad < 1e-4, "{tag}: dL/dE error {e_grad:e} of max |grad|");
        assert!(e_w < 1e-4 && e_b < 1e-4, "{tag}: dW error {e_w:e}, db error {e_b:e}");
        worst_loss = worst_loss.max(e_loss);
        worst_grad = worst_grad.max(e_grad);
        worst_dw = worst_dw.max(e_w);
        worst_db = worst_db.max(e_b);
    }
    eprintln!(
        "GPU vs reference, worst: loss rel {worst_loss:e}, dL/dE {worst_grad:e}, dW {worst_dw:e}, db {worst_db:e} (of \
         max |grad|)"
    );
    common::assert_validation_clean(&ctx);
}

#[test]
fn gpu_loss_is_deterministic() {
    let ctx = common::ctx();
    let mut rng = Rng::for_test("identity_loss_deterministic");
    let case = Case::random(&mut rng, 16, 40, 97 * 61);
    let a = loss().run(&ctx, &case.identity, &case.labels, &case.classifier, case.lambda).expect("run");
    let b = loss().run(&ctx, &case.identity, &case.labels, &case.classifier, case.lambda).expect("run");
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(a.loss.to_bits(), b.loss.to_bits());
    assert_eq!(bits(&a.grad_identity), bits(&b.grad_identity));
    assert_eq!(bits(&a.grad_weight), bits(&b.grad_weight));
    assert_eq!(bits(&a.grad_bias), bits(&b.grad_bias));
    common::assert_validation_clean(&ctx);
}

#[test]
fn non_finite_inputs_and_bad_labels_never_pass() {
    let ctx = common::ctx();
    let mut rng = Rng::for_test("identity_loss_nan");
    for what in ["nan render", "inf render", "-inf render", "nan weight", "inf bias", "label K"] {
        let mut case = Case::random(&mut rng, 4, 5, 9 * 7);
        let i = rng.below(case.labels.len() as u32) as usize;
        match what {
            "nan render" => case.identity[i] = f32::NAN,
            "inf render" => case.identity[i] = f32::INFINITY,
            "-inf render" => case.identity[i] = f32::NEG_INFINITY,
            "nan weight" => case.classifier.weight[3] = f32::NAN,
            "inf bias" => case.classifier.bias[1] = f32::INFINITY,
            _ => case.labels[i] = 5,
        }
        let (values, _) =
            loss().run_unchecked(&ctx, &case.identity, &case.labels, &case.classifier, case.lambda).expect("run");
        assert!(!values[0].is_finite() && !values[1].is_finite(), "{what}: loss {values:?}");
        let err = loss().run(&ctx, &case.identity, &case.labels, &case.classifier, case.lambda);
        assert!(err.is_err(), "{what}: run accepted a non-finite loss");
    }
    // Misuse: K = 1, a render of the wrong size.
    let one = ClassifierParams::kaiming_uniform(2, 1, 7).expect("params");
    assert!(loss().run(&ctx, &[0.0; 2], &[0], &one, 1.0).is_err(), "K = 1");
    let two = ClassifierParams::kaiming_uniform(2, 2, 7).expect("params");
    assert!(loss().run(&ctx, &[0.0; 3], &[0], &two, 1.0).is_err(), "render size");
    assert!(loss().run(&ctx, &[0.0; 2], &[0], &two, f32::NAN).is_err(), "λ NaN");
    common::assert_validation_clean(&ctx);
}

// ---------------------------------------------------------------------------------------------
// The chain through the renderer.

fn scene(g: &mut Gen, n: usize, dim: u32) -> GaussianScene {
    let mut s = GaussianScene { sh_degree: 0, ..GaussianScene::default() };
    let k = sh_coeffs(0);
    for _ in 0..n {
        s.means.push([0; 3].map(|_| g.range(-0.9, 0.9)));
        s.log_scales.push([0; 3].map(|_| g.range(0.15f32.ln(), 0.5f32.ln())));
        s.quats.push([0; 4].map(|_| g.range(-1.0, 1.0)));
        let o = g.range(0.3, 0.9);
        s.opacity_logits.push((o / (1.0 - o)).ln());
        s.sh.extend((0..3 * k).map(|_| g.range(-1.2, 1.2)));
    }
    let codes = (0..n * dim as usize).map(|_| g.range(-1.5, 1.5)).collect();
    s.add_attribute(AttributeSpec::identity(dim), codes).expect("identity");
    s
}

fn codes(s: &GaussianScene) -> Vec<f64> {
    f64s(s.attribute(IDENTITY).expect("identity"))
}

/// The f64 chain: reference identity render (background 0), classifier, loss.
fn chain_loss(s: &GaussianScene, cam: &Camera, dim: u32, labels: &[u32], cls: &ClassifierParams) -> f64 {
    let img = reference::render_features(s, cam, &codes(s), dim, &vec![0.0; dim as usize], 0).expect("render");
    identity_loss(&img.data, dim as usize, labels, &f64s(&cls.weight), &f64s(&cls.bias), 1.0).loss
}

/// Per splat visibility, tile rectangle, depth order and per pixel the blended splats.
fn signature(s: &GaussianScene, cam: &Camera) -> Vec<u64> {
    let p = reference::project(s, cam, 0).expect("project");
    let grid = reference::tile_grid(cam.width, cam.height, 16);
    let mut sig = Vec::new();
    for g in &p {
        let (lo, hi) = g.tile_rect;
        sig.push(u64::from(g.visible) | u64::from(lo[0]) << 8 | u64::from(lo[1]) << 24);
        sig.push(u64::from(hi[0]) | u64::from(hi[1]) << 16);
    }
    sig.extend(reference::depth_order(&p).into_iter().map(|i| i as u64));
    let lists = reference::tile_lists(&p, grid);
    for y in 0..cam.height {
        for x in 0..cam.width {
            let list = &lists[((y / 16) * grid[0] + x / 16) as usize];
            let end = reference::render3dgs::walk_pixel(&p, list, x, y, |st| sig.push(st.splat as u64));
            sig.push(u64::MAX - u64::from(end.n_contrib));
        }
    }
    sig
}

#[test]
fn chain_through_the_renderer_matches_finite_differences() {
    let ctx = common::ctx();
    let mut rng = Rng::for_test("identity_chain_fd");
    let (width, height, n, dim, classes) = (20u32, 16u32, 4usize, 3u32, 3u32);
    let mut g = Gen(&mut rng);
    let (s, cam) = (0..200)
        .find_map(|_| {
            let cam = common::orbit_camera(&mut g, width, height);
            let s = scene(&mut g, n, dim);
            let p = reference::project(&s, &cam, 0).expect("project");
            let clear = p.iter().filter(|x| x.visible).count() >= 2
                && !common::knife_edges(&p, width, height, 1e-4).iter().any(|&e| e);
            clear.then_some((s, cam))
        })
        .expect("a scene clear of the blend thresholds");
    let labels: Vec<u32> = (0..width * height).map(|_| g.below(classes)).collect();
    let mut cls = ClassifierParams::kaiming_uniform(dim, classes, g.0.next_u64()).expect("classifier");
    for w in &mut cls.weight {
        *w *= 3.0;
    }
    // GPU: render the codes, loss, backward.
    let mut r = renderer();
    let gpu = GpuScene::upload(&ctx, &s).expect("upload");
    let codes_buf = gpu.attribute(IDENTITY).expect("identity");
    let input = FeatureInput { features: codes_buf, channels: dim, background: &[] };
    let options = RenderOptions { background: [0.0; 3], active_sh_degree: None, poison: true, antialiased: false };
    let out = r.render_features(&gpu, &cam, &options, &input).expect("render");
    let l = loss().run(&ctx, &out.features, &labels, &cls, 1.0).expect("loss");
    let want_loss = chain_loss(&s, &cam, dim, &labels, &cls);
    assert!((f64::from(l.loss) - want_loss).abs() < 1e-4 * want_loss, "loss {} vs {want_loss}", l.loss);
    let grads = GpuGradients::new(&ctx, &gpu).expect("gradients");
    let out_codes = grads.attribute(IDENTITY).expect("identity gradient");
    let rgb = Buffer::from_slice(&ctx, "dL/drgb", &vec![0.0f32; 3 * (width * height) as usize]).expect("upload");
    let pixels = Buffer::from_slice(&ctx, "dL/dE", &l.grad_identity).expect("upload");
    let fg = FeatureGradients { features: codes_buf, pixels: &pixels, out: out_codes };
    let options = BackwardOptions { mode: BackwardMode::Deterministic };
    r.backward_with_features(&gpu, &PixelGradients::rgb(&rgb), &fg, &grads, &options).expect("backward");
    common::assert_validation_clean(&ctx);
    let host = grads.download().expect("download");

    // Identity codes: central differences (the loss is smooth in them).
    let base_codes = codes(&s);
    let got_codes = host.attribute(IDENTITY).expect("identity").to_vec();
    let mut worst_codes = 0.0f64;
    let largest_codes = got_codes.iter().fold(0.0f64, |m, v| m.max(f64::from(v.abs())));
    for i in 0..base_codes.len() {
        let h = 1e-4;
        let at = |d: f64| {
            let mut x = s.clone();
            x.extra.iter_mut().find(|a| a.spec.name == IDENTITY).expect("identity").values[i] =
                (base_codes[i] + d) as f32;
            chain_loss(&x, &cam, dim, &labels, &cls)
        };
        // The stepped code is rounded to f32: divide by the step actually taken.
        let (up, down) = (f64::from((base_codes[i] + h) as f32), f64::from((base_codes[i] - h) as f32));
        let fd = (at(h) - at(-h)) / (up - down);
        let got = f64::from(got_codes[i]);
        let err = (got - fd).abs() / fd.abs().max(1e-2 * largest_codes).max(1e-30);
        worst_codes = worst_codes.max(err);
        assert!(err < 1e-3, "identity code {i}: gpu {got:e} fd {fd:e} ({err:.1e})");
    }
    // Geometry: finite differences, steps that change a discrete decision skipped.
    let base = signature(&s, &cam);
    let (fd, skipped) = fd::finite_differences(
        &s,
        Difference::Central,
        |x| chain_loss(x, &cam, dim, &labels, &cls),
        |x| signature(x, &cam) == base,
    );
    let mut worst = [0.0f64; 4];
    let mut compared = 0;
    for kind_i in 0..4 {
        let got = gpu_values(&host, kind_i);
        let want = &fd[kind_i];
        let largest = want.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
        for (slot, (g, f)) in got.iter().zip(want).enumerate() {
            let Some(f) = f else { continue };
            compared += 1;
            assert!(g.is_finite(), "{} slot {slot} is {g}", KINDS[kind_i]);
            let err = (g - f).abs() / f.abs().max(1e-2 * largest).max(1e-30);
            worst[kind_i] = worst[kind_i].max(err);
            assert!(
                err <= 1e-3,
                "{} Gaussian {} slot {}: gpu {g:e} fd {f:e} (error {err:.1e})",
                KINDS[kind_i],
                slot / slots(kind_i, 0),
                slot % slots(kind_i, 0)
            );
        }
    }
    eprintln!(
        "chain vs finite differences, max relative errors: identity codes {worst_codes:.1e}, means {:.1e}, log_scales \
         {:.1e}, quats {:.1e}, opacity {:.1e}; {compared} geometry values compared, {skipped} skipped",
        worst[0], worst[1], worst[2], worst[3]
    );
}
