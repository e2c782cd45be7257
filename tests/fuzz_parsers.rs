//! Seeded mutation fuzzing of every file parser (issue 16, item 8): PLY (Inria 3DGS, 2DGS and
//! meshes), `.splat` and SPZ scenes, COLMAP binary and text models, `cameras.json`, NeRF-synthetic / instant-ngp
//! `transforms*.json` datasets, checkpoints (damaged, and damaged then re-sealed with a valid
//! CRC so the value checks are reached), `.npz` and feature `.npy` files, EXR images.
//!
//! Each parser gets mutants of valid seed files (bit flips, interesting bytes and words, NaN/Inf
//! bit patterns, truncation, insertion, deletion, duplicated ranges, and for text formats
//! numbers replaced by extreme ones, PLY headers included). Every mutant must give `Ok` or `Err` — never a panic or a
//! hang (a watchdog fails the test if one parse runs for minutes) — and an `Ok` must hold only
//! finite values where the format's values are checked on load. A failing mutant is saved under
//! `target/fuzz-failures/` and the seed printed, so it reproduces:
//! `VKSPLAT_FUZZ_SEED=<seed> cargo test --test fuzz_parsers`. `VKSPLAT_FUZZ_CASES` sets the
//! mutants per seed file (default 120). cargo-fuzz needs a nightly toolchain, which CI does not
//! install; this runs in the ordinary suite instead.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{mpsc, Arc};
use std::time::Duration;

use glam::Vec3;
use vksplat::camera::Camera;
use vksplat::dataset::{load_dataset, DatasetOptions};
use vksplat::io::{self, NamedCamera};
use vksplat::mesh::TriangleMesh;
use vksplat::rng::SplitMix64;
use vksplat::scene::{sh_coeffs, GaussianScene};
use vksplat::train::Checkpoint;

/// A parse result: `Ok(values that must be finite)` or the error's text.
type Parsed = Result<Vec<f64>, String>;

fn data() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data")
}

fn seed() -> u64 {
    match std::env::var("VKSPLAT_FUZZ_SEED") {
        Ok(s) => s.trim().parse().expect("VKSPLAT_FUZZ_SEED is a u64"),
        Err(_) => std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(1, |d| d.as_nanos() as u64),
    }
}

fn cases() -> usize {
    std::env::var("VKSPLAT_FUZZ_CASES").ok().and_then(|s| s.parse().ok()).unwrap_or(120)
}

struct Mutator(SplitMix64);

impl Mutator {
    fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            0
        } else {
            (self.0.next_u64() % n as u64) as usize
        }
    }

    /// One to four mutations of `seed`; `text` adds number replacements.
    fn mutate(&mut self, seed: &[u8], text: bool) -> Vec<u8> {
        let mut b = seed.to_vec();
        for _ in 0..1 + self.below(4) {
            let len = b.len();
            match self.below(if text { 10 } else { 8 }) {
                0 if len > 0 => {
                    let i = self.below(len);
                    b[i] ^= 1 << self.below(8);
                }
                1 if len > 0 => {
                    let i = self.below(len);
                    b[i] = [0u8, 0xFF, 0x7F, 0x80, b'\n', b' ', b'-', b'9'][self.below(8)];
                }
                2 if len >= 4 => {
                    let i = self.below(len - 3);
                    let word: u32 = [
                        0,
                        u32::MAX,
                        0x7FFF_FFFF,
                        0x8000_0000,
                        f32::NAN.to_bits(),
                        f32::INFINITY.to_bits(),
                        f32::NEG_INFINITY.to_bits(),
                        0x0000_FFFF,
                        1 << 30,
                    ][self.below(9)];
                    b[i..i + 4].copy_from_slice(&word.to_le_bytes());
                }
                3 => b.truncate(self.below(len + 1)),
                4 => {
                    let i = self.below(len + 1);
                    let n = 1 + self.below(16);
                    let junk: Vec<u8> = (0..n).map(|_| self.0.next_u32() as u8).collect();
                    b.splice(i..i, junk);
                }
                5 if len > 0 => {
                    let i = self.below(len);
                    let n = 1 + self.below((len - i).min(64));
                    b.drain(i..i + n);
                }
                6 if len > 0 => {
                    let i = self.below(len);
                    let n = 1 + self.below((len - i).min(64));
                    let copy = b[i..i + n].to_vec();
                    let at = self.below(len + 1);
                    b.splice(at..at, copy);
                }
                7 if len >= 8 => {
                    // An f64 NaN or Inf (COLMAP binaries, npy f64).
                    let i = self.below(len - 7);
                    let v = [f64::NAN, f64::INFINITY, -f64::INFINITY, 1e308, -0.0][self.below(5)];
                    b[i..i + 8].copy_from_slice(&v.to_le_bytes());
                }
                _ if text => self.replace_number(&mut b),
                _ => {}
            }
        }
        b
    }

    /// Replaces one ASCII number in `b` by an extreme one.
    fn replace_number(&mut self, b: &mut Vec<u8>) {
        let starts: Vec<usize> = (0..b.len())
            .filter(|&i| b[i].is_ascii_digit() && (i == 0 || !(b[i - 1].is_ascii_digit() || b[i - 1] == b'.')))
            .collect();
        if starts.is_empty() {
            return;
        }
        let s = starts[self.below(starts.len())];
        let mut e = s;
        while e < b.len() && (b[e].is_ascii_digit() || b[e] == b'.' || b[e] == b'e' || b[e] == b'-') {
            e += 1;
        }
        let with: &[u8] = [
            &b"nan"[..],
            b"inf",
            b"-1",
            b"0",
            b"1e308",
            b"-1e308",
            b"4294967296",
            b"18446744073709551616",
            b"99999999999999999999999",
            b"1e-320",
            b"NaN",
            b"Infinity",
        ][self.below(12)];
        b.splice(s..e, with.iter().copied());
    }
}

/// Mutants of every seed through `parse`; panics with the first failures after all ran.
fn fuzz(name: &str, seeds: Vec<Vec<u8>>, text: bool, parse: impl Fn(&[u8]) -> Parsed + Send + 'static) {
    let seed = seed();
    let count = cases();
    eprintln!("{name}: seed {seed}, {count} mutants per seed file, {} seed files", seeds.len());
    let current = Arc::new(AtomicUsize::new(0));
    let (tx, rx) = mpsc::channel();
    let (name_owned, current_w) = (name.to_string(), Arc::clone(&current));
    std::thread::spawn(move || {
        let mut m = Mutator(SplitMix64(seed));
        let mut failures = Vec::new();
        let mut outcomes = [0usize; 2];
        for (s, valid) in seeds.iter().enumerate() {
            // The seed itself parses, with finite values.
            match catch_unwind(AssertUnwindSafe(|| parse(valid))) {
                Ok(Ok(v)) if v.iter().all(|x| x.is_finite()) => {}
                other => failures
                    .push(format!("seed file {s} does not parse cleanly: {:?}", other.map(|r| r.map(|v| v.len())))),
            }
            for i in 0..count {
                current_w.store(s * count + i, Ordering::SeqCst);
                let mutant = m.mutate(valid, text);
                let verdict = match catch_unwind(AssertUnwindSafe(|| parse(&mutant))) {
                    Ok(Ok(values)) => {
                        outcomes[0] += 1;
                        values
                            .iter()
                            .position(|x| !x.is_finite())
                            .map(|k| format!("accepted a non-finite value ({})", values[k]))
                    }
                    Ok(Err(e)) => {
                        outcomes[1] += 1;
                        e.is_empty().then(|| "an error without a message".to_string())
                    }
                    Err(p) => Some(format!(
                        "panicked: {}",
                        p.downcast_ref::<String>()
                            .cloned()
                            .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                            .unwrap_or_default()
                    )),
                };
                if let Some(why) = verdict {
                    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/fuzz-failures");
                    let _ = std::fs::create_dir_all(&dir);
                    let file = dir.join(format!("{name_owned}-{seed}-{s}-{i}.bin"));
                    let _ = std::fs::write(&file, &mutant);
                    failures.push(format!("mutant {i} of seed file {s} ({}): {why}", file.display()));
                }
            }
        }
        let _ = tx.send((failures, outcomes));
    });
    // A hang detector, not a timing assertion: a parse of a file of a few hundred KiB that takes
    // minutes is a loop that does not end.
    let (failures, outcomes) = match rx.recv_timeout(Duration::from_secs(600)) {
        Ok(r) => r,
        Err(_) => panic!(
            "{name}: seed {seed}: mutant {} did not finish parsing in 10 minutes",
            current.load(Ordering::SeqCst)
        ),
    };
    eprintln!("{name}: {} accepted, {} refused", outcomes[0], outcomes[1]);
    assert!(failures.is_empty(), "{name}: seed {seed}: {} failures:\n{}", failures.len(), failures.join("\n"));
}

/// Writes `bytes` to a fresh file named `file_name` in a per-parser temp folder.
struct Scratch(PathBuf);

impl Scratch {
    fn new(tag: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("vksplat-fuzz-{tag}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        Self(dir)
    }
    fn write(&self, file_name: &str, bytes: &[u8]) -> PathBuf {
        let p = self.0.join(file_name);
        std::fs::write(&p, bytes).unwrap();
        p
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn scene_values(s: &GaussianScene) -> Vec<f64> {
    s.attribute_values().iter().flat_map(|a| a.iter().map(|&x| f64::from(x))).collect()
}

fn camera_values(c: &Camera) -> Vec<f64> {
    let mut v = vec![f64::from(c.fx), f64::from(c.fy), f64::from(c.cx), f64::from(c.cy)];
    v.extend(c.world_to_camera.to_cols_array().iter().map(|&x| f64::from(x)));
    v
}

fn small_scene(n: usize, degree: u32, seed: u64) -> GaussianScene {
    let mut rng = SplitMix64(seed);
    let mut u = |lo: f64, hi: f64| (lo + (hi - lo) * rng.next_f64()) as f32;
    let k = sh_coeffs(degree);
    let mut s = GaussianScene { sh_degree: degree, ..GaussianScene::default() };
    for _ in 0..n {
        s.means.push([u(-1.0, 1.0), u(-1.0, 1.0), u(-1.0, 1.0)]);
        s.log_scales.push([u(-4.0, -1.0), u(-4.0, -1.0), u(-4.0, -1.0)]);
        s.quats.push([u(-1.0, 1.0), u(-1.0, 1.0), u(-1.0, 1.0), u(-1.0, 1.0)]);
        s.opacity_logits.push(u(-3.0, 3.0));
        s.sh.extend((0..3 * k).map(|_| u(-1.0, 1.0)));
    }
    s
}

fn to_string(e: impl std::fmt::Display) -> String {
    e.to_string()
}

#[test]
fn gaussian_ply_parsers_survive_mutants() {
    let scratch = Scratch::new("ply");
    let mut seeds = Vec::new();
    for (n, degree) in [(7, 0), (5, 3)] {
        let p = scratch.0.join(format!("seed-{n}.ply"));
        io::save_ply(&p, &small_scene(n, degree, n as u64), None).unwrap();
        seeds.push(std::fs::read(&p).unwrap());
    }
    // A 2DGS (surfel) PLY: two scales.
    let mut surfels = small_scene(4, 1, 9);
    surfels.log_scales.iter_mut().for_each(|s| s[2] = f32::NEG_INFINITY);
    let p = scratch.0.join("seed-surfel.ply");
    if io::save_surfel_ply(&p, &surfels, None).is_ok() {
        seeds.push(std::fs::read(&p).unwrap());
    }
    fuzz("ply", seeds, true, move |bytes| {
        let p = scratch.write("m.ply", bytes);
        io::load_ply_auto(&p).map(|l| scene_values(&l.scene)).map_err(to_string)
    });
}

#[test]
fn splat_and_spz_parsers_survive_mutants() {
    use vksplat::scene::SplatKind;
    let fixtures = data().join("splat-format-fixtures-synthetic");
    let read = |name: &str| std::fs::read(fixtures.join(name)).unwrap();
    let scene = small_scene(5, 2, 3);
    let splat_seeds = vec![io::encode_splat(&scene, SplatKind::Gaussian3d).unwrap(), read("minimal.splat")];
    fuzz("splat", splat_seeds, false, |bytes| {
        io::decode_splat(Path::new("m.splat"), bytes).map(|l| scene_values(&l.scene)).map_err(to_string)
    });
    let spz_seeds = vec![
        io::encode_spz(&scene, SplatKind::Gaussian3d).unwrap(),
        read("minimal-v2.spz"),
        read("minimal-v3.spz"),
        read("minimal-v4.spz"),
        read("minimal-raw.spz"),
    ];
    fuzz("spz", spz_seeds, false, |bytes| {
        io::decode_spz(Path::new("m.spz"), bytes).map(|l| scene_values(&l.scene)).map_err(to_string)
    });
}

#[test]
fn mesh_ply_parser_survives_mutants() {
    let scratch = Scratch::new("mesh");
    let mesh = TriangleMesh {
        positions: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        colors: vec![[255, 0, 0], [0, 255, 0], [0, 0, 255], [9, 9, 9]],
        triangles: vec![[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]],
    };
    let p = scratch.0.join("seed.ply");
    io::save_mesh_ply(&p, &mesh).unwrap();
    let seeds = vec![std::fs::read(&p).unwrap()];
    fuzz("mesh_ply", seeds, true, move |bytes| {
        let p = scratch.write("m.ply", bytes);
        io::load_mesh_ply(&p).map(|m| m.positions.iter().flatten().map(|&x| f64::from(x)).collect()).map_err(to_string)
    });
}

/// Mutants of each of a COLMAP model's three files in turn (the others intact), loaded as a
/// dataset (the parser and the checks after it) with the capture's photos linked beside it.
#[cfg(unix)]
fn colmap_fuzz(kind: &str, dir: &Path, files: [&str; 3], text: bool) {
    let photos = data().join("colmap-tiny-laptop/fotos");
    for (which, file) in files.iter().enumerate() {
        let originals: Vec<Vec<u8>> = files.iter().map(|f| std::fs::read(dir.join(f)).unwrap()).collect();
        let scratch = Scratch::new(&format!("colmap-{kind}-{which}"));
        std::fs::create_dir_all(scratch.0.join("sparse/0")).unwrap();
        std::os::unix::fs::symlink(&photos, scratch.0.join("fotos")).unwrap();
        let names = files.map(|f| format!("sparse/0/{f}"));
        let seed = vec![originals[which].clone()];
        fuzz(&format!("colmap_{kind}_{file}"), seed, text, move |bytes| {
            for (k, name) in names.iter().enumerate() {
                scratch.write(name, if k == which { bytes } else { &originals[k] });
            }
            let opts = DatasetOptions {
                eval_every: 0,
                images_dir: Some("fotos".into()),
                allow_distortion: true,
                ..DatasetOptions::default()
            };
            load_dataset(&scratch.0, &opts)
                .map(|d| {
                    let mut v: Vec<f64> = d.cameras.iter().flat_map(|v| camera_values(&v.camera)).collect();
                    if let Some(points) = &d.points {
                        v.extend(points.positions.iter().flatten().map(|&x| f64::from(x)));
                    }
                    v
                })
                .map_err(to_string)
        });
    }
}

#[cfg(unix)]
#[test]
fn colmap_binary_models_survive_mutants() {
    let dir = data().join("colmap-tiny-laptop/colmap_sparse/0");
    colmap_fuzz("bin", &dir, ["cameras.bin", "images.bin", "points3D.bin"], false);
}

#[cfg(unix)]
#[test]
fn colmap_text_models_survive_mutants() {
    let dir = data().join("colmap-tiny-laptop/colmap_text");
    colmap_fuzz("txt", &dir, ["cameras.txt", "images.txt", "points3D.txt"], true);
}

#[test]
fn cameras_json_parser_survives_mutants() {
    let scratch = Scratch::new("cameras-json");
    let cams: Vec<NamedCamera> = (0..3)
        .map(|i| {
            let eye = Vec3::new(3.0 * (i as f32).cos(), 0.5, 3.0 * (i as f32).sin());
            let f = Camera::focal_from_fov(0.9, 64);
            NamedCamera {
                id: i,
                name: format!("view_{i}"),
                camera: Camera::look_at(64, 48, f, f, eye, Vec3::ZERO, Vec3::Y),
            }
        })
        .collect();
    let p = scratch.0.join("seed.json");
    io::save_cameras_json(&p, &cams).unwrap();
    let seeds = vec![std::fs::read(&p).unwrap()];
    fuzz("cameras_json", seeds, true, move |bytes| {
        let p = scratch.write("m.json", bytes);
        io::load_cameras_json(&p).map(|c| c.iter().flat_map(|c| camera_values(&c.camera)).collect()).map_err(to_string)
    });
}

#[cfg(unix)]
#[test]
fn transforms_json_dataset_loaders_survive_mutants() {
    let lego = data().join("nerf-synthetic-lego-subset");
    let fox = data().join("instant-ngp-fox");
    // The fox camera has lens distortion: loaded as pinhole, as `--allow-distortion` does.
    for (tag, src, file, images, allow_distortion) in
        [("lego", &lego, "transforms_train.json", "train", false), ("fox", &fox, "transforms.json", "images", true)]
    {
        let Ok(seed) = std::fs::read(src.join(file)) else {
            eprintln!("{} missing: skipped", src.join(file).display());
            continue;
        };
        let scratch = Scratch::new(&format!("transforms-{tag}"));
        std::os::unix::fs::symlink(src.join(images), scratch.0.join(images)).unwrap();
        fuzz(&format!("transforms_{tag}"), vec![seed], true, move |bytes| {
            scratch.write(file, bytes);
            let opts = DatasetOptions { eval_every: 0, allow_distortion, ..DatasetOptions::default() };
            load_dataset(&scratch.0, &opts)
                .map(|d| d.cameras.iter().flat_map(|v| camera_values(&v.camera)).collect())
                .map_err(to_string)
        });
    }
}

/// Re-seals a damaged checkpoint: a valid CRC-32 of everything before the trailer.
fn reseal(mut bytes: Vec<u8>) -> Vec<u8> {
    if bytes.len() >= 4 {
        let n = bytes.len() - 4;
        let crc = crc32(&bytes[..n]);
        bytes[n..].copy_from_slice(&crc.to_le_bytes());
    }
    bytes
}

/// CRC-32 (IEEE, reflected), as the checkpoint trailer.
fn crc32(data: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in data {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = if crc & 1 != 0 { (crc >> 1) ^ 0xEDB8_8320 } else { crc >> 1 };
        }
    }
    !crc
}

#[test]
fn checkpoint_loader_survives_mutants() {
    let scratch = Scratch::new("checkpoint");
    let scene = small_scene(6, 1, 3);
    let moments = |s: &GaussianScene, sq: bool| {
        let mut m = s.clone();
        let f = |x: &mut f32| *x = if sq { x.abs() * 0.01 } else { *x * 0.1 };
        m.means.iter_mut().flatten().for_each(f);
        m.log_scales.iter_mut().flatten().for_each(f);
        m.quats.iter_mut().flatten().for_each(f);
        m.opacity_logits.iter_mut().for_each(f);
        m.sh.iter_mut().for_each(f);
        m
    };
    let ckpt = Checkpoint {
        step: 42,
        exp_avg: moments(&scene, false),
        exp_avg_sq: moments(&scene, true),
        scene,
        extra: serde_json::json!({ "note": "fuzz seed" }),
    };
    let p = scratch.0.join("seed.ckpt");
    ckpt.save(&p).unwrap();
    let valid = std::fs::read(&p).unwrap();
    assert_eq!(reseal(valid.clone()), valid, "the test's CRC is the checkpoint's");
    let values = |c: Checkpoint| {
        let mut v = scene_values(&c.scene);
        v.extend(scene_values(&c.exp_avg));
        v.extend(scene_values(&c.exp_avg_sq));
        v
    };
    let scratch = Arc::new(scratch);
    let s2 = Arc::clone(&scratch);
    fuzz("checkpoint", vec![valid.clone()], false, move |bytes| {
        let p = scratch.write("m.ckpt", bytes);
        Checkpoint::load(&p).map(values).map_err(to_string)
    });
    // Damaged and re-sealed: the CRC passes, the header and value checks must catch the rest.
    fuzz("checkpoint_resealed", vec![valid], false, move |bytes| {
        let p = s2.write("m.ckpt", &reseal(bytes.to_vec()));
        Checkpoint::load(&p).map(values).map_err(to_string)
    });
}

/// A stored (uncompressed) zip holding `members`, as `numpy.savez` writes.
fn stored_zip(members: &[(&str, Vec<u8>)]) -> Vec<u8> {
    let mut out = Vec::new();
    let mut central = Vec::new();
    for (name, data) in members {
        let offset = out.len() as u32;
        let crc = crc32(data);
        let header = |sig: u32, central_dir: bool| {
            let mut h = Vec::new();
            h.extend(sig.to_le_bytes());
            if central_dir {
                h.extend(20u16.to_le_bytes());
            }
            h.extend(20u16.to_le_bytes()); // version needed
            h.extend(0u16.to_le_bytes()); // flags
            h.extend(0u16.to_le_bytes()); // stored
            h.extend(0u32.to_le_bytes()); // time, date
            h.extend(crc.to_le_bytes());
            h.extend((data.len() as u32).to_le_bytes());
            h.extend((data.len() as u32).to_le_bytes());
            h.extend((name.len() as u16).to_le_bytes());
            h.extend(0u16.to_le_bytes()); // extra
            if central_dir {
                h.extend([0u8; 6]); // comment length, disk, internal attributes
                h.extend(0u32.to_le_bytes()); // external attributes
                h.extend(offset.to_le_bytes());
            }
            h.extend(name.as_bytes());
            h
        };
        out.extend(header(0x0403_4B50, false));
        out.extend(data);
        central.extend(header(0x0201_4B50, true));
    }
    let (cd_offset, cd_len) = (out.len() as u32, central.len() as u32);
    out.extend(central);
    out.extend(0x0605_4B50u32.to_le_bytes());
    out.extend([0u8; 4]);
    out.extend((members.len() as u16).to_le_bytes());
    out.extend((members.len() as u16).to_le_bytes());
    out.extend(cd_len.to_le_bytes());
    out.extend(cd_offset.to_le_bytes());
    out.extend(0u16.to_le_bytes());
    out
}

#[test]
fn npz_and_npy_parsers_survive_mutants() {
    let a = io::npy_f32_bytes(&[3, 4], &(0..12).map(|i| i as f32 * 0.5).collect::<Vec<_>>()).unwrap();
    let b = io::npy_f32_bytes(&[5], &[1.0, -2.0, 3.0, 0.25, 8.0]).unwrap();
    let zip = stored_zip(&[("weight.npy", a.clone()), ("bias.npy", b)]);
    let path = PathBuf::from("fuzz.npz");
    let parsed = io::npz::parse_npz(&path, &zip).expect("the test's zip parses");
    assert_eq!(parsed.arrays.len(), 2);
    fuzz("npz", vec![zip], false, move |bytes| io::npz::parse_npz(&path, bytes).map(|_| Vec::new()).map_err(to_string));
    let map = io::FeatureMap::new(2, 3, 5, (0..30).map(|i| i as f32 / 7.0).collect()).unwrap();
    let npy = io::npy::feature_npy_bytes(&map).unwrap();
    let path = PathBuf::from("fuzz.npy");
    fuzz("feature_npy", vec![npy], false, move |bytes| {
        io::npy::parse_feature_npy(&path, bytes).map(|_| Vec::new()).map_err(to_string)
    });
}

#[test]
fn exr_loader_survives_mutants() {
    let scratch = Scratch::new("exr");
    let (w, h) = (5, 3);
    let image = io::ChannelImage {
        width: w,
        height: h,
        channels: vec![
            ("R".into(), (0..w * h).map(|i| i as f32 / 15.0).collect()),
            ("Z".into(), vec![2.5; (w * h) as usize]),
        ],
    };
    let p = scratch.0.join("seed.exr");
    io::save_exr(&p, &image).unwrap();
    let seeds = vec![std::fs::read(&p).unwrap()];
    fuzz("exr", seeds, false, move |bytes| {
        let p = scratch.write("m.exr", bytes);
        io::load_exr(&p).map(|_| Vec::new()).map_err(to_string)
    });
}

#[test]
fn mutator_changes_its_input_and_is_seeded() {
    let seed: Vec<u8> = (0..200u8).collect();
    let (mut a, mut b) = (Mutator(SplitMix64(7)), Mutator(SplitMix64(7)));
    let mut changed = 0;
    for _ in 0..100 {
        let (x, y) = (a.mutate(&seed, true), b.mutate(&seed, true));
        assert_eq!(x, y, "same seed, same mutants");
        changed += usize::from(x != seed);
    }
    assert!(changed >= 90, "only {changed} of 100 mutants differ from the seed");
}
