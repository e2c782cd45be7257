//! Depth priors in training: a bad depth folder fails before training, naming the view; and
//! depth priors help a 3-view run. The second builds a synthetic dataset: a known random
//! scene rendered from the lego subset's cameras (100×100; images, and the renderer's own
//! normalised depth as ground truth), priors = an affine transform of its disparity plus noise
//! (valid where the scene covers the pixel), 3 training views (`--train-views 3` after the
//! every-8th split), random init; the held-out views' depth error (mean |D − D_gt| / D_gt over
//! the pixels the scene covers, 1 where the run renders nothing) with the prior must be lower
//! than without.

mod common;

use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use common::train::{lego, out_dir, Record, DATA};
use vksplat::dataset::{keep_sparse_train_views, load_dataset, Dataset, DatasetOptions};
use vksplat::io::{load_ply, save_npy_f32, save_png_rgb};
use vksplat::reference::depth_loss::PriorKind;
use vksplat::render::{GpuScene, RenderOptions};
use vksplat::scene::GaussianScene;
use vksplat::train::depth::{load_depth_priors, DepthLossKind, DepthPrior, DepthTraining};
use vksplat::train::{train, TrainConfig};

#[test]
fn a_missing_depth_map_names_the_view() {
    let ds = lego();
    let dir = out_dir("missing");
    std::fs::create_dir_all(&dir).expect("mkdir");
    let first = ds.train_views().next().expect("views").name.clone();
    let opts =
        DepthTraining { dir: dir.clone(), kind: PriorKind::Disparity, loss: DepthLossKind::Pearson, lambda: 0.05 };
    let err = load_depth_priors(&opts, &ds).expect_err("no maps").to_string();
    assert!(err.contains(&first) && err.contains(&dir.display().to_string()), "{err}");
    // A map of the wrong aspect ratio names its file.
    let (w, h) = (ds.cameras[0].camera.width, ds.cameras[0].camera.height);
    for v in ds.train_views() {
        let stem = Path::new(&v.name).file_stem().expect("stem").to_string_lossy().to_string();
        let shape = if v.name == first { [h as usize, 2 * w as usize] } else { [h as usize, w as usize] };
        save_npy_f32(dir.join(format!("{stem}.npy")), &shape, &vec![1.0; shape[0] * shape[1]]).expect("npy");
    }
    let err = load_depth_priors(&opts, &ds).expect_err("aspect").to_string();
    assert!(err.contains(".npy") && err.contains("aspect"), "{err}");
    let bad = DepthTraining { lambda: f32::NAN, ..opts };
    assert!(bad.validate().is_err());
}

/// A random scene of `n` Gaussians in the unit box (seeded).
fn known_scene(n: usize, seed: u64) -> GaussianScene {
    let mut g = vksplat::rng::SplitMix64(seed);
    let mut u = move || (g.next_u32() >> 8) as f32 / (1u32 << 24) as f32;
    let mut s = GaussianScene { sh_degree: 0, ..GaussianScene::default() };
    for _ in 0..n {
        s.means.push([0; 3].map(|_| 1.6 * u() - 0.8));
        s.log_scales.push([0; 3].map(|_| (0.06 + 0.12 * u()).ln()));
        s.quats.push([0; 4].map(|_| 2.0 * u() - 1.0));
        s.opacity_logits.push(2.0);
        s.sh.extend((0..3).map(|_| 3.0 * u() - 1.5));
    }
    s
}

/// The synthetic dataset in `dir` (module docs); returns the ground-truth depth and alpha of
/// every view, by name.
fn make_dataset(dir: &Path, scene: &GaussianScene) -> Vec<(String, Vec<f32>, Vec<f32>)> {
    let ctx = common::ctx();
    let src = lego();
    let json: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(format!("{DATA}/nerf-synthetic-lego-subset/transforms_train.json")).expect("json"),
    )
    .expect("parse");
    std::fs::create_dir_all(dir.join("train")).expect("mkdir");
    std::fs::create_dir_all(dir.join("depth")).expect("mkdir");
    std::fs::write(dir.join("transforms_train.json"), serde_json::to_string(&json).expect("json")).expect("write");
    let gpu = GpuScene::upload(&ctx, scene).expect("upload");
    let mut r = common::renderer();
    let mut noise = vksplat::rng::SplitMix64(99);
    let mut out = Vec::new();
    for v in &src.cameras {
        let img = r.render(&gpu, &v.camera, &RenderOptions::default()).expect("render");
        let (w, h) = (img.width, img.height);
        save_png_rgb(dir.join(&v.name), w, h, &img.rgb).expect("png");
        let stem = Path::new(&v.name).file_stem().expect("stem").to_string_lossy().to_string();
        let prior: Vec<f32> = img
            .depth
            .iter()
            .zip(&img.alpha)
            .map(|(&d, &a)| {
                let n = (noise.next_u32() >> 8) as f32 / (1u32 << 24) as f32 - 0.5;
                if a > 0.5 && d > 0.0 {
                    2.5 / d + 0.3 + 0.02 * n
                } else {
                    0.0
                }
            })
            .collect();
        save_npy_f32(dir.join("depth").join(format!("{stem}.npy")), &[h as usize, w as usize], &prior).expect("npy");
        out.push((v.name.clone(), img.depth, img.alpha));
    }
    out
}

/// Mean |D − D_gt| / D_gt over the held-out pixels the known scene covers.
fn held_out_depth_error(dataset: &Dataset, ply: &Path, truth: &[(String, Vec<f32>, Vec<f32>)]) -> f64 {
    let ctx = common::ctx();
    let scene = load_ply(ply).expect("ply").scene;
    let gpu = GpuScene::upload(&ctx, &scene).expect("upload");
    let mut r = common::renderer();
    let (mut sum, mut n) = (0.0f64, 0usize);
    for v in dataset.eval_views() {
        let img = r.render(&gpu, &v.camera, &RenderOptions::default()).expect("render");
        let (_, d_gt, a_gt) = truth.iter().find(|(name, _, _)| *name == v.name).expect("truth");
        for i in 0..d_gt.len() {
            if a_gt[i] > 0.5 && d_gt[i] > 0.0 {
                let d = f64::from(img.depth[i]);
                let e = if img.alpha[i] > 0.0 && d > 0.0 {
                    (d - f64::from(d_gt[i])).abs() / f64::from(d_gt[i])
                } else {
                    1.0
                };
                sum += e.min(1.0);
                n += 1;
            }
        }
    }
    sum / n.max(1) as f64
}

/// About 85 s on lavapipe (2 shared cores: 36 s plain, 47 s with the host-side depth loss).
/// Measured: held-out depth error 0.420 without the prior, 0.181 with it (Pearson, λ 0.5,
/// 150 iterations; at 300 iterations 0.536 and 0.131).
#[test]
fn depth_priors_lower_the_held_out_depth_error_of_a_3_view_run() {
    let ctx = common::ctx();
    let dir = out_dir("synthetic");
    let truth = make_dataset(&dir, &known_scene(400, 7));
    let mut ds = load_dataset(&dir, &DatasetOptions::default()).expect("synthetic dataset");
    keep_sparse_train_views(&mut ds, 3).expect("3 views");
    let base = TrainConfig {
        iterations: 150,
        random_init_points: 2000,
        densify_every: 0,
        seed: 5,
        eval_images: false,
        ..TrainConfig::default()
    };
    let never = AtomicBool::new(false);
    let mut errors = Vec::new();
    for (name, depth) in [
        ("plain", None),
        (
            "pearson",
            Some(DepthTraining {
                dir: dir.join("depth"),
                kind: PriorKind::Disparity,
                loss: DepthLossKind::Pearson,
                lambda: 0.5,
            }),
        ),
    ] {
        let config = TrainConfig { depth, ..base.clone() };
        let out = out_dir(name);
        let t = std::time::Instant::now();
        let summary = train(&ctx, &ds, &out, &config, None, &never, &mut Record::default()).expect("train");
        let err = held_out_depth_error(&ds, &summary.final_ply, &truth);
        eprintln!("{name}: held-out depth error {err:.4} ({:.1} s)", t.elapsed().as_secs_f64());
        errors.push(err);
    }
    assert!(errors[1] < errors[0], "with the prior {:.4}, without {:.4}", errors[1], errors[0]);
}

#[test]
fn the_loss_mask_leaves_pixels_out_of_the_depth_term() {
    let opts = DatasetOptions { downscale: 8, alpha_mask: true, ..Default::default() };
    let ds = load_dataset(format!("{DATA}/nerf-synthetic-lego-subset"), &opts).expect("lego");
    let dir = out_dir("masked");
    std::fs::create_dir_all(&dir).expect("mkdir");
    for v in ds.train_views() {
        let stem = Path::new(&v.name).file_stem().expect("stem").to_string_lossy().to_string();
        let (w, h) = (v.camera.width as usize, v.camera.height as usize);
        save_npy_f32(dir.join(format!("{stem}.npy")), &[h, w], &vec![1.0; w * h]).expect("npy");
    }
    let opts = DepthTraining { dir, kind: PriorKind::Disparity, loss: DepthLossKind::Pearson, lambda: 0.05 };
    let priors = load_depth_priors(&opts, &ds).expect("priors");
    for (v, p) in ds.train_views().zip(&priors) {
        let image = vksplat::dataset::load_image(v, ds.background).expect("image");
        let keep = vksplat::dataset::load_mask(v, &image, true).expect("mask").expect("alpha mask");
        assert_eq!(p.valid, keep, "{}", v.name);
        assert!(keep.iter().any(|k| !k), "the lego alpha leaves pixels out");
    }
}

/// A random disparity prior valid everywhere (values in [0.1, 1)) for `pixels` pixels, and
/// Pearson settings at λ 0.5 for it.
fn random_prior(g: &mut common::Gen, pixels: u32) -> (Arc<DepthPrior>, DepthTraining) {
    let values: Vec<f64> = (0..pixels).map(|_| f64::from(g.range(0.1, 1.0))).collect();
    let prior = DepthPrior { valid: vec![true; values.len()], values, scale_offset: (1.0, 0.0) };
    let opts = DepthTraining {
        dir: std::path::PathBuf::new(),
        kind: PriorKind::Disparity,
        loss: DepthLossKind::Pearson,
        lambda: 0.5,
    };
    (Arc::new(prior), opts)
}

/// Depth priors with feature training (allowed since the depth term runs on the GPU beside the
/// feature loss, 2026-12-18): one step with both adds the depth term's weighted loss to the
/// total, and its gradient reaches the parameters through the feature step's backward.
#[test]
fn depth_priors_train_with_features() {
    use vksplat::attributes::{AttributeSpec, LearningRates};
    use vksplat::camera::Camera;
    use vksplat::kernels::FeatureLossConfig;
    use vksplat::train::depth::DepthStep;
    use vksplat::train::{StepFeatureTarget, StepView, TrainStep};
    use vksplat::vk::Buffer;

    let ctx = common::ctx();
    let mut rng = common::Rng::for_test("depth_priors_train_with_features");
    let (w, h, c) = (48u32, 36u32, 4u32);
    let mut host = common::front_scene(&mut rng, 200, 1);
    let mut g = common::Gen(&mut rng);
    let features: Vec<f32> = (0..200 * c as usize).map(|_| g.range(-1.0, 1.0)).collect();
    host.add_attribute(AttributeSpec::features(c), features).expect("features");
    let cam =
        Camera::look_at(w, h, w as f32, w as f32, glam::Vec3::ZERO, glam::Vec3::new(0.0, 0.0, 4.0), glam::Vec3::NEG_Y);
    let target = Buffer::from_slice(&ctx, "target", &(0..3 * w * h).map(|_| g.range(0.2, 0.8)).collect::<Vec<_>>())
        .expect("target");
    let feature_target =
        Buffer::from_slice(&ctx, "features", &(0..c * w * h).map(|_| g.range(-1.0, 1.0)).collect::<Vec<_>>())
            .expect("feature target");
    let (prior, opts) = random_prior(&mut g, w * h);
    let step_with = |depth: bool| {
        let scene = GpuScene::upload(&ctx, &host).expect("upload");
        let m = GpuScene::zeros_like(&ctx, &scene).expect("m");
        let v = GpuScene::zeros_like(&ctx, &scene).expect("v");
        let mut step = TrainStep::new(&ctx, &scene, (w * h) as usize, true).expect("step");
        step.enable_features(c, FeatureLossConfig::default(), None).expect("features");
        if depth {
            let mut ds = DepthStep::new(&ctx, opts.clone(), 10, 3, (w * h) as usize).expect("depth step");
            ds.prior = Some(prior.clone());
            step.depth = Some(ds);
        }
        let view = StepView {
            camera: &cam,
            target: &target,
            mask: None,
            features: Some(StepFeatureTarget { target: &feature_target, channels: c, height: h, width: w }),
            objects: None,
        };
        let r = step.run(&scene, &m, &v, &view, &RenderOptions::default(), 0.2, &LearningRates::new(), 1).expect("run");
        let depth_loss = step.depth.as_ref().map_or(0.0, |d| d.last_loss);
        (r.total, depth_loss, step.grads.params.download().expect("grads"))
    };
    let (plain, _, plain_grads) = step_with(false);
    let (total, depth_loss, grads) = step_with(true);
    assert!(depth_loss > 0.0 && depth_loss.is_finite(), "depth loss {depth_loss}");
    let added = total - plain;
    assert!((added - 0.5 * depth_loss).abs() <= 1e-4 * added.abs().max(1e-3), "added {added}, depth {depth_loss}");
    assert_ne!(plain_grads.means, grads.means, "the depth term's gradient did not reach the means");
    common::assert_validation_clean(&ctx);
}

/// Depth priors with 2DGS and its surface losses (since 2026-12-18): the backward is linear in
/// the pixel gradients, so one step's gradient with both terms must be the photometric one plus
/// what each term adds alone; before, the surface losses' depth gradient replaced the prior's.
/// At depth_ratio 0.5 the two depth gradients are summed in one buffer; at 1 the surface
/// depth is the median (its own gradient slot) and the prior keeps the expected depth's.
#[test]
fn depth_priors_and_surface_losses_add_in_a_surfel_step() {
    use vksplat::attributes::LearningRates;
    use vksplat::camera::Camera;
    use vksplat::scene::SplatKind;
    use vksplat::train::depth::DepthStep;
    use vksplat::train::{StepView, SurfaceStep, TrainStep};
    use vksplat::vk::Buffer;

    let ctx = common::ctx();
    let mut rng = common::Rng::for_test("depth_priors_and_surface_losses_add");
    let (w, h) = (44u32, 34u32);
    let host = common::front_scene(&mut rng, 150, 1);
    let mut g = common::Gen(&mut rng);
    let cam =
        Camera::look_at(w, h, w as f32, w as f32, glam::Vec3::ZERO, glam::Vec3::new(0.0, 0.0, 4.0), glam::Vec3::NEG_Y);
    let target = Buffer::from_slice(&ctx, "target", &(0..3 * w * h).map(|_| g.range(0.2, 0.8)).collect::<Vec<_>>())
        .expect("target");
    let (prior, opts) = random_prior(&mut g, w * h);
    let step_with = |surface: SurfaceStep, depth: bool| {
        let scene = GpuScene::upload_as(&ctx, &host, SplatKind::Surfel2d).expect("upload");
        let m = GpuScene::zeros_like(&ctx, &scene).expect("m");
        let v = GpuScene::zeros_like(&ctx, &scene).expect("v");
        let mut step = TrainStep::new(&ctx, &scene, (w * h) as usize, true).expect("step");
        step.surface_step = surface;
        if depth {
            let mut ds = DepthStep::new(&ctx, opts.clone(), 10, 3, (w * h) as usize).expect("depth step");
            ds.prior = Some(prior.clone());
            step.depth = Some(ds);
        }
        let view = StepView { camera: &cam, target: &target, mask: None, features: None, objects: None };
        let r = step.run(&scene, &m, &v, &view, &RenderOptions::default(), 0.2, &LearningRates::new(), 1).expect("run");
        let depth_loss = step.depth.as_ref().map_or(0.0, |d| d.last_loss);
        (r.total, depth_loss, step.grads.params.download().expect("grads"))
    };
    let flat = |p: &vksplat::scene::GaussianScene| -> Vec<f64> {
        let mut v: Vec<f64> = p.means.iter().flatten().map(|&x| f64::from(x)).collect();
        v.extend(p.log_scales.iter().flatten().map(|&x| f64::from(x)));
        v.extend(p.quats.iter().flatten().map(|&x| f64::from(x)));
        v.extend(p.opacity_logits.iter().map(|&x| f64::from(x)));
        v
    };
    let (_, _, none) = step_with(SurfaceStep::default(), false);
    let (_, _, prior_only) = step_with(SurfaceStep::default(), true);
    let none = flat(&none);
    let prior_term: Vec<f64> = flat(&prior_only).iter().zip(&none).map(|(a, b)| a - b).collect();
    let norm = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
    assert!(norm(&prior_term) > 1e-6 * norm(&none), "the prior moved no gradient");
    for ratio in [0.5f32, 1.0] {
        let surface = SurfaceStep { lambda_normal: 0.05, lambda_dist: 10.0, depth_ratio: ratio };
        let (surface_total, _, surface_only) = step_with(surface, false);
        let (total, depth_loss, both) = step_with(surface, true);
        assert!(depth_loss > 0.0 && depth_loss.is_finite(), "ratio {ratio}: depth loss {depth_loss}");
        let added = total - surface_total;
        assert!(
            (added - 0.5 * depth_loss).abs() <= 1e-4 * added.abs().max(1e-3),
            "ratio {ratio}: added {added}, depth {depth_loss}"
        );
        let (surface_only, both) = (flat(&surface_only), flat(&both));
        let surface_term: Vec<f64> = surface_only.iter().zip(&none).map(|(a, b)| a - b).collect();
        assert!(norm(&surface_term) > 1e-6 * norm(&none), "ratio {ratio}: the surface losses moved no gradient");
        let residual: Vec<f64> = both.iter().zip(&surface_only).zip(&prior_term).map(|((b, s), p)| b - s - p).collect();
        let scale = norm(&prior_term).min(norm(&surface_term));
        eprintln!(
            "ratio {ratio}: residual {:.3e}, prior term {:.3e}, surface term {:.3e}, whole {:.3e}",
            norm(&residual),
            norm(&prior_term),
            norm(&surface_term),
            norm(&both)
        );
        assert!(
            norm(&residual) <= 1e-3 * scale + 1e-4 * norm(&both),
            "ratio {ratio}: both terms' gradient is not the sum of each's: residual {:.3e}, prior {:.3e}, surface {:.3e}",
            norm(&residual),
            norm(&prior_term),
            norm(&surface_term)
        );
    }
    common::assert_validation_clean(&ctx);
}
