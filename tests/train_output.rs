//! The trainer's output layout (3DGS-compatible) and checkpoints, on the real lego subset.

use vksplat::dataset::{load_dataset, random_points_in_frusta, DatasetOptions};
use vksplat::io::{load_cameras_json, load_ply};
use vksplat::train::{scene_from_points, write_cameras, write_cfg_args, write_point_cloud};

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data");

#[test]
fn output_layout_round_trips_through_the_readers() {
    let opts = DatasetOptions { downscale: 8, ..Default::default() };
    let dataset = load_dataset(format!("{DATA}/nerf-synthetic-lego-subset"), &opts).unwrap();
    let points = random_points_in_frusta(&dataset, 2000, 7);
    let scene = scene_from_points(&points, 3).unwrap();
    let out = std::env::temp_dir().join(format!("vksplat-out-{}", std::process::id()));
    let ply = write_point_cloud(&out, 30, &scene).unwrap();
    assert!(ply.ends_with("point_cloud/iteration_30/point_cloud.ply"));
    let back = load_ply(&ply).unwrap().scene;
    assert_eq!(back, scene, "PLY round trip is exact");

    let cams_path = write_cameras(&out, &dataset).unwrap();
    let cams = load_cameras_json(&cams_path).unwrap();
    assert_eq!(cams.len(), dataset.cameras.len());
    // Same order as the trainer: train views, then eval views; poses survive.
    let ordered: Vec<_> = dataset.train_views().chain(dataset.eval_views()).collect();
    for (c, v) in cams.iter().zip(&ordered) {
        assert_eq!((c.camera.width, c.camera.height), (v.camera.width, v.camera.height));
        assert!((c.camera.fx - v.camera.fx).abs() < 1e-3);
        let d = (c.camera.world_to_camera - v.camera.world_to_camera).abs().to_cols_array();
        assert!(d.iter().all(|x| *x < 1e-4), "{}: pose differs", v.name);
    }
    let cfg = std::fs::read_to_string(write_cfg_args(&out, &dataset, 3, false).unwrap()).unwrap();
    assert!(cfg.starts_with("Namespace(") && cfg.contains("sh_degree=3") && cfg.contains("eval=True"), "{cfg}");
    let _ = std::fs::remove_dir_all(&out);
}
