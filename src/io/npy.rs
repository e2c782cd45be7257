//! Feature maps as standalone NumPy `.npy` files (Feature 3DGS's per-image targets,
//! `<stem>.npy`), written back as `.npy`, and a PCA picture of a feature image.
//!
//! A feature map is **channel-major** `(C, h, w)` f32, C order (element `c·h·w + y·w + x`): the
//! layout of the rendered feature images and of a NumPy `(C, H, W)` array.
//!
//! - [`load_feature_npy`] reads `.npy` format 1.0/2.0/3.0 holding a C-order `(C, h, w)` array of
//!   little-endian `float32` (`<f4`) or `float16` (`<f2`, decoded exactly, subnormals included).
//!   Everything else (bad magic or version, a truncated header or body, trailing bytes, another
//!   dtype, `fortran_order: True`, not three dimensions, a zero dimension, a dimension beyond
//!   u32, any NaN or Inf value) is an `Error::Format` naming the file and what was wrong. It
//!   never panics on input.
//! - [`save_feature_npy`] writes a `<f4` `(C, H, W)` `.npy` (format 1.0, header padded to 64
//!   bytes as NumPy does) atomically; values are written as given.
//! - [`feature_pca_rgb`] / [`save_feature_pca_png`]: the first three principal components of the
//!   per-pixel C-vectors, each mapped to [0, 1] by its 1st–99th percentile, as an 8-bit RGB PNG.

use std::io::Write;
use std::path::{Path, PathBuf};

use super::npz::{parse_header, HeaderValue};
use super::{format_err, io_err, save_png_rgb, write_atomic};
use crate::error::{Error, Result};
use crate::rng::SplitMix64;

/// A channel-major `(channels, height, width)` f32 feature map.
#[derive(Clone, Debug, PartialEq)]
pub struct FeatureMap {
    pub channels: u32,
    pub height: u32,
    pub width: u32,
    /// `channels · height · width` values, `(c, y, x)` at `c·h·w + y·w + x`.
    pub data: Vec<f32>,
}

impl FeatureMap {
    /// Checks that the dimensions are nonzero and `data` holds `C·h·w` values.
    pub fn new(channels: u32, height: u32, width: u32, data: Vec<f32>) -> Result<Self> {
        let map = Self { channels, height, width, data };
        map.check()?;
        Ok(map)
    }

    fn check(&self) -> Result<()> {
        let n = self.channels as usize * self.height as usize * self.width as usize;
        if n == 0 || self.data.len() != n {
            return Err(Error::InvalidArgument(format!(
                "feature map ({}, {}, {}) with {} values",
                self.channels,
                self.height,
                self.width,
                self.data.len()
            )));
        }
        Ok(())
    }

    /// Pixels per channel, `h·w`.
    pub fn pixels(&self) -> usize {
        self.height as usize * self.width as usize
    }

    /// The `h·w` values of channel `c`.
    pub fn channel(&self, c: u32) -> &[f32] {
        let p = self.pixels();
        &self.data[c as usize * p..(c as usize + 1) * p]
    }
}

/// `dir/<stem of image>.npy`: where Feature 3DGS keeps the target of an image.
pub fn feature_npy_path(dir: &Path, image: &Path) -> PathBuf {
    let stem = image.file_stem().unwrap_or(image.as_os_str());
    let mut name = stem.to_os_string();
    name.push(".npy");
    dir.join(name)
}

/// IEEE binary16 to f32, exactly (every half value is an f32): zeros, subnormals, normals,
/// infinities and NaN (payload kept in the high mantissa bits).
pub fn f16_to_f32(h: u16) -> f32 {
    let sign = u32::from(h >> 15) << 31;
    let exp = u32::from((h >> 10) & 0x1f);
    let mant = u32::from(h & 0x3ff);
    let bits = match (exp, mant) {
        (0, 0) => sign,
        (0, _) => {
            // Subnormal: mant · 2⁻²⁴; shift the leading one into the implicit bit.
            let mut e = 127 - 15 + 1;
            let mut m = mant;
            while m & 0x400 == 0 {
                m <<= 1;
                e -= 1;
            }
            sign | (e << 23) | ((m & 0x3ff) << 13)
        }
        (31, _) => sign | 0x7f80_0000 | (mant << 13),
        _ => sign | ((exp + 127 - 15) << 23) | (mant << 13),
    };
    f32::from_bits(bits)
}

/// Reads a feature map `.npy` (see the module docs).
pub fn load_feature_npy(path: impl AsRef<Path>) -> Result<FeatureMap> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|e| io_err(path, e))?;
    parse_feature_npy(path, &bytes)
}

fn le_u16(b: &[u8], at: usize) -> Option<u16> {
    Some(u16::from_le_bytes(b.get(at..at + 2)?.try_into().ok()?))
}

fn le_u32(b: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_le_bytes(b.get(at..at + 4)?.try_into().ok()?))
}

/// Parses a feature map `.npy` held in memory (`path` names it in errors).
pub fn parse_feature_npy(path: &Path, bytes: &[u8]) -> Result<FeatureMap> {
    parse(bytes).map_err(|reason| format_err(path, format!("feature map .npy: {reason}")))
}

/// What a feature map `.npy`'s header says ([`read_feature_npy_info`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FeatureNpyInfo {
    pub channels: u32,
    pub height: u32,
    pub width: u32,
    /// `<f2` (else `<f4`).
    pub float16: bool,
}

/// Reads only the header of a feature map `.npy` and checks the file's size against it (so a
/// missing, truncated, over-long or mis-shaped file is found without reading the values; their
/// finiteness is [`load_feature_npy`]'s check). Errors as [`load_feature_npy`]'s.
pub fn read_feature_npy_info(path: impl AsRef<Path>) -> Result<FeatureNpyInfo> {
    use std::io::Read;
    let path = path.as_ref();
    let mut file = std::fs::File::open(path).map_err(|e| io_err(path, e))?;
    let len = file.metadata().map_err(|e| io_err(path, e))?.len();
    let mut head = vec![0u8; 12.min(len as usize)];
    file.read_exact(&mut head).map_err(|e| io_err(path, e))?;
    let header_len = match head.get(6) {
        Some(1) => le_u16(&head, 8).map_or(0, |v| v as usize + 10),
        Some(2 | 3) => le_u32(&head, 8).map_or(0, |v| v as usize + 12),
        _ => 0,
    };
    // A header longer than the file is parse_meta's "truncated header".
    let want = (header_len as u64).min(len).min(1 << 24) as usize;
    if want > head.len() {
        let mut rest = vec![0u8; want - head.len()];
        file.read_exact(&mut rest).map_err(|e| io_err(path, e))?;
        head.extend_from_slice(&rest);
    }
    parse_meta(&head, len as usize)
        .map(|(info, _)| info)
        .map_err(|reason| format_err(path, format!("feature map .npy: {reason}")))
}

/// The header of a feature map `.npy` whose first bytes are `bytes` (at least the header) and
/// whose whole length is `file_len`: the shape and dtype, and where the values start.
fn parse_meta(bytes: &[u8], file_len: usize) -> std::result::Result<(FeatureNpyInfo, usize), String> {
    if !bytes.starts_with(b"\x93NUMPY") {
        return Err("not an .npy file (bad magic)".into());
    }
    let truncated = || format!("truncated header ({file_len} bytes in the file)");
    let major = *bytes.get(6).ok_or_else(truncated)?;
    let (header_len, start): (usize, usize) = match major {
        1 => (le_u16(bytes, 8).ok_or_else(truncated)? as usize, 10),
        2 | 3 => (le_u32(bytes, 8).ok_or_else(truncated)? as usize, 12),
        v => return Err(format!("format version {v} (1, 2 or 3 supported)")),
    };
    let header = bytes.get(start..start.saturating_add(header_len)).ok_or_else(truncated)?;
    let header = std::str::from_utf8(header).map_err(|_| "header is not text".to_string())?;
    let dict = parse_header(header)?;
    let field =
        |key: &str| dict.iter().find(|(k, _)| k == key).map(|(_, v)| v).ok_or_else(|| format!("header lacks '{key}'"));
    let HeaderValue::Str(descr) = field("descr")? else {
        return Err("'descr' is not a string".into());
    };
    let item = match descr.as_str() {
        "<f4" => 4,
        "<f2" => 2,
        d => return Err(format!("dtype {d:?} (a feature map is float32 '<f4' or float16 '<f2')")),
    };
    match field("fortran_order")? {
        HeaderValue::Bool(false) => {}
        HeaderValue::Bool(true) => return Err("fortran_order True (C order expected)".into()),
        _ => return Err("'fortran_order' is not True/False".into()),
    }
    let HeaderValue::Tuple(shape) = field("shape")? else {
        return Err("'shape' is not a tuple".into());
    };
    let &[c, h, w] = shape.as_slice() else {
        return Err(format!("shape {shape:?} has {} dimensions; a feature map is (C, h, w)", shape.len()));
    };
    if c == 0 || h == 0 || w == 0 {
        return Err(format!("shape ({c}, {h}, {w}) has a zero dimension"));
    }
    let dims = [c, h, w].map(u32::try_from);
    let [Ok(c32), Ok(h32), Ok(w32)] = dims else {
        return Err(format!("shape ({c}, {h}, {w}) has a dimension beyond u32"));
    };
    let count = c.checked_mul(h).and_then(|v| v.checked_mul(w)).ok_or_else(|| format!("shape {shape:?} overflows"))?;
    let want = count.checked_mul(item).ok_or_else(|| format!("shape {shape:?} overflows"))?;
    let body = file_len.saturating_sub(start + header_len);
    if body < want {
        return Err(format!("truncated data: {body} bytes for shape ({c}, {h}, {w}) of {descr}, {want} expected"));
    }
    if body > want {
        return Err(format!(
            "{body} data bytes for shape ({c}, {h}, {w}) of {descr}, {want} expected ({} extra)",
            body - want
        ));
    }
    let info = FeatureNpyInfo { channels: c32, height: h32, width: w32, float16: item == 2 };
    Ok((info, start + header_len))
}

fn parse(bytes: &[u8]) -> std::result::Result<FeatureMap, String> {
    let (info, start) = parse_meta(bytes, bytes.len())?;
    let (h, w) = (info.height as usize, info.width as usize);
    let item = if info.float16 { 2 } else { 4 };
    let body = &bytes[start..];
    let data: Vec<f32> = if item == 4 {
        body.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect()
    } else {
        body.chunks_exact(2).map(|b| f16_to_f32(u16::from_le_bytes([b[0], b[1]]))).collect()
    };
    if let Some(bad) = data.iter().position(|v| !v.is_finite()) {
        let count = data.iter().filter(|v| !v.is_finite()).count();
        let (ci, rem) = (bad / (h * w), bad % (h * w));
        return Err(format!(
            "element (c {ci}, y {}, x {}) is {} ({count} non-finite values in all)",
            rem / w,
            rem % w,
            data[bad]
        ));
    }
    Ok(FeatureMap { channels: info.channels, height: info.height, width: info.width, data })
}

/// The bytes of a format-1.0 `<f4` `.npy` of `map` (header padded to a multiple of 64 bytes).
pub fn feature_npy_bytes(map: &FeatureMap) -> Result<Vec<u8>> {
    map.check()?;
    npy_f32_bytes(&[map.channels as usize, map.height as usize, map.width as usize], &map.data)
}

/// The bytes of a format-1.0 `<f4` `.npy` of `data` in C order with `shape` (header padded to a
/// multiple of 64 bytes, as NumPy writes it).
pub fn npy_f32_bytes(shape: &[usize], data: &[f32]) -> Result<Vec<u8>> {
    npy_bytes("<f4", shape, data.len(), data.iter().map(|v| v.to_le_bytes()))
}

/// [`npy_f32_bytes`] for `<i4` (int32) data.
pub fn npy_i32_bytes(shape: &[usize], data: &[i32]) -> Result<Vec<u8>> {
    npy_bytes("<i4", shape, data.len(), data.iter().map(|v| v.to_le_bytes()))
}

fn npy_bytes(descr: &str, shape: &[usize], len: usize, words: impl Iterator<Item = [u8; 4]>) -> Result<Vec<u8>> {
    let count = shape.iter().try_fold(1usize, |a, &d| a.checked_mul(d));
    if count != Some(len) {
        return Err(Error::InvalidArgument(format!(".npy of shape {shape:?} with {len} values")));
    }
    let dims: Vec<String> = shape.iter().map(ToString::to_string).collect();
    let tuple = match dims.len() {
        1 => format!("({},)", dims[0]),
        _ => format!("({})", dims.join(", ")),
    };
    let mut header = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {tuple}, }}");
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let header_len = u16::try_from(header.len())
        .map_err(|_| Error::InvalidArgument(format!(".npy header for shape {shape:?} is too long")))?;
    let mut out = Vec::with_capacity(10 + header.len() + 4 * len);
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&header_len.to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    for w in words {
        out.extend_from_slice(&w);
    }
    Ok(out)
}

/// Writes `data` as an int32 `.npy` of `shape` (C order), atomically.
pub fn save_npy_i32(path: impl AsRef<Path>, shape: &[usize], data: &[i32]) -> Result<()> {
    let bytes = npy_i32_bytes(shape, data)?;
    write_atomic(path.as_ref(), |w| w.write_all(&bytes))
}

/// Writes `data` as a float32 `.npy` of `shape` (C order), atomically.
pub fn save_npy_f32(path: impl AsRef<Path>, shape: &[usize], data: &[f32]) -> Result<()> {
    let bytes = npy_f32_bytes(shape, data)?;
    write_atomic(path.as_ref(), |w| w.write_all(&bytes))
}

/// Writes `map` as a float32 `(C, H, W)` `.npy`, atomically.
pub fn save_feature_npy(path: impl AsRef<Path>, map: &FeatureMap) -> Result<()> {
    let bytes = feature_npy_bytes(map)?;
    write_atomic(path.as_ref(), |w| w.write_all(&bytes))
}

/// At most this many pixels enter the covariance (evenly spaced; all of them when there are
/// fewer): `clamp(2²⁸ / C², 4096, 65536)`, so the covariance costs at most ~2²⁸ multiply-adds.
pub fn pca_sample_count(channels: u32, pixels: usize) -> usize {
    let c2 = (channels as usize).pow(2).max(1);
    ((1usize << 28) / c2).clamp(4096, 65536).min(pixels)
}

/// The principal components of a feature image's per-pixel C-vectors.
#[derive(Clone, Debug, PartialEq)]
pub struct FeaturePca {
    /// Mean C-vector of the sampled pixels.
    pub mean: Vec<f64>,
    /// Up to three unit components (`min(3, C)`), by decreasing variance, each with its
    /// largest-magnitude coefficient positive (the first such on ties).
    pub components: Vec<Vec<f64>>,
    /// The variance along each component.
    pub variances: Vec<f64>,
}

/// Eigen-decomposition of the symmetric `n × n` matrix `a` (row-major) by cyclic Jacobi
/// rotations: `(values, vectors)` with the eigenvalues in decreasing order and `vectors[j]` the
/// unit eigenvector of `values[j]`. Deterministic; O(n³) per sweep (meant for small n).
pub fn symmetric_eigen(a: &[f64], n: usize) -> (Vec<f64>, Vec<Vec<f64>>) {
    let mut m = a.to_vec();
    let mut v = vec![0.0; n * n];
    for i in 0..n {
        v[i * n + i] = 1.0;
    }
    let scale: f64 = m.iter().map(|x| x * x).sum::<f64>().sqrt();
    for _sweep in 0..100 {
        let off: f64 = (0..n)
            .flat_map(|i| (0..n).filter(move |&j| j != i).map(move |j| (i, j)))
            .map(|(i, j)| m[i * n + j].powi(2))
            .sum();
        if off.sqrt() <= 1e-15 * scale || scale == 0.0 {
            break;
        }
        for p in 0..n {
            for q in p + 1..n {
                let apq = m[p * n + q];
                if apq == 0.0 {
                    continue;
                }
                let (app, aqq) = (m[p * n + p], m[q * n + q]);
                let theta = (aqq - app) / (2.0 * apq);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for k in 0..n {
                    let (akp, akq) = (m[k * n + p], m[k * n + q]);
                    m[k * n + p] = c * akp - s * akq;
                    m[k * n + q] = s * akp + c * akq;
                }
                for k in 0..n {
                    let (apk, aqk) = (m[p * n + k], m[q * n + k]);
                    m[p * n + k] = c * apk - s * aqk;
                    m[q * n + k] = s * apk + c * aqk;
                }
                for k in 0..n {
                    let (vkp, vkq) = (v[k * n + p], v[k * n + q]);
                    v[k * n + p] = c * vkp - s * vkq;
                    v[k * n + q] = s * vkp + c * vkq;
                }
            }
        }
    }
    let mut order: Vec<usize> = (0..n).collect();
    // Stable: equal eigenvalues keep their index order.
    order.sort_by(|&i, &j| m[j * n + j].total_cmp(&m[i * n + i]));
    let values = order.iter().map(|&j| m[j * n + j]).collect();
    let vectors = order.iter().map(|&j| (0..n).map(|k| v[k * n + j]).collect()).collect();
    (values, vectors)
}

/// Orthonormalises the columns `q` (each of length `n`) in order by modified Gram–Schmidt; a
/// column that (numerically) lies in the span of the earlier ones is replaced by the first unit
/// axis that does not.
fn orthonormalise(q: &mut [Vec<f64>], n: usize) {
    for j in 0..q.len() {
        let mut candidate = 0;
        loop {
            let before = norm(&q[j]);
            for i in 0..j {
                let d = dot(&q[i], &q[j]);
                let qi = q[i].clone();
                q[j].iter_mut().zip(&qi).for_each(|(a, b)| *a -= d * b);
            }
            let after = norm(&q[j]);
            if after > 1e-10 * before && after > 0.0 {
                q[j].iter_mut().for_each(|a| *a /= after);
                break;
            }
            // Degenerate: restart from the next unit axis.
            q[j] = (0..n).map(|k| if k == candidate { 1.0 } else { 0.0 }).collect();
            candidate += 1;
            if candidate > n {
                break; // cannot happen for q.len() ≤ n
            }
        }
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn norm(a: &[f64]) -> f64 {
    dot(a, a).sqrt()
}

fn mat_vec(a: &[f64], n: usize, x: &[f64]) -> Vec<f64> {
    (0..n).map(|i| dot(&a[i * n..(i + 1) * n], x)).collect()
}

/// The leading `k` eigenpairs of the symmetric positive semi-definite `n × n` matrix `a` by
/// subspace iteration on `min(n, k + 5)` vectors with a Rayleigh–Ritz step (Jacobi on the small
/// projected matrix) every iteration, from a fixed pseudo-random start: deterministic, exact when
/// `n ≤ k + 5` (the subspace is everything), at most 300 iterations otherwise.
pub fn leading_eigen(a: &[f64], n: usize, k: usize) -> (Vec<f64>, Vec<Vec<f64>>) {
    let k = k.min(n);
    let m = n.min(k + 5);
    let mut rng = SplitMix64(0x5043_415f_7669_7a00);
    let mut q: Vec<Vec<f64>> = (0..m).map(|_| (0..n).map(|_| rng.next_f64() - 0.5).collect()).collect();
    orthonormalise(&mut q, n);
    let mut previous: Option<Vec<Vec<f64>>> = None;
    let mut result = (Vec::new(), Vec::new());
    for _ in 0..300 {
        let z: Vec<Vec<f64>> = q.iter().map(|col| mat_vec(a, n, col)).collect();
        let mut b = vec![0.0; m * m];
        for i in 0..m {
            for j in 0..m {
                b[i * m + j] = 0.5 * (dot(&q[i], &z[j]) + dot(&q[j], &z[i]));
            }
        }
        let (values, u) = symmetric_eigen(&b, m);
        let vectors: Vec<Vec<f64>> =
            u[..k].iter().map(|uj| (0..n).map(|r| (0..m).map(|i| q[i][r] * uj[i]).sum()).collect()).collect();
        let converged = m == n
            || previous.as_ref().is_some_and(|p| p.iter().zip(&vectors).all(|(a, b)| 1.0 - dot(a, b).abs() < 1e-13));
        result = (values[..k].to_vec(), vectors.clone());
        if converged {
            break;
        }
        previous = Some(vectors);
        q = z;
        orthonormalise(&mut q, n);
    }
    result
}

/// PCA of `map`'s per-pixel C-vectors (the covariance over [`pca_sample_count`] evenly spaced
/// pixels, in f64). Fails on a malformed map or a non-finite value.
pub fn feature_pca(map: &FeatureMap) -> Result<FeaturePca> {
    map.check()?;
    if let Some(i) = map.data.iter().position(|v| !v.is_finite()) {
        return Err(Error::InvalidArgument(format!("PCA of a feature map: value {i} is {}", map.data[i])));
    }
    let (c, p) = (map.channels as usize, map.pixels());
    let samples = pca_sample_count(map.channels, p);
    let pixel_of = |s: usize| (s as u128 * p as u128 / samples as u128) as usize;
    let at = |ch: usize, px: usize| f64::from(map.data[ch * p + px]);
    let mut mean = vec![0.0; c];
    for s in 0..samples {
        for (ch, m) in mean.iter_mut().enumerate() {
            *m += at(ch, pixel_of(s));
        }
    }
    mean.iter_mut().for_each(|m| *m /= samples as f64);
    let mut cov = vec![0.0; c * c];
    let mut x = vec![0.0; c];
    for s in 0..samples {
        let px = pixel_of(s);
        for (ch, v) in x.iter_mut().enumerate() {
            *v = at(ch, px) - mean[ch];
        }
        for i in 0..c {
            for j in i..c {
                cov[i * c + j] += x[i] * x[j];
            }
        }
    }
    for i in 0..c {
        for j in i..c {
            let v = cov[i * c + j] / samples as f64;
            cov[i * c + j] = v;
            cov[j * c + i] = v;
        }
    }
    let (variances, mut components) = leading_eigen(&cov, c, 3);
    for v in &mut components {
        let big = v.iter().enumerate().fold(0, |best, (i, x)| if x.abs() > v[best].abs() { i } else { best });
        if v[big] < 0.0 {
            v.iter_mut().for_each(|x| *x = -*x);
        }
    }
    Ok(FeaturePca { mean, components, variances })
}

/// The `q`-th percentile (0..=100) of sorted values, linearly interpolated between order
/// statistics (NumPy's default).
fn percentile(sorted: &[f64], q: f64) -> f64 {
    let pos = q / 100.0 * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

/// The PCA picture of `map`: interleaved RGB in [0, 1], `h × w × 3`, row-major. Channel `j` is
/// the projection of each pixel's (centred) C-vector on component `j`, mapped linearly so that
/// its 1st percentile is 0 and its 99th is 1, clamped; a component with no spread (99th = 1st)
/// and the components a map of 1 or 2 channels lacks are 0.
pub fn feature_pca_rgb(map: &FeatureMap) -> Result<Vec<f32>> {
    let pca = feature_pca(map)?;
    let p = map.pixels();
    let mut rgb = vec![0.0f32; 3 * p];
    for (j, v) in pca.components.iter().enumerate() {
        let proj: Vec<f64> = (0..p)
            .map(|px| v.iter().enumerate().map(|(ch, vc)| (f64::from(map.data[ch * p + px]) - pca.mean[ch]) * vc).sum())
            .collect();
        let mut sorted = proj.clone();
        sorted.sort_by(f64::total_cmp);
        let (lo, hi) = (percentile(&sorted, 1.0), percentile(&sorted, 99.0));
        if hi > lo {
            for (px, y) in proj.iter().enumerate() {
                rgb[3 * px + j] = ((y - lo) / (hi - lo)).clamp(0.0, 1.0) as f32;
            }
        }
    }
    Ok(rgb)
}

/// Writes [`feature_pca_rgb`] of `map` as an 8-bit RGB PNG (atomically).
pub fn save_feature_pca_png(path: impl AsRef<Path>, map: &FeatureMap) -> Result<()> {
    let rgb = feature_pca_rgb(map)?;
    save_png_rgb(path, map.width, map.height, &rgb)
}
