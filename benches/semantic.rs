//! `cargo bench --bench semantic`: the cost of the semantic and depth terms of a training step
//! beside a plain step measured in the same run. The scene and view: the lego subset of
//! ../shared/data at downscale 8 (100×100, training view 0 as target), 11,452 Gaussians
//! (`VKSPLAT_BENCH_GAUSSIANS`) from the trainer's random init (`random_points_in_frusta` +
//! `scene_from_points`, SH degree 3, opacity 0.1).
//!
//! Rows, each its own `train::TrainStep` on its own copy of the scene and Adam moments, run in
//! alternating steps (one step of every row per repetition, the order rotated by one row each
//! repetition so no row always follows another; 2 warm-up repetitions, then
//! `VKSPLAT_BENCH_RUNS`, default 20, 10 with `VKSPLAT_BENCH_QUICK=1`; each copy trains on, so the
//! rows' scenes drift apart a little over the steps):
//! - `plain`: photometric loss only (L1 + 0.2·D-SSIM);
//! - `identity`: identity codes D = 16 (`AttributeSpec::identity`, `initial_identity`), the
//!   1×1 classifier and the cross-entropy against object ids from the view's alpha (0 where
//!   alpha < 0.5, else 1..=4 by image quadrant: K = 5), no 3D term (`enable_identity`);
//! - `identity+3D`: the same with the 3D consistency term on every step
//!   (`Consistency3d`, every 1, λ 2; 1,000 queries, k = 5, candidates as sampled: all of the
//!   scene's Gaussians, it has fewer than 200,000);
//! - `depth pearson` / `depth patch-pearson` / `depth aligned`: a depth prior
//!   (`train::depth::DepthStep`, each loss's default λ, aligned's schedule over 30,000
//!   iterations) on a synthetic disparity map: `0.3 + 2 / depth` of the scene's own first
//!   render plus seeded noise, valid where that render's alpha > 0.5, scale/offset (1, 0).
//!
//! Printed per row: median wall ms and GPU ms (the sum of the step's timestamped passes; the 3D
//! term's pass is host-clock and left out of it), the ratios of the medians to `plain`'s and the
//! median of the per-repetition wall ratios, then the per-pass medians side by side.
//!
//! Then the kNN of the 3D term alone (`IdentityConsistency::knn`: 1,000 queries, k = 5) at
//! 200,000 candidates (seeded centres in a box) and at the scene's own Gaussians: WALL time of
//! the call (candidate/query upload, the chunked dispatches, 7 at 200,000, the readback; it records no
//! timestamps), 1 warm-up and `VKSPLAT_BENCH_KNN_RUNS` calls (default 5, 2 with
//! `VKSPLAT_BENCH_QUICK=1`: about 10 s per call on lavapipe). Writes target/bench/semantic.json.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use vksplat::attributes::{AttributeSpec, LearningRates};
use vksplat::bench::median;
use vksplat::dataset::{load_dataset, load_image, random_points_in_frusta, DatasetOptions};
use vksplat::kernels::{
    sample_consistency, ClassifierParams, GpuClassifier, IdentityConsistency, CONSISTENCY_K, CONSISTENCY_MAX_POINTS,
    CONSISTENCY_QUERIES,
};
use vksplat::reference::depth_loss::PriorKind;
use vksplat::render::{GpuScene, RenderOptions, Renderer};
use vksplat::rng::SplitMix64;
use vksplat::scene::GaussianScene;
use vksplat::train::depth::{DepthLossKind, DepthPrior, DepthStep, DepthTraining};
use vksplat::train::identity_3d::Consistency3d;
use vksplat::train::{initial_identity, scene_from_points, StepView, TrainStep};
use vksplat::vk::{Buffer, Context};

mod common;

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data");
const GAUSSIANS: usize = 11_452;
const IDENTITY_DIM: u32 = 16;
const KNN_CANDIDATES: u32 = 200_000;
const SEED: u64 = 0x5E3A_2026;
/// The aligned loss's schedule length (Inria's 30,000 iterations).
const ITERATIONS: u32 = 30_000;

fn main() {
    common::main_with(run);
}

fn env_usize(name: &str, default: usize) -> usize {
    std::env::var(name).ok().and_then(|s| s.parse().ok()).unwrap_or(default).max(1)
}

/// One same-run row: its step, scene and moments, and its samples.
struct Row {
    label: &'static str,
    step: TrainStep,
    scene: GpuScene,
    m: GpuScene,
    v: GpuScene,
    objects: bool,
    wall: Vec<f64>,
    gpu: Vec<f64>,
    /// Per-repetition wall / the plain row's wall of the same repetition.
    paired: Vec<f64>,
    passes: Vec<(String, Vec<f64>)>,
}

impl Row {
    fn new(ctx: &Arc<Context>, label: &'static str, host: &GaussianScene, pixels: usize) -> vksplat::Result<Self> {
        let scene = GpuScene::upload(ctx, host)?;
        let (m, v) = (GpuScene::zeros_like(ctx, &scene)?, GpuScene::zeros_like(ctx, &scene)?);
        let step = TrainStep::new(ctx, &scene, pixels, false)?;
        Ok(Self {
            label,
            step,
            scene,
            m,
            v,
            objects: false,
            wall: Vec::new(),
            gpu: Vec::new(),
            paired: Vec::new(),
            passes: Vec::new(),
        })
    }
}

fn is_host_clock(pass: &str) -> bool {
    pass.contains("host clock")
}

fn run() -> vksplat::Result<()> {
    let ctx = common::context()?;
    let info = ctx.info();
    let quick = common::quick();
    let runs = env_usize("VKSPLAT_BENCH_RUNS", if quick { 10 } else { 20 });
    let knn_runs = env_usize("VKSPLAT_BENCH_KNN_RUNS", if quick { 2 } else { 5 });
    let gaussians = env_usize("VKSPLAT_BENCH_GAUSSIANS", GAUSSIANS);

    let opts = DatasetOptions { downscale: 8, ..Default::default() };
    let dataset = load_dataset(Path::new(DATA).join("nerf-synthetic-lego-subset"), &opts)?;
    let view = dataset.train_views().next().ok_or_else(|| vksplat::Error::InvalidArgument("no views".into()))?;
    let camera = view.camera;
    let (w, h) = (camera.width, camera.height);
    let pixels = (w * h) as usize;
    let image = load_image(view, dataset.background)?;
    let alpha = image.alpha.clone().unwrap_or_else(|| vec![1.0; pixels]);
    let host = scene_from_points(&random_points_in_frusta(&dataset, gaussians, SEED), 3)?;
    println!(
        "device: {} ({}, subgroup {}); lego view {:?} at {w}x{h}, {} Gaussians (random init, SH 3); median of {runs} \
         repetitions after 2 warm-ups, rows alternating",
        info.name,
        info.device_type,
        info.subgroup_size,
        view.name,
        host.len()
    );
    let target = Buffer::from_slice(&ctx, "bench target", &image.rgb)?;

    // Object ids: background 0, foreground 1..=4 by quadrant (K = 5).
    let ids: Vec<u32> = (0..pixels)
        .map(|i| {
            let (x, y) = ((i % w as usize) as u32, (i / w as usize) as u32);
            if alpha[i] < 0.5 {
                0
            } else {
                1 + u32::from(x >= w / 2) + 2 * u32::from(y >= h / 2)
            }
        })
        .collect();
    let classes = ids.iter().copied().max().unwrap_or(0).max(1) + 1;
    let objects = Buffer::from_slice(&ctx, "bench object ids", &ids)?;
    let mut identity_host = host.clone();
    identity_host.add_attribute(
        AttributeSpec::identity(IDENTITY_DIM),
        initial_identity(host.len(), IDENTITY_DIM, SEED ^ 0x1D_C0DE),
    )?;

    // The synthetic prior from the scene's own first render.
    let prior = {
        let mut r = Renderer::new(&ctx)?;
        let out = r.render(&GpuScene::upload(&ctx, &host)?, &camera, &RenderOptions::default())?;
        let mut rng = SplitMix64(SEED ^ 0xDE97);
        let valid: Vec<bool> = out.alpha.iter().map(|&a| a > 0.5).collect();
        let values: Vec<f64> = out
            .depth
            .iter()
            .zip(&valid)
            .map(|(&d, &ok)| if ok { 0.3 + 2.0 / f64::from(d.max(1e-3)) + 0.02 * (rng.next_f64() - 0.5) } else { 0.0 })
            .collect();
        let covered = valid.iter().filter(|&&v| v).count();
        println!("synthetic disparity prior: {covered} of {pixels} pixels valid; {classes} object classes");
        Arc::new(DepthPrior { values, valid, scale_offset: (1.0, 0.0) })
    };

    let mut rows = vec![Row::new(&ctx, "plain", &host, pixels)?];
    for (label, with_3d) in [("identity", false), ("identity+3D", true)] {
        let mut row = Row::new(&ctx, label, &identity_host, pixels)?;
        let params = ClassifierParams::kaiming_uniform(IDENTITY_DIM, classes, SEED ^ 0xC1A5_5000)?;
        row.step.enable_identity(1.0, GpuClassifier::upload(&ctx, &params)?)?;
        if with_3d {
            row.step.enable_identity_consistency(Consistency3d::new(&ctx, 1, 2.0, SEED)?)?;
        }
        row.objects = true;
        rows.push(row);
    }
    for (label, loss) in [
        ("depth pearson", DepthLossKind::Pearson),
        ("depth patch-pearson", DepthLossKind::PatchPearson),
        ("depth aligned", DepthLossKind::Aligned),
    ] {
        let mut row = Row::new(&ctx, label, &host, pixels)?;
        let opts =
            DepthTraining { dir: PathBuf::new(), kind: PriorKind::Disparity, loss, lambda: loss.default_lambda() };
        let mut ds = DepthStep::new(&ctx, opts, ITERATIONS, SEED, pixels)?;
        ds.prior = Some(prior.clone());
        row.step.depth = Some(ds);
        rows.push(row);
    }

    let lrs = LearningRates::new();
    let options = RenderOptions::default();
    let n = rows.len();
    let mut identity_3d_ran = 0usize;
    for rep in 0..runs + 2 {
        let iteration = rep as u32 + 1;
        let mut walls = vec![0.0; n];
        for j in 0..n {
            let k = (rep + j) % n;
            let row = &mut rows[k];
            let view = StepView {
                camera: &camera,
                target: &target,
                mask: None,
                features: None,
                objects: row.objects.then_some(&objects),
            };
            let t = Instant::now();
            let r = row.step.run(&row.scene, &row.m, &row.v, &view, &options, 0.2, &lrs, iteration)?;
            let wall = t.elapsed().as_secs_f64() * 1e3;
            walls[k] = wall;
            if rep < 2 {
                continue;
            }
            identity_3d_ran += usize::from(r.identity_3d_loss.is_some());
            row.wall.push(wall);
            row.gpu.push(r.passes.iter().filter(|(p, _)| !is_host_clock(p)).map(|(_, ms)| ms).sum());
            for (pass, ms) in r.passes {
                match row.passes.iter_mut().find(|(p, _)| *p == pass) {
                    Some(e) => e.1.push(ms),
                    None => row.passes.push((pass, vec![ms])),
                }
            }
        }
        if rep >= 2 {
            for (row, wall) in rows.iter_mut().zip(&walls) {
                row.paired.push(wall / walls[0]);
            }
        }
    }
    if identity_3d_ran != runs {
        return Err(vksplat::Error::InvalidArgument(format!(
            "the 3D term ran on {identity_3d_ran} of {runs} measured steps"
        )));
    }

    let mut json = Vec::new();
    let (plain_wall, plain_gpu) = (median(&mut rows[0].wall.clone()), median(&mut rows[0].gpu.clone()));
    println!();
    println!("training step (TrainStep), ms, medians; ratios against `plain` of the same run");
    println!(
        "  {:<20} {:>10} {:>10} {:>11} {:>10} {:>13}",
        "row", "wall", "GPU", "wall ratio", "GPU ratio", "paired wall"
    );
    for row in &mut rows {
        let (wall, gpu, paired) = (median(&mut row.wall), median(&mut row.gpu), median(&mut row.paired));
        println!(
            "  {:<20} {wall:>10.2} {gpu:>10.2} {:>10.2}x {:>9.2}x {paired:>12.2}x",
            row.label,
            wall / plain_wall,
            gpu / plain_gpu.max(1e-9)
        );
        let passes: serde_json::Map<String, serde_json::Value> =
            row.passes.iter_mut().map(|(p, v)| (p.clone(), median(v).into())).collect();
        json.push(serde_json::json!({
            "bench": "semantic_step", "row": row.label, "device": info.name, "gaussians": host.len(),
            "width": w, "height": h, "runs": runs, "identity_dim": IDENTITY_DIM, "classes": classes,
            "wall_median_ms": wall, "gpu_median_ms": gpu,
            "wall_ratio": wall / plain_wall, "gpu_ratio": gpu / plain_gpu.max(1e-9), "paired_wall_ratio": paired,
            "pass_median_ms": passes, "profile": ctx.profile().summary(),
        }));
    }
    // Per-pass medians, side by side (passes in first-seen order).
    let mut names: Vec<String> = Vec::new();
    for row in &rows {
        for (p, _) in &row.passes {
            if !names.contains(p) {
                names.push(p.clone());
            }
        }
    }
    println!();
    println!("  per pass, ms (medians; `identity 3D` is the host clock around the term)");
    let header: Vec<String> = rows.iter().map(|r| format!("{:>12}", short(r.label))).collect();
    println!("  {:<26}{}", "pass", header.join(""));
    for name in &names {
        let cells: Vec<String> = rows
            .iter()
            .map(|r| match r.passes.iter().find(|(p, _)| p == name) {
                Some((_, v)) => format!("{:>12.2}", median(&mut v.clone())),
                None => format!("{:>12}", "-"),
            })
            .collect();
        println!("  {:<26}{}", name.replace(" (host clock)", ""), cells.join(""));
    }

    // The kNN alone.
    println!();
    let term = IdentityConsistency::new(&ctx)?;
    let mut rng = SplitMix64(SEED ^ 0x4E4E);
    let means: Vec<f32> = (0..3 * KNN_CANDIDATES).map(|_| (2.0 * rng.next_f64() - 1.0) as f32).collect();
    let big = Buffer::from_slice(&ctx, "bench kNN means", &means)?;
    let cases: [(&str, &Buffer, u32); 2] =
        [("200k", &big, KNN_CANDIDATES), ("scene", rows[0].scene.means(), rows[0].scene.len())];
    for (label, buffer, len) in cases {
        let sample = sample_consistency(len, CONSISTENCY_MAX_POINTS, CONSISTENCY_QUERIES, SEED ^ u64::from(len));
        let mut samples = Vec::new();
        for i in 0..knn_runs + 1 {
            let t = Instant::now();
            let (nb, _) = term.knn(&ctx, buffer, len, &sample, CONSISTENCY_K)?;
            let ms = t.elapsed().as_secs_f64() * 1e3;
            if nb.len() != sample.queries.len() * CONSISTENCY_K as usize || nb.iter().any(|&g| g >= len) {
                return Err(vksplat::Error::InvalidArgument(format!("kNN ({label}): a neighbour slot is empty")));
            }
            if i > 0 {
                samples.push(ms);
            }
        }
        let med = median(&mut samples.clone());
        println!(
            "kNN alone (IdentityConsistency::knn, WALL incl. upload and readback): {} queries x {} candidates, k = \
             {CONSISTENCY_K}: median {med:.1} ms of {knn_runs} calls after 1 warm-up ({:.1} plain steps; calls {})",
            sample.queries.len(),
            sample.candidates.len(),
            med / plain_wall,
            samples.iter().map(|v| format!("{v:.0}")).collect::<Vec<_>>().join(", ")
        );
        json.push(serde_json::json!({
            "bench": "identity_knn", "case": label, "device": info.name, "queries": sample.queries.len(),
            "candidates": sample.candidates.len(), "k": CONSISTENCY_K, "runs": knn_runs, "clock": "wall",
            "wall_median_ms": med, "wall_ms": samples, "plain_step_wall_median_ms": plain_wall,
        }));
    }
    common::write_report("semantic", &json)
}

/// A row's column header in the per-pass table.
fn short(label: &str) -> &str {
    match label {
        "depth pearson" => "pearson",
        "depth patch-pearson" => "patch",
        "depth aligned" => "aligned",
        l => l,
    }
}
