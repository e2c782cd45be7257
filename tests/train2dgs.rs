//! 2DGS training (`TrainConfig::surfels`, `vksplat train --mode 2dgs`) on the real lego subset
//! (100×100 views): the surface-loss glue pass against a CPU reference, densification of
//! surfels (tangent-plane splits, the third log-scale never read nor changed), a short run
//! whose loss falls and PSNR rises with a 2DGS PLY out, the surface losses changing the run,
//! bit-identical deterministic runs, resume = uninterrupted, and clear errors.

mod common;

use common::train::{lego, out_dir, Record, DATA};

use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use vksplat::kernels::SurfelMaps;
use vksplat::render::GpuScene;
use vksplat::scene::{GaussianScene, SplatKind};
use vksplat::train::{train, Densifier, DensifyParams, DensifyStats, StepInfo, TrainConfig};
use vksplat::vk::Buffer;

/// A short 2DGS schedule: densification at 10 and 20, an opacity reset at 20, both surface
/// losses on after iteration 5 (λ_dist 100: lego is an object).
fn small_config(iterations: u32) -> TrainConfig {
    TrainConfig {
        iterations,
        random_init_points: 1500,
        densify_from: 9,
        densify_every: 10,
        densify_until: 25,
        opacity_reset_every: 20,
        seed: 3,
        normal_from: 5,
        dist_from: 5,
        lambda_dist: 100.0,
        ..TrainConfig::surfels()
    }
}

fn uniform(rng: &mut common::Rng, lo: f32, hi: f32) -> f32 {
    lo + (hi - lo) * (rng.next_u32() as f32 / u32::MAX as f32)
}

#[test]
fn surfel_maps_split_and_mix_as_the_cpu_reference() {
    let ctx = common::ctx();
    let maps = SurfelMaps::new(&ctx).unwrap();
    let mut rng = common::Rng::for_test("surfel_maps");
    for p in [0usize, 1, 7, 129, 1000] {
        let nd: Vec<f32> = (0..4 * p).map(|_| uniform(&mut rng, -2.0, 2.0)).collect();
        let depth: Vec<f32> = (0..p).map(|_| uniform(&mut rng, 0.0, 10.0)).collect();
        let median: Vec<f32> = (0..p).map(|_| uniform(&mut rng, 0.0, 10.0)).collect();
        for ratio in [0.0f32, 1.0, uniform(&mut rng, 0.0, 1.0)] {
            let out = maps.run_split(&ctx, &nd, &depth, &median, ratio).unwrap();
            for i in 0..p {
                assert_eq!(out.normal[3 * i..3 * i + 3], nd[4 * i..4 * i + 3], "normal of pixel {i}/{p}");
                assert_eq!(out.distortion[i], nd[4 * i + 3], "distortion of pixel {i}/{p}");
                let r = f64::from(ratio);
                let want = (1.0 - r) * f64::from(depth[i]) + r * f64::from(median[i]);
                let got = out.surf_depth[i];
                match ratio {
                    0.0 => assert_eq!(got, depth[i], "r = 0 is the expected depth"),
                    1.0 => assert_eq!(got, median[i], "r = 1 is the median depth"),
                    _ => assert!((f64::from(got) - want).abs() <= 1e-5 * want.abs().max(1.0), "{got} vs {want}"),
                }
            }
            let g: Vec<f32> = (0..p).map(|_| uniform(&mut rng, -1.0, 1.0)).collect();
            let (expected, median) = maps.run_split_gradient(&ctx, &g, ratio).unwrap();
            assert_eq!((expected.len(), median.len()), (p, p));
            for i in 0..p {
                let want = (1.0 - f64::from(ratio)) * f64::from(g[i]);
                assert!((f64::from(expected[i]) - want).abs() <= 1e-6, "scaled {} vs {want}", expected[i]);
                let want = f64::from(ratio) * f64::from(g[i]);
                assert!((f64::from(median[i]) - want).abs() <= 1e-6, "median part {} vs {want}", median[i]);
            }
        }
        for bad in [-0.1f32, 1.5, f32::NAN] {
            assert!(maps.run_split(&ctx, &nd, &depth, &median, bad).is_err(), "ratio {bad}");
        }
    }
    assert!(maps.run_split(&ctx, &[0.0; 3], &[0.0], &[0.0], 0.0).is_err(), "short normal/distortion input");
    common::assert_validation_clean(&ctx);
}

/// A surfel with a small tangent size and a huge third log-scale is cloned (the third axis is
/// not its size); a large one is split into two samples in its tangent plane, tangent scales
/// shrunk by 1.6 and the third log-scale unchanged.
#[test]
fn surfel_densification_ignores_the_third_scale_and_splits_in_the_tangent_plane() {
    let ctx = common::ctx();
    let mut rng = common::Rng::for_test("surfel_densify");
    let n = 64usize;
    let mut scene = GaussianScene {
        means: (0..n).map(|_| [0.0; 3].map(|_| uniform(&mut rng, -1.0, 1.0))).collect(),
        log_scales: Vec::new(),
        quats: (0..n).map(|_| [0.0; 4].map(|_| uniform(&mut rng, 0.05, 1.0))).collect(),
        opacity_logits: vec![2.0; n],
        sh_degree: 0,
        sh: vec![0.5; 3 * n],
        extra: Vec::new(),
    };
    // Even rows: small (clone); odd rows: large (split). Third log-scale: 5 (e^5 ≫ the limit).
    scene.log_scales = (0..n).map(|i| if i % 2 == 0 { [-6.0, -5.0, 5.0] } else { [-1.0, -1.5, 5.0] }).collect();
    let gpu = GpuScene::upload_as(&ctx, &scene, SplatKind::Surfel2d).unwrap();
    let m = GpuScene::zeros(&ctx, n as u32, 0).unwrap();
    let v = GpuScene::zeros(&ctx, n as u32, 0).unwrap();
    let accum = Buffer::from_slice(&ctx, "accum", &vec![1.0f32; n]).unwrap();
    let count = Buffer::from_slice(&ctx, "count", &vec![1u32; n]).unwrap();
    let stats = DensifyStats { grad_accum: &accum, grad_count: &count, max_radii: None };
    let params = DensifyParams { dense_scale_limit: 0.05, seed: rng.next_u32(), ..DensifyParams::paper_defaults(1.0) };
    let (s, _, _, report) = Densifier::new(&ctx).unwrap().run(&ctx, &gpu, &m, &v, &stats, &params).unwrap();
    assert_eq!(s.kind(), SplatKind::Surfel2d, "the densified scene stays surfels");
    assert_eq!((report.cloned, report.split, report.pruned), (n as u32 / 2, n as u32 / 2, 0), "{report:?}");
    let out = s.download().unwrap();
    assert!(out.log_scales.iter().all(|l| l[2] == 5.0), "the third log-scale changed");
    // Split samples: rows [kept + cloned ..), each from an odd parent.
    let first = (report.kept + report.cloned) as usize;
    for row in first..out.len() {
        let l = out.log_scales[row];
        let shrunk = [-1.0 - 1.6f32.ln(), -1.5 - 1.6f32.ln()];
        assert!((l[0] - shrunk[0]).abs() < 1e-6 && (l[1] - shrunk[1]).abs() < 1e-6, "split scales {l:?}");
        // Rows [first, first + split) and [first + split, ..) are the samples of the split
        // parents in order: the odd rows.
        let parent = 2 * ((row - first) % report.split as usize) + 1;
        let q = scene.quats[parent];
        let len = q.iter().map(|x| f64::from(*x).powi(2)).sum::<f64>().sqrt();
        let [w, x, y, z] = q.map(|c| f64::from(c) / len);
        let normal = [2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)];
        let d: [f64; 3] = std::array::from_fn(|a| f64::from(out.means[row][a]) - f64::from(scene.means[parent][a]));
        let off_plane = (0..3).map(|a| d[a] * normal[a]).sum::<f64>().abs();
        let dist = (0..3).map(|a| d[a] * d[a]).sum::<f64>().sqrt();
        assert!(dist > 1e-4, "split sample {row} did not move");
        assert!(off_plane <= 1e-5, "split sample {row} is {off_plane} off its parent's tangent plane");
    }
    common::assert_validation_clean(&ctx);
}

#[test]
fn surfel_training_reduces_the_loss_and_writes_a_2dgs_ply() {
    let ctx = common::ctx();
    let dataset = lego();
    let out = out_dir("basic");
    let mut rec = Record::default();
    let summary = train(&ctx, &dataset, &out, &small_config(40), None, &AtomicBool::new(false), &mut rec).unwrap();
    assert_eq!(summary.iterations, 40);
    let first: f32 = rec.steps[..5].iter().map(|s| s.loss).sum::<f32>() / 5.0;
    let last: f32 = rec.steps[35..].iter().map(|s| s.loss).sum::<f32>() / 5.0;
    assert!(last < 0.9 * first, "loss {first} -> {last}");
    let psnr = |s: &[StepInfo]| s.iter().map(|s| s.psnr).sum::<f64>() / s.len() as f64;
    assert!(psnr(&rec.steps[35..]) > psnr(&rec.steps[..5]) + 1.0, "training PSNR did not rise");
    for s in &rec.steps {
        assert!(s.loss.is_finite() && s.normal_loss.is_finite() && s.dist_loss.is_finite(), "{s:?}");
        // Off up to the start iterations, on (and positive: nothing is a perfect surface) after.
        if s.iteration <= 5 {
            assert_eq!((s.normal_loss, s.dist_loss), (0.0, 0.0), "{s:?}");
        } else {
            assert!(s.normal_loss > 0.0 && s.dist_loss > 0.0, "{s:?}");
        }
    }
    assert!(summary.final_ply.ends_with("point_cloud/iteration_40/point_cloud.ply"));
    let loaded = vksplat::io::load_ply_detect(&summary.final_ply).unwrap();
    assert_eq!(loaded.kind, SplatKind::Surfel2d, "the output is a 2DGS PLY");
    assert_eq!(loaded.scene.len() as u32, summary.gaussians);
    assert!(vksplat::io::load_ply(&summary.final_ply).is_err(), "the 3DGS loader refuses a surfel PLY");
    assert!(out.join("cameras.json").is_file() && out.join("cfg_args").is_file());
    // The third log-scale gets no gradient and is never touched by densification: it stays 0.
    let ckpt = vksplat::train::Checkpoint::load(out.join("ckpt")).unwrap();
    assert!(ckpt.scene.log_scales.iter().all(|l| l[2] == 0.0), "the ignored third log-scale moved");
    assert!(ckpt.exp_avg.log_scales.iter().chain(&ckpt.exp_avg_sq.log_scales).all(|l| l[2] == 0.0));
    let eval = summary.eval.expect("lego has held-out views");
    assert!(eval.mean_psnr().is_finite() && eval.views.len() == dataset.eval_views().count());
    let _ = std::fs::remove_dir_all(&out);
    common::assert_validation_clean(&ctx);
}

/// 15 iterations, densified at 10, losses on after 5, saved at 10.
fn det_config() -> TrainConfig {
    TrainConfig { deterministic: true, save_every: 10, ..small_config(15) }
}

#[test]
fn deterministic_2dgs_runs_match_and_the_surface_losses_change_the_run() {
    let ctx = common::ctx();
    let dataset = lego();
    let never = AtomicBool::new(false);
    let config = det_config();
    let (a, b, off) = (out_dir("det-a"), out_dir("det-b"), out_dir("det-off"));
    let ra = train(&ctx, &dataset, &a, &config, None, &never, &mut Record::default()).unwrap();
    let rb = train(&ctx, &dataset, &b, &config, None, &never, &mut Record::default()).unwrap();
    let pa = std::fs::read(&ra.final_ply).unwrap();
    assert_eq!(pa, std::fs::read(&rb.final_ply).unwrap(), "two deterministic 2DGS runs differ");

    // λ = 0 for both terms: the same photometric run without the regularizers differs.
    let plain = TrainConfig { lambda_normal: 0.0, lambda_dist: 0.0, ..config.clone() };
    let mut rec = Record::default();
    let r_off = train(&ctx, &dataset, &off, &plain, None, &never, &mut rec).unwrap();
    assert!(rec.steps.iter().all(|s| s.normal_loss == 0.0 && s.dist_loss == 0.0));
    assert_ne!(pa, std::fs::read(&r_off.final_ply).unwrap(), "the surface losses changed nothing");
    for dir in [a, b, off] {
        let _ = std::fs::remove_dir_all(dir);
    }
    common::assert_validation_clean(&ctx);
}

#[test]
fn resumed_2dgs_run_equals_the_uninterrupted_one() {
    let ctx = common::ctx();
    let dataset = lego();
    let never = AtomicBool::new(false);
    let config = det_config();
    let (a, c) = (out_dir("resume-a"), out_dir("resume-c"));
    let ra = train(&ctx, &dataset, &a, &config, None, &never, &mut Record::default()).unwrap();
    let pa = std::fs::read(&ra.final_ply).unwrap();
    // Interrupted at 10 (a densification step) and resumed to 15: the uninterrupted run.
    let flag = Arc::new(AtomicBool::new(false));
    let mut rec = Record { stop_at: Some((10, flag.clone())), ..Record::default() };
    let part = train(&ctx, &dataset, &c, &config, None, &flag, &mut rec).unwrap();
    assert!(part.interrupted && part.iterations == 10);
    let resumed = train(&ctx, &dataset, &c, &config, Some(&c.join("ckpt")), &never, &mut Record::default()).unwrap();
    assert_eq!(resumed.iterations, 15);
    assert_eq!(pa, std::fs::read(&resumed.final_ply).unwrap(), "resumed 2DGS run differs from the uninterrupted one");

    // A surfel checkpoint does not resume in 3DGS mode.
    let as_3dgs = TrainConfig { mode: SplatKind::Gaussian3d, ..config.clone() };
    let err = train(&ctx, &dataset, &c, &as_3dgs, Some(&c.join("ckpt")), &never, &mut Record::default()).unwrap_err();
    assert!(err.to_string().contains("--mode 2dgs"), "{err}");
    for dir in [a, c] {
        let _ = std::fs::remove_dir_all(dir);
    }
    common::assert_validation_clean(&ctx);
}

#[test]
fn bad_2dgs_options_are_errors() {
    let ctx = common::ctx();
    let dataset = lego();
    let out = out_dir("bad");
    let never = AtomicBool::new(false);
    let bad = [
        TrainConfig { lambda_normal: -0.05, ..small_config(1) },
        TrainConfig { lambda_dist: f32::NAN, ..small_config(1) },
        TrainConfig { lambda_dist: f32::INFINITY, ..small_config(1) },
        TrainConfig { depth_ratio: 1.5, ..small_config(1) },
        TrainConfig { depth_ratio: -0.5, ..small_config(1) },
    ];
    for c in &bad {
        let err = train(&ctx, &dataset, &out, c, None, &never, &mut Record::default()).unwrap_err();
        let text = err.to_string();
        assert!(text.contains("--lambda-") || text.contains("--depth-ratio"), "{text}");
    }
    let _ = std::fs::remove_dir_all(&out);
}

fn vksplat(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_vksplat")).arg("--validation").args(args).output().unwrap()
}

#[test]
fn cli_trains_and_evaluates_2dgs_and_refuses_bad_options() {
    let lego = format!("{DATA}/nerf-synthetic-lego-subset");
    let out = out_dir("cli");
    let o = out.to_str().unwrap();
    let common_args = ["train", &lego, "-o", o, "--downscale", "8", "--init-points", "300"];
    for (extra, want) in [
        (vec!["--lambda-normal", "0.1"], "needs --mode 2dgs"),
        (vec!["--depth-ratio", "1"], "needs --mode 2dgs"),
        (vec!["--mode", "2dgs", "--lambda-normal=-1"], "--lambda-normal"),
        (vec!["--mode", "2dgs", "--lambda-dist=-100"], "--lambda-dist"),
        (vec!["--mode", "2dgs", "--depth-ratio", "2"], "--depth-ratio"),
    ] {
        let r = vksplat(&[&common_args[..], &["--iters", "1"], &extra[..]].concat());
        let err = String::from_utf8_lossy(&r.stderr);
        assert!(!r.status.success() && err.contains(want), "{extra:?}: {err}");
    }
    let r = vksplat(&[&common_args[..], &["--mode", "2dgs", "--iters", "3", "--depth-ratio", "1"]].concat());
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let ply = out.join("point_cloud/iteration_3/point_cloud.ply");
    assert_eq!(vksplat::io::load_ply_detect(&ply).unwrap().kind, SplatKind::Surfel2d);
    // eval reads the kind from the PLY.
    let r = vksplat(&["eval", o, &lego, "--downscale", "8"]);
    let stdout = String::from_utf8_lossy(&r.stdout);
    assert!(r.status.success() && stdout.contains("eval views="), "{stdout}{}", String::from_utf8_lossy(&r.stderr));
    // So does mesh: the training output folder meshes as surfels without --mode.
    let mesh = out.join("mesh.ply");
    let args = ["mesh", o, &lego, "-o", mesh.to_str().unwrap(), "--downscale", "8", "--min-alpha", "0"];
    let r = vksplat(&[&args[..], &["--max-voxels", "200000"]].concat());
    let stdout = String::from_utf8_lossy(&r.stdout);
    assert!(r.status.success(), "{stdout}{}", String::from_utf8_lossy(&r.stderr));
    assert!(stdout.contains("surfels"), "{stdout}");
    assert!(!vksplat::io::load_mesh_ply(&mesh).unwrap().triangles.is_empty());
    let _ = std::fs::remove_dir_all(&out);
}
