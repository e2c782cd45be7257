//! COLMAP sparse models: the raw readers for `cameras`, `images` and `points3D` in both the
//! binary (`.bin`, little-endian) and the text (`.txt`) form, and the conversion of a model
//! into dataset views (`load`).
//!
//! The readers return the records exactly as stored, in file order, for any camera model; the
//! conversion accepts the pinhole models (`SIMPLE_PINHOLE`, `PINHOLE`, and radial / OpenCV
//! models whose distortion coefficients are all zero) and the Kannala–Brandt fisheyes
//! (`OPENCV_FISHEYE`, `SIMPLE_RADIAL_FISHEYE`, `RADIAL_FISHEYE`: θ_d = θ·(1 + k1·θ² + …), loaded
//! natively as [`CameraModel::Fisheye`](crate::camera::CameraModel) cameras). Pinhole images with
//! real distortion are refused with a message that says to undistort them first, unless
//! `DatasetOptions::allow_distortion` asks to load them as pinhole cameras (approximate); the
//! other fisheye models (`FOV`, the thin-prism ones) are refused.
//!
//! Conventions (see shared/data/SPECS.md §2): `(qvec, tvec)` is world-to-camera,
//! X_cam = R(q)·X_world + t with q = (w, x, y, z); camera axes are OpenCV's; the centre of the
//! top-left pixel is (0.5, 0.5), as in `Camera`, so `cx, cy` are used unchanged.
//!
//! Binary readers never trust a count: each declared count is checked against the bytes that
//! are left before anything is allocated, reads past the end are "truncated" errors with the
//! offset, and bytes left after the last record are an error (the layout was misread).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use glam::{Mat4, Vec4};

use super::{image_sizes, DatasetOptions, Loaded, PointCloud, RawView};
use crate::camera::Camera;
use crate::error::{Error, Result};
use crate::io::{format_err, io_err};

/// COLMAP's camera models, with their ids in `cameras.bin`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum CameraModel {
    SimplePinhole,
    Pinhole,
    SimpleRadial,
    Radial,
    Opencv,
    OpencvFisheye,
    FullOpencv,
    Fov,
    SimpleRadialFisheye,
    RadialFisheye,
    ThinPrismFisheye,
    RadTanThinPrismFisheye,
}

const MODELS: [(CameraModel, i32, &str, usize); 12] = [
    (CameraModel::SimplePinhole, 0, "SIMPLE_PINHOLE", 3),
    (CameraModel::Pinhole, 1, "PINHOLE", 4),
    (CameraModel::SimpleRadial, 2, "SIMPLE_RADIAL", 4),
    (CameraModel::Radial, 3, "RADIAL", 5),
    (CameraModel::Opencv, 4, "OPENCV", 8),
    (CameraModel::OpencvFisheye, 5, "OPENCV_FISHEYE", 8),
    (CameraModel::FullOpencv, 6, "FULL_OPENCV", 12),
    (CameraModel::Fov, 7, "FOV", 5),
    (CameraModel::SimpleRadialFisheye, 8, "SIMPLE_RADIAL_FISHEYE", 4),
    (CameraModel::RadialFisheye, 9, "RADIAL_FISHEYE", 5),
    (CameraModel::ThinPrismFisheye, 10, "THIN_PRISM_FISHEYE", 12),
    (CameraModel::RadTanThinPrismFisheye, 11, "RAD_TAN_THIN_PRISM_FISHEYE", 16),
];

impl CameraModel {
    fn entry(self) -> &'static (CameraModel, i32, &'static str, usize) {
        MODELS.iter().find(|m| m.0 == self).expect("every model is in MODELS")
    }

    /// The model for a `cameras.bin` model id.
    pub fn from_id(id: i32) -> Option<Self> {
        MODELS.iter().find(|m| m.1 == id).map(|m| m.0)
    }

    /// The model for a `cameras.txt` model name (e.g. "PINHOLE").
    pub fn from_name(name: &str) -> Option<Self> {
        MODELS.iter().find(|m| m.2 == name).map(|m| m.0)
    }

    pub fn id(self) -> i32 {
        self.entry().1
    }

    pub fn name(self) -> &'static str {
        self.entry().2
    }

    /// Number of parameters the model stores.
    pub fn num_params(self) -> usize {
        self.entry().3
    }
}

/// One `cameras` record.
#[derive(Clone, Debug, PartialEq)]
pub struct ColmapCamera {
    pub id: u32,
    pub model: CameraModel,
    pub width: u64,
    pub height: u64,
    /// `model.num_params()` values, in COLMAP's order for the model.
    pub params: Vec<f64>,
}

/// One 2D feature of an image; `point3d_id` is None for untriangulated features (-1 on disk).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Point2D {
    pub xy: [f64; 2],
    pub point3d_id: Option<u64>,
}

/// One `images` record (a registered image).
#[derive(Clone, Debug, PartialEq)]
pub struct ColmapImage {
    pub id: u32,
    /// World-to-camera rotation as a quaternion (w, x, y, z), as stored (not renormalised).
    pub qvec: [f64; 4],
    /// World-to-camera translation.
    pub tvec: [f64; 3],
    pub camera_id: u32,
    pub name: String,
    pub points2d: Vec<Point2D>,
}

/// One observation of a 3D point: feature `point2d_idx` of image `image_id`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TrackElement {
    pub image_id: u32,
    pub point2d_idx: u32,
}

/// One `points3D` record.
#[derive(Clone, Debug, PartialEq)]
pub struct ColmapPoint3D {
    pub id: u64,
    pub xyz: [f64; 3],
    pub rgb: [u8; 3],
    pub error: f64,
    pub track: Vec<TrackElement>,
}

/// A whole sparse model as read from one folder.
#[derive(Clone, Debug, PartialEq)]
pub struct ColmapModel {
    pub cameras: Vec<ColmapCamera>,
    pub images: Vec<ColmapImage>,
    /// None when the folder has no points3D file.
    pub points: Option<Vec<ColmapPoint3D>>,
    /// The files read, for error messages: cameras, images, points3D.
    pub cameras_path: PathBuf,
    pub images_path: PathBuf,
    pub points_path: Option<PathBuf>,
}

// ---------------------------------------------------------------------------------------------
// Binary

/// A bounds-checked little-endian reader over a whole file; errors name the record being read.
struct Bin<'a> {
    path: &'a Path,
    data: &'a [u8],
    pos: usize,
    record: &'static str,
    index: u64,
}

impl<'a> Bin<'a> {
    fn new(path: &'a Path, data: &'a [u8]) -> Self {
        Self { path, data, pos: 0, record: "header", index: 0 }
    }

    fn at(&mut self, record: &'static str, index: u64) {
        self.record = record;
        self.index = index;
    }

    fn remaining(&self) -> usize {
        self.data.len() - self.pos
    }

    fn err(&self, what: impl std::fmt::Display) -> Error {
        let place =
            if self.record == "header" { "header".to_string() } else { format!("{} {}", self.record, self.index) };
        format_err(self.path, format!("{place}: {what}"))
    }

    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8]> {
        if self.remaining() < n {
            return Err(self.err(format!(
                "file truncated: {what} needs {n} bytes at offset {}, but the file has {} bytes",
                self.pos,
                self.data.len()
            )));
        }
        let s = &self.data[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    fn arr<const N: usize>(&mut self, what: &str) -> Result<[u8; N]> {
        let s = self.take(N, what)?;
        let mut a = [0u8; N];
        a.copy_from_slice(s);
        Ok(a)
    }

    fn u8(&mut self, what: &str) -> Result<u8> {
        Ok(self.arr::<1>(what)?[0])
    }
    fn u32(&mut self, what: &str) -> Result<u32> {
        Ok(u32::from_le_bytes(self.arr(what)?))
    }
    fn i32(&mut self, what: &str) -> Result<i32> {
        Ok(i32::from_le_bytes(self.arr(what)?))
    }
    fn u64(&mut self, what: &str) -> Result<u64> {
        Ok(u64::from_le_bytes(self.arr(what)?))
    }
    fn f64(&mut self, what: &str) -> Result<f64> {
        Ok(f64::from_le_bytes(self.arr(what)?))
    }

    /// Reads a u64 count of items that take at least `min_size` bytes each, and refuses a count
    /// the rest of the file cannot hold (so a lying count never allocates).
    fn count(&mut self, what: &str, min_size: usize) -> Result<usize> {
        let n = self.u64(what)?;
        let fits = n.checked_mul(min_size as u64).is_some_and(|b| b <= self.remaining() as u64);
        if !fits {
            return Err(self.err(format!(
                "{what} is {n}, but only {} bytes follow (at least {min_size} bytes each): file truncated or corrupt",
                self.remaining()
            )));
        }
        Ok(n as usize)
    }

    fn finish(&self) -> Result<()> {
        if self.remaining() != 0 {
            return Err(format_err(
                self.path,
                format!(
                    "{} unexpected bytes after the last record (offset {} of {}): not a COLMAP model file or a different layout",
                    self.remaining(),
                    self.pos,
                    self.data.len()
                ),
            ));
        }
        Ok(())
    }
}

fn read_file(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|e| io_err(path, e))
}

/// Reads `cameras.bin`.
pub fn read_cameras_bin(path: impl AsRef<Path>) -> Result<Vec<ColmapCamera>> {
    let path = path.as_ref();
    let data = read_file(path)?;
    let mut r = Bin::new(path, &data);
    // id, model, width, height + at least 3 params.
    let n = r.count("number of cameras", 4 + 4 + 8 + 8 + 3 * 8)?;
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        r.at("camera", i as u64);
        let id = r.u32("camera_id")?;
        let model_id = r.i32("model_id")?;
        let model = CameraModel::from_id(model_id).ok_or_else(|| {
            r.err(format!("camera_id {id}: unknown camera model id {model_id} (COLMAP defines 0..=11)"))
        })?;
        let width = r.u64("width")?;
        let height = r.u64("height")?;
        let params = (0..model.num_params()).map(|_| r.f64("params")).collect::<Result<Vec<_>>>()?;
        out.push(ColmapCamera { id, model, width, height, params });
    }
    r.finish()?;
    Ok(out)
}

/// Reads `images.bin`.
pub fn read_images_bin(path: impl AsRef<Path>) -> Result<Vec<ColmapImage>> {
    let path = path.as_ref();
    let data = read_file(path)?;
    let mut r = Bin::new(path, &data);
    // 64 fixed bytes, a name of at least its 0 terminator, and the points2D count.
    let n = r.count("number of images", 64 + 1 + 8)?;
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        r.at("image", i as u64);
        let id = r.u32("image_id")?;
        let mut qvec = [0.0; 4];
        for q in &mut qvec {
            *q = r.f64("qvec")?;
        }
        let mut tvec = [0.0; 3];
        for t in &mut tvec {
            *t = r.f64("tvec")?;
        }
        let camera_id = r.u32("camera_id")?;
        let rest = &r.data[r.pos..];
        let len = rest
            .iter()
            .position(|&b| b == 0)
            .ok_or_else(|| r.err(format!("image_id {id}: file truncated: the image name has no terminating 0 byte")))?;
        let name = std::str::from_utf8(&rest[..len])
            .map_err(|_| r.err(format!("image_id {id}: the image name is not valid UTF-8")))?
            .to_string();
        r.pos += len + 1;
        let np = r.count("number of points2D", 24)?;
        let mut points2d = Vec::with_capacity(np);
        for _ in 0..np {
            let x = r.f64("points2D x")?;
            let y = r.f64("points2D y")?;
            let p = r.u64("points2D point3D_id")?;
            points2d.push(Point2D { xy: [x, y], point3d_id: (p != u64::MAX).then_some(p) });
        }
        out.push(ColmapImage { id, qvec, tvec, camera_id, name, points2d });
    }
    r.finish()?;
    Ok(out)
}

/// Reads `points3D.bin`.
pub fn read_points3d_bin(path: impl AsRef<Path>) -> Result<Vec<ColmapPoint3D>> {
    let path = path.as_ref();
    let data = read_file(path)?;
    let mut r = Bin::new(path, &data);
    let n = r.count("number of points", 8 + 24 + 3 + 8 + 8)?;
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        r.at("point", i as u64);
        let id = r.u64("point3D_id")?;
        let mut xyz = [0.0; 3];
        for v in &mut xyz {
            *v = r.f64("xyz")?;
        }
        let rgb = [r.u8("rgb")?, r.u8("rgb")?, r.u8("rgb")?];
        let error = r.f64("error")?;
        let nt = r.count("track length", 8)?;
        let mut track = Vec::with_capacity(nt);
        for _ in 0..nt {
            let image_id = r.u32("track image_id")?;
            let point2d_idx = r.u32("track point2D_idx")?;
            track.push(TrackElement { image_id, point2d_idx });
        }
        out.push(ColmapPoint3D { id, xyz, rgb, error, track });
    }
    r.finish()?;
    Ok(out)
}

// ---------------------------------------------------------------------------------------------
// Text

fn read_text(path: &Path) -> Result<String> {
    let bytes = read_file(path)?;
    String::from_utf8(bytes).map_err(|e| {
        format_err(path, format!("not a text file (invalid UTF-8 at byte {})", e.utf8_error().valid_up_to()))
    })
}

/// Parses token `tok` (the `what` field of line `line`) as `T`.
fn parse_tok<T: FromStr>(path: &Path, line: usize, what: &str, tok: Option<&str>) -> Result<T> {
    let tok = tok.ok_or_else(|| format_err(path, format!("line {line}: missing {what}")))?;
    tok.parse::<T>().map_err(|_| format_err(path, format!("line {line}: {what} '{tok}' is not a valid number")))
}

/// Lines with their 1-based numbers, without comments and blank lines.
fn data_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.lines().enumerate().map(|(i, l)| (i + 1, l.trim())).filter(|(_, l)| !l.is_empty() && !l.starts_with('#'))
}

/// Reads `cameras.txt`.
pub fn read_cameras_txt(path: impl AsRef<Path>) -> Result<Vec<ColmapCamera>> {
    let path = path.as_ref();
    let text = read_text(path)?;
    let mut out = Vec::new();
    for (ln, line) in data_lines(&text) {
        let mut t = line.split_whitespace();
        let id = parse_tok(path, ln, "CAMERA_ID", t.next())?;
        let name = t.next().ok_or_else(|| format_err(path, format!("line {ln}: missing MODEL")))?;
        let model = CameraModel::from_name(name)
            .ok_or_else(|| format_err(path, format!("line {ln}: unknown camera model '{name}'")))?;
        let width = parse_tok(path, ln, "WIDTH", t.next())?;
        let height = parse_tok(path, ln, "HEIGHT", t.next())?;
        let params = t.map(|p| parse_tok(path, ln, "PARAMS", Some(p))).collect::<Result<Vec<f64>>>()?;
        if params.len() != model.num_params() {
            return Err(format_err(
                path,
                format!(
                    "line {ln}: the {name} model has {} parameters, the line has {}",
                    model.num_params(),
                    params.len()
                ),
            ));
        }
        out.push(ColmapCamera { id, model, width, height, params });
    }
    Ok(out)
}

/// Reads `images.txt` (two lines per image; the points2D line may be empty).
pub fn read_images_txt(path: impl AsRef<Path>) -> Result<Vec<ColmapImage>> {
    let path = path.as_ref();
    let text = read_text(path)?;
    let mut lines = text.lines().enumerate().map(|(i, l)| (i + 1, l.trim()));
    let mut out = Vec::new();
    while let Some((ln, line)) = lines.next() {
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let toks: Vec<&str> = line.split_whitespace().collect();
        if toks.len() < 10 {
            return Err(format_err(
                path,
                format!(
                    "line {ln}: expected 'IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME', got {} fields",
                    toks.len()
                ),
            ));
        }
        let id = parse_tok(path, ln, "IMAGE_ID", Some(toks[0]))?;
        let mut qvec = [0.0; 4];
        for (k, q) in qvec.iter_mut().enumerate() {
            *q = parse_tok(path, ln, "QVEC", Some(toks[1 + k]))?;
        }
        let mut tvec = [0.0; 3];
        for (k, t) in tvec.iter_mut().enumerate() {
            *t = parse_tok(path, ln, "TVEC", Some(toks[5 + k]))?;
        }
        let camera_id = parse_tok(path, ln, "CAMERA_ID", Some(toks[8]))?;
        let name = toks[9..].join(" ");
        // The next line, whatever it holds, is this image's points2D (a missing last line is
        // an image without features).
        let mut points2d = Vec::new();
        if let Some((pln, pline)) = lines.next() {
            let p: Vec<&str> = pline.split_whitespace().collect();
            if !p.len().is_multiple_of(3) {
                return Err(format_err(
                    path,
                    format!("line {pln}: points2D line has {} values, not a multiple of 3 (X Y POINT3D_ID)", p.len()),
                ));
            }
            points2d.reserve(p.len() / 3);
            for c in p.chunks(3) {
                let x = parse_tok(path, pln, "points2D X", Some(c[0]))?;
                let y = parse_tok(path, pln, "points2D Y", Some(c[1]))?;
                let id3: i64 = parse_tok(path, pln, "POINT3D_ID", Some(c[2]))?;
                let point3d_id = match id3 {
                    -1 => None,
                    v if v >= 0 => Some(v as u64),
                    v => return Err(format_err(path, format!("line {pln}: POINT3D_ID {v} is negative"))),
                };
                points2d.push(Point2D { xy: [x, y], point3d_id });
            }
        }
        out.push(ColmapImage { id, qvec, tvec, camera_id, name, points2d });
    }
    Ok(out)
}

/// Reads `points3D.txt`.
pub fn read_points3d_txt(path: impl AsRef<Path>) -> Result<Vec<ColmapPoint3D>> {
    let path = path.as_ref();
    let text = read_text(path)?;
    let mut out = Vec::new();
    for (ln, line) in data_lines(&text) {
        let toks: Vec<&str> = line.split_whitespace().collect();
        if toks.len() < 8 || !(toks.len() - 8).is_multiple_of(2) {
            return Err(format_err(
                path,
                format!(
                    "line {ln}: expected 'POINT3D_ID X Y Z R G B ERROR (IMAGE_ID POINT2D_IDX)...', got {} fields",
                    toks.len()
                ),
            ));
        }
        let id = parse_tok(path, ln, "POINT3D_ID", Some(toks[0]))?;
        let mut xyz = [0.0; 3];
        for (k, v) in xyz.iter_mut().enumerate() {
            *v = parse_tok(path, ln, "XYZ", Some(toks[1 + k]))?;
        }
        let mut rgb = [0u8; 3];
        for (k, v) in rgb.iter_mut().enumerate() {
            *v = parse_tok(path, ln, "RGB (0..255)", Some(toks[4 + k]))?;
        }
        let error = parse_tok(path, ln, "ERROR", Some(toks[7]))?;
        let track = toks[8..]
            .chunks(2)
            .map(|c| {
                Ok(TrackElement {
                    image_id: parse_tok(path, ln, "track IMAGE_ID", Some(c[0]))?,
                    point2d_idx: parse_tok(path, ln, "track POINT2D_IDX", Some(c[1]))?,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        out.push(ColmapPoint3D { id, xyz, rgb, error, track });
    }
    Ok(out)
}

// ---------------------------------------------------------------------------------------------
// Model folder

/// `dir/<stem>.bin` if it exists, else `dir/<stem>.txt` if it exists.
fn model_file(dir: &Path, stem: &str) -> Option<(PathBuf, bool)> {
    let bin = dir.join(format!("{stem}.bin"));
    if bin.is_file() {
        return Some((bin, true));
    }
    let txt = dir.join(format!("{stem}.txt"));
    txt.is_file().then_some((txt, false))
}

/// True if `dir` holds a COLMAP model (a cameras.bin or cameras.txt).
pub fn is_model_dir(dir: &Path) -> bool {
    model_file(dir, "cameras").is_some()
}

/// Reads the model in `dir`: binary files where present, text otherwise (per file).
/// `cameras` and `images` are required, `points3D` is optional.
pub fn read_model(dir: impl AsRef<Path>) -> Result<ColmapModel> {
    let dir = dir.as_ref();
    let missing =
        |stem: &str| format_err(dir, format!("not a COLMAP model folder: it has no {stem}.bin or {stem}.txt"));
    let (cameras_path, bin) = model_file(dir, "cameras").ok_or_else(|| missing("cameras"))?;
    let cameras = if bin { read_cameras_bin(&cameras_path)? } else { read_cameras_txt(&cameras_path)? };
    let (images_path, bin) = model_file(dir, "images").ok_or_else(|| missing("images"))?;
    let images = if bin { read_images_bin(&images_path)? } else { read_images_txt(&images_path)? };
    let (points, points_path) = match model_file(dir, "points3D") {
        Some((p, true)) => (Some(read_points3d_bin(&p)?), Some(p)),
        Some((p, false)) => (Some(read_points3d_txt(&p)?), Some(p)),
        None => (None, None),
    };
    Ok(ColmapModel { cameras, images, points, cameras_path, images_path, points_path })
}

// ---------------------------------------------------------------------------------------------
// Conversion

/// Intrinsics (fx, fy, cx, cy) and projection of a camera, or why it cannot be used.
fn intrinsics(
    cam: &ColmapCamera,
    allow_distortion: bool,
    warnings: &mut Vec<String>,
) -> std::result::Result<([f64; 4], crate::camera::CameraModel), String> {
    let p = &cam.params;
    let fisheye = |k: [f64; 4]| -> std::result::Result<crate::camera::CameraModel, String> {
        if k.iter().any(|v| !(*v as f32).is_finite()) {
            return Err(format!("camera {}: fisheye coefficients {k:?} are not finite", cam.id));
        }
        Ok(crate::camera::CameraModel::Fisheye { k: k.map(|v| v as f32) })
    };
    match cam.model {
        CameraModel::OpencvFisheye => return Ok(([p[0], p[1], p[2], p[3]], fisheye([p[4], p[5], p[6], p[7]])?)),
        CameraModel::SimpleRadialFisheye => return Ok(([p[0], p[0], p[1], p[2]], fisheye([p[3], 0.0, 0.0, 0.0])?)),
        CameraModel::RadialFisheye => return Ok(([p[0], p[0], p[1], p[2]], fisheye([p[3], p[4], 0.0, 0.0])?)),
        _ => {}
    }
    let (k, distortion): ([f64; 4], &[f64]) = match cam.model {
        CameraModel::SimplePinhole => ([p[0], p[0], p[1], p[2]], &[]),
        CameraModel::Pinhole => ([p[0], p[1], p[2], p[3]], &[]),
        CameraModel::SimpleRadial | CameraModel::Radial => ([p[0], p[0], p[1], p[2]], &p[3..]),
        CameraModel::Opencv | CameraModel::FullOpencv => ([p[0], p[1], p[2], p[3]], &p[4..]),
        other => {
            return Err(format!(
                "camera {} uses the {} model, which vksplat does not project (it loads the pinhole models and the OPENCV_FISHEYE, SIMPLE_RADIAL_FISHEYE and RADIAL_FISHEYE fisheyes); undistort the images first (e.g. `colmap image_undistorter`, which writes a PINHOLE model) and load the undistorted folder",
                cam.id,
                other.name()
            ))
        }
    };
    if distortion.iter().any(|&d| d != 0.0) {
        let coeffs = distortion.iter().map(|d| format!("{d:.4e}")).collect::<Vec<_>>().join(", ");
        if !allow_distortion {
            return Err(format!(
                "camera {} uses the {} model with nonzero distortion ({coeffs}); only undistorted pinhole cameras (PINHOLE, SIMPLE_PINHOLE) are supported: undistort the images first (e.g. `colmap image_undistorter --image_path images --input_path sparse/0 --output_path undistorted`) and load the undistorted folder, or set allow_distortion (the CLI's --allow-distortion) to load it as a pinhole camera (approximate)",
                cam.id,
                cam.model.name()
            ));
        }
        warnings.push(format!(
            "camera {} ({}): distortion ({coeffs}) ignored because allow_distortion is set; the poses and images are used as if undistorted (approximate)",
            cam.id,
            cam.model.name()
        ));
    }
    Ok((k, crate::camera::CameraModel::Pinhole))
}

/// World-to-camera matrix from a COLMAP pose; the quaternion is normalised.
fn pose_to_w2c(q: [f64; 4], t: [f64; 3]) -> std::result::Result<Mat4, String> {
    if q.iter().chain(t.iter()).any(|v| !v.is_finite() || !(*v as f32).is_finite()) {
        return Err(format!("pose is not finite (qvec {q:?}, tvec {t:?})"));
    }
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    if n < 1e-8 {
        return Err(format!("qvec {q:?} has zero length"));
    }
    let [w, x, y, z] = q.map(|v| v / n);
    let r = [
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
        [2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
        [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)],
    ];
    let col = |j: usize| Vec4::new(r[0][j] as f32, r[1][j] as f32, r[2][j] as f32, 0.0);
    Ok(Mat4::from_cols(col(0), col(1), col(2), Vec4::new(t[0] as f32, t[1] as f32, t[2] as f32, 1.0)))
}

/// The image folder: `images_dir` (relative to `root` unless absolute) or `root/images`.
fn image_folder(root: &Path, opts: &DatasetOptions) -> PathBuf {
    match &opts.images_dir {
        Some(d) if d.is_absolute() => d.clone(),
        Some(d) => root.join(d),
        None => root.join("images"),
    }
}

/// Converts the model in `model_dir` into views, with images under the image folder of `root`.
pub(crate) fn load(root: &Path, model_dir: &Path, opts: &DatasetOptions) -> Result<Loaded> {
    let model = read_model(model_dir)?;
    let mut warnings = Vec::new();
    if model.images.is_empty() {
        return Err(format_err(&model.images_path, "the model has no registered images"));
    }
    let mut cams: HashMap<u32, &ColmapCamera> = HashMap::new();
    for c in &model.cameras {
        if cams.insert(c.id, c).is_some() {
            return Err(format_err(&model.cameras_path, format!("camera_id {} is defined twice", c.id)));
        }
    }
    // Intrinsics of every camera an image uses (checked once per camera).
    let mut camera_intrinsics: HashMap<u32, ([f64; 4], crate::camera::CameraModel, u32, u32)> = HashMap::new();
    for img in &model.images {
        if camera_intrinsics.contains_key(&img.camera_id) {
            continue;
        }
        let cam = cams.get(&img.camera_id).ok_or_else(|| {
            format_err(
                &model.images_path,
                format!(
                    "image {} ({:?}) refers to camera {}, which {} does not define",
                    img.id,
                    img.name,
                    img.camera_id,
                    model.cameras_path.display()
                ),
            )
        })?;
        let (k, projection) =
            intrinsics(cam, opts.allow_distortion, &mut warnings).map_err(|e| format_err(&model.cameras_path, e))?;
        let size_ok = |v: u64| v > 0 && v <= u32::MAX as u64;
        if !size_ok(cam.width) || !size_ok(cam.height) {
            return Err(format_err(
                &model.cameras_path,
                format!("camera {}: size {}x{} is not a positive 32-bit size", cam.id, cam.width, cam.height),
            ));
        }
        if k.iter().any(|v| !(*v as f32).is_finite()) || k[0] <= 0.0 || k[1] <= 0.0 {
            return Err(format_err(
                &model.cameras_path,
                format!(
                    "camera {}: intrinsics fx={} fy={} cx={} cy={} are not finite positive focal lengths",
                    cam.id, k[0], k[1], k[2], k[3]
                ),
            ));
        }
        camera_intrinsics.insert(cam.id, (k, projection, cam.width as u32, cam.height as u32));
    }

    let folder = image_folder(root, opts);
    let mut views = Vec::with_capacity(model.images.len());
    let mut seen = HashMap::new();
    for img in &model.images {
        if let Some(other) = seen.insert(img.name.as_str(), img.id) {
            return Err(format_err(
                &model.images_path,
                format!("images {other} and {} have the same name {:?}", img.id, img.name),
            ));
        }
        let w2c = pose_to_w2c(img.qvec, img.tvec)
            .map_err(|e| format_err(&model.images_path, format!("image {} ({:?}): {e}", img.id, img.name)))?;
        let ([fx, fy, cx, cy], projection, w, h) = camera_intrinsics[&img.camera_id];
        let mut camera = Camera::new(w, h, fx as f32, fy as f32, w2c).with_model(projection);
        camera.cx = cx as f32;
        camera.cy = cy as f32;
        views.push(RawView {
            name: img.name.clone(),
            image_path: folder.join(&img.name),
            camera,
            is_test: false,
            size_from: format!("camera {} in {}", img.camera_id, model.cameras_path.display()),
            ref_file: model.images_path.clone(),
        });
    }
    let paths: Vec<&Path> = views.iter().map(|v| v.image_path.as_path()).collect();
    let sizes = image_sizes(&model.images_path, &paths)?;

    let points = match (&model.points, &model.points_path) {
        (Some(pts), Some(p)) => {
            let mut cloud =
                PointCloud { positions: Vec::with_capacity(pts.len()), colors: Vec::with_capacity(pts.len()) };
            for pt in pts {
                if pt.xyz.iter().any(|v| !(*v as f32).is_finite()) {
                    return Err(format_err(p, format!("point3D_id {}: position {:?} is not finite", pt.id, pt.xyz)));
                }
                cloud.positions.push(pt.xyz.map(|v| v as f32));
                cloud.colors.push(pt.rgb);
            }
            Some(cloud)
        }
        _ => {
            warnings.push(format!("{}: no points3D.bin or points3D.txt; no initial points", model_dir.display()));
            None
        }
    };
    Ok(Loaded { views, sizes, points, warnings, has_test_split: false })
}
