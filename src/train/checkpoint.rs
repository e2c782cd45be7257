//! Training checkpoints: the scene's raw parameters, both Adam moments (stored in the same
//! SoA layout, as `GaussianScene`s), the step and a JSON header for everything else the
//! trainer needs to continue bit-compatibly (RNG state, schedule, densification state).
//!
//! File layout (little endian): 16-byte magic `VKSPLAT-CKPT\0\0\0\x01`, u64 header length,
//! the UTF-8 JSON header, then for the scene, exp_avg and exp_avg_sq in turn, every attribute
//! of the scene's schema ([`crate::attributes`]) that is checkpointed, in schema order, as raw
//! f32. Version 2 headers carry the schema (every attribute's spec); an attribute that is not
//! checkpointed comes back filled with its `init` value (moments 0). Version 1 files (the five
//! core attributes, no schema) still load. Written atomically (temp file + rename); a file
//! whose sizes disagree with its header is refused before anything large is allocated.

use std::io::Write;
use std::path::Path;

use crate::attributes::Schema;
use crate::error::{Error, Result};
use crate::scene::GaussianScene;

const MAGIC: &[u8; 16] = b"VKSPLAT-CKPT\0\0\0\x01";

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
            "version": 2,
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
            let mut f = std::io::BufWriter::new(std::fs::File::create(&tmp)?);
            f.write_all(MAGIC)?;
            f.write_all(&(header.len() as u64).to_le_bytes())?;
            f.write_all(header.as_bytes())?;
            for s in [&self.scene, &self.exp_avg, &self.exp_avg_sq] {
                for a in arrays(s) {
                    for v in a {
                        f.write_all(&v.to_le_bytes())?;
                    }
                }
            }
            let f = f.into_inner().map_err(|e| e.into_error())?;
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
        let header_len = u64::from_le_bytes(bytes[16..24].try_into().map_err(|_| bad("truncated".into()))?) as usize;
        let header_end = 24usize
            .checked_add(header_len)
            .filter(|&e| e <= bytes.len())
            .ok_or_else(|| bad(format!("header of {header_len} bytes does not fit a file of {} bytes", bytes.len())))?;
        let header: serde_json::Value =
            serde_json::from_slice(&bytes[24..header_end]).map_err(|e| bad(format!("header JSON: {e}")))?;
        let field = |k: &str| header.get(k).and_then(|v| v.as_u64()).ok_or_else(|| bad(format!("header lacks {k}")));
        let version = field("version")?;
        if version != 1 && version != 2 {
            return Err(bad(format!("unsupported checkpoint version {version} (this build reads 1 and 2)")));
        }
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
        let body = &bytes[header_end..];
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
        Ok(ckpt)
    }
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

    #[test]
    fn round_trip_is_exact_and_bad_files_are_refused() {
        let dir = std::env::temp_dir().join(format!("vksplat-ckpt-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("ckpt.bin");
        let c = Checkpoint {
            step: 1234,
            scene: scene(7, 3, 0.0),
            exp_avg: scene(7, 3, 1.0),
            exp_avg_sq: scene(7, 3, 2.0),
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
        // Mismatched moments are refused on save.
        let wrong = Checkpoint { exp_avg: scene(6, 3, 1.0), ..c.clone() };
        assert!(wrong.save(&path).is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
