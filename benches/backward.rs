//! `cargo bench --bench backward`: one training step's render work (3DGS and 2DGS), forward
//! (`Renderer::render`) then backward (`Renderer::backward`), on fixed scenes:
//! - `random`: 11,452 seeded random Gaussians inside the frustum of a 60° camera (depths 2..8,
//!   kNN-like scales about 0.13 jittered per axis, random rotations, opacity 0.1..0.6, SH degree
//!   3) at 128×96 and 256×192, the configurations OpenSplat's CPU trainer was timed at
//!   (issue 4: 0.134 s and 0.400 s per iteration for 11,452 Gaussians);
//! - `donut`: the Inria PLY of ../shared/data/3dgs-ply-donut-sh0 (orbit view) at 324×210.
//!
//! The pixel gradient is seeded random, ±1/(3P) per value (an L1 loss's size). For every scene
//! and accumulation mode (CAS loop, float atomics where the device has them, deterministic) it
//! prints the median over runs (after 2 warm-ups) of every forward stage (`render::STAGES`) and
//! backward stage (`render::BACKWARD_STAGES`) in GPU ms from timestamps, the forward and
//! backward totals, their ratio (measured in the same run) and forward + backward against the
//! OpenSplat iteration times above (those are quoted, not measured here: a loss and an Adam
//! step come on top of forward + backward). `VKSPLAT_BENCH_RUNS=R` sets the runs (default 10),
//! `VKSPLAT_BENCH_QUICK=1` runs the 128×96 scene only, `VKSPLAT_BENCH_MODES=cas,atomic,det`
//! picks modes, `VKSPLAT_BENCH_VARIANTS="default;blend_backward_wg=64"` compares kernel profiles
//! in the same run (one renderer per variant, `Renderer::with_profile` with those overrides of
//! the device profile; `VKSPLAT_BENCH_TUNE` changes every variant's base).
//!
//! 2DGS: every case also runs the same splats as surfels (`reference::surfels_from_3dgs`, the
//! smallest axis dropped, as benches/render.rs does), twice: with the rgb-only gradient the
//! 3DGS row gets, and with rgb + depth + normal + distortion gradients (the 2DGS trainer's
//! surface losses; seeded random, the distortion one non-negative). The three rows alternate
//! within each run, so their medians come from the same repetitions; a table gives the blend
//! backward, project backward, backward and forward + backward medians side by side with the
//! ratio 2DGS / 3DGS (> 1: surfels slower), plus the median of the per-run forward + backward
//! ratios. Each case also prints the blend backward's launch shape of both kinds
//! (`Renderer::blend_backward_shape`: workgroup, pixels per invocation, batch).
//! Writes target/bench/backward.json (one row per scene, size, mode, variant and kind; plus a
//! `backward_2dgs_over_3dgs` row with the ratios).

use std::path::Path;

use vksplat::bench::median;
use vksplat::camera::Camera;
use vksplat::io::load_ply;
use vksplat::reference::surfels_from_3dgs;
use vksplat::render::{
    BackwardMode, BackwardOptions, BlendBackwardShape, GpuGradients, GpuScene, PixelGradients, RenderOptions, Renderer,
    BACKWARD_STAGES, STAGES,
};
use vksplat::rng::SplitMix64;
use vksplat::scene::{GaussianScene, SplatKind};
use vksplat::vk::{Buffer, Context};

mod common;

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data");
/// OpenSplat's CPU trainer, s/iteration for 11,452 Gaussians (issue 4), by image width.
const OPENSPLAT_S: [(u32, f64); 2] = [(128, 0.134), (256, 0.400)];
const RANDOM_GAUSSIANS: usize = 11_452;

fn main() {
    common::main_with(run);
}

/// The random frustum scene ([`common::random_frustum_scene`]).
fn random_scene(seed: u64) -> GaussianScene {
    common::random_frustum_scene(RANDOM_GAUSSIANS, seed)
}

fn random_camera(width: u32, height: u32) -> Camera {
    common::frustum_camera(width, height)
}

struct Case {
    name: &'static str,
    scene: GaussianScene,
    camera: Camera,
}

fn cases(quick: bool) -> vksplat::Result<Vec<Case>> {
    let random = random_scene(0x0B5E_55ED);
    let mut cases = vec![Case { name: "random", scene: random.clone(), camera: random_camera(128, 96) }];
    if !quick {
        cases.push(Case { name: "random", scene: random, camera: random_camera(256, 192) });
        let donut = load_ply(Path::new(DATA).join("3dgs-ply-donut-sh0/donut_fused.ply"))?.scene;
        let camera = donut.orbit_camera(324, 210, 30.0, 20.0);
        cases.push(Case { name: "donut", scene: donut, camera });
    }
    Ok(cases)
}

/// One row of a case: a scene kind and the loss terms its backward gets.
struct Config<'a> {
    label: &'static str,
    kind: SplatKind,
    loss: &'static str,
    gpu: &'a GpuScene,
    grads: &'a GpuGradients,
    pixel_grads: PixelGradients<'a>,
}

/// Per-run samples of one config: forward stages, backward stages, totals.
struct Samples {
    fwd_stage: Vec<Vec<f64>>,
    bwd_stage: Vec<Vec<f64>>,
    fwd: Vec<f64>,
    bwd: Vec<f64>,
    step: Vec<f64>,
    isects: u32,
}

impl Samples {
    fn new() -> Self {
        Self {
            fwd_stage: vec![Vec::new(); STAGES.len()],
            bwd_stage: vec![Vec::new(); BACKWARD_STAGES.len()],
            fwd: Vec::new(),
            bwd: Vec::new(),
            step: Vec::new(),
            isects: 0,
        }
    }
}

/// Medians of one config.
struct Medians {
    fwd_stage: Vec<f64>,
    bwd_stage: Vec<f64>,
    fwd: f64,
    bwd: f64,
    step: f64,
}

impl Medians {
    fn of(s: &mut Samples) -> Self {
        Self {
            fwd_stage: s.fwd_stage.iter_mut().map(|v| median(v)).collect(),
            bwd_stage: s.bwd_stage.iter_mut().map(|v| median(v)).collect(),
            fwd: median(&mut s.fwd),
            bwd: median(&mut s.bwd),
            step: median(&mut s.step),
        }
    }
    fn bwd_stage(&self, name: &str) -> f64 {
        BACKWARD_STAGES.iter().position(|s| *s == name).map_or(f64::NAN, |k| self.bwd_stage[k])
    }
}

fn shape_text(s: Option<BlendBackwardShape>) -> String {
    match s {
        Some(s) => format!(
            "wg {} x {} px/invocation, batch {} (det {})",
            s.workgroup, s.pixels_per_invocation, s.batch, s.det_batch
        ),
        None => "not built".into(),
    }
}

fn shape_json(s: Option<BlendBackwardShape>) -> serde_json::Value {
    match s {
        Some(s) => serde_json::json!({
            "workgroup": s.workgroup,
            "pixels_per_invocation": s.pixels_per_invocation,
            "batch": s.batch,
            "det_batch": s.det_batch,
            "subgroups": s.subgroups,
        }),
        None => serde_json::Value::Null,
    }
}

/// A seeded random buffer of `len` values in ±`scale` (absolute values with `abs`).
fn random_buffer(
    ctx: &std::sync::Arc<Context>,
    name: &str,
    len: usize,
    seed: u64,
    scale: f64,
    abs: bool,
) -> vksplat::Result<Buffer> {
    let mut rng = SplitMix64(seed);
    let v: Vec<f32> = (0..len)
        .map(|_| {
            let x = (2.0 * rng.next_f64() - 1.0) * scale;
            (if abs { x.abs() } else { x }) as f32
        })
        .collect();
    Buffer::from_slice(ctx, name, &v)
}

fn run() -> vksplat::Result<()> {
    let ctx = common::context()?;
    let info = ctx.info();
    let quick = common::quick();
    let runs = common::runs(10);
    let wanted = std::env::var("VKSPLAT_BENCH_MODES").unwrap_or_else(|_| "cas,atomic,det".into());
    let mut modes = Vec::new();
    for m in wanted.split(',') {
        match m.trim() {
            "cas" => modes.push(("cas", BackwardMode::CasLoop)),
            "atomic" if info.float32_atomic_add => modes.push(("atomic", BackwardMode::FloatAtomic)),
            "atomic" => println!("(no float atomics on this device: mode atomic skipped)"),
            "det" => modes.push(("det", BackwardMode::Deterministic)),
            other => {
                return Err(vksplat::Error::InvalidArgument(format!("VKSPLAT_BENCH_MODES: unknown mode {other:?}")))
            }
        }
    }
    println!(
        "device: {} ({}, subgroup {}), median of {runs} runs after 2 warm-ups; the 3DGS and 2DGS rows of a \
         case alternate within each run",
        info.name, info.device_type, info.subgroup_size
    );
    let variants = common::variants(&ctx, "VKSPLAT_BENCH_VARIANTS", "default")?;
    // Built when first used, with the variant's profile.
    let mut renderers: Vec<Option<Renderer>> = variants.iter().map(|_| None).collect();
    let mut json = Vec::new();
    for case in cases(quick)? {
        let (w, h) = (case.camera.width, case.camera.height);
        let gpu3 = GpuScene::upload(&ctx, &case.scene)?;
        let grads3 = GpuGradients::new(&ctx, &gpu3)?;
        // The same splats as surfels, the smallest axis dropped (as benches/render.rs does).
        let gpu2 = GpuScene::upload_as(&ctx, &surfels_from_3dgs(&case.scene), SplatKind::Surfel2d)?;
        let grads2 = GpuGradients::new(&ctx, &gpu2)?;
        let p = (w * h) as usize;
        let seed = 0x9AD ^ u64::from(w);
        let l1 = 1.0 / (3.0 * p as f64);
        let rgb = random_buffer(&ctx, "bench dL/drgb", 3 * p, seed, l1, false)?;
        // The 2DGS trainer's surface terms: dL/d(depth) (through the depth-normal loss),
        // dL/d(normal) and a non-negative dL/d(distortion) (λ / pixels).
        let depth = random_buffer(&ctx, "bench dL/ddepth", p, seed ^ 1, l1, false)?;
        let normal = random_buffer(&ctx, "bench dL/dnormal", 3 * p, seed ^ 2, l1, false)?;
        let distortion = random_buffer(&ctx, "bench dL/ddistortion", p, seed ^ 3, 100.0 / p as f64, true)?;
        let rgb_only = PixelGradients::rgb(&rgb);
        let surface =
            PixelGradients { depth: Some(&depth), normal: Some(&normal), distortion: Some(&distortion), ..rgb_only };
        let configs = [
            Config {
                label: "3dgs",
                kind: SplatKind::Gaussian3d,
                loss: "rgb",
                gpu: &gpu3,
                grads: &grads3,
                pixel_grads: rgb_only,
            },
            Config {
                label: "2dgs",
                kind: SplatKind::Surfel2d,
                loss: "rgb",
                gpu: &gpu2,
                grads: &grads2,
                pixel_grads: rgb_only,
            },
            Config {
                label: "2dgs+surface",
                kind: SplatKind::Surfel2d,
                loss: "rgb+depth+normal+distortion",
                gpu: &gpu2,
                grads: &grads2,
                pixel_grads: surface,
            },
        ];
        let options = RenderOptions::default();
        for (v, renderer) in variants.iter().zip(renderers.iter_mut()) {
            let variant = &v.label;
            for &(mode_name, mode) in &modes {
                let renderer = match renderer {
                    Some(r) => r,
                    None => renderer.insert(Renderer::with_profile(&ctx, &v.profile)?),
                };
                let backward = BackwardOptions { mode };
                let mut samples: Vec<Samples> = configs.iter().map(|_| Samples::new()).collect();
                // Paired per-run ratios 2DGS / 3DGS of forward + backward (config 1.. over 0).
                let mut paired: Vec<Vec<f64>> = configs.iter().map(|_| Vec::new()).collect();
                for i in 0..runs + 2 {
                    let mut step0 = f64::NAN;
                    for (k, c) in configs.iter().enumerate() {
                        let out = renderer.render(c.gpu, &case.camera, &options)?;
                        let b = renderer.backward(c.gpu, &c.pixel_grads, c.grads, &backward)?;
                        if i < 2 {
                            continue;
                        }
                        let s = &mut samples[k];
                        s.isects = out.num_intersections;
                        for (j, (_, ms)) in out.stage_ms.iter().enumerate() {
                            s.fwd_stage[j].push(*ms);
                        }
                        for (j, (_, ms)) in renderer.backward_stage_ms().iter().enumerate() {
                            s.bwd_stage[j].push(*ms);
                        }
                        s.fwd.push(out.gpu_ms);
                        s.bwd.push(b);
                        s.step.push(out.gpu_ms + b);
                        if k == 0 {
                            step0 = out.gpu_ms + b;
                        }
                        paired[k].push((out.gpu_ms + b) / step0);
                    }
                }
                let shapes = [SplatKind::Gaussian3d, SplatKind::Surfel2d].map(|k| renderer.blend_backward_shape(k));
                println!(
                    "{} {}x{} {} splats, mode {mode_name}, variant {variant}; blend backward shape: 3DGS {}, 2DGS {}",
                    case.name,
                    w,
                    h,
                    case.scene.len(),
                    shape_text(shapes[0]),
                    shape_text(shapes[1])
                );
                let medians: Vec<Medians> = samples.iter_mut().map(Medians::of).collect();
                let cells = |names: &[&str], ms: &[f64]| {
                    names.iter().zip(ms).map(|(n, m)| format!("{n} {m:.3}")).collect::<Vec<_>>()
                };
                let obj = |names: &[&str], ms: &[f64]| -> serde_json::Map<String, serde_json::Value> {
                    names.iter().zip(ms).map(|(n, m)| (n.to_string(), serde_json::json!(m))).collect()
                };
                for (k, (c, m)) in configs.iter().zip(&medians).enumerate() {
                    let isects = samples[k].isects;
                    let ratio = m.bwd / m.fwd;
                    let opensplat = OPENSPLAT_S
                        .iter()
                        .find(|(ow, _)| *ow == w && case.name == "random" && c.kind == SplatKind::Gaussian3d)
                        .map(|o| o.1);
                    println!("  {} (loss {}), {isects} intersections:", c.label, c.loss);
                    println!("    forward  {:>9.3} ms: {}", m.fwd, cells(&STAGES, &m.fwd_stage).join(", "));
                    println!("    backward {:>9.3} ms: {}", m.bwd, cells(&BACKWARD_STAGES, &m.bwd_stage).join(", "));
                    print!("    backward/forward {ratio:.2}, forward+backward {:.3} ms", m.step);
                    match opensplat {
                        Some(s) => {
                            println!(", OpenSplat iteration {:.0} ms = {:.2}x this", s * 1e3, s * 1e3 / m.step)
                        }
                        None => println!(),
                    }
                    let shape = shapes[usize::from(c.kind == SplatKind::Surfel2d)];
                    json.push(serde_json::json!({
                        "bench": "backward",
                        "device": info.name,
                        "subgroup_size": info.subgroup_size,
                        "scene": case.name,
                        "kind": c.kind.name(),
                        "loss": c.loss,
                        "width": w,
                        "height": h,
                        "gaussians": case.scene.len(),
                        "intersections": isects,
                        "mode": mode_name,
                        "variant": variant,
                        "profile": v.profile.summary(),
                        "runs": runs,
                        "blend_backward_shape": shape_json(shape),
                        "forward_stage_median_ms": obj(&STAGES, &m.fwd_stage),
                        "backward_stage_median_ms": obj(&BACKWARD_STAGES, &m.bwd_stage),
                        "forward_median_ms": m.fwd,
                        "backward_median_ms": m.bwd,
                        "step_median_ms": m.step,
                        "backward_over_forward": ratio,
                        "opensplat_iteration_ms": opensplat.map(|s| s * 1e3),
                    }));
                }
                // Side by side: medians of the same runs, ratio 2DGS / 3DGS.
                let rows = [
                    ("blend_backward", medians.iter().map(|m| m.bwd_stage("blend_backward")).collect::<Vec<_>>()),
                    ("project_backward", medians.iter().map(|m| m.bwd_stage("project_backward")).collect()),
                    ("backward", medians.iter().map(|m| m.bwd).collect()),
                    ("forward+backward", medians.iter().map(|m| m.step).collect()),
                ];
                println!(
                    "  {:<17} {:>10} {:>10} {:>8} {:>14} {:>8}",
                    "median ms", "3dgs", "2dgs", "ratio", "2dgs+surface", "ratio"
                );
                let mut ratios = serde_json::Map::new();
                for (name, ms) in &rows {
                    println!(
                        "  {name:<17} {:>10.3} {:>10.3} {:>8.2} {:>14.3} {:>8.2}",
                        ms[0],
                        ms[1],
                        ms[1] / ms[0],
                        ms[2],
                        ms[2] / ms[0]
                    );
                    ratios.insert(
                        name.to_string(),
                        serde_json::json!({
                            "3dgs_median_ms": ms[0],
                            "2dgs_median_ms": ms[1],
                            "2dgs_surface_median_ms": ms[2],
                            "2dgs_over_3dgs": ms[1] / ms[0],
                            "2dgs_surface_over_3dgs": ms[2] / ms[0],
                        }),
                    );
                }
                let paired: Vec<f64> = paired.iter_mut().map(|v| median(v)).collect();
                println!(
                    "  forward+backward, median of the per-run ratios: 2dgs {:.2}, 2dgs+surface {:.2}",
                    paired[1], paired[2]
                );
                json.push(serde_json::json!({
                    "bench": "backward_2dgs_over_3dgs",
                    "device": info.name,
                    "scene": case.name,
                    "width": w,
                    "height": h,
                    "mode": mode_name,
                    "variant": variant,
                    "runs": runs,
                    "intersections": samples.iter().map(|s| s.isects).collect::<Vec<_>>(),
                    "blend_backward_shape_3dgs": shape_json(shapes[0]),
                    "blend_backward_shape_2dgs": shape_json(shapes[1]),
                    "medians": ratios,
                    "step_paired_ratio_median_2dgs": paired[1],
                    "step_paired_ratio_median_2dgs_surface": paired[2],
                }));
            }
        }
    }
    common::write_report("backward", &json)
}
