//! Niantic's SPZ compressed format (layout as in nianticlabs/spz `load-spz.cc`).
//!
//! Versions 2 and 3 are one gzip stream holding a 16-byte header (magic `0x5053474e` "NGSP",
//! version u32, numPoints u32, shDegree u8, fractionalBits u8, flags u8, reserved u8) then,
//! attribute by attribute: positions (3 × 24-bit signed fixed point, `/ 2^fractionalBits`),
//! alphas (u8, `sigmoid(opacity)·255`), colours (3 × u8, `dc·0.15·255 + 127.5`), scales
//! (3 × u8, `(log_scale + 10)·16`), rotations (v2: x, y, z as `(q+1)·127.5` with w ≥ 0
//! derived; v3: "smallest three", 4 bytes), SH rest (u8, `x·128 + 128`, ordered
//! [point][coefficient][rgb]). Version 4 puts a 32-byte header (adding numStreams and
//! tocByteOffset), a table of (compressed, uncompressed) u64 sizes and one zstd stream per
//! non-empty attribute in the same order. An un-gzipped v2/v3 payload is also read.
//!
//! SPZ stores RUB coordinates (y up, z back); the engine's scenes (like the Inria PLY) are RDF,
//! so positions get (x, −y, −z), quaternions the matching flip and SH the per-coefficient signs
//! of that reflection, on load and on save (as spz's own PLY tools do).
//!
//! Saving writes version 3 (gzip), SH degree ≤ 3 (SH quantised to 5 bits for degree 1 and
//! 4 bits beyond, spz's defaults), fractionalBits 12 or fewer if a position needs the range.
//! Extra attributes are dropped with a note; a surfel scene is refused. Empty scenes are
//! refused on save and on load (spz's own loader refuses numPoints 0).

use std::io::{Read, Write};
use std::path::Path;

use super::ply::OPACITY_LOGIT_CLAMP;
use super::splat_format::{check_encodable, dropped_extras};
use super::{format_err, io_err, write_atomic};
use crate::error::{Error, Result};
use crate::scene::{sh_coeffs, GaussianScene, SplatKind};

/// "NGSP" read as a little-endian u32.
pub const SPZ_MAGIC: u32 = 0x5053_474e;
/// The version [`save_spz`] writes.
pub const SPZ_WRITE_VERSION: u32 = 3;
const COLOR_SCALE: f32 = 0.15;
const SQRT1_2: f32 = std::f32::consts::FRAC_1_SQRT_2;
/// Deflate and zstd cannot expand more than about this; a header claiming more points than the
/// compressed bytes could hold is refused before anything is allocated.
const MAX_RATIO: u64 = 1100;
/// SH sign flips of the RUB ↔ RDF reflection (y → −y, z → −z), per SH-rest coefficient, as
/// spz's `coordinateConverter` derives them.
const FLIP_SH: [f32; 15] = [-1., -1., 1., -1., 1., 1., -1., 1., -1., 1., -1., -1., 1., -1., 1.];

/// A decoded SPZ file: the scene, its header and non-fatal remarks.
#[derive(Clone, Debug, PartialEq)]
pub struct LoadedSpz {
    pub scene: GaussianScene,
    pub version: u32,
    pub fractional_bits: u8,
    pub antialiased: bool,
    pub warnings: Vec<String>,
}

#[derive(Clone, Copy, Debug)]
struct Header {
    version: u32,
    n: usize,
    sh_degree: u32,
    fractional_bits: u8,
    flags: u8,
}

impl Header {
    fn rotation_bytes(&self) -> usize {
        if self.version >= 3 {
            4
        } else {
            3
        }
    }
    /// Per-attribute byte counts, in file order (positions, alphas, colours, scales,
    /// rotations, SH).
    fn sizes(&self) -> [usize; 6] {
        let n = self.n;
        [n * 9, n, n * 3, n * 3, n * self.rotation_bytes(), n * (sh_coeffs(self.sh_degree) - 1) * 3]
    }
}

fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

fn u64_at(b: &[u8], at: usize) -> u64 {
    u64::from_le_bytes(b[at..at + 8].try_into().unwrap())
}

/// Parses and checks the fields every version shares; `compressed` bounds the point count.
fn parse_header(path: &Path, b: &[u8], compressed: usize, ngsp: bool) -> Result<Header> {
    let magic = u32_at(b, 0);
    if magic != SPZ_MAGIC {
        return Err(format_err(path, format!("not an SPZ file: magic {magic:#010x}, expected 0x5053474e (NGSP)")));
    }
    let version = u32_at(b, 4);
    let ok = if ngsp { version == 4 } else { version == 2 || version == 3 };
    if !ok {
        let what = if ngsp {
            "an uncompressed NGSP header needs version 4 (or 2/3 raw)"
        } else {
            "gzip SPZ is version 2 or 3"
        };
        return Err(format_err(path, format!("unsupported SPZ version {version} ({what})")));
    }
    let n = u32_at(b, 8) as u64;
    if n == 0 {
        return Err(format_err(path, "the SPZ file holds no points (numPoints 0)"));
    }
    if n > compressed as u64 * MAX_RATIO / 9 {
        return Err(format_err(
            path,
            format!("numPoints {n} cannot fit in a file of {compressed} bytes (corrupt header)"),
        ));
    }
    let sh_degree = b[12] as u32;
    if sh_degree > 3 {
        return Err(format_err(path, format!("SH degree {sh_degree} is not supported (0..=3)")));
    }
    let fractional_bits = b[13];
    if fractional_bits > 23 {
        return Err(format_err(path, format!("fractionalBits {fractional_bits} is out of range (0..=23)")));
    }
    Ok(Header { version, n: n as usize, sh_degree, fractional_bits, flags: b[14] })
}

/// Reads an SPZ file (see the module doc). Errors name the file: wrong magic, unknown
/// version, a point count the file cannot hold, truncated or corrupt streams, trailing bytes
/// in v4, NaN values.
pub fn load_spz(path: impl AsRef<Path>) -> Result<LoadedSpz> {
    let path = path.as_ref();
    if path.is_dir() {
        return Err(format_err(path, "is a folder, not an SPZ file"));
    }
    let bytes = std::fs::read(path).map_err(|e| io_err(path, e))?;
    decode_spz(path, &bytes)
}

/// Decodes SPZ bytes; `path` only names the file in errors.
pub fn decode_spz(path: &Path, bytes: &[u8]) -> Result<LoadedSpz> {
    let mut warnings = Vec::new();
    let (header, payload) = if bytes.starts_with(&[0x1f, 0x8b]) {
        let mut gz = flate2::read::GzDecoder::new(bytes);
        let mut head = [0u8; 16];
        gz.read_exact(&mut head).map_err(|e| format_err(path, format!("gzip stream: header: {e}")))?;
        let h = parse_header(path, &head, bytes.len(), false)?;
        let total: usize = h.sizes().iter().sum();
        let mut body = Vec::new();
        // At most one byte more than the header asks for: a longer stream is noticed, never
        // read whole.
        (&mut gz)
            .take(total as u64 + 1)
            .read_to_end(&mut body)
            .map_err(|e| format_err(path, format!("gzip stream: {e}")))?;
        if body.len() < total {
            return Err(format_err(
                path,
                format!("truncated: {} points need {total} bytes of data, the stream holds {}", h.n, body.len()),
            ));
        }
        if body.len() > total {
            warnings.push("data after the last attribute (extensions?) ignored".to_string());
            body.truncate(total);
        }
        (h, body)
    } else if bytes.len() >= 16 && u32_at(bytes, 0) == SPZ_MAGIC && matches!(u32_at(bytes, 4), 2 | 3) {
        let h = parse_header(path, bytes, bytes.len(), false)?;
        let total: usize = h.sizes().iter().sum();
        if bytes.len() - 16 < total {
            return Err(format_err(
                path,
                format!("truncated: {} points need {total} bytes of data, the file holds {}", h.n, bytes.len() - 16),
            ));
        }
        warnings.push("an un-gzipped (raw) SPZ payload; other tools may not read it".to_string());
        if bytes.len() - 16 > total {
            warnings.push("data after the last attribute ignored".to_string());
        }
        (h, bytes[16..16 + total].to_vec())
    } else if bytes.len() >= 4 && u32_at(bytes, 0) == SPZ_MAGIC {
        if bytes.len() < 32 {
            return Err(format_err(path, format!("truncated: {} bytes, an NGSP header is 32", bytes.len())));
        }
        let h = parse_header(path, bytes, bytes.len(), true)?;
        let body = read_ngsp_streams(path, bytes, &h)?;
        (h, body)
    } else {
        return Err(format_err(path, "not an SPZ file (neither a gzip stream nor the NGSP magic)"));
    };
    let scene = unpack(&header, &payload, &mut warnings)?;
    if header.flags & 1 != 0 {
        warnings.push("the file is flagged antialiased (trained with a mip filter); rendered without one".to_string());
    }
    Ok(LoadedSpz {
        scene,
        version: header.version,
        fractional_bits: header.fractional_bits,
        antialiased: header.flags & 1 != 0,
        warnings,
    })
}

/// The v4 streams, decompressed and concatenated in file order.
fn read_ngsp_streams(path: &Path, b: &[u8], h: &Header) -> Result<Vec<u8>> {
    let num_streams = b[15] as usize;
    let toc = u32_at(b, 16) as usize;
    let sizes: Vec<usize> = h.sizes().into_iter().filter(|&s| s > 0).collect();
    if num_streams != sizes.len() {
        return Err(format_err(
            path,
            format!("{num_streams} streams, {} expected for SH degree {}", sizes.len(), h.sh_degree),
        ));
    }
    if toc < 32 || toc.checked_add(num_streams * 16).is_none_or(|end| end > b.len()) {
        return Err(format_err(path, format!("table of contents at byte {toc} does not fit the file")));
    }
    let mut offset = toc + num_streams * 16;
    let mut out = Vec::with_capacity(sizes.iter().sum());
    const NAMES: [&str; 6] = ["positions", "alphas", "colors", "scales", "rotations", "sh"];
    for (i, &want) in sizes.iter().enumerate() {
        let compressed = u64_at(b, toc + 16 * i);
        let uncompressed = u64_at(b, toc + 16 * i + 8);
        let name = NAMES[i];
        if uncompressed != want as u64 {
            return Err(format_err(
                path,
                format!("stream {i} ({name}): {uncompressed} bytes uncompressed, {want} expected for {} points", h.n),
            ));
        }
        if compressed > (b.len() - offset) as u64 {
            return Err(format_err(path, format!("stream {i} ({name}) runs past the end of the file (truncated)")));
        }
        let chunk = &b[offset..offset + compressed as usize];
        offset += compressed as usize;
        let start = out.len();
        let mut dec = ruzstd::decoding::StreamingDecoder::new(chunk)
            .map_err(|e| format_err(path, format!("stream {i} ({name}): zstd: {e}")))?;
        (&mut dec)
            .take(want as u64 + 1)
            .read_to_end(&mut out)
            .map_err(|e| format_err(path, format!("stream {i} ({name}): zstd: {e}")))?;
        if out.len() - start != want {
            return Err(format_err(
                path,
                format!("stream {i} ({name}): decompressed to {} bytes, {want} expected", out.len() - start),
            ));
        }
    }
    if offset != b.len() {
        return Err(format_err(path, format!("{} bytes after the last stream", b.len() - offset)));
    }
    Ok(out)
}

fn unpack(h: &Header, data: &[u8], warnings: &mut Vec<String>) -> Result<GaussianScene> {
    let n = h.n;
    let [sp, sa, sc, ss, sr, _] = h.sizes();
    let (pos, rest) = data.split_at(sp);
    let (alphas, rest) = rest.split_at(sa);
    let (colors, rest) = rest.split_at(sc);
    let (scales, rest) = rest.split_at(ss);
    let (rots, sh_bytes) = rest.split_at(sr);
    let rest_coeffs = sh_coeffs(h.sh_degree) - 1;
    let step = 1.0 / (1u32 << h.fractional_bits) as f32;
    let flip_p = [1.0, -1.0, -1.0];
    let mut scene = GaussianScene {
        means: Vec::with_capacity(n),
        log_scales: Vec::with_capacity(n),
        quats: Vec::with_capacity(n),
        opacity_logits: Vec::with_capacity(n),
        sh_degree: h.sh_degree,
        sh: Vec::with_capacity(n * (rest_coeffs + 1) * 3),
        extra: Vec::new(),
    };
    let mut clamped = 0usize;
    for i in 0..n {
        let mut mean = [0.0f32; 3];
        for (k, m) in mean.iter_mut().enumerate() {
            let b = &pos[(i * 3 + k) * 3..];
            let raw = (b[0] as i32 | (b[1] as i32) << 8 | (b[2] as i32) << 16) << 8 >> 8;
            *m = raw as f32 * step * flip_p[k];
        }
        scene.means.push(mean);
        scene.log_scales.push([0, 1, 2].map(|k| scales[i * 3 + k] as f32 / 16.0 - 10.0));
        let a = alphas[i] as f32 / 255.0;
        let logit = (a / (1.0 - a)).ln();
        if !logit.is_finite() {
            clamped += 1;
        }
        scene.opacity_logits.push(logit.clamp(-OPACITY_LOGIT_CLAMP, OPACITY_LOGIT_CLAMP));
        // xyzw as spz stores it.
        let mut q = [0.0f32; 4];
        if h.version >= 3 {
            let r = &rots[i * 4..i * 4 + 4];
            let mut comp = u32::from_le_bytes([r[0], r[1], r[2], r[3]]);
            let largest = (comp >> 30) as usize;
            let mut sum = 0.0;
            for k in (0..4).rev() {
                if k != largest {
                    let mag = (comp & 511) as f32;
                    let neg = (comp >> 9) & 1 == 1;
                    comp >>= 10;
                    let v = SQRT1_2 * mag / 511.0;
                    q[k] = if neg { -v } else { v };
                    sum += v * v;
                }
            }
            q[largest] = (1.0 - sum).max(0.0).sqrt();
        } else {
            let r = &rots[i * 3..i * 3 + 3];
            for k in 0..3 {
                q[k] = r[k] as f32 / 127.5 - 1.0;
            }
            q[3] = (1.0 - (q[0] * q[0] + q[1] * q[1] + q[2] * q[2])).max(0.0).sqrt();
        }
        // RUB → RDF: x stays, y and z flip; the scene stores (w, x, y, z).
        scene.quats.push([q[3], q[0], -q[1], -q[2]]);
        for k in 0..3 {
            scene.sh.push((colors[i * 3 + k] as f32 / 255.0 - 0.5) / COLOR_SCALE);
        }
        for j in 0..rest_coeffs {
            for c in 0..3 {
                let b = sh_bytes[(i * rest_coeffs + j) * 3 + c];
                scene.sh.push((b as f32 - 128.0) / 128.0 * FLIP_SH[j]);
            }
        }
    }
    if clamped > 0 {
        warnings.push(format!(
            "{clamped} points have alpha 0 or 255 (opacity logit ±inf); clamped to ±{OPACITY_LOGIT_CLAMP}"
        ));
    }
    Ok(scene)
}

fn to_u8(x: f32) -> u8 {
    x.round().clamp(0.0, 255.0) as u8
}

fn quantize_sh(x: f32, bucket: i32) -> u8 {
    let q = (x * 128.0).round() as i32 + 128;
    ((q + bucket / 2) / bucket * bucket).clamp(0, 255) as u8
}

/// What saving `scene` as SPZ drops, as notes for the user.
pub fn spz_dropped(scene: &GaussianScene) -> Vec<String> {
    dropped_extras(scene, "SPZ").into_iter().collect()
}

/// The largest fractionalBits (≤ 12) whose 24-bit range holds every position, or an error.
fn fractional_bits_for(scene: &GaussianScene) -> Result<u8> {
    let max = scene.means.iter().flatten().fold(0.0f32, |m, v| m.max(v.abs()));
    let limit = ((1 << 23) - 1) as f32;
    (0..=12u8).rev().find(|&b| (max * (1u32 << b) as f32).round() <= limit).ok_or_else(|| {
        Error::InvalidArgument(format!("SPZ: a position of magnitude {max} exceeds the 24-bit fixed-point range"))
    })
}

/// Encodes `scene` as SPZ version 3 (gzip; see the module doc).
pub fn encode_spz(scene: &GaussianScene, kind: SplatKind) -> Result<Vec<u8>> {
    check_encodable(scene, kind, "SPZ")?;
    let n = scene.len();
    let n32 = u32::try_from(n).map_err(|_| Error::InvalidArgument(format!("SPZ: {n} points exceed u32")))?;
    let bits = fractional_bits_for(scene)?;
    let scale = (1u32 << bits) as f32;
    let coeffs = scene.coeffs();
    let rest = coeffs - 1;
    let mut pos = Vec::with_capacity(n * 9);
    let mut alphas = Vec::with_capacity(n);
    let mut colors = Vec::with_capacity(n * 3);
    let mut scales = Vec::with_capacity(n * 3);
    let mut rots = Vec::with_capacity(n * 4);
    let mut sh = Vec::with_capacity(n * rest * 3);
    for i in 0..n {
        for (k, f) in [1.0f32, -1.0, -1.0].into_iter().enumerate() {
            let v = (scene.means[i][k] * f * scale).round() as i32;
            pos.extend_from_slice(&v.to_le_bytes()[..3]);
        }
        alphas.push(to_u8(255.0 / (1.0 + (-scene.opacity_logits[i]).exp())));
        let base = i * coeffs * 3;
        for c in 0..3 {
            colors.push(to_u8(scene.sh[base + c] * (COLOR_SCALE * 255.0) + 127.5));
        }
        for l in scene.log_scales[i] {
            scales.push(to_u8((l + 10.0) * 16.0));
        }
        let [w, x, y, z] = scene.quats[i];
        let norm = (w * w + x * x + y * y + z * z).sqrt();
        // RDF → RUB, xyzw.
        let q = [x / norm, -y / norm, -z / norm, w / norm];
        let largest = (1..4).fold(0, |m, k| if q[k].abs() > q[m].abs() { k } else { m });
        let negate = q[largest] < 0.0;
        let mut comp = largest as u32;
        for (k, &v) in q.iter().enumerate() {
            if k != largest {
                let neg = ((v < 0.0) ^ negate) as u32;
                let mag = ((511.0 * (v.abs() / SQRT1_2) + 0.5) as u32).min(511);
                comp = (comp << 10) | (neg << 9) | mag;
            }
        }
        rots.extend_from_slice(&comp.to_le_bytes());
        for (j, &flip) in FLIP_SH[..rest].iter().enumerate() {
            let bucket = if j < 3 { 8 } else { 16 };
            for c in 0..3 {
                sh.push(quantize_sh(scene.sh[base + (j + 1) * 3 + c] * flip, bucket));
            }
        }
    }
    let mut raw =
        Vec::with_capacity(16 + pos.len() + alphas.len() + colors.len() + scales.len() + rots.len() + sh.len());
    raw.extend_from_slice(&SPZ_MAGIC.to_le_bytes());
    raw.extend_from_slice(&SPZ_WRITE_VERSION.to_le_bytes());
    raw.extend_from_slice(&n32.to_le_bytes());
    raw.extend_from_slice(&[scene.sh_degree as u8, bits, 0, 0]);
    for part in [&pos, &alphas, &colors, &scales, &rots, &sh] {
        raw.extend_from_slice(part);
    }
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    gz.write_all(&raw).and_then(|_| gz.finish()).map_err(|e| Error::InvalidArgument(format!("SPZ: gzip: {e}")))
}

/// The uncompressed v2/v3 payload (header and attributes) of gzip SPZ bytes, for comparing
/// files independently of the deflate encoder.
pub fn spz_payload(bytes: &[u8]) -> std::io::Result<Vec<u8>> {
    let mut out = Vec::new();
    flate2::read::GzDecoder::new(bytes).take(1 << 30).read_to_end(&mut out)?;
    Ok(out)
}

/// Writes `scene` as an SPZ (v3) file, atomically (see [`encode_spz`]).
pub fn save_spz(path: impl AsRef<Path>, scene: &GaussianScene, kind: SplatKind) -> Result<()> {
    let bytes = encode_spz(scene, kind)?;
    write_atomic(path.as_ref(), |w| w.write_all(&bytes))
}
