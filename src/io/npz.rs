//! NumPy `.npz` archives (a zip of `.npy` files) and the gsplat test scene built from one.
//!
//! The reader is deliberately small: zip entries stored or deflated (no zip64, no encryption;
//! CRC-32 checked), `.npy` format 1.0/2.0/3.0 with a C-order (`fortran_order: False`) array of
//! little-endian `<f4`, `<f8`, `|u1`, `<i4`, `<u4` (read as i64) or `<i8`. Every malformed input is an
//! `Error::Format` naming the file, the entry and what was wrong; nothing here panics on input.

use std::path::Path;

use glam::Mat4;

use super::{format_err, io_err};
use crate::camera::Camera;
use crate::error::Result;
use crate::scene::GaussianScene;

/// The element values of an `.npy` array, in C order.
#[derive(Clone, Debug, PartialEq)]
pub enum NpyData {
    F32(Vec<f32>),
    F64(Vec<f64>),
    U8(Vec<u8>),
    I32(Vec<i32>),
    I64(Vec<i64>),
}

/// One `.npy` array: its shape (empty for a scalar) and values.
#[derive(Clone, Debug, PartialEq)]
pub struct NpyArray {
    pub shape: Vec<usize>,
    pub data: NpyData,
}

impl NpyArray {
    /// Number of elements (1 for a scalar).
    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Every value as f64 (exact for all supported types except i64 beyond 2⁵³).
    pub fn to_f64(&self) -> Vec<f64> {
        match &self.data {
            NpyData::F32(v) => v.iter().map(|&x| f64::from(x)).collect(),
            NpyData::F64(v) => v.clone(),
            NpyData::U8(v) => v.iter().map(|&x| f64::from(x)).collect(),
            NpyData::I32(v) => v.iter().map(|&x| f64::from(x)).collect(),
            NpyData::I64(v) => v.iter().map(|&x| x as f64).collect(),
        }
    }
}

/// A loaded `.npz`: `(name without .npy, array)` in archive order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Npz {
    pub arrays: Vec<(String, NpyArray)>,
}

impl Npz {
    pub fn get(&self, name: &str) -> Option<&NpyArray> {
        self.arrays.iter().find(|(n, _)| n == name).map(|(_, a)| a)
    }
}

fn le_u16(b: &[u8], at: usize) -> Option<u16> {
    Some(u16::from_le_bytes(b.get(at..at + 2)?.try_into().ok()?))
}

fn le_u32(b: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_le_bytes(b.get(at..at + 4)?.try_into().ok()?))
}

/// CRC-32 (IEEE, reflected, as zip uses).
fn crc32(data: &[u8]) -> u32 {
    let mut table = [0u32; 256];
    for (i, t) in table.iter_mut().enumerate() {
        let mut c = i as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 { 0xEDB8_8320 ^ (c >> 1) } else { c >> 1 };
        }
        *t = c;
    }
    !data.iter().fold(!0u32, |c, &b| table[((c ^ u32::from(b)) & 0xff) as usize] ^ (c >> 8))
}

/// Reads every `*.npy` entry of the `.npz` at `path`.
pub fn load_npz(path: impl AsRef<Path>) -> Result<Npz> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|e| io_err(path, e))?;
    parse_npz(path, &bytes)
}

/// Reads only the arrays named in `members` (without `.npy`) of the `.npz` at `path`: other
/// entries are not decompressed or parsed, so a member of a dtype this reader lacks (strings,
/// pickled objects, as body-model files carry) does not fail the load. Names not in the archive
/// are simply absent from the result.
pub fn load_npz_members(path: impl AsRef<Path>, members: &[&str]) -> Result<Npz> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|e| io_err(path, e))?;
    parse_npz_filtered(path, &bytes, Some(members))
}

/// Parses an `.npz` held in memory (`path` only names it in errors).
pub fn parse_npz(path: &Path, bytes: &[u8]) -> Result<Npz> {
    parse_npz_filtered(path, bytes, None)
}

fn parse_npz_filtered(path: &Path, bytes: &[u8], members: Option<&[&str]>) -> Result<Npz> {
    let bad = |reason: String| format_err(path, reason);
    // End of central directory: the last "PK\x05\x06" within the last 22 + 65535 bytes.
    let lo = bytes.len().saturating_sub(22 + 0xffff);
    let eocd = (lo..bytes.len().saturating_sub(21))
        .rev()
        .find(|&i| le_u32(bytes, i) == Some(0x0605_4b50))
        .ok_or_else(|| bad("not a zip archive (no end-of-central-directory record)".into()))?;
    let short = || bad("truncated zip end-of-central-directory record".to_string());
    let entries = le_u16(bytes, eocd + 10).ok_or_else(short)? as usize;
    let cd_size = le_u32(bytes, eocd + 12).ok_or_else(short)? as usize;
    let cd_offset = le_u32(bytes, eocd + 16).ok_or_else(short)? as usize;
    if entries == 0xffff || cd_offset == 0xffff_ffff {
        return Err(bad("zip64 archives are not supported".into()));
    }
    if cd_offset.checked_add(cd_size).is_none_or(|end| end > eocd) {
        return Err(bad(format!("central directory at {cd_offset} (+{cd_size}) lies outside the file")));
    }
    let mut at = cd_offset;
    let mut npz = Npz::default();
    for k in 0..entries {
        let short = || bad(format!("central directory entry {k} is truncated"));
        if le_u32(bytes, at) != Some(0x0201_4b50) {
            return Err(bad(format!("central directory entry {k}: bad signature")));
        }
        let flags = le_u16(bytes, at + 8).ok_or_else(short)?;
        let method = le_u16(bytes, at + 10).ok_or_else(short)?;
        let crc = le_u32(bytes, at + 16).ok_or_else(short)?;
        let csize = le_u32(bytes, at + 20).ok_or_else(short)? as usize;
        let usize_ = le_u32(bytes, at + 24).ok_or_else(short)? as usize;
        let name_len = le_u16(bytes, at + 28).ok_or_else(short)? as usize;
        let extra_len = le_u16(bytes, at + 30).ok_or_else(short)? as usize;
        let comment_len = le_u16(bytes, at + 32).ok_or_else(short)? as usize;
        let local = le_u32(bytes, at + 42).ok_or_else(short)? as usize;
        let name = bytes.get(at + 46..at + 46 + name_len).ok_or_else(short)?;
        let name = String::from_utf8_lossy(name).into_owned();
        at += 46 + name_len + extra_len + comment_len;
        let wanted = |stem: &str| members.is_none_or(|m| m.contains(&stem));
        if !name.strip_suffix(".npy").is_some_and(wanted) {
            continue;
        }
        if flags & 1 != 0 {
            return Err(bad(format!("{name}: encrypted zip entries are not supported")));
        }
        if csize == 0xffff_ffff || usize_ == 0xffff_ffff || local == 0xffff_ffff {
            return Err(bad(format!("{name}: zip64 entries are not supported")));
        }
        let lshort = || bad(format!("{name}: local header at {local} is truncated"));
        if le_u32(bytes, local) != Some(0x0403_4b50) {
            return Err(bad(format!("{name}: bad local header signature at {local}")));
        }
        let lname = le_u16(bytes, local + 26).ok_or_else(lshort)? as usize;
        let lextra = le_u16(bytes, local + 28).ok_or_else(lshort)? as usize;
        let start = local + 30 + lname + lextra;
        let raw = bytes
            .get(start..start.saturating_add(csize))
            .ok_or_else(|| bad(format!("{name}: data ({csize} bytes at {start}) runs past the end of the file")))?;
        let data = match method {
            0 => raw.to_vec(),
            8 => miniz_oxide::inflate::decompress_to_vec_with_limit(raw, usize_)
                .map_err(|e| bad(format!("{name}: deflate stream is corrupt ({e:?})")))?,
            m => return Err(bad(format!("{name}: zip compression method {m} (only stored and deflate)"))),
        };
        if data.len() != usize_ {
            return Err(bad(format!("{name}: {} bytes after decompression, {usize_} expected", data.len())));
        }
        if crc32(&data) != crc {
            return Err(bad(format!("{name}: CRC-32 mismatch (corrupt archive)")));
        }
        let Some(stem) = name.strip_suffix(".npy") else { continue };
        let array = parse_npy(&data).map_err(|reason| bad(format!("{name}: {reason}")))?;
        npz.arrays.push((stem.to_string(), array));
    }
    Ok(npz)
}

/// A `.npz` (an uncompressed zip, as `numpy.savez` writes) of float32 arrays `(name, shape,
/// values)`; each is stored as `<name>.npy`. Fails on a shape that does not hold its values or an
/// archive too large for a plain (non-zip64) zip.
pub fn npz_f32_bytes(arrays: &[(&str, &[usize], &[f32])]) -> Result<Vec<u8>> {
    let mut entries = Vec::with_capacity(arrays.len());
    for (name, shape, values) in arrays {
        entries.push((format!("{name}.npy"), super::npy::npy_f32_bytes(shape, values)?));
    }
    zip_stored(&entries)
}

/// An uncompressed zip of `(file name, bytes)` entries (an `.npz` when the entries are `.npy`
/// files; tests also build archives with other members this way).
pub fn zip_stored(files: &[(String, Vec<u8>)]) -> Result<Vec<u8>> {
    let too_big = || crate::error::Error::InvalidArgument("npz archive over 4 GiB (zip64 is not written)".into());
    let mut out = Vec::new();
    let mut central = Vec::new();
    for (file, data) in files {
        let (crc, size) = (crc32(data), u32::try_from(data.len()).map_err(|_| too_big())?);
        let offset = u32::try_from(out.len()).map_err(|_| too_big())?;
        let name_len = u16::try_from(file.len()).map_err(|_| too_big())?;
        // Version 2.0, no flags, stored, DOS time/date 1980-01-01 00:00, sizes, name.
        let common = |v: &mut Vec<u8>| {
            v.extend_from_slice(&[20, 0, 0, 0, 0, 0, 0, 0, 0x21, 0]);
            v.extend_from_slice(&crc.to_le_bytes());
            v.extend_from_slice(&size.to_le_bytes());
            v.extend_from_slice(&size.to_le_bytes());
            v.extend_from_slice(&name_len.to_le_bytes());
            v.extend_from_slice(&0u16.to_le_bytes());
        };
        out.extend_from_slice(&0x0403_4b50u32.to_le_bytes());
        common(&mut out);
        out.extend_from_slice(file.as_bytes());
        out.extend_from_slice(data);
        central.extend_from_slice(&0x0201_4b50u32.to_le_bytes());
        central.extend_from_slice(&[20, 0]); // made by: version 2.0
        common(&mut central);
        central.extend_from_slice(&[0; 8]); // comment length, disk, internal and external attributes
        central.extend_from_slice(&[0; 2]);
        central.extend_from_slice(&offset.to_le_bytes());
        central.extend_from_slice(file.as_bytes());
    }
    let entries = u16::try_from(files.len()).map_err(|_| too_big())?;
    let cd_offset = u32::try_from(out.len()).map_err(|_| too_big())?;
    let cd_size = u32::try_from(central.len()).map_err(|_| too_big())?;
    out.extend_from_slice(&central);
    out.extend_from_slice(&0x0605_4b50u32.to_le_bytes());
    out.extend_from_slice(&[0; 4]); // this disk, the central directory's disk
    out.extend_from_slice(&entries.to_le_bytes());
    out.extend_from_slice(&entries.to_le_bytes());
    out.extend_from_slice(&cd_size.to_le_bytes());
    out.extend_from_slice(&cd_offset.to_le_bytes());
    out.extend_from_slice(&0u16.to_le_bytes());
    Ok(out)
}

/// Writes [`npz_f32_bytes`] of `arrays` to `path`, atomically.
pub fn save_npz_f32(path: impl AsRef<Path>, arrays: &[(&str, &[usize], &[f32])]) -> Result<()> {
    let bytes = npz_f32_bytes(arrays)?;
    super::write_atomic(path.as_ref(), |w| std::io::Write::write_all(w, &bytes))
}

/// Parses one `.npy` file; the error is the reason only (the caller adds file and entry).
pub fn parse_npy(bytes: &[u8]) -> std::result::Result<NpyArray, String> {
    if !bytes.starts_with(b"\x93NUMPY") {
        return Err("not an .npy file (bad magic)".into());
    }
    let major = *bytes.get(6).ok_or("truncated .npy header")?;
    let (header_len, start): (usize, usize) = match major {
        1 => (le_u16(bytes, 8).ok_or("truncated .npy header")? as usize, 10),
        2 | 3 => (le_u32(bytes, 8).ok_or("truncated .npy header")? as usize, 12),
        v => return Err(format!(".npy format version {v} (1, 2 or 3 supported)")),
    };
    let header = bytes.get(start..start.saturating_add(header_len)).ok_or("truncated .npy header")?;
    let header = std::str::from_utf8(header).map_err(|_| ".npy header is not text")?;
    let dict = parse_header(header)?;
    let field = |key: &str| {
        dict.iter().find(|(k, _)| k == key).map(|(_, v)| v).ok_or_else(|| format!(".npy header lacks '{key}'"))
    };
    let HeaderValue::Str(descr) = field("descr")? else {
        return Err("'descr' is not a string".into());
    };
    match field("fortran_order")? {
        HeaderValue::Bool(false) => {}
        HeaderValue::Bool(true) => return Err("fortran_order True arrays are not supported".into()),
        _ => return Err("'fortran_order' is not True/False".into()),
    }
    let HeaderValue::Tuple(shape) = field("shape")? else {
        return Err("'shape' is not a tuple".into());
    };
    let count = shape
        .iter()
        .try_fold(1usize, |acc, &d| acc.checked_mul(d))
        .ok_or_else(|| format!("shape {shape:?} overflows"))?;
    let item = match descr.as_str() {
        "<f4" | "<i4" => 4,
        "<f8" | "<i8" => 8,
        "<u4" => 4,
        "|u1" | "<u1" => 1,
        d => return Err(format!("dtype {d:?} (supported: <f4, <f8, |u1, <i4, <u4, <i8)")),
    };
    let body = &bytes[start + header_len..];
    let want = count.checked_mul(item).ok_or_else(|| format!("shape {shape:?} overflows"))?;
    if body.len() != want {
        return Err(format!("{} data bytes for shape {shape:?} of {descr}, {want} expected", body.len()));
    }
    let data = match descr.as_str() {
        "<f4" => NpyData::F32(body.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()),
        "<i4" => NpyData::I32(body.chunks_exact(4).map(|c| i32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()),
        "<f8" => {
            NpyData::F64(body.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0; 8]))).collect())
        }
        "<i8" => {
            NpyData::I64(body.chunks_exact(8).map(|c| i64::from_le_bytes(c.try_into().unwrap_or([0; 8]))).collect())
        }
        "<u4" => NpyData::I64(
            body.chunks_exact(4).map(|c| i64::from(u32::from_le_bytes([c[0], c[1], c[2], c[3]]))).collect(),
        ),
        _ => NpyData::U8(body.to_vec()),
    };
    Ok(NpyArray { shape: shape.clone(), data })
}

#[derive(Clone, Debug, PartialEq)]
pub(super) enum HeaderValue {
    Str(String),
    Bool(bool),
    Tuple(Vec<usize>),
}

/// The header dict literal, e.g. `{'descr': '<f4', 'fortran_order': False, 'shape': (3, 4), }`.
pub(super) fn parse_header(text: &str) -> std::result::Result<Vec<(String, HeaderValue)>, String> {
    let err = |what: &str| format!(".npy header {:?}: {what}", text.trim_end());
    let mut s = text.trim();
    s = s.strip_prefix('{').ok_or_else(|| err("expected '{'"))?;
    let quoted = |s: &str| -> std::result::Result<(String, usize), String> {
        let q = s.chars().next().filter(|c| *c == '\'' || *c == '"').ok_or_else(|| err("expected a quoted string"))?;
        let end = s[1..].find(q).ok_or_else(|| err("unterminated string"))?;
        Ok((s[1..1 + end].to_string(), end + 2))
    };
    let mut out = Vec::new();
    loop {
        s = s.trim_start();
        if let Some(rest) = s.strip_prefix('}') {
            if !rest.trim().is_empty() {
                return Err(err("text after '}'"));
            }
            return Ok(out);
        }
        let (key, used) = quoted(s)?;
        s = s[used..].trim_start().strip_prefix(':').ok_or_else(|| err("expected ':'"))?.trim_start();
        let value = if s.starts_with('\'') || s.starts_with('"') {
            let (v, used) = quoted(s)?;
            s = &s[used..];
            HeaderValue::Str(v)
        } else if let Some(rest) = s.strip_prefix("True") {
            s = rest;
            HeaderValue::Bool(true)
        } else if let Some(rest) = s.strip_prefix("False") {
            s = rest;
            HeaderValue::Bool(false)
        } else if let Some(rest) = s.strip_prefix('(') {
            let end = rest.find(')').ok_or_else(|| err("unterminated tuple"))?;
            let dims = rest[..end]
                .split(',')
                .map(str::trim)
                .filter(|d| !d.is_empty())
                .map(|d| d.parse::<usize>().map_err(|_| err(&format!("bad dimension {d:?}"))))
                .collect::<std::result::Result<Vec<usize>, String>>()?;
            s = &rest[end + 1..];
            HeaderValue::Tuple(dims)
        } else {
            return Err(err(&format!("unsupported value for '{key}'")));
        };
        out.push((key, value));
        s = s.trim_start();
        if let Some(rest) = s.strip_prefix(',') {
            s = rest;
        } else if !s.starts_with('}') {
            return Err(err("expected ',' or '}'"));
        }
    }
}

/// How [`gsplat_test_scene`] fills the parameters the archive does not hold. gsplat's own
/// tests draw them at random with torch; these are our deterministic stand-ins.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GsplatSceneOptions {
    /// Seed of the splitmix64 stream the scales and rotations are drawn from.
    pub seed: u64,
    /// Isotropic scale of each Gaussian, drawn uniformly from `[scale_min, scale_max)`.
    pub scale_min: f32,
    pub scale_max: f32,
    /// Opacity of every Gaussian (stored as its logit).
    pub opacity: f32,
}

impl Default for GsplatSceneOptions {
    /// gsplat's ranges: scales U[1e-4, 0.02] (isotropic here), random unit quaternions;
    /// opacity 0.8 for all (gsplat draws U[0, 1]).
    fn default() -> Self {
        Self { seed: 0x6473_706c_6174, scale_min: 1e-4, scale_max: 0.02, opacity: 0.8 }
    }
}

/// gsplat's test scene and cameras (`assets/test_garden.npz`, as `gsplat/_helper.py`'s
/// `load_test_data` builds them): means cropped to `[-2, 2]³` (inclusive), colours / 255 as the
/// SH DC term (degree 0, so the rendered colour is the point colour), isotropic log-scales and
/// unit quaternions drawn from `options.seed`, one opacity. Cameras from `viewmats`
/// (world→camera, OpenCV axes, row-major 4×4) and `Ks` (pixel intrinsics), `width`×`height`.
pub fn gsplat_test_scene(path: &Path, npz: &Npz, options: &GsplatSceneOptions) -> Result<(GaussianScene, Vec<Camera>)> {
    let bad = |reason: String| format_err(path, reason);
    let get = |name: &str, shape_tail: &[usize]| -> Result<&NpyArray> {
        let a = npz.get(name).ok_or_else(|| bad(format!("no array '{name}'")))?;
        if a.shape.len() != shape_tail.len() + 1 || a.shape[1..] != *shape_tail {
            return Err(bad(format!("'{name}' has shape {:?}, expected (N, {shape_tail:?})", a.shape)));
        }
        Ok(a)
    };
    let means = get("means3d", &[3])?;
    let colors = get("colors", &[3])?;
    let viewmats = get("viewmats", &[4, 4])?;
    let ks = get("Ks", &[3, 3])?;
    if means.shape[0] != colors.shape[0] || viewmats.shape[0] != ks.shape[0] {
        return Err(bad(format!(
            "means3d {:?} / colors {:?} or viewmats {:?} / Ks {:?} disagree in length",
            means.shape, colors.shape, viewmats.shape, ks.shape
        )));
    }
    let scalar = |name: &str| -> Result<u32> {
        let a = npz.get(name).ok_or_else(|| bad(format!("no array '{name}'")))?;
        match a.to_f64().as_slice() {
            [v] if *v >= 1.0 && *v <= 65536.0 && v.fract() == 0.0 => Ok(*v as u32),
            v => Err(bad(format!("'{name}' = {v:?}, expected one integer in 1..=65536"))),
        }
    };
    let (width, height) = (scalar("width")?, scalar("height")?);
    let colors_f = colors.to_f64();
    let colour_scale = if matches!(colors.data, NpyData::U8(_)) { 255.0 } else { 1.0 };
    let mut rng = crate::rng::SplitMix64(options.seed);
    let mut next = move || rng.next_f64(); // U[0, 1)
    let mut scene = GaussianScene { sh_degree: 0, ..GaussianScene::default() };
    let logit = (f64::from(options.opacity) / (1.0 - f64::from(options.opacity))).ln() as f32;
    for (i, m) in means.to_f64().chunks_exact(3).enumerate() {
        if !m.iter().all(|v| (-2.0..=2.0).contains(v)) {
            continue;
        }
        let s = f64::from(options.scale_min) + next() * f64::from(options.scale_max - options.scale_min);
        let q = loop {
            let q = [0; 4].map(|_| 2.0 * next() - 1.0);
            let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
            if norm > 1e-3 && norm <= 1.0 {
                break q.map(|v| (v / norm) as f32);
            }
        };
        scene.means.push([m[0] as f32, m[1] as f32, m[2] as f32]);
        scene.log_scales.push([s.ln() as f32; 3]);
        scene.quats.push(q);
        scene.opacity_logits.push(logit);
        for c in &colors_f[3 * i..3 * i + 3] {
            scene.sh.push(((c / colour_scale - 0.5) / crate::reference::sh::SH_C0) as f32);
        }
    }
    let (vm, k) = (viewmats.to_f64(), ks.to_f64());
    let mut cameras = Vec::new();
    for (v, k) in vm.chunks_exact(16).zip(k.chunks_exact(9)) {
        let rows: Vec<f32> = v.iter().map(|&x| x as f32).collect();
        let w2c = Mat4::from_cols_slice(&rows).transpose(); // numpy is row-major
        let mut cam = Camera::new(width, height, k[0] as f32, k[4] as f32, w2c);
        cam.cx = k[2] as f32;
        cam.cy = k[5] as f32;
        cameras.push(cam);
    }
    Ok((scene, cameras))
}

/// `camera` for a `width`×`height` image of the same view: focal lengths and principal point
/// scaled per axis.
pub fn resized_camera(camera: &Camera, width: u32, height: u32) -> Camera {
    let (sx, sy) = (width as f32 / camera.width as f32, height as f32 / camera.height as f32);
    Camera { width, height, fx: camera.fx * sx, cx: camera.cx * sx, fy: camera.fy * sy, cy: camera.cy * sy, ..*camera }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn npy(descr: &str, shape: &str, body: &[u8]) -> Vec<u8> {
        let mut h = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}");
        while (10 + h.len() + 1) % 64 != 0 {
            h.push(' ');
        }
        h.push('\n');
        let mut out = b"\x93NUMPY\x01\x00".to_vec();
        out.extend_from_slice(&(h.len() as u16).to_le_bytes());
        out.extend_from_slice(h.as_bytes());
        out.extend_from_slice(body);
        out
    }

    #[test]
    fn npy_headers() {
        let a = parse_npy(&npy("<f4", "(2,)", &[0, 0, 128, 63, 0, 0, 0, 64])).unwrap();
        assert_eq!(a, NpyArray { shape: vec![2], data: NpyData::F32(vec![1.0, 2.0]) });
        let a = parse_npy(&npy("<i8", "()", &7i64.to_le_bytes())).unwrap();
        assert_eq!((a.shape.len(), a.to_f64()), (0, vec![7.0]));
        assert!(parse_npy(&npy("<f4", "(3,)", &[0; 8])).unwrap_err().contains("expected"));
        assert!(parse_npy(&npy(">f4", "(2,)", &[0; 8])).unwrap_err().contains("dtype"));
        assert!(parse_npy(b"\x93NUMPY\x01\x00\xff\x00{").unwrap_err().contains("truncated"));
        let mut fortran = npy("<f4", "(2,)", &[0; 8]);
        let at = fortran.windows(5).position(|w| w == b"False").unwrap();
        fortran[at..at + 5].copy_from_slice(b"True ");
        assert!(parse_npy(&fortran).unwrap_err().contains("fortran"));
        assert!(parse_npy(b"PK\x03\x04").unwrap_err().contains("magic"));
    }

    #[test]
    fn crc_of_check_string() {
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
    }

    #[test]
    fn written_npz_reads_back() {
        let (w, b) = ([1.5f32, -2.0, 3.25, 0.0, 7.0, -0.5], [0.125f32, 9.0]);
        let bytes = npz_f32_bytes(&[("weight", &[2, 3], &w), ("bias", &[2], &b)]).expect("write");
        let npz = parse_npz(Path::new("mem.npz"), &bytes).expect("read back");
        let weight = npz.get("weight").expect("weight");
        assert_eq!(weight.shape, vec![2, 3]);
        assert!(matches!(&weight.data, NpyData::F32(v) if v == &w));
        let bias = npz.get("bias").expect("bias");
        assert_eq!(bias.shape, vec![2]);
        assert!(matches!(&bias.data, NpyData::F32(v) if v == &b));
        assert!(npz_f32_bytes(&[("x", &[3], &w)]).is_err(), "shape that does not hold the values");
    }

    #[test]
    fn garbage_zip_is_an_error() {
        let p = Path::new("x.npz");
        assert!(parse_npz(p, b"").is_err());
        assert!(parse_npz(p, b"PK\x05\x06\0\0\0\0\x01\0\x01\0\xff\xff\0\0\0\0\0\0\0\0").is_err());
    }
}
