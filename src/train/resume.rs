//! What a checkpoint must agree with to be resumed: the splat kind, the antialiased mode, the run's length, and the
//! dataset it was trained on (its training views' names and sizes, recorded by the trainer in
//! the checkpoint's `extra.dataset` since checkpoint version 3), plus a valid saved view order
//! and RNG state. Checked from the header alone, so the CLI can refuse a bad resume before it
//! touches the output folder.

use std::path::Path;

use serde_json::{json, Value};

use crate::dataset::Dataset;
use crate::error::{Error, Result};
use crate::scene::SplatKind;

use super::trainer::TrainConfig;

/// The `"kind"` a checkpoint records for `kind`.
pub fn kind_name(kind: SplatKind) -> &'static str {
    match kind {
        SplatKind::Gaussian3d => "3dgs",
        SplatKind::Surfel2d => "2dgs",
    }
}

/// The training views' identity, in the trainer's order (the indices of the saved view order):
/// `{"views": [{"name", "width", "height"}, ...], "source": path}` (`source` is informative).
pub fn dataset_identity(dataset: &Dataset) -> Value {
    let views: Vec<Value> = dataset
        .train_views()
        .map(|v| json!({ "name": v.name, "width": v.camera.width, "height": v.camera.height }))
        .collect();
    json!({ "views": views, "source": dataset.source.display().to_string() })
}

/// Feature distillation must be on or off as it was (`extra.features`), with a decoder exactly
/// when the checkpoint holds one, from the same rendered channels.
fn check_features(extra: &Value, config: &TrainConfig) -> std::result::Result<(), String> {
    let saved = extra.get("features");
    let decoder = extra.get("feature_decoder");
    match (saved, &config.features) {
        (None, None) => return Ok(()),
        (Some(_), None) => {
            return Err("the checkpoint was trained with features (--features DIR); resume it with --features".into())
        }
        (None, Some(_)) => {
            return Err("the checkpoint was trained without features; --features cannot be added on resume".into())
        }
        (Some(_), Some(_)) => {}
    }
    let want = config.features.as_ref().and_then(|f| f.decoder_channels);
    let have = decoder.map(|d| d.get("in_channels").and_then(Value::as_u64).unwrap_or(0));
    match (have, want) {
        (None, None) => Ok(()),
        (Some(c), None) => Err(format!(
            "the checkpoint holds a feature decoder from {c} channels; resume it with --feature-decoder {c}"
        )),
        (None, Some(_)) => Err("the checkpoint holds no feature decoder; resume it without --feature-decoder".into()),
        (Some(c), Some(w)) if c != u64::from(w) => {
            Err(format!("the checkpoint's feature decoder reads {c} rendered channels, --feature-decoder is {w}"))
        }
        _ => Ok(()),
    }
}

/// Identity training must be on or off as it was (`extra.identity`), with the same code width
/// `D` and, when `--num-classes` is given, the same `K` (a `K` from the masks is checked by the
/// trainer once it has read them).
fn check_identity(extra: &Value, config: &TrainConfig) -> std::result::Result<(), String> {
    let saved = extra.get("identity");
    let (saved, want) = match (saved, &config.identity) {
        (None, None) => return Ok(()),
        (Some(_), None) => {
            return Err("the checkpoint was trained with object masks (--objects DIR); resume it with --objects".into())
        }
        (None, Some(_)) => {
            return Err("the checkpoint was trained without object masks; --objects cannot be added on resume".into())
        }
        (Some(s), Some(w)) => (s, w),
    };
    let dim = saved.get("dim").and_then(Value::as_u64).unwrap_or(0);
    if dim != u64::from(want.dim) {
        return Err(format!("the checkpoint's identity codes are {dim} wide; resume it with --identity-dim {dim}"));
    }
    let classes = saved.get("classes").and_then(Value::as_u64).unwrap_or(0);
    match want.num_classes {
        Some(k) if u64::from(k) != classes => {
            Err(format!("the checkpoint's classifier has {classes} classes; resume it with --num-classes {classes}"))
        }
        _ => Ok(()),
    }
}

/// The state a resumed run continues with.
#[derive(Clone, Debug, PartialEq)]
pub struct ResumeState {
    /// The rest of the saved pass over the training views (indices into them).
    pub order: Vec<usize>,
    pub rng: u64,
    /// Remarks for the user (an older checkpoint without a dataset identity).
    pub notes: Vec<String>,
}

/// Checks that the checkpoint at `path` (its `step` and `extra`) can continue `config` on
/// `dataset`, and returns its saved view order and RNG state.
pub fn check_resume(
    path: &Path,
    step: u32,
    extra: &Value,
    dataset: &Dataset,
    config: &TrainConfig,
) -> Result<ResumeState> {
    let bad = |reason: String| Error::InvalidArgument(format!("--resume {}: {reason}", path.display()));
    let saved_kind = extra.get("kind").and_then(Value::as_str).unwrap_or("3dgs");
    if saved_kind != kind_name(config.mode) {
        return Err(bad(format!("the checkpoint holds a {saved_kind} scene; resume it with --mode {saved_kind}")));
    }
    let saved_antialiased = extra.get("antialiased").and_then(Value::as_bool).unwrap_or(false);
    if saved_antialiased != config.antialiased {
        return Err(bad(if saved_antialiased {
            "the checkpoint was trained with --antialiased; resume it with --antialiased".to_string()
        } else {
            "the checkpoint was trained without --antialiased; resume it without".to_string()
        }));
    }
    let saved_mcmc = extra.get("strategy").and_then(Value::as_str) == Some("mcmc");
    if saved_mcmc != config.mcmc.is_some() {
        return Err(bad(if saved_mcmc {
            "the checkpoint was trained with --strategy mcmc; resume it with --strategy mcmc".to_string()
        } else {
            "the checkpoint was trained with the default strategy; resume it without --strategy mcmc".to_string()
        }));
    }
    if step > config.iterations {
        return Err(bad(format!(
            "the checkpoint is at iteration {step}, past --iters {}: raise --iters to continue it",
            config.iterations
        )));
    }
    check_features(extra, config).map_err(bad)?;
    check_identity(extra, config).map_err(bad)?;
    let here: Vec<(&str, u32, u32)> =
        dataset.train_views().map(|v| (v.name.as_str(), v.camera.width, v.camera.height)).collect();
    let mut notes = Vec::new();
    match extra.get("dataset").and_then(|d| d.get("views")).and_then(Value::as_array) {
        None => notes.push(format!(
            "{}: an older checkpoint without the dataset's identity; cannot check that it was trained on {}",
            path.display(),
            dataset.source.display()
        )),
        Some(saved) => {
            let source = extra["dataset"].get("source").and_then(Value::as_str).unwrap_or("?");
            let different = |what: String| {
                bad(format!(
                    "it was trained on another dataset or at another --downscale ({what}; the checkpoint's dataset \
                     was {source})"
                ))
            };
            if saved.len() != here.len() {
                return Err(different(format!(
                    "{} training views there, {} in {}",
                    saved.len(),
                    here.len(),
                    dataset.source.display()
                )));
            }
            for (k, (s, h)) in saved.iter().zip(&here).enumerate() {
                let name = s.get("name").and_then(Value::as_str).unwrap_or("?");
                let size = |key: &str| s.get(key).and_then(Value::as_u64).unwrap_or(0);
                if name != h.0 {
                    return Err(different(format!("training view {k} is {name:?} there, {:?} here", h.0)));
                }
                if (size("width"), size("height")) != (u64::from(h.1), u64::from(h.2)) {
                    return Err(different(format!(
                        "view {name:?} is {}x{} there, {}x{} here",
                        size("width"),
                        size("height"),
                        h.1,
                        h.2
                    )));
                }
            }
        }
    }
    let order = match extra.get("order") {
        None => Vec::new(),
        Some(v) => {
            let list = v.as_array().ok_or_else(|| bad("the saved view order is not a list".into()))?;
            let mut seen = vec![false; here.len()];
            let mut order = Vec::with_capacity(list.len());
            for item in list {
                let k = item.as_u64().map(|k| k as usize).filter(|&k| k < here.len()).ok_or_else(|| {
                    bad(format!("the saved view order holds {item}, not a training view index (0..{})", here.len()))
                })?;
                if std::mem::replace(&mut seen[k], true) {
                    return Err(bad(format!("the saved view order names view {k} twice")));
                }
                order.push(k);
            }
            order
        }
    };
    let rng = match extra.get("rng") {
        None => config.seed,
        Some(v) => v.as_u64().ok_or_else(|| bad(format!("the saved RNG state {v} is not a 64-bit integer")))?,
    };
    Ok(ResumeState { order, rng, notes })
}
