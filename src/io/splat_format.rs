//! The antimatter15 `.splat` web format: no header, 32 bytes per splat, little-endian:
//! position 3×f32, scale 3×f32 (linear, `exp` of the log-scale), colour RGBA u8 (RGB =
//! `0.5 + C0·dc` clamped to [0, 1], A = `sigmoid(opacity)`), rotation 4×u8 = the normalised
//! quaternion (w, x, y, z) as `q·128 + 128` clamped to [0, 255].
//!
//! What does not survive: SH beyond the DC term (the format has none), colours outside [0, 1],
//! extra attributes. Values are rounded to the nearest byte (antimatter15's `convert.py`
//! truncates; rounding keeps decode → encode close to the bytes). Decoding keeps the
//! quaternion as stored, `(b − 128)/128`, not renormalised (the renderer normalises); encoding
//! normalises, so a rotation byte can move by one on a round trip, and a scale float by an ulp
//! or two (ln, exp). A file has no header: a cut at a record boundary cannot be detected.
//!
//! A file of 0 bytes (no splats) is refused, as is saving an empty scene (same as the PLY
//! saver: an empty scene is almost certainly a mistake).

use std::io::Write;
use std::path::Path;

use super::ply::OPACITY_LOGIT_CLAMP;
use super::{format_err, io_err, write_atomic};
use crate::error::{Error, Result};
use crate::scene::{GaussianScene, SplatKind};

/// Bytes per splat.
pub const SPLAT_RECORD_BYTES: usize = 32;
/// The SH DC basis constant (colour = 0.5 + C0 · dc).
pub const SH_C0: f32 = 0.282_094_8;

/// A decoded `.splat`: the scene (SH degree 0) and non-fatal remarks.
#[derive(Clone, Debug, PartialEq)]
pub struct LoadedSplat {
    pub scene: GaussianScene,
    pub warnings: Vec<String>,
}

/// Reads a `.splat` file (see the module doc). Errors name the file: a length that is not a
/// multiple of 32, an empty file, a non-finite position, a non-positive or non-finite scale.
pub fn load_splat(path: impl AsRef<Path>) -> Result<LoadedSplat> {
    let path = path.as_ref();
    if path.is_dir() {
        return Err(format_err(path, "is a folder, not a .splat file"));
    }
    let bytes = std::fs::read(path).map_err(|e| io_err(path, e))?;
    decode_splat(path, &bytes)
}

/// Decodes `.splat` bytes; `path` only names the file in errors.
pub fn decode_splat(path: &Path, bytes: &[u8]) -> Result<LoadedSplat> {
    if bytes.is_empty() {
        return Err(format_err(path, "not a .splat file: the file is empty (no splats)"));
    }
    if !bytes.len().is_multiple_of(SPLAT_RECORD_BYTES) {
        return Err(format_err(
            path,
            format!(
                "not a .splat file: {} bytes is not a multiple of {SPLAT_RECORD_BYTES} (truncated or another format)",
                bytes.len()
            ),
        ));
    }
    let n = bytes.len() / SPLAT_RECORD_BYTES;
    let mut scene = GaussianScene {
        means: Vec::with_capacity(n),
        log_scales: Vec::with_capacity(n),
        quats: Vec::with_capacity(n),
        opacity_logits: Vec::with_capacity(n),
        sh_degree: 0,
        sh: Vec::with_capacity(n * 3),
        extra: Vec::new(),
    };
    let mut clamped = 0usize;
    for (i, r) in bytes.chunks_exact(SPLAT_RECORD_BYTES).enumerate() {
        let f = |k: usize| f32::from_le_bytes([r[4 * k], r[4 * k + 1], r[4 * k + 2], r[4 * k + 3]]);
        let mean = [f(0), f(1), f(2)];
        if mean.iter().any(|v| !v.is_finite()) {
            return Err(format_err(path, format!("splat {i}: position {mean:?} is not finite")));
        }
        let scale = [f(3), f(4), f(5)];
        if scale.iter().any(|&s| !(s.is_finite() && s > 0.0)) {
            return Err(format_err(path, format!("splat {i}: scale {scale:?} must be finite and positive")));
        }
        scene.means.push(mean);
        scene.log_scales.push(scale.map(|s| (s as f64).ln() as f32));
        for &c in &r[24..27] {
            scene.sh.push((c as f32 / 255.0 - 0.5) / SH_C0);
        }
        let a = r[27] as f32 / 255.0;
        let logit = (a / (1.0 - a)).ln();
        if !logit.is_finite() {
            clamped += 1;
        }
        scene.opacity_logits.push(logit.clamp(-OPACITY_LOGIT_CLAMP, OPACITY_LOGIT_CLAMP));
        scene.quats.push([0, 1, 2, 3].map(|k| (r[28 + k] as f32 - 128.0) / 128.0));
    }
    let mut warnings = Vec::new();
    if clamped > 0 {
        warnings.push(format!(
            "{clamped} splats have alpha 0 or 255 (opacity logit ±inf); clamped to ±{OPACITY_LOGIT_CLAMP}"
        ));
    }
    Ok(LoadedSplat { scene, warnings })
}

fn to_u8(x: f32) -> u8 {
    // NaN is refused before; clamp then round to nearest.
    x.round().clamp(0.0, 255.0) as u8
}

/// Encodes `scene` as `.splat` bytes. Refuses a surfel scene (`kind`), an empty or inconsistent
/// scene and non-finite values; SH beyond DC and extra attributes are dropped (the caller
/// says so: [`splat_dropped`]).
pub fn encode_splat(scene: &GaussianScene, kind: SplatKind) -> Result<Vec<u8>> {
    check_encodable(scene, kind, ".splat")?;
    let n = scene.len();
    let coeffs = scene.coeffs();
    let mut out = Vec::with_capacity(n * SPLAT_RECORD_BYTES);
    for i in 0..n {
        for v in scene.means[i] {
            out.extend_from_slice(&v.to_le_bytes());
        }
        for l in scene.log_scales[i] {
            out.extend_from_slice(&((l as f64).exp() as f32).to_le_bytes());
        }
        let dc = &scene.sh[i * coeffs * 3..i * coeffs * 3 + 3];
        for &d in dc {
            out.push(to_u8((0.5 + SH_C0 * d) * 255.0));
        }
        let alpha = 1.0 / (1.0 + (-scene.opacity_logits[i]).exp());
        out.push(to_u8(alpha * 255.0));
        let q = scene.quats[i];
        let norm = q.iter().map(|v| v * v).sum::<f32>().sqrt();
        for v in q {
            out.push(to_u8(v / norm * 128.0 + 128.0));
        }
    }
    Ok(out)
}

/// What encoding `scene` as `.splat` drops, as notes for the user (empty: nothing).
pub fn splat_dropped(scene: &GaussianScene) -> Vec<String> {
    let mut notes = Vec::new();
    if scene.sh_degree > 0 {
        notes.push(format!(".splat holds colour only: SH degree {} dropped to 0", scene.sh_degree));
    }
    notes.extend(dropped_extras(scene, ".splat"));
    notes
}

pub(crate) fn dropped_extras(scene: &GaussianScene, format: &str) -> Option<String> {
    (!scene.extra.is_empty()).then(|| {
        let names: Vec<&str> = scene.extra.iter().map(|a| a.spec.name.as_str()).collect();
        format!("{format} has no extra attributes: dropped {}", names.join(", "))
    })
}

/// The checks every lossy 3DGS format's encoder shares: a 3DGS scene, consistent, not empty,
/// finite core values, quaternions of non-zero length.
pub(crate) fn check_encodable(scene: &GaussianScene, kind: SplatKind, format: &str) -> Result<()> {
    if kind == SplatKind::Surfel2d {
        return Err(Error::InvalidArgument(format!(
            "{format} holds 3D Gaussians; a 2DGS (surfel) scene cannot be written to it (write a .ply)"
        )));
    }
    scene.validate()?;
    if scene.is_empty() {
        return Err(Error::InvalidArgument(format!("{format}: the scene is empty (nothing to write)")));
    }
    let coeffs = scene.coeffs();
    for i in 0..scene.len() {
        let q = scene.quats[i];
        let finite = scene.means[i].iter().chain(&scene.log_scales[i]).chain(&q).all(|v| v.is_finite())
            && !scene.opacity_logits[i].is_nan()
            && scene.sh[i * coeffs * 3..(i + 1) * coeffs * 3].iter().all(|v| v.is_finite());
        if !finite {
            return Err(Error::InvalidArgument(format!("{format}: Gaussian {i} has a non-finite value")));
        }
        if q.iter().map(|v| v * v).sum::<f32>() == 0.0 {
            return Err(Error::InvalidArgument(format!("{format}: Gaussian {i} has a zero quaternion")));
        }
    }
    Ok(())
}

/// Writes `scene` as a `.splat` file, atomically (see [`encode_splat`]).
pub fn save_splat(path: impl AsRef<Path>, scene: &GaussianScene, kind: SplatKind) -> Result<()> {
    let bytes = encode_splat(scene, kind)?;
    write_atomic(path.as_ref(), |w| w.write_all(&bytes))
}
