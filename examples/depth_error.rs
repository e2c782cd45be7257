//! Held-out depth error of a trained scene against ground-truth depth maps (the composite
//! dataset's `truth/depth`, `tools/make-composite-dataset.sh`): the mean over the held-out
//! views' pixels where the truth is > 0 of min(|D − D_gt| / D_gt, 1), D the scene's expected
//! depth (1 where it renders nothing), the measure of `tests/train_depth.rs`.
//!
//! `cargo run --release --example depth_error -- SCENE.ply DATASET TRUTH_DEPTH_DIR [DOWNSCALE]`

use std::path::Path;

use vksplat::dataset::{load_dataset, DatasetOptions};
use vksplat::io::{load_depth_map, load_ply};
use vksplat::render::{GpuScene, RenderOptions, Renderer};
use vksplat::vk::Context;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [scene, dataset, truth, rest @ ..] = args.as_slice() else {
        return Err("usage: depth_error SCENE.ply DATASET TRUTH_DEPTH_DIR [DOWNSCALE]".into());
    };
    let downscale: u32 = match rest.first() {
        Some(d) => d.parse().map_err(|e| format!("downscale {d:?}: {e}"))?,
        None => 1,
    };
    let ctx = Context::new()?;
    let dataset = load_dataset(dataset, &DatasetOptions { downscale, ..DatasetOptions::default() })?;
    let gpu = GpuScene::upload(&ctx, &load_ply(scene)?.scene)?;
    let mut renderer = Renderer::new(&ctx)?;
    let (mut sum, mut n, mut views) = (0.0f64, 0usize, 0usize);
    for v in dataset.eval_views() {
        let stem = Path::new(&v.name).file_stem().unwrap_or_default().to_string_lossy().to_string();
        let truth = load_depth_map(&Path::new(truth).join(format!("{stem}.npy")))?;
        let img = renderer.render(&gpu, &v.camera, &RenderOptions::default())?;
        let (w, h) = (img.width as usize, img.height as usize);
        let (tw, th) = (truth.width as usize, truth.height as usize);
        if tw % w != 0 || th % h != 0 || tw / w != th / h {
            return Err(format!("{stem}: truth {tw}x{th} is not a multiple of the view's {w}x{h}").into());
        }
        let k = tw / w;
        for y in 0..h {
            for x in 0..w {
                // The truth's top-left pixel of each block (nearest, as masks are downscaled).
                let d_gt = f64::from(truth.data[(y * k) * tw + x * k]);
                if d_gt > 0.0 {
                    let (d, a) = (f64::from(img.depth[y * w + x]), img.alpha[y * w + x]);
                    sum += if a > 0.0 && d > 0.0 { ((d - d_gt).abs() / d_gt).min(1.0) } else { 1.0 };
                    n += 1;
                }
            }
        }
        views += 1;
    }
    println!("held-out depth error {:.4} over {n} pixels of {views} views", sum / n.max(1) as f64);
    Ok(())
}
