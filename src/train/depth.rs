//! Depth priors in training (`train --depth DIR`): the run's options ([`DepthTraining`]), the
//! per-view maps (`DIR/<image stem>.{png,npy,exr}`, [`crate::io::depth_map`]) and the step's
//! depth term ([`DepthStep`]).
//!
//! Maps are checked whole before training (every training view has one, readable, finite, of
//! the view's aspect ratio; resized bilinearly to the training size), so the CLI refuses a bad
//! folder before it touches the output folder. A pixel is in the depth term where its prior is
//! > 0 and the dataset's loss mask (`--masks`, `--alpha-mask`) keeps it.
//!
//! **Where the loss runs.** The depth term is evaluated on the host, in f64, with
//! [`crate::reference::depth_loss`] (the definitions and the rendered quantity are documented
//! there): a step with depth priors reads the frame's depth and alpha back (the host path of
//! the renderer, `2 · 4` bytes per pixel), evaluates the loss and uploads `dL/d depth` and
//! `dL/d alpha` for the backward. A step without priors costs nothing extra. A GPU pass with
//! per-workgroup partials is the planned replacement (issue 11 item 6).
//!
//! Weights (the references'): `pearson` λ 0.05 (FSGS's `depth_weight`); `patch-pearson`
//! λ·(0.05 global + 0.15 local) with λ = 1 (SparseGS's `lambda_pearson` /
//! `lambda_local_pearson`); `aligned` λ = 1 times Inria's schedule 1.0 → 0.01.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use crate::dataset::{load_image, load_mask, Dataset};
use crate::error::{Error, Result};
use crate::io::{depth_map_path, load_depth_map};
use crate::reference::depth_loss::{
    aligned, aligned_weight, fit_scale_offset, patch_layout, patch_pearson, pearson, rendered, rendered_backward,
    PriorKind,
};
use crate::render::RenderOutputs;
use crate::vk::{Buffer, Context};

/// `--depth-loss`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DepthLossKind {
    Pearson,
    PatchPearson,
    Aligned,
}

impl DepthLossKind {
    /// The reference's weight (module docs).
    pub fn default_lambda(self) -> f32 {
        match self {
            Self::Pearson => 0.05,
            Self::PatchPearson | Self::Aligned => 1.0,
        }
    }
}

/// Depth-prior options of a training run.
#[derive(Clone, Debug, PartialEq)]
pub struct DepthTraining {
    pub dir: PathBuf,
    pub kind: PriorKind,
    pub loss: DepthLossKind,
    /// Weight of the depth term (≥ 0).
    pub lambda: f32,
}

impl DepthTraining {
    pub fn validate(&self) -> Result<()> {
        if !(self.lambda.is_finite() && self.lambda >= 0.0) {
            return Err(Error::InvalidArgument(format!("--lambda-depth {}: must be a finite number ≥ 0", self.lambda)));
        }
        if !self.dir.is_dir() {
            return Err(Error::InvalidArgument(format!(
                "--depth {}: not a folder (it holds one <image stem>.png/.npy/.exr per training view)",
                self.dir.display()
            )));
        }
        Ok(())
    }
}

/// One view's prior at the training size: values (for `aligned`: already mapped to inverse
/// depth by the view's scale and offset) and which pixels are valid.
#[derive(Clone, Debug, PartialEq)]
pub struct DepthPrior {
    pub values: Vec<f64>,
    pub valid: Vec<bool>,
    /// `aligned`: the view's scale and offset (prior → inverse depth).
    pub scale_offset: (f64, f64),
}

/// Every training view's map, in the trainer's order, read whole and resized (module docs).
pub fn load_depth_priors(opts: &DepthTraining, dataset: &Dataset) -> Result<Vec<DepthPrior>> {
    let params = read_depth_params(dataset)?;
    let mut out = Vec::new();
    for view in dataset.train_views() {
        let path = depth_map_path(&opts.dir, Path::new(&view.name)).ok_or_else(|| {
            Error::InvalidArgument(format!(
                "--depth {}: no depth map for training view {:?} (<stem>.png, .npy or .exr)",
                opts.dir.display(),
                view.name
            ))
        })?;
        let map = load_depth_map(&path)?.resized(view.camera.width, view.camera.height, &path)?;
        let mut valid: Vec<bool> = map.data.iter().map(|&v| v > 0.0).collect();
        if view.mask_path.is_some() || dataset.alpha_mask {
            // The dataset's loss mask also leaves pixels out of the depth term.
            let image = load_image(view, dataset.background)?;
            if let Some(keep) = load_mask(view, &image, dataset.alpha_mask)? {
                for (v, k) in valid.iter_mut().zip(keep) {
                    *v &= k;
                }
            }
        }
        let mut values: Vec<f64> = map.data.iter().map(|&v| f64::from(v)).collect();
        if opts.kind == PriorKind::Depth && opts.loss == DepthLossKind::Aligned {
            // aligned compares inverse depth: a depth prior becomes one.
            for (v, &ok) in values.iter_mut().zip(&valid) {
                *v = if ok { 1.0 / *v } else { 0.0 };
            }
        }
        let stem = Path::new(&view.name).file_stem().and_then(|s| s.to_str()).unwrap_or(&view.name).to_string();
        let scale_offset = match params.as_ref().and_then(|p| p.get(&stem)) {
            Some(so) => *so,
            None => (1.0, 0.0),
        };
        out.push(DepthPrior { values, valid, scale_offset });
    }
    if opts.loss == DepthLossKind::Aligned && params.is_none() {
        fit_to_sfm_points(dataset, &mut out);
    }
    Ok(out)
}

/// `sparse/0/depth_params.json` of a COLMAP dataset (Inria's `make_depth_scale.py`:
/// `{"<image stem>": {"scale": s, "offset": o}, …}`), if present.
fn read_depth_params(dataset: &Dataset) -> Result<Option<std::collections::HashMap<String, (f64, f64)>>> {
    let path = dataset.source.join("sparse/0/depth_params.json");
    if !path.is_file() {
        return Ok(None);
    }
    let bad = |reason: String| Error::Format { path: path.clone(), reason };
    let text = std::fs::read_to_string(&path).map_err(|e| Error::Io { path: path.clone(), source: e })?;
    let json: serde_json::Value = serde_json::from_str(&text).map_err(|e| bad(format!("not JSON: {e}")))?;
    let obj = json.as_object().ok_or_else(|| bad("not a JSON object of images".into()))?;
    let mut map = std::collections::HashMap::new();
    for (name, v) in obj {
        let get = |k: &str| v.get(k).and_then(serde_json::Value::as_f64).filter(|x| x.is_finite());
        let (Some(s), Some(o)) = (get("scale"), get("offset")) else {
            return Err(bad(format!("{name:?}: needs finite \"scale\" and \"offset\"")));
        };
        map.insert(name.clone(), (s, o));
    }
    Ok(Some(map))
}

/// No `depth_params.json`: fit each view's scale and offset (median / mean absolute deviation,
/// [`fit_scale_offset`]) to the inverse depths of the SfM points that project into it (nearest
/// pixel, in front of the near plane; points are not tested for occlusion). Views with fewer
/// than 2 such points, or no SfM points at all, keep `(1, 0)`: their L1 is then on the prior's
/// own scale.
fn fit_to_sfm_points(dataset: &Dataset, priors: &mut [DepthPrior]) {
    let Some(points) = dataset.points.as_ref().filter(|p| !p.is_empty()) else { return };
    for (view, prior) in dataset.train_views().zip(priors.iter_mut()) {
        let cam = &view.camera;
        let (mut p, mut t) = (Vec::new(), Vec::new());
        for pos in &points.positions {
            let q = cam.world_to_camera.transform_point3(glam::Vec3::from_array(*pos));
            let Some(pixel) = cam.pixel_of(q) else { continue };
            let (u, v) = (pixel.x, pixel.y);
            if !(u >= 0.0 && v >= 0.0 && u < cam.width as f32 && v < cam.height as f32) {
                continue;
            }
            let i = v as usize * cam.width as usize + u as usize;
            if prior.valid[i] {
                p.push(prior.values[i]);
                t.push(1.0 / f64::from(q.z));
            }
        }
        if let Some(so) = fit_scale_offset(&p, &t) {
            prior.scale_offset = so;
        }
    }
}

/// The step's depth term: the current view's prior and the gradient buffers it fills.
pub struct DepthStep {
    pub opts: DepthTraining,
    /// Training length (the aligned weight's schedule).
    pub iterations: u32,
    pub seed: u64,
    /// The prior of the view the next step trains on (set by the trainer each step).
    pub prior: Option<Arc<DepthPrior>>,
    pub grad_depth: Buffer,
    pub grad_alpha: Buffer,
    /// The unweighted depth loss of the last step.
    pub last_loss: f32,
}

impl DepthStep {
    pub fn new(ctx: &Arc<Context>, opts: DepthTraining, iterations: u32, seed: u64, max_pixels: usize) -> Result<Self> {
        Ok(Self {
            opts,
            iterations,
            seed,
            prior: None,
            grad_depth: Buffer::with_len::<f32>(ctx, "depth prior: dL/ddepth", max_pixels.max(1))?,
            grad_alpha: Buffer::with_len::<f32>(ctx, "depth prior: dL/dalpha", max_pixels.max(1))?,
            last_loss: 0.0,
        })
    }

    /// Evaluates the depth term of `out` (the frame's host outputs) at `iteration`, uploads its
    /// gradients and returns the weighted loss.
    pub fn evaluate(&mut self, out: &RenderOutputs, iteration: u32) -> Result<f32> {
        let prior = self.prior.as_ref().ok_or_else(|| {
            Error::InvalidArgument("training step: depth priors are on, the view has no depth map".into())
        })?;
        let n = out.depth.len();
        if prior.values.len() != n || out.alpha.len() != n {
            return Err(Error::InvalidArgument(format!(
                "training step: the depth prior has {} pixels, the frame {n}",
                prior.values.len()
            )));
        }
        let depth: Vec<f64> = out.depth.iter().map(|&v| f64::from(v)).collect();
        let alpha: Vec<f64> = out.alpha.iter().map(|&v| f64::from(v)).collect();
        let lambda = f64::from(self.opts.lambda);
        let kind = match self.opts.loss {
            DepthLossKind::Aligned => PriorKind::Disparity,
            _ => self.opts.kind,
        };
        let r = rendered(kind, &depth, &alpha);
        let (loss, grad, weight) = match self.opts.loss {
            DepthLossKind::Pearson => {
                let (l, g) = pearson(&r, &prior.values, &prior.valid);
                (l, g, lambda)
            }
            DepthLossKind::PatchPearson => {
                let layout = patch_layout(self.seed, iteration);
                let (l, g) = patch_pearson(&r, &prior.values, &prior.valid, out.width, out.height, layout, 0.05, 0.15);
                (l, g, lambda)
            }
            DepthLossKind::Aligned => {
                let (s, o) = prior.scale_offset;
                let (l, g) = aligned(&r, &prior.values, &prior.valid, s, o);
                (l, g, lambda * aligned_weight(iteration, self.iterations))
            }
        };
        let (gd, ga) = rendered_backward(kind, &depth, &alpha, &grad);
        let f = |v: Vec<f64>| v.into_iter().map(|x| (weight * x) as f32).collect::<Vec<f32>>();
        let (gd, ga) = (f(gd), f(ga));
        if !loss.is_finite() || gd.iter().chain(&ga).any(|v| !v.is_finite()) {
            return Err(Error::InvalidArgument(format!(
                "iteration {iteration}: the depth loss is {loss} (the rendered depth holds NaN or Inf)"
            )));
        }
        self.grad_depth.upload(&gd)?;
        self.grad_alpha.upload(&ga)?;
        self.last_loss = loss as f32;
        Ok((weight * loss) as f32)
    }
}
