//! Evaluation end to end: render a real scene from two views, write them as a transforms.json
//! dataset (PNG, OpenGL c2w), evaluate the same scene on it: the only error left is the 8-bit
//! quantisation, so PSNR is high and SSIM ~1; a different scene scores far lower.

mod common;

use vksplat::dataset::{load_dataset, DatasetOptions};
use vksplat::io::{load_ply, save_png_rgb};
use vksplat::render::{GpuScene, RenderOptions, Renderer};
use vksplat::train::{evaluate, find_scene_ply};

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data");

#[test]
fn evaluating_a_scene_on_its_own_renders_scores_near_perfect() {
    let ctx = common::ctx();
    let dir = std::env::temp_dir().join(format!("vksplat-eval-{}", std::process::id()));
    std::fs::create_dir_all(dir.join("images")).unwrap();
    let fruit = load_ply(format!("{DATA}/3dgs-ply-fruit-drops/fruit_drops_minimal_inria62.ply")).unwrap().scene;
    let gpu = GpuScene::upload(&ctx, &fruit).unwrap();
    let mut renderer = Renderer::new(&ctx).unwrap();
    let (w, h) = (64u32, 48u32);
    let mut frames = Vec::new();
    let mut intrinsics = None;
    for (i, az) in [20.0f32, 140.0].iter().enumerate() {
        let cam = fruit.orbit_camera(w, h, *az, 15.0);
        let out = renderer.render(&gpu, &cam, &RenderOptions::default()).unwrap();
        let name = format!("images/view{i}.png");
        save_png_rgb(dir.join(&name), w, h, &out.rgb).unwrap();
        // OpenCV camera-to-world, then flip y and z for the OpenGL convention of the file.
        let c2w = cam.world_to_camera.inverse();
        let gl = c2w * glam::Mat4::from_diagonal(glam::vec4(1.0, -1.0, -1.0, 1.0));
        let rows: Vec<Vec<f32>> = (0..4).map(|r| (0..4).map(|c| gl.col(c)[r]).collect()).collect();
        frames.push(serde_json::json!({ "file_path": name, "transform_matrix": rows }));
        assert!(out.alpha.iter().any(|a| *a > 0.5), "the view shows the scene");
        intrinsics = Some((cam.fx, cam.fy, cam.cx, cam.cy));
    }
    let (fx, fy, cx, cy) = intrinsics.unwrap();
    let transforms = serde_json::json!({
        "fl_x": fx, "fl_y": fy, "cx": cx, "cy": cy, "w": w, "h": h, "frames": frames,
    });
    std::fs::write(dir.join("transforms.json"), transforms.to_string()).unwrap();

    let dataset = load_dataset(&dir, &DatasetOptions { eval_every: 0, ..Default::default() }).unwrap();
    assert_eq!(dataset.cameras.len(), 2);
    let report = evaluate(&ctx, &mut renderer, &gpu, &dataset, dataset.cameras.iter()).unwrap();
    for v in &report.views {
        assert!(v.psnr > 45.0, "{}: PSNR {} (only 8-bit quantisation should remain)", v.name, v.psnr);
        assert!(v.ssim > 0.99, "{}: SSIM {}", v.name, v.ssim);
    }
    // Another scene on the same views is clearly worse.
    let donut = load_ply(format!("{DATA}/3dgs-ply-donut-sh0/donut_fused.ply")).unwrap().scene;
    let other = GpuScene::upload(&ctx, &donut).unwrap();
    let worse = evaluate(&ctx, &mut renderer, &other, &dataset, dataset.cameras.iter()).unwrap();
    assert!(worse.mean_psnr() < report.mean_psnr() - 10.0, "{} vs {}", worse.mean_psnr(), report.mean_psnr());

    // The output-folder layout resolves to the latest iteration.
    let out = dir.join("run");
    for it in [7, 30] {
        let d = out.join(format!("point_cloud/iteration_{it}"));
        std::fs::create_dir_all(&d).unwrap();
        std::fs::write(d.join("point_cloud.ply"), b"x").unwrap();
    }
    assert!(find_scene_ply(&out).unwrap().ends_with("iteration_30/point_cloud.ply"));
    assert!(find_scene_ply(&dir.join("nothing")).is_err());
    let _ = std::fs::remove_dir_all(&dir);
    common::assert_validation_clean(&ctx);
}
