//! Training checkpoints: the scene's raw parameters, both Adam moments (stored in the same
//! SoA layout, as `GaussianScene`s), the step and a JSON header for everything else the
//! trainer needs to continue bit-compatibly (RNG state, schedule, densification state).
//!
//! File layout (little endian): 16-byte magic `VKSPLAT-CKPT\0\0\0\x01`, u64 header length,
//! the UTF-8 JSON header, then for the scene, exp_avg and exp_avg_sq in turn, every attribute
//! of the scene's schema ([`crate::attributes`]) that is checkpointed, in schema order, as raw
//! f32. Version 2 headers carry the schema (every attribute's spec); an attribute that is not
//! checkpointed comes back filled with its `init` value (moments 0). Version 1 files (the five
//! core attributes, no schema) still load. Version 3 (written now) is version 2 followed by a
//! 4-byte little-endian CRC-32 (IEEE) of every byte before it, so a flipped bit or a torn
//! write is refused on load; the trainer also records the dataset's identity (its training
//! views' names and sizes) in `extra`. On load every stored value must be finite and every
//! second moment non-negative. Written atomically (temp file + rename); a file whose sizes
//! disagree with its header is refused before anything large is allocated.

use std::io::Write;
use std::path::Path;

use crate::attributes::Schema;
use crate::error::{Error, Result};
use crate::scene::GaussianScene;

const MAGIC: &[u8; 16] = b"VKSPLAT-CKPT\0\0\0\x01";
/// The version [`Checkpoint::save`] writes.
pub const VERSION: u64 = 3;

#[derive(Clone, Debug, PartialEq)]
pub struct Checkpoint {
    /// Optimisation steps done.
    pub step: u32,
    pub scene: GaussianScene,
    /// Adam first moments, same layout as `scene`.
    pub exp_avg: GaussianScene,
    /// Adam second moments, same layout as `scene`.
    pub exp_avg_sq: GaussianScene,
    /// Anything else the trainer keeps (RNG state, options); must be a JSON object.
    pub extra: serde_json::Value,
}

/// A writer that keeps the CRC-32 of everything written through it.
struct Crc32Writer<W: Write> {
    inner: W,
    crc: crc32fast::Hasher,
}

impl<W: Write> Write for Crc32Writer<W> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.crc.update(&buf[..n]);
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

/// The checkpointed attributes' values of `s`, in schema order.
fn arrays(s: &GaussianScene) -> Vec<&[f32]> {
    let schema = s.schema();
    s.attribute_values().into_iter().zip(schema.attributes()).filter(|(_, a)| a.checkpoint).map(|(v, _)| v).collect()
}

impl Checkpoint {
    fn check_shapes(&self) -> Result<()> {
        self.scene.validate()?;
        for (what, m) in [("exp_avg", &self.exp_avg), ("exp_avg_sq", &self.exp_avg_sq)] {
            m.validate()?;
            if m.len() != self.scene.len() || m.schema() != self.scene.schema() {
                return Err(Error::InvalidArgument(format!("checkpoint: {what} does not match the scene's shape")));
            }
        }
        if !self.extra.is_object() {
            return Err(Error::InvalidArgument("checkpoint: extra must be a JSON object".into()));
        }
        Ok(())
    }

    /// Writes the checkpoint atomically.
    pub fn save(&self, path: impl AsRef<Path>) -> Result<()> {
        let path = path.as_ref();
        self.check_shapes()?;
        let header = serde_json::json!({
            "version": VERSION,
            "step": self.step,
            "gaussians": self.scene.len(),
            "sh_degree": self.scene.sh_degree,
            "schema": self.scene.schema(),
            "extra": self.extra,
        })
        .to_string();
        let io = |e: std::io::Error| Error::Io { path: path.to_path_buf(), source: e };
        let tmp = path.with_extension(format!("tmp-{}", std::process::id()));
        let write = || -> std::io::Result<()> {
            let mut f =
                Crc32Writer { inner: std::io::BufWriter::new(std::fs::File::create(&tmp)?), crc: Default::default() };
            f.write_all(MAGIC)?;
            f.write_all(&(header.len() as u64).to_le_bytes())?;
            f.write_all(header.as_bytes())?;
            let mut chunk = Vec::with_capacity(1 << 16);
            for s in [&self.scene, &self.exp_avg, &self.exp_avg_sq] {
                for a in arrays(s) {
                    for part in a.chunks(1 << 14) {
                        chunk.clear();
                        chunk.extend(part.iter().flat_map(|v| v.to_le_bytes()));
                        f.write_all(&chunk)?;
                    }
                }
            }
            let Crc32Writer { mut inner, crc } = f;
            inner.write_all(&crc.finalize().to_le_bytes())?;
            let f = inner.into_inner().map_err(|e| e.into_error())?;
            f.sync_all()?;
            Ok(())
        };
        if let Err(e) = write() {
            let _ = std::fs::remove_file(&tmp);
            return Err(io(e));
        }
        std::fs::rename(&tmp, path).map_err(io)
    }

    /// Reads a checkpoint written by [`Checkpoint::save`].
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let bad = |reason: String| Error::Format { path: path.to_path_buf(), reason };
        let bytes = std::fs::read(path).map_err(|e| Error::Io { path: path.to_path_buf(), source: e })?;
        if bytes.len() < 24 || &bytes[..16] != MAGIC {
            return Err(bad("not a vksplat checkpoint (bad magic)".into()));
        }
        let (header, header_end) = parse_header(&bytes).map_err(bad)?;
        let field = |k: &str| header.get(k).and_then(|v| v.as_u64()).ok_or_else(|| bad(format!("header lacks {k}")));
        let version = field("version")?;
        if !(1..=VERSION).contains(&version) {
            return Err(bad(format!("unsupported checkpoint version {version} (this build reads 1 to {VERSION})")));
        }
        let body_end = if version >= 3 {
            check_crc(&bytes).map_err(bad)?;
            bytes.len() - 4
        } else {
            bytes.len()
        };
        let n = field("gaussians")? as usize;
        let sh_degree = field("sh_degree")? as u32;
        let step = u32::try_from(field("step")?).map_err(|_| bad("step out of range".into()))?;
        if sh_degree > 3 {
            return Err(bad(format!("SH degree {sh_degree}")));
        }
        let schema = match header.get("schema") {
            Some(v) if version >= 2 => {
                let schema: Schema =
                    serde_json::from_value(v.clone()).map_err(|e| bad(format!("header schema: {e}")))?;
                let schema = Schema::validated(schema.attributes().to_vec()).map_err(|e| bad(e.to_string()))?;
                if schema.sh_degree() != sh_degree {
                    return Err(bad(format!(
                        "header says SH degree {sh_degree}, its schema degree {}",
                        schema.sh_degree()
                    )));
                }
                schema
            }
            None if version == 1 => Schema::core(sh_degree),
            _ => {
                return Err(bad(format!(
                    "a version {version} header {} a schema",
                    if version == 1 { "with" } else { "without" }
                )))
            }
        };
        let stored: u64 = schema.attributes().iter().filter(|a| a.checkpoint).map(|a| u64::from(a.width)).sum();
        let expected = (n as u64)
            .checked_mul(stored * 3 * 4)
            .and_then(|e| usize::try_from(e).ok())
            .ok_or_else(|| bad("size overflows".into()))?;
        let body = bytes
            .get(header_end..body_end)
            .ok_or_else(|| bad("truncated: the header runs into the checksum".into()))?;
        if body.len() != expected {
            return Err(bad(format!(
                "{} bytes of arrays, {expected} expected for {n} Gaussians of {stored} stored floats (truncated?)",
                body.len()
            )));
        }
        let mut floats = body.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]));
        let mut read_scene = |moment: bool| -> Result<GaussianScene> {
            let values = schema
                .attributes()
                .iter()
                .map(|a| {
                    let count = n * a.width as usize;
                    if a.checkpoint {
                        floats.by_ref().take(count).collect()
                    } else {
                        vec![if moment { 0.0 } else { a.init }; count]
                    }
                })
                .collect();
            GaussianScene::from_attribute_values(&schema, values).map_err(|e| bad(e.to_string()))
        };
        let scene = read_scene(false)?;
        let exp_avg = read_scene(true)?;
        let exp_avg_sq = read_scene(true)?;
        let extra = header.get("extra").cloned().unwrap_or_else(|| serde_json::json!({}));
        let ckpt = Checkpoint { step, scene, exp_avg, exp_avg_sq, extra };
        ckpt.check_shapes().map_err(|e| bad(e.to_string()))?;
        ckpt.check_values().map_err(bad)?;
        Ok(ckpt)
    }

    /// Reads only the JSON header of a checkpoint (cheap: for checks before a run loads it);
    /// the arrays and the checksum are checked by [`Checkpoint::load`].
    pub fn read_header(path: impl AsRef<Path>) -> Result<serde_json::Value> {
        use std::io::Read;
        let path = path.as_ref();
        let bad = |reason: String| Error::Format { path: path.to_path_buf(), reason };
        let io = |e: std::io::Error| Error::Io { path: path.to_path_buf(), source: e };
        let mut file = std::fs::File::open(path).map_err(io)?;
        let mut head = [0u8; 24];
        file.read_exact(&mut head).map_err(|_| bad("not a vksplat checkpoint (too short)".into()))?;
        if &head[..16] != MAGIC {
            return Err(bad("not a vksplat checkpoint (bad magic)".into()));
        }
        let len = u64::from_le_bytes([head[16], head[17], head[18], head[19], head[20], head[21], head[22], head[23]]);
        if len > 1 << 30 {
            return Err(bad(format!("header of {len} bytes: not a checkpoint (or a damaged one)")));
        }
        let mut text = vec![0u8; len as usize];
        file.read_exact(&mut text).map_err(|_| bad("truncated within the header".into()))?;
        serde_json::from_slice(&text).map_err(|e| bad(format!("header JSON: {e} (a damaged checkpoint?)")))
    }

    /// Every stored value finite, every second moment non-negative: the first offender, named.
    fn check_values(&self) -> std::result::Result<(), String> {
        for (what, s) in [("scene", &self.scene), ("exp_avg", &self.exp_avg), ("exp_avg_sq", &self.exp_avg_sq)] {
            let schema = s.schema();
            for (values, spec) in s.attribute_values().into_iter().zip(schema.attributes()) {
                let width = (spec.width as usize).max(1);
                let bad = values.iter().position(|v| !v.is_finite() || (what == "exp_avg_sq" && *v < 0.0));
                if let Some(i) = bad {
                    return Err(format!(
                        "{what} {:?} of Gaussian {} is {}: the checkpoint holds {} values (a diverged run or a \
                         damaged file); it cannot be resumed",
                        spec.name,
                        i / width,
                        values[i],
                        if values[i].is_finite() { "negative second-moment" } else { "non-finite" }
                    ));
                }
            }
        }
        Ok(())
    }
}

/// The JSON header of a checkpoint file's bytes and the offset where the arrays begin.
fn parse_header(bytes: &[u8]) -> std::result::Result<(serde_json::Value, usize), String> {
    if bytes.len() < 24 || &bytes[..16] != MAGIC {
        return Err("not a vksplat checkpoint (bad magic)".into());
    }
    let damaged = || if check_crc(bytes).is_err() && bytes.len() >= 28 { " (or a damaged file)" } else { "" };
    let header_len =
        u64::from_le_bytes([bytes[16], bytes[17], bytes[18], bytes[19], bytes[20], bytes[21], bytes[22], bytes[23]]);
    let header_end =
        usize::try_from(header_len).ok().and_then(|l| l.checked_add(24)).filter(|&e| e <= bytes.len()).ok_or_else(
            || format!("header of {header_len} bytes does not fit a file of {} bytes{}", bytes.len(), damaged()),
        )?;
    let header =
        serde_json::from_slice(&bytes[24..header_end]).map_err(|e| format!("header JSON: {e}{}", damaged()))?;
    Ok((header, header_end))
}

/// A version 3 file's trailing CRC-32 against the bytes before it.
fn check_crc(bytes: &[u8]) -> std::result::Result<(), String> {
    if bytes.len() < 28 {
        return Err("truncated: no room for the checksum".into());
    }
    let (data, tail) = bytes.split_at(bytes.len() - 4);
    let stored = u32::from_le_bytes([tail[0], tail[1], tail[2], tail[3]]);
    let computed = crc32fast::hash(data);
    if stored != computed {
        return Err(format!(
            "checksum mismatch (CRC-32 stored {stored:08x}, computed {computed:08x}): the file is damaged (a flipped \
             bit, a truncated or incomplete copy); it cannot be resumed"
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scene(n: usize, degree: u32, base: f32) -> GaussianScene {
        let k = crate::scene::sh_coeffs(degree) * 3;
        GaussianScene {
            means: (0..n).map(|i| [base + i as f32, 1.0, -2.5]).collect(),
            log_scales: vec![[-3.0, -2.0, -1.0]; n],
            quats: vec![[1.0, 0.1, 0.2, 0.3]; n],
            opacity_logits: (0..n).map(|i| i as f32 * 0.5).collect(),
            sh_degree: degree,
            sh: (0..n * k).map(|i| i as f32 * 1e-3 + base).collect(),
            extra: Vec::new(),
        }
    }

    /// Adam's second moments are squares: non-negative.
    fn second_moments(mut s: GaussianScene) -> GaussianScene {
        for v in s.means.iter_mut().flatten().chain(s.log_scales.iter_mut().flatten()) {
            *v = v.abs();
        }
        s
    }

    #[test]
    fn round_trip_is_exact_and_bad_files_are_refused() {
        let dir = std::env::temp_dir().join(format!("vksplat-ckpt-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("ckpt.bin");
        let c = Checkpoint {
            step: 1234,
            scene: scene(7, 3, 0.0),
            exp_avg: scene(7, 3, 1.0),
            exp_avg_sq: second_moments(scene(7, 3, 2.0)),
            extra: serde_json::json!({ "rng": [1u64, 2u64], "seed": 42 }),
        };
        c.save(&path).unwrap();
        assert_eq!(Checkpoint::load(&path).unwrap(), c);
        // Truncated, garbled magic, lying header.
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() - 4]).unwrap();
        assert!(Checkpoint::load(&path).unwrap_err().to_string().contains("truncated"));
        let mut garbled = bytes.clone();
        garbled[0] = b'X';
        std::fs::write(&path, &garbled).unwrap();
        assert!(Checkpoint::load(&path).unwrap_err().to_string().contains("magic"));
        let mut lying = bytes.clone();
        lying[16..24].copy_from_slice(&u64::MAX.to_le_bytes());
        std::fs::write(&path, &lying).unwrap();
        assert!(Checkpoint::load(&path).is_err());
        // Extra attributes: a checkpointed one round-trips, one that is not comes back at its init.
        let mut with_extra = c.clone();
        let tag = crate::attributes::AttributeSpec::trained("tag", 2, 1e-3, "tag");
        let mut skipped = crate::attributes::AttributeSpec::trained("cache", 1, 1e-3, "cache");
        skipped.checkpoint = false;
        skipped.init = 0.25;
        for (s, base) in
            [(&mut with_extra.scene, 0.0), (&mut with_extra.exp_avg, 1.0), (&mut with_extra.exp_avg_sq, 2.0)]
        {
            s.add_attribute(tag.clone(), (0..14).map(|i| base + i as f32).collect()).unwrap();
            s.add_attribute(skipped.clone(), vec![base + 7.0; 7]).unwrap();
        }
        with_extra.save(&path).unwrap();
        let back = Checkpoint::load(&path).unwrap();
        assert_eq!(back.scene.attribute("tag"), with_extra.scene.attribute("tag"));
        assert_eq!(back.exp_avg_sq.attribute("tag"), with_extra.exp_avg_sq.attribute("tag"));
        assert_eq!(back.scene.attribute("cache"), Some(&[0.25f32; 7][..]));
        assert_eq!(back.exp_avg.attribute("cache"), Some(&[0.0f32; 7][..]));
        assert_eq!(back.scene.means, c.scene.means);
        // A version 1 file (no schema: the core five) still loads.
        let v1_header =
            serde_json::json!({ "version": 1, "step": 3, "gaussians": 7, "sh_degree": 3, "extra": {} }).to_string();
        let mut v1 = MAGIC.to_vec();
        v1.extend_from_slice(&(v1_header.len() as u64).to_le_bytes());
        v1.extend_from_slice(v1_header.as_bytes());
        for s in [&c.scene, &c.exp_avg, &c.exp_avg_sq] {
            for a in arrays(s) {
                v1.extend(a.iter().flat_map(|v| v.to_le_bytes()));
            }
        }
        std::fs::write(&path, &v1).unwrap();
        let old = Checkpoint::load(&path).unwrap();
        assert_eq!((old.step, &old.scene, &old.exp_avg_sq), (3, &c.scene, &c.exp_avg_sq));
        // A version 2 file (no checksum) still loads; a flipped bit in a version 3 file, in the
        // header or in the arrays, is refused; so are non-finite values and negative second moments.
        c.save(&path).unwrap();
        let v3 = std::fs::read(&path).unwrap();
        let (header, end) = parse_header(&v3).unwrap();
        let mut header = header;
        header["version"] = serde_json::json!(2);
        let text = header.to_string();
        let mut v2 = MAGIC.to_vec();
        v2.extend_from_slice(&(text.len() as u64).to_le_bytes());
        v2.extend_from_slice(text.as_bytes());
        v2.extend_from_slice(&v3[end..v3.len() - 4]);
        std::fs::write(&path, &v2).unwrap();
        assert_eq!(Checkpoint::load(&path).unwrap(), c);
        for at in [30, end + 5, v3.len() - 2] {
            let mut flipped = v3.clone();
            flipped[at] ^= 0x10;
            std::fs::write(&path, &flipped).unwrap();
            let err = Checkpoint::load(&path).unwrap_err().to_string();
            assert!(err.contains("checksum") || err.contains("damaged"), "bit flip at {at}: {err}");
        }
        for (what, poison) in [("scene", f32::NAN), ("exp_avg_sq", -1.0)] {
            let mut bad = c.clone();
            let target = if what == "scene" { &mut bad.scene } else { &mut bad.exp_avg_sq };
            target.opacity_logits[3] = poison;
            bad.save(&path).unwrap();
            let err = Checkpoint::load(&path).unwrap_err().to_string();
            assert!(err.contains(what) && err.contains("Gaussian 3"), "{err}");
        }
        assert_eq!(Checkpoint::read_header(&path).unwrap()["step"], 1234);
        // Mismatched moments are refused on save.
        let wrong = Checkpoint { exp_avg: scene(6, 3, 1.0), ..c.clone() };
        assert!(wrong.save(&path).is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
