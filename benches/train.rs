//! `cargo bench --bench train`: one 3DGS training step (`train::TrainStep`: forward, L1 + SSIM
//! loss and its gradient, backward, Adam over every group) on a fixed, seeded scene and view,
//! in the two configurations the training issue quotes for OpenSplat's CPU trainer: 11,452
//! Gaussians (SH degree 3) at 128×96 and at 256×192. Per configuration: the median wall time of
//! a step over >= 10 steps after 2 warm-ups, the median GPU time per pass (forward stages,
//! loss, backward, Adam; then a few profiled steps with a timestamp after every loss and
//! backward dispatch), a same-run baseline (the forward render alone, `Renderer::render`, so
//! the step / forward ratio shows what the backward and the loss cost), the GPU memory held
//! (bytes per Gaussian, per pixel, per intersection; summed from the buffers), the previous
//! per-step path (render downloaded and uploaded again as the loss input) and the separate
//! submissions (`set_single_submission(false)`) in alternating steps with their host time per
//! step (wall − GPU) and submissions per step, and the ratio
//! against OpenSplat's numbers — QUOTED from the issue (0.134 s and 0.400 s per iteration,
//! 1.3 GB peak at 256×192), not measured here.
//! Same-run before/after: a second `TrainStep` built with the kernel profile overrides of
//! `VKSPLAT_BENCH_BASELINE` (`TrainStep::with_profile`; default `alpha_bounds=0`: the blends
//! without their alpha boxes, i.e. every pixel evaluating every Gaussian of its tile, forward
//! and backward, as before; `none` skips it; `VKSPLAT_BENCH_TUNE` changes both steps)
//! runs in alternating steps with the default one, and the ratio of the medians is printed.
//! `VKSPLAT_BENCH_RUNS=R` sets the steps, `VKSPLAT_BENCH_QUICK=1` runs 128×96 only.
//! Writes target/bench/train.json.

use std::time::Instant;

use glam::Vec3;
use vksplat::attributes::LearningRates;
use vksplat::bench::median;
use vksplat::camera::Camera;
use vksplat::render::{GpuScene, MemoryScale, RenderOptions, Renderer};
use vksplat::rng::SplitMix64;
use vksplat::scene::GaussianScene;
use vksplat::train::{StepView, TrainStep};
use vksplat::vk::{Buffer, ProfileOverride};

mod common;

/// Gaussians of the quoted OpenSplat runs.
const GAUSSIANS: usize = 11_452;

/// (width, height, OpenSplat seconds per iteration, OpenSplat peak bytes), quoted in the issue.
const CONFIGS: [(u32, u32, f64, Option<f64>); 2] = [(128, 96, 0.134, None), (256, 192, 0.400, Some(1.3e9))];

fn main() {
    common::main_with(run);
}

/// `n` seeded Gaussians in the view frustum of a camera at the origin looking down +z (depth
/// 2..6), isotropic-ish world sizes 0.005..0.05, opacities 0.1..0.9, SH degree 3 with small
/// higher coefficients: a scene like an early training state.
fn bench_scene(n: usize, seed: u64) -> GaussianScene {
    let mut rng = SplitMix64(seed);
    let mut u = |lo: f64, hi: f64| (lo + (hi - lo) * rng.next_f64()) as f32;
    let (mut means, mut log_scales, mut quats, mut opacity_logits, mut sh) =
        (Vec::with_capacity(n), Vec::with_capacity(n), Vec::with_capacity(n), Vec::with_capacity(n), Vec::new());
    for _ in 0..n {
        let z = u(2.0, 6.0);
        // Within ±tan(half fov) of the axis (fx = width, so tan = 0.5 horizontally).
        means.push([z * u(-0.5, 0.5), z * u(-0.375, 0.375), z]);
        let s = u(0.005f64.ln(), 0.05f64.ln());
        log_scales.push([s + u(-0.3, 0.3), s + u(-0.3, 0.3), s + u(-0.3, 0.3)]);
        quats.push([u(0.2, 1.0), u(-0.5, 0.5), u(-0.5, 0.5), u(-0.5, 0.5)]);
        let o = u(0.1, 0.9);
        opacity_logits.push((o / (1.0 - o)).ln());
        for k in 0..16 {
            let amp = if k == 0 { 1.5 } else { 0.1 };
            for _ in 0..3 {
                sh.push(u(-amp, amp));
            }
        }
    }
    GaussianScene { means, log_scales, quats, opacity_logits, sh_degree: 3, sh, extra: Vec::new() }
}

/// A smooth target image (colour ramps) of `width × height`.
fn target_image(width: u32, height: u32) -> Vec<f32> {
    let mut out = Vec::with_capacity(3 * (width * height) as usize);
    for y in 0..height {
        for x in 0..width {
            let (fx, fy) = (x as f32 / width as f32, y as f32 / height as f32);
            out.extend([fx, fy, 0.5 * (1.0 - fx * fy)]);
        }
    }
    out
}

fn push_pass(acc: &mut Vec<(String, Vec<f64>)>, key: &str, ms: f64) {
    match acc.iter_mut().find(|(k, _)| k == key) {
        Some(e) => e.1.push(ms),
        None => acc.push((key.to_string(), vec![ms])),
    }
}

fn medians(acc: &mut [(String, Vec<f64>)]) -> Vec<(String, f64)> {
    acc.iter_mut().map(|(k, v)| (k.clone(), median(v))).collect()
}

/// The profile overrides of `VKSPLAT_BENCH_BASELINE` (`key=value,...`; default
/// `alpha_bounds=0`, `none` for no baseline).
fn baseline_overrides() -> vksplat::Result<Vec<ProfileOverride>> {
    let spec = std::env::var("VKSPLAT_BENCH_BASELINE").unwrap_or_else(|_| "alpha_bounds=0".into());
    if spec.trim() == "none" {
        return Ok(Vec::new());
    }
    ProfileOverride::parse_list(&spec)
        .map_err(|e| vksplat::Error::InvalidArgument(format!("VKSPLAT_BENCH_BASELINE: {e}")))
}

fn run() -> vksplat::Result<()> {
    let ctx = common::context()?;
    let baseline = baseline_overrides()?;
    let baseline_label = baseline.iter().map(ToString::to_string).collect::<Vec<_>>().join(",");
    let baseline_profile = ctx.profile_with(&baseline)?;
    let quick = common::quick();
    let runs = common::runs(10);
    println!(
        "device: {} (subgroup {}); {GAUSSIANS} seeded Gaussians (SH 3); median of {runs} steps after 2 warm-ups",
        ctx.info().name,
        ctx.info().subgroup_size
    );
    println!("OpenSplat figures are QUOTED from the issue (its CPU trainer), not measured in this run.");
    let host_scene = bench_scene(GAUSSIANS, 0x7EA1_2026);
    let configs: &[(u32, u32, f64, Option<f64>)] = if quick { &CONFIGS[..1] } else { &CONFIGS };
    let mut json = Vec::new();
    for &(width, height, opensplat_s, opensplat_peak) in configs {
        let camera = Camera::look_at(
            width,
            height,
            width as f32,
            width as f32,
            Vec3::ZERO,
            Vec3::new(0.0, 0.0, 1.0),
            Vec3::NEG_Y,
        );
        let scene = GpuScene::upload(&ctx, &host_scene)?;
        let m = GpuScene::zeros(&ctx, scene.len(), 3)?;
        let v = GpuScene::zeros(&ctx, scene.len(), 3)?;
        let target = Buffer::from_slice(&ctx, "bench target", &target_image(width, height))?;
        let mut step = TrainStep::new(&ctx, &scene, (width * height) as usize, false)?;
        // The same-run baseline step, built with the baseline's profile.
        let mut base = match baseline.is_empty() {
            true => None,
            false => Some(TrainStep::with_profile(&ctx, &scene, (width * height) as usize, false, &baseline_profile)?),
        };
        let options = RenderOptions::default();
        // The paper's rates: every attribute's declared default.
        let lrs = LearningRates::new();
        let view = StepView { camera: &camera, target: &target, mask: None, features: None, objects: None };
        let mut iteration = 0u32;
        let mut one_step = |step: &mut TrainStep| {
            iteration += 1;
            step.run(&scene, &m, &v, &view, &options, 0.2, &lrs, iteration)
        };
        for _ in 0..2 {
            one_step(&mut step)?;
            if let Some(b) = base.as_mut() {
                one_step(b)?;
            }
        }
        // Steps alternate between the GPU-resident path and the previous one (the image
        // downloaded and uploaded again as the loss input), so both see the same machine load.
        let (mut wall, mut gpu) = (Vec::new(), Vec::new());
        let (mut rt_wall, mut rt_gpu) = (Vec::new(), Vec::new());
        let (mut sep_wall, mut sep_gpu) = (Vec::new(), Vec::new());
        let (mut counters, mut sep_counters) = (Vec::new(), Vec::new());
        let mut passes: Vec<(String, Vec<f64>)> = Vec::new();
        let (mut base_wall, mut base_passes): (Vec<f64>, Vec<(String, Vec<f64>)>) = (Vec::new(), Vec::new());
        for _ in 0..runs {
            if let Some(b) = base.as_mut() {
                let t = Instant::now();
                let r = one_step(b)?;
                base_wall.push(t.elapsed().as_secs_f64() * 1e3);
                for (k, ms) in &r.passes {
                    push_pass(&mut base_passes, k, *ms);
                }
            }
            // The step as it runs (one submission), the separate submissions, the host round trip.
            for (single, roundtrip) in [(true, false), (false, false), (true, true)] {
                step.set_host_roundtrip(roundtrip)?;
                step.set_single_submission(single);
                let before = ctx.submission_counters();
                let t = Instant::now();
                let r = one_step(&mut step)?;
                let ms = t.elapsed().as_secs_f64() * 1e3;
                let gpu_sum = r.passes.iter().map(|(_, ms)| ms).sum::<f64>();
                if !single {
                    sep_counters.push(ctx.submission_counters() - before);
                    sep_wall.push(ms);
                    sep_gpu.push(gpu_sum);
                    continue;
                }
                if !roundtrip {
                    counters.push(ctx.submission_counters() - before);
                }
                if roundtrip {
                    rt_wall.push(ms);
                    rt_gpu.push(gpu_sum);
                    continue;
                }
                wall.push(ms);
                gpu.push(gpu_sum);
                for (k, ms) in &r.passes {
                    push_pass(&mut passes, k, *ms);
                }
            }
        }
        step.set_host_roundtrip(false)?;
        step.set_single_submission(true);
        let mut sep_overhead: Vec<f64> = sep_wall.iter().zip(&sep_gpu).map(|(w, g)| w - g).collect();
        let sep_overhead_ms = median(&mut sep_overhead);
        let (sep_wall_ms, sep_gpu_ms) = (median(&mut sep_wall), median(&mut sep_gpu));
        let mut overhead: Vec<f64> = wall.iter().zip(&gpu).map(|(w, g)| w - g).collect();
        let mut rt_overhead: Vec<f64> = rt_wall.iter().zip(&rt_gpu).map(|(w, g)| w - g).collect();
        let (overhead_ms, rt_overhead_ms) = (median(&mut overhead), median(&mut rt_overhead));
        // The fine breakdown: a timestamp after every loss and backward dispatch.
        step.set_profile(true);
        let mut fine: Vec<(String, Vec<f64>)> = Vec::new();
        for _ in 0..runs.min(3) {
            for (k, ms) in one_step(&mut step)?.passes {
                push_pass(&mut fine, &k, ms);
            }
        }
        step.set_profile(false);
        let memory = {
            let mut r = step.memory_report();
            r.extend(scene.memory_report("parameters"));
            r.extend(m.memory_report("Adam exp_avg"));
            r.extend(v.memory_report("Adam exp_avg_sq"));
            r
        };
        // Same-run baseline: the forward render alone (also downloads the image, as the step does).
        let mut renderer = Renderer::new(&ctx)?;
        for _ in 0..2 {
            renderer.render(&scene, &camera, &options)?;
        }
        let (mut fwd_wall, mut fwd_gpu) = (Vec::new(), Vec::new());
        let mut isects = 0;
        for _ in 0..runs {
            let t = Instant::now();
            let out = renderer.render(&scene, &camera, &options)?;
            fwd_wall.push(t.elapsed().as_secs_f64() * 1e3);
            fwd_gpu.push(out.gpu_ms);
            isects = out.num_intersections;
        }
        let (wall_ms, gpu_ms) = (median(&mut wall), median(&mut gpu));
        let (fwd_wall_ms, fwd_gpu_ms) = (median(&mut fwd_wall), median(&mut fwd_gpu));
        let (rt_wall_ms, rt_gpu_ms) = (median(&mut rt_wall), median(&mut rt_gpu));
        let passes = medians(&mut passes);
        let fine = medians(&mut fine);
        let base_passes = medians(&mut base_passes);
        let base_wall_ms = (!base_wall.is_empty()).then(|| median(&mut base_wall));
        let per_gaussian = memory.bytes_per_element(MemoryScale::Gaussian);
        println!();
        println!(
            "{width}x{height}: {GAUSSIANS} Gaussians, {isects} intersections; step median {wall_ms:.3} ms wall, \
             {gpu_ms:.3} ms GPU (sum of passes)"
        );
        println!(
            "  baseline (same run): forward render {fwd_wall_ms:.3} ms wall, {fwd_gpu_ms:.3} ms GPU -> step / forward \
             = {:.2}x wall, {:.2}x GPU",
            wall_ms / fwd_wall_ms,
            gpu_ms / fwd_gpu_ms.max(1e-9)
        );
        println!(
            "  previous path (render downloaded and uploaded again; alternating steps, same run): {rt_wall_ms:.3} ms \
             wall, {rt_gpu_ms:.3} ms GPU; host time per step (wall - GPU, median) {overhead_ms:.3} ms now vs \
             {rt_overhead_ms:.3} ms before"
        );
        let per_step = counters.last().copied().unwrap_or_default();
        let sep_per_step = sep_counters.last().copied().unwrap_or_default();
        println!(
            "  separate submissions (set_single_submission(false); alternating steps, same run): {sep_wall_ms:.3} ms \
             wall, {sep_gpu_ms:.3} ms GPU; host time per step {sep_overhead_ms:.3} ms vs {overhead_ms:.3} ms in one \
             submission"
        );
        println!(
            "  submissions per step {} (separate: {}); recorder object sets created {}, staging buffers created {} \
             (the last timed step)",
            per_step.submissions,
            sep_per_step.submissions,
            per_step.recorder_objects_created,
            per_step.staging_buffers_created
        );
        if let Some(bw) = base_wall_ms {
            println!(
                "  same-run baseline step ({}; alternating steps): {bw:.3} ms wall -> this step is {:.2}x faster",
                baseline_label,
                bw / wall_ms
            );
        }
        let ratio = wall_ms / 1e3 / opensplat_s;
        println!(
            "  vs OpenSplat's CPU trainer (QUOTED {opensplat_s:.3} s/iteration, not measured here): {ratio:.2}x its \
             time ({})",
            if ratio > 1.0 { format!("{ratio:.1}x slower") } else { format!("{:.1}x faster", 1.0 / ratio) }
        );
        println!("  GPU ms per pass (median):");
        for (k, ms) in &passes {
            let before = base_passes.iter().find(|(b, _)| b == k).map(|(_, b)| format!("  baseline {b:>9.3} ms"));
            println!("    {k:<32} {ms:>9.3} ms {:>5.1}%{}", 100.0 * ms / gpu_ms.max(1e-12), before.unwrap_or_default());
        }
        println!("  profiled loss and backward dispatches (median of {} steps):", runs.min(3));
        for (k, ms) in fine.iter().filter(|(k, _)| k.starts_with("loss:") || k.starts_with("backward:")) {
            println!("    {k:<32} {ms:>9.3} ms");
        }
        println!("  memory: {}", memory.summary_line());
        let parts: Vec<String> =
            memory.breakdown(MemoryScale::Gaussian).iter().map(|(k, b)| format!("{k} {b:.0}")).collect();
        println!("    B/Gaussian: {}", parts.join(", "));
        if let Some(peak) = opensplat_peak {
            println!(
                "    held {:.1} MiB vs OpenSplat's quoted {:.1} GB peak ({:.4}x)",
                memory.total_bytes() as f64 / (1 << 20) as f64,
                peak / 1e9,
                memory.total_bytes() as f64 / peak
            );
        }
        let to_map = |v: &[(String, f64)]| -> serde_json::Value {
            serde_json::Value::Object(v.iter().map(|(k, ms)| (k.clone(), serde_json::json!(ms))).collect())
        };
        json.push(serde_json::json!({
            "bench": "train_step",
            "device": ctx.info().name,
            "gaussians": GAUSSIANS,
            "sh_degree": 3,
            "width": width,
            "height": height,
            "intersections": isects,
            "runs": runs,
            "step_wall_median_ms": wall_ms,
            "step_gpu_median_ms": gpu_ms,
            "profile": ctx.profile().summary(),
            "baseline_overrides": baseline.iter().map(ToString::to_string).collect::<Vec<_>>(),
            "baseline_step_wall_median_ms": base_wall_ms,
            "baseline_pass_median_ms": to_map(&base_passes),
            "host_roundtrip_step_wall_median_ms": rt_wall_ms,
            "host_roundtrip_step_gpu_median_ms": rt_gpu_ms,
            "host_overhead_median_ms": overhead_ms,
            "submissions_per_step": per_step.submissions,
            "separate_submissions_per_step": sep_per_step.submissions,
            "separate_step_wall_median_ms": sep_wall_ms,
            "separate_step_gpu_median_ms": sep_gpu_ms,
            "separate_host_overhead_median_ms": sep_overhead_ms,
            "recorder_objects_created_per_step": per_step.recorder_objects_created,
            "staging_buffers_created_per_step": per_step.staging_buffers_created,
            "host_roundtrip_host_overhead_median_ms": rt_overhead_ms,
            "pass_median_ms": to_map(&passes),
            "profiled_pass_median_ms": to_map(&fine),
            "baseline_forward_wall_median_ms": fwd_wall_ms,
            "baseline_forward_gpu_median_ms": fwd_gpu_ms,
            "step_over_forward_wall": wall_ms / fwd_wall_ms,
            "opensplat_quoted_s_per_iteration": opensplat_s,
            "ratio_vs_opensplat_quoted": wall_ms / 1e3 / opensplat_s,
            "opensplat_quoted_peak_bytes": opensplat_peak,
            "memory": memory.to_json(),
            "bytes_per_gaussian": per_gaussian,
        }));
    }
    common::write_report("train", &json)
}
