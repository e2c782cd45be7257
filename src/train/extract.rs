//! Object extraction from a scene trained with identity codes (`vksplat extract`, Gaussian
//! Grouping's object selection and removal): a Gaussian is **selected** when
//! `p(ids) = Σ_{i ∈ ids} softmax(W·e + b)_i > threshold` for its identity code `e` (host, f64:
//! one pass over the scene); `--remove` keeps the complement instead.
//!
//! `--hull` (Gaussian Grouping's object removal also takes what lies inside the object) adds
//! every Gaussian whose centre is inside the **26-DOP** of the selected centres: their extent
//! along the 13 directions of the axes, the face diagonals and the body diagonals (in f64).
//! That polytope contains their convex hull, so every Gaussian inside the hull is taken; it is
//! no quickhull, and may also take a few just outside the hull in the DOP's corners (over-
//! removal rather than a leftover inside the object).

use crate::attributes::IDENTITY;
use crate::error::{Error, Result};
use crate::kernels::ClassifierParams;
use crate::reference::identity_consistency::classify;
use crate::scene::GaussianScene;

/// Gaussian Grouping's selection threshold.
pub const DEFAULT_EXTRACT_THRESHOLD: f32 = 0.3;

/// What to extract.
#[derive(Clone, Debug, PartialEq)]
pub struct ExtractOptions {
    /// Object ids, each below the classifier's `K`, at least one.
    pub ids: Vec<u32>,
    /// Selected when `p(ids) > threshold` (in `[0, 1)`).
    pub threshold: f32,
    /// Keep the Gaussians that are **not** selected.
    pub remove: bool,
    /// Also select the Gaussians inside the selection's 26-DOP (module docs).
    pub hull: bool,
}

/// The 13 directions of the 26-DOP.
const DOP_DIRECTIONS: [[f64; 3]; 13] = [
    [1.0, 0.0, 0.0],
    [0.0, 1.0, 0.0],
    [0.0, 0.0, 1.0],
    [1.0, 1.0, 0.0],
    [1.0, -1.0, 0.0],
    [1.0, 0.0, 1.0],
    [1.0, 0.0, -1.0],
    [0.0, 1.0, 1.0],
    [0.0, 1.0, -1.0],
    [1.0, 1.0, 1.0],
    [1.0, 1.0, -1.0],
    [1.0, -1.0, 1.0],
    [-1.0, 1.0, 1.0],
];

/// Which of `points` lie inside (or on) the 26-DOP of `selected` (non-empty).
pub fn inside_dop(points: &[[f32; 3]], selected: &[usize]) -> Vec<bool> {
    let dot = |p: &[f32; 3], d: &[f64; 3]| (0..3).map(|i| f64::from(p[i]) * d[i]).sum::<f64>();
    let bounds: Vec<(f64, f64)> = DOP_DIRECTIONS
        .iter()
        .map(|d| {
            selected.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &i| {
                let v = dot(&points[i], d);
                (lo.min(v), hi.max(v))
            })
        })
        .collect();
    points
        .iter()
        .map(|p| DOP_DIRECTIONS.iter().zip(&bounds).all(|(d, &(lo, hi))| (lo..=hi).contains(&dot(p, d))))
        .collect()
}

/// `p(ids)` of every Gaussian of `scene` (which must have identity codes as wide as the
/// classifier reads).
pub fn object_probabilities(scene: &GaussianScene, classifier: &ClassifierParams, ids: &[u32]) -> Result<Vec<f64>> {
    let codes = scene.extra.iter().find(|a| a.spec.name == IDENTITY).ok_or_else(|| {
        Error::InvalidArgument("the scene has no identity codes (obj_dc_* properties): train with --objects".into())
    })?;
    probabilities_with(&codes.values, codes.spec.width, classifier, ids, |p| ids.iter().map(|&i| p[i as usize]).sum())
}

/// `max over ids of p(id)` of every Gaussian of the identity `codes` (`[N × dim]`): the test of
/// target-specific training's semantic densification (`IdentityTraining::targets`), on the host
/// in f64 like [`object_probabilities`].
pub fn target_probabilities(codes: &[f32], dim: u32, classifier: &ClassifierParams, ids: &[u32]) -> Result<Vec<f64>> {
    probabilities_with(codes, dim, classifier, ids, |p| {
        ids.iter().map(|&i| p[i as usize]).fold(f64::NEG_INFINITY, f64::max)
    })
}

/// `combine(softmax(W·e + b))` per code `e` of `codes` (`[N × dim]`), after checking the widths
/// and that every id of `ids` is below `K`.
fn probabilities_with(
    codes: &[f32],
    dim: u32,
    classifier: &ClassifierParams,
    ids: &[u32],
    combine: impl Fn(&[f64]) -> f64,
) -> Result<Vec<f64>> {
    if dim != classifier.in_channels {
        return Err(Error::InvalidArgument(format!(
            "the scene's identity codes are {dim} wide, the classifier reads {}",
            classifier.in_channels
        )));
    }
    if dim == 0 || !codes.len().is_multiple_of(dim as usize) {
        return Err(Error::InvalidArgument(format!("{} identity values are no whole codes of {dim}", codes.len())));
    }
    if let Some(id) = ids.iter().find(|&&i| i >= classifier.out_channels) {
        return Err(Error::InvalidArgument(format!(
            "--ids: object id {id}, the classifier knows ids 0..{}",
            classifier.out_channels - 1
        )));
    }
    let w: Vec<f64> = classifier.weight.iter().map(|&v| f64::from(v)).collect();
    let b: Vec<f64> = classifier.bias.iter().map(|&v| f64::from(v)).collect();
    Ok(codes
        .chunks_exact(dim as usize)
        .map(|e| {
            let e: Vec<f64> = e.iter().map(|&v| f64::from(v)).collect();
            combine(&classify(&w, &b, &e))
        })
        .collect())
}

/// The indices of the Gaussians `options` keeps, ascending; an empty result is an error.
pub fn extract_indices(
    scene: &GaussianScene,
    classifier: &ClassifierParams,
    options: &ExtractOptions,
) -> Result<Vec<usize>> {
    if options.ids.is_empty() {
        return Err(Error::InvalidArgument("--ids: give at least one object id".into()));
    }
    if !(options.threshold.is_finite() && (0.0..1.0).contains(&options.threshold)) {
        return Err(Error::InvalidArgument(format!("--threshold {}: must be in [0, 1)", options.threshold)));
    }
    let p = object_probabilities(scene, classifier, &options.ids)?;
    let t = f64::from(options.threshold);
    let mut selected: Vec<bool> = p.iter().map(|&v| v > t).collect();
    if options.hull {
        let chosen: Vec<usize> = (0..p.len()).filter(|&i| selected[i]).collect();
        if !chosen.is_empty() {
            for (s, inside) in selected.iter_mut().zip(inside_dop(&scene.means, &chosen)) {
                *s |= inside;
            }
        }
    }
    let keep: Vec<usize> = (0..p.len()).filter(|&i| selected[i] != options.remove).collect();
    if keep.is_empty() {
        let best = p.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        return Err(Error::InvalidArgument(if options.remove {
            format!("removing ids {:?} at threshold {t} leaves no Gaussian (all {} selected)", options.ids, p.len())
        } else {
            format!(
                "no Gaussian has p(ids {:?}) > {t} (the largest is {best:.4} among {}): nothing to extract",
                options.ids,
                p.len()
            )
        }));
    }
    Ok(keep)
}

/// The extracted scene.
pub fn extract(
    scene: &GaussianScene,
    classifier: &ClassifierParams,
    options: &ExtractOptions,
) -> Result<GaussianScene> {
    Ok(scene.select(&extract_indices(scene, classifier, options)?))
}
