//! `cargo bench --bench contributors`: top-K contributor maps (`Renderer::contributors`) beside
//! the frame they are read from, on the backward bench's random scene (11,452 seeded Gaussians
//! in a 60° frustum, [`common::random_frustum_scene`]) at 256×192 (`VKSPLAT_BENCH_QUICK=1`:
//! 128×96), K = 1, 16 and 256. Per repetition the frame and then each K back to back, so their
//! medians (over `VKSPLAT_BENCH_RUNS`, default 10, after 2 warm-ups) share the machine's load.
//! Printed: median GPU ms of the frame and of each map pass (clearing the outputs and the walk,
//! not the copies to the host), its ratio to the frame's blend stage, and the median wall ms of
//! `contributors` (GPU, readback of 2·P·K words and the host copy). Writes
//! target/bench/contributors.json.

use std::time::Instant;

use vksplat::bench::median;
use vksplat::render::{GpuScene, RenderOptions, Renderer};

mod common;

const GAUSSIANS: usize = 11_452;
const KS: [u32; 3] = [1, 16, 256];

fn main() {
    common::main_with(run);
}

fn run() -> vksplat::Result<()> {
    let ctx = common::context()?;
    let info = ctx.info();
    let quick = common::quick();
    let runs = common::runs(10);
    let (w, h) = if quick { (128, 96) } else { (256, 192) };
    println!(
        "device: {} (subgroup {}), {w}x{h}, median of {runs} runs after 2 warm-ups",
        info.name, info.subgroup_size
    );
    let host = common::random_frustum_scene(GAUSSIANS, 0x0B5E_55ED);
    let scene = GpuScene::upload(&ctx, &host)?;
    let camera = common::frustum_camera(w, h);
    let options = RenderOptions::default();
    let mut renderer = Renderer::new(&ctx)?;
    let (mut frame, mut blend) = (Vec::new(), Vec::new());
    let mut pass: Vec<Vec<f64>> = vec![Vec::new(); KS.len()];
    let mut wall: Vec<Vec<f64>> = vec![Vec::new(); KS.len()];
    let mut isects = 0;
    for i in 0..runs + 2 {
        let out = renderer.render_on_gpu(&scene, &camera, &options)?;
        isects = out.num_intersections;
        for (j, &k) in KS.iter().enumerate() {
            let start = Instant::now();
            let maps = renderer.contributors(k)?;
            let ms = start.elapsed().as_secs_f64() * 1e3;
            if i >= 2 {
                pass[j].push(maps.gpu_ms);
                wall[j].push(ms);
            }
        }
        if i >= 2 {
            frame.push(out.gpu_ms);
            blend.push(out.stage_ms.iter().find(|(s, _)| *s == "blend").map_or(0.0, |(_, v)| *v));
        }
    }
    let (frame, blend) = (median(&mut frame), median(&mut blend));
    println!("  {isects} intersections; frame {frame:.3} ms GPU (blend stage {blend:.3} ms)");
    println!("  {:<6} {:>12} {:>14} {:>12}", "K", "pass GPU ms", "pass / blend", "wall ms");
    let mut json = Vec::new();
    for (j, &k) in KS.iter().enumerate() {
        let (p, wl) = (median(&mut pass[j]), median(&mut wall[j]));
        println!("  {k:<6} {p:>12.3} {:>14.2} {wl:>12.3}", p / blend.max(1e-9));
        json.push(serde_json::json!({
            "bench": "contributors", "device": info.name, "gaussians": GAUSSIANS, "width": w, "height": h,
            "k": k, "runs": runs, "intersections": isects, "frame_gpu_median_ms": frame,
            "blend_stage_median_ms": blend, "pass_gpu_median_ms": p, "pass_over_blend": p / blend.max(1e-9),
            "wall_median_ms": wl, "profile": ctx.profile().summary(),
        }));
    }
    common::write_report("contributors", &json)
}
