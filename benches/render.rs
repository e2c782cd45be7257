//! `cargo bench --bench render`: forward frames of the donut (Inria PLY, orbit view) and the
//! gsplat test garden (`io::gsplat_test_scene`, its camera 0) at 648×420 and 1296×840 on the
//! default device. Per-stage GPU timestamps of `Renderer::render` (`render::STAGES`: project,
//! SH colour, depth sort, scan (binning count), emit (binning), tile sort, tile ranges, blend),
//! medians of >= 10 runs after 2 warm-ups, the frame's GPU time (both submissions, including the
//! copy of the outputs into the readback buffer) and the wall time of `render` (submissions,
//! fence waits, the one count readback, the output download). Gaussians/s and intersections/s
//! are per median GPU frame. `VKSPLAT_BENCH_RUNS=R` sets the runs, `VKSPLAT_BENCH_QUICK=1` runs
//! 648×420 only. Writes target/bench/render.json.

use std::path::Path;
use std::time::Instant;

use vksplat::bench::median;
use vksplat::camera::Camera;
use vksplat::io::{gsplat_test_scene, load_npz, load_ply, resized_camera, GsplatSceneOptions};
use vksplat::render::{GpuScene, RenderOptions, Renderer, STAGES};
use vksplat::scene::GaussianScene;
use vksplat::vk::Context;

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data");

fn main() {
    if let Err(e) = run() {
        eprintln!("benchmark failed: {e}");
        std::process::exit(1);
    }
}

/// (name, scene, camera at 648×420).
fn scenes() -> vksplat::Result<Vec<(&'static str, GaussianScene, Camera)>> {
    let donut = load_ply(Path::new(DATA).join("3dgs-ply-donut-sh0/donut_fused.ply"))?.scene;
    let donut_cam = donut.orbit_camera(648, 420, 30.0, 20.0);
    let path = Path::new(DATA).join("gsplat-test-garden/test_garden.npz");
    let (garden, cams) = gsplat_test_scene(&path, &load_npz(&path)?, &GsplatSceneOptions::default())?;
    let garden_cam =
        cams.first().copied().ok_or_else(|| vksplat::Error::InvalidArgument("garden: no camera".into()))?;
    Ok(vec![("donut", donut, donut_cam), ("garden", garden, garden_cam)])
}

fn run() -> vksplat::Result<()> {
    let ctx = Context::new()?;
    let quick = std::env::var_os("VKSPLAT_BENCH_QUICK").is_some();
    let runs = std::env::var("VKSPLAT_BENCH_RUNS").ok().and_then(|s| s.parse().ok()).unwrap_or(10usize).max(1);
    println!(
        "device: {} (subgroup {}), median of {runs} runs after 2 warm-ups",
        ctx.info().name,
        ctx.info().subgroup_size
    );
    let mut renderer = Renderer::new(&ctx)?;
    let options = RenderOptions::default();
    let scales: &[u32] = if quick { &[1] } else { &[1, 2] };
    let mut json = Vec::new();
    let header: Vec<String> = STAGES.iter().map(|s| format!("{s:>11}")).collect();
    println!(
        "{:<8} {:>9} {:>9} {:>9} {} {:>9} {:>9} {:>10} {:>10}",
        "scene",
        "size",
        "gaussians",
        "isects",
        header.join(" "),
        "frame ms",
        "wall ms",
        "gauss/s",
        "isect/s"
    );
    for (name, scene, cam) in scenes()? {
        let gpu = GpuScene::upload(&ctx, &scene)?;
        for &s in scales {
            let cam = resized_camera(&cam, cam.width * s, cam.height * s);
            for _ in 0..2 {
                renderer.render(&gpu, &cam, &options)?;
            }
            let mut stage: Vec<Vec<f64>> = vec![Vec::new(); STAGES.len()];
            let (mut frame, mut wall) = (Vec::new(), Vec::new());
            let mut isects = 0;
            for _ in 0..runs {
                let t = Instant::now();
                let out = renderer.render(&gpu, &cam, &options)?;
                wall.push(t.elapsed().as_secs_f64() * 1e3);
                frame.push(out.gpu_ms);
                for (k, (_, ms)) in out.stage_ms.iter().enumerate() {
                    stage[k].push(*ms);
                }
                isects = out.num_intersections;
            }
            let stage_ms: Vec<f64> = stage.iter_mut().map(|v| median(v)).collect();
            let (frame_ms, wall_ms) = (median(&mut frame), median(&mut wall));
            let gauss_per_s = scene.len() as f64 / (frame_ms / 1e3);
            let isect_per_s = f64::from(isects) / (frame_ms / 1e3);
            let cells: Vec<String> = stage_ms.iter().map(|ms| format!("{ms:>11.3}")).collect();
            println!(
                "{:<8} {:>9} {:>9} {:>9} {} {:>9.3} {:>9.3} {:>10.3e} {:>10.3e}",
                name,
                format!("{}x{}", cam.width, cam.height),
                scene.len(),
                isects,
                cells.join(" "),
                frame_ms,
                wall_ms,
                gauss_per_s,
                isect_per_s
            );
            let stages: serde_json::Map<String, serde_json::Value> =
                STAGES.iter().zip(&stage_ms).map(|(s, ms)| (s.to_string(), serde_json::json!(ms))).collect();
            json.push(serde_json::json!({
                "bench": "render",
                "device": ctx.info().name,
                "scene": name,
                "width": cam.width,
                "height": cam.height,
                "gaussians": scene.len(),
                "intersections": isects,
                "runs": runs,
                "stage_median_ms": stages,
                "frame_gpu_median_ms": frame_ms,
                "wall_median_ms": wall_ms,
                "gaussians_per_s": gauss_per_s,
                "intersections_per_s": isect_per_s,
            }));
        }
    }
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/bench/render.json");
    vksplat::bench::write_json(&path, &json)
        .map_err(|e| vksplat::Error::InvalidArgument(format!("{}: {e}", path.display())))?;
    println!("wrote {}", path.display());
    Ok(())
}
