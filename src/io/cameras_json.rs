//! `cameras.json` as the original 3DGS trainer writes it: a JSON list of
//! `{id, img_name, width, height, position: [3], rotation: [[3]; 3], fy, fx}`, where
//! `position` is the camera centre C in world space and `rotation` the 3×3 camera-to-world
//! rotation R given row by row (OpenCV axes). The principal point is the image centre.
//! `load_cameras_json` turns each entry into a `Camera` with world_to_camera = [Rᵀ | −Rᵀ·C];
//! `save_cameras_json` writes the same shape back, atomically.
//!
//! Cameras other than pinholes add two keys the original trainer does not write (readers that
//! look fields up by name ignore them): `camera_model`, `"ORTHOGRAPHIC"` (fx, fy in pixels per
//! world unit) or `"OPENCV_FISHEYE"` (Kannala–Brandt, COLMAP's name), and for a fisheye
//! `distortion`, `[k1, k2, k3, k4]`. An entry without `camera_model` (or with `"PINHOLE"`) is
//! a pinhole.

use std::io::Write;
use std::path::Path;

use glam::{Mat4, Vec4};
use serde::de::DeserializeOwned;
use serde::Serialize;

use super::{format_err, io_err, write_atomic};
use crate::camera::{Camera, CameraModel};
use crate::error::{Error, Result};

/// A camera with the trainer's id and image name.
#[derive(Clone, Debug, PartialEq)]
pub struct NamedCamera {
    pub id: u64,
    pub name: String,
    pub camera: Camera,
}

/// Largest |RᵀR − I| entry accepted for `rotation`.
const ORTHO_TOLERANCE: f64 = 1e-3;

/// One entry on disk, fields in the order the trainer writes them.
#[derive(Serialize)]
struct Entry {
    id: u64,
    img_name: String,
    width: i64,
    height: i64,
    position: [f64; 3],
    rotation: [[f64; 3]; 3],
    fy: f64,
    fx: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    camera_model: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    distortion: Option<[f64; 4]>,
}

/// The projection an entry names, or why it cannot be read.
fn entry_model(e: &Entry) -> std::result::Result<CameraModel, String> {
    match (e.camera_model.as_deref(), e.distortion) {
        (None | Some("PINHOLE"), None) => Ok(CameraModel::Pinhole),
        (Some("ORTHOGRAPHIC"), None) => Ok(CameraModel::Orthographic),
        (Some("OPENCV_FISHEYE"), k) => {
            let k = k.unwrap_or([0.0; 4]);
            for (i, v) in k.iter().enumerate() {
                if !(*v as f32).is_finite() {
                    return Err(format!("distortion[{i}] = {v:e} is not a finite float"));
                }
            }
            Ok(CameraModel::Fisheye { k: k.map(|v| v as f32) })
        }
        (Some(m @ ("PINHOLE" | "ORTHOGRAPHIC")), Some(_)) => {
            Err(format!("camera_model {m:?} with 'distortion': only OPENCV_FISHEYE has distortion coefficients"))
        }
        (None, Some(_)) => Err("'distortion' without camera_model \"OPENCV_FISHEYE\"".to_string()),
        (Some(m), _) => Err(format!("camera_model {m:?} is not one of PINHOLE, ORTHOGRAPHIC, OPENCV_FISHEYE")),
    }
}

/// Checks an entry's numbers; the error text is the problem alone.
fn check_entry(e: &Entry) -> std::result::Result<(), String> {
    for (name, v) in [("width", e.width), ("height", e.height)] {
        if v <= 0 || v > u32::MAX as i64 {
            return Err(format!("{name} = {v} must be a positive 32-bit integer"));
        }
    }
    for (name, v) in [("fx", e.fx), ("fy", e.fy)] {
        if !(v as f32).is_finite() {
            return Err(format!("{name} = {v:e} is not a finite float"));
        }
        if v <= 0.0 {
            return Err(format!("{name} = {v} must be positive"));
        }
    }
    for (i, &v) in e.position.iter().enumerate() {
        if !(v as f32).is_finite() {
            return Err(format!("position[{i}] = {v:e} is not a finite float"));
        }
    }
    let r = &e.rotation;
    for (i, row) in r.iter().enumerate() {
        for (j, &v) in row.iter().enumerate() {
            if !v.is_finite() {
                return Err(format!("rotation[{i}][{j}] = {v} is not finite"));
            }
        }
    }
    // RᵀR − I: column dot products.
    let mut worst = 0.0f64;
    for a in 0..3 {
        for b in 0..3 {
            let dot: f64 = (0..3).map(|i| r[i][a] * r[i][b]).sum();
            let want = if a == b { 1.0 } else { 0.0 };
            worst = worst.max((dot - want).abs());
        }
    }
    if worst > ORTHO_TOLERANCE {
        return Err(format!("rotation is not orthonormal (largest |RᵀR − I| entry {worst:.3e} > {ORTHO_TOLERANCE:e})"));
    }
    let det = r[0][0] * (r[1][1] * r[2][2] - r[1][2] * r[2][1]) - r[0][1] * (r[1][0] * r[2][2] - r[1][2] * r[2][0])
        + r[0][2] * (r[1][0] * r[2][1] - r[1][1] * r[2][0]);
    if det < 0.0 {
        return Err("rotation is a reflection (determinant −1), not a rotation".to_string());
    }
    entry_model(e)?;
    Ok(())
}

fn entry_to_camera(e: &Entry) -> NamedCamera {
    let r = &e.rotation;
    let c = &e.position;
    // world→camera rotation is Rᵀ; translation −Rᵀ·C. Computed in f64, stored as f32.
    let rt = |i: usize, j: usize| r[j][i];
    let t: [f64; 3] = std::array::from_fn(|i| -(0..3).map(|j| rt(i, j) * c[j]).sum::<f64>());
    let col = |j: usize| Vec4::new(rt(0, j) as f32, rt(1, j) as f32, rt(2, j) as f32, 0.0);
    let w2c = Mat4::from_cols(col(0), col(1), col(2), Vec4::new(t[0] as f32, t[1] as f32, t[2] as f32, 1.0));
    NamedCamera {
        id: e.id,
        name: e.img_name.clone(),
        // check_entry made sure the sizes fit u32.
        // check_entry made sure the model reads.
        camera: Camera::new(e.width as u32, e.height as u32, e.fx as f32, e.fy as f32, w2c)
            .with_model(entry_model(e).unwrap_or_default()),
    }
}

/// Field `name` of a JSON object, with the field named in any error.
fn field<T: DeserializeOwned>(
    obj: &serde_json::Map<String, serde_json::Value>,
    name: &str,
) -> std::result::Result<T, String> {
    let v = obj.get(name).ok_or_else(|| format!("missing field '{name}'"))?;
    T::deserialize(v).map_err(|e| format!("field '{name}': {e}"))
}

/// Field `name` of a JSON object where present (`null` counts as absent).
fn optional_field<T: DeserializeOwned>(
    obj: &serde_json::Map<String, serde_json::Value>,
    name: &str,
) -> std::result::Result<Option<T>, String> {
    match obj.get(name) {
        None | Some(serde_json::Value::Null) => Ok(None),
        Some(v) => T::deserialize(v).map(Some).map_err(|e| format!("field '{name}': {e}")),
    }
}

fn parse_entry(v: &serde_json::Value) -> std::result::Result<Entry, String> {
    let obj = v.as_object().ok_or("not a JSON object")?;
    let entry = Entry {
        id: field(obj, "id")?,
        img_name: field(obj, "img_name")?,
        width: field(obj, "width")?,
        height: field(obj, "height")?,
        position: field(obj, "position")?,
        rotation: field(obj, "rotation")?,
        fy: field(obj, "fy")?,
        fx: field(obj, "fx")?,
        camera_model: optional_field(obj, "camera_model")?,
        distortion: optional_field(obj, "distortion")?,
    };
    check_entry(&entry)?;
    Ok(entry)
}

/// Describes entry `i` for error messages.
fn entry_label(i: usize, value: &serde_json::Value) -> String {
    match value.get("img_name").and_then(|v| v.as_str()) {
        Some(name) => format!("entry {i} (img_name {name:?})"),
        None => format!("entry {i}"),
    }
}

/// Reads a 3DGS `cameras.json`.
pub fn load_cameras_json(path: impl AsRef<Path>) -> Result<Vec<NamedCamera>> {
    let path = path.as_ref();
    let text = std::fs::read(path).map_err(|e| io_err(path, e))?;
    let value: serde_json::Value = serde_json::from_slice(super::strip_bom(&text))
        .map_err(|e| format_err(path, format!("malformed JSON: {e}")))?;
    let list = value.as_array().ok_or_else(|| format_err(path, "expected a JSON list of cameras at the top level"))?;
    let mut out = Vec::with_capacity(list.len());
    for (i, v) in list.iter().enumerate() {
        let entry = parse_entry(v).map_err(|e| format_err(path, format!("{}: {e}", entry_label(i, v))))?;
        out.push(entry_to_camera(&entry));
    }
    Ok(out)
}

/// The shortest decimal that reads back as `x` in f32 (0.1, not 0.10000000149011612).
fn short(x: f32) -> f64 {
    x.to_string().parse().unwrap_or(x as f64)
}

fn camera_to_entry(nc: &NamedCamera) -> std::result::Result<Entry, String> {
    let cam = &nc.camera;
    let m = cam.world_to_camera;
    if m.row(3) != Vec4::new(0.0, 0.0, 0.0, 1.0) {
        return Err("world_to_camera is not a rigid transform (last row is not 0 0 0 1)".into());
    }
    let (cx, cy) = (cam.width as f32 / 2.0, cam.height as f32 / 2.0);
    if (cam.cx - cx).abs() > 1e-3 || (cam.cy - cy).abs() > 1e-3 {
        return Err(format!(
            "principal point ({}, {}) is not the image centre ({cx}, {cy}); cameras.json cannot store it",
            cam.cx, cam.cy
        ));
    }
    // w2c rotation W (rows i, cols j) = m.col(j)[i]; camera-to-world R = Wᵀ, so
    // R[i][j] = W[j][i] = m.col(i)[j]. C = −Wᵀ·t = −R·t.
    let rotation: [[f64; 3]; 3] = std::array::from_fn(|i| std::array::from_fn(|j| short(m.col(i)[j])));
    let t = m.w_axis;
    let exact: [[f64; 3]; 3] = std::array::from_fn(|i| std::array::from_fn(|j| m.col(i)[j] as f64));
    let position: [f64; 3] = std::array::from_fn(|i| -(0..3).map(|j| exact[i][j] * t[j] as f64).sum::<f64>());
    let entry = Entry {
        id: nc.id,
        img_name: nc.name.clone(),
        width: cam.width as i64,
        height: cam.height as i64,
        position,
        rotation,
        fy: short(cam.fy),
        fx: short(cam.fx),
        camera_model: match cam.model {
            CameraModel::Pinhole => None,
            CameraModel::Orthographic => Some("ORTHOGRAPHIC".into()),
            CameraModel::Fisheye { .. } => Some("OPENCV_FISHEYE".into()),
        },
        distortion: match cam.model {
            CameraModel::Fisheye { k } => Some(k.map(short)),
            _ => None,
        },
    };
    check_entry(&entry)?;
    Ok(entry)
}

/// Writes `cameras` as a 3DGS `cameras.json` (atomically). Refuses
/// (`Error::InvalidArgument`) cameras the format cannot hold: non-rigid or non-finite
/// transforms, principal points off the image centre, zero sizes or focal lengths.
pub fn save_cameras_json(path: impl AsRef<Path>, cameras: &[NamedCamera]) -> Result<()> {
    let path = path.as_ref();
    let mut entries = Vec::with_capacity(cameras.len());
    for (i, nc) in cameras.iter().enumerate() {
        let e = camera_to_entry(nc).map_err(|e| {
            Error::InvalidArgument(format!("save_cameras_json {}: camera {i} ({:?}): {e}", path.display(), nc.name))
        })?;
        entries.push(e);
    }
    let text = serde_json::to_string_pretty(&entries)
        .map_err(|e| Error::InvalidArgument(format!("save_cameras_json {}: {e}", path.display())))?;
    write_atomic(path, |w| {
        w.write_all(text.as_bytes())?;
        w.write_all(b"\n")
    })
}
