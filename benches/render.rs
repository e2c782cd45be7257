//! `cargo bench --bench render`: forward frames of the donut (Inria PLY, orbit view) and the
//! gsplat test garden (`io::gsplat_test_scene`, its camera 0) at 648×420 and 1296×840 on the
//! default device. Per-stage GPU timestamps of `Renderer::render` (`render::STAGES`: project,
//! SH colour, depth sort, scan (binning count), emit (binning), tile sort, tile ranges, blend),
//! medians of >= 10 runs after 2 warm-ups, the frame's GPU time (one submission once the warm-up
//! has counted the frame's intersections, including the copy of the outputs into the readback
//! buffer) and the wall time of `render` (the submission, the fence wait, the output download). Gaussians/s and intersections/s
//! are per median GPU frame. `VKSPLAT_BENCH_RUNS=R` sets the runs, `VKSPLAT_BENCH_QUICK=1` runs
//! 648×420 only. Writes target/bench/render.json.
//!
//! 2DGS: each scene is also rendered as surfels (`reference::surfels_from_3dgs`: the smallest
//! axis dropped), same camera and size, in the same run; the rows are side by side and a
//! `2dgs/3dgs` row gives the ratio of every median (> 1: the surfel frame is slower).

use std::path::Path;
use std::time::Instant;

use vksplat::bench::median;
use vksplat::camera::Camera;
use vksplat::io::{gsplat_test_scene, load_npz, load_ply, resized_camera, GsplatSceneOptions};
use vksplat::render::{GpuScene, RenderOptions, Renderer, STAGES};
use vksplat::scene::{GaussianScene, SplatKind};

mod common;

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data");

fn main() {
    common::main_with(run);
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
    let ctx = common::context()?;
    let quick = common::quick();
    let runs = common::runs(10);
    common::print_device(&ctx, runs);
    let mut renderer = Renderer::new(&ctx)?;
    let options = RenderOptions::default();
    let scales: &[u32] = if quick { &[1] } else { &[1, 2] };
    let mut json = Vec::new();
    let header: Vec<String> = STAGES.iter().map(|s| format!("{s:>11}")).collect();
    println!(
        "{:<8} {:>9} {:>9} {:>9} {:>9} {} {:>9} {:>9} {:>10} {:>10}",
        "scene",
        "mode",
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
        let surfels = vksplat::reference::surfels_from_3dgs(&scene);
        let gpu = [
            (SplatKind::Gaussian3d, GpuScene::upload(&ctx, &scene)?),
            (SplatKind::Surfel2d, GpuScene::upload_as(&ctx, &surfels, SplatKind::Surfel2d)?),
        ];
        for &s in scales {
            let cam = resized_camera(&cam, cam.width * s, cam.height * s);
            let size = format!("{}x{}", cam.width, cam.height);
            let mut rows = Vec::new();
            for (kind, gpu) in &gpu {
                let m = measure(&mut renderer, gpu, &cam, &options, runs)?;
                let gauss_per_s = scene.len() as f64 / (m.frame_ms / 1e3);
                let isect_per_s = f64::from(m.isects) / (m.frame_ms / 1e3);
                let cells: Vec<String> = m.stage_ms.iter().map(|ms| format!("{ms:>11.3}")).collect();
                println!(
                    "{:<8} {:>9} {:>9} {:>9} {:>9} {} {:>9.3} {:>9.3} {:>10.3e} {:>10.3e}",
                    name,
                    kind.name(),
                    size,
                    scene.len(),
                    m.isects,
                    cells.join(" "),
                    m.frame_ms,
                    m.wall_ms,
                    gauss_per_s,
                    isect_per_s
                );
                let stages: serde_json::Map<String, serde_json::Value> =
                    STAGES.iter().zip(&m.stage_ms).map(|(s, ms)| (s.to_string(), serde_json::json!(ms))).collect();
                json.push(serde_json::json!({
                    "bench": "render",
                    "mode": kind.name(),
                    "device": ctx.info().name,
                    "scene": name,
                    "width": cam.width,
                    "height": cam.height,
                    "gaussians": scene.len(),
                    "intersections": m.isects,
                    "runs": runs,
                    "stage_median_ms": stages,
                    "frame_gpu_median_ms": m.frame_ms,
                    "wall_median_ms": m.wall_ms,
                    "gaussians_per_s": gauss_per_s,
                    "intersections_per_s": isect_per_s,
                }));
                rows.push(m);
            }
            let ratio = |a: f64, b: f64| if b > 0.0 { a / b } else { f64::NAN };
            let (g3, s2) = (&rows[0], &rows[1]);
            let cells: Vec<String> =
                g3.stage_ms.iter().zip(&s2.stage_ms).map(|(a, b)| format!("{:>11.3}", ratio(*b, *a))).collect();
            let frame_ratio = ratio(s2.frame_ms, g3.frame_ms);
            println!(
                "{:<8} {:>9} {:>9} {:>9} {:>9.3} {} {:>9.3} {:>9.3}",
                name,
                "2dgs/3dgs",
                size,
                "",
                ratio(f64::from(s2.isects), f64::from(g3.isects)),
                cells.join(" "),
                frame_ratio,
                ratio(s2.wall_ms, g3.wall_ms)
            );
            json.push(serde_json::json!({
                "bench": "render_2dgs_over_3dgs",
                "scene": name,
                "width": cam.width,
                "height": cam.height,
                "frame_gpu_ratio": frame_ratio,
                "wall_ratio": ratio(s2.wall_ms, g3.wall_ms),
                "blend_ratio": ratio(s2.stage_ms[STAGES.len() - 1], g3.stage_ms[STAGES.len() - 1]),
                "intersections_ratio": ratio(f64::from(s2.isects), f64::from(g3.isects)),
            }));
        }
    }
    common::write_report("render", &json)
}

/// Medians of one configuration.
struct Measured {
    stage_ms: Vec<f64>,
    frame_ms: f64,
    wall_ms: f64,
    isects: u32,
}

/// Two warm-up renders, then `runs` timed ones.
fn measure(
    renderer: &mut Renderer,
    gpu: &GpuScene,
    cam: &Camera,
    options: &RenderOptions,
    runs: usize,
) -> vksplat::Result<Measured> {
    for _ in 0..2 {
        renderer.render(gpu, cam, options)?;
    }
    let mut stage: Vec<Vec<f64>> = vec![Vec::new(); STAGES.len()];
    let (mut frame, mut wall) = (Vec::new(), Vec::new());
    let mut isects = 0;
    for _ in 0..runs {
        let t = Instant::now();
        let out = renderer.render(gpu, cam, options)?;
        wall.push(t.elapsed().as_secs_f64() * 1e3);
        frame.push(out.gpu_ms);
        for (k, (_, ms)) in out.stage_ms.iter().enumerate() {
            stage[k].push(*ms);
        }
        isects = out.num_intersections;
    }
    Ok(Measured {
        stage_ms: stage.iter_mut().map(|v| median(v)).collect(),
        frame_ms: median(&mut frame),
        wall_ms: median(&mut wall),
        isects,
    })
}
