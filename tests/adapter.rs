//! The residual Gaussian adapter's passes (`kernels::Adapter`) against the f64 reference
//! (`reference::adapter`), and the reference's backward against f64 central differences:
//! - the forward (scene = base + scaled residuals) for networks of 1, 2 and 3 layers, odd
//!   widths, 0, 1, 37 and 1,000 Gaussians, into poisoned scene buffers (every written float
//!   checked, the higher SH coefficients left as they were);
//! - the parameter gradient from random scene gradients, at counts that leave the last chunk
//!   partial and at one where every workgroup walks several chunks, with the gradient buffer
//!   poisoned first; run to run bit-identical; 0 Gaussians give a zero gradient;
//! - misuse (widths over the limits, a last layer that is not 14 wide) is an error.

mod common;

use common::mlp::{away_from_kinks, random_params};
use common::Gen;

use vksplat::kernels::{Adapter, GpuMlp, MlpParams, ResidualScales, ADAPTER_OUT};
use vksplat::reference::adapter as reference;
use vksplat::render::GpuScene;
use vksplat::scene::GaussianScene;
use vksplat::vk::{Buffer, Recorder};

const POISON: f32 = f32::NAN;

fn random_scene(g: &mut Gen, n: usize, degree: u32) -> GaussianScene {
    let k = ((degree + 1) * (degree + 1)) as usize;
    GaussianScene {
        means: (0..n).map(|_| [g.range(-1.0, 1.0), g.range(-1.0, 1.0), g.range(-1.0, 1.0)]).collect(),
        log_scales: (0..n).map(|_| [g.range(-1.0, 1.0), g.range(-1.0, 1.0), g.range(-1.0, 1.0)]).collect(),
        quats: (0..n)
            .map(|_| [g.range(-1.0, 1.0), g.range(-1.0, 1.0), g.range(-1.0, 1.0), g.range(-1.0, 1.0)])
            .collect(),
        opacity_logits: (0..n).map(|_| g.range(-1.0, 1.0)).collect(),
        sh_degree: degree,
        sh: (0..n * 3 * k).map(|_| g.range(-1.0, 1.0)).collect(),
        extra: Vec::new(),
    }
}

fn poisoned_scene(n: usize, degree: u32) -> GaussianScene {
    let k = ((degree + 1) * (degree + 1)) as usize;
    GaussianScene {
        means: vec![[POISON; 3]; n],
        log_scales: vec![[POISON; 3]; n],
        quats: vec![[POISON; 4]; n],
        opacity_logits: vec![POISON; n],
        sh_degree: degree,
        sh: vec![7.25; n * 3 * k],
        extra: Vec::new(),
    }
}

const SCALES: ResidualScales =
    ResidualScales { position: 0.3, log_scale: 0.7, rotation: 1.3, opacity: 0.9, colour: 0.5 };

fn scales_f64() -> [f64; 5] {
    SCALES.as_array().map(f64::from)
}

fn f64s(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| f64::from(x)).collect()
}

#[test]
fn forward_matches_the_reference() {
    let ctx = common::ctx();
    let mut rng = common::Rng::for_test("adapter_forward");
    let mut g = Gen(&mut rng);
    for (dims, n, degree) in [
        (vec![5u32, 14], 37usize, 0u32),
        (vec![23, 17, 14], 1000, 3),
        (vec![40, 64, 33, 14], 1, 1),
        (vec![23, 17, 14], 0, 3),
        (vec![128, 64, 64, 64, 14], 70, 2),
    ] {
        let adapter = Adapter::new(&ctx, &dims).unwrap();
        let params = random_params(&mut g, &dims);
        let d0 = dims[0] as usize;
        let inputs: Vec<f32> = (0..n * d0).map(|_| g.range(-1.0, 1.0)).collect();
        let base: Vec<f32> = (0..n * 14).map(|_| g.range(-1.0, 1.0)).collect();
        let mlp = GpuMlp::upload(&ctx, &params).unwrap();
        let inputs_buf =
            Buffer::from_slice(&ctx, "inputs", &inputs.iter().copied().chain([0.0]).collect::<Vec<_>>()).unwrap();
        let base_buf =
            Buffer::from_slice(&ctx, "base", &base.iter().copied().chain([0.0]).collect::<Vec<_>>()).unwrap();
        let scene = GpuScene::upload(&ctx, &poisoned_scene(n, degree)).unwrap();
        let mut rec = Recorder::new(&ctx).unwrap();
        adapter.record_forward(&mut rec, &mlp, &inputs_buf, &base_buf, &scene, &SCALES).unwrap();
        rec.submit_and_wait().unwrap();
        let out = scene.download().unwrap();
        let stride = 3 * ((degree + 1) * (degree + 1)) as usize;
        let flat = f64s(&params.flat);
        for i in 0..n {
            let acts = reference::forward(&dims, &flat, &f64s(&inputs[i * d0..(i + 1) * d0]));
            let r = acts.last().unwrap();
            let want = |k: usize| f64::from(base[i * 14 + k]) + reference::output_scale(&scales_f64(), k) * r[k];
            let mut got = Vec::new();
            got.extend(out.means[i]);
            got.extend(out.log_scales[i]);
            got.extend(out.quats[i]);
            got.push(out.opacity_logits[i]);
            got.extend(&out.sh[i * stride..i * stride + 3]);
            for (k, &v) in got.iter().enumerate() {
                let w = want(k);
                assert!(v.is_finite(), "dims {dims:?} n {n}: Gaussian {i} output {k} is {v}");
                assert!(
                    (f64::from(v) - w).abs() <= 1e-4 * (1.0 + w.abs()),
                    "dims {dims:?} Gaussian {i} output {k}: {v} vs {w}"
                );
            }
            assert!(out.sh[i * stride + 3..(i + 1) * stride].iter().all(|&v| v == 7.25), "higher SH untouched");
        }
        common::assert_validation_clean(&ctx);
    }
}

fn gpu_gradient(
    ctx: &std::sync::Arc<vksplat::vk::Context>,
    adapter: &Adapter,
    params: &MlpParams,
    inputs: &[f32],
    grads: &GaussianScene,
) -> Vec<f32> {
    let mlp = GpuMlp::upload(ctx, params).unwrap();
    mlp.grads.upload(&vec![POISON; params.flat.len()]).unwrap();
    let inputs_buf =
        Buffer::from_slice(ctx, "inputs", &inputs.iter().copied().chain([0.0]).collect::<Vec<_>>()).unwrap();
    let grads_gpu = GpuScene::upload(ctx, grads).unwrap();
    let scratch = adapter.scratch(ctx, &mlp, grads_gpu.len()).unwrap();
    let mut rec = Recorder::new(ctx).unwrap();
    adapter.record_backward(&mut rec, &mlp, &inputs_buf, &grads_gpu, &SCALES, &scratch).unwrap();
    rec.submit_and_wait().unwrap();
    mlp.download_grads().unwrap()
}

#[test]
fn backward_matches_the_reference() {
    let ctx = common::ctx();
    let mut rng = common::Rng::for_test("adapter_backward");
    let mut g = Gen(&mut rng);
    // 8,193 Gaussians: 257 chunks of 32, two dispatches of 256 workgroups (the second reduced onto
    // the first; its one live chunk is partial).
    for (dims, n, degree) in [
        (vec![5u32, 14], 1usize, 0u32),
        (vec![23, 17, 14], 33, 3),
        (vec![40, 64, 33, 14], 8193, 1),
        (vec![9, 14], 0, 0),
    ] {
        let adapter = Adapter::new(&ctx, &dims).unwrap();
        let params = random_params(&mut g, &dims);
        let d0 = dims[0] as usize;
        let inputs = away_from_kinks(&mut g, &dims, &params, n);
        let grads = random_scene(&mut g, n, degree);
        let got = gpu_gradient(&ctx, &adapter, &params, &inputs, &grads);
        let flat = f64s(&params.flat);
        let stride = 3 * ((degree + 1) * (degree + 1)) as usize;
        let mut want = vec![0.0f64; flat.len()];
        for i in 0..n {
            let mut up = Vec::with_capacity(14);
            up.extend(grads.means[i]);
            up.extend(grads.log_scales[i]);
            up.extend(grads.quats[i]);
            up.push(grads.opacity_logits[i]);
            up.extend(&grads.sh[i * stride..i * stride + 3]);
            let up: Vec<f64> =
                up.iter().enumerate().map(|(k, &v)| reference::output_scale(&scales_f64(), k) * f64::from(v)).collect();
            reference::backward(&dims, &flat, &f64s(&inputs[i * d0..(i + 1) * d0]), &up, &mut want);
        }
        let scale = want.iter().fold(1e-3f64, |m, v| m.max(v.abs()));
        for (p, (&a, &b)) in got.iter().zip(&want).enumerate() {
            assert!(a.is_finite(), "dims {dims:?} n {n}: parameter {p} gradient {a}");
            assert!((f64::from(a) - b).abs() <= 2e-5 * scale, "dims {dims:?} n {n}: parameter {p}: {a} vs {b}");
        }
        if n == 0 {
            assert!(got.iter().all(|&v| v == 0.0), "no Gaussians, zero gradient");
        }
        if n > 1000 {
            let again = gpu_gradient(&ctx, &adapter, &params, &inputs, &grads);
            assert_eq!(
                got.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                again.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                "run to run"
            );
        }
        common::assert_validation_clean(&ctx);
    }
}

/// The reference backward against central differences of `L = Σ_k u_k out_k(x)`.
#[test]
fn reference_backward_matches_finite_differences() {
    let mut rng = common::Rng::for_test("adapter_fd");
    let mut g = Gen(&mut rng);
    for dims in [vec![4u32, 14], vec![7, 9, 14], vec![6, 5, 8, 14]] {
        let params: Vec<f64> = (0..MlpParams::count(&dims)).map(|_| f64::from(g.range(-0.8, 0.8))).collect();
        let x: Vec<f64> = (0..dims[0]).map(|_| f64::from(g.range(-1.0, 1.0))).collect();
        let u: Vec<f64> = (0..ADAPTER_OUT).map(|_| f64::from(g.range(-1.0, 1.0))).collect();
        let loss = |p: &[f64]| -> f64 {
            reference::forward(&dims, p, &x).last().unwrap().iter().zip(&u).map(|(a, b)| a * b).sum()
        };
        let mut grad = vec![0.0; params.len()];
        reference::backward(&dims, &params, &x, &u, &mut grad);
        let h = 1e-6;
        let mut checked = 0;
        for p in 0..params.len() {
            let (mut a, mut b) = (params.clone(), params.clone());
            a[p] += h;
            b[p] -= h;
            // A ReLU kink between the two points makes the difference meaningless: skip it.
            let kink = (0..dims.len() - 2).any(|l| {
                let (fa, fb) = (reference::forward(&dims, &a, &x), reference::forward(&dims, &b, &x));
                fa[l].iter().zip(&fb[l]).any(|(p, q)| (*p > 0.0) != (*q > 0.0))
            });
            if kink {
                continue;
            }
            let fd = (loss(&a) - loss(&b)) / (2.0 * h);
            assert!(
                (fd - grad[p]).abs() <= 1e-6 * (1.0 + fd.abs()),
                "dims {dims:?} parameter {p}: {} vs {fd}",
                grad[p]
            );
            checked += 1;
        }
        assert!(checked * 10 >= params.len() * 9, "most parameters checked: {checked} of {}", params.len());
    }
}

#[test]
fn misuse_is_an_error() {
    assert!(MlpParams::zero_output(&[129, 14], 1).is_err(), "too many inputs");
    assert!(MlpParams::zero_output(&[8, 65, 14], 1).is_err(), "too wide");
    assert!(MlpParams::zero_output(&[8, 8, 8, 8, 8, 14], 1).is_err(), "too deep");
    assert!(MlpParams::zero_output(&[8], 1).is_err(), "no layer");
    let ok = MlpParams::zero_output(&[8, 16, 14], 1).unwrap();
    assert!(ok.flat[MlpParams::count(&[8, 16])..].iter().all(|&v| v == 0.0), "the last layer starts at zero");
    assert!(ok.flat[..MlpParams::count(&[8, 16])].iter().any(|&v| v != 0.0));
    let nan = MlpParams { flat: vec![f32::NAN; ok.flat.len()], ..ok.clone() };
    let ctx = common::ctx();
    assert!(GpuMlp::upload(&ctx, &nan).is_err(), "NaN parameters refused");
    let err = Adapter::new(&ctx, &[8, 16, 13]).err().unwrap().to_string();
    assert!(err.contains("14 outputs"), "{err}");
    let good = GpuMlp::upload(&ctx, &ok).unwrap();
    let other = GpuMlp::upload(&ctx, &MlpParams::zero_output(&[8, 12, 14], 1).unwrap()).unwrap();
    let short = Buffer::from_slice(&ctx, "inputs", &[0.0f32; 10]).unwrap();
    let inputs = Buffer::from_slice(&ctx, "inputs", &[0.0f32; 24]).unwrap();
    let adapter = Adapter::new(&ctx, &[8, 16, 14]).unwrap();
    let scene = GpuScene::upload(&ctx, &poisoned_scene(3, 0)).unwrap();
    let base = Buffer::from_slice(&ctx, "base", &[0.0f32; 42]).unwrap();
    let mut rec = Recorder::new(&ctx).unwrap();
    let err = adapter.record_forward(&mut rec, &other, &inputs, &base, &scene, &SCALES).err().unwrap().to_string();
    assert!(err.contains("widths"), "{err}");
    let err = adapter.record_forward(&mut rec, &good, &short, &base, &scene, &SCALES).err().unwrap().to_string();
    assert!(err.contains("adapter inputs"), "{err}");
    // A base with a NaN parameter is refused before anything runs (it would poison the gradient).
    let mut rng = common::Rng::for_test("adapter_misuse");
    let mut nan = random_scene(&mut Gen(&mut rng), 5, 0);
    nan.quats[2][1] = f32::NAN;
    let err = vksplat::train::adapt::adapter_inputs(&nan, 4, 0).err().unwrap().to_string();
    assert!(err.contains("base Gaussian 2") && err.contains("non-finite"), "{err}");
    let err =
        vksplat::train::adapt::adapter_inputs(&random_scene(&mut Gen(&mut rng), 5, 0), 4, 3).err().unwrap().to_string();
    assert!(err.contains("no features"), "{err}");
}

fn psnr(a: &[f32], b: &[f32]) -> f64 {
    let mse = a.iter().zip(b).map(|(x, y)| f64::from(x - y).powi(2)).sum::<f64>() / a.len() as f64;
    10.0 * (1.0 / mse.max(1e-12)).log10()
}

fn mean_psnr(scene: &GaussianScene, cameras: &[vksplat::camera::Camera], truths: &[Vec<f32>]) -> f64 {
    let ctx = common::ctx();
    let gpu = GpuScene::upload(&ctx, scene).unwrap();
    let mut r = common::renderer();
    let options = vksplat::render::RenderOptions::default();
    let total: f64 = cameras.iter().zip(truths).map(|(c, t)| psnr(&r.render(&gpu, c, &options).unwrap().rgb, t)).sum();
    total / cameras.len() as f64
}

/// `truth` degraded as a feed-forward prediction might be, from `seed`: noise on the positions
/// (σ 0.03), opacity logits 1 too low with noise (σ 0.3), scales 1.3× too large, and 30% of the
/// Gaussians' colour dropped to 0. (With zero-mean noise alone an adapter trained on one copy
/// fits that copy's noise and does not help another: measured −0.06 dB.)
fn degraded(truth: &GaussianScene, seed: u64) -> GaussianScene {
    let mut rng = common::Rng::from_seed(seed);
    let mut g = Gen(&mut rng);
    let mut s = truth.clone();
    let k3 = 3 * vksplat::scene::sh_coeffs(s.sh_degree);
    for i in 0..s.len() {
        for a in 0..3 {
            s.means[i][a] += 0.03 * (g.range(-1.0, 1.0) + g.range(-1.0, 1.0) + g.range(-1.0, 1.0));
        }
        s.opacity_logits[i] += -1.0 + 0.3 * (g.range(-1.0, 1.0) + g.range(-1.0, 1.0) + g.range(-1.0, 1.0));
        for a in 0..3 {
            s.log_scales[i][a] += 1.3f32.ln();
        }
        if g.unit() < 0.3 {
            for c in 0..3 {
                s.sh[i * k3 + c] = 0.0;
            }
        }
    }
    s
}

/// A degraded scene adapted on 10 views renders 3 held-out views better than the degraded base;
/// the trained adapter, saved and loaded, applied without training to a second degraded copy
/// (other noise) changes it the same way; the run is deterministic with the deterministic
/// backward.
#[test]
fn adapting_a_degraded_scene_improves_held_out_views() {
    use vksplat::train::adapt::{adapt, apply_adapter, AdaptConfig, AdaptView, AdapterModel};
    let ctx = common::ctx();
    let mut rng = common::Rng::for_test("adapter_end_to_end");
    let mut g = Gen(&mut rng);
    let mut truth = GaussianScene { sh_degree: 0, ..GaussianScene::default() };
    for _ in 0..400 {
        truth.means.push([g.range(-0.8, 0.8), g.range(-0.8, 0.8), g.range(-0.8, 0.8)]);
        let ls = g.range(-2.6, -2.0);
        truth.log_scales.push([ls, ls, ls]);
        truth.quats.push([1.0, 0.0, 0.0, 0.0]);
        truth.opacity_logits.push(g.range(0.5, 2.5));
        truth.sh.extend([g.range(-1.5, 1.5), g.range(-1.5, 1.5), g.range(-1.5, 1.5)]);
    }
    let (w, h) = (48, 36);
    let cameras: Vec<_> = (0..13).map(|_| common::orbit_camera(&mut g, w, h)).collect();
    let truth_gpu = GpuScene::upload(&ctx, &truth).unwrap();
    let images: Vec<Vec<f32>> = {
        let mut r = common::renderer();
        cameras.iter().map(|c| r.render(&truth_gpu, c, &Default::default()).unwrap().rgb).collect()
    };
    let (train, held) = (&cameras[..10], &cameras[10..]);
    let views: Vec<AdaptView> =
        train.iter().zip(&images).map(|(c, rgb)| AdaptView { camera: *c, rgb: rgb.clone(), mask: None }).collect();
    let base = degraded(&truth, 11);
    let config = AdaptConfig { iterations: 150, deterministic: true, lr: 3e-3, ..AdaptConfig::default() };
    let result =
        adapt(&ctx, &base, vksplat::scene::SplatKind::Gaussian3d, &views, &config, None, &mut vksplat::train::Quiet)
            .unwrap();
    let before = mean_psnr(&base, held, &images[10..]);
    let after = mean_psnr(&result.scene, held, &images[10..]);
    let first: f32 = result.losses[..10].iter().sum::<f32>() / 10.0;
    let last: f32 = result.losses[140..].iter().sum::<f32>() / 10.0;
    eprintln!("held-out PSNR {before:.2} → {after:.2} dB; loss {first:.4} → {last:.4}");
    assert!(last < 0.8 * first, "the training loss fell: {first} → {last}");
    assert!(after > before + 1.0, "held-out PSNR {before:.2} → {after:.2}");

    let dir = std::env::temp_dir().join(format!("vksplat-adapter-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("adapter.npz");
    result.model.save(&path).unwrap();
    let loaded = AdapterModel::load(&path).unwrap();
    assert_eq!(loaded, result.model, "adapter.npz round trip");
    let same = apply_adapter(&ctx, &base, vksplat::scene::SplatKind::Gaussian3d, &loaded).unwrap();
    assert_eq!(same.means, result.scene.means, "applying the trained adapter to its base is the adapted scene");
    assert_eq!(same.sh, result.scene.sh);
    let other = degraded(&truth, 12);
    let transferred = apply_adapter(&ctx, &other, vksplat::scene::SplatKind::Gaussian3d, &loaded).unwrap();
    let (o_before, o_after) = (mean_psnr(&other, held, &images[10..]), mean_psnr(&transferred, held, &images[10..]));
    eprintln!("second copy, no training: held-out PSNR {o_before:.2} → {o_after:.2} dB");
    assert!(o_after > o_before, "the adapter helps another degraded copy: {o_before:.2} → {o_after:.2}");

    std::fs::remove_dir_all(&dir).unwrap();
    let short = AdaptConfig { iterations: 12, ..config };
    let run = || {
        adapt(&ctx, &base, vksplat::scene::SplatKind::Gaussian3d, &views, &short, None, &mut vksplat::train::Quiet)
            .unwrap()
    };
    let (a, b) = (run(), run());
    assert_eq!(a.model.params.flat, b.model.params.flat, "deterministic run to run");
    assert_ne!(a.model.params.flat, MlpParams::zero_output(&a.model.params.dims, 0).unwrap().flat, "and it trained");
    common::assert_validation_clean(&ctx);
}
