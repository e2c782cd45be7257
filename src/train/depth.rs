//! Depth priors in training (`train --depth DIR`): the run's options ([`DepthTraining`]), the
//! per-view maps (`DIR/<image stem>.{png,npy,exr}`, [`crate::io::depth_map`]) and the step's
//! depth term ([`DepthStep`]).
//!
//! Maps are checked whole before training (every training view has one, readable, finite, of
//! the view's aspect ratio; resized bilinearly to the training size), so the CLI refuses a bad
//! folder before it touches the output folder. A pixel is in the depth term where its prior is
//! > 0 and the dataset's loss mask (`--masks`, `--alpha-mask`) keeps it.
//!
//! **Where the loss runs.** On the GPU ([`DepthPriorLoss`], glsl/train/depth_loss_*.comp),
//! recorded with the photometric loss from the frame's expected depth and alpha: a step reads
//! back only the loss value (before 2026-12-18 the term ran on the host in f64, reading the
//! frame's depth and alpha back each step). [`crate::reference::depth_loss`] defines the
//! losses and the rendered quantity, and is what the GPU passes are tested against. The view's
//! prior is uploaded when the view changes (4 bytes per pixel). A step without priors costs
//! nothing extra.
//!
//! Weights (the references'): `pearson` λ 0.05 (FSGS's `depth_weight`); `patch-pearson`
//! λ·(0.05 global + 0.15 local) with λ = 1 (SparseGS's `lambda_pearson` /
//! `lambda_local_pearson`); `aligned` λ = 1 times Inria's schedule 1.0 → 0.01.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use crate::dataset::{load_image, load_mask, Dataset};
use crate::error::{Error, Result};
use crate::io::{depth_map_path, load_depth_map};
use crate::kernels::{DepthPriorInput, DepthPriorLoss, DepthPriorLossKind, DepthPriorLossSettings, DepthPriorScratch};
use crate::reference::depth_loss::{aligned_weight, fit_scale_offset, patch_layout, PriorKind};
use crate::vk::{Buffer, Context, Memory, Recorder};

/// `patch-pearson`'s weights of the global and the patches' term (SparseGS's
/// `lambda_pearson` / `lambda_local_pearson`).
const PATCH_GLOBAL: f64 = 0.05;
const PATCH_LOCAL: f64 = 0.15;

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

/// The step's depth term: the current view's prior, the GPU loss ([`DepthPriorLoss`]) and the
/// gradient buffers it fills.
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
    loss: DepthPriorLoss,
    scratch: DepthPriorScratch,
    /// The prior on the GPU: its values where valid, 0 elsewhere; copied from `staging`
    /// (host-visible, rewritten when the view changes) in every recording of the loss, so a
    /// step submits nothing of its own for it (4 bytes per pixel on the GPU).
    prior_values: Buffer,
    staging: Buffer,
    /// The prior `prior_values` holds (uploaded again only when the view changes).
    uploaded: Option<Arc<DepthPrior>>,
    /// [lambda · L, L] of the last recording.
    out: Buffer,
}

impl DepthStep {
    pub fn new(ctx: &Arc<Context>, opts: DepthTraining, iterations: u32, seed: u64, max_pixels: usize) -> Result<Self> {
        let loss = DepthPriorLoss::new(ctx)?;
        let pixels = crate::kernels::check_len("depth priors", max_pixels.max(1))?;
        Ok(Self {
            opts,
            iterations,
            seed,
            prior: None,
            grad_depth: Buffer::with_len::<f32>(ctx, "depth prior: dL/ddepth", max_pixels.max(1))?,
            grad_alpha: Buffer::with_len::<f32>(ctx, "depth prior: dL/dalpha", max_pixels.max(1))?,
            last_loss: 0.0,
            scratch: loss.scratch(ctx, pixels)?,
            loss,
            prior_values: Buffer::with_len::<f32>(ctx, "depth prior values", max_pixels.max(1))?,
            staging: Buffer::new(ctx, "depth prior staging", 4 * max_pixels.max(1) as u64, Memory::Upload)?,
            uploaded: None,
            out: Buffer::from_slice(ctx, "depth prior loss", &[0.0f32; 2])?,
        })
    }

    /// Stages the current view's prior (if it changed) for a `pixels`-pixel frame and returns
    /// the settings of `iteration`'s depth term (the patch grid and the aligned weight change
    /// with it). Call before [`record`](Self::record), with no recording of this step in flight
    /// (the staging buffer is rewritten).
    pub fn prepare(&mut self, pixels: usize, iteration: u32) -> Result<DepthPriorLossSettings> {
        let prior = self.prior.clone().ok_or_else(|| {
            Error::InvalidArgument("training step: depth priors are on, the view has no depth map".into())
        })?;
        if prior.values.len() != pixels || prior.valid.len() != pixels {
            return Err(Error::InvalidArgument(format!(
                "training step: the depth prior has {} pixels, the frame {pixels}",
                prior.values.len()
            )));
        }
        if !self.uploaded.as_ref().is_some_and(|u| Arc::ptr_eq(u, &prior)) {
            let values: Vec<f32> = prior
                .values
                .iter()
                .zip(&prior.valid)
                .map(|(&v, &ok)| if ok && v > 0.0 { v as f32 } else { 0.0 })
                .collect();
            self.staging.mapped_mut()?[..4 * pixels].copy_from_slice(bytemuck::cast_slice(&values));
            self.uploaded = Some(prior.clone());
        }
        let lambda = f64::from(self.opts.lambda);
        let (kind, lambda) = match self.opts.loss {
            DepthLossKind::Pearson => (DepthPriorLossKind::Pearson, lambda),
            DepthLossKind::PatchPearson => (
                DepthPriorLossKind::PatchPearson {
                    layout: patch_layout(self.seed, iteration),
                    global: PATCH_GLOBAL as f32,
                    local: PATCH_LOCAL as f32,
                },
                lambda,
            ),
            DepthLossKind::Aligned => {
                let (scale, offset) = prior.scale_offset;
                (
                    DepthPriorLossKind::Aligned { scale: scale as f32, offset: offset as f32 },
                    lambda * aligned_weight(iteration, self.iterations),
                )
            }
        };
        Ok(DepthPriorLossSettings {
            kind,
            disparity: self.opts.kind == PriorKind::Disparity,
            lambda: lambda as f32,
            accumulate_depth: false,
        })
    }

    /// Records the depth term of the frame whose expected depth and alpha are `depth`, `alpha`
    /// (`width × height`): its loss and the gradients in [`grad_depth`](Self::grad_depth),
    /// [`grad_alpha`](Self::grad_alpha), or, with `add_depth_gradient_to`, the depth gradient
    /// added to that buffer (which holds another term's gradient with respect to the same
    /// depth: a 2DGS step's surface losses) and `grad_depth` left alone.
    #[allow(clippy::too_many_arguments)]
    pub fn record<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        depth: &'a Buffer,
        alpha: &'a Buffer,
        width: u32,
        height: u32,
        settings: &DepthPriorLossSettings,
        add_depth_gradient_to: Option<&'a Buffer>,
    ) -> Result<()> {
        rec.copy(&self.staging, &self.prior_values, 4 * u64::from(width) * u64::from(height))?;
        let input = DepthPriorInput { depth, alpha, prior: &self.prior_values, width, height };
        let settings = DepthPriorLossSettings { accumulate_depth: add_depth_gradient_to.is_some(), ..*settings };
        let grad_depth = add_depth_gradient_to.unwrap_or(&self.grad_depth);
        self.loss.record(rec, input, &settings, &self.scratch, grad_depth, &self.grad_alpha, &self.out)
    }

    /// [lambda · L, L] of the last recording (the single-submission step reads it from its
    /// mapped readback).
    pub fn loss_buffer(&self) -> &Buffer {
        &self.out
    }

    /// The weighted depth loss of the recording once it has run (and the unweighted one in
    /// [`last_loss`](Self::last_loss)); an error if it is not finite.
    pub fn finish(&mut self, iteration: u32) -> Result<f32> {
        let v = self.out.download::<f32>(2)?;
        if !(v[0].is_finite() && v[1].is_finite()) {
            return Err(Error::InvalidArgument(format!(
                "iteration {iteration}: the depth loss is {} (the rendered depth holds NaN or Inf)",
                v[1]
            )));
        }
        self.last_loss = v[1];
        Ok(v[0])
    }
}
