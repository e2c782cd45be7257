//! Gaussian Grouping's identity training (TSGaussian / Gaussian Grouping): the run's options
//! ([`IdentityTraining`]), the per-view object masks, the identity codes' initial values and the
//! classifier file written beside each PLY.
//!
//! **Masks** (`--objects DIR`, the layout of DEVA's output as Gaussian Grouping's
//! `prepare_pseudo_label.sh` writes it, `<dataset>/object_mask`): one `<image stem>.png` per
//! training view, an 8-bit grey or 8-bit palette PNG whose value (the palette index, not its
//! colour) is the pixel's object id, 0 = background. A mask is at the training resolution or an
//! integer multiple `s` of it (the same `s` on both axes); a larger one is downscaled by nearest
//! neighbour, taking the **top-left** pixel of each `s × s` block. A missing mask, another PNG
//! format, a size that is no integer multiple, or an id ≥ `--num-classes` is an error naming the
//! file ([`load_object_masks`], which the CLI calls before it touches the output folder).
//!
//! **Classes**: `K = --num-classes`, else the largest id in any mask + 1, at least 2 (the loss
//! divides by `ln K`), at most 256.
//!
//! **Classifier file**: `point_cloud/iteration_<N>/classifier.npz` with `weight` (float32,
//! `(K, D)`: torch's `Conv2d(D, K, 1).weight[:, :, 0, 0]`) and `bias` (float32, `(K,)`); the
//! logits of a pixel are `W·E + b` for its rendered identity `E`. The checkpoint holds the
//! classifier and its Adam moments bit-exactly in its header.
//!
//! **Targets** (`--targets`, TSGaussian's target-specific training): see
//! [`IdentityTraining::targets`]; the masks' other ids become 0 here ([`load_object_masks`],
//! which also refuses a target that no mask holds), the images are changed by the trainer.

use std::path::{Path, PathBuf};

use crate::dataset::{Dataset, DatasetView};
use crate::error::{Error, Result};
use crate::io::{load_npz, save_npz_f32, NpyData};
use crate::kernels::{ClassifierParams, CLASSIFIER_LR, MAX_IDENTITY_CLASSES};
use crate::render::MAX_FEATURE_CHANNELS;
use crate::rng::SplitMix64;

/// The classifier's file name beside each saved PLY.
pub const CLASSIFIER_FILE: &str = "classifier.npz";
/// Gaussian Grouping's identity dimension (`num_objects` in its config: 16).
pub const DEFAULT_IDENTITY_DIM: u32 = 16;
/// The default mask folder inside a dataset.
pub const DEFAULT_OBJECTS_DIR: &str = "object_mask";
/// Target-specific training (`--targets`): semantic densification starts at this iteration
/// (`--semantic-densify-from`).
pub const DEFAULT_SEMANTIC_DENSIFY_FROM: u32 = 3000;
/// Target-specific training: a Gaussian is a target's when `max over targets of p(id)` is above
/// this (softmax of the classifier over its identity code), as Gaussian Grouping's selection.
pub const TARGET_PROBABILITY: f64 = 0.3;

/// Identity training options of a run ([`super::TrainConfig::identity`]).
#[derive(Clone, Debug, PartialEq)]
pub struct IdentityTraining {
    /// The folder of per-view object masks, `<image stem>.png`.
    pub dir: PathBuf,
    /// Width `D` of the per-Gaussian identity codes (`--identity-dim`, 16).
    pub dim: u32,
    /// `K` (`--num-classes`); `None`: the largest mask id + 1 (at least 2).
    pub num_classes: Option<u32>,
    /// Weight of the identity loss (`--lambda-identity`, 1).
    pub lambda: f32,
    /// Adam learning rate of the classifier (Gaussian Grouping's 5e-4,
    /// [`crate::kernels::CLASSIFIER_LR`]).
    pub classifier_lr: f32,
    /// The 3D consistency term every this many iterations (`--identity-3d-every`, 5; 0 = off).
    pub every_3d: u32,
    /// Its weight (`--lambda-identity-3d`, 2).
    pub lambda_3d: f32,
    /// Target-specific training (TSGaussian, `--targets`; empty = off): mask ids not listed
    /// become background 0 ([`apply_targets`]), the training images' non-target pixels become
    /// the background colour ([`background_non_targets`]), and from
    /// [`Self::semantic_densify_from`] densification only clones / splits Gaussians whose
    /// `max over targets of p(id)` is above [`TARGET_PROBABILITY`], pruning all the others.
    pub targets: Vec<u32>,
    /// The first iteration of semantic densification (`--semantic-densify-from`, 3000).
    pub semantic_densify_from: u32,
}

impl Default for IdentityTraining {
    fn default() -> Self {
        Self {
            dir: PathBuf::new(),
            dim: DEFAULT_IDENTITY_DIM,
            num_classes: None,
            lambda: 1.0,
            classifier_lr: CLASSIFIER_LR,
            every_3d: super::identity_3d::DEFAULT_EVERY_3D,
            lambda_3d: super::identity_3d::DEFAULT_LAMBDA_3D,
            targets: Vec::new(),
            semantic_densify_from: DEFAULT_SEMANTIC_DENSIFY_FROM,
        }
    }
}

impl IdentityTraining {
    /// The option checks that need no files.
    pub fn validate(&self) -> Result<()> {
        if !(self.lambda.is_finite() && self.lambda >= 0.0) {
            return Err(Error::InvalidArgument(format!(
                "--lambda-identity {}: must be a finite number ≥ 0",
                self.lambda
            )));
        }
        if !(self.lambda_3d.is_finite() && self.lambda_3d >= 0.0) {
            return Err(Error::InvalidArgument(format!(
                "--lambda-identity-3d {}: must be a finite number ≥ 0",
                self.lambda_3d
            )));
        }
        if !(self.classifier_lr.is_finite() && self.classifier_lr >= 0.0) {
            return Err(Error::InvalidArgument(format!(
                "identity classifier learning rate {}: must be a finite number ≥ 0",
                self.classifier_lr
            )));
        }
        if !(1..=MAX_FEATURE_CHANNELS).contains(&self.dim) {
            return Err(Error::InvalidArgument(format!(
                "--identity-dim {}: must be 1..={MAX_FEATURE_CHANNELS}",
                self.dim
            )));
        }
        if let Some(k) = self.num_classes {
            if !(2..=MAX_IDENTITY_CLASSES).contains(&k) {
                return Err(Error::InvalidArgument(format!("--num-classes {k}: must be 2..={MAX_IDENTITY_CLASSES}")));
            }
        }
        if self.targets.contains(&0) {
            return Err(Error::InvalidArgument(
                "--targets 0: id 0 is the background, not an object (list object ids ≥ 1)".into(),
            ));
        }
        if let (Some(k), Some(&t)) = (self.num_classes, self.targets.iter().max()) {
            if t >= k {
                return Err(Error::InvalidArgument(format!(
                    "--targets {t}: above --num-classes {k}, which allows ids 0..{}",
                    k - 1
                )));
            }
        }
        if !self.dir.is_dir() {
            return Err(Error::InvalidArgument(format!(
                "--objects {}: not a folder (it holds one <image stem>.png object mask per training view)",
                self.dir.display()
            )));
        }
        Ok(())
    }
}

/// One view's object ids at the training resolution, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct ObjectMask {
    pub width: u32,
    pub height: u32,
    pub ids: Vec<u32>,
}

/// Every training view's masks and the class count `K` of the run.
#[derive(Clone, Debug, PartialEq)]
pub struct ObjectMasks {
    pub masks: Vec<ObjectMask>,
    pub classes: u32,
}

/// The mask file of `view` in `dir`: `<image stem>.png`.
pub fn object_mask_path(dir: &Path, view: &DatasetView) -> PathBuf {
    let image = Path::new(&view.name);
    let mut name = image.file_stem().unwrap_or(image.as_os_str()).to_os_string();
    name.push(".png");
    dir.join(name)
}

/// Reads an 8-bit grey or palette PNG as its raw values (palette indices, not colours).
pub fn read_id_png(path: &Path) -> Result<(u32, u32, Vec<u8>)> {
    let bad = |reason: String| Error::Format { path: path.to_path_buf(), reason };
    let bytes = std::fs::read(path).map_err(|e| Error::Io { path: path.to_path_buf(), source: e })?;
    let mut decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    decoder.set_transformations(png::Transformations::IDENTITY);
    let mut reader = decoder.read_info().map_err(|e| bad(format!("not a readable PNG: {e}")))?;
    let (color, depth) = reader.output_color_type();
    if !matches!(color, png::ColorType::Grayscale | png::ColorType::Indexed) || depth != png::BitDepth::Eight {
        return Err(bad(format!(
            "an object mask must be an 8-bit grey or 8-bit palette PNG (value = object id), this one is {color:?} \
             at {depth:?}"
        )));
    }
    let size = reader.output_buffer_size().ok_or_else(|| bad("PNG too large".into()))?;
    let mut buf = vec![0u8; size];
    let info = reader.next_frame(&mut buf).map_err(|e| bad(format!("corrupt PNG: {e}")))?;
    let (w, h) = (info.width, info.height);
    let line = info.line_size;
    let mut out = Vec::with_capacity(w as usize * h as usize);
    for row in buf.chunks(line).take(h as usize) {
        out.extend_from_slice(&row[..w as usize]);
    }
    if out.len() != w as usize * h as usize {
        return Err(bad("truncated PNG".into()));
    }
    Ok((w, h, out))
}

/// One view's mask at `width × height` (the training resolution) from `path`.
fn load_mask(path: &Path, width: u32, height: u32) -> Result<ObjectMask> {
    let (w, h, raw) = read_id_png(path)?;
    let s = w / width.max(1);
    if s == 0 || w != s * width || h != s * height {
        return Err(Error::Format {
            path: path.to_path_buf(),
            reason: format!(
                "object mask of {w}×{h}, the view trains at {width}×{height}: the mask must be that size or an integer \
                 multiple of it"
            ),
        });
    }
    let mut ids = Vec::with_capacity(width as usize * height as usize);
    for y in 0..height as usize {
        let row = y * s as usize * w as usize;
        ids.extend((0..width as usize).map(|x| u32::from(raw[row + x * s as usize])));
    }
    Ok(ObjectMask { width, height, ids })
}

/// The mask of one `view` (training or held-out) in `dir` at the view's resolution
/// (`view.camera`'s size, downscaled as the module docs say), with the path it came from; a
/// missing file is an error naming it.
pub fn load_view_object_mask(dir: &Path, view: &DatasetView) -> Result<(ObjectMask, PathBuf)> {
    let path = object_mask_path(dir, view);
    if !path.is_file() {
        return Err(Error::InvalidArgument(format!(
            "{}: missing: the object mask of view {:?} (--objects {} holds one <image stem>.png per view)",
            path.display(),
            view.name,
            dir.display()
        )));
    }
    let mask = load_mask(&path, view.camera.width, view.camera.height)?;
    Ok((mask, path))
}

/// Every training view's mask, in the trainer's order, at the training resolution, and `K`:
/// the checks of the module docs, each error naming the file.
pub fn load_object_masks(options: &IdentityTraining, dataset: &Dataset) -> Result<ObjectMasks> {
    let dir = &options.dir;
    let mut masks = Vec::new();
    let mut largest: Option<(u32, PathBuf)> = None;
    let mut loaded = Vec::new();
    for view in dataset.train_views() {
        loaded.push(load_view_object_mask(dir, view)?);
    }
    if !options.targets.is_empty() {
        let views: Vec<&ObjectMask> = loaded.iter().map(|(m, _)| m).collect();
        check_targets_present(&options.targets, &views, dir)?;
        for (mask, _) in &mut loaded {
            apply_targets(&mut mask.ids, &options.targets);
        }
    }
    for (mask, path) in loaded {
        let top = mask.ids.iter().copied().max().unwrap_or(0);
        if largest.as_ref().is_none_or(|(l, _)| top > *l) {
            largest = Some((top, path.clone()));
        }
        masks.push(mask);
    }
    let (top, top_path) = largest.ok_or_else(|| Error::InvalidArgument("the dataset has no training views".into()))?;
    let classes = match options.num_classes {
        Some(k) if top >= k => {
            return Err(Error::Format {
                path: top_path,
                reason: format!("object id {top}, but --num-classes {k} allows ids 0..{}", k - 1),
            })
        }
        Some(k) => k,
        None => (top + 1).max(2),
    };
    Ok(ObjectMasks { masks, classes })
}

/// Target-specific training: every id of `ids` not in `targets` becomes background 0.
/// `--targets` against the masks they select from (training's views, or `eval`'s): none is the
/// background 0, and each occurs in some mask of `dir`; the error lists the ids present.
pub fn check_targets_present(targets: &[u32], masks: &[&ObjectMask], dir: &Path) -> Result<()> {
    if targets.contains(&0) {
        return Err(Error::InvalidArgument(
            "--targets 0: id 0 is the background, not an object (list object ids ≥ 1)".into(),
        ));
    }
    let mut present = std::collections::BTreeSet::new();
    for mask in masks {
        present.extend(mask.ids.iter().copied());
    }
    if let Some(t) = targets.iter().find(|t| !present.contains(t)) {
        return Err(Error::InvalidArgument(format!(
            "--targets {t}: no object mask in {} holds id {t} (ids present: {:?})",
            dir.display(),
            present
        )));
    }
    Ok(())
}

/// The pixels of `ids` whose id is one of `targets` (`eval --targets`'s selection).
pub fn target_pixels(ids: &[u32], targets: &[u32]) -> Vec<bool> {
    ids.iter().map(|id| targets.contains(id)).collect()
}

pub fn apply_targets(ids: &mut [u32], targets: &[u32]) {
    for id in ids {
        if !targets.contains(id) {
            *id = 0;
        }
    }
}

/// Target-specific training: the pixels of `rgb` (interleaved RGB) whose id in `ids` (after
/// [`apply_targets`]) is 0 become `background`; target pixels are left as they are.
pub fn background_non_targets(rgb: &mut [f32], ids: &[u32], background: [f32; 3]) -> Result<()> {
    if rgb.len() != 3 * ids.len() {
        return Err(Error::InvalidArgument(format!(
            "target-specific image: {} colour values for {} mask pixels",
            rgb.len(),
            ids.len()
        )));
    }
    for (px, &id) in rgb.chunks_exact_mut(3).zip(ids) {
        if id == 0 {
            px.copy_from_slice(&background);
        }
    }
    Ok(())
}

/// Gaussian Grouping's initial identity codes: `(U(0, 1) − 0.5) / 0.28209` per value (its
/// `RGB2SH` of a uniform random colour), `n × dim`, from `seed` (splitmix64).
pub fn initial_identity(n: usize, dim: u32, seed: u64) -> Vec<f32> {
    let mut rng = SplitMix64(seed);
    (0..n * dim as usize).map(|_| ((rng.next_f64() - 0.5) / 0.28209479177387814) as f32).collect()
}

/// Writes `classifier` as `classifier.npz` (`weight (K, D)`, `bias (K,)`, float32), atomically.
pub fn save_classifier(path: impl AsRef<Path>, classifier: &ClassifierParams) -> Result<()> {
    let (d, k) = (classifier.in_channels as usize, classifier.out_channels as usize);
    save_npz_f32(path, &[("weight", &[k, d], &classifier.weight), ("bias", &[k], &classifier.bias)])
}

/// Reads a classifier written by [`save_classifier`] (or by PyTorch as `weight (K, D)` or
/// `(K, D, 1, 1)` and `bias (K,)`, float32).
pub fn load_classifier(path: impl AsRef<Path>) -> Result<ClassifierParams> {
    let path = path.as_ref();
    let bad = |reason: String| Error::Format { path: path.to_path_buf(), reason };
    let npz = load_npz(path)?;
    let weight = npz.get("weight").ok_or_else(|| bad("no `weight` array".into()))?;
    let bias = npz.get("bias").ok_or_else(|| bad("no `bias` array".into()))?;
    let (k, d) = match weight.shape.as_slice() {
        [k, d] | [k, d, 1, 1] => (*k, *d),
        s => return Err(bad(format!("weight of shape {s:?}; (K, D) expected"))),
    };
    if bias.shape != [k] {
        return Err(bad(format!("bias of shape {:?}; ({k},) expected for a weight of {k} rows", bias.shape)));
    }
    let (NpyData::F32(w), NpyData::F32(b)) = (&weight.data, &bias.data) else {
        return Err(bad("weight and bias must be float32".into()));
    };
    if let Some(v) = w.iter().chain(b).find(|v| !v.is_finite()) {
        return Err(bad(format!("classifier value {v} is not finite")));
    }
    let too_big = |_| bad(format!("classifier of shape ({k}, {d}) is too large"));
    let (d, k) = (u32::try_from(d).map_err(too_big)?, u32::try_from(k).map_err(too_big)?);
    if !(2..=MAX_IDENTITY_CLASSES).contains(&k) || d == 0 {
        return Err(bad(format!("classifier {d} → {k}: K must be 2..={MAX_IDENTITY_CLASSES}, D ≥ 1")));
    }
    Ok(ClassifierParams { in_channels: d, out_channels: k, weight: w.clone(), bias: b.clone() })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn initial_codes_are_seeded_and_in_range() {
        let a = initial_identity(100, 16, 7);
        assert_eq!(a, initial_identity(100, 16, 7));
        assert_ne!(a, initial_identity(100, 16, 8));
        let bound = 0.5 / 0.28209479177387814;
        assert!(a.iter().all(|v| v.abs() <= bound as f32), "outside ±{bound}");
        let mean = a.iter().sum::<f32>() / a.len() as f32;
        assert!(mean.abs() < 0.1, "mean {mean}");
    }

    #[test]
    fn classifier_round_trips_bit_exactly() {
        let dir = std::env::temp_dir().join(format!("vksplat-classifier-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("tmp");
        let path = dir.join(CLASSIFIER_FILE);
        let c = ClassifierParams::kaiming_uniform(5, 3, 11).expect("params");
        save_classifier(&path, &c).expect("save");
        assert_eq!(load_classifier(&path).expect("load"), c);
        std::fs::write(&path, b"not a zip").expect("write");
        let e = load_classifier(&path).expect_err("garbage");
        assert!(e.to_string().contains("classifier.npz"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
