//! instant-ngp / nerfstudio `transforms.json` (and the shared reader of the NeRF-synthetic
//! `transforms_*.json` files, a subset of the same format).
//!
//! Top level: optional intrinsics `fl_x fl_y cx cy w h`, or `camera_angle_x` (horizontal FoV,
//! radians; fx = 0.5·w / tan(0.5·angle)) and `camera_angle_y`; distortion `k1 k2 k3 k4 p1 p2`;
//! `camera_model` (nerfstudio) / `is_fisheye` (instant-ngp); `frames`. Each frame has
//! `file_path` (relative to the JSON file; without an extension `.png`, then `.jpg`, is tried,
//! as NeRF-synthetic needs) and `transform_matrix`, a 4×4 (or 3×4) camera-to-world matrix in
//! OpenGL axes (+x right, +y up, +z back), and may override any intrinsic (nerfstudio).
//! Missing `w`/`h` are taken from the image file; missing `fl_y` is `fx` (or comes from
//! `camera_angle_y`); missing `cx`/`cy` are the image centre. `aabb_scale`, `scale`, `offset`,
//! `sharpness` and other keys are ignored: the matrices are used as they are.
//!
//! OpenGL → OpenCV: the camera's y and z axes are negated (c2w columns 1 and 2, as 3DGS's
//! `readCamerasFromTransforms` does), and world-to-camera is the rigid inverse [Rᵀ | −Rᵀt].
//! A fisheye (`camera_model` `OPENCV_FISHEYE`, or instant-ngp's `is_fisheye: true`) loads as a
//! Kannala–Brandt [`CameraModel::Fisheye`](crate::camera::CameraModel) with `k1..k4`. For
//! pinhole cameras nonzero distortion is refused unless `allow_distortion` is set (then it is
//! ignored); other models (equirectangular) are refused.

use std::path::{Path, PathBuf};

use glam::{Mat4, Vec4};
use serde_json::{Map, Value};

use super::{image_sizes, DatasetOptions, Loaded, RawView};
use crate::camera::{Camera, CameraModel};
use crate::error::{Error, Result};
use crate::io::{format_err, io_err};

/// Largest |RᵀR − I| entry accepted for a frame's rotation.
const ORTHO_TOLERANCE: f64 = 1e-3;
const DISTORTION_KEYS: [&str; 6] = ["k1", "k2", "k3", "k4", "p1", "p2"];

type Obj = Map<String, Value>;

/// Reads `path` as JSON, with a hint when the file holds NaN or Infinity (which Python's json
/// writes but JSON does not allow).
pub(crate) fn read_json(path: &Path) -> Result<Value> {
    let bytes = std::fs::read(path).map_err(|e| io_err(path, e))?;
    serde_json::from_slice(crate::io::strip_bom(&bytes)).map_err(|e| {
        let text = String::from_utf8_lossy(&bytes);
        let hint = if text.contains("NaN") || text.contains("Infinity") {
            " (the file contains NaN or Infinity: non-finite numbers are not valid JSON, and not valid poses)"
        } else {
            ""
        };
        format_err(path, format!("malformed JSON: {e}{hint}"))
    })
}

/// Number `key` of the frame, else of the top level; an error if present but not a number.
fn number(frame: &Obj, top: &Obj, key: &str) -> std::result::Result<Option<f64>, String> {
    let (v, place) = match frame.get(key) {
        Some(v) => (v, "frame"),
        None => match top.get(key) {
            Some(v) => (v, "top level"),
            None => return Ok(None),
        },
    };
    if v.is_null() {
        return Ok(None);
    }
    let x = v.as_f64().ok_or_else(|| format!("'{key}' ({place}) is not a number: {v}"))?;
    if !(x as f32).is_finite() {
        return Err(format!("'{key}' ({place}) = {x:e} is not a finite float"));
    }
    Ok(Some(x))
}

/// `w` / `h`: a positive whole number.
fn size(frame: &Obj, top: &Obj, key: &str) -> std::result::Result<Option<u32>, String> {
    match number(frame, top, key)? {
        None => Ok(None),
        Some(v) if v >= 1.0 && v.fract() == 0.0 && v <= u32::MAX as f64 => Ok(Some(v as u32)),
        Some(v) => Err(format!("'{key}' = {v} is not a positive whole number of pixels")),
    }
}

/// The c2w matrix rows of a frame, checked, converted to an OpenCV world-to-camera matrix.
fn frame_w2c(frame: &Obj) -> std::result::Result<Mat4, String> {
    let v = frame.get("transform_matrix").ok_or("missing 'transform_matrix'")?;
    let rows: Vec<Vec<f64>> = serde_json::from_value(v.clone())
        .map_err(|_| "'transform_matrix' is not a list of rows of numbers".to_string())?;
    if !(rows.len() == 4 || rows.len() == 3) || rows.iter().any(|r| r.len() != 4) {
        return Err(format!(
            "'transform_matrix' is {}x{}, a 4x4 (or 3x4) matrix expected",
            rows.len(),
            rows.first().map_or(0, |r| r.len())
        ));
    }
    for (i, r) in rows.iter().enumerate() {
        for (j, &x) in r.iter().enumerate() {
            if !(x as f32).is_finite() {
                return Err(format!("'transform_matrix'[{i}][{j}] = {x:e} is not finite"));
            }
        }
    }
    if rows.len() == 4 {
        let last = &rows[3];
        if (last[0].abs() + last[1].abs() + last[2].abs() + (last[3] - 1.0).abs()) > 1e-4 {
            return Err(format!("'transform_matrix' last row is {last:?}, not [0, 0, 0, 1]"));
        }
    }
    // OpenGL → OpenCV camera axes: negate c2w columns 1 and 2.
    let r: [[f64; 3]; 3] =
        std::array::from_fn(|i| std::array::from_fn(|j| if j == 0 { rows[i][j] } else { -rows[i][j] }));
    let t = [rows[0][3], rows[1][3], rows[2][3]];
    let mut worst = 0.0f64;
    for a in 0..3 {
        for b in 0..3 {
            let dot: f64 = (0..3).map(|i| r[i][a] * r[i][b]).sum();
            worst = worst.max((dot - if a == b { 1.0 } else { 0.0 }).abs());
        }
    }
    if worst > ORTHO_TOLERANCE {
        return Err(format!(
            "'transform_matrix' rotation is not orthonormal (largest |RᵀR − I| entry {worst:.3e} > {ORTHO_TOLERANCE:e}; scaled or sheared poses are not supported)"
        ));
    }
    let det = r[0][0] * (r[1][1] * r[2][2] - r[1][2] * r[2][1]) - r[0][1] * (r[1][0] * r[2][2] - r[1][2] * r[2][0])
        + r[0][2] * (r[1][0] * r[2][1] - r[1][1] * r[2][0]);
    if det < 0.0 {
        return Err("'transform_matrix' rotation is a reflection (determinant −1)".into());
    }
    // w2c = [Rᵀ | −Rᵀ t]; glam column j of Rᵀ is row j of R.
    let tt: [f64; 3] = std::array::from_fn(|i| -(0..3).map(|k| r[k][i] * t[k]).sum::<f64>());
    let col = |j: usize| Vec4::new(r[j][0] as f32, r[j][1] as f32, r[j][2] as f32, 0.0);
    Ok(Mat4::from_cols(col(0), col(1), col(2), Vec4::new(tt[0] as f32, tt[1] as f32, tt[2] as f32, 1.0)))
}

/// The frame's projection (`which` = "frame 3"; with an empty frame object, the top level's):
/// a Kannala–Brandt fisheye for `OPENCV_FISHEYE` / `is_fisheye`, else a pinhole, refused with
/// (unless allowed) nonzero distortion; other models are refused.
fn check_lens(
    frame: &Obj,
    top: &Obj,
    which: &str,
    opts: &DatasetOptions,
    warned: &mut bool,
    warnings: &mut Vec<String>,
    path: &Path,
) -> std::result::Result<CameraModel, String> {
    let model = frame.get("camera_model").or_else(|| top.get("camera_model"));
    let mut fisheye = false;
    if let Some(m) = model {
        let name = m.as_str().ok_or_else(|| format!("'camera_model' is not a string: {m}"))?;
        fisheye = name == "OPENCV_FISHEYE";
        if !matches!(name, "OPENCV" | "PINHOLE" | "SIMPLE_PINHOLE" | "OPENCV_FISHEYE") {
            return Err(format!(
                "{which}: camera_model {name:?} is not supported (pinhole cameras, OPENCV with distortion if allow_distortion is set, and OPENCV_FISHEYE); undistort the images into a pinhole dataset first"
            ));
        }
    }
    let is_fisheye = frame.get("is_fisheye").or_else(|| top.get("is_fisheye"));
    fisheye |= is_fisheye.and_then(Value::as_bool) == Some(true);
    if fisheye {
        let mut k = [0.0f32; 4];
        for (slot, key) in k.iter_mut().zip(["k1", "k2", "k3", "k4"]) {
            let v = number(frame, top, key)?.unwrap_or(0.0);
            if !(v as f32).is_finite() {
                return Err(format!("{which}: fisheye coefficient {key} = {v} is not a finite float"));
            }
            *slot = v as f32;
        }
        for key in ["p1", "p2"] {
            if number(frame, top, key)?.is_some_and(|v| v != 0.0) {
                return Err(format!("{which}: a fisheye with tangential distortion ({key}) is not supported"));
            }
        }
        return Ok(CameraModel::Fisheye { k });
    }
    let mut nonzero = Vec::new();
    for key in DISTORTION_KEYS {
        if let Some(v) = number(frame, top, key)? {
            if v != 0.0 {
                nonzero.push(format!("{key}={v}"));
            }
        }
    }
    if !nonzero.is_empty() {
        let list = nonzero.join(", ");
        if !opts.allow_distortion {
            return Err(format!(
                "{which}: the camera has lens distortion ({list}); only undistorted pinhole cameras are supported: undistort the images first (e.g. `colmap image_undistorter` on the COLMAP model they came from), or set allow_distortion (the CLI's --allow-distortion) to load them as pinhole cameras, which is approximate"
            ));
        }
        if !*warned {
            *warned = true;
            warnings.push(format!(
                "{}: lens distortion ({list}) ignored because allow_distortion is set; the images are used as if undistorted (approximate)",
                path.display()
            ));
        }
    }
    Ok(CameraModel::Pinhole)
}

/// `base/file_path`, trying `.png` then `.jpg` when the path has no extension and does not
/// exist as given (NeRF-synthetic writes "./train/r_0" for "train/r_0.png").
fn resolve(base: &Path, file_path: &str) -> (PathBuf, String) {
    let rel = file_path.strip_prefix("./").unwrap_or(file_path);
    let p = base.join(rel);
    if p.is_file() || p.extension().is_some() {
        return (p, rel.to_string());
    }
    for ext in ["png", "jpg", "jpeg"] {
        let q = base.join(format!("{rel}.{ext}"));
        if q.is_file() {
            return (q, format!("{rel}.{ext}"));
        }
    }
    (base.join(format!("{rel}.png")), format!("{rel}.png"))
}

/// A frame before its intrinsics are resolved (which may need the image size).
struct Frame {
    obj: Obj,
    name: String,
    path: PathBuf,
    w2c: Mat4,
    model: CameraModel,
}

/// Reads one transforms file into views (cameras at full resolution) and image sizes; no points.
pub(crate) fn read_views(
    path: &Path,
    opts: &DatasetOptions,
    is_test: bool,
    mut warnings: Vec<String>,
) -> Result<Loaded> {
    if opts.images_dir.is_some() {
        return Err(Error::InvalidArgument(format!(
            "images_dir is only used for COLMAP datasets; {} names each image itself",
            path.display()
        )));
    }
    let value = read_json(path)?;
    let top = value.as_object().ok_or_else(|| format_err(path, "expected a JSON object at the top level"))?;
    let frames = top
        .get("frames")
        .ok_or_else(|| format_err(path, "missing 'frames'"))?
        .as_array()
        .ok_or_else(|| format_err(path, "'frames' is not a list"))?;
    if frames.is_empty() {
        return Err(format_err(path, "'frames' is empty"));
    }
    let base = path.parent().unwrap_or(Path::new(""));
    let empty = Obj::new();
    let mut warned = false;
    check_lens(&empty, top, "top level", opts, &mut warned, &mut warnings, path).map_err(|e| format_err(path, e))?;

    let mut parsed = Vec::with_capacity(frames.len());
    for (i, f) in frames.iter().enumerate() {
        let fail = |e: String| {
            let label = match f.get("file_path").and_then(Value::as_str) {
                Some(p) => format!("frame {i} ({p:?})"),
                None => format!("frame {i}"),
            };
            format_err(path, format!("{label}: {e}"))
        };
        let obj = f.as_object().ok_or_else(|| fail("not a JSON object".into()))?;
        let file_path = obj
            .get("file_path")
            .ok_or_else(|| fail("missing 'file_path'".into()))?
            .as_str()
            .ok_or_else(|| fail("'file_path' is not a string".into()))?;
        let model =
            check_lens(obj, top, &format!("frame {i}"), opts, &mut warned, &mut warnings, path).map_err(fail)?;
        let w2c = frame_w2c(obj).map_err(fail)?;
        let (img, name) = resolve(base, file_path);
        parsed.push(Frame { obj: obj.clone(), name, path: img, w2c, model });
    }

    let paths: Vec<&Path> = parsed.iter().map(|f| f.path.as_path()).collect();
    let sizes = image_sizes(path, &paths)?;

    let mut views = Vec::with_capacity(parsed.len());
    for (i, (f, &(iw, ih))) in parsed.into_iter().zip(&sizes).enumerate() {
        let fail = |e: String| format_err(path, format!("frame {i} ({:?}): {e}", f.name));
        let w = size(&f.obj, top, "w").map_err(fail)?;
        let h = size(&f.obj, top, "h").map_err(fail)?;
        let size_from =
            if w.is_some() || h.is_some() { format!("{} (w, h)", path.display()) } else { "the image".to_string() };
        let (w, h) = (w.unwrap_or(iw), h.unwrap_or(ih));
        let angle = |key: &str, px: u32| -> std::result::Result<Option<f64>, String> {
            match number(&f.obj, top, key)? {
                None => Ok(None),
                // A fisheye's field of view is equidistant (θ_d = θ at the image edge).
                Some(a) if a > 0.0 && matches!(f.model, CameraModel::Fisheye { .. }) => Ok(Some(px as f64 / a)),
                Some(a) if a > 0.0 && a < std::f64::consts::PI => Ok(Some(0.5 * px as f64 / (0.5 * a).tan())),
                Some(a) => Err(format!("'{key}' = {a} is not a field of view in (0, π) radians")),
            }
        };
        let fx = match number(&f.obj, top, "fl_x").map_err(fail)? {
            Some(v) => v,
            None => angle("camera_angle_x", w)
                .map_err(fail)?
                .ok_or_else(|| fail("no focal length: neither 'fl_x' nor 'camera_angle_x' is given".into()))?,
        };
        let fy = match number(&f.obj, top, "fl_y").map_err(fail)? {
            Some(v) => v,
            None => angle("camera_angle_y", h).map_err(fail)?.unwrap_or(fx),
        };
        if !(fx > 0.0 && fy > 0.0) {
            return Err(fail(format!("focal lengths fx={fx} fy={fy} must be positive")));
        }
        let cx = number(&f.obj, top, "cx").map_err(fail)?.unwrap_or(w as f64 / 2.0);
        let cy = number(&f.obj, top, "cy").map_err(fail)?.unwrap_or(h as f64 / 2.0);
        let mut camera = Camera::new(w, h, fx as f32, fy as f32, f.w2c).with_model(f.model);
        camera.cx = cx as f32;
        camera.cy = cy as f32;
        views.push(RawView {
            name: f.name,
            image_path: f.path,
            camera,
            is_test,
            size_from,
            ref_file: path.to_path_buf(),
        });
    }
    Ok(Loaded { views, sizes, points: None, warnings, has_test_split: false })
}

/// Loads an instant-ngp / nerfstudio `transforms.json` (no test split of its own).
pub(crate) fn load(path: &Path, opts: &DatasetOptions) -> Result<Loaded> {
    read_views(path, opts, false, Vec::new())
}
