//! The original 3DGS trainer's output layout, so viewers and scripts open vksplat's results
//! unchanged: `OUT/point_cloud/iteration_<N>/point_cloud.ply`, `OUT/cameras.json` and
//! `OUT/cfg_args` (the Python `Namespace` repr that render.py / SIBR read). All atomic.

use std::path::{Path, PathBuf};

use crate::dataset::Dataset;
use crate::error::{Error, Result};
use crate::io::{save_cameras_json, save_ply, save_surfel_ply, NamedCamera};
use crate::scene::{GaussianScene, SplatKind};

/// Writes the scene of iteration `iteration`; returns the PLY's path.
pub fn write_point_cloud(out_dir: &Path, iteration: u32, scene: &GaussianScene) -> Result<PathBuf> {
    write_point_cloud_as(out_dir, iteration, scene, SplatKind::Gaussian3d)
}

/// [`write_point_cloud`] for splats of `kind`: a surfel scene is written as a 2DGS PLY
/// (`io::save_surfel_ply`: `scale_0`, `scale_1`, no `scale_2`), as the 2DGS trainer does.
pub fn write_point_cloud_as(out_dir: &Path, iteration: u32, scene: &GaussianScene, kind: SplatKind) -> Result<PathBuf> {
    let dir = out_dir.join("point_cloud").join(format!("iteration_{iteration}"));
    std::fs::create_dir_all(&dir).map_err(|e| Error::Io { path: dir.clone(), source: e })?;
    let path = dir.join("point_cloud.ply");
    match kind {
        SplatKind::Gaussian3d => save_ply(&path, scene, None)?,
        SplatKind::Surfel2d => save_surfel_ply(&path, scene, None)?,
    }
    Ok(path)
}

/// Writes `cameras.json` for every view of the dataset (train views first, then eval views,
/// numbered in that order, as the trainer does). The format has no principal point: like the
/// original trainer, an off-centre one is dropped (the file assumes the image centre).
pub fn write_cameras(out_dir: &Path, dataset: &Dataset) -> Result<PathBuf> {
    std::fs::create_dir_all(out_dir).map_err(|e| Error::Io { path: out_dir.to_path_buf(), source: e })?;
    let views = dataset.train_views().chain(dataset.eval_views());
    let cameras: Vec<NamedCamera> = views
        .enumerate()
        .map(|(i, v)| {
            let mut camera = v.camera;
            camera.cx = camera.width as f32 / 2.0;
            camera.cy = camera.height as f32 / 2.0;
            let stem = Path::new(&v.name).file_stem().map(|s| s.to_string_lossy().into_owned());
            NamedCamera { id: i as u64, name: stem.unwrap_or_else(|| v.name.clone()), camera }
        })
        .collect();
    let path = out_dir.join("cameras.json");
    save_cameras_json(&path, &cameras)?;
    Ok(path)
}

/// The image downscale factor the dataset was loaded at (its first view's file width over its
/// camera width, rounded: `round(w / d)` sizes give back `d`).
pub fn dataset_downscale(dataset: &Dataset) -> u32 {
    dataset
        .cameras
        .first()
        .map(|v| (f64::from(v.image_size[0]) / f64::from(v.camera.width.max(1))).round().max(1.0) as u32)
        .unwrap_or(1)
}

/// Writes `cfg_args` as the trainer's `Namespace(...)` line. `resolution` is the downscale the
/// images were loaded at (Inria's `-r`: 1, 2, 4, 8; their -1 means a downscale to 1600 pixels
/// wide, which this trainer never does).
pub fn write_cfg_args(out_dir: &Path, dataset: &Dataset, sh_degree: u32, white_background: bool) -> Result<PathBuf> {
    let path = out_dir.join("cfg_args");
    let eval = dataset.eval_views().next().is_some();
    let resolution = dataset_downscale(dataset);
    let text = format!(
        "Namespace(data_device='cuda', eval={}, images='images', model_path='{}', resolution={resolution}, sh_degree={sh_degree}, \
         source_path='{}', white_background={})",
        py_bool(eval),
        out_dir.display(),
        dataset.source.display(),
        py_bool(white_background)
    );
    let tmp = path.with_extension(format!("tmp-{}", std::process::id()));
    if let Err(e) = std::fs::write(&tmp, text) {
        let _ = std::fs::remove_file(&tmp);
        return Err(Error::Io { path: path.clone(), source: e });
    }
    std::fs::rename(&tmp, &path).map_err(|e| Error::Io { path: path.clone(), source: e })?;
    Ok(path)
}

fn py_bool(b: bool) -> &'static str {
    if b {
        "True"
    } else {
        "False"
    }
}
