//! Gaussian Grouping's 3D identity consistency term (kNN by centre, KL between classifier
//! softmaxes of neighbours) on the GPU against the f64 reference:
//! - the kNN against brute force on random points (0, 1, k − 1, k and odd candidate counts,
//!   k = 1, 5, 16), exactly on integer grids full of ties (the tie rule: nearer, then earlier
//!   candidate), outputs poisoned first; a NaN centre is never a neighbour and a NaN query is
//!   an error;
//! - the loss and the gradients added into the identity and classifier gradient buffers
//!   (random starting values, untouched rows bit-equal) at random D, K (2 and 256), N;
//! - the GPU gradients against central differences of the f64 loss (codes, W, b);
//! - bit-identical run to run; NaN codes give an error; the seeded sampler's rules;
//! - the kNN's time at 1,000 queries × 200,000 candidates (printed).

mod common;

use common::{Gen, Rng};

use vksplat::kernels::{
    sample_consistency, ClassifierParams, ConsistencyBuffers, ConsistencySample, GpuClassifier, IdentityConsistency,
    NO_NEIGHBOUR,
};
use vksplat::reference::identity_consistency::{consistency_loss, knn};
use vksplat::vk::Buffer;

fn term() -> &'static IdentityConsistency {
    static T: common::PerContext<IdentityConsistency> = common::PerContext::new();
    T.get(|ctx| IdentityConsistency::new(ctx).expect("consistency pipelines"))
}

fn f64s(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| f64::from(x)).collect()
}

fn d2(means: &[f32], a: u32, b: u32) -> f64 {
    (0..3).map(|i| (f64::from(means[3 * a as usize + i]) - f64::from(means[3 * b as usize + i])).powi(2)).sum()
}

/// The GPU kNN of `sample` over `means`.
fn gpu_knn(means: &[f32], sample: &ConsistencySample, k: u32) -> (Vec<u32>, Vec<f32>) {
    let ctx = common::ctx();
    let n = (means.len() / 3) as u32;
    let buf =
        Buffer::from_slice(&ctx, "means", if means.is_empty() { &[0.0f32; 3][..] } else { means }).expect("means");
    let out = term().knn(&ctx, &buf, n, sample, k).expect("knn");
    common::assert_validation_clean(&ctx);
    out
}

fn random_sample(rng: &mut Rng, n: u32, candidates: u32, queries: u32) -> ConsistencySample {
    sample_consistency(n, candidates, queries, rng.next_u64())
}

#[test]
fn knn_matches_brute_force() {
    let mut rng = Rng::for_test("knn_matches_brute_force");
    for &(n, m, q, k) in &[
        (1u32, 1u32, 1u32, 5u32),
        (4, 4, 3, 5),
        (5, 5, 5, 5),
        (9, 7, 7, 5),
        (600, 333, 101, 5),
        (2001, 2001, 257, 16),
        (3000, 1777, 1000, 1),
        (50, 0, 0, 5),
    ] {
        let mut g = Gen(&mut rng);
        let means: Vec<f32> = (0..3 * n).map(|_| g.range(-1.0, 1.0)).collect();
        let sample = random_sample(&mut rng, n, m, q);
        let (nb, dist) = gpu_knn(&means, &sample, k);
        let want = knn(&f64s(&means), &sample.candidates, &sample.queries, k as usize);
        assert_eq!(nb.len(), want.len());
        let (mut swapped, mut worst) = (0usize, 0.0f64);
        for (s, (&got, &w)) in nb.iter().zip(&want).enumerate() {
            let query = sample.queries[s / k as usize];
            if w == NO_NEIGHBOUR {
                assert_eq!(got, NO_NEIGHBOUR, "slot {s}: a neighbour past the {m} candidates");
                continue;
            }
            assert!(got < n, "slot {s}: {got:#x} (poison or missing)");
            let (dg, dw) = (d2(&means, query, got), d2(&means, query, w));
            worst = worst.max((f64::from(dist[s]) - dg).abs());
            if got != w {
                // Only a near-tie in f32 may reorder: the distances must agree closely.
                swapped += 1;
                assert!((dg - dw).abs() <= 1e-6, "slot {s} of query {query}: {got} at {dg} vs {w} at {dw}");
            }
        }
        assert!(worst < 1e-5, "dist2 error {worst}");
        eprintln!("n {n} m {m} q {q} k {k}: near-tie swaps {swapped}, max dist2 error {worst:.2e}");
    }
}

#[test]
fn knn_ties_follow_the_rule_exactly() {
    let mut rng = Rng::for_test("knn_ties_follow_the_rule_exactly");
    for &(n, m, q, k) in &[(27u32, 27u32, 27u32, 16u32), (301, 200, 150, 5), (1001, 999, 500, 7)] {
        // Integer coordinates 0..3: squared distances are small integers (exact in f32), so
        // almost every neighbour list is decided by the tie rule.
        let means: Vec<f32> = (0..3 * n).map(|_| rng.below(3) as f32).collect();
        let sample = random_sample(&mut rng, n, m, q);
        let (nb, _) = gpu_knn(&means, &sample, k);
        assert_eq!(nb, knn(&f64s(&means), &sample.candidates, &sample.queries, k as usize), "n {n} m {m} k {k}");
    }
}

#[test]
fn nan_centres_are_never_neighbours() {
    let mut rng = Rng::for_test("nan_centres_are_never_neighbours");
    let n = 40u32;
    let mut g = Gen(&mut rng);
    let mut means: Vec<f32> = (0..3 * n).map(|_| g.range(-1.0, 1.0)).collect();
    means[3 * 7] = f32::NAN;
    means[3 * 9 + 1] = f32::INFINITY;
    let queries: Vec<u32> = (0..n).filter(|&i| i != 7 && i != 9).collect();
    let sample = ConsistencySample { candidates: (0..n).collect(), queries };
    let (nb, _) = gpu_knn(&means, &sample, 16);
    assert!(nb.iter().all(|&g| g < n && g != 7 && g != 9), "{nb:?}");
    assert_eq!(nb, knn(&f64s(&means), &sample.candidates, &sample.queries, 16));
    // A NaN query has no finite neighbour: apply refuses.
    let c = Case::random(&mut rng, n, 3, 4);
    let sample = ConsistencySample { candidates: (0..n).collect(), queries: vec![7] };
    let e = c.apply(&means, &sample).expect_err("NaN query");
    assert!(e.to_string().contains("NaN or Inf"), "{e}");
}

struct Case {
    n: u32,
    identity: Vec<f32>,
    classifier: ClassifierParams,
    lambda: f32,
    grad_identity0: Vec<f32>,
    grad_params0: Vec<f32>,
}

#[derive(Debug)]
struct Applied {
    loss: f32,
    raw: f32,
    neighbours: Vec<u32>,
    grad_identity: Vec<f32>,
    grad_params: Vec<f32>,
}

impl Case {
    fn random(rng: &mut Rng, n: u32, dim: u32, classes: u32) -> Self {
        Self::with_sharpness(rng, n, dim, classes, 3.0)
    }

    /// Classifier parameters `sharpness` × torch's init (3: far from uniform softmaxes).
    fn with_sharpness(rng: &mut Rng, n: u32, dim: u32, classes: u32, sharpness: f32) -> Self {
        let seed = rng.next_u64();
        let mut g = Gen(rng);
        let identity = (0..n * dim).map(|_| g.range(-2.0, 2.0)).collect();
        let mut classifier = ClassifierParams::kaiming_uniform(dim, classes, seed).expect("classifier");
        for w in classifier.weight.iter_mut().chain(classifier.bias.iter_mut()) {
            *w *= sharpness;
        }
        let grad_identity0 = (0..n * dim).map(|_| g.range(-1.0, 1.0)).collect();
        let grad_params0 = (0..classifier.len()).map(|_| g.range(-1.0, 1.0)).collect();
        Self { n, identity, classifier, lambda: g.range(0.5, 3.0), grad_identity0, grad_params0 }
    }

    fn apply(&self, means: &[f32], sample: &ConsistencySample) -> vksplat::error::Result<Applied> {
        let ctx = common::ctx();
        let gpu = GpuClassifier::upload(&ctx, &self.classifier)?;
        gpu.grads.upload(&self.grad_params0)?;
        let m = Buffer::from_slice(&ctx, "means", means)?;
        let e = Buffer::from_slice(&ctx, "identity", &self.identity)?;
        let ge = Buffer::from_slice(&ctx, "grad identity", &self.grad_identity0)?;
        let scene = ConsistencyBuffers { means: &m, identity: &e, grad_identity: &ge, len: self.n };
        let out = term().apply(&ctx, scene, &gpu, sample, 5, self.lambda)?;
        common::assert_validation_clean(&ctx);
        Ok(Applied {
            loss: out.loss,
            raw: out.raw,
            neighbours: out.neighbours,
            grad_identity: ge.download(self.grad_identity0.len())?,
            grad_params: gpu.grads.download(self.grad_params0.len())?,
        })
    }
}

/// Max |got − want| / max(max |want|, floor).
fn scaled_error(got: &[f64], want: &[f64], floor: f64) -> f64 {
    let scale = want.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(floor);
    got.iter()
        .zip(want)
        .map(|(g, w)| if g.is_finite() { (g - w).abs() / scale } else { f64::INFINITY })
        .fold(0.0, f64::max)
}

#[test]
fn loss_and_gradients_match_reference() {
    let mut rng = Rng::for_test("loss_and_gradients_match_reference");
    // (N, max points, queries, D, K, classifier sharpness)
    for &(n, m, q, dim, classes, sharp) in &[
        (1u32, 200_000u32, 1000u32, 3u32, 2u32, 3.0f32),
        (2, 200_000, 1000, 1, 5, 3.0),
        (7, 5, 3, 16, 4, 3.0),
        (301, 200_000, 1000, 16, 256, 3.0),
        (301, 200_000, 1000, 16, 256, 1.0),
        (3001, 1999, 1000, 16, 17, 3.0),
    ] {
        let mut g = Gen(&mut rng);
        let means: Vec<f32> = (0..3 * n).map(|_| g.range(-1.0, 1.0)).collect();
        let mut c = Case::with_sharpness(&mut rng, n, dim, classes, sharp);
        let sample = random_sample(&mut rng, n, m, q);
        // The starting gradients at the size of one pair's term, so that reading the added
        // part back (now − start, in f32) loses nothing to the start's rounding.
        let term = f64::from(c.lambda) / (f64::from(classes) * (sample.queries.len() * 5) as f64);
        for v in c.grad_identity0.iter_mut().chain(c.grad_params0.iter_mut()) {
            *v *= term as f32;
        }
        let got = c.apply(&means, &sample).expect("apply");
        let k = got.neighbours.len() / sample.queries.len();
        assert_eq!(k, 5.min(sample.candidates.len()));
        let want = consistency_loss(
            &f64s(&c.identity),
            dim as usize,
            &f64s(&c.classifier.weight),
            &f64s(&c.classifier.bias),
            &sample.queries,
            &got.neighbours,
            f64::from(c.lambda),
        );
        let loss_err = (f64::from(got.loss) - want.loss).abs() / want.loss.abs().max(1e-6);
        assert!(
            (f64::from(got.raw) * f64::from(c.lambda) - f64::from(got.loss)).abs()
                <= 1e-6 * f64::from(got.loss.abs().max(1e-6))
        );
        let delta = |now: &[f32], start: &[f32]| -> Vec<f64> {
            now.iter().zip(start).map(|(a, b)| f64::from(*a) - f64::from(*b)).collect()
        };
        let de = delta(&got.grad_identity, &c.grad_identity0);
        let dp = delta(&got.grad_params, &c.grad_params0);
        let nw = c.classifier.weight.len();
        // f32 rounding is relative to the uncancelled terms, λ/(K·pairs) each: near-equal
        // softmaxes (a tiny loss) cancel them, so the error floor is one term's size.
        let floor = f64::from(c.lambda) / (f64::from(classes) * got.neighbours.len() as f64);
        let (ee, ew, eb) = (
            scaled_error(&de, &want.grad_identity, floor),
            scaled_error(&dp[..nw], &want.grad_weight, floor),
            scaled_error(&dp[nw..], &want.grad_bias, floor),
        );
        eprintln!(
            "N {n} M {m} Q {} D {dim} K {classes}: loss {:.6} vs {:.6} (rel {loss_err:.1e}); scaled errors dE {ee:.1e} dW \
             {ew:.1e} db {eb:.1e}",
            sample.queries.len(),
            got.loss,
            want.loss
        );
        assert!(loss_err < 1e-4, "loss {} vs {}", got.loss, want.loss);
        assert!(ee < 2e-5 && ew < 2e-5 && eb < 2e-5, "dE {ee} dW {ew} db {eb}");
        // A Gaussian in no pair keeps its gradient bit for bit.
        let touched: std::collections::BTreeSet<u32> = sample.queries.iter().chain(&got.neighbours).copied().collect();
        for gi in (0..n).filter(|g| !touched.contains(g)) {
            let r = (gi * dim) as usize..((gi + 1) * dim) as usize;
            assert_eq!(got.grad_identity[r.clone()], c.grad_identity0[r], "untouched Gaussian {gi} changed");
        }
        // Bit-identical run to run.
        let again = c.apply(&means, &sample).expect("apply again");
        assert_eq!(got.loss.to_bits(), again.loss.to_bits());
        assert_eq!(got.grad_identity, again.grad_identity);
        assert_eq!(got.grad_params, again.grad_params);
    }
}

#[test]
fn gradients_match_finite_differences() {
    let mut rng = Rng::for_test("gradients_match_finite_differences");
    let (n, dim, classes) = (23u32, 4u32, 3u32);
    let mut g = Gen(&mut rng);
    let means: Vec<f32> = (0..3 * n).map(|_| g.range(-1.0, 1.0)).collect();
    let mut c = Case::random(&mut rng, n, dim, classes);
    c.grad_identity0.iter_mut().for_each(|v| *v = 0.0);
    c.grad_params0.iter_mut().for_each(|v| *v = 0.0);
    let sample = random_sample(&mut rng, n, 200_000, 9);
    let got = c.apply(&means, &sample).expect("apply");
    let (e, w, b) = (f64s(&c.identity), f64s(&c.classifier.weight), f64s(&c.classifier.bias));
    let lambda = f64::from(c.lambda);
    let loss = |e: &[f64], w: &[f64], b: &[f64]| {
        consistency_loss(e, dim as usize, w, b, &sample.queries, &got.neighbours, lambda).loss
    };
    let h = 1e-5;
    let fd = |f: &dyn Fn(f64) -> f64| (f(h) - f(-h)) / (2.0 * h);
    let bump = |v: &[f64], i: usize, t: f64| {
        let mut v = v.to_vec();
        v[i] += t;
        v
    };
    let fd_e: Vec<f64> = (0..e.len()).map(|i| fd(&|t| loss(&bump(&e, i, t), &w, &b))).collect();
    let fd_w: Vec<f64> = (0..w.len()).map(|i| fd(&|t| loss(&e, &bump(&w, i, t), &b))).collect();
    let fd_b: Vec<f64> = (0..b.len()).map(|i| fd(&|t| loss(&e, &w, &bump(&b, i, t)))).collect();
    let nw = w.len();
    let (ee, ew, eb) = (
        scaled_error(&f64s(&got.grad_identity), &fd_e, 1e-6),
        scaled_error(&f64s(&got.grad_params[..nw]), &fd_w, 1e-6),
        scaled_error(&f64s(&got.grad_params[nw..]), &fd_b, 1e-6),
    );
    eprintln!("GPU vs central differences of the f64 loss: dE {ee:.1e} dW {ew:.1e} db {eb:.1e}");
    assert!(fd_e.iter().any(|v| v.abs() > 1e-6), "the case has no gradient to check");
    assert!(ee < 1e-3 && ew < 1e-3 && eb < 1e-3, "dE {ee} dW {ew} db {eb}");
}

#[test]
fn nan_codes_are_an_error() {
    let mut rng = Rng::for_test("nan_codes_are_an_error");
    let n = 30u32;
    let mut g = Gen(&mut rng);
    let means: Vec<f32> = (0..3 * n).map(|_| g.range(-1.0, 1.0)).collect();
    let sample = sample_consistency(n, 200_000, 1000, 3);
    for bad in [f32::NAN, f32::INFINITY] {
        let mut c = Case::random(&mut rng, n, 3, 4);
        c.identity[3 * sample.queries[0] as usize + 1] = bad;
        let e = c.apply(&means, &sample).expect_err("non-finite code");
        assert!(e.to_string().contains("NaN or Inf"), "{e}");
        let mut c = Case::random(&mut rng, n, 3, 4);
        c.classifier.bias[2] = bad;
        assert!(c.apply(&means, &sample).is_err(), "non-finite classifier {bad}");
    }
}

#[test]
fn sampler_is_seeded_and_draws_distinct_candidates() {
    let s = sample_consistency(10, 200_000, 1000, 1);
    assert_eq!(s.candidates, (0..10).collect::<Vec<_>>());
    assert_eq!(s.queries.len(), 10);
    let a = sample_consistency(5000, 1234, 1000, 99);
    assert_eq!(a, sample_consistency(5000, 1234, 1000, 99));
    assert_ne!(a, sample_consistency(5000, 1234, 1000, 100));
    let cand: std::collections::BTreeSet<u32> = a.candidates.iter().copied().collect();
    assert_eq!((cand.len(), a.candidates.len()), (1234, 1234), "distinct");
    assert!(cand.iter().all(|&g| g < 5000));
    let q: std::collections::BTreeSet<u32> = a.queries.iter().copied().collect();
    assert_eq!(q.len(), 1000);
    assert!(q.is_subset(&cand), "queries are candidates");
    assert!(sample_consistency(0, 10, 10, 1).queries.is_empty());
}

#[test]
fn knn_time_at_200k() {
    let mut rng = Rng::for_test("knn_time_at_200k");
    let n = 200_000u32;
    let mut g = Gen(&mut rng);
    let means: Vec<f32> = (0..3 * n).map(|_| g.range(-1.0, 1.0)).collect();
    let sample = random_sample(&mut rng, n, 200_000, 1000);
    gpu_knn(&means, &sample, 5); // warm-up (pipeline, caches)
    let t = std::time::Instant::now();
    let (nb, _) = gpu_knn(&means, &sample, 5);
    eprintln!(
        "kNN 1000 queries x 200000 candidates, k 5: {:.1} ms (with upload and readback)",
        t.elapsed().as_secs_f64() * 1e3
    );
    let few = ConsistencySample { candidates: sample.candidates.clone(), queries: sample.queries[..4].to_vec() };
    let want = knn(&f64s(&means), &few.candidates, &few.queries, 5);
    for (s, (&got, &w)) in nb.iter().zip(&want).enumerate() {
        let q = few.queries[s / 5];
        assert!(got == w || (d2(&means, q, got) - d2(&means, q, w)).abs() <= 1e-6, "slot {s}: {got} vs {w}");
    }
}
