//! `cargo bench --bench features`: N-channel feature splatting beside RGB, and a training step
//! with feature distillation beside one without, on the backward bench's random scene (11,452
//! seeded Gaussians in a 60° frustum, SH degree 3, [`common::random_frustum_scene`]) at 128×96
//! and 256×192 (`VKSPLAT_BENCH_QUICK=1`: 128×96 only).
//!
//! 1. Render and backward: per repetition, RGB (`Renderer::render` + `backward`) and then the
//!    same splats with C feature channels, C in `VKSPLAT_BENCH_CHANNELS` (default 3,16,64,128;
//!    `Renderer::render_features` + `backward_with_features`; features and pixel gradients
//!    seeded random), all rows of one repetition back to back so their medians (over
//!    `VKSPLAT_BENCH_RUNS`, default 10, after 2 warm-ups) share the machine's load. Printed per
//!    row: the frame's GPU ms, its `features` stage, the backward's GPU ms and its
//!    `features_backward` stage, and per channel: the feature stage / C and (frame − the RGB
//!    frame) / C, the same for the backward.
//! 2. Training step (`train::TrainStep`, forward + loss + backward + Adam): without features
//!    and with C = 16 features (L1 feature loss against a seeded (16, H/2, W/2) target, λ = 1;
//!    no decoder), alternating steps; median wall and GPU ms of each and their ratio.
//!
//! Writes target/bench/features.json (one row per size and channel count, `"channels": 0` for
//! RGB, and one `train_step_features` row per size).

use std::time::Instant;

use vksplat::attributes::{AttributeSpec, LearningRates};
use vksplat::bench::median;
use vksplat::kernels::{FeatureLossConfig, FeatureLossKind};
use vksplat::render::{
    BackwardOptions, FeatureGradients, FeatureInput, GpuGradients, GpuScene, PixelGradients, RenderOptions, Renderer,
};
use vksplat::rng::SplitMix64;
use vksplat::train::{StepFeatureTarget, StepView, TrainStep};
use vksplat::vk::{Buffer, Context};

mod common;

const GAUSSIANS: usize = 11_452;
const TRAIN_CHANNELS: u32 = 16;

fn main() {
    common::main_with(run);
}

fn random_values(len: usize, seed: u64, scale: f64) -> Vec<f32> {
    let mut rng = SplitMix64(seed);
    (0..len).map(|_| ((2.0 * rng.next_f64() - 1.0) * scale) as f32).collect()
}

fn random_buffer(
    ctx: &std::sync::Arc<Context>,
    name: &str,
    len: usize,
    seed: u64,
    scale: f64,
) -> vksplat::Result<Buffer> {
    Buffer::from_slice(ctx, name, &random_values(len, seed, scale))
}

fn stage(stages: &[(&'static str, f64)], name: &str) -> f64 {
    stages.iter().find(|(k, _)| *k == name).map_or(0.0, |(_, ms)| *ms)
}

/// Per-repetition samples of one row.
#[derive(Default)]
struct Samples {
    frame: Vec<f64>,
    feature_stage: Vec<f64>,
    backward: Vec<f64>,
    feature_backward: Vec<f64>,
    isects: u32,
}

fn run() -> vksplat::Result<()> {
    let ctx = common::context()?;
    let info = ctx.info();
    let quick = common::quick();
    let runs = common::runs(10);
    let channels: Vec<u32> = std::env::var("VKSPLAT_BENCH_CHANNELS")
        .unwrap_or_else(|_| "3,16,64,128".into())
        .split(',')
        .map(|c| {
            c.trim()
                .parse::<u32>()
                .ok()
                .filter(|c| (1..=vksplat::render::MAX_FEATURE_CHANNELS).contains(c))
                .ok_or_else(|| vksplat::Error::InvalidArgument(format!("VKSPLAT_BENCH_CHANNELS: {c:?} is not 1..=512")))
        })
        .collect::<vksplat::Result<_>>()?;
    println!(
        "device: {} ({}, subgroup {}); {GAUSSIANS} seeded Gaussians (SH 3); median of {runs} runs after 2 warm-ups; \
         the rows of a size alternate within each run",
        info.name, info.device_type, info.subgroup_size
    );
    let sizes: &[(u32, u32)] = if quick { &[(128, 96)] } else { &[(128, 96), (256, 192)] };
    let host = common::random_frustum_scene(GAUSSIANS, 0x0B5E_55ED);
    let mut json = Vec::new();
    let options = RenderOptions::default();
    let backward = BackwardOptions::default();
    for &(w, h) in sizes {
        let camera = common::frustum_camera(w, h);
        let p = (w * h) as usize;
        let mut renderer = Renderer::new(&ctx)?;
        println!();
        println!("{w}x{h}: feature chunk {} channels per pass", renderer.feature_chunk());
        // Row 0: RGB; then one scene per channel count with a seeded features attribute.
        let rgb_scene = GpuScene::upload(&ctx, &host)?;
        let rgb_grads = GpuGradients::new(&ctx, &rgb_scene)?;
        let rgb_grad = random_buffer(&ctx, "bench dL/drgb", 3 * p, 0x9AD ^ u64::from(w), 1.0 / (3.0 * p as f64))?;
        let mut rows = Vec::new();
        for &c in &channels {
            let mut s = host.clone();
            s.add_attribute(
                AttributeSpec::features(c),
                random_values(s.len() * c as usize, 0xFEA7 ^ u64::from(c), 1.0),
            )?;
            let scene = GpuScene::upload(&ctx, &s)?;
            let grads = GpuGradients::new(&ctx, &scene)?;
            let scale = 1.0 / (f64::from(c) * p as f64);
            let pixels = random_buffer(&ctx, "bench dL/dF", c as usize * p, 0xD1F ^ u64::from(c), scale)?;
            rows.push((c, scene, grads, pixels));
        }
        let mut samples: Vec<Samples> = (0..=rows.len()).map(|_| Samples::default()).collect();
        for i in 0..runs + 2 {
            let out = renderer.render(&rgb_scene, &camera, &options)?;
            let b = renderer.backward(&rgb_scene, &PixelGradients::rgb(&rgb_grad), &rgb_grads, &backward)?;
            if i >= 2 {
                let s = &mut samples[0];
                s.frame.push(out.gpu_ms);
                s.backward.push(b);
                s.isects = out.num_intersections;
            }
            for (k, (c, scene, grads, pixels)) in rows.iter().enumerate() {
                let input = FeatureInput::of_scene(scene)?;
                let out = renderer.render_features(scene, &camera, &options, &input)?;
                let missing = || vksplat::Error::InvalidArgument("features attribute".into());
                let fg = FeatureGradients {
                    features: scene.attribute(vksplat::attributes::FEATURES).ok_or_else(missing)?,
                    pixels,
                    out: grads.attribute(vksplat::attributes::FEATURES).ok_or_else(missing)?,
                };
                let b =
                    renderer.backward_with_features(scene, &PixelGradients::rgb(&rgb_grad), &fg, grads, &backward)?;
                debug_assert_eq!(out.feature_channels, *c);
                if i >= 2 {
                    let s = &mut samples[k + 1];
                    s.frame.push(out.gpu_ms);
                    s.feature_stage.push(stage(&out.stage_ms, "features"));
                    s.backward.push(b);
                    s.feature_backward.push(stage(renderer.backward_stage_ms(), "features_backward"));
                    s.isects = out.num_intersections;
                }
            }
        }
        let med = |v: &mut Vec<f64>| median(v);
        let (rgb_frame, rgb_backward) = (med(&mut samples[0].frame), med(&mut samples[0].backward));
        println!("  {} intersections; GPU ms, medians", samples[0].isects);
        println!(
            "  {:<10} {:>9} {:>10} {:>10} {:>9} {:>10} {:>10} {:>10} {:>10}",
            "channels", "frame", "features", "feat/ch", "Δframe/ch", "backward", "feat bwd", "fbwd/ch", "Δbwd/ch"
        );
        println!("  {:<10} {rgb_frame:>9.3} {:>10} {:>10} {:>9} {rgb_backward:>10.3}", "RGB", "-", "-", "-");
        json.push(serde_json::json!({
            "bench": "features", "device": info.name, "gaussians": GAUSSIANS, "width": w, "height": h,
            "channels": 0, "runs": runs, "intersections": samples[0].isects,
            "frame_gpu_median_ms": rgb_frame, "backward_gpu_median_ms": rgb_backward,
            "profile": ctx.profile().summary(),
        }));
        for (k, &c) in channels.iter().enumerate() {
            let s = &mut samples[k + 1];
            let (frame, fstage, bwd, fbwd) =
                (med(&mut s.frame), med(&mut s.feature_stage), med(&mut s.backward), med(&mut s.feature_backward));
            let cf = f64::from(c);
            println!(
                "  {:<10} {frame:>9.3} {fstage:>10.3} {:>10.4} {:>9.4} {bwd:>10.3} {fbwd:>10.3} {:>10.4} {:>10.4}",
                format!("C={c}"),
                fstage / cf,
                (frame - rgb_frame) / cf,
                fbwd / cf,
                (bwd - rgb_backward) / cf
            );
            json.push(serde_json::json!({
                "bench": "features", "device": info.name, "gaussians": GAUSSIANS, "width": w, "height": h,
                "channels": c, "runs": runs, "intersections": s.isects, "chunk": renderer.feature_chunk().min(c),
                "frame_gpu_median_ms": frame, "features_stage_median_ms": fstage,
                "features_stage_ms_per_channel": fstage / cf, "frame_over_rgb_ms_per_channel": (frame - rgb_frame) / cf,
                "backward_gpu_median_ms": bwd, "features_backward_median_ms": fbwd,
                "features_backward_ms_per_channel": fbwd / cf,
                "backward_over_rgb_ms_per_channel": (bwd - rgb_backward) / cf,
                "rgb_frame_gpu_median_ms": rgb_frame, "rgb_backward_gpu_median_ms": rgb_backward,
                "profile": ctx.profile().summary(),
            }));
        }
        json.push(train_step(&ctx, &host, w, h, runs)?);
    }
    common::write_report("features", &json)
}

/// A training step with C = 16 features vs one without, alternating; returns the JSON row.
fn train_step(
    ctx: &std::sync::Arc<Context>,
    host: &vksplat::scene::GaussianScene,
    w: u32,
    h: u32,
    runs: usize,
) -> vksplat::Result<serde_json::Value> {
    let camera = common::frustum_camera(w, h);
    let p = (w * h) as usize;
    let target_rgb: Vec<f32> = (0..p).flat_map(|i| [(i % w as usize) as f32 / w as f32, 0.5, 0.25]).collect();
    let target = Buffer::from_slice(ctx, "bench target", &target_rgb)?;
    let plain_scene = GpuScene::upload(ctx, host)?;
    let mut featured = host.clone();
    featured.add_attribute(AttributeSpec::features(TRAIN_CHANNELS), vec![0.0; host.len() * TRAIN_CHANNELS as usize])?;
    let feature_scene = GpuScene::upload(ctx, &featured)?;
    let moments = |s: &GpuScene| -> vksplat::Result<(GpuScene, GpuScene)> {
        Ok((GpuScene::zeros_like(ctx, s)?, GpuScene::zeros_like(ctx, s)?))
    };
    let (pm, pv) = moments(&plain_scene)?;
    let (fm, fv) = moments(&feature_scene)?;
    let (th, tw) = (h / 2, w / 2);
    let ft = random_values((TRAIN_CHANNELS * th * tw) as usize, 0x7A6E7, 1.0);
    let feature_target = Buffer::from_slice(ctx, "bench feature target", &ft)?;
    let mut plain = TrainStep::new(ctx, &plain_scene, p, false)?;
    let mut with = TrainStep::new(ctx, &feature_scene, p, false)?;
    with.enable_features(TRAIN_CHANNELS, FeatureLossConfig { kind: FeatureLossKind::L1, lambda: 1.0 }, None)?;
    let plain_view = StepView { camera: &camera, target: &target, mask: None, features: None, objects: None };
    let ftarget = StepFeatureTarget { target: &feature_target, channels: TRAIN_CHANNELS, height: th, width: tw };
    let feature_view = StepView { features: Some(ftarget), ..plain_view };
    let lrs = LearningRates::new();
    let options = RenderOptions::default();
    let (mut pw, mut pg, mut fw, mut fg) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut loss_ms = (Vec::new(), Vec::new());
    for i in 0..runs + 2 {
        let iteration = i as u32 + 1;
        let t = Instant::now();
        let r = plain.run(&plain_scene, &pm, &pv, &plain_view, &options, 0.2, &lrs, iteration)?;
        let (wall, gpu) = (t.elapsed().as_secs_f64() * 1e3, r.passes.iter().map(|(_, ms)| ms).sum::<f64>());
        let plain_loss = r.passes.iter().find(|(k, _)| k == "loss").map_or(0.0, |(_, ms)| *ms);
        let t = Instant::now();
        let r = with.run(&feature_scene, &fm, &fv, &feature_view, &options, 0.2, &lrs, iteration)?;
        let (fwall, fgpu) = (t.elapsed().as_secs_f64() * 1e3, r.passes.iter().map(|(_, ms)| ms).sum::<f64>());
        let feature_loss = r.passes.iter().find(|(k, _)| k == "loss").map_or(0.0, |(_, ms)| *ms);
        if i >= 2 {
            pw.push(wall);
            pg.push(gpu);
            fw.push(fwall);
            fg.push(fgpu);
            loss_ms.0.push(plain_loss);
            loss_ms.1.push(feature_loss);
        }
    }
    let (pw, pg, fw, fg) = (median(&mut pw), median(&mut pg), median(&mut fw), median(&mut fg));
    let (pl, fl) = (median(&mut loss_ms.0), median(&mut loss_ms.1));
    println!(
        "  training step (TrainStep, alternating): without features {pw:.3} ms wall / {pg:.3} ms GPU; with \
         C={TRAIN_CHANNELS} features (target {TRAIN_CHANNELS}x{th}x{tw}, L1) {fw:.3} ms wall / {fg:.3} ms GPU -> \
         {:.2}x wall, {:.2}x GPU (loss submission {pl:.3} -> {fl:.3} ms)",
        fw / pw,
        fg / pg.max(1e-9)
    );
    Ok(serde_json::json!({
        "bench": "train_step_features", "device": ctx.info().name, "gaussians": GAUSSIANS, "width": w, "height": h,
        "channels": TRAIN_CHANNELS, "target": [TRAIN_CHANNELS, th, tw], "runs": runs,
        "plain_wall_median_ms": pw, "plain_gpu_median_ms": pg,
        "features_wall_median_ms": fw, "features_gpu_median_ms": fg,
        "wall_ratio": fw / pw, "gpu_ratio": fg / pg.max(1e-9),
        "plain_loss_median_ms": pl, "features_loss_median_ms": fl,
        "profile": ctx.profile().summary(),
    }))
}
