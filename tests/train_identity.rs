//! Identity training (Gaussian Grouping) on the real lego subset (100×100 views), each view's
//! alpha > 0.5 as a one-object mask (id 1 on the object, 0 background; even views as 8-bit
//! grey PNGs at the full 800×800, so the trainer downscales them, odd views as palette PNGs at
//! the training size): the identity loss falls, the PLY carries `obj_dc_*` and
//! `classifier.npz` is written; `--deterministic` runs are bit-identical (PLY and classifier)
//! and a resumed run equals an uninterrupted one; bad mask folders are errors naming the file,
//! before anything is written. Target-specific training (`targets`): masks and images mapped
//! exactly, bad targets refused, and semantic densification prunes the Gaussians of low target
//! probability.

mod common;

use common::train::{lego, out_dir, Record};

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use vksplat::attributes::{AttributeSpec, IDENTITY};
use vksplat::dataset::{load_image, Dataset};
use vksplat::scene::GaussianScene;
use vksplat::train::identity::object_mask_path;
use vksplat::train::{
    load_classifier, load_object_masks, train, Checkpoint, IdentityTraining, TrainConfig, CLASSIFIER_FILE,
};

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

/// Writes an 8-bit PNG of `ids` (`w × h`): grey, or palette (index = id) with DEVA-like colours.
fn write_ids(path: &Path, w: u32, h: u32, ids: &[u8], palette: bool) {
    let file = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut enc = png::Encoder::new(file, w, h);
    enc.set_depth(png::BitDepth::Eight);
    if palette {
        enc.set_color(png::ColorType::Indexed);
        let mut pal = vec![0u8; 3 * 256];
        for i in 1..256 {
            pal[3 * i] = (i * 97 % 256) as u8;
            pal[3 * i + 1] = (i * 57 % 256) as u8;
            pal[3 * i + 2] = 128;
        }
        enc.set_palette(pal);
    } else {
        enc.set_color(png::ColorType::Grayscale);
    }
    let mut writer = enc.write_header().unwrap();
    writer.write_image_data(ids).unwrap();
}

/// One-object masks from the views' alpha into a fresh folder.
fn alpha_masks(dataset: &Dataset, name: &str) -> PathBuf {
    let dir = out_dir(name);
    std::fs::create_dir_all(&dir).unwrap();
    for (k, v) in dataset.train_views().enumerate() {
        let path = object_mask_path(&dir, v);
        if k % 2 == 0 {
            let full = image::open(&v.image_path).unwrap().to_rgba8();
            let ids: Vec<u8> = full.pixels().map(|p| u8::from(p.0[3] > 127)).collect();
            write_ids(&path, full.width(), full.height(), &ids, false);
        } else {
            let image = load_image(v, dataset.background).unwrap();
            let alpha = image.alpha.expect("lego views have alpha");
            let ids: Vec<u8> = alpha.iter().map(|a| u8::from(*a > 0.5)).collect();
            write_ids(&path, image.width, image.height, &ids, true);
        }
    }
    dir
}

fn identity(dir: &Path) -> Option<IdentityTraining> {
    Some(IdentityTraining { dir: dir.to_path_buf(), ..IdentityTraining::default() })
}

fn codes(scene: &GaussianScene) -> Option<(u32, &[f32])> {
    scene.extra.iter().find(|a| a.spec.name == IDENTITY).map(|a| (a.spec.width, &a.values[..]))
}

#[test]
fn identity_training_lowers_the_identity_loss_and_writes_codes_and_classifier() {
    let ctx = common::ctx();
    let dataset = lego();
    let masks = alpha_masks(&dataset, "alpha-masks");
    let out = out_dir("learn");
    // Gaussian Grouping's rates (codes 2.5e-3, classifier 5e-4) are made for 30k steps: in 60
    // the loss falls by ~2 % (0.93 → 0.915 in a trial), less than it varies between views.
    // 2e-2 and 1e-2 show the fall within the test's few steps.
    let fast = AttributeSpec {
        optimizer: vksplat::attributes::Optimizer::Adam { group: IDENTITY.into(), lr: 2e-2 },
        ..AttributeSpec::identity(16)
    };
    // The 3D term off: it pulls neighbouring codes together (λ 2), which in 60 steps slows the
    // 2D loss's fall (0.88 → 0.72 with it, short of the 20 % this test asks); it has its own test.
    let opts = IdentityTraining { classifier_lr: 1e-2, every_3d: 0, ..identity(&masks).unwrap() };
    let config =
        TrainConfig { identity: Some(opts), extra_attributes: vec![fast], deterministic: true, ..small_config(60) };
    let mut rec = Record::default();
    let summary = train(&ctx, &dataset, &out, &config, None, &AtomicBool::new(false), &mut rec).unwrap();
    let losses: Vec<f32> = rec.steps.iter().map(|s| s.identity_loss.expect("an identity loss every step")).collect();
    assert!(losses.iter().all(|v| v.is_finite() && *v >= 0.0), "{losses:?}");
    let views = dataset.train_views().count();
    let mean = |s: &[f32]| s.iter().sum::<f32>() / s.len() as f32;
    // One pass over the views at the start and one at the end: the same views, so the mean
    // compares like with like.
    let (first, last) = (mean(&losses[..views]), mean(&losses[losses.len() - views..]));
    eprintln!("identity loss per step: {losses:?}\nmean of the first pass {first}, of the last {last}");
    assert!(last < 0.8 * first, "identity loss did not fall: first pass {first}, last pass {last}");
    assert!(rec.steps.iter().all(|s| s.loss >= s.identity_loss.unwrap_or(0.0)));
    assert_eq!(summary.identity_loss, Some(last), "the summary's mean is over the last pass");
    let classifier_path = summary.final_ply.with_file_name(CLASSIFIER_FILE);
    assert_eq!(summary.classifier.as_deref(), Some(classifier_path.as_path()));
    let classifier = load_classifier(&classifier_path).unwrap();
    assert_eq!((classifier.in_channels, classifier.out_channels), (16, 2), "K = largest id + 1 = 2");
    let scene = vksplat::io::load_ply(&summary.final_ply).unwrap().scene;
    let (width, values) = codes(&scene).expect("the PLY has obj_dc_*");
    assert_eq!(width, 16);
    assert_eq!(values.len(), 16 * scene.len(), "densified: every Gaussian has its code");
    assert!(values.iter().all(|v| v.is_finite()));
    for d in [masks, out] {
        let _ = std::fs::remove_dir_all(d);
    }
    common::assert_validation_clean(&ctx);
}

#[test]
fn the_3d_consistency_term_runs_every_n_iterations_and_can_be_off() {
    let ctx = common::ctx();
    let dataset = lego();
    let masks = alpha_masks(&dataset, "alpha-masks-3d");
    let mut ran = Vec::new();
    for every in [3u32, 0] {
        let out = out_dir(&format!("consistency-{every}"));
        let opts = IdentityTraining { every_3d: every, lambda_3d: 2.0, ..identity(&masks).unwrap() };
        let config = TrainConfig { identity: Some(opts), deterministic: true, ..small_config(13) };
        let mut rec = Record::default();
        train(&ctx, &dataset, &out, &config, None, &AtomicBool::new(false), &mut rec).unwrap();
        let at: Vec<u32> = rec.steps.iter().filter(|s| s.identity_3d_loss.is_some()).map(|s| s.iteration).collect();
        let want: Vec<u32> =
            if every == 0 { vec![] } else { (1..=13u32).filter(|i| i.is_multiple_of(every)).collect() };
        assert_eq!(at, want, "every {every}");
        for s in &rec.steps {
            if let Some(l) = s.identity_3d_loss {
                // KL ≥ 0 and the step's loss includes it.
                assert!(l.is_finite() && l >= 0.0, "iteration {}: {l}", s.iteration);
                assert!(s.loss >= l + s.identity_loss.unwrap_or(0.0) - 1e-6, "iteration {}", s.iteration);
            }
        }
        ran.push(rec.steps.iter().filter_map(|s| s.identity_3d_loss).collect::<Vec<_>>());
        let _ = std::fs::remove_dir_all(out);
    }
    eprintln!("3D term every 3 iterations: {:?}", ran[0]);
    assert!(ran[0].iter().any(|&l| l > 0.0), "random codes disagree between neighbours: the term is > 0");
    let bad = TrainConfig {
        identity: Some(IdentityTraining { lambda_3d: f32::NAN, ..identity(&masks).unwrap() }),
        ..small_config(2)
    };
    assert!(bad.validate().unwrap_err().to_string().contains("--lambda-identity-3d"));
    let _ = std::fs::remove_dir_all(masks);
    common::assert_validation_clean(&ctx);
}

#[test]
fn deterministic_identity_runs_are_bit_identical_and_resume_exactly() {
    let ctx = common::ctx();
    let dataset = lego();
    let masks = alpha_masks(&dataset, "det-masks");
    // Densifies at 10; stopped at 10 (after its densification), resumed to 16 (tests/train.rs
    // resumes across an opacity reset).
    let (iterations, stop_at) = (16, 10);
    let opts = IdentityTraining { dim: 5, num_classes: Some(3), lambda: 0.5, ..identity(&masks).unwrap() };
    let config = TrainConfig {
        deterministic: true,
        save_every: stop_at,
        identity: Some(opts.clone()),
        ..small_config(iterations)
    };
    let never = AtomicBool::new(false);
    let (a, b, c) = (out_dir("det-a"), out_dir("det-b"), out_dir("det-c"));
    let ra = train(&ctx, &dataset, &a, &config, None, &never, &mut Record::default()).unwrap();
    let rb = train(&ctx, &dataset, &b, &config, None, &never, &mut Record::default()).unwrap();
    let read = |p: &Path| std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    let (pa, ca) = (read(&ra.final_ply), read(&ra.final_ply.with_file_name(CLASSIFIER_FILE)));
    assert_eq!(pa, read(&rb.final_ply), "two deterministic runs differ (PLY)");
    assert_eq!(ca, read(&rb.final_ply.with_file_name(CLASSIFIER_FILE)), "classifiers differ");
    let classifier = load_classifier(ra.final_ply.with_file_name(CLASSIFIER_FILE)).unwrap();
    assert_eq!((classifier.in_channels, classifier.out_channels), (5, 3), "--num-classes 3");

    let flag = Arc::new(AtomicBool::new(false));
    let mut rec = Record { stop_at: Some((stop_at, flag.clone())), ..Record::default() };
    let part = train(&ctx, &dataset, &c, &config, None, &flag, &mut rec).unwrap();
    assert!(part.interrupted && part.iterations == stop_at);
    let ckpt = Checkpoint::load(c.join("ckpt")).unwrap();
    assert!(ckpt.extra.get("identity_classifier").is_some());
    let resumed = train(&ctx, &dataset, &c, &config, Some(&c.join("ckpt")), &never, &mut Record::default()).unwrap();
    assert_eq!(resumed.iterations, iterations);
    assert_eq!(pa, read(&resumed.final_ply), "resumed run differs from the uninterrupted one (PLY)");
    assert_eq!(ca, read(&resumed.final_ply.with_file_name(CLASSIFIER_FILE)), "resumed classifier differs");

    // Resuming without masks, with another code width or class count is refused.
    let ck = c.join("ckpt");
    for (bad, needle) in [
        (TrainConfig { identity: None, ..config.clone() }, "--objects"),
        (
            TrainConfig { identity: Some(IdentityTraining { dim: 4, ..opts.clone() }), ..config.clone() },
            "--identity-dim 5",
        ),
        (
            TrainConfig { identity: Some(IdentityTraining { num_classes: Some(4), ..opts.clone() }), ..config.clone() },
            "--num-classes 3",
        ),
        (
            TrainConfig { identity: Some(IdentityTraining { num_classes: None, ..opts.clone() }), ..config.clone() },
            "classes",
        ),
    ] {
        let err = train(&ctx, &dataset, &c, &bad, Some(&ck), &never, &mut Record::default()).unwrap_err().to_string();
        assert!(err.contains(needle), "{err}");
    }
    for d in [a, b, c, masks] {
        let _ = std::fs::remove_dir_all(d);
    }
    common::assert_validation_clean(&ctx);
}

/// Depth priors with identity training (allowed since 2026-12-18): every step reports both
/// losses, and the priors change what is trained. The identity settings are the deterministic
/// test's (the same pipelines).
#[test]
fn depth_priors_train_with_identity_codes() {
    use vksplat::reference::depth_loss::PriorKind;
    use vksplat::train::depth::{DepthLossKind, DepthTraining};

    let ctx = common::ctx();
    let dataset = lego();
    let masks = alpha_masks(&dataset, "depth-masks");
    let priors = out_dir("depth-priors");
    std::fs::create_dir_all(&priors).unwrap();
    let mut g = vksplat::rng::SplitMix64(11);
    for v in dataset.train_views() {
        let stem = Path::new(&v.name).file_stem().unwrap().to_string_lossy().to_string();
        let (w, h) = (v.camera.width as usize, v.camera.height as usize);
        let values: Vec<f32> = (0..w * h).map(|_| 0.1 + (g.next_u32() >> 8) as f32 / (1u32 << 24) as f32).collect();
        vksplat::io::save_npy_f32(priors.join(format!("{stem}.npy")), &[h, w], &values).unwrap();
    }
    let opts = IdentityTraining { dim: 5, num_classes: Some(3), lambda: 0.5, ..identity(&masks).unwrap() };
    let depth =
        DepthTraining { dir: priors.clone(), kind: PriorKind::Disparity, loss: DepthLossKind::Pearson, lambda: 0.5 };
    let base = TrainConfig { deterministic: true, identity: Some(opts), ..small_config(8) };
    let never = AtomicBool::new(false);
    let (a, b) = (out_dir("depth-id-a"), out_dir("depth-id-b"));
    let mut rec = Record::default();
    let with = TrainConfig { depth: Some(depth), ..base.clone() };
    let ra = train(&ctx, &dataset, &a, &with, None, &never, &mut rec).unwrap();
    for s in &rec.steps {
        let (d, i) = (s.depth_loss.expect("a depth loss every step"), s.identity_loss.expect("an identity loss"));
        assert!(d.is_finite() && d > 0.0 && i.is_finite() && i > 0.0, "step {}: depth {d}, identity {i}", s.iteration);
        assert!(s.loss >= 0.5 * (d + i), "step {}: the total {} misses a term", s.iteration, s.loss);
    }
    let rb = train(&ctx, &dataset, &b, &base, None, &never, &mut Record::default()).unwrap();
    let read = |p: &Path| std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    assert_ne!(read(&ra.final_ply), read(&rb.final_ply), "the depth priors changed nothing");
    for d in [a, b, masks, priors] {
        let _ = std::fs::remove_dir_all(d);
    }
    common::assert_validation_clean(&ctx);
}

/// Spoils one view's mask in a copy of the folder; returns the file it spoiled.
type Spoil<'a> = Box<dyn Fn(&Path) -> PathBuf + 'a>;

#[test]
fn bad_object_masks_are_errors_naming_the_file() {
    let ctx = common::ctx();
    let dataset = lego();
    let never = AtomicBool::new(false);
    let views: Vec<_> = dataset.train_views().collect();
    let (w, h) = (views[0].camera.width, views[0].camera.height);
    let setups: Vec<(&str, Spoil, &str)> = vec![
        (
            "missing",
            Box::new(|dir: &Path| {
                let p = object_mask_path(dir, views[3]);
                std::fs::remove_file(&p).unwrap();
                p
            }),
            "missing",
        ),
        (
            "size",
            Box::new(|dir: &Path| {
                let p = object_mask_path(dir, views[5]);
                write_ids(&p, w + w / 2, h + h / 2, &vec![0; ((w + w / 2) * (h + h / 2)) as usize], false);
                p
            }),
            "integer multiple",
        ),
        (
            "rgb",
            Box::new(|dir: &Path| {
                let p = object_mask_path(dir, views[2]);
                vksplat::io::save_png_rgb(&p, w, h, &vec![0.5; (3 * w * h) as usize]).unwrap();
                p
            }),
            "8-bit grey or 8-bit palette",
        ),
        (
            "id",
            Box::new(|dir: &Path| {
                let p = object_mask_path(dir, views[7]);
                let mut ids = vec![0u8; (w * h) as usize];
                ids[17] = 9;
                write_ids(&p, w, h, &ids, true);
                p
            }),
            "--num-classes 4",
        ),
        (
            "garbage",
            Box::new(|dir: &Path| {
                let p = object_mask_path(dir, views[1]);
                std::fs::write(&p, b"\x89PNG not really").unwrap();
                p
            }),
            "PNG",
        ),
    ];
    for (name, break_it, needle) in setups {
        let dir = out_dir(&format!("bad-{name}"));
        std::fs::create_dir_all(&dir).unwrap();
        for v in &views {
            write_ids(&object_mask_path(&dir, v), w, h, &vec![1; (w * h) as usize], false);
        }
        let culprit = break_it(&dir);
        let file = culprit.file_name().unwrap().to_string_lossy().into_owned();
        let opts = IdentityTraining { num_classes: Some(4), ..identity(&dir).unwrap() };
        // What the CLI runs before the output folder finds it already.
        let err = vksplat::train::load_object_masks(&opts, &dataset).unwrap_err().to_string();
        assert!(err.contains(&file) && err.contains(needle), "{name}: {err}");
        let out = out_dir(&format!("bad-{name}-out"));
        let config = TrainConfig { identity: Some(opts), ..small_config(2) };
        let err = train(&ctx, &dataset, &out, &config, None, &never, &mut Record::default()).unwrap_err().to_string();
        assert!(err.contains(&file) && err.contains(needle), "{name}: {err}");
        assert!(!out.join("ckpt").exists() && !out.join("cameras.json").exists(), "{name}: wrote before failing");
        for d in [dir, out] {
            let _ = std::fs::remove_dir_all(d);
        }
    }
    // Options: a negative weight, a code width of 0, K = 1 or 257, a folder that is not one,
    // features and identity together.
    let dir = out_dir("bad-options");
    std::fs::create_dir_all(&dir).unwrap();
    let base = identity(&dir).unwrap();
    for (i, needle) in [
        (IdentityTraining { lambda: -1.0, ..base.clone() }, "--lambda-identity"),
        (IdentityTraining { dim: 0, ..base.clone() }, "--identity-dim"),
        (IdentityTraining { num_classes: Some(1), ..base.clone() }, "--num-classes"),
        (IdentityTraining { num_classes: Some(257), ..base.clone() }, "--num-classes"),
        (IdentityTraining { dir: dir.join("nope"), ..base.clone() }, "not a folder"),
    ] {
        let config = TrainConfig { identity: Some(i), ..small_config(2) };
        let err = config.validate().unwrap_err().to_string();
        assert!(err.contains(needle), "{err}");
    }
    let both = TrainConfig {
        identity: Some(base),
        features: Some(vksplat::train::FeatureTraining { dir: dir.clone(), ..Default::default() }),
        ..small_config(2)
    };
    assert!(both.validate().unwrap_err().to_string().contains("cannot be combined"));
    let _ = std::fs::remove_dir_all(dir);
    common::assert_validation_clean(&ctx);
}

/// Two-object masks from the views' alpha: the object's left half id 1, its right half id 2, 0
/// elsewhere, at the training size (8-bit grey).
fn two_object_masks(dataset: &Dataset, name: &str) -> PathBuf {
    let dir = out_dir(name);
    std::fs::create_dir_all(&dir).unwrap();
    for v in dataset.train_views() {
        let image = load_image(v, dataset.background).unwrap();
        let alpha = image.alpha.expect("lego views have alpha");
        let w = image.width as usize;
        let ids: Vec<u8> = alpha
            .iter()
            .enumerate()
            .map(|(i, &a)| {
                if a <= 0.5 {
                    0
                } else if i % w < w / 2 {
                    1
                } else {
                    2
                }
            })
            .collect();
        write_ids(&object_mask_path(&dir, v), image.width, image.height, &ids, false);
    }
    dir
}

/// Every progress message of a run.
#[derive(Default)]
struct Messages(Vec<String>);

impl vksplat::train::TrainObserver for Messages {
    fn message(&mut self, text: &str) {
        self.0.push(text.to_owned());
    }
}

/// `--targets` (TSGaussian): ids not listed become 0 in the masks, K still covers ids up to
/// the largest target; non-target pixels of an image become the background colour exactly,
/// target pixels stay bit-identical, and the trainer's first step sees the changed image (its
/// L1 differs from the same step without targets); an id in no mask, id 0, a target ≥ --num-classes,
/// `--targets` without `--objects` are errors naming the option / id, before the output
/// folder exists.
#[test]
fn targets_map_masks_and_images_and_bad_targets_are_errors() {
    let dataset = lego();
    let dir = two_object_masks(&dataset, "targets-masks");
    let plain = load_object_masks(&identity(&dir).unwrap(), &dataset).unwrap();
    assert_eq!(plain.classes, 3);
    for (targets, classes) in [(vec![2], 3), (vec![1], 2), (vec![1, 2], 3)] {
        let opts = IdentityTraining { targets: targets.clone(), ..identity(&dir).unwrap() };
        let masks = load_object_masks(&opts, &dataset).unwrap();
        assert_eq!(masks.classes, classes, "targets {targets:?}: K covers ids up to the largest target");
        for (m, p) in masks.masks.iter().zip(&plain.masks) {
            for (&got, &was) in m.ids.iter().zip(&p.ids) {
                assert_eq!(got, if targets.contains(&was) { was } else { 0 }, "targets {targets:?}");
            }
        }
    }
    // Hand-worked mapping and image preprocessing.
    let mut ids = vec![0, 1, 2, 3, 2, 5];
    vksplat::train::identity::apply_targets(&mut ids, &[2, 5]);
    assert_eq!(ids, [0, 0, 2, 0, 2, 5]);
    let mut rgb = vec![0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9];
    vksplat::train::identity::background_non_targets(&mut rgb, &[0, 4, 0], [1.0, 0.5, 0.25]).unwrap();
    assert_eq!(rgb, [1.0, 0.5, 0.25, 0.4, 0.5, 0.6, 1.0, 0.5, 0.25]);
    assert!(vksplat::train::identity::background_non_targets(&mut rgb, &[0, 4], [0.0; 3]).is_err());
    // On a real view with target 2: the left half of the object and the background become
    // the background colour, the right half is unchanged, bit for bit.
    let opts = IdentityTraining { targets: vec![2], ..identity(&dir).unwrap() };
    let masks = load_object_masks(&opts, &dataset).unwrap();
    let view = dataset.train_views().next().unwrap();
    let original = load_image(view, [0.0; 3]).unwrap().rgb;
    let mut rgb = original.clone();
    let bg = [0.25, 0.5, 0.75];
    vksplat::train::identity::background_non_targets(&mut rgb, &masks.masks[0].ids, bg).unwrap();
    let (mut kept, mut replaced) = (0, 0);
    for (i, &id) in masks.masks[0].ids.iter().enumerate() {
        let (got, was) = (&rgb[3 * i..3 * i + 3], &original[3 * i..3 * i + 3]);
        if id == 0 {
            assert_eq!(got, bg, "pixel {i}");
            replaced += 1;
        } else {
            assert_eq!(
                got.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                was.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
            );
            kept += 1;
        }
    }
    assert!(kept > 100 && replaced > kept, "kept {kept}, replaced {replaced}");
    // The trainer steps on the changed images: one deterministic step from the same start has
    // another photometric L1 with the target than without.
    let ctx = common::ctx();
    let mut l1 = Vec::new();
    for targets in [vec![], vec![2]] {
        let out = out_dir(&format!("targets-step-{}", targets.len()));
        let opts = IdentityTraining { targets, every_3d: 0, ..identity(&dir).unwrap() };
        let config = TrainConfig { identity: Some(opts), deterministic: true, eval_every: 0, ..small_config(1) };
        let mut rec = Record::default();
        train(&ctx, &dataset, &out, &config, None, &AtomicBool::new(false), &mut rec).unwrap();
        l1.push(rec.steps[0].l1);
        let _ = std::fs::remove_dir_all(out);
    }
    eprintln!("first-step L1 without / with --targets 2: {l1:?}");
    assert!(l1.iter().all(|v| v.is_finite()) && l1[0] != l1[1], "{l1:?}");

    // Bad targets.
    for (opts, needle) in [
        (IdentityTraining { targets: vec![1, 7], ..identity(&dir).unwrap() }, "--targets 7"),
        (IdentityTraining { targets: vec![2], num_classes: Some(2), ..identity(&dir).unwrap() }, "--targets 2"),
        (IdentityTraining { targets: vec![0, 1], ..identity(&dir).unwrap() }, "--targets 0"),
    ] {
        let err = opts.validate().and_then(|_| load_object_masks(&opts, &dataset).map(|_| ())).unwrap_err().to_string();
        assert!(err.contains(needle), "{err}");
    }
    let cli = |extra: &[&str]| {
        let lego_dir = format!("{}/nerf-synthetic-lego-subset", common::train::DATA);
        let out = out_dir("targets-cli");
        let o = out.to_str().unwrap().to_owned();
        let base = ["train", lego_dir.as_str(), "-o", o.as_str(), "--downscale", "8", "--iters", "2"];
        let r = std::process::Command::new(env!("CARGO_BIN_EXE_vksplat"))
            .args(base)
            .args(extra)
            .output()
            .expect("run vksplat");
        let stderr = String::from_utf8_lossy(&r.stderr).into_owned();
        assert_eq!(r.status.code(), Some(1), "{stderr}");
        assert!(!stderr.contains("panicked"), "{stderr}");
        assert!(!out.exists(), "the output folder was made before the error: {stderr}");
        stderr
    };
    let d = dir.to_str().unwrap();
    assert!(cli(&["--targets", "1"]).contains("--targets needs --objects"));
    let e = cli(&["--objects", d, "--targets", "1,9"]);
    assert!(e.contains("--targets 9") && e.contains("no object mask"), "{e}");
    assert!(cli(&["--objects", d, "--semantic-densify-from", "5"]).contains("--semantic-densify-from needs --targets"));
    let _ = std::fs::remove_dir_all(dir);
}

/// Semantic densification: target 1 (the object's left half), from iteration 10 with
/// densification at 10 and 20. At both steps the Gaussians with p(1) ≤ 0.3 are pruned (some
/// are, some survive), and the scene saved right after the step at 20 holds only Gaussians
/// whose p(1) (softmax of the classifier saved with it) is above 0.3.
#[test]
fn semantic_densification_prunes_gaussians_of_low_target_probability() {
    let ctx = common::ctx();
    let dataset = lego();
    let dir = two_object_masks(&dataset, "semantic-masks");
    let out = out_dir("semantic");
    let opts = IdentityTraining { targets: vec![1], semantic_densify_from: 10, every_3d: 0, ..identity(&dir).unwrap() };
    let config = TrainConfig { identity: Some(opts), save_every: 20, ..small_config(21) };
    let mut log = Messages::default();
    train(&ctx, &dataset, &out, &config, None, &AtomicBool::new(false), &mut log).unwrap();
    let numbers = |line: &str| -> Vec<u64> {
        line.split(|c: char| !c.is_ascii_digit()).filter(|s| !s.is_empty()).filter_map(|s| s.parse().ok()).collect()
    };
    let mut after_20 = None;
    for it in [10u32, 20] {
        let sem = log
            .0
            .iter()
            .find(|m| m.starts_with(&format!("iteration {it}: semantic densification:")))
            .unwrap_or_else(|| panic!("no semantic densification at {it}: {:#?}", log.0));
        let dens = log.0.iter().find(|m| m.starts_with(&format!("iteration {it}: densified"))).unwrap();
        eprintln!("{sem}\n{dens}");
        // "iteration I: semantic densification: A of N Gaussians with p(target) > 0.3, B others pruned"
        let s = numbers(sem);
        let (kept, n, others) = (s[1], s[2], s[5]);
        assert_eq!(kept + others, n);
        assert!(kept > 0 && others > 0, "{sem}");
        // "iteration I: densified N -> M (cloned C, split S, pruned P)"
        let d = numbers(dens);
        assert_eq!(d[1], n);
        assert!(d[5] >= others, "every low-probability Gaussian is among the pruned: {dens}");
        assert!(d[2] <= kept + d[3] + d[4], "only eligible Gaussians survive or grow: {dens}");
        after_20 = Some(d[2]);
    }
    assert!(!log.0.iter().any(|m| m.starts_with("iteration 9: semantic") || m.contains("no Gaussian has")));
    let at = out.join("point_cloud/iteration_20");
    let scene = vksplat::io::load_ply(at.join("point_cloud.ply")).unwrap().scene;
    let classifier = load_classifier(at.join(CLASSIFIER_FILE)).unwrap();
    assert_eq!(classifier.out_channels, 2, "K covers ids up to target 1");
    assert_eq!(Some(scene.len() as u64), after_20);
    let (dim, values) = codes(&scene).unwrap();
    let p = vksplat::train::extract::target_probabilities(values, dim, &classifier, &[1]).unwrap();
    let low = p.iter().filter(|&&p| p <= 0.3).count();
    let min = p.iter().copied().fold(f64::INFINITY, f64::min);
    eprintln!("{} Gaussians after the step at 20, smallest p(target) {min:.4}", p.len());
    assert_eq!(low, 0, "survivors with p(target) <= 0.3 (smallest {min})");
    for d in [dir, out] {
        let _ = std::fs::remove_dir_all(d);
    }
    common::assert_validation_clean(&ctx);
}
