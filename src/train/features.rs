//! Feature distillation in training (Feature 3DGS): the run's options ([`FeatureTraining`]),
//! the per-view feature targets (`DIR/<image stem>.npy`, `(C, h, w)` float32 or float16 at any
//! resolution, [`crate::io::feature_npy_path`]) and the decoder file written beside each PLY.
//!
//! Targets are checked twice: [`check_feature_targets`] reads only the headers and file sizes
//! (every training view has a file, the shapes are `(C, h, w)` with one `C` for all views), so
//! the CLI refuses a bad folder before it touches the output folder; the trainer then reads
//! every file whole ([`load_feature_targets`]: also a non-finite value is an error naming the
//! file and the element) before the first step, and keeps them on the GPU for the run.
//!
//! **Decoder file** (`--feature-decoder C`): `point_cloud/iteration_<N>/feature_decoder.npy`,
//! float32, shape `(K, C + 1)` for a decoder from the `C` rendered channels to the targets' `K`:
//! row `k` is `[W[k, 0] … W[k, C−1], b[k]]`, so `W = a[:, :C]` (torch's
//! `Conv2d(C, K, 1).weight[:, :, 0, 0]`) and `b = a[:, C]`; decoded features are
//! `F_out[k] = Σ_c W[k, c]·F[c] + b[k]` per pixel. The checkpoint holds the decoder and its
//! Adam moments (bit-exact) in its header, so a resumed run continues it exactly.

use std::path::{Path, PathBuf};

use serde_json::{json, Value};

use crate::dataset::Dataset;
use crate::error::{Error, Result};
use crate::io::{feature_npy_path, load_feature_npy, read_feature_npy_info, save_npy_f32, FeatureMap};
use crate::kernels::{FeatureDecoderParams, FeatureLossKind};
use crate::render::MAX_FEATURE_CHANNELS;

/// The decoder's file name beside each saved PLY.
pub const FEATURE_DECODER_FILE: &str = "feature_decoder.npy";

/// Feature distillation options of a training run ([`super::TrainConfig::features`]).
#[derive(Clone, Debug, PartialEq)]
pub struct FeatureTraining {
    /// The folder of per-view targets: `<image stem>.npy` for every training view.
    pub dir: PathBuf,
    /// `l1` (Feature 3DGS) or `cosine`.
    pub loss: FeatureLossKind,
    /// Weight of the feature loss beside the photometric loss (≥ 0; Feature 3DGS: 1).
    pub lambda: f32,
    /// Feature 3DGS's speed-up mode: render this many channels and train a 1×1 decoder to the
    /// targets' channel count (lr [`crate::kernels::DECODER_LR`]). `None`: render the targets'
    /// channels directly.
    pub decoder_channels: Option<u32>,
}

impl Default for FeatureTraining {
    fn default() -> Self {
        Self { dir: PathBuf::new(), loss: FeatureLossKind::L1, lambda: 1.0, decoder_channels: None }
    }
}

impl FeatureTraining {
    /// The option checks that need no files.
    pub fn validate(&self) -> Result<()> {
        if !(self.lambda.is_finite() && self.lambda >= 0.0) {
            return Err(Error::InvalidArgument(format!(
                "--lambda-feature {}: must be a finite number ≥ 0",
                self.lambda
            )));
        }
        if let Some(c) = self.decoder_channels {
            if !(1..=MAX_FEATURE_CHANNELS).contains(&c) {
                return Err(Error::InvalidArgument(format!(
                    "--feature-decoder {c}: the rendered channels must be 1..={MAX_FEATURE_CHANNELS}"
                )));
            }
        }
        if !self.dir.is_dir() {
            return Err(Error::InvalidArgument(format!(
                "--features {}: not a folder (it holds one <image stem>.npy per training view)",
                self.dir.display()
            )));
        }
        Ok(())
    }

    /// Channels the scene's `features` attribute has (and each frame renders) for targets of
    /// `target_channels`.
    pub fn rendered_channels(&self, target_channels: u32) -> u32 {
        self.decoder_channels.unwrap_or(target_channels)
    }
}

/// The feature file of every training view of `dataset`, in the trainer's order.
pub fn feature_target_paths(dir: &Path, dataset: &Dataset) -> Vec<PathBuf> {
    dataset.train_views().map(|v| feature_npy_path(dir, Path::new(&v.name))).collect()
}

/// Every training view's target header: the file exists, is a `(C, h, w)` float32/float16
/// `.npy` of the right size, and `C` is the same for all. Returns `C`. The values are not read
/// (see [`load_feature_targets`]).
pub fn check_feature_targets(dir: &Path, dataset: &Dataset) -> Result<u32> {
    let mut channels: Option<(u32, PathBuf)> = None;
    for (view, path) in dataset.train_views().zip(feature_target_paths(dir, dataset)) {
        if !path.is_file() {
            return Err(Error::InvalidArgument(format!(
                "{}: missing: the feature target of training view {:?} (--features {} holds one <image stem>.npy per \
                 training view)",
                path.display(),
                view.name,
                dir.display()
            )));
        }
        let info = read_feature_npy_info(&path)?;
        check_channels(&mut channels, info.channels, &path)?;
    }
    channels.map(|(c, _)| c).ok_or_else(|| Error::InvalidArgument("the dataset has no training views".into()))
}

fn check_channels(first: &mut Option<(u32, PathBuf)>, c: u32, path: &Path) -> Result<()> {
    match first {
        None => *first = Some((c, path.to_path_buf())),
        Some((c0, p0)) if *c0 != c => {
            return Err(Error::Format {
                path: path.to_path_buf(),
                reason: format!(
                    "feature map of {c} channels, but {} has {c0}: every view needs the same C",
                    p0.display()
                ),
            })
        }
        _ => {}
    }
    Ok(())
}

/// Reads every training view's target whole (the checks of [`check_feature_targets`], and
/// every value finite), in the trainer's order.
pub fn load_feature_targets(dir: &Path, dataset: &Dataset) -> Result<Vec<FeatureMap>> {
    check_feature_targets(dir, dataset)?;
    let mut first = None;
    let mut maps = Vec::new();
    for path in feature_target_paths(dir, dataset) {
        let map = load_feature_npy(&path)?;
        check_channels(&mut first, map.channels, &path)?;
        maps.push(map);
    }
    Ok(maps)
}

/// Writes `decoder` as the `(K, C + 1)` float32 `.npy` of the module docs, atomically.
pub fn save_feature_decoder(path: impl AsRef<Path>, decoder: &FeatureDecoderParams) -> Result<()> {
    let (c, k) = (decoder.in_channels as usize, decoder.out_channels as usize);
    let mut rows = Vec::with_capacity(k * (c + 1));
    for r in 0..k {
        rows.extend_from_slice(&decoder.weight[r * c..(r + 1) * c]);
        rows.push(decoder.bias[r]);
    }
    save_npy_f32(path, &[k, c + 1], &rows)
}

/// Reads a decoder written by [`save_feature_decoder`].
pub fn load_feature_decoder(path: impl AsRef<Path>) -> Result<FeatureDecoderParams> {
    let path = path.as_ref();
    let bad = |reason: String| Error::Format { path: path.to_path_buf(), reason };
    let bytes = std::fs::read(path).map_err(|e| Error::Io { path: path.to_path_buf(), source: e })?;
    let array = crate::io::npz::parse_npy(&bytes).map_err(bad)?;
    let &[k, c1] = array.shape.as_slice() else {
        return Err(bad(format!("decoder of shape {:?}; (K, C + 1) expected", array.shape)));
    };
    let crate::io::NpyData::F32(values) = &array.data else {
        return Err(bad("decoder values are not float32".into()));
    };
    if k == 0 || c1 < 2 {
        return Err(bad(format!("decoder of shape ({k}, {c1}); (K, C + 1) with K, C ≥ 1 expected")));
    }
    if let Some(v) = values.iter().find(|v| !v.is_finite()) {
        return Err(bad(format!("decoder value {v} is not finite")));
    }
    let c = c1 - 1;
    let (mut weight, mut bias) = (Vec::with_capacity(k * c), Vec::with_capacity(k));
    for row in values.chunks_exact(c1) {
        weight.extend_from_slice(&row[..c]);
        bias.push(row[c]);
    }
    let too_big = |_| bad(format!("decoder of shape ({k}, {c1}) is too large"));
    let (c, k) = (u32::try_from(c).map_err(too_big)?, u32::try_from(k).map_err(too_big)?);
    Ok(FeatureDecoderParams { in_channels: c, out_channels: k, weight, bias })
}

/// The decoder and both Adam moments for a checkpoint header: `{in_channels, out_channels,
/// params, exp_avg, exp_avg_sq}`, each array the f32 bit patterns (exact through JSON).
pub fn decoder_state_json(params: &FeatureDecoderParams, exp_avg: &[f32], exp_avg_sq: &[f32]) -> Value {
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<u32>>();
    json!({
        "in_channels": params.in_channels,
        "out_channels": params.out_channels,
        "params": bits(&params.flat()),
        "exp_avg": bits(exp_avg),
        "exp_avg_sq": bits(exp_avg_sq),
    })
}

/// A decoder and its moments from [`decoder_state_json`] (`what` names the file in errors).
pub fn decoder_state_from_json(what: &Path, v: &Value) -> Result<(FeatureDecoderParams, Vec<f32>, Vec<f32>)> {
    let bad = |reason: String| Error::Format { path: what.to_path_buf(), reason: format!("feature decoder: {reason}") };
    let dim = |k: &str| {
        v.get(k).and_then(Value::as_u64).and_then(|x| u32::try_from(x).ok()).ok_or_else(|| bad(format!("no {k}")))
    };
    let (c, k) = (dim("in_channels")?, dim("out_channels")?);
    let n = (c as usize + 1) * k as usize;
    let floats = |key: &str| -> Result<Vec<f32>> {
        let list = v.get(key).and_then(Value::as_array).ok_or_else(|| bad(format!("no {key}")))?;
        if list.len() != n {
            return Err(bad(format!("{key} holds {} values, a {c}→{k} decoder has {n}", list.len())));
        }
        list.iter()
            .map(|x| {
                x.as_u64()
                    .and_then(|b| u32::try_from(b).ok())
                    .map(f32::from_bits)
                    .filter(|f| f.is_finite())
                    .ok_or_else(|| bad(format!("{key}: {x} is not the bit pattern of a finite f32")))
            })
            .collect()
    };
    let params = FeatureDecoderParams::from_flat(c, k, &floats("params")?)?;
    let (m, s) = (floats("exp_avg")?, floats("exp_avg_sq")?);
    if let Some(x) = s.iter().find(|x| **x < 0.0) {
        return Err(bad(format!("negative second moment {x}")));
    }
    Ok((params, m, s))
}
