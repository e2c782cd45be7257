//! Short training runs on the real lego subset (100×100 views): the loss goes down, the
//! output is the 3DGS layout, `--deterministic` runs are bit-identical, a resumed run equals
//! an uninterrupted one, and a stop request saves a checkpoint.

mod common;

use common::train::{lego, out_dir, Record, DATA};

use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use vksplat::dataset::{load_dataset, DatasetOptions};
use vksplat::train::{train, TrainConfig};

fn small_config(iterations: u32) -> TrainConfig {
    TrainConfig {
        iterations,
        random_init_points: 1500,
        densify_from: 9,
        densify_every: 10,
        densify_until: 25,
        opacity_reset_every: 20,
        seed: 3,
        ..TrainConfig::default()
    }
}

#[test]
fn training_reduces_the_loss_and_writes_the_3dgs_layout() {
    let ctx = common::ctx();
    let dataset = lego();
    let out = out_dir("basic");
    let mut rec = Record::default();
    let summary = train(&ctx, &dataset, &out, &small_config(40), None, &AtomicBool::new(false), &mut rec).unwrap();
    assert_eq!(summary.iterations, 40);
    assert!(!summary.interrupted);
    let first: f32 = rec.steps[..5].iter().map(|s| s.loss).sum::<f32>() / 5.0;
    let last: f32 = rec.steps[35..].iter().map(|s| s.loss).sum::<f32>() / 5.0;
    assert!(last < 0.9 * first, "loss {first} -> {last}");
    assert!(rec.steps.iter().all(|s| s.loss.is_finite()));
    assert!(summary.final_ply.ends_with("point_cloud/iteration_40/point_cloud.ply"));
    let scene = vksplat::io::load_ply(&summary.final_ply).unwrap().scene;
    assert_eq!(scene.len() as u32, summary.gaussians);
    assert_eq!(vksplat::io::load_cameras_json(out.join("cameras.json")).unwrap().len(), dataset.cameras.len());
    assert!(out.join("cfg_args").is_file() && out.join("ckpt").is_file());
    let eval = summary.eval.expect("lego has held-out views");
    assert!(eval.mean_psnr().is_finite() && eval.views.len() == dataset.eval_views().count());
    // Side-by-side eval images: render | ground truth, one per held-out view.
    for v in dataset.eval_views() {
        let path = out.join("eval/iteration_40").join(vksplat::train::eval_image_name(&v.name));
        let png = image::open(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display())).into_rgb8();
        let (w, h) = (v.camera.width, v.camera.height);
        assert_eq!(png.dimensions(), (2 * w, h), "{}", path.display());
        let target = vksplat::dataset::load_image(v, dataset.background).unwrap();
        for (x, y) in [(0, 0), (w / 2, h / 2), (w - 1, h - 1)] {
            let want: Vec<u8> =
                (0..3).map(|c| (target.rgb[3 * (y * w + x) as usize + c] * 255.0).round() as u8).collect();
            assert_eq!(png.get_pixel(w + x, y).0.to_vec(), want, "ground truth half at ({x}, {y})");
        }
    }
    let _ = std::fs::remove_dir_all(&out);
    common::assert_validation_clean(&ctx);
}

#[test]
fn deterministic_runs_are_bit_identical_and_resume_continues_exactly() {
    let ctx = common::ctx();
    let dataset = lego();
    let config = TrainConfig { deterministic: true, save_every: 20, ..small_config(30) };
    let a = out_dir("det-a");
    let b = out_dir("det-b");
    let never = AtomicBool::new(false);
    let ra = train(&ctx, &dataset, &a, &config, None, &never, &mut Record::default()).unwrap();
    let rb = train(&ctx, &dataset, &b, &config, None, &never, &mut Record::default()).unwrap();
    let pa = std::fs::read(&ra.final_ply).unwrap();
    assert_eq!(pa, std::fs::read(&rb.final_ply).unwrap(), "two deterministic runs differ");

    // Interrupt a third run with the same configuration at iteration 20 (after that step's
    // densification), then resume it to 30: it must equal the uninterrupted run.
    let c = out_dir("det-c");
    let flag = Arc::new(AtomicBool::new(false));
    let mut rec = Record { stop_at: Some((20, flag.clone())), ..Record::default() };
    let part = train(&ctx, &dataset, &c, &config, None, &flag, &mut rec).unwrap();
    assert!(part.interrupted && part.iterations == 20);
    let resumed = train(&ctx, &dataset, &c, &config, Some(&c.join("ckpt")), &never, &mut Record::default()).unwrap();
    assert_eq!(resumed.iterations, 30);
    assert_eq!(pa, std::fs::read(&resumed.final_ply).unwrap(), "resumed run differs from the uninterrupted one");

    // A stop request ends the run early with a checkpoint that resumes.
    let d = out_dir("stop");
    let flag = Arc::new(AtomicBool::new(false));
    let mut rec = Record { stop_at: Some((7, flag.clone())), ..Record::default() };
    let stopped = train(&ctx, &dataset, &d, &config, None, &flag, &mut rec).unwrap();
    assert!(stopped.interrupted);
    assert_eq!(stopped.iterations, 7);
    let ckpt = vksplat::train::Checkpoint::load(d.join("ckpt")).unwrap();
    assert_eq!(ckpt.step, 7);
    for dir in [a, b, c, d] {
        let _ = std::fs::remove_dir_all(dir);
    }
    common::assert_validation_clean(&ctx);
}

#[test]
fn bad_training_input_is_an_error() {
    let ctx = common::ctx();
    let dataset = lego();
    let out = out_dir("bad");
    let never = AtomicBool::new(false);
    let zero = TrainConfig { iterations: 0, ..small_config(1) };
    assert!(train(&ctx, &dataset, &out, &zero, None, &never, &mut Record::default()).is_err());
    let bad_configs = [
        TrainConfig { sh_increase_every: 0, ..small_config(1) },
        TrainConfig { ssim_lambda: 1.5, ..small_config(1) },
        TrainConfig { lr_position_final: 0.0, ..small_config(1) },
        TrainConfig { lr_position_init: f64::NAN, ..small_config(1) },
    ];
    for c in &bad_configs {
        assert!(train(&ctx, &dataset, &out, c, None, &never, &mut Record::default()).is_err(), "{c:?}");
    }
    for bad in [-1.0, f32::NAN] {
        let c = TrainConfig { max_screen_size: bad, ..small_config(1) };
        assert!(train(&ctx, &dataset, &out, &c, None, &never, &mut Record::default()).is_err(), "{bad}");
    }
    let missing = out.join("no-such-ckpt");
    assert!(train(&ctx, &dataset, &out, &small_config(2), Some(&missing), &never, &mut Record::default()).is_err());
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn masks_reach_the_loss_an_all_keeping_mask_changes_nothing() {
    let ctx = common::ctx();
    let plain = lego();
    // Masks that keep every pixel, one per view, in the images' layout (train/r_N.png).
    let masks = out_dir("all-keeping-masks");
    for v in &plain.cameras {
        let path = masks.join(&v.name);
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        let [w, h] = v.image_size;
        image::GrayImage::from_pixel(w, h, image::Luma([255u8])).save(&path).unwrap();
    }
    let load = |opts: DatasetOptions| load_dataset(format!("{DATA}/nerf-synthetic-lego-subset"), &opts).unwrap();
    let masked = load(DatasetOptions { downscale: 8, masks_dir: Some(masks.clone()), ..Default::default() });
    assert!(masked.cameras.iter().all(|v| v.mask_path.is_some()));
    let alpha = load(DatasetOptions { downscale: 8, alpha_mask: true, ..Default::default() });
    let config = TrainConfig { deterministic: true, ..small_config(12) };
    let never = AtomicBool::new(false);
    let mut ply = Vec::new();
    let mut steps = Vec::new();
    for (name, ds) in [("plain", &plain), ("all-keeping", &masked), ("alpha", &alpha)] {
        let out = out_dir(&format!("mask-{name}"));
        let mut rec = Record::default();
        let r = train(&ctx, ds, &out, &config, None, &never, &mut rec).unwrap();
        assert!(rec.steps.iter().all(|s| s.loss.is_finite() && s.psnr.is_finite()), "{name}");
        assert!(r.eval.as_ref().is_some_and(|e| e.mean_psnr().is_finite()), "{name}");
        ply.push(std::fs::read(&r.final_ply).unwrap());
        steps.push(rec.steps);
        let _ = std::fs::remove_dir_all(&out);
    }
    // Keeping every pixel is the unmasked loss, bit for bit.
    assert_eq!(ply[0], ply[1], "an all-keeping mask changed the run");
    // The alpha mask leaves the background out: a different loss from the first step on.
    assert_ne!(steps[0][0].loss, steps[2][0].loss);
    assert_ne!(ply[0], ply[2]);
    let _ = std::fs::remove_dir_all(&masks);
    common::assert_validation_clean(&ctx);
}

/// `--profile`: per-pass GPU times and memory summed from the buffers; results unchanged.
#[test]
fn profiled_run_reports_passes_and_memory_and_changes_nothing() {
    use vksplat::render::MemoryScale;
    let ctx = common::ctx();
    let dataset = lego();
    let never = AtomicBool::new(false);
    let config = TrainConfig { deterministic: true, ..small_config(12) };
    let (a, b) = (out_dir("profile-off"), out_dir("profile-on"));
    let plain = train(&ctx, &dataset, &a, &config, None, &never, &mut Record::default()).unwrap();
    assert!(plain.profile.is_none());
    let on = TrainConfig { profile: true, ..config };
    let profiled = train(&ctx, &dataset, &b, &on, None, &never, &mut Record::default()).unwrap();
    assert_eq!(std::fs::read(&plain.final_ply).unwrap(), std::fs::read(&profiled.final_ply).unwrap());
    let p = profiled.profile.expect("a profile");
    assert_eq!(p.iterations, 12);
    let names: Vec<&str> = p.passes.iter().map(|(k, _, _)| k.as_str()).collect();
    for want in
        ["forward: project", "forward: blend", "loss: loss_ssim", "backward: project_backward", "adam", "densify"]
    {
        assert!(names.contains(&want), "{want} missing from {names:?}");
    }
    for (k, total, calls) in &p.passes {
        assert!(total.is_finite() && *total >= 0.0 && *calls > 0, "{k}: {total} ms in {calls} calls");
        // Densified at 10 (20 is past the end). The step gate runs in the single-submission
        // steps: all but the first and the one after the densification, which count their
        // intersections in separate submissions.
        let expected = match k.as_str() {
            "densify" => 1,
            "step gate" => 10,
            _ => 12,
        };
        assert_eq!(*calls, expected, "{k}");
    }
    // Per Gaussian: parameters, two moments and the gradients hold (3 + 3 + 4 + 1 + 48) f32
    // each at SH degree 3, the statistics 4 values; the renderer's buffers come on top.
    let m = &p.peak_memory;
    let per: std::collections::HashMap<String, f64> = m.breakdown(MemoryScale::Gaussian).into_iter().collect();
    for group in ["parameters", "Adam exp_avg", "Adam exp_avg_sq", "gradients"] {
        assert_eq!(per[group], 59.0 * 4.0, "{group}");
    }
    assert_eq!(per["densification stats"], 16.0);
    // The peak is the densification at 10: the new scene and moments (59 f32 × 3 per new
    // Gaussian) and its flags, id lists and compaction scratch (≥ 24 B per old Gaussian)
    // while the old ones are alive.
    assert_eq!(per["densification"], 3.0 * 236.0, "{per:?}");
    assert!(per["densification scratch"] >= 24.0, "{per:?}");
    assert!(per["render"] > 40.0 && per["backward"] >= 48.0, "{per:?}");
    assert!(m.bytes_per_element(MemoryScale::Gaussian) > 4.0 * 236.0 + 16.0 + per["render"]);
    assert_eq!(m.bytes_per_element(MemoryScale::DatasetPixel), 12.0, "RGB f32 targets");
    assert!(m.bytes_per_element(MemoryScale::Pixel) > 100.0 && m.bytes_per_element(MemoryScale::Intersection) >= 8.0);
    for dir in [a, b] {
        let _ = std::fs::remove_dir_all(dir);
    }
    common::assert_validation_clean(&ctx);
}

/// `--lambda-hf`: the high-frequency loss (tests/hf_loss.rs checks the pass) is in every step's
/// loss, finite and reported, and it pulls: the same run with it weighted 1 ends with less
/// high-frequency error than with it weighted 1e-6 (reported, no effect); out-of-range weights
/// and levels are errors.
#[test]
fn high_frequency_loss_trains_and_is_reported() {
    let ctx = common::ctx();
    let dataset = lego();
    let out = out_dir("hf");
    let mut tail = Vec::new();
    for lambda_hf in [1e-6, 1.0] {
        let mut rec = Record::default();
        let config = TrainConfig { lambda_hf, hf_levels: 3, ..small_config(40) };
        let summary = train(&ctx, &dataset, &out, &config, None, &AtomicBool::new(false), &mut rec).unwrap();
        assert_eq!(summary.iterations, 40);
        let hf: Vec<f32> = rec.steps.iter().map(|s| s.hf_loss.expect("reported with --lambda-hf")).collect();
        assert!(hf.iter().all(|h| h.is_finite() && *h > 0.0), "{hf:?}");
        // The step's loss holds lambda x the term on top of the photometric loss (>= 0).
        assert!(rec.steps.iter().zip(&hf).all(|(s, h)| s.loss >= lambda_hf * h), "loss below its high-frequency part");
        tail.push(hf[30..].iter().sum::<f32>() / 10.0);
        let _ = std::fs::remove_dir_all(&out);
    }
    assert!(
        tail[1] < tail[0],
        "high-frequency loss of the last 10 steps: {} without the term, {} with it",
        tail[0],
        tail[1]
    );
    for bad in [
        TrainConfig { lambda_hf: f32::NAN, ..small_config(2) },
        TrainConfig { lambda_hf: -1.0, ..small_config(2) },
        TrainConfig { lambda_hf: 0.1, hf_levels: 9, ..small_config(2) },
        TrainConfig { lambda_hf: 0.1, hf_levels: 0, ..small_config(2) },
    ] {
        let e = train(&ctx, &dataset, &out_dir("hf_bad"), &bad, None, &AtomicBool::new(false), &mut Record::default())
            .expect_err("a bad high-frequency option must be an error")
            .to_string();
        assert!(e.contains("--lambda-hf") || e.contains("--hf-levels"), "{e}");
    }
    common::assert_validation_clean(&ctx);
}
