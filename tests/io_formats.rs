//! `.splat` and SPZ (issue 15 item 2): the fixtures decode to what their SOURCE.md says, the
//! real biker.spz matches its Inria-PLY decode, round trips stay within the quantisation,
//! damaged files are errors naming the file, and `vksplat convert` / `render` take the formats.

use std::path::{Path, PathBuf};
use std::process::Command;

use vksplat::io::{self, SceneFormat};
use vksplat::rng::SplitMix64;
use vksplat::scene::{sh_coeffs, GaussianScene, SplatKind};

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data");
const C0: f32 = 0.282_094_8;

fn fixture(name: &str) -> PathBuf {
    Path::new(DATA).join("splat-format-fixtures-synthetic").join(name)
}

fn out_dir(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join("io_formats").join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

fn unit_quat(q: [f32; 4]) -> [f32; 4] {
    let n = q.iter().map(|v| v * v).sum::<f32>().sqrt();
    q.map(|v| v / n)
}

/// |cos| of the angle between two rotations' quaternions (1 = same rotation).
fn quat_dot(a: [f32; 4], b: [f32; 4]) -> f32 {
    let (a, b) = (unit_quat(a), unit_quat(b));
    (0..4).map(|k| a[k] * b[k]).sum::<f32>().abs()
}

struct Gen(SplitMix64);

impl Gen {
    fn unit(&mut self) -> f32 {
        (self.0.next_u32() >> 8) as f32 / (1u32 << 24) as f32
    }
    fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.unit()
    }
}

/// A random 3DGS scene whose values stay inside both formats' ranges (colours in [0, 1], SH
/// rest in [−0.9, 0.9], log-scales in [−9, 5], positions within ±50).
fn random_scene(seed: u64, n: usize, degree: u32) -> GaussianScene {
    let mut g = Gen(SplitMix64(seed));
    let coeffs = sh_coeffs(degree);
    let mut s = GaussianScene { sh_degree: degree, ..Default::default() };
    for _ in 0..n {
        s.means.push([0; 3].map(|_| g.range(-50.0, 50.0)));
        s.log_scales.push([0; 3].map(|_| g.range(-9.0, 5.0)));
        s.quats.push([0; 4].map(|_| g.range(-1.0, 1.0)));
        s.opacity_logits.push(g.range(-6.0, 6.0));
        for _ in 0..3 {
            s.sh.push((g.range(0.02, 0.98) - 0.5) / C0);
        }
        for _ in 3..coeffs * 3 {
            s.sh.push(g.range(-0.9, 0.9));
        }
    }
    s
}

#[test]
fn splat_fixture_decodes_and_reencodes_byte_identically() {
    let path = fixture("minimal.splat");
    let bytes = std::fs::read(&path).unwrap();
    let loaded = io::load_splat(&path).unwrap();
    let s = &loaded.scene;
    assert_eq!(s.len(), 4);
    assert_eq!(s.sh_degree, 0);
    // The file: a 2x2 grid in x, z at y = 0; scale 0.1; RGB bytes (85|170, 85|170, 128);
    // alpha byte 230; rotation bytes 128,128,128,255.
    let grid = [[-1.0, 0.0, -1.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 0.0]];
    for i in 0..4 {
        assert_eq!(s.means[i], grid[i]);
        for l in s.log_scales[i] {
            assert!((l.exp() - 0.1).abs() < 1e-7, "scale {}", l.exp());
        }
        let rgb: Vec<f32> = (0..3).map(|c| 0.5 + C0 * s.sh[i * 3 + c]).collect();
        let want = [[85., 85., 128.], [170., 85., 128.], [85., 170., 128.], [170., 170., 128.]][i];
        for c in 0..3 {
            assert!((rgb[c] * 255.0 - want[c]).abs() < 1e-3, "splat {i} colour {rgb:?}");
        }
        assert!((sigmoid(s.opacity_logits[i]) - 230.0 / 255.0).abs() < 1e-6);
        // Stored as (b − 128)/128 in (w, x, y, z) order, not renormalised.
        assert_eq!(s.quats[i], [0.0, 0.0, 0.0, 127.0 / 128.0]);
    }
    // encode(decode(file)): every byte the same except the scale floats, which go through
    // ln and exp (f64) and come back within 2 ulp (0.1 → 0.099999994: bytes 204 vs 205).
    let again = io::encode_splat(s, SplatKind::Gaussian3d).unwrap();
    assert_eq!(again.len(), bytes.len());
    for (r, (a, b)) in again.chunks(32).zip(bytes.chunks(32)).enumerate() {
        assert_eq!(a[..12], b[..12], "record {r}: position");
        assert_eq!(a[24..], b[24..], "record {r}: colour, alpha, rotation");
        for k in 0..3 {
            let f = |x: &[u8]| u32::from_le_bytes(x[12 + 4 * k..16 + 4 * k].try_into().unwrap()) as i64;
            assert!((f(a) - f(b)).abs() <= 2, "record {r}: scale {k} more than 2 ulp off");
        }
    }
}

#[test]
fn spz_fixtures_decode_per_source_md() {
    // SOURCE.md: 4 points on a 2x2 grid at y = 0, log-scale −2.3125, opacity logit 2.219
    // (0.902), identity rotation; v2 decodes with z of opposite sign to v3/v4.
    let mut decoded = Vec::new();
    for (name, version, bits) in
        [("minimal-v2.spz", 2, 8), ("minimal-v3.spz", 3, 12), ("minimal-v4.spz", 4, 12), ("minimal-raw.spz", 2, 8)]
    {
        let l = io::load_spz(fixture(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!((l.version, l.fractional_bits, l.antialiased), (version, bits, false), "{name}");
        let s = &l.scene;
        assert_eq!((s.len(), s.sh_degree), (4, 0), "{name}");
        for i in 0..4 {
            assert_eq!(s.means[i][1], 0.0, "{name}: y");
            for v in [s.means[i][0], s.means[i][2]] {
                assert!(v == -1.0 || v == 0.0 || v == 1.0, "{name}: grid coordinate {v}");
            }
            assert_eq!(s.log_scales[i], [-2.3125; 3], "{name}");
            assert!((s.opacity_logits[i] - 2.219).abs() < 1e-3, "{name}: {}", s.opacity_logits[i]);
            // v2 stores x, y, z as bytes 128 = +0.0039: within one 8-bit step of identity.
            assert!(quat_dot(s.quats[i], [1.0, 0.0, 0.0, 0.0]) > 0.9999, "{name}: {:?}", s.quats[i]);
        }
        decoded.push(s.clone());
    }
    let (v2, v3, v4, raw) = (&decoded[0], &decoded[1], &decoded[2], &decoded[3]);
    assert_eq!(v3.means, v4.means, "v3 and v4 hold the same grid");
    assert_eq!(v2, raw, "the raw payload is the v2 file un-gzipped");
    let grid: Vec<[f32; 2]> = v3.means.iter().map(|m| [m[0], m[2]]).collect();
    assert_eq!(grid.iter().filter(|g| g[0] != 0.0).count(), 2, "two points at x = ±1");
    for i in 0..4 {
        assert_eq!(v2.means[i][0], v3.means[i][0]);
        assert_eq!(v2.means[i][2], -v3.means[i][2], "z of opposite sign in v2 (as generated upstream)");
    }
}

#[test]
fn spz_v3_fixture_reencodes_to_the_same_payload() {
    // gzip output depends on the deflate encoder, so compare the decompressed payloads: header
    // and every attribute byte. (v2 and v4 files encode back as v3, so only v3 can match.)
    let path = fixture("minimal-v3.spz");
    let file = std::fs::read(&path).unwrap();
    let s = io::load_spz(&path).unwrap().scene;
    let ours = io::encode_spz(&s, SplatKind::Gaussian3d).unwrap();
    assert_eq!(io::spz::spz_payload(&ours).unwrap(), io::spz::spz_payload(&file).unwrap());
    // And our encoder is deterministic.
    assert_eq!(ours, io::encode_spz(&s, SplatKind::Gaussian3d).unwrap());
    // The antialiased flag is read and warned about (the renderer has no mip filter).
    let mut raw = io::spz::spz_payload(&file).unwrap();
    raw[14] = 1;
    let l = io::decode_spz(Path::new("aa.spz"), &gzip(&raw)).unwrap();
    assert!(l.antialiased && l.warnings.iter().any(|w| w.contains("antialiased")), "{:?}", l.warnings);
}

#[test]
fn biker_spz_matches_its_inria_ply_decode() {
    let dir = Path::new(DATA).join("spz-biker-playcanvas");
    let spz = io::load_spz(dir.join("biker.spz")).unwrap();
    assert_eq!((spz.version, spz.scene.len(), spz.scene.sh_degree, spz.fractional_bits), (4, 152_746, 0, 12));
    assert!(spz.warnings.iter().any(|w| w.starts_with("198 points")), "{:?}", spz.warnings);
    let reference = io::load_ply(dir.join("biker_spz_decoded_first4096_inria.ply")).unwrap().scene;
    assert_eq!(reference.len(), 4096);
    // The reference has 45 f_rest (all 0), so it loads as SH degree 3.
    let rc = reference.coeffs();
    let s = &spz.scene;
    let (mut dp, mut ds, mut dc, mut da, mut dq) = (0f32, 0f32, 0f32, 0f32, 1f32);
    for i in 0..4096 {
        for k in 0..3 {
            dp = dp.max((s.means[i][k] - reference.means[i][k]).abs());
            ds = ds.max((s.log_scales[i][k] - reference.log_scales[i][k]).abs());
            dc = dc.max((s.sh[i * 3 + k] - reference.sh[i * rc * 3 + k]).abs());
        }
        da = da.max((sigmoid(s.opacity_logits[i]) - sigmoid(reference.opacity_logits[i])).abs());
        dq = dq.min(quat_dot(s.quats[i], reference.quats[i]));
    }
    println!("biker first 4096: |Δpos| {dp:e}, |Δlog-scale| {ds:e}, |Δdc| {dc:e}, |Δalpha| {da:e}, min |q·q'| {dq}");
    assert!(dp <= 1.0 / 4096.0, "positions within the 24-bit fixed-point step: {dp}");
    assert!(ds <= 1.0 / 16.0, "log-scales within one step: {ds}");
    assert!(dc <= 1.0 / (0.15 * 255.0), "colours within one step: {dc}");
    assert!(da <= 1.0 / 255.0, "alphas within one step: {da}");
    // Smallest-three: components to 1/511 of √½, an angle well below 0.01 rad.
    assert!(dq >= (0.005f32).cos(), "rotations within the quantisation angle: {dq}");
    // Re-encoded as v3 (gzip), the whole scene decodes to exactly the same values.
    let v3 = io::encode_spz(s, SplatKind::Gaussian3d).unwrap();
    let back = io::decode_spz(Path::new("biker-v3.spz"), &v3).unwrap();
    assert_eq!((back.version, back.fractional_bits), (3, 12));
    let b = &back.scene;
    let diff = |f: &dyn Fn(usize) -> bool| (0..s.len()).filter(|&i| f(i)).count();
    let counts = [
        diff(&|i| b.means[i] != s.means[i]),
        diff(&|i| b.log_scales[i] != s.log_scales[i]),
        diff(&|i| b.quats[i] != s.quats[i]),
        diff(&|i| b.opacity_logits[i] != s.opacity_logits[i]),
        diff(&|i| b.sh[i * 3..i * 3 + 3] != s.sh[i * 3..i * 3 + 3]),
    ];
    // Quaternions: exact but where two components are within a step of each other in
    // magnitude, so the derived largest one is re-chosen (3 of 152,746 here); same rotation.
    assert_eq!([counts[0], counts[1], counts[3], counts[4]], [0; 4], "means, scales, opacity, colour changed");
    assert!(counts[2] <= 10, "{} quaternions changed", counts[2]);
    for i in 0..s.len() {
        assert!(quat_dot(b.quats[i], s.quats[i]) > 0.99999, "point {i}: {:?} vs {:?}", b.quats[i], s.quats[i]);
    }
    println!("biker v4 -> v3: {} of {} quaternions re-chose their largest component", counts[2], s.len());
}

#[test]
fn splat_round_trip_within_quantisation() {
    for (seed, n) in [(1u64, 1usize), (2, 3), (3, 17), (4, 257)] {
        let s = random_scene(seed, n, 0);
        let bytes = io::encode_splat(&s, SplatKind::Gaussian3d).unwrap();
        assert_eq!(bytes.len(), 32 * n);
        let back = io::decode_splat(Path::new("rt.splat"), &bytes).unwrap().scene;
        assert_eq!(back.len(), n);
        for i in 0..n {
            assert_eq!(back.means[i], s.means[i], "positions are f32");
            for k in 0..3 {
                assert!((back.log_scales[i][k] - s.log_scales[i][k]).abs() < 1e-5);
                let (a, b) = (0.5 + C0 * back.sh[i * 3 + k], 0.5 + C0 * s.sh[i * 3 + k]);
                assert!((a - b).abs() <= 0.5 / 255.0 + 1e-6, "colour {a} vs {b}");
            }
            let (a, b) = (sigmoid(back.opacity_logits[i]), sigmoid(s.opacity_logits[i]));
            assert!((a - b).abs() <= 0.5 / 255.0 + 1e-6, "alpha {a} vs {b}");
            assert!(quat_dot(back.quats[i], s.quats[i]) > 0.999, "rotation {:?} vs {:?}", back.quats[i], s.quats[i]);
        }
        // Not asserted: decoded bytes encoding back to themselves. The encoder normalises the
        // quaternion, and (b − 128)/128 is only unit within the quantisation, so a rotation
        // byte can move by one; scales go through ln/exp (an ulp or two).
    }
}

#[test]
fn spz_round_trip_within_quantisation() {
    for (seed, n, degree) in [(11u64, 1usize, 0u32), (12, 5, 1), (13, 33, 2), (14, 129, 3)] {
        let s = random_scene(seed, n, degree);
        let bytes = io::encode_spz(&s, SplatKind::Gaussian3d).unwrap();
        let l = io::decode_spz(Path::new("rt.spz"), &bytes).unwrap();
        assert_eq!((l.version, l.fractional_bits), (3, 12));
        let back = l.scene;
        assert_eq!((back.len(), back.sh_degree), (n, degree));
        let coeffs = sh_coeffs(degree);
        for i in 0..n {
            for k in 0..3 {
                assert!((back.means[i][k] - s.means[i][k]).abs() <= 0.5 / 4096.0 + 1e-5);
                assert!((back.log_scales[i][k] - s.log_scales[i][k]).abs() <= 0.5 / 16.0 + 1e-5);
                assert!((back.sh[i * coeffs * 3 + k] - s.sh[i * coeffs * 3 + k]).abs() <= 0.5 / (0.15 * 255.0) + 1e-5);
            }
            for j in 1..coeffs {
                // 5 bits for degree 1 (bucket 8/128), 4 bits beyond (16/128), plus the rounding.
                let tol = if j <= 3 { 4.5 / 128.0 } else { 8.5 / 128.0 } + 1e-5;
                for c in 0..3 {
                    let at = i * coeffs * 3 + j * 3 + c;
                    assert!((back.sh[at] - s.sh[at]).abs() <= tol, "SH {j} {c}: {} vs {}", back.sh[at], s.sh[at]);
                }
            }
            let (a, b) = (sigmoid(back.opacity_logits[i]), sigmoid(s.opacity_logits[i]));
            assert!((a - b).abs() <= 0.5 / 255.0 + 1e-6);
            assert!(quat_dot(back.quats[i], s.quats[i]) > 0.99998, "rotation {:?} vs {:?}", back.quats[i], s.quats[i]);
        }
        // Re-encoding the decoded scene gives the same bytes.
        assert_eq!(io::encode_spz(&back, SplatKind::Gaussian3d).unwrap(), bytes, "n = {n}");
    }
    // Positions beyond ±2048 get fewer fractional bits instead of wrapping.
    let mut far = random_scene(15, 3, 0);
    far.means[1] = [-100_000.0, 5.0, 3.0e5];
    let l = io::decode_spz(Path::new("far.spz"), &io::encode_spz(&far, SplatKind::Gaussian3d).unwrap()).unwrap();
    assert_eq!(l.fractional_bits, 4);
    assert_eq!(l.scene.means[1], [-100_000.0, 5.0, 3.0e5]);
    far.means[0][0] = 1.0e7;
    assert!(io::encode_spz(&far, SplatKind::Gaussian3d).is_err(), "beyond the 24-bit range even at 0 bits");
}

#[test]
fn empty_scenes_and_files_are_refused() {
    // Decision: 0 splats is an error both ways, as for the PLY saver (a 0-vertex file is almost
    // certainly a mistake) and spz's own loader (numPoints 0 is invalid).
    let empty = GaussianScene::default();
    for e in [
        io::encode_splat(&empty, SplatKind::Gaussian3d).unwrap_err(),
        io::encode_spz(&empty, SplatKind::Gaussian3d).unwrap_err(),
    ] {
        assert!(e.to_string().contains("empty"), "{e}");
    }
    let e = io::decode_splat(Path::new("zero.splat"), &[]).unwrap_err().to_string();
    assert!(e.contains("zero.splat") && e.contains("empty"), "{e}");
    let mut raw = io::spz::spz_payload(&std::fs::read(fixture("minimal-v3.spz")).unwrap()).unwrap();
    raw[8..12].copy_from_slice(&0u32.to_le_bytes());
    let e = io::decode_spz(Path::new("zero.spz"), &gzip(&raw[..16])).unwrap_err().to_string();
    assert!(e.contains("zero.spz") && e.contains("no points"), "{e}");
    // A surfel scene has no place in either format.
    let s = random_scene(5, 2, 0);
    assert!(io::encode_splat(&s, SplatKind::Surfel2d).unwrap_err().to_string().contains("2DGS"));
    assert!(io::encode_spz(&s, SplatKind::Surfel2d).unwrap_err().to_string().contains("2DGS"));
}

fn gzip(bytes: &[u8]) -> Vec<u8> {
    use std::io::Write;
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    gz.write_all(bytes).unwrap();
    gz.finish().unwrap()
}

/// Every damaged variant of `bytes` decodes to `Err` naming `name`, or to `Ok` (a flipped value
/// byte can make another valid file): never a panic.
fn check_damaged(name: &str, bytes: &[u8], decode: impl Fn(&Path, &[u8]) -> Result<usize, String>) -> usize {
    let path = Path::new("/damaged").join(name);
    let mut errors = 0;
    let mut cuts: Vec<usize> = vec![0, 1, 3, 4, 8, 15, 16, 20, 31, 33, bytes.len() / 2 + 1, bytes.len() - 1];
    // .splat has no header: a cut at a record boundary is a valid shorter file.
    cuts.retain(|&c| c < bytes.len() && !(name.ends_with(".splat") && c > 0 && c % 32 == 0));
    for cut in cuts {
        let e = decode(&path, &bytes[..cut]).expect_err(&format!("{name} truncated at {cut} must be refused"));
        assert!(e.contains(&path.display().to_string()), "{name} cut at {cut}: {e}");
        errors += 1;
    }
    for at in 0..bytes.len() {
        for x in [0x01u8, 0x80, 0xff] {
            let mut b = bytes.to_vec();
            b[at] ^= x;
            if let Err(e) = decode(&path, &b) {
                assert!(e.contains(&path.display().to_string()), "{name} byte {at} ^ {x:#x}: {e}");
                errors += 1;
            }
        }
    }
    errors
}

#[test]
fn damaged_inputs_are_errors_naming_the_file() {
    let splat = |p: &Path, b: &[u8]| io::decode_splat(p, b).map(|l| l.scene.len()).map_err(|e| e.to_string());
    let spz = |p: &Path, b: &[u8]| io::decode_spz(p, b).map(|l| l.scene.len()).map_err(|e| e.to_string());
    let bytes = std::fs::read(fixture("minimal.splat")).unwrap();
    check_damaged("minimal.splat", &bytes, splat);
    // A NaN position or a negative scale.
    for (at, what) in [(4usize, "not finite"), (12, "positive")] {
        let mut b = bytes.clone();
        b[at..at + 4].copy_from_slice(&if at == 4 { f32::NAN } else { -1.0 }.to_le_bytes());
        let e = splat(Path::new("nan.splat"), &b).unwrap_err();
        assert!(e.contains("nan.splat") && e.contains("splat 0") && e.contains(what), "{e}");
    }
    for name in ["minimal-v2.spz", "minimal-v3.spz", "minimal-v4.spz"] {
        let b = std::fs::read(fixture(name)).unwrap();
        let errors = check_damaged(name, &b, spz);
        println!("{name}: {errors} damaged variants refused");
    }
    // Wrong magic, unknown version, a huge count (raw payload re-gzipped so only the header lies).
    let raw = io::spz::spz_payload(&std::fs::read(fixture("minimal-v3.spz")).unwrap()).unwrap();
    let cases: [(usize, u32, &str); 4] =
        [(0, 0x1234_5678, "magic"), (4, 7, "version 7"), (8, u32::MAX, "numPoints"), (8, 1_000_000, "numPoints")];
    for (at, value, want) in cases {
        let mut b = raw.clone();
        b[at..at + 4].copy_from_slice(&value.to_le_bytes());
        let e = spz(Path::new("bad.spz"), &gzip(&b)).unwrap_err();
        assert!(e.contains("bad.spz") && e.contains(want), "{want}: {e}");
    }
    // A count that the compressed size allows but the stream does not hold.
    let mut b = raw.clone();
    b[8..12].copy_from_slice(&5u32.to_le_bytes());
    let e = spz(Path::new("short.spz"), &gzip(&b)).unwrap_err();
    assert!(e.contains("short.spz") && e.contains("truncated"), "{e}");
    // v4: a huge count, and a TOC that claims more than the count needs.
    let v4 = std::fs::read(fixture("minimal-v4.spz")).unwrap();
    let mut b = v4.clone();
    b[8..12].copy_from_slice(&u32::MAX.to_le_bytes());
    assert!(spz(Path::new("huge4.spz"), &b).unwrap_err().contains("numPoints"));
    let mut b = v4.clone();
    b[40..48].copy_from_slice(&(1u64 << 40).to_le_bytes());
    assert!(spz(Path::new("toc.spz"), &b).unwrap_err().contains("toc.spz"));
    // Through the file loader: the error names the real path.
    let dir = out_dir("damaged");
    let p = dir.join("cut.spz");
    std::fs::write(&p, &std::fs::read(fixture("minimal-v3.spz")).unwrap()[..40]).unwrap();
    let e = io::load_scene(&p).unwrap_err().to_string();
    assert!(e.contains(&p.display().to_string()), "{e}");
}

#[test]
fn scene_format_by_extension() {
    assert_eq!(SceneFormat::of(Path::new("a.SPLAT")), SceneFormat::Splat);
    assert_eq!(SceneFormat::of(Path::new("a/b.spz")), SceneFormat::Spz);
    assert_eq!(SceneFormat::of(Path::new("point_cloud.ply")), SceneFormat::Ply);
    assert_eq!(SceneFormat::of(Path::new("noext")), SceneFormat::Ply);
    // save_scene/load_scene dispatch, and the notes on what was dropped.
    let dir = out_dir("dispatch");
    let s = random_scene(21, 9, 2);
    let notes = io::save_scene(dir.join("s.splat"), &s, SplatKind::Gaussian3d).unwrap();
    assert_eq!(notes.len(), 1, "{notes:?}");
    assert!(notes[0].contains("SH degree 2"), "{notes:?}");
    assert!(io::save_scene(dir.join("s.spz"), &s, SplatKind::Gaussian3d).unwrap().is_empty());
    assert_eq!(io::load_scene(dir.join("s.splat")).unwrap().scene.sh_degree, 0);
    assert_eq!(io::load_scene(dir.join("s.spz")).unwrap().scene.sh_degree, 2);
    // As surfels only with the conversion.
    assert!(io::load_scene_as(dir.join("s.spz"), SplatKind::Surfel2d, false).is_err());
    let l = io::load_scene_as(dir.join("s.spz"), SplatKind::Surfel2d, true).unwrap();
    assert_eq!((l.kind, l.scene.len()), (SplatKind::Surfel2d, 9));
}

fn vksplat(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_vksplat")).args(args).output().expect("run vksplat")
}

#[test]
fn cli_convert_both_ways_and_render_spz() {
    let dir = out_dir("cli");
    let s = random_scene(31, 40, 1);
    let ply = dir.join("in.ply");
    io::save_ply(&ply, &s, None).unwrap();
    let p = |name: &str| dir.join(name).to_str().unwrap().to_string();
    for (from, to) in [("in.ply", "a.splat"), ("a.splat", "a.ply"), ("in.ply", "b.spz"), ("b.spz", "b.ply")] {
        let out = vksplat(&["convert", &p(from), &p(to)]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "convert {from} {to}: {stderr}");
        if to == "a.splat" {
            assert!(stderr.contains("SH degree 1 dropped"), "{stderr}");
        }
    }
    let a = io::load_ply(dir.join("a.ply")).unwrap().scene;
    let b = io::load_ply(dir.join("b.ply")).unwrap().scene;
    assert_eq!((a.len(), a.sh_degree, b.len(), b.sh_degree), (40, 0, 40, 1));
    assert_eq!(a.means, s.means);
    for i in 0..40 {
        for k in 0..3 {
            assert!((b.means[i][k] - s.means[i][k]).abs() <= 0.5 / 4096.0 + 1e-5);
        }
    }
    // A 2DGS scene is refused by .splat; a missing input names its path.
    let surf = dir.join("surf.ply");
    io::save_surfel_ply(&surf, &s, None).unwrap();
    let out = vksplat(&["convert", surf.to_str().unwrap(), &p("surf.splat")]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("2DGS"));
    assert!(!dir.join("surf.splat").exists());
    let out = vksplat(&["convert", &p("missing.spz"), &p("x.ply")]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("missing.spz"));
    // info describes a .spz.
    let out = vksplat(&["info", &p("b.spz")]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success() && stdout.contains("b.spz") && stdout.contains("3dgs"), "{stdout}");
    // render reads .spz: the same image as from the PLY it converts to (one decode path).
    let mut pngs = Vec::new();
    for scene in ["b.spz", "b.ply"] {
        let png = p(&format!("{scene}.png"));
        let out = vksplat(&["render", &p(scene), "-o", &png, "--width", "64", "--height", "48"]);
        assert!(out.status.success(), "render {scene}: {}", String::from_utf8_lossy(&out.stderr));
        pngs.push(std::fs::read(&png).unwrap());
    }
    assert_eq!(pngs[0], pngs[1], "rendering b.spz and its PLY conversion give the same PNG");
}
