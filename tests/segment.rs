//! `train::segment` (`vksplat segment`): per-pixel object ids of a scene with identity codes
//! against the f64 reference (reference identity render, classifier, argmax, alpha < 0.5 → 0),
//! pixels within a hair of alpha 0.5, or of a tie between the two best logits where alpha ≥ 0.5,
//! exempt; and the
//! ids PNG reads back as written. `vksplat eval --objects`: a tiny trained lego run scored
//! against its alpha masks (mIoU and accuracy in [0, 1]) and against its own segmentation
//! (exactly 1, every pixel correct); a missing mask, classifier or identity codes are errors
//! naming the file; `segmentation_metrics` on hand-worked arrays.

mod common;

use common::{renderer, Gen, Rng};

use vksplat::attributes::{AttributeSpec, IDENTITY};
use vksplat::kernels::ClassifierParams;
use vksplat::reference::{self, feature_loss::decode};
use vksplat::render::GpuScene;
use vksplat::scene::{sh_coeffs, GaussianScene};
use vksplat::train::identity::object_mask_path;
use vksplat::train::{read_ids_for_test, save_ids_png, segment, Segmentation};

use std::path::Path;

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data");

fn vksplat(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_vksplat")).arg("--validation").args(args).output().expect("run")
}

/// The value after `key=` in `text` (a float).
fn field(text: &str, key: &str) -> f64 {
    let at = text.find(&format!(" {key}=")).unwrap_or_else(|| panic!("no {key}= in {text}"));
    let rest = &text[at + key.len() + 2..];
    rest.split_whitespace().next().unwrap().parse().unwrap_or_else(|e| panic!("{key}: {e} in {text}"))
}

fn scene(g: &mut Gen, n: usize, dim: u32) -> GaussianScene {
    let mut s = GaussianScene { sh_degree: 0, ..GaussianScene::default() };
    for _ in 0..n {
        s.means.push([0; 3].map(|_| g.range(-0.9, 0.9)));
        s.log_scales.push([0; 3].map(|_| g.range(0.25f32.ln(), 0.6f32.ln())));
        s.quats.push([0; 4].map(|_| g.range(-1.0, 1.0)));
        let o = g.range(0.7, 0.99);
        s.opacity_logits.push((o / (1.0 - o)).ln());
        s.sh.extend((0..3 * sh_coeffs(0)).map(|_| g.range(-1.2, 1.2)));
    }
    let codes = (0..n * dim as usize).map(|_| g.range(-1.7, 1.7)).collect();
    s.add_attribute(AttributeSpec::identity(dim), codes).expect("identity");
    s
}

#[test]
fn segmentation_matches_the_reference() {
    let ctx = common::ctx();
    let mut rng = Rng::for_test("segment");
    let mut g = Gen(&mut rng);
    let mut compared = 0;
    let mut exempt = 0;
    let mut labelled = 0;
    for &(n, dim, classes, width, height) in
        &[(6usize, 3u32, 4u32, 40u32, 30u32), (12, 16, 2, 33, 17), (9, 5, 256, 21, 25)]
    {
        let cam = common::orbit_camera(&mut g, width, height);
        let s = scene(&mut g, n, dim);
        let mut cls = ClassifierParams::kaiming_uniform(dim, classes, g.0.next_u64()).expect("classifier");
        for w in &mut cls.weight {
            *w *= 3.0;
        }
        let gpu = GpuScene::upload(&ctx, &s).expect("upload");
        let seg = segment(&ctx, &mut renderer(), &gpu, &cam, &cls).expect("segment");
        assert_eq!((seg.width, seg.height), (width, height));
        let codes: Vec<f64> = s.attribute(IDENTITY).expect("codes").iter().map(|&v| f64::from(v)).collect();
        let img = reference::render_features(&s, &cam, &codes, dim, &vec![0.0; dim as usize], 0).expect("reference");
        let p = (width * height) as usize;
        let w64: Vec<f64> = cls.weight.iter().map(|&v| f64::from(v)).collect();
        let b64: Vec<f64> = cls.bias.iter().map(|&v| f64::from(v)).collect();
        let z = decode(&w64, &b64, &img.data, dim as usize, p);
        for i in 0..p {
            let alpha = 1.0 - img.final_t[i];
            let mut order: Vec<usize> = (0..classes as usize).collect();
            order.sort_by(|&a, &b| z[b * p + i].total_cmp(&z[a * p + i]));
            let gap = z[order[0] * p + i] - z[order[1] * p + i];
            if (alpha - 0.5).abs() < 1e-3 || (alpha >= 0.5 && gap < 1e-3) {
                exempt += 1;
                continue;
            }
            let want = if alpha < 0.5 { 0 } else { order[0] as u32 };
            assert_eq!(seg.ids[i], want, "D {dim} K {classes}: pixel {i} (alpha {alpha}, gap {gap})");
            compared += 1;
            labelled += usize::from(want != 0);
        }
        // The ids PNG holds the same values.
        let dir = std::env::temp_dir().join(format!("vksplat-segment-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("tmp");
        let path = dir.join("ids.png");
        if classes <= 256 {
            save_ids_png(&path, &seg).expect("save");
            assert_eq!(read_ids_for_test(&path), (width, height, seg.ids.clone()));
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
    eprintln!("{compared} pixels compared ({labelled} with an object id), {exempt} exempt");
    assert!(labelled > 100, "too few labelled pixels to test anything: {labelled}");
    common::assert_validation_clean(&ctx);
}

/// `vksplat eval OUT DATASET --objects DIR` on a 3-iteration lego run (100×100, alpha > 0.5 as
/// object 1): mIoU and pixel accuracy in [0, 1] against the alpha masks; against masks that are
/// the model's own segmentation of the held-out views, mIoU and accuracy exactly 1 (every pixel
/// counted correct); the errors name the missing mask, the missing classifier and the scene
/// without identity codes, without a panic.
#[test]
fn eval_objects_reports_miou_and_pixel_accuracy() {
    let lego = format!("{DATA}/nerf-synthetic-lego-subset");
    let opts = vksplat::dataset::DatasetOptions { downscale: 8, ..Default::default() };
    let dataset = vksplat::dataset::load_dataset(&lego, &opts).expect("lego");
    let root = std::env::temp_dir().join(format!("vksplat-segment-eval-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let (alpha_dir, own_dir, out) = (root.join("alpha"), root.join("own"), root.join("run"));
    for d in [&alpha_dir, &own_dir] {
        std::fs::create_dir_all(d).expect("tmp");
    }
    for v in &dataset.cameras {
        let image = vksplat::dataset::load_image(v, dataset.background).expect("image");
        let ids = image.alpha.expect("lego has alpha").iter().map(|&a| u32::from(a > 0.5)).collect();
        let seg = Segmentation { width: image.width, height: image.height, ids };
        save_ids_png(&object_mask_path(&alpha_dir, v), &seg).expect("mask");
    }
    let (out_s, alpha_s) = (out.to_str().unwrap(), alpha_dir.to_str().unwrap());
    let train = [
        "train",
        &lego,
        "-o",
        out_s,
        "--downscale",
        "8",
        "--iters",
        "3",
        "--init-points",
        "60",
        "--objects",
        alpha_s,
        "--identity-dim",
        "4",
    ];
    let r = vksplat(&train);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));

    let eval = |dir: &Path, extra: &[&str]| {
        let d = dir.to_str().unwrap();
        vksplat(&[&["eval", out_s, &lego, "--downscale", "8", "--objects", d][..], extra].concat())
    };
    let r = eval(&alpha_dir, &[]);
    let stdout = String::from_utf8_lossy(&r.stdout).into_owned();
    assert!(r.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&r.stderr));
    eprintln!("{stdout}");
    let line = stdout.lines().find(|l| l.starts_with("eval views=")).expect("summary line");
    let views: Vec<_> = dataset.cameras.iter().filter(|v| v.is_eval).collect();
    assert!(line.starts_with(&format!("eval views={} ", views.len())) && !views.is_empty(), "{line}");
    let (miou, acc) = (field(line, "miou"), field(line, "pixel_acc"));
    assert!((0.0..=1.0).contains(&miou) && (0.0..=1.0).contains(&acc), "{line}");
    assert!(line.contains("psnr=") && line.contains("ssim="), "{line}");
    assert!(stdout.contains(&format!("of {} pixels correct", views.len() * 100 * 100)), "{stdout}");

    // --targets 1: PSNR over the object's pixels (alpha > 0.5), against the same computed here
    // from renders of the trained PLY (f64 over the kept pixels, render clamped, mean over views).
    let r = eval(&alpha_dir, &["--targets", "1"]);
    let stdout = String::from_utf8_lossy(&r.stdout).into_owned();
    assert!(r.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&r.stderr));
    assert!(stdout.contains("over the pixels of target ids 1"), "{stdout}");
    let line = stdout.lines().find(|l| l.starts_with("eval views=")).expect("summary line");
    let target_psnr = field(line, "psnr");
    let whole_psnr = {
        let all = eval(&alpha_dir, &[]);
        let out = String::from_utf8_lossy(&all.stdout).into_owned();
        field(out.lines().find(|l| l.starts_with("eval views=")).expect("summary"), "psnr")
    };
    let expected = {
        let ply = vksplat::train::find_scene_ply(&out).expect("ply");
        let ctx = common::ctx();
        let gpu = GpuScene::upload(&ctx, &vksplat::io::load_ply(&ply).expect("load").scene).expect("upload");
        let mut r = renderer();
        let mut sum = 0.0;
        for v in &views {
            let frame = r.render(&gpu, &v.camera, &Default::default()).expect("render");
            let image = vksplat::dataset::load_image(v, dataset.background).expect("image");
            let alpha = image.alpha.as_ref().expect("alpha");
            let (mut se, mut n) = (0.0f64, 0usize);
            for (p, &a) in alpha.iter().enumerate() {
                if a > 0.5 {
                    for c in 0..3 {
                        let d = f64::from(frame.rgb[3 * p + c].clamp(0.0, 1.0)) - f64::from(image.rgb[3 * p + c]);
                        se += d * d;
                        n += 1;
                    }
                }
            }
            sum += 10.0 * (n as f64 / se).log10();
        }
        sum / views.len() as f64
    };
    eprintln!("--targets 1: psnr {target_psnr} (expected {expected:.3}), whole image {whole_psnr}");
    assert!((target_psnr - expected).abs() < 2e-3, "{line}: expected {expected}");
    assert!((target_psnr - whole_psnr).abs() > 1e-2, "the target metrics should differ from the whole image's");
    let r = eval(&alpha_dir, &["--targets", "7"]);
    assert_eq!(r.status.code(), Some(1));
    assert!(
        String::from_utf8_lossy(&r.stderr).contains("--targets 7: no object mask in"),
        "{}",
        String::from_utf8_lossy(&r.stderr)
    );
    let r = vksplat(&["eval", out_s, &lego, "--downscale", "8", "--targets", "1"]);
    assert_eq!(r.status.code(), Some(2), "--targets without --objects is a usage error");

    // The model's own segmentation of the held-out views as the masks: exactly 1.
    let ply = vksplat::train::find_scene_ply(&out).expect("ply");
    let classifier = vksplat::train::load_classifier(ply.with_file_name("classifier.npz")).expect("classifier");
    let ctx = common::ctx();
    let scene = vksplat::io::load_ply(&ply).expect("load").scene;
    let gpu = GpuScene::upload(&ctx, &scene).expect("upload");
    let mut labelled = 0;
    {
        let mut r = renderer();
        for v in &views {
            let seg = segment(&ctx, &mut r, &gpu, &v.camera, &classifier).expect("segment");
            labelled += seg.ids.iter().filter(|&&id| id != 0).count();
            save_ids_png(&object_mask_path(&own_dir, v), &seg).expect("save");
        }
        let masks: Vec<_> =
            views.iter().map(|v| vksplat::train::load_view_object_mask(&own_dir, v).expect("mask").0).collect();
        let m = vksplat::train::evaluate_segmentation(&ctx, &mut r, &gpu, &classifier, &views, &masks).expect("eval");
        assert_eq!((m.total.mean_iou(), m.total.pixel_accuracy()), (1.0, 1.0), "{m:?}");
        assert_eq!(m.total.correct, (views.len() * 100 * 100) as u64);
    }
    eprintln!("own segmentation: {labelled} labelled pixels");
    let r = eval(&own_dir, &[]);
    let stdout = String::from_utf8_lossy(&r.stdout).into_owned();
    assert!(r.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&r.stderr));
    let line = stdout.lines().find(|l| l.starts_with("eval views=")).expect("summary line");
    assert_eq!((field(line, "miou"), field(line, "pixel_acc")), (1.0, 1.0), "{line}");
    let n = views.len() * 100 * 100;
    assert!(stdout.contains(&format!("segmentation: {n} of {n} pixels correct")), "{stdout}");

    // One 10×10 block of the first view's mask set to id 3, which a K = 2 classifier never
    // predicts: exactly 100 pixels fewer correct, and the printed mIoU is the library's over
    // the same arrays (class 3 adds an IoU of 0).
    let (mut mask0, _) = vksplat::train::load_view_object_mask(&own_dir, views[0]).expect("mask");
    let (w0, h0) = (mask0.width, mask0.height);
    for y in 0..10 {
        for x in 0..10 {
            mask0.ids[(y * w0 + x) as usize] = 3;
        }
    }
    save_ids_png(&object_mask_path(&own_dir, views[0]), &Segmentation { width: w0, height: h0, ids: mask0.ids })
        .expect("save");
    let mut expected = vksplat::train::SegmentationMetrics::default();
    {
        let mut r = renderer();
        for v in &views {
            let seg = segment(&ctx, &mut r, &gpu, &v.camera, &classifier).expect("segment");
            let truth = vksplat::train::load_view_object_mask(&own_dir, v).expect("mask").0;
            expected.merge(&vksplat::train::segmentation_metrics(&seg.ids, &truth.ids).expect("metrics"));
        }
    }
    assert_eq!(expected.correct, (n - 100) as u64);
    assert_eq!(expected.classes[&3], (0, 100));
    let r = eval(&own_dir, &[]);
    let stdout = String::from_utf8_lossy(&r.stdout).into_owned();
    assert!(r.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&r.stderr));
    let line = stdout.lines().find(|l| l.starts_with("eval views=")).expect("summary line");
    assert!(line.contains(&format!(" miou={:.4} ", expected.mean_iou())), "{line} vs {expected:?}");
    assert!(line.ends_with(&format!(" pixel_acc={:.4}", (n - 100) as f64 / n as f64)), "{line}");
    assert!(stdout.contains(&format!("segmentation: {} of {n} pixels correct", n - 100)), "{stdout}");
    assert!(stdout.contains(" 3:0.0000"), "{stdout}");

    // Errors name the file and never panic.
    let fails = |r: std::process::Output, wants: &[&str]| {
        let stderr = String::from_utf8_lossy(&r.stderr).into_owned();
        assert_eq!(r.status.code(), Some(1), "{stderr}");
        assert!(!stderr.contains("panicked"), "{stderr}");
        for w in wants {
            assert!(stderr.contains(w), "{w:?} not in {stderr}");
        }
    };
    let gone = object_mask_path(&own_dir, views[0]);
    std::fs::remove_file(&gone).expect("rm");
    fails(eval(&own_dir, &[]), &[gone.file_name().unwrap().to_str().unwrap(), "missing"]);
    let bare = root.join("bare.ply");
    std::fs::copy(&ply, &bare).expect("copy");
    let r = vksplat(&["eval", bare.to_str().unwrap(), &lego, "--downscale", "8", "--objects", alpha_s]);
    fails(r, &["classifier.npz"]);
    let plain = format!("{DATA}/3dgs-ply-pc-short-truncated/pc_short.ply");
    let cls = ply.with_file_name("classifier.npz");
    let r = vksplat(&[
        "eval",
        &plain,
        &lego,
        "--downscale",
        "8",
        "--objects",
        alpha_s,
        "--classifier",
        cls.to_str().unwrap(),
    ]);
    fails(r, &["pc_short.ply", "identity codes"]);
    let _ = std::fs::remove_dir_all(&root);
    common::assert_validation_clean(&ctx);
}

/// `segmentation_metrics` on hand-worked arrays: pred `[0 0 1 1 2 0]`, truth `[0 1 1 1 0 3]`:
/// class 0: ∧ 1 (pixel 0), ∨ 4 (pixels 0 1 4 5); class 1: ∧ 2 (2 3), ∨ 3 (1 2 3); class 2: ∧ 0,
/// ∨ 1 (4); class 3: ∧ 0, ∨ 1 (5). IoU 1/4, 2/3, 0, 0 → mean 11/48; accuracy 3/6.
#[test]
fn segmentation_metrics_hand_worked() {
    use vksplat::train::{segmentation_metrics, SegmentationMetrics};
    let m = segmentation_metrics(&[0, 0, 1, 1, 2, 0], &[0, 1, 1, 1, 0, 3]).expect("metrics");
    let classes: Vec<(u32, (u64, u64))> = m.classes.iter().map(|(&c, &v)| (c, v)).collect();
    assert_eq!(classes, [(0, (1, 4)), (1, (2, 3)), (2, (0, 1)), (3, (0, 1))]);
    assert_eq!(m.class_iou(), [(0, 0.25), (1, 2.0 / 3.0), (2, 0.0), (3, 0.0)]);
    assert_eq!(m.mean_iou(), (0.25 + 2.0 / 3.0) / 4.0);
    assert!((m.mean_iou() - 11.0 / 48.0).abs() < 1e-15);
    assert_eq!((m.correct, m.pixels, m.pixel_accuracy()), (3, 6, 0.5));
    // Views accumulate counts, not means: a second view [5 5] vs [5 0] adds class 5 (∧ 1, ∨ 2)
    // and one union pixel of class 0 (∨ 5): IoU 1/5, 2/3, 0, 0, 1/2.
    let mut total = m.clone();
    total.merge(&segmentation_metrics(&[5, 5], &[5, 0]).expect("second"));
    assert_eq!(total.classes[&0], (1, 5));
    assert_eq!(total.classes[&5], (1, 2));
    assert_eq!((total.correct, total.pixels), (4, 8));
    assert_eq!(total.mean_iou(), (0.2 + 2.0 / 3.0 + 0.0 + 0.0 + 0.5) / 5.0);
    let mut added = m.clone();
    added.add(&[5, 5], &[5, 0]).expect("add");
    assert_eq!(added, total, "add and merge agree");
    // Identical ids: every IoU and the accuracy exactly 1.
    let same = segmentation_metrics(&[0, 2, 2, 7], &[0, 2, 2, 7]).expect("same");
    assert_eq!((same.mean_iou(), same.pixel_accuracy()), (1.0, 1.0));
    // Nothing counted: NaN; unequal lengths: an error.
    assert!(SegmentationMetrics::default().mean_iou().is_nan());
    assert!(SegmentationMetrics::default().pixel_accuracy().is_nan());
    assert!(segmentation_metrics(&[1, 2], &[1]).is_err());
}
