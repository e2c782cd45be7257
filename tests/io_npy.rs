//! Feature maps as `.npy` (float32 and float16), their writer, and the PCA picture.

mod common;

use std::path::{Path, PathBuf};

use common::Rng;
use vksplat::io::npy::{
    f16_to_f32, feature_npy_bytes, leading_eigen, parse_feature_npy, pca_sample_count, symmetric_eigen,
};
use vksplat::io::{
    feature_npy_path, feature_pca, feature_pca_rgb, load_feature_npy, save_feature_npy, save_feature_pca_png,
    FeatureMap,
};
use vksplat::Error;

/// `np.save` of `np.array([0, -0, 2**-24, 6.0975e-5, 6.1035e-5, 65504, -2, 1/3, 1, -65504, 0.5,
/// 1e-7], dtype=np.float16).reshape(2, 2, 3)`: the bytes NumPy 2.4 wrote.
fn numpy_f16() -> Vec<u8> {
    let mut b = b"\x93NUMPY\x01\x00v\x00{'descr': '<f2', 'fortran_order': False, 'shape': (2, 2, 3), }".to_vec();
    b.resize(127, b' ');
    b.push(b'\n');
    b.extend(hex("000000800100ff030004ff7b00c05535003cfffb00380200"));
    b
}

/// `np.save` of `np.arange(12, dtype=np.float32).reshape(3, 2, 2) * 0.25 - 1`.
fn numpy_f32() -> Vec<u8> {
    let mut b = b"\x93NUMPY\x01\x00v\x00{'descr': '<f4', 'fortran_order': False, 'shape': (3, 2, 2), }".to_vec();
    b.resize(127, b' ');
    b.push(b'\n');
    b.extend(hex("000080bf000040bf000000bf000080be000000000000803e0000003f0000403f0000803f0000a03f0000c03f0000e03f"));
    b
}

fn hex(s: &str) -> Vec<u8> {
    (0..s.len()).step_by(2).map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap()).collect()
}

/// An `.npy` with the given header fields and body.
fn npy(descr: &str, fortran: &str, shape: &str, body: &[u8]) -> Vec<u8> {
    let mut h = format!("{{'descr': '{descr}', 'fortran_order': {fortran}, 'shape': {shape}, }}");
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

/// A version-1.0 `.npy` whose header is exactly `text` (no body).
fn raw_header(text: &str) -> Vec<u8> {
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(text.len() as u16).to_le_bytes());
    out.extend_from_slice(text.as_bytes());
    out
}

fn f16_body(bits: &[u16]) -> Vec<u8> {
    bits.iter().flat_map(|b| b.to_le_bytes()).collect()
}

fn tmp_dir(test: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("vksplat-io-npy-{test}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn float16_bit_patterns() {
    let known: [(u16, f32); 16] = [
        (0x0000, 0.0),
        (0x8000, -0.0),
        (0x0001, 5.960_464_5e-8),  // smallest subnormal, 2^-24
        (0x0002, 1.192_092_9e-7),  // 2^-23
        (0x03ff, 6.097_555e-5),    // largest subnormal
        (0x0400, 6.103_515_6e-5),  // smallest normal, 2^-14
        (0x8001, -5.960_464_5e-8), // negative subnormal
        (0x3c00, 1.0),
        (0x3c01, 1.000_976_6),
        (0xc000, -2.0),
        (0x3555, 0.333_251_95),
        (0x3800, 0.5),
        (0x7bff, 65504.0),
        (0xfbff, -65504.0),
        (0x7c00, f32::INFINITY),
        (0xfc00, f32::NEG_INFINITY),
    ];
    for (bits, want) in known {
        let got = f16_to_f32(bits);
        assert_eq!(got.to_bits(), want.to_bits(), "{bits:#06x}: {got:e} vs {want:e}");
    }
    for nan in [0x7c01u16, 0x7e00, 0xfe00, 0x7fff] {
        assert!(f16_to_f32(nan).is_nan(), "{nan:#06x}");
    }
    // Every pattern against the definition: (−1)^s · 2^(e−15) · (1 + m/1024), subnormal m · 2^−24.
    for bits in 0..=u16::MAX {
        let (s, e, m) = (bits >> 15, (bits >> 10) & 0x1f, bits & 0x3ff);
        let got = f16_to_f32(bits);
        if e == 31 {
            assert_eq!(got.is_nan(), m != 0, "{bits:#06x}");
            assert!(got.is_nan() || got.is_infinite());
            continue;
        }
        let magnitude = if e == 0 {
            f64::from(m) * 2f64.powi(-24)
        } else {
            2f64.powi(i32::from(e) - 15) * (1.0 + f64::from(m) / 1024.0)
        };
        let want = if s == 1 { -magnitude } else { magnitude };
        assert_eq!(f64::from(got), want, "{bits:#06x}");
        assert_eq!(got.is_sign_negative(), s == 1, "{bits:#06x} sign");
    }
}

#[test]
fn reads_what_numpy_wrote() {
    let p = Path::new("numpy_f16.npy");
    let m = parse_feature_npy(p, &numpy_f16()).unwrap();
    assert_eq!((m.channels, m.height, m.width), (2, 2, 3));
    let want: [f32; 12] = [
        0.0,
        -0.0,
        5.960_464_5e-8,
        6.097_555e-5,
        6.103_515_6e-5,
        65504.0,
        -2.0,
        0.333_251_95,
        1.0,
        -65504.0,
        0.5,
        1.192_092_9e-7,
    ];
    assert_eq!(m.data.iter().map(|v| v.to_bits()).collect::<Vec<_>>(), want.map(f32::to_bits).to_vec());
    let m = parse_feature_npy(p, &numpy_f32()).unwrap();
    assert_eq!((m.channels, m.height, m.width), (3, 2, 2));
    assert_eq!(m.data, (0..12).map(|i| i as f32 * 0.25 - 1.0).collect::<Vec<_>>());
    assert_eq!(m.channel(2), &[1.0, 1.25, 1.5, 1.75]);
    // And the writer produces exactly NumPy's bytes.
    assert_eq!(feature_npy_bytes(&m).unwrap(), numpy_f32());
    // Format 2.0 (4-byte header length) reads the same.
    let v1 = numpy_f32();
    let mut v2 = b"\x93NUMPY\x02\x00".to_vec();
    v2.extend_from_slice(&118u32.to_le_bytes());
    v2.extend_from_slice(&v1[10..]);
    assert_eq!(parse_feature_npy(p, &v2).unwrap(), m);
}

#[test]
fn round_trips_and_paths() {
    let dir = tmp_dir("roundtrip");
    let mut rng = Rng::for_test("npy_roundtrip");
    for (c, h, w) in [(1u32, 1u32, 1u32), (3, 2, 5), (33, 7, 4), (5, 1, 9)] {
        let n = (c * h * w) as usize;
        let data: Vec<f32> = (0..n).map(|_| f32::from_bits(rng.next_u32() & 0xbf7f_ffff)).collect(); // finite
        let map = FeatureMap::new(c, h, w, data).unwrap();
        let path = dir.join(format!("f_{c}_{h}_{w}.npy"));
        save_feature_npy(&path, &map).unwrap();
        let back = load_feature_npy(&path).unwrap();
        assert_eq!(
            back.data.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            map.data.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        );
        assert_eq!((back.channels, back.height, back.width), (c, h, w));
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(bytes.len() % 4, 0);
        let header_end = 10 + u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
        assert_eq!(header_end % 64, 0, "NumPy aligns the data to 64 bytes");
        assert_eq!(bytes[header_end - 1], b'\n');
    }
    // No temporary file is left behind.
    let leftovers: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().contains(".tmp-"))
        .collect();
    assert!(leftovers.is_empty());
    assert_eq!(
        feature_npy_path(Path::new("/data/feat"), Path::new("images/frame_0001.png")),
        PathBuf::from("/data/feat/frame_0001.npy")
    );
    assert!(FeatureMap::new(2, 2, 2, vec![0.0; 7]).is_err());
    assert!(FeatureMap::new(0, 2, 2, vec![]).is_err());
    assert!(save_feature_npy(
        dir.join("bad.npy"),
        &FeatureMap { channels: 2, height: 2, width: 2, data: vec![0.0; 3] }
    )
    .is_err());
    let missing = load_feature_npy(dir.join("missing.npy"));
    assert!(matches!(missing, Err(Error::Io { .. })), "{missing:?}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn every_malformed_input_is_a_format_error() {
    let good_f4 = npy("<f4", "False", "(2, 1, 2)", &[0u8; 16]);
    let good_f2 = npy("<f2", "False", "(2, 1, 2)", &f16_body(&[0x3c00; 4]));
    let name = Path::new("feature_targets/img_7.npy");
    assert!(parse_feature_npy(name, &good_f4).is_ok() && parse_feature_npy(name, &good_f2).is_ok());
    let mut cases: Vec<(&str, Vec<u8>, &str)> = vec![
        ("empty file", Vec::new(), "magic"),
        ("bad magic", b"PK\x03\x04rest".to_vec(), "magic"),
        ("magic only", b"\x93NUMPY".to_vec(), "truncated header"),
        ("version 4", [b"\x93NUMPY\x04\x00".as_slice(), &[10, 0]].concat(), "version"),
        ("short header", good_f4[..40].to_vec(), "truncated header"),
        ("truncated body", good_f4[..good_f4.len() - 1].to_vec(), "truncated data"),
        ("truncated f16 body", good_f2[..good_f2.len() - 2].to_vec(), "truncated data"),
        ("trailing bytes", [good_f4.as_slice(), &[0, 0, 0, 0]].concat(), "extra"),
        ("float64", npy("<f8", "False", "(2, 1, 2)", &[0u8; 32]), "dtype"),
        ("big-endian f4", npy(">f4", "False", "(2, 1, 2)", &[0u8; 16]), "dtype"),
        ("int32", npy("<i4", "False", "(2, 1, 2)", &[0u8; 16]), "dtype"),
        ("uint8", npy("|u1", "False", "(2, 1, 2)", &[0u8; 4]), "dtype"),
        ("fortran order", npy("<f4", "True", "(2, 1, 2)", &[0u8; 16]), "fortran"),
        ("2 dims", npy("<f4", "False", "(2, 2)", &[0u8; 16]), "dimensions"),
        ("4 dims", npy("<f4", "False", "(1, 2, 1, 2)", &[0u8; 16]), "dimensions"),
        ("scalar", npy("<f4", "False", "()", &[0u8; 4]), "dimensions"),
        ("zero channels", npy("<f4", "False", "(0, 4, 4)", &[]), "zero dimension"),
        ("zero width", npy("<f2", "False", "(3, 4, 0)", &[]), "zero dimension"),
        ("huge dimension", npy("<f4", "False", "(1, 1, 4294967296)", &[]), "beyond u32"),
        ("overflowing shape", npy("<f4", "False", "(4294967295, 4294967295, 4294967295)", &[]), "overflows"),
        ("NaN f32", npy("<f4", "False", "(2, 1, 2)", &[0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0xc0, 0x7f]), "NaN"),
        ("Inf f32", npy("<f4", "False", "(1, 1, 2)", &[0, 0, 0x80, 0x7f, 0, 0, 0, 0]), "inf"),
        ("NaN f16", npy("<f2", "False", "(1, 2, 2)", &f16_body(&[0x3c00, 0x7e00, 0, 0])), "NaN"),
        ("-Inf f16", npy("<f2", "False", "(1, 1, 3)", &f16_body(&[0, 0, 0xfc00])), "inf"),
        ("no descr", raw_header("{'fortran_order': False, 'shape': (1, 1, 1), }"), "descr"),
        ("no shape", raw_header("{'descr': '<f4', 'fortran_order': False, }"), "shape"),
        ("not a dict", b"\x93NUMPY\x01\x00\x04\x00abcd".to_vec(), "expected '{'"),
        ("header not text", [b"\x93NUMPY\x01\x00\x02\x00".as_slice(), &[0xff, 0xfe]].concat(), "not text"),
        ("shape not a tuple", npy("<f4", "False", "'x'", &[]), "not a tuple"),
        ("bad dimension", npy("<f4", "False", "(2, -1, 2)", &[]), "bad dimension"),
    ];
    // A header length pointing past the end of the file.
    let mut long = good_f4.clone();
    long[8] = 0xff;
    long[9] = 0x7f;
    cases.push(("header length past the end", long, "truncated header"));
    for (what, bytes, needle) in cases {
        match parse_feature_npy(name, &bytes) {
            Err(Error::Format { path, reason }) => {
                assert_eq!(path, name, "{what}: error names the file");
                assert!(reason.to_lowercase().contains(&needle.to_lowercase()), "{what}: {reason:?} lacks {needle:?}");
                // The Display names the file too.
                let shown = Error::Format { path, reason }.to_string();
                assert!(shown.contains("img_7.npy"), "{what}: {shown}");
            }
            other => panic!("{what}: {other:?}"),
        }
    }
    // The position of the first bad value is named.
    let mut body = vec![0u8; 4 * 2 * 3 * 4];
    let at = ((3 + 2) * 4 + 1) * 4; // (c 1, y 2, x 1) of (2, 3, 4): ((c·3 + y)·4 + x)·4 bytes
    body[at..at + 4].copy_from_slice(&f32::NAN.to_le_bytes());
    let Err(Error::Format { reason, .. }) = parse_feature_npy(name, &npy("<f4", "False", "(2, 3, 4)", &body)) else {
        panic!("NaN accepted");
    };
    assert!(reason.contains("(c 1, y 2, x 1)"), "{reason}");
    // Through the file reader as well.
    let dir = tmp_dir("malformed");
    let path = dir.join("bad.npy");
    std::fs::write(&path, npy("<f8", "False", "(1, 1, 1)", &[0u8; 8])).unwrap();
    assert!(matches!(load_feature_npy(&path), Err(Error::Format { path: p, .. }) if p == path));
    std::fs::remove_dir_all(&dir).ok();
}

/// A synthetic `(C, h, w)` map whose pixels are `mean + Σ_j a_j(p) dir_j + noise` with known
/// principal directions `dir_j` of decreasing spread.
fn structured_map(rng: &mut Rng, c: usize, h: u32, w: u32, spreads: &[f64]) -> (FeatureMap, Vec<Vec<f64>>) {
    let mut dirs: Vec<Vec<f64>> = Vec::new();
    for _ in spreads {
        let mut d: Vec<f64> = (0..c).map(|_| (rng.next_u32() as f64 / u32::MAX as f64) - 0.5).collect();
        for prev in &dirs {
            let dot: f64 = d.iter().zip(prev).map(|(a, b)| a * b).sum();
            d.iter_mut().zip(prev).for_each(|(a, b)| *a -= dot * b);
        }
        let n = d.iter().map(|v| v * v).sum::<f64>().sqrt();
        d.iter_mut().for_each(|v| *v /= n);
        dirs.push(d);
    }
    let p = (h * w) as usize;
    let mut data = vec![0.0f32; c * p];
    for px in 0..p {
        let mut v: Vec<f64> = (0..c)
            .map(|ch| 0.3 + 0.01 * ((rng.next_u32() as f64 / u32::MAX as f64) - 0.5) + ch as f64 * 0.01)
            .collect();
        for (d, s) in dirs.iter().zip(spreads) {
            let a = s * ((rng.next_u32() as f64 / u32::MAX as f64) * 2.0 - 1.0);
            v.iter_mut().zip(d).for_each(|(x, dv)| *x += a * dv);
        }
        for ch in 0..c {
            data[ch * p + px] = v[ch] as f32;
        }
    }
    (FeatureMap::new(c as u32, h, w, data).unwrap(), dirs)
}

#[test]
fn eigen_solvers_agree() {
    let mut rng = Rng::for_test("pca_eigen");
    for n in [1usize, 2, 3, 5, 9, 20, 70] {
        // A random PSD matrix B Bᵀ.
        let b: Vec<f64> = (0..n * n).map(|_| rng.next_u32() as f64 / u32::MAX as f64 - 0.5).collect();
        let mut a = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..n {
                a[i * n + j] = (0..n).map(|k| b[i * n + k] * b[j * n + k]).sum();
            }
        }
        let (values, vectors) = symmetric_eigen(&a, n);
        for (lam, v) in values.iter().zip(&vectors) {
            let av: Vec<f64> = (0..n).map(|i| (0..n).map(|j| a[i * n + j] * v[j]).sum()).collect();
            let resid = av.iter().zip(v).map(|(x, y)| (x - lam * y).powi(2)).sum::<f64>().sqrt();
            assert!(resid < 1e-10 * values[0].max(1.0), "n {n}: Jacobi residual {resid:e}");
        }
        assert!(values.windows(2).all(|w| w[0] >= w[1]), "n {n}: eigenvalues not descending");
        let (top, top_vectors) = leading_eigen(&a, n, 3);
        assert_eq!(top.len(), n.min(3));
        for j in 0..top.len() {
            assert!((top[j] - values[j]).abs() <= 1e-9 * values[0], "n {n}: λ{j} {} vs {}", top[j], values[j]);
            let gap = if j + 1 < n { values[j] - values[j + 1] } else { values[j] };
            if gap > 1e-3 * values[0] {
                let dot: f64 = top_vectors[j].iter().zip(&vectors[j]).map(|(x, y)| x * y).sum();
                assert!(1.0 - dot.abs() < 1e-8, "n {n}: component {j} |dot| {}", dot.abs());
            }
        }
    }
}

#[test]
fn pca_finds_the_structure_and_is_deterministic() {
    let mut rng = Rng::for_test("pca_structure");
    for c in [3usize, 5, 16, 100, 256] {
        let (map, dirs) = structured_map(&mut rng, c, 23, 31, &[1.0, 0.5, 0.2]);
        let pca = feature_pca(&map).unwrap();
        assert_eq!(pca.components.len(), 3);
        for (j, (got, want)) in pca.components.iter().zip(&dirs).enumerate() {
            let dot: f64 = got.iter().zip(want).map(|(a, b)| a * b).sum();
            assert!(dot.abs() > 0.99, "C {c}: component {j} |dot| {}", dot.abs());
            // Sign rule: the largest-magnitude coefficient is positive.
            let big = got.iter().fold(0.0f64, |m, v| if v.abs() > m.abs() { *v } else { m });
            assert!(big > 0.0, "C {c}: component {j} sign");
            let n: f64 = got.iter().map(|v| v * v).sum();
            assert!((n - 1.0).abs() < 1e-12);
        }
        assert!(pca.variances.windows(2).all(|w| w[0] >= w[1]));
        let rgb = feature_pca_rgb(&map).unwrap();
        assert_eq!(rgb.len(), 3 * 23 * 31);
        assert!(rgb.iter().all(|v| (0.0..=1.0).contains(v)));
        // The 1st–99th percentile map: about 1% of pixels at each end.
        for j in 0..3 {
            let zeros = rgb.iter().skip(j).step_by(3).filter(|&&v| v == 0.0).count();
            let ones = rgb.iter().skip(j).step_by(3).filter(|&&v| v == 1.0).count();
            assert!(
                (3..=15).contains(&zeros) && (3..=15).contains(&ones),
                "C {c} channel {j}: {zeros} zeros, {ones} ones"
            );
        }
        assert_eq!(rgb, feature_pca_rgb(&map).unwrap(), "not deterministic");
        // Flipping the features' sign flips the projections but not the picture's components'
        // sign rule: the picture is the mirror image (1 − v) of the original.
        let neg = FeatureMap { data: map.data.iter().map(|v| -v).collect(), ..map.clone() };
        let rgb_neg = feature_pca_rgb(&neg).unwrap();
        let worst = rgb.iter().zip(&rgb_neg).map(|(a, b)| (a - (1.0 - b)).abs()).fold(0.0f32, f32::max);
        assert!(worst < 1e-4, "C {c}: sign-flipped picture differs by {worst}");
    }
}

#[test]
fn pca_of_few_channels_and_degenerate_maps() {
    let mut rng = Rng::for_test("pca_small");
    // C = 1: red is the (percentile-mapped) feature, green and blue are 0.
    let p = 10 * 12;
    let data: Vec<f32> = (0..p).map(|i| i as f32 / p as f32).collect();
    let map = FeatureMap::new(1, 10, 12, data.clone()).unwrap();
    let rgb = feature_pca_rgb(&map).unwrap();
    assert!(rgb.iter().skip(1).step_by(3).chain(rgb.iter().skip(2).step_by(3)).all(|&v| v == 0.0));
    let red: Vec<f32> = rgb.iter().step_by(3).copied().collect();
    assert!(red.windows(2).all(|w| w[0] <= w[1]), "monotone in the feature");
    assert_eq!((red[0], red[p - 1]), (0.0, 1.0));
    // C = 2: blue is 0.
    let (map2, _) = structured_map(&mut rng, 2, 9, 9, &[1.0, 0.3]);
    let rgb2 = feature_pca_rgb(&map2).unwrap();
    assert!(rgb2.iter().skip(2).step_by(3).all(|&v| v == 0.0));
    assert!(rgb2.iter().skip(1).step_by(3).any(|&v| v > 0.0));
    // A constant map: no spread anywhere, all black; one pixel; NaN refused.
    let flat = FeatureMap::new(4, 3, 3, vec![0.7; 36]).unwrap();
    assert!(feature_pca_rgb(&flat).unwrap().iter().all(|&v| v == 0.0));
    let one = FeatureMap::new(6, 1, 1, vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]).unwrap();
    assert_eq!(feature_pca_rgb(&one).unwrap(), vec![0.0; 3]);
    let mut bad = flat.clone();
    bad.data[5] = f32::NAN;
    assert!(feature_pca_rgb(&bad).is_err());
    // Sampling: everything for small images, a bounded count for big ones.
    assert_eq!(pca_sample_count(3, 1000), 1000);
    assert_eq!(pca_sample_count(512, 1 << 20), 4096);
    assert_eq!(pca_sample_count(16, 1 << 20), 65536);
}

#[test]
fn pca_png_is_written() {
    let mut rng = Rng::for_test("pca_png");
    let dir = tmp_dir("png");
    let (map, _) = structured_map(&mut rng, 8, 17, 29, &[1.0, 0.6, 0.3]);
    let path = dir.join("pca.png");
    save_feature_pca_png(&path, &map).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    assert!(bytes.starts_with(b"\x89PNG\r\n\x1a\n"));
    // IHDR: width, height, 8-bit RGB.
    assert_eq!(&bytes[16..24], &[0, 0, 0, 29, 0, 0, 0, 17]);
    assert_eq!((bytes[24], bytes[25]), (8, 2));
    std::fs::remove_dir_all(&dir).ok();
}
