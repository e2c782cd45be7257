//! Feature distillation training (Feature 3DGS) on the real lego subset (100×100 views): the
//! feature loss falls and the PLY carries `feat_*`; `--deterministic` runs with features (and a
//! decoder) are bit-identical, PLY and decoder, and a resumed run equals an uninterrupted one,
//! for 3DGS and 2DGS; bad feature folders are errors naming the file before training; and
//! features that are a smooth function of 3D position, rendered by the f64 reference at the
//! training views of a scene trained on lego, are recovered at the held-out views.

mod common;

use common::train::{lego, out_dir, Record};

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use vksplat::attributes::AttributeSpec;
use vksplat::dataset::{load_image, Dataset};
use vksplat::io::{feature_npy_path, save_feature_npy, FeatureMap};
use vksplat::kernels::FeatureLossKind;
use vksplat::scene::{GaussianScene, SplatKind};
use vksplat::train::{train, Checkpoint, FeatureTraining, TrainConfig, FEATURE_DECODER_FILE};

fn small_config(iterations: u32) -> TrainConfig {
    TrainConfig {
        iterations,
        random_init_points: 1500,
        densify_from: 9,
        densify_every: 10,
        densify_until: 25,
        opacity_reset_every: 20,
        seed: 5,
        ..TrainConfig::default()
    }
}

/// Box-filters interleaved RGB `w × h` by `f` into a channel-major `(3, h/f, w/f)` map.
fn rgb_target(rgb: &[f32], w: u32, h: u32, f: u32) -> FeatureMap {
    let (tw, th) = (w / f, h / f);
    let mut data = vec![0.0f32; 3 * (tw * th) as usize];
    for c in 0..3 {
        for y in 0..th {
            for x in 0..tw {
                let mut s = 0.0;
                for dy in 0..f {
                    for dx in 0..f {
                        s += rgb[3 * ((y * f + dy) * w + x * f + dx) as usize + c as usize];
                    }
                }
                data[((c * th + y) * tw + x) as usize] = s / (f * f) as f32;
            }
        }
    }
    FeatureMap::new(3, th, tw, data).unwrap()
}

/// A float16 `.npy` of `map` (values rounded to half; these targets are exact in it).
fn save_f16_npy(path: &Path, map: &FeatureMap) {
    let header = format!(
        "{{'descr': '<f2', 'fortran_order': False, 'shape': ({}, {}, {}), }}",
        map.channels, map.height, map.width
    );
    let mut header = header;
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
    bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
    bytes.extend_from_slice(header.as_bytes());
    for v in &map.data {
        bytes.extend_from_slice(&f32_to_f16(*v).to_le_bytes());
    }
    std::fs::write(path, bytes).unwrap();
}

/// f32 → IEEE half, round to nearest even (values below the normal range flush to zero; the
/// test values lie in [0, 1]).
fn f32_to_f16(v: f32) -> u16 {
    if v.abs() < 6.2e-5 {
        return 0;
    }
    let b = v.to_bits();
    let sign = ((b >> 16) & 0x8000) as u16;
    let exp = ((b >> 23) & 0xff) as i32 - 127 + 15;
    assert!((1..31).contains(&exp), "{v} outside the normal half range");
    let mant = b & 0x7f_ffff;
    let mut h = (u32::from(sign) | ((exp as u32) << 10) | (mant >> 13)) as u16;
    let rest = mant & 0x1fff;
    if rest > 0x1000 || (rest == 0x1000 && h & 1 == 1) {
        h += 1;
    }
    h
}

/// Writes each training view's target, the RGB image box-filtered to half size (every other
/// view as float16), into a fresh folder.
fn rgb_targets(dataset: &Dataset, name: &str) -> PathBuf {
    let dir = out_dir(name);
    std::fs::create_dir_all(&dir).unwrap();
    for (k, v) in dataset.train_views().enumerate() {
        let image = load_image(v, dataset.background).unwrap();
        let map = rgb_target(&image.rgb, image.width, image.height, 2);
        let path = feature_npy_path(&dir, Path::new(&v.name));
        if k % 2 == 0 {
            save_feature_npy(&path, &map).unwrap();
        } else {
            save_f16_npy(&path, &map);
        }
    }
    dir
}

fn features(dir: &Path, decoder: Option<u32>) -> Option<FeatureTraining> {
    Some(FeatureTraining { dir: dir.to_path_buf(), lambda: 1.0, loss: FeatureLossKind::L1, decoder_channels: decoder })
}

fn feature_values(scene: &GaussianScene) -> Option<(u32, &[f32])> {
    scene.extra.iter().find(|a| a.spec.name == vksplat::attributes::FEATURES).map(|a| (a.spec.width, &a.values[..]))
}

#[test]
fn feature_training_lowers_the_feature_loss_and_writes_features() {
    let ctx = common::ctx();
    let dataset = lego();
    let targets = rgb_targets(&dataset, "rgb-targets");
    // Feature 3DGS's rate (1e-3) moves a feature by at most ~0.04 in 40 steps, less than the
    // loss varies between views; 2e-2 shows the fall within the test's few steps.
    let fast = AttributeSpec {
        optimizer: vksplat::attributes::Optimizer::Adam { group: "features".into(), lr: 2e-2 },
        ..AttributeSpec::features(3)
    };
    let run = |lambda: f32, name: &str| {
        let out = out_dir(name);
        let f = FeatureTraining { lambda, ..features(&targets, None).unwrap() };
        let config = TrainConfig {
            features: Some(f),
            extra_attributes: vec![fast.clone()],
            deterministic: true,
            ..small_config(40)
        };
        let mut rec = Record::default();
        let summary = train(&ctx, &dataset, &out, &config, None, &AtomicBool::new(false), &mut rec).unwrap();
        let losses: Vec<f32> = rec.steps.iter().map(|s| s.feature_loss.expect("a feature loss every step")).collect();
        assert!(losses.iter().all(|v| v.is_finite() && *v >= 0.0), "{losses:?}");
        let scene = vksplat::io::load_ply(&summary.final_ply).unwrap().scene;
        let _ = std::fs::remove_dir_all(out);
        (losses, summary, rec.steps, scene)
    };
    // λ = 0: the features get no gradient and stay 0, so each step's feature loss is the mean
    // |target| of its view: the baseline of the same views in the same order.
    let (baseline, _, _, still) = run(0.0, "learn-off");
    assert!(feature_values(&still).expect("feat_* in the PLY").1.iter().all(|v| *v == 0.0));
    let (losses, summary, steps, scene) = run(1.0, "learn-on");
    assert_eq!(losses[0], baseline[0], "both start from zero features");
    let ratio: Vec<f32> = losses.iter().zip(&baseline).map(|(l, b)| l / b).collect();
    let late = ratio[30..].iter().sum::<f32>() / 10.0;
    eprintln!("feature loss / zero-feature loss per step: {ratio:?}");
    // From random points the early geometry is not multi-view consistent (a point lit by the
    // object in one view covers background in another), so the features first overshoot
    // (ratios above 1) and only then fall: by the last steps they beat zero features. How well
    // features are recovered on a consistent geometry is the distillation test's.
    assert!(late < 1.0, "feature loss relative to zero features, last 10 steps: {late}");
    // The step's loss includes the weighted feature loss.
    assert!(steps.iter().all(|s| s.loss >= s.feature_loss.unwrap_or(0.0)));
    let mean = summary.feature_loss.expect("summary feature loss");
    let last_pass = losses[losses.len() - dataset.train_views().count()..].iter().sum::<f32>()
        / dataset.train_views().count() as f32;
    assert_eq!(mean, last_pass, "the summary's mean is over the last pass over the views");
    assert!(summary.feature_decoder.is_none());
    let (width, values) = feature_values(&scene).expect("the PLY has feat_*");
    assert_eq!(width, 3);
    assert!(values.iter().all(|v| v.is_finite()) && values.iter().any(|v| *v != 0.0));
    // Densified (at 10, 20 and 30): every Gaussian has its features.
    assert_eq!(values.len(), 3 * scene.len());
    assert!(!summary.final_ply.with_file_name(FEATURE_DECODER_FILE).exists());
    let _ = std::fs::remove_dir_all(targets);
    common::assert_validation_clean(&ctx);
}

/// Two deterministic runs, an interrupted + resumed one, all with features and a decoder
/// (4 rendered channels → 3), give the same bytes.
fn deterministic_and_resumed(mode: SplatKind, iterations: u32, stop_at: u32, tag: &str) {
    let ctx = common::ctx();
    let dataset = lego();
    let targets = rgb_targets(&dataset, &format!("{tag}-targets"));
    let base = match mode {
        SplatKind::Gaussian3d => small_config(iterations),
        SplatKind::Surfel2d => TrainConfig {
            normal_from: 3,
            dist_from: 3,
            lambda_dist: 10.0,
            ..TrainConfig { mode, lr_opacity: 0.05, prune_opacity: 0.05, ..small_config(iterations) }
        },
    };
    let config =
        TrainConfig { deterministic: true, save_every: stop_at, features: features(&targets, Some(4)), ..base };
    let never = AtomicBool::new(false);
    let (a, b, c) = (out_dir(&format!("{tag}-a")), out_dir(&format!("{tag}-b")), out_dir(&format!("{tag}-c")));
    let ra = train(&ctx, &dataset, &a, &config, None, &never, &mut Record::default()).unwrap();
    let rb = train(&ctx, &dataset, &b, &config, None, &never, &mut Record::default()).unwrap();
    let read = |p: &Path| std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    let (pa, da) = (read(&ra.final_ply), read(&ra.final_ply.with_file_name(FEATURE_DECODER_FILE)));
    assert_eq!(ra.feature_decoder.as_deref(), Some(ra.final_ply.with_file_name(FEATURE_DECODER_FILE).as_path()));
    assert_eq!(pa, read(&rb.final_ply), "{tag}: two deterministic runs differ (PLY)");
    assert_eq!(da, read(&rb.final_ply.with_file_name(FEATURE_DECODER_FILE)), "{tag}: decoders differ");
    let decoder = vksplat::train::load_feature_decoder(ra.final_ply.with_file_name(FEATURE_DECODER_FILE)).unwrap();
    assert_eq!((decoder.in_channels, decoder.out_channels), (4, 3));
    let scene = vksplat::io::load_ply_auto(&ra.final_ply).unwrap();
    assert_eq!(scene.kind, mode);
    assert_eq!(feature_values(&scene.scene).map(|f| f.0), Some(4));

    let flag = Arc::new(AtomicBool::new(false));
    let mut rec = Record { stop_at: Some((stop_at, flag.clone())), ..Record::default() };
    let part = train(&ctx, &dataset, &c, &config, None, &flag, &mut rec).unwrap();
    assert!(part.interrupted && part.iterations == stop_at);
    let ckpt = Checkpoint::load(c.join("ckpt")).unwrap();
    assert!(ckpt.extra.get("feature_decoder").is_some());
    let resumed = train(&ctx, &dataset, &c, &config, Some(&c.join("ckpt")), &never, &mut Record::default()).unwrap();
    assert_eq!(resumed.iterations, iterations);
    assert_eq!(pa, read(&resumed.final_ply), "{tag}: resumed run differs from the uninterrupted one (PLY)");
    assert_eq!(da, read(&resumed.final_ply.with_file_name(FEATURE_DECODER_FILE)), "{tag}: resumed decoder differs");

    // Resuming with features off, without the decoder or with another width is refused.
    let ck = c.join("ckpt");
    for (bad, needle) in [
        (TrainConfig { features: None, ..config.clone() }, "with features"),
        (TrainConfig { features: features(&targets, None), ..config.clone() }, "--feature-decoder"),
        (TrainConfig { features: features(&targets, Some(5)), ..config.clone() }, "--feature-decoder is 5"),
    ] {
        let err = train(&ctx, &dataset, &c, &bad, Some(&ck), &never, &mut Record::default()).unwrap_err().to_string();
        assert!(err.contains(needle), "{tag}: {err}");
    }
    for d in [a, b, c, targets] {
        let _ = std::fs::remove_dir_all(d);
    }
    common::assert_validation_clean(&ctx);
}

#[test]
fn deterministic_feature_runs_are_bit_identical_and_resume_exactly() {
    // Densifies at 10; stopped at 10 (after its densification), resumed to 16 (tests/train.rs
    // resumes across an opacity reset).
    deterministic_and_resumed(SplatKind::Gaussian3d, 16, 10, "det3d");
}

#[test]
fn deterministic_surfel_feature_runs_are_bit_identical_and_resume_exactly() {
    // Surface losses on from iteration 4; densifies at 10; stopped at 10, resumed to 16.
    deterministic_and_resumed(SplatKind::Surfel2d, 16, 10, "det2d");
}

/// Spoils one view's feature file in a copy of the folder; returns the file it spoiled.
type Spoil<'a> = Box<dyn Fn(&Path) -> PathBuf + 'a>;

#[test]
fn bad_feature_targets_are_errors_naming_the_file() {
    let ctx = common::ctx();
    let dataset = lego();
    let never = AtomicBool::new(false);
    let views: Vec<_> = dataset.train_views().collect();
    let good = FeatureMap::new(2, 5, 7, vec![0.25; 70]).unwrap();
    let setups: Vec<(&str, Spoil, &str)> = vec![
        (
            "missing",
            Box::new(|dir: &Path| {
                let p = feature_npy_path(dir, Path::new(&views[3].name));
                std::fs::remove_file(&p).unwrap();
                p
            }),
            "missing",
        ),
        (
            "channels",
            Box::new(|dir: &Path| {
                let p = feature_npy_path(dir, Path::new(&views[5].name));
                save_feature_npy(&p, &FeatureMap::new(3, 5, 7, vec![0.0; 105]).unwrap()).unwrap();
                p
            }),
            "same C",
        ),
        (
            "nan",
            Box::new(|dir: &Path| {
                let p = feature_npy_path(dir, Path::new(&views[7].name));
                let mut m = FeatureMap::new(2, 5, 7, vec![0.25; 70]).unwrap();
                m.data[40] = f32::NAN;
                save_feature_npy(&p, &m).unwrap();
                p
            }),
            "NaN",
        ),
        (
            "truncated",
            Box::new(|dir: &Path| {
                let p = feature_npy_path(dir, Path::new(&views[1].name));
                let bytes = std::fs::read(&p).unwrap();
                std::fs::write(&p, &bytes[..bytes.len() - 9]).unwrap();
                p
            }),
            "truncated",
        ),
    ];
    for (name, break_it, needle) in setups {
        let dir = out_dir(&format!("bad-{name}"));
        std::fs::create_dir_all(&dir).unwrap();
        for v in &views {
            save_feature_npy(feature_npy_path(&dir, Path::new(&v.name)), &good).unwrap();
        }
        let culprit = break_it(&dir);
        let file = culprit.file_name().unwrap().to_string_lossy().into_owned();
        if name != "nan" {
            // The header check (what the CLI runs before the output folder) finds it already.
            let err = vksplat::train::check_feature_targets(&dir, &dataset).unwrap_err().to_string();
            assert!(err.contains(&file) && err.contains(needle), "{name}: {err}");
        }
        let out = out_dir(&format!("bad-{name}-out"));
        let config = TrainConfig { features: features(&dir, None), ..small_config(2) };
        let err = train(&ctx, &dataset, &out, &config, None, &never, &mut Record::default()).unwrap_err().to_string();
        assert!(err.contains(&file) && err.contains(needle), "{name}: {err}");
        assert!(!out.join("ckpt").exists() && !out.join("cameras.json").exists(), "{name}: wrote before failing");
        for d in [dir, out] {
            let _ = std::fs::remove_dir_all(d);
        }
    }
    // Options: a negative weight, a decoder of 0 channels, a folder that is not one.
    let dir = out_dir("bad-options");
    std::fs::create_dir_all(&dir).unwrap();
    for (f, needle) in [
        (FeatureTraining { lambda: -1.0, ..features(&dir, None).unwrap() }, "--lambda-feature"),
        (FeatureTraining { decoder_channels: Some(0), ..features(&dir, None).unwrap() }, "--feature-decoder"),
        (FeatureTraining { dir: dir.join("nope"), ..features(&dir, None).unwrap() }, "not a folder"),
    ] {
        let config = TrainConfig { features: Some(f), ..small_config(2) };
        let err = config.validate().unwrap_err().to_string();
        assert!(err.contains(needle), "{err}");
    }
    let _ = std::fs::remove_dir_all(dir);
    common::assert_validation_clean(&ctx);
}

/// `C` features that are a smooth function of world position: sin/cos of random projections.
pub struct SmoothField {
    dirs: Vec<[f64; 3]>,
    phases: Vec<f64>,
}

impl SmoothField {
    pub fn new(channels: u32, frequency: f64, seed: u64) -> Self {
        let mut rng = vksplat::rng::SplitMix64(seed);
        let mut dirs = Vec::new();
        let mut phases = Vec::new();
        for _ in 0..channels {
            let v = [rng.next_f64() - 0.5, rng.next_f64() - 0.5, rng.next_f64() - 0.5];
            let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt().max(1e-9);
            dirs.push(v.map(|x| frequency * x / n));
            phases.push(std::f64::consts::TAU * rng.next_f64());
        }
        Self { dirs, phases }
    }

    /// `[N × C]` row-major features of the scene's means.
    pub fn at_means(&self, scene: &GaussianScene) -> Vec<f64> {
        let mut out = Vec::with_capacity(scene.len() * self.dirs.len());
        for m in &scene.means {
            for (c, (d, p)) in self.dirs.iter().zip(&self.phases).enumerate() {
                let t = d[0] * f64::from(m[0]) + d[1] * f64::from(m[1]) + d[2] * f64::from(m[2]) + p;
                out.push(if c % 2 == 0 { t.sin() } else { t.cos() });
            }
        }
        out
    }
}

/// The f64 reference render of `features` at `camera`, as f32 `(C, H, W)`.
fn reference_map(
    scene: &GaussianScene,
    kind: SplatKind,
    camera: &vksplat::camera::Camera,
    features: &[f64],
    c: u32,
) -> FeatureMap {
    let img = match kind {
        SplatKind::Gaussian3d => vksplat::reference::render_features(scene, camera, features, c, &[], scene.sh_degree),
        SplatKind::Surfel2d => {
            vksplat::reference::render_surfel_features(scene, camera, features, c, &[], scene.sh_degree)
        }
    }
    .unwrap();
    FeatureMap::new(c, img.height, img.width, img.data.iter().map(|&v| v as f32).collect()).unwrap()
}

/// Mean |a − b| per channel.
fn mean_abs_per_channel(a: &[f32], b: &[f32], c: u32) -> Vec<f64> {
    let p = a.len() / c as usize;
    (0..c as usize)
        .map(|k| {
            let (x, y) = (&a[k * p..(k + 1) * p], &b[k * p..(k + 1) * p]);
            x.iter().zip(y).map(|(u, v)| f64::from((u - v).abs())).sum::<f64>() / p as f64
        })
        .collect()
}

/// The distillation check of issue 10 item 9, shared with the measurement
/// (`VKSPLAT_DISTILL_*` variables size it up; the test runs the tiny default):
/// 1. train the geometry on lego (RGB only);
/// 2. features f(mean) (C = 8, sin/cos of random projections of the world position) rendered by
///    the f64 reference at every view; the training views' renders are written as targets at
///    half resolution (the render is resized to them);
/// 3. from a checkpoint of that scene with zero features, train the features only (every other
///    group's learning rate 0, no densification or opacity reset);
/// 4. at the held-out views, compare the GPU render of the learned features with the reference
///    render of f(mean). Returns (per-channel mean |error|, per-channel mean |reference|).
fn distill(kind: SplatKind, tag: &str) -> (Vec<f64>, Vec<f64>) {
    let env = |k: &str, d: u32| std::env::var(k).ok().and_then(|v| v.parse().ok()).unwrap_or(d);
    let geometry_iters = env("VKSPLAT_DISTILL_GEOMETRY_ITERS", 60);
    let feature_iters = env("VKSPLAT_DISTILL_FEATURE_ITERS", 120);
    let points = env("VKSPLAT_DISTILL_POINTS", 1500) as usize;
    let lr = std::env::var("VKSPLAT_DISTILL_LR").ok().and_then(|v| v.parse().ok()).unwrap_or(5e-2f32);
    let ctx = common::ctx();
    let dataset = lego();
    let never = AtomicBool::new(false);
    let geo = out_dir(&format!("{tag}-geometry"));
    let base = match kind {
        SplatKind::Gaussian3d => TrainConfig::default(),
        SplatKind::Surfel2d => TrainConfig::surfels(),
    };
    let config = TrainConfig {
        iterations: geometry_iters,
        random_init_points: points,
        densify_from: 20,
        densify_every: 20,
        densify_until: geometry_iters.saturating_sub(10),
        opacity_reset_every: 0,
        seed: 11,
        eval_images: false,
        ..base
    };
    let t = std::time::Instant::now();
    train(&ctx, &dataset, &geo, &config, None, &never, &mut Record::default()).unwrap();
    let trained = Checkpoint::load(geo.join("ckpt")).unwrap();
    eprintln!("{tag}: geometry {geometry_iters} iterations in {:.1} s", t.elapsed().as_secs_f64());

    // Targets: the f64 reference render of f(mean) at the training views, at half size.
    let c = 8u32;
    let field = SmoothField::new(c, 3.0, 0xF3A7);
    let truth = field.at_means(&trained.scene);
    let targets = out_dir(&format!("{tag}-targets"));
    std::fs::create_dir_all(&targets).unwrap();
    for v in dataset.train_views() {
        let full = reference_map(&trained.scene, kind, &v.camera, &truth, c);
        let half = half_size(&full);
        save_feature_npy(feature_npy_path(&targets, Path::new(&v.name)), &half).unwrap();
    }

    // The trained scene with zero features, as a step-0 checkpoint.
    let spec = AttributeSpec::features(c);
    let spec =
        AttributeSpec { optimizer: vksplat::attributes::Optimizer::Adam { group: "features".into(), lr }, ..spec };
    let with_features = |s: &GaussianScene| {
        let mut s = s.clone();
        s.add_attribute(spec.clone(), vec![0.0; s.len() * c as usize]).unwrap();
        s
    };
    let distilled = out_dir(&format!("{tag}-distilled"));
    std::fs::create_dir_all(&distilled).unwrap();
    let start = Checkpoint {
        step: 0,
        scene: with_features(&trained.scene),
        exp_avg: with_features(&trained.exp_avg),
        exp_avg_sq: with_features(&trained.exp_avg_sq),
        extra: serde_json::json!({
            "rng": 1,
            "order": [],
            "kind": vksplat::train::resume::kind_name(kind),
            "dataset": vksplat::train::dataset_identity(&dataset),
            "features": { "channels": c },
        }),
    };
    start.save(distilled.join("start.ckpt")).unwrap();
    let frozen = TrainConfig {
        iterations: feature_iters,
        lr_position_init: 0.0,
        lr_position_final: 0.0,
        lr_scale: 0.0,
        lr_rotation: 0.0,
        lr_opacity: 0.0,
        lr_sh_dc: 0.0,
        lr_sh_rest: 0.0,
        densify_every: 0,
        opacity_reset_every: 0,
        lambda_normal: 0.0,
        lambda_dist: 0.0,
        extra_attributes: vec![spec.clone()],
        features: features(&targets, None),
        deterministic: true,
        eval_images: false,
        ..config
    };
    let t = std::time::Instant::now();
    let mut rec = Record::default();
    let summary =
        train(&ctx, &dataset, &distilled, &frozen, Some(&distilled.join("start.ckpt")), &never, &mut rec).unwrap();
    let losses: Vec<f32> = rec.steps.iter().filter_map(|s| s.feature_loss).collect();
    eprintln!(
        "{tag}: features {feature_iters} iterations in {:.1} s; training feature loss {:.4} -> {:.4}",
        t.elapsed().as_secs_f64(),
        losses.first().copied().unwrap_or(f32::NAN),
        summary.feature_loss.unwrap_or(f32::NAN)
    );
    let learned = vksplat::io::load_ply_auto(&summary.final_ply).unwrap();
    // Geometry frozen: the same means as the trained scene, bit for bit.
    assert_eq!(learned.scene.means, trained.scene.means, "{tag}: the geometry moved");

    // Held-out views: the GPU render of the learned features vs the reference render of f(mean).
    let gpu_scene = vksplat::render::GpuScene::upload_as(&ctx, &learned.scene, kind).unwrap();
    let mut renderer = vksplat::render::Renderer::new(&ctx).unwrap();
    let input = vksplat::render::FeatureInput::of_scene(&gpu_scene).unwrap();
    let (mut err, mut scale) = (vec![0.0; c as usize], vec![0.0; c as usize]);
    let eval: Vec<_> = dataset.eval_views().collect();
    assert!(!eval.is_empty());
    let zeros = vec![0.0f32; (c * 100 * 100) as usize];
    for v in &eval {
        let out = renderer.render_features(&gpu_scene, &v.camera, &Default::default(), &input).unwrap();
        let reference = reference_map(&trained.scene, kind, &v.camera, &truth, c);
        let e = mean_abs_per_channel(&out.features, &reference.data, c);
        let s = mean_abs_per_channel(&zeros[..reference.data.len()], &reference.data, c);
        for k in 0..c as usize {
            err[k] += e[k] / eval.len() as f64;
            scale[k] += s[k] / eval.len() as f64;
        }
    }
    for d in [geo, targets, distilled] {
        let _ = std::fs::remove_dir_all(d);
    }
    common::assert_validation_clean(&ctx);
    (err, scale)
}

/// Box-filters a `(C, H, W)` map to `(C, H/2, W/2)`.
fn half_size(m: &FeatureMap) -> FeatureMap {
    let (h, w) = (m.height / 2, m.width / 2);
    let mut data = Vec::with_capacity((m.channels * h * w) as usize);
    for c in 0..m.channels {
        let plane = m.channel(c);
        for y in 0..h {
            for x in 0..w {
                let at = |dy: u32, dx: u32| plane[((2 * y + dy) * m.width + 2 * x + dx) as usize];
                data.push(0.25 * (at(0, 0) + at(0, 1) + at(1, 0) + at(1, 1)));
            }
        }
    }
    FeatureMap::new(m.channels, h, w, data).unwrap()
}

fn report_and_check(tag: &str, err: &[f64], scale: &[f64]) {
    let mean_err = err.iter().sum::<f64>() / err.len() as f64;
    let mean_scale = scale.iter().sum::<f64>() / scale.len() as f64;
    eprintln!(
        "{tag}: held-out mean |render - reference| per channel {:?} (mean {mean_err:.4}); mean |reference| {:?} (mean \
         {mean_scale:.4}); ratio {:.3}",
        err.iter().map(|e| format!("{e:.4}")).collect::<Vec<_>>(),
        scale.iter().map(|e| format!("{e:.4}")).collect::<Vec<_>>(),
        mean_err / mean_scale
    );
    // Loose: the learned features explain most of the held-out signal (zero features: ratio 1).
    assert!(mean_err < 0.6 * mean_scale, "{tag}: held-out error {mean_err} vs signal {mean_scale}");
}

#[test]
fn distilled_smooth_features_are_recovered_at_held_out_views() {
    let (err, scale) = distill(SplatKind::Gaussian3d, "distill3d");
    report_and_check("3dgs", &err, &scale);
}
