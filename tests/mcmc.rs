//! MCMC densification (src/train/mcmc.rs): the multinomial draw against its host arithmetic
//! and its distribution, the relocation and growth of a refinement against the f64 formula
//! (rows, moments and every attribute followed), the position noise and the regularisers
//! against f64, bit-identical repeats, and training runs with `--strategy mcmc`.

mod common;

use std::sync::atomic::AtomicBool;

use common::train::{lego, out_dir, Record};
use common::{assert_validation_clean, ctx, Gen, Rng};
use vksplat::attributes::AttributeSpec;
use vksplat::reference::mcmc as reference;
use vksplat::render::GpuScene;
use vksplat::scene::{GaussianScene, SplatKind};
use vksplat::train::mcmc::{
    hash_u32, sample_index, weight_scale, DrawRequest, Mcmc, McmcParams, McmcTraining, MAX_COPIES,
};
use vksplat::train::{train, TrainConfig};
use vksplat::vk::{Buffer, Recorder};

fn logit(o: f64) -> f32 {
    (o / (1.0 - o)).ln() as f32
}

fn sigmoid(l: f32) -> f64 {
    1.0 / (1.0 + (-f64::from(l)).exp())
}

/// A scene of `n` Gaussians with distinct random centres (so a copied row names its source),
/// random scales, rotations, SH degree 1 and a 5-wide `features` attribute; opacities from
/// `opacity(i)`.
fn scene(g: &mut Gen, n: usize, opacity: impl Fn(usize, &mut Gen) -> f64) -> GaussianScene {
    let mut s = GaussianScene {
        means: (0..n).map(|_| [g.range(-2.0, 2.0), g.range(-2.0, 2.0), g.range(-2.0, 2.0)]).collect(),
        log_scales: (0..n).map(|_| [g.range(-4.0, -1.0), g.range(-4.0, -1.0), g.range(-4.0, -1.0)]).collect(),
        quats: (0..n)
            .map(|_| [g.range(-1.0, 1.0), g.range(-1.0, 1.0), g.range(-1.0, 1.0), g.range(0.1, 1.0)])
            .collect(),
        opacity_logits: (0..n).map(|i| logit(opacity(i, g))).collect(),
        sh_degree: 1,
        sh: (0..n * 12).map(|_| g.range(-1.0, 1.0)).collect(),
        extra: Vec::new(),
    };
    s.add_attribute(AttributeSpec::features(5), (0..n * 5).map(|_| g.range(-1.0, 1.0)).collect()).unwrap();
    s
}

/// Moments shaped like `s`, every value random and nonzero.
fn moments(g: &mut Gen, s: &GaussianScene) -> GaussianScene {
    let mut m = s.clone();
    let mut r = |v: &mut f32| *v = g.range(0.5, 1.5);
    m.means.iter_mut().flatten().for_each(&mut r);
    m.log_scales.iter_mut().flatten().for_each(&mut r);
    m.quats.iter_mut().flatten().for_each(&mut r);
    m.opacity_logits.iter_mut().for_each(&mut r);
    m.sh.iter_mut().for_each(&mut r);
    for a in &mut m.extra {
        a.values.iter_mut().for_each(&mut r);
    }
    m
}

/// Every f32 of row `i` except opacity and scales, as bits (what a copy must carry unchanged).
fn carried(s: &GaussianScene, i: usize) -> Vec<u32> {
    let mut v: Vec<u32> = s.means[i].iter().chain(&s.quats[i]).map(|x| x.to_bits()).collect();
    v.extend(s.sh[i * 12..(i + 1) * 12].iter().map(|x| x.to_bits()));
    for a in &s.extra {
        let w = a.spec.width as usize;
        v.extend(a.values[i * w..(i + 1) * w].iter().map(|x| x.to_bits()));
    }
    v
}

/// Every f32 of row `i` (a moment row), as bits.
fn row(s: &GaussianScene, i: usize) -> Vec<u32> {
    let mut v = carried(s, i);
    v.extend(s.log_scales[i].iter().map(|x| x.to_bits()));
    v.push(s.opacity_logits[i].to_bits());
    v
}

fn is_zero_row(s: &GaussianScene, i: usize) -> bool {
    row(s, i).iter().all(|&b| b == 0)
}

/// The input row whose centre row `i` of `out` carries.
fn source_of(input: &GaussianScene, out: &GaussianScene, i: usize) -> usize {
    let m = out.means[i];
    input.means.iter().position(|p| *p == m).unwrap_or_else(|| panic!("row {i}: centre {m:?} is no input centre"))
}

/// Checks that row `i` of `out` is input row `src` shared among `copies` (opacity and scales
/// by the f64 formula; everything else carried bit for bit); returns the relative errors.
fn check_relocated(input: &GaussianScene, out: &GaussianScene, i: usize, src: usize, copies: u32, axes: usize) -> f64 {
    assert_eq!(carried(out, i), carried(input, src), "row {i}: not a copy of {src}");
    let (o_want, factor) = reference::relocation(sigmoid(input.opacity_logits[src]), copies, 0.005);
    let o_got = sigmoid(out.opacity_logits[i]);
    let mut worst = ((o_got - o_want) / o_want).abs();
    for a in 0..3 {
        let got = f64::from(out.log_scales[i][a]);
        let old = f64::from(input.log_scales[src][a]);
        if a < axes {
            worst = worst.max((got - (old + factor.ln())).abs());
        } else {
            assert_eq!(got, old, "row {i}: the surfel's ignored third scale changed");
        }
    }
    worst
}

#[test]
fn the_draw_follows_its_integer_cdf_exactly_and_never_picks_the_dead() {
    let ctx = ctx();
    let mcmc = Mcmc::new(&ctx).unwrap();
    let mut rng = Rng::for_test("mcmc_draw");
    for &(n, samples) in &[(0u32, 0u32), (1, 1), (1, 7), (2, 0), (777, 1000), (4099, 333)] {
        let mut g = Gen(&mut rng);
        let mut logits: Vec<f32> = (0..n).map(|_| logit(f64::from(g.range(0.0001, 0.9999)))).collect();
        if n > 10 {
            for l in logits.iter_mut().take(n as usize / 5) {
                *l = logit(0.003); // dead
            }
            logits[3] = f32::NAN;
            logits[7] = logit(0.00499); // just below the threshold: dead
            logits[8] = logit(0.00501); // just above: alive
        }
        let buffer =
            Buffer::from_slice(&ctx, "logits", &logits.iter().copied().chain([0.0]).collect::<Vec<_>>()).unwrap();
        for exclude_dead in [true, false] {
            let seed = rng.next_u32();
            let d =
                mcmc.draw(&ctx, &buffer, &DrawRequest { n, samples, exclude_dead, min_opacity: 0.005, seed }).unwrap();
            let scale = f64::from(weight_scale(n));
            let mut cdf = Vec::with_capacity(n as usize);
            let mut sum = 0u32;
            for (i, (&w, &l)) in d.weights.iter().zip(&logits).enumerate() {
                let o = sigmoid(l);
                let dead = l.is_nan() || o <= 0.005;
                assert_eq!(d.dead[i] == 1, dead, "Gaussian {i} (opacity {o}): dead flag {}", d.dead[i]);
                if l.is_nan() || (exclude_dead && dead) {
                    assert_eq!(w, 0, "Gaussian {i}: weight {w} for a NaN / excluded dead Gaussian");
                } else {
                    let want = (o * scale).round().max(1.0);
                    // The GPU's f32 sigmoid is a few ulps off the f64 one: at weights of ~7e6
                    // that is a unit or two (VKSPLAT_TEST_SEED=1797511873450188969: off by 2).
                    let tolerance = 1.0 + 4e-7 * want;
                    assert!((f64::from(w) - want).abs() <= tolerance, "Gaussian {i}: weight {w}, want {want}");
                }
                sum += w;
                cdf.push(sum);
            }
            let mut counts = vec![0u32; n as usize];
            for (j, &s) in d.sampled.iter().enumerate() {
                let want = sample_index(&cdf, seed, j as u32).unwrap_or(u32::MAX);
                assert_eq!(s, want, "sample {j} of {samples} among {n}");
                if s != u32::MAX {
                    assert!(d.weights[s as usize] > 0, "sample {j} drew Gaussian {s} of weight 0");
                    counts[s as usize] += 1;
                }
            }
            assert_eq!(d.counts, counts, "counts are not the samples' histogram (n {n})");
            let again =
                mcmc.draw(&ctx, &buffer, &DrawRequest { n, samples, exclude_dead, min_opacity: 0.005, seed }).unwrap();
            assert_eq!(again.sampled, d.sampled, "a repeated draw differs");
        }
    }
    // Every Gaussian dead: the relocation draw has nothing to draw from.
    let dead = Buffer::from_slice(&ctx, "dead logits", &[logit(0.001); 9]).unwrap();
    let d = mcmc
        .draw(&ctx, &dead, &DrawRequest { n: 9, samples: 4, exclude_dead: true, min_opacity: 0.005, seed: 1 })
        .unwrap();
    assert_eq!(d.sampled, vec![u32::MAX; 4]);
    assert_eq!(d.counts, vec![0; 9]);
    assert_validation_clean(&ctx);
}

#[test]
fn the_draw_is_proportional_to_opacity() {
    let ctx = ctx();
    let mcmc = Mcmc::new(&ctx).unwrap();
    let mut rng = Rng::for_test("mcmc_distribution");
    let mut g = Gen(&mut rng);
    let n = 37u32;
    let opacities: Vec<f64> = (0..n).map(|_| f64::from(g.range(0.01, 1.0))).collect();
    let logits: Vec<f32> = opacities.iter().map(|&o| logit(o)).collect();
    let buffer = Buffer::from_slice(&ctx, "logits", &logits).unwrap();
    let samples = 300_000u32;
    let d = mcmc
        .draw(&ctx, &buffer, &DrawRequest { n, samples, exclude_dead: true, min_opacity: 0.005, seed: rng.next_u32() })
        .unwrap();
    let total: f64 = opacities.iter().map(|&o| sigmoid(logit(o))).sum();
    let mut worst = 0.0f64;
    for (i, &c) in d.counts.iter().enumerate() {
        let p = sigmoid(logits[i]) / total;
        let f = f64::from(c) / f64::from(samples);
        let sigma = (p * (1.0 - p) / f64::from(samples)).sqrt();
        worst = worst.max((f - p).abs() / sigma);
    }
    eprintln!("draw frequencies vs opacity / total: worst {worst:.2} σ over {n} Gaussians");
    assert!(worst < 5.0, "a draw frequency is {worst:.1} σ off its probability");
    assert_validation_clean(&ctx);
}

#[test]
fn relocation_moves_the_dead_onto_drawn_sources_by_the_formula() {
    let ctx = ctx();
    let mcmc = Mcmc::new(&ctx).unwrap();
    let mut rng = Rng::for_test("mcmc_relocation");
    let mut worst = 0.0f64;
    for (n, kind) in [(1usize, SplatKind::Gaussian3d), (301, SplatKind::Gaussian3d), (96, SplatKind::Surfel2d)] {
        let mut g = Gen(&mut rng);
        let input = scene(&mut g, n, |i, g| if i % 7 == 3 { 0.002 } else { f64::from(g.range(0.02, 0.98)) });
        let m = moments(&mut g, &input);
        let v = moments(&mut g, &input);
        let axes = if kind == SplatKind::Surfel2d { 2 } else { 3 };
        let upload = |s: &GaussianScene| GpuScene::upload_as(&ctx, s, kind).unwrap();
        // Growth 1: relocation alone.
        let params = McmcParams { growth: 1.0, ..McmcParams::new(u32::MAX, rng.next_u32()) };
        let (gs, gm, gv) = (upload(&input), GpuScene::upload(&ctx, &m).unwrap(), GpuScene::upload(&ctx, &v).unwrap());
        let (s2, m2, v2, report) = mcmc.refine(&ctx, &gs, &gm, &gv, &params).unwrap();
        let dead: Vec<usize> = (0..n).filter(|i| i % 7 == 3).collect();
        assert_eq!(
            (report.before, report.dead, report.added, report.after),
            (n as u32, dead.len() as u32, 0, n as u32)
        );
        let out = s2.download().unwrap();
        let (om, ov) = (m2.download().unwrap(), v2.download().unwrap());
        if dead.len() == n {
            assert_eq!(report.relocated, 0, "no live Gaussian to relocate to");
            continue;
        }
        assert_eq!(report.relocated, dead.len() as u32);
        // Each dead row names its source; a source shares itself with its copies.
        let mut copies = vec![1u32; n];
        let sources: Vec<usize> = dead.iter().map(|&i| source_of(&input, &out, i)).collect();
        for &s in &sources {
            assert!(!dead.contains(&s), "a dead Gaussian was drawn as a source");
            copies[s] += 1;
        }
        for i in 0..n {
            let is_dead = dead.contains(&i);
            let src = if is_dead { sources[dead.iter().position(|&d| d == i).unwrap()] } else { i };
            if copies[src] > 1 {
                worst = worst.max(check_relocated(&input, &out, i, src, copies[src], axes));
                assert!(is_zero_row(&om, i) && is_zero_row(&ov, i), "row {i}: moments of a relocated row kept");
            } else {
                assert_eq!(row(&out, i), row(&input, i), "row {i}: untouched Gaussian changed");
                assert_eq!((row(&om, i), row(&ov, i)), (row(&m, i), row(&v, i)), "row {i}: moments changed");
            }
        }
        let again = mcmc.refine(&ctx, &gs, &gm, &gv, &params).unwrap().0.download().unwrap();
        assert_eq!(
            (0..n).map(|i| row(&again, i)).collect::<Vec<_>>(),
            (0..n).map(|i| row(&out, i)).collect::<Vec<_>>()
        );
    }
    eprintln!("relocation vs f64: worst relative opacity / log-scale error {worst:.2e}");
    assert!(worst < 1e-4, "relocation off the f64 formula by {worst:.2e}");
    assert_validation_clean(&ctx);
}

#[test]
fn growth_appends_drawn_copies_within_the_budget() {
    let ctx = ctx();
    let mcmc = Mcmc::new(&ctx).unwrap();
    let mut rng = Rng::for_test("mcmc_growth");
    let mut worst = 0.0f64;
    // One nearly opaque Gaussian among faint ones and growth ×3: it is drawn past 50 times
    // (the copy count clamps at 51).
    for (n, growth, cap, opaque) in [(40usize, 3.0, u32::MAX, true), (211, 1.05, u32::MAX, false), (50, 2.0, 63, false)]
    {
        let mut g = Gen(&mut rng);
        let input = scene(&mut g, n, |i, g| {
            if opaque {
                if i == 5 {
                    0.999
                } else {
                    0.006
                }
            } else {
                f64::from(g.range(0.01, 0.99))
            }
        });
        let m = moments(&mut g, &input);
        let params = McmcParams { growth, ..McmcParams::new(cap, rng.next_u32()) };
        let added = params.growth_of(n as u32);
        assert_eq!(added, (((growth * n as f64).floor() as u32).min(cap)).saturating_sub(n as u32));
        let (gs, gm) = (GpuScene::upload(&ctx, &input).unwrap(), GpuScene::upload(&ctx, &m).unwrap());
        let (s2, m2, v2, report) = mcmc.refine(&ctx, &gs, &gm, &gm, &params).unwrap();
        assert_eq!((report.dead, report.relocated, report.added, report.after), (0, 0, added, n as u32 + added));
        let (out, om, ov) = (s2.download().unwrap(), m2.download().unwrap(), v2.download().unwrap());
        assert_eq!(out.len(), n + added as usize);
        let mut copies = vec![1u32; n];
        let sources: Vec<usize> = (n..out.len()).map(|i| source_of(&input, &out, i)).collect();
        for &s in &sources {
            copies[s] += 1;
        }
        if opaque {
            assert!(copies[5] > MAX_COPIES, "the opaque Gaussian was drawn only {} times", copies[5] - 1);
        }
        for i in 0..out.len() {
            let src = if i < n { i } else { sources[i - n] };
            if copies[src] > 1 {
                worst = worst.max(check_relocated(&input, &out, i, src, copies[src], 3));
            } else {
                assert_eq!(row(&out, i), row(&input, i), "row {i}: undrawn Gaussian changed");
            }
            if i < n {
                // Growth keeps the sources' moments (gsplat's sample_add).
                assert_eq!((row(&om, i), row(&ov, i)), (row(&m, i), row(&m, i)), "row {i}: moments changed");
            } else {
                assert!(is_zero_row(&om, i) && is_zero_row(&ov, i), "new row {i}: moments not zero");
            }
        }
    }
    eprintln!("growth vs f64: worst relative opacity / log-scale error {worst:.2e}");
    assert!(worst < 1e-4, "growth off the f64 formula by {worst:.2e}");
    // A scene of NaN opacities cannot grow: an error, not zero rows.
    let mut g = Gen(&mut rng);
    let mut bad = scene(&mut g, 8, |_, _| 0.5);
    bad.opacity_logits = vec![f32::NAN; 8];
    let b = GpuScene::upload(&ctx, &bad).unwrap();
    let err = mcmc.refine(&ctx, &b, &b, &b, &McmcParams { growth: 2.0, ..McmcParams::new(100, 1) }).err();
    assert!(err.is_some_and(|e| e.to_string().contains("NaN")), "growing a NaN scene did not fail clearly");
    assert_validation_clean(&ctx);
}

#[test]
fn relocation_formula_keeps_the_rendered_opacity_of_the_copies() {
    // n copies of opacity o' stacked: 1 − (1 − o')^n = o (the paper's opacity rule).
    for &o in &[0.006, 0.1, 0.5, 0.9, 0.999] {
        for copies in [1u32, 2, 3, 10, 51] {
            let (o_new, factor) = reference::relocation(o, copies, 0.0);
            let stacked = 1.0 - (1.0 - o_new).powi(copies as i32);
            assert!((stacked - o).abs() < 1e-12, "o {o}, {copies} copies: stacked {stacked}");
            assert!(factor.is_finite() && factor > 0.0 && factor <= 1.0 + 1e-12, "o {o}, {copies}: factor {factor}");
            if copies == 1 {
                assert!((factor - 1.0).abs() < 1e-12 && (o_new - o).abs() < 1e-12);
            }
        }
    }
}

/// Three standard normals of glsl/lib/random.glsl's normal3, in f64.
fn normal3(key: u32) -> [f64; 3] {
    let u = |k: u32| (f64::from(hash_u32(k) >> 8) + 1.0) / 16_777_216.0;
    let (u1, u2, u3, u4) = (u(key), u(key.wrapping_add(1)), u(key.wrapping_add(2)), u(key.wrapping_add(3)));
    let tau = std::f64::consts::TAU;
    let (r1, r2) = ((-2.0 * u1.ln()).sqrt(), (-2.0 * u3.ln()).sqrt());
    [r1 * (tau * u2).cos(), r1 * (tau * u2).sin(), r2 * (tau * u4).cos()]
}

#[test]
fn position_noise_and_regularisers_match_f64() {
    let ctx = ctx();
    let mcmc = Mcmc::new(&ctx).unwrap();
    let mut rng = Rng::for_test("mcmc_noise");
    let (mut worst_noise, mut worst_grad) = (0.0f64, 0.0f64);
    for (n, kind) in [(1usize, SplatKind::Gaussian3d), (517, SplatKind::Gaussian3d), (130, SplatKind::Surfel2d)] {
        let mut g = Gen(&mut rng);
        // Opacities from nearly 0 (free to wander) to opaque (held), the gate's edge included.
        let mut input = scene(&mut g, n, |_, g| f64::from(g.range(-3.5, 0.0)).exp2().powi(3).min(0.999));
        if kind == SplatKind::Surfel2d {
            for s in &mut input.log_scales {
                s[2] = 3.0; // ignored: must not count
            }
        }
        let axes = if kind == SplatKind::Surfel2d { 2 } else { 3 };
        let gs = GpuScene::upload_as(&ctx, &input, kind).unwrap();
        let (scaler, seed) = (g.range(1.0, 50.0), rng.next_u32());
        // Poisoned gradients of the regularisers' size (so their f32 sum keeps the increment).
        let mut grads_in = moments(&mut Gen(&mut rng), &input);
        let tiny = |v: &mut f32| *v *= 1e-7;
        grads_in.opacity_logits.iter_mut().for_each(tiny);
        grads_in.log_scales.iter_mut().flatten().for_each(tiny);
        let grads = GpuScene::upload(&ctx, &grads_in).unwrap();
        let (opacity_reg, scale_reg) = (0.01f32, 0.03f32);
        let mut rec = Recorder::new(&ctx).unwrap();
        mcmc.record_regularize(&mut rec, &gs, &grads, opacity_reg, scale_reg).unwrap();
        mcmc.record_noise(&mut rec, &gs, scaler, seed).unwrap();
        rec.submit_and_wait().unwrap();
        let out = gs.download().unwrap();
        let got_grads = grads.download().unwrap();
        let mut moved = 0;
        for i in 0..n {
            let f = |v: &[f32]| -> [f64; 3] { [f64::from(v[0]), f64::from(v[1]), f64::from(v[2])] };
            let q = input.quats[i].map(f64::from);
            let z = normal3(hash_u32(seed ^ hash_u32(i as u32)));
            let want = reference::noise_offset(
                f64::from(input.opacity_logits[i]),
                f(&input.log_scales[i]),
                q,
                z,
                f64::from(scaler),
                axes,
            );
            let norm = want.iter().map(|v| v * v).sum::<f64>().sqrt();
            for (a, want_a) in want.iter().enumerate() {
                let got = f64::from(out.means[i][a]) - f64::from(input.means[i][a]);
                // The f32 centre rounds the offset to its ulp: measured beside 1e-4 of the
                // offset plus two ulps of the centre.
                let ulp = f64::from(input.means[i][a].abs().max(1e-30)) * f64::from(f32::EPSILON);
                worst_noise = worst_noise.max((got - want_a).abs() / (1e-4 * norm + 2.0 * ulp));
            }
            if norm > 1e-6 {
                moved += 1;
            }
            assert_eq!(out.opacity_logits[i], input.opacity_logits[i]);
            // Regulariser gradients: the f64 loss's central differences, added to the poison.
            let logits: Vec<f64> = input.opacity_logits.iter().map(|&l| f64::from(l)).collect();
            let scales: Vec<[f64; 3]> = input.log_scales.iter().map(|s| f(s)).collect();
            let loss = |l: &[f64], s: &[[f64; 3]]| {
                reference::regularizer_loss(l, s, f64::from(opacity_reg), f64::from(scale_reg), axes)
            };
            let h = 1e-6;
            let (mut lp, mut lm) = (logits.clone(), logits.clone());
            lp[i] += h;
            lm[i] -= h;
            let d_logit = (loss(&lp, &scales) - loss(&lm, &scales)) / (2.0 * h);
            let got = f64::from(got_grads.opacity_logits[i]) - f64::from(grads_in.opacity_logits[i]);
            worst_grad = worst_grad.max((got - d_logit).abs() / d_logit.abs().max(1e-9));
            for a in 0..3 {
                let (mut sp, mut sm) = (scales.clone(), scales.clone());
                sp[i][a] += h;
                sm[i][a] -= h;
                let d = (loss(&logits, &sp) - loss(&logits, &sm)) / (2.0 * h);
                let got = f64::from(got_grads.log_scales[i][a]) - f64::from(grads_in.log_scales[i][a]);
                if a < axes {
                    worst_grad = worst_grad.max((got - d).abs() / d.abs().max(1e-9));
                } else {
                    assert_eq!(got, 0.0, "the surfel's ignored third scale got a gradient");
                }
            }
        }
        assert!(n < 100 || moved > n / 20, "only {moved} of {n} Gaussians moved");
    }
    eprintln!(
        "noise vs f64: worst {worst_noise:.2} of (1e-4 × offset + 2 ulp of the centre); regulariser gradients vs FD: \
         {worst_grad:.2e}"
    );
    assert!(worst_noise <= 1.0, "position noise off f64: {worst_noise:.2} of the bound");
    assert!(worst_grad < 1e-3, "regulariser gradients off FD by {worst_grad:.2e}");
    assert_validation_clean(&ctx);
}

fn mcmc_config(iterations: u32, max_gaussians: u32) -> TrainConfig {
    TrainConfig {
        iterations,
        sh_degree: 1,
        random_init_points: 400,
        max_gaussians,
        densify_from: 4,
        densify_every: 5,
        eval_images: false,
        deterministic: true,
        ..TrainConfig::default().with_mcmc()
    }
}

#[test]
fn mcmc_training_grows_to_the_budget_repeats_bit_for_bit_and_resumes_exactly() {
    let ctx = ctx();
    let dataset = lego();
    let stop = AtomicBool::new(false);
    let config = mcmc_config(40, 460);
    let run = |name: &str, config: &TrainConfig| {
        let out = out_dir(name);
        let mut rec = Record::default();
        let summary = train(&ctx, &dataset, &out, config, None, &stop, &mut rec).unwrap();
        let bytes = std::fs::read(&summary.final_ply).unwrap();
        (summary, rec, bytes, out)
    };
    let (summary, rec, bytes, out) = run("mcmc-a", &config);
    let counts: Vec<u32> = rec.steps.iter().map(|s| s.gaussians).collect();
    assert_eq!(counts[0], 400);
    assert!(counts.iter().all(|&c| c <= 460), "the budget was exceeded: {counts:?}");
    assert_eq!(summary.gaussians, 460, "the scene did not grow to the budget (400 × 1.05 per refinement)");
    assert!(counts.windows(2).all(|w| w[1] >= w[0]), "MCMC never prunes: {counts:?}");
    assert!(rec.steps.iter().all(|s| s.loss.is_finite()));
    // Bit for bit again, and the checkpoint names the strategy.
    let (_, _, again, _) = run("mcmc-b", &config);
    assert!(bytes == again, "two deterministic MCMC runs wrote different PLYs");
    // Interrupted at iteration 22 (between refinements) and resumed to 40: the same PLY (the
    // draws and the noise are seeded by the iteration; a refinement keeps no state).
    let part_dir = out_dir("mcmc-part");
    let flag = std::sync::Arc::new(AtomicBool::new(false));
    let mut part_rec = Record { stop_at: Some((22, flag.clone())), ..Record::default() };
    let part = train(&ctx, &dataset, &part_dir, &config, None, &flag, &mut part_rec).unwrap();
    assert!(part.interrupted && part.iterations == 22);
    let resumed =
        train(&ctx, &dataset, &part_dir, &config, Some(&part_dir.join("ckpt")), &stop, &mut Record::default()).unwrap();
    assert!(
        bytes == std::fs::read(&resumed.final_ply).unwrap(),
        "a resumed MCMC run differs from the uninterrupted one"
    );
    let default_strategy = TrainConfig { mcmc: None, ..config.clone() };
    let resumed = train(
        &ctx,
        &dataset,
        &out_dir("mcmc-c"),
        &default_strategy,
        Some(&out.join("ckpt")),
        &stop,
        &mut Record::default(),
    );
    let err = resumed.err().map(|e| e.to_string()).unwrap_or_default();
    assert!(err.contains("--strategy mcmc"), "resuming an MCMC checkpoint without it: {err:?}");
    assert_validation_clean(&ctx);
}

#[test]
fn mcmc_trains_surfels_and_rejects_bad_options() {
    let ctx = ctx();
    let dataset = lego();
    let stop = AtomicBool::new(false);
    let config = TrainConfig { mode: SplatKind::Surfel2d, ..mcmc_config(12, 430) };
    let summary = train(&ctx, &dataset, &out_dir("mcmc-2dgs"), &config, None, &stop, &mut Record::default()).unwrap();
    assert!(summary.gaussians > 400 && summary.gaussians <= 430, "{} surfels", summary.gaussians);
    for bad in [
        McmcTraining { opacity_reg: f32::NAN, ..Default::default() },
        McmcTraining { scale_reg: -1.0, ..Default::default() },
        McmcTraining { min_opacity: 1.0, ..Default::default() },
        McmcTraining { growth: 0.5, ..Default::default() },
    ] {
        let c = TrainConfig { mcmc: Some(bad), ..mcmc_config(1, 500) };
        assert!(c.validate().is_err(), "{bad:?} passed validation");
    }
    for (opacity, scale) in [(1.0, 1.0), (0.0, 1.0), (f32::NAN, 1.0), (0.5, 0.0), (0.5, f32::INFINITY)] {
        let c = TrainConfig { init_opacity: opacity, init_scale: scale, ..mcmc_config(1, 500) };
        assert!(c.validate().is_err(), "initial opacity {opacity}, scale {scale} passed validation");
    }
    assert_validation_clean(&ctx);
}
