//! `cargo bench --bench scale`: frames and training steps of scenes whose buffers outgrow the
//! device's storage-buffer range (lavapipe: 128 MiB, which SH degree 3 passes at 699,050
//! Gaussians), reached through buffer device addresses (`vk::wide`).
//!
//! - `wide/narrow`: the same 600k-Gaussian SH-3 frame and training step (every buffer fits) with
//!   descriptors and with the wide variants forced (`wide_always=on`), same run: the cost of
//!   addresses where they are not needed (a ratio > 1: the wide variants are slower).
//! - frames of 1.5M, 3M and 6M Gaussians (SH 3: 288 MB to 1.15 GB of SH coefficients) at
//!   1280×720, and training steps at 1.5M and 6M (one timed step after a warm-up): medians of the frame's GPU time, its stages, wall
//!   time, intersections, and the device bytes the renderer and step hold.
//!
//! Scenes: seeded random Gaussians in the 60° frustum (depths 2..8), scales shrunk with the
//! count like kNN scales of a denser cloud (0.13 · (10⁴/n)^⅓), so intersections grow about
//! linearly. `VKSPLAT_BENCH_RUNS=R` (default 3), `VKSPLAT_BENCH_QUICK=1`: the comparison and the
//! 1.5M frame only; `VKSPLAT_BENCH_SCALE_COUNTS=a,b,...`: frames of those counts only (no
//! comparison, no steps).
//! Writes target/bench/scale.json.

use std::sync::Arc;
use std::time::Instant;

use vksplat::attributes::LearningRates;
use vksplat::bench::median;
use vksplat::render::{GpuScene, RenderOptions, Renderer, STAGES};
use vksplat::rng::SplitMix64;
use vksplat::scene::GaussianScene;
use vksplat::train::{StepView, TrainStep};
use vksplat::vk::{Buffer, Context, ProfileOverride};

mod common;

const WIDTH: u32 = 1280;
const HEIGHT: u32 = 720;

fn main() {
    common::main_with(run);
}

/// `n` Gaussians of [`common::random_frustum_scene`] with scales shrunk for the count.
fn scene(n: usize, seed: u64) -> GaussianScene {
    let mut s = common::random_frustum_scene(n, seed);
    let shrink = (1e4 / n as f32).cbrt().min(1.0).ln();
    for ls in &mut s.log_scales {
        for v in ls.iter_mut() {
            *v += shrink;
        }
    }
    s
}

struct Frame {
    frame_ms: f64,
    wall_ms: f64,
    stage_ms: Vec<f64>,
    isects: u32,
    wide_dispatches: u64,
}

fn frames(ctx: &Arc<Context>, r: &mut Renderer, gpu: &GpuScene, runs: usize) -> vksplat::Result<Frame> {
    let cam = common::frustum_camera(WIDTH, HEIGHT);
    let options = RenderOptions::default();
    for _ in 0..2 {
        r.render(gpu, &cam, &options)?;
    }
    let before = ctx.submission_counters();
    let (mut frame, mut wall) = (Vec::new(), Vec::new());
    let mut stage: Vec<Vec<f64>> = vec![Vec::new(); STAGES.len()];
    let mut isects = 0;
    for _ in 0..runs {
        let t = Instant::now();
        let out = r.render(gpu, &cam, &options)?;
        wall.push(t.elapsed().as_secs_f64() * 1e3);
        frame.push(out.gpu_ms);
        for (k, (_, ms)) in out.stage_ms.iter().enumerate() {
            stage[k].push(*ms);
        }
        isects = out.num_intersections;
    }
    let wide_dispatches = (ctx.submission_counters() - before).wide_dispatches / runs as u64;
    Ok(Frame {
        frame_ms: median(&mut frame),
        wall_ms: median(&mut wall),
        stage_ms: stage.iter_mut().map(|v| median(v)).collect(),
        isects,
        wide_dispatches,
    })
}

/// Median wall milliseconds of a training step (one submission each after the first).
fn steps(ctx: &Arc<Context>, host: &GaussianScene, runs: usize) -> vksplat::Result<(f64, u64)> {
    let cam = common::frustum_camera(WIDTH, HEIGHT);
    let scene = GpuScene::upload(ctx, host)?;
    let m = GpuScene::zeros_like(ctx, &scene)?;
    let v = GpuScene::zeros_like(ctx, &scene)?;
    let mut rng = SplitMix64(7);
    let target: Vec<f32> = (0..3 * WIDTH * HEIGHT).map(|_| rng.next_f64() as f32).collect();
    let target = Buffer::from_slice(ctx, "target", &target)?;
    let mut step = TrainStep::new(ctx, &scene, (WIDTH * HEIGHT) as usize, false)?;
    let lrs = LearningRates::new();
    let options = RenderOptions::default();
    let view = StepView { camera: &cam, target: &target, mask: None, features: None, objects: None };
    let mut wall = Vec::new();
    for i in 0..runs + 1 {
        let t = Instant::now();
        step.run(&scene, &m, &v, &view, &options, 0.2, &lrs, i as u32 + 1)?;
        if i > 0 {
            wall.push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    Ok((median(&mut wall), ctx.allocated_bytes()))
}

fn run() -> vksplat::Result<()> {
    let ctx = common::context()?;
    let quick = common::quick();
    let runs = common::runs(3);
    common::print_device(&ctx, runs);
    let info = ctx.info();
    println!(
        "storage-buffer range {} bytes, buffer device addresses: {}, largest buffer {} bytes",
        info.max_storage_buffer_range, info.buffer_device_address, info.max_buffer_bytes
    );
    if !info.buffer_device_address {
        println!("no buffer device addresses: nothing over the range can be bound; skipped");
        return Ok(());
    }
    let mut json = Vec::new();
    let header: Vec<String> = STAGES.iter().map(|s| format!("{s:>10}")).collect();
    println!(
        "{:<14} {:>9} {:>10} {} {:>9} {:>9} {:>6}",
        "case",
        "gaussians",
        "isects",
        header.join(" "),
        "frame ms",
        "wall ms",
        "wide"
    );
    let print = |label: &str, n: usize, f: &Frame| {
        let cells: Vec<String> = f.stage_ms.iter().map(|ms| format!("{ms:>10.1}")).collect();
        println!(
            "{label:<14} {n:>9} {:>10} {} {:>9.1} {:>9.1} {:>6}",
            f.isects,
            cells.join(" "),
            f.frame_ms,
            f.wall_ms,
            f.wide_dispatches
        );
    };

    // Same frame and step with descriptors and with addresses.
    let n = 600_000;
    let host = scene(n, 1);
    let mut wide_opts = vksplat::vk::ContextOptions::from_env();
    wide_opts.tune = ctx.profile().overrides();
    wide_opts.tune.push(ProfileOverride::parse_list("wide_always=on")?.remove(0));
    let wide_ctx = Context::with_options(&wide_opts)?;
    let mut pair = Vec::new();
    let pair_runs = if std::env::var_os("VKSPLAT_BENCH_SCALE_COUNTS").is_some() { 0 } else { 2 };
    for (label, c) in [("narrow", &ctx), ("wide", &wide_ctx)].into_iter().take(pair_runs) {
        let gpu = GpuScene::upload(c, &host)?;
        let mut r = Renderer::new(c)?;
        let f = frames(c, &mut r, &gpu, runs)?;
        print(&format!("600k {label}"), n, &f);
        drop((r, gpu));
        let (step_ms, _) = steps(c, &host, runs)?;
        println!("{:<14} {n:>9} training step wall {step_ms:.1} ms", format!("600k {label}"));
        json.push(serde_json::json!({
            "bench": "scale_wide_vs_narrow", "variant": label, "gaussians": n,
            "intersections": f.isects, "frame_gpu_median_ms": f.frame_ms, "wall_median_ms": f.wall_ms,
            "step_wall_median_ms": step_ms, "wide_dispatches_per_frame": f.wide_dispatches,
        }));
        pair.push((f.frame_ms, f.wall_ms, step_ms));
    }
    drop(wide_ctx);
    if let [a, b] = pair[..] {
        println!(
            "wide/narrow    frame GPU {:.3}, frame wall {:.3}, training step {:.3}",
            b.0 / a.0,
            b.1 / a.1,
            b.2 / a.2
        );
        json.push(serde_json::json!({
            "bench": "scale_wide_over_narrow", "gaussians": n,
            "frame_gpu_ratio": b.0 / a.0, "frame_wall_ratio": b.1 / a.1, "step_wall_ratio": b.2 / a.2,
        }));
    }

    // Over the range: frames of 1.5M..6M, a step at 1.5M.
    let counts: Vec<usize> = match std::env::var("VKSPLAT_BENCH_SCALE_COUNTS") {
        Ok(list) => list.split(',').filter_map(|c| c.trim().parse().ok()).collect(),
        Err(_) if quick => vec![1_500_000],
        Err(_) => vec![1_500_000, 3_000_000, 6_000_000],
    };
    for n in counts {
        let host = scene(n, 2);
        let sh_bytes = 4 * host.sh.len() as u64;
        let gpu = GpuScene::upload(&ctx, &host)?;
        let mut r = Renderer::new(&ctx)?;
        let f = frames(&ctx, &mut r, &gpu, runs)?;
        let held = ctx.allocated_bytes();
        print(&format!("{:.1}M", n as f64 / 1e6), n, &f);
        println!(
            "{:<14} {n:>9} SH {sh_bytes} bytes, device bytes held {held} ({:.0} B/Gaussian)",
            "",
            held as f64 / n as f64
        );
        drop((r, gpu));
        let step_ms = if (n == 1_500_000 || n == 6_000_000) && std::env::var_os("VKSPLAT_BENCH_SCALE_COUNTS").is_none()
        {
            // The 6M step (~1 min on lavapipe) once after its warm-up step.
            let (ms, held) = steps(&ctx, &host, if n == 1_500_000 { runs } else { 1 })?;
            println!("{:<14} {n:>9} training step wall {ms:.1} ms, device bytes {held}", "");
            Some(ms)
        } else {
            None
        };
        let stages: serde_json::Map<String, serde_json::Value> =
            STAGES.iter().zip(&f.stage_ms).map(|(s, ms)| (s.to_string(), serde_json::json!(ms))).collect();
        json.push(serde_json::json!({
            "bench": "scale_frame", "device": ctx.info().name, "gaussians": n, "width": WIDTH, "height": HEIGHT,
            "sh_bytes": sh_bytes, "intersections": f.isects, "stage_median_ms": stages,
            "frame_gpu_median_ms": f.frame_ms, "wall_median_ms": f.wall_ms, "device_bytes_held": held,
            "wide_dispatches_per_frame": f.wide_dispatches, "step_wall_median_ms": step_ms, "runs": runs,
        }));
    }
    common::write_report("scale", &json)
}
