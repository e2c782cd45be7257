//! Evaluation of a scene on a dataset's views: render each view, compare with its image
//! (PSNR on the render clamped to [0, 1], SSIM from the GPU loss pass), as the 3DGS
//! trainer's `metrics.py` reports them. With masks (`DatasetOptions::masks_dir`,
//! `alpha_mask`) every metric is over the kept pixels only.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use crate::dataset::{load_image, load_mask, Dataset, DatasetView};
use crate::error::{Error, Result};
use crate::io::save_png_rgb;
use crate::kernels::PhotometricLoss;
use crate::render::{GpuScene, RenderOptions, Renderer};
use crate::vk::Context;

use super::metrics::psnr_masked;

#[derive(Clone, Debug)]
pub struct ViewMetrics {
    pub name: String,
    pub psnr: f64,
    pub ssim: f64,
    pub l1: f64,
}

#[derive(Clone, Debug, Default)]
pub struct EvalReport {
    pub views: Vec<ViewMetrics>,
    /// Views left out because `EvalOptions::keep` (with the dataset's masks) kept none of their
    /// pixels (a held-out view that does not show the target objects).
    pub skipped: Vec<String>,
}

impl EvalReport {
    pub fn mean_psnr(&self) -> f64 {
        mean(self.views.iter().map(|v| v.psnr))
    }
    pub fn mean_ssim(&self) -> f64 {
        mean(self.views.iter().map(|v| v.ssim))
    }
    pub fn mean_l1(&self) -> f64 {
        mean(self.views.iter().map(|v| v.l1))
    }
}

fn mean(values: impl Iterator<Item = f64>) -> f64 {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    if n == 0 {
        f64::NAN
    } else {
        sum / n as f64
    }
}

/// Renders `scene` from each of `views` over the dataset's background and scores it.
pub fn evaluate<'v>(
    ctx: &Arc<Context>,
    renderer: &mut Renderer,
    scene: &GpuScene,
    dataset: &Dataset,
    views: impl IntoIterator<Item = &'v DatasetView>,
) -> Result<EvalReport> {
    evaluate_with_images(ctx, renderer, scene, dataset, views, &EvalOptions::default())
}

/// The PNG name of a view's side-by-side image: its name with '/' and '\\' as '_', and .png.
pub fn eval_image_name(view_name: &str) -> String {
    let flat: String = view_name.chars().map(|c| if c == '/' || c == '\\' { '_' } else { c }).collect();
    let stem = std::path::Path::new(&flat).file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or(flat);
    format!("{stem}.png")
}

/// How [`evaluate_with_images`] renders and scores.
#[derive(Clone, Copy, Debug, Default)]
pub struct EvalOptions<'a> {
    /// Also write per view an 8-bit PNG of the render (left) next to the ground truth (right)
    /// into this folder, named by [`eval_image_name`] (written atomically).
    pub image_dir: Option<&'a Path>,
    /// Render in antialiased mode (`RenderOptions::antialiased`, for scenes trained in it).
    pub antialiased: bool,
    /// Per evaluated view (in order), the pixels to score (row-major), on top of the dataset's
    /// own masks (kept where both keep): e.g. the target objects' pixels of `eval --targets`.
    pub keep: Option<&'a [Vec<bool>]>,
}

/// [`evaluate`] with [`EvalOptions`].
pub fn evaluate_with_images<'v>(
    ctx: &Arc<Context>,
    renderer: &mut Renderer,
    scene: &GpuScene,
    dataset: &Dataset,
    views: impl IntoIterator<Item = &'v DatasetView>,
    eval: &EvalOptions<'_>,
) -> Result<EvalReport> {
    let (image_dir, antialiased) = (eval.image_dir, eval.antialiased);
    if let Some(dir) = image_dir {
        std::fs::create_dir_all(dir).map_err(|e| Error::Io { path: dir.to_path_buf(), source: e })?;
    }
    let loss = PhotometricLoss::new(ctx)?;
    let options = RenderOptions { background: dataset.background, antialiased, ..RenderOptions::default() };
    let mut report = EvalReport::default();
    for (index, view) in views.into_iter().enumerate() {
        let target = load_image(view, dataset.background)?;
        let out = renderer.render(scene, &view.camera, &options)?;
        if (out.width, out.height) != (target.width, target.height) {
            return Err(Error::InvalidArgument(format!(
                "view {}: rendered {}×{} but the image is {}×{}",
                view.name, out.width, out.height, target.width, target.height
            )));
        }
        if let Some(dir) = image_dir {
            let (w, h) = (out.width as usize, out.height as usize);
            let mut side = Vec::with_capacity(6 * w * h);
            for y in 0..h {
                side.extend_from_slice(&out.rgb[3 * y * w..3 * (y + 1) * w]);
                side.extend_from_slice(&target.rgb[3 * y * w..3 * (y + 1) * w]);
            }
            save_png_rgb(dir.join(eval_image_name(&view.name)), 2 * out.width, out.height, &side)?;
        }
        let mut mask = load_mask(view, &target, dataset.alpha_mask)?;
        if let Some(keep) = eval.keep {
            let extra = keep.get(index).ok_or_else(|| {
                Error::InvalidArgument(format!("evaluation: no pixel selection for view {} (#{index})", view.name))
            })?;
            if extra.len() != (out.width * out.height) as usize {
                return Err(Error::InvalidArgument(format!(
                    "evaluation: the pixel selection of view {} has {} pixels, the view {}",
                    view.name,
                    extra.len(),
                    out.width * out.height
                )));
            }
            let combined: Vec<bool> = match mask {
                Some(m) => m.iter().zip(extra).map(|(&a, &b)| a && b).collect(),
                None => extra.clone(),
            };
            if !combined.iter().any(|&k| k) {
                report.skipped.push(view.name.clone());
                continue;
            }
            mask = Some(combined);
        }
        let clamped: Vec<f32> = out.rgb.iter().map(|v| v.clamp(0.0, 1.0)).collect();
        let ([l1, ssim, _], _) =
            loss.run_masked(ctx, &clamped, &target.rgb, mask.as_deref(), out.width, out.height, 1.0)?;
        report.views.push(ViewMetrics {
            name: view.name.clone(),
            psnr: psnr_masked(&out.rgb, &target.rgb, mask.as_deref()),
            ssim: f64::from(ssim),
            l1: f64::from(l1),
        });
    }
    Ok(report)
}

/// The PLY to evaluate for `path`: the file itself, or for a training output folder the
/// `point_cloud/iteration_<N>/point_cloud.ply` with the largest N (the 3DGS layout).
pub fn find_scene_ply(path: &Path) -> Result<PathBuf> {
    let meta = std::fs::metadata(path).map_err(|e| Error::Io { path: path.to_path_buf(), source: e })?;
    if !meta.is_dir() {
        return Ok(path.to_path_buf());
    }
    let root = path.join("point_cloud");
    if !root.is_dir() {
        return Err(Error::Format {
            path: path.to_path_buf(),
            reason: "a folder without point_cloud/: neither a PLY file nor a training output folder".into(),
        });
    }
    let entries = std::fs::read_dir(&root).map_err(|e| Error::Io { path: root.clone(), source: e })?;
    let best = entries
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            let n: u64 = name.strip_prefix("iteration_")?.parse().ok()?;
            let ply = e.path().join("point_cloud.ply");
            ply.is_file().then_some((n, ply))
        })
        .max_by_key(|(n, _)| *n);
    best.map(|(_, p)| p).ok_or_else(|| Error::Format {
        path: root,
        reason: "no iteration_<N>/point_cloud.ply inside (expected the 3DGS output layout)".into(),
    })
}
