//! PLY loader/saver tests on the real files in ../shared/data and on generated bad inputs.

use std::path::{Path, PathBuf};

use vksplat::io::ply::OPACITY_LOGIT_CLAMP;
use vksplat::io::{load_ply, save_ply};
use vksplat::scene::GaussianScene;
use vksplat::Error;

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data");

fn data(rel: &str) -> PathBuf {
    Path::new(DATA).join(rel)
}

const FRUIT62: &str = "3dgs-ply-fruit-drops/fruit_drops_minimal_inria62.ply";
const FRUIT63: &str = "3dgs-ply-fruit-drops/fruit_drops_minimal.ply";
const DONUT: &str = "3dgs-ply-donut-sh0/donut_fused.ply";
const PC_SHORT: &str = "3dgs-ply-pc-short-truncated/pc_short.ply";

/// A fresh, empty directory for one test.
fn tmp_dir(test: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("vksplat-io-ply-{}-{test}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn read(p: &Path) -> Vec<u8> {
    std::fs::read(p).unwrap()
}

/// Length of the header including "end_header\n", found independently of the loader.
fn header_len(bytes: &[u8]) -> usize {
    let tag = b"end_header\n";
    bytes.windows(tag.len()).position(|w| w == tag).unwrap() + tag.len()
}

fn f32_at(bytes: &[u8], off: usize) -> f32 {
    f32::from_le_bytes(bytes[off..off + 4].try_into().unwrap())
}

/// Record `i` of an all-float binary file with `nprops` properties.
fn raw_record(bytes: &[u8], nprops: usize, i: usize) -> Vec<f32> {
    let base = header_len(bytes) + i * nprops * 4;
    (0..nprops).map(|j| f32_at(bytes, base + j * 4)).collect()
}

/// Checks Gaussian `i` of an SH3 scene against a raw record in Inria order (62 floats).
fn assert_inria_record(scene: &GaussianScene, normals: Option<&Vec<[f32; 3]>>, i: usize, raw: &[f32]) {
    let same = |a: f32, b: f32, what: &str| assert_eq!(a.to_bits(), b.to_bits(), "G{i} {what}: {a} vs {b}");
    for c in 0..3 {
        same(scene.means[i][c], raw[c], "mean");
        if let Some(n) = normals {
            same(n[i][c], raw[3 + c], "normal");
        }
        same(scene.log_scales[i][c], raw[55 + c], "scale");
    }
    let sh = scene.sh_of(i);
    assert_eq!(sh.len(), 48);
    for c in 0..3 {
        same(sh[c], raw[6 + c], "f_dc");
        for k in 1..16 {
            // f_rest_{c*15 + k-1} is coefficient k of channel c.
            same(sh[k * 3 + c], raw[9 + c * 15 + (k - 1)], "f_rest");
        }
    }
    same(scene.opacity_logits[i], raw[54], "opacity");
    for q in 0..4 {
        same(scene.quats[i][q], raw[58 + q], "rot");
    }
}

/// The error text must name the file and contain every `needle`.
fn assert_format_err(result: vksplat::Result<impl std::fmt::Debug>, path: &Path, needles: &[&str]) {
    let err = result.expect_err("expected an error");
    assert!(matches!(err, Error::Format { .. }), "not a Format error: {err:?}");
    let msg = err.to_string();
    let name = path.file_name().unwrap().to_str().unwrap();
    assert!(msg.contains(name), "error does not name the file: {msg}");
    for n in needles {
        assert!(msg.contains(n), "error lacks {n:?}: {msg}");
    }
}

#[test]
fn fruit_drops_inria62_matches_raw_decode() {
    let path = data(FRUIT62);
    let bytes = read(&path);
    let loaded = load_ply(&path).unwrap();
    let s = &loaded.scene;
    assert_eq!(s.len(), 4721);
    assert_eq!(s.sh_degree, 3);
    s.validate().unwrap();
    assert!(loaded.warnings.is_empty(), "{:?}", loaded.warnings);
    let normals = loaded.normals.as_ref().expect("file has nx ny nz");
    assert!(normals.iter().all(|n| *n == [0.0; 3]));
    for i in [0, 1, 2360, 4720] {
        assert_inria_record(s, Some(normals), i, &raw_record(&bytes, 62, i));
    }
    // f_rest is really non-trivial in this file, so the channel-major mapping was exercised.
    assert!(s.sh_of(0)[3..].iter().any(|&v| v != 0.0));
}

#[test]
fn fruit_drops_extra_transform_property_is_ignored() {
    let path = data(FRUIT63);
    let bytes = read(&path);
    let a = load_ply(&path).unwrap();
    let b = load_ply(data(FRUIT62)).unwrap();
    assert_eq!(a, b);
    // Independent check with the 63-float (252-byte) stride.
    let raw = raw_record(&bytes, 63, 4720);
    assert_inria_record(&a.scene, a.normals.as_ref(), 4720, &raw[..62]);
}

#[test]
fn fruit_drops_save_is_byte_identical() {
    let dir = tmp_dir("fruit_save");
    let src = data(FRUIT62);
    let loaded = load_ply(&src).unwrap();
    let out = dir.join("out.ply");
    save_ply(&out, &loaded.scene, loaded.normals.as_deref()).unwrap();
    assert!(read(&src) == read(&out), "saved file differs from the original");
    // Only the result is left in the directory (the temporary file was renamed).
    let names: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(names, vec![std::ffi::OsString::from("out.ply")]);
    // Saving over an existing file replaces it.
    let mut smaller = loaded.scene.clone();
    smaller.means.truncate(10);
    smaller.log_scales.truncate(10);
    smaller.quats.truncate(10);
    smaller.opacity_logits.truncate(10);
    smaller.sh.truncate(10 * 48);
    save_ply(&out, &smaller, None).unwrap();
    let again = load_ply(&out).unwrap();
    assert_eq!(again.scene, smaller);
    assert_eq!(again.normals, Some(vec![[0.0; 3]; 10]));
}

#[test]
fn donut_sh0_other_order_no_normals() {
    let path = data(DONUT);
    let bytes = read(&path);
    let loaded = load_ply(&path).unwrap();
    let s = &loaded.scene;
    assert_eq!(s.len(), 45_624);
    assert_eq!(s.sh_degree, 0);
    assert_eq!(s.sh.len(), 45_624 * 3);
    assert_eq!(loaded.normals, None);
    assert!(loaded.warnings.is_empty());
    // On disk: x y z f_dc_0..2 opacity scale_0..2 rot_0..3 (14 floats).
    for i in [0, 12_345, 45_623] {
        let r = raw_record(&bytes, 14, i);
        assert_eq!(s.means[i], [r[0], r[1], r[2]]);
        assert_eq!(s.sh_of(i), &r[3..6]);
        assert_eq!(s.opacity_logits[i], r[6]);
        assert_eq!(s.log_scales[i], [r[7], r[8], r[9]]);
        assert_eq!(s.quats[i], [r[10], r[11], r[12], r[13]]);
    }
}

#[test]
fn donut_saves_in_inria_layout_and_reloads() {
    let dir = tmp_dir("donut_save");
    let loaded = load_ply(data(DONUT)).unwrap();
    let out = dir.join("donut_inria.ply");
    save_ply(&out, &loaded.scene, None).unwrap();
    let bytes = read(&out);
    let names = [
        "x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1", "scale_2",
        "rot_0", "rot_1", "rot_2", "rot_3",
    ];
    let mut want = String::from("ply\nformat binary_little_endian 1.0\nelement vertex 45624\n");
    for n in names {
        want += &format!("property float {n}\n");
    }
    want += "end_header\n";
    assert_eq!(&bytes[..header_len(&bytes)], want.as_bytes());
    assert_eq!(bytes.len(), want.len() + 45_624 * 17 * 4);
    let back = load_ply(&out).unwrap();
    assert_eq!(back.scene, loaded.scene);
    assert_eq!(back.normals, Some(vec![[0.0; 3]; 45_624]));
}

#[test]
fn pc_short_loads_declared_count_and_warns_about_trailing_bytes() {
    let path = data(PC_SHORT);
    let bytes = read(&path);
    let loaded = load_ply(&path).unwrap();
    assert_eq!(loaded.scene.len(), 100);
    assert_eq!(loaded.scene.sh_degree, 3);
    let extra = bytes.len() - header_len(&bytes) - 100 * 248;
    assert_eq!(extra, 14_029);
    assert_eq!(loaded.warnings.len(), 1, "{:?}", loaded.warnings);
    assert!(loaded.warnings[0].contains("14029 bytes"), "{}", loaded.warnings[0]);
    for i in [0, 99] {
        assert_inria_record(&loaded.scene, loaded.normals.as_ref(), i, &raw_record(&bytes, 62, i));
    }
}

/// The SPZ-decoded golden file has opacity = +inf in 4 records (alpha byte 255 -> logit 1.0,
/// see its SOURCE.md, which asks loaders to clamp). They load as +OPACITY_LOGIT_CLAMP with one
/// warning naming the count and the first vertex; every other value is bit-exact.
#[test]
fn biker_decoded_golden_with_inf_opacity_is_clamped() {
    let path = data("spz-biker-playcanvas/biker_spz_decoded_first4096_inria.ply");
    let bytes = read(&path);
    let infs: Vec<usize> = (0..4096).filter(|&i| !raw_record(&bytes, 62, i)[54].is_finite()).collect();
    assert_eq!(infs.len(), 4);
    assert_eq!(infs[0], 2216);
    let loaded = load_ply(&path).unwrap();
    assert_eq!(loaded.scene.len(), 4096);
    assert_eq!(loaded.warnings.len(), 1, "{:?}", loaded.warnings);
    let w = &loaded.warnings[0];
    assert!(w.contains("4 vertices") && w.contains("vertex 2216") && w.contains("30"), "{w}");
    for i in 0..4096 {
        let raw = raw_record(&bytes, 62, i);
        let want = if raw[54].is_finite() { raw[54] } else { OPACITY_LOGIT_CLAMP.copysign(raw[54]) };
        assert_eq!(loaded.scene.opacity_logits[i].to_bits(), want.to_bits(), "vertex {i}");
    }
    assert_inria_record(&loaded.scene, loaded.normals.as_ref(), 2216, &{
        let mut r = raw_record(&bytes, 62, 2216);
        r[54] = OPACITY_LOGIT_CLAMP;
        r
    });
}

/// pc_short without its trailing garbage: (header, 100 records of 62 floats).
fn pc_short_clean() -> (String, Vec<u8>) {
    let bytes = read(&data(PC_SHORT));
    let h = header_len(&bytes);
    let header = String::from_utf8(bytes[..h].to_vec()).unwrap();
    (header, bytes[h..h + 100 * 248].to_vec())
}

#[test]
fn ascii_version_of_pc_short_loads_identically() {
    let dir = tmp_dir("ascii_pc_short");
    let (header, body) = pc_short_clean();
    // Same properties plus an extra integer column, ASCII, written by this test.
    let header =
        header.replace("binary_little_endian", "ascii").replace("end_header\n", "property int flag\nend_header\n");
    let mut text = header.replace("ply\n", "ply\ncomment written by the test\n");
    for rec in body.chunks_exact(248) {
        let vals: Vec<String> =
            rec.chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().unwrap()).to_string()).collect();
        text += &vals.join(" ");
        text += " -7\n";
    }
    let path = dir.join("pc_short_ascii.ply");
    std::fs::write(&path, text).unwrap();
    let ascii = load_ply(&path).unwrap();
    let binary = load_ply(data(PC_SHORT)).unwrap();
    assert_eq!(ascii.scene, binary.scene);
    assert_eq!(ascii.normals, binary.normals);
    assert!(ascii.warnings.is_empty(), "{:?}", ascii.warnings);
}

#[test]
fn ascii_sh1_shuffled_order_doubles_and_extras() {
    let dir = tmp_dir("ascii_sh1");
    // SH1: 9 f_rest, channel-major. Properties in a scrambled order, x as double, extras.
    let mut props: Vec<(String, String)> = vec![
        ("uchar".into(), "red".into()),
        ("float".into(), "rot_3".into()),
        ("double".into(), "x".into()),
        ("float".into(), "y".into()),
        ("float".into(), "z".into()),
    ];
    for i in (0..9).rev() {
        props.push(("float".into(), format!("f_rest_{i}")));
    }
    for n in ["scale_2", "scale_0", "scale_1", "opacity", "rot_0", "rot_1", "rot_2", "f_dc_2", "f_dc_0", "f_dc_1"] {
        props.push(("float".into(), n.into()));
    }
    props.push(("int16".into(), "extra".into()));
    let mut text = String::from("ply\nformat ascii 1.0\nelement vertex 2\n");
    for (t, n) in &props {
        text += &format!("property {t} {n}\n");
    }
    text += "end_header\n";
    // Value of property `name` for vertex v.
    let value = |v: usize, name: &str| -> String {
        let base = 1000.0 * v as f64;
        let x = match name {
            "red" => return "255".into(),
            "extra" => return "-3".into(),
            "x" => 0.1,
            "y" => 0.2,
            "z" => 0.3,
            "opacity" => -1.5,
            "scale_0" => -4.0,
            "scale_1" => -5.0,
            "scale_2" => -6.0,
            "rot_0" => 0.9,
            "rot_1" => 0.1,
            "rot_2" => 0.2,
            "rot_3" => 0.3,
            "f_dc_0" => 10.0,
            "f_dc_1" => 11.0,
            "f_dc_2" => 12.0,
            other => 100.0 + other.strip_prefix("f_rest_").unwrap().parse::<f64>().unwrap(),
        };
        format!("{}", base + x)
    };
    for v in 0..2 {
        let line: Vec<String> = props.iter().map(|(_, n)| value(v, n)).collect();
        text += &line.join("\t");
        text += "\r\n";
    }
    let path = dir.join("sh1.ply");
    std::fs::write(&path, text).unwrap();
    let l = load_ply(&path).unwrap();
    let s = &l.scene;
    assert_eq!(s.len(), 2);
    assert_eq!(s.sh_degree, 1);
    assert_eq!(l.normals, None);
    for v in 0..2 {
        let b = 1000.0 * v as f64;
        let f = |x: f64| (b + x) as f32;
        assert_eq!(s.means[v], [f(0.1), f(0.2), f(0.3)]);
        assert_eq!(s.opacity_logits[v], f(-1.5));
        assert_eq!(s.log_scales[v], [f(-4.0), f(-5.0), f(-6.0)]);
        assert_eq!(s.quats[v], [f(0.9), f(0.1), f(0.2), f(0.3)]);
        let sh = s.sh_of(v);
        assert_eq!(&sh[..3], &[f(10.0), f(11.0), f(12.0)]);
        for c in 0..3 {
            for k in 1..4 {
                // f_rest_{c*3 + k-1} = 100 + that index.
                assert_eq!(sh[k * 3 + c], f(100.0 + (c * 3 + k - 1) as f64), "v{v} k{k} c{c}");
            }
        }
    }
}

#[test]
fn big_endian_matches_little_endian() {
    let dir = tmp_dir("big_endian");
    let (header, body) = pc_short_clean();
    let mut out = header.replace("binary_little_endian", "binary_big_endian").into_bytes();
    for w in body.chunks_exact(4) {
        out.extend(w.iter().rev());
    }
    let path = dir.join("be.ply");
    std::fs::write(&path, out).unwrap();
    let be = load_ply(&path).unwrap();
    let le = load_ply(data(PC_SHORT)).unwrap();
    assert_eq!(be.scene, le.scene);
    assert!(be.warnings.is_empty());
}

#[test]
fn other_elements_are_skipped() {
    let dir = tmp_dir("elements");
    let (header, body) = pc_short_clean();
    // A fixed-size element before vertex (3 rows of uchar + short = 9 bytes) and a list
    // element after it.
    let header = header
        .replace("element vertex", "element extra 3\nproperty uchar a\nproperty short b\nelement vertex")
        .replace("end_header\n", "element face 1\nproperty list uchar int vertex_indices\nend_header\n");
    let mut out = header.into_bytes();
    out.extend([0xAAu8; 9]);
    out.extend(&body);
    out.extend([3u8, 0, 0, 0, 0, 1, 0, 0, 0, 2, 0, 0, 0]);
    let path = dir.join("elements.ply");
    std::fs::write(&path, out).unwrap();
    let l = load_ply(&path).unwrap();
    assert_eq!(l.scene, load_ply(data(PC_SHORT)).unwrap().scene);
    assert_eq!(l.warnings.len(), 1);
    assert!(l.warnings[0].contains("face"), "{:?}", l.warnings);
}

// ---------------------------------------------------------------------------------------
// Bad input: every case is an Err naming the file, never a panic.

/// Inria property names for `rest` f_rest properties.
fn inria_names(rest: usize) -> Vec<String> {
    let mut v: Vec<String> = ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"].map(String::from).to_vec();
    v.extend((0..rest).map(|i| format!("f_rest_{i}")));
    v.push("opacity".into());
    v.extend((0..3).map(|i| format!("scale_{i}")));
    v.extend((0..4).map(|i| format!("rot_{i}")));
    v
}

/// A binary LE file: header with `count_text` and `props` (type, name), then `body`.
fn write_ply(path: &Path, count_text: &str, props: &[(&str, String)], body: &[u8]) {
    let mut h = format!("ply\nformat binary_little_endian 1.0\nelement vertex {count_text}\n");
    for (t, n) in props {
        h += &format!("property {t} {n}\n");
    }
    h += "end_header\n";
    let mut bytes = h.into_bytes();
    bytes.extend_from_slice(body);
    std::fs::write(path, bytes).unwrap();
}

/// (type, name) pairs of a PLY header.
type Props = Vec<(&'static str, String)>;

fn floats(names: &[String]) -> Props {
    names.iter().map(|n| ("float", n.clone())).collect()
}

/// `count` records of `nprops` floats, all 0.5.
fn records(count: usize, nprops: usize) -> Vec<u8> {
    0.5f32.to_le_bytes().repeat(count * nprops)
}

#[test]
fn missing_file_is_io_error() {
    let path = tmp_dir("missing").join("nope.ply");
    let err = load_ply(&path).unwrap_err();
    assert!(matches!(err, Error::Io { .. }), "{err:?}");
    assert!(err.to_string().contains("nope.ply"), "{err}");
}

#[test]
fn not_a_ply_is_refused() {
    let dir = tmp_dir("not_ply");
    let cases: [(&str, Vec<u8>); 4] = [
        ("empty.ply", vec![]),
        ("text.ply", b"hello world\nformat ascii 1.0\n".to_vec()),
        ("jpeg.ply", vec![0xFF, 0xD8, 0xFF, 0xE0, 0, 0x10, b'J', b'F', b'I', b'F']),
        // 2 MiB with no newline at all: refused without reading it as a header line.
        ("junk.ply", vec![b'p'; 2 << 20]),
    ];
    for (name, bytes) in cases {
        let p = dir.join(name);
        std::fs::write(&p, bytes).unwrap();
        assert_format_err(load_ply(&p), &p, &["not a PLY"]);
    }
}

#[test]
fn bad_headers_are_refused() {
    let dir = tmp_dir("bad_headers");
    let names = inria_names(0);
    let good: Vec<String> = names.iter().map(|n| format!("property float {n}\n")).collect();
    let good = good.concat();
    let cases: Vec<(&str, String, &[&str])> = vec![
        ("no_end.ply", format!("ply\nformat binary_little_endian 1.0\nelement vertex 1\n{good}"), &["end_header"]),
        ("no_format.ply", format!("ply\nelement vertex 1\n{good}end_header\n"), &["format"]),
        (
            "bad_format.ply",
            format!("ply\nformat binary_middle_endian 1.0\nelement vertex 1\n{good}end_header\n"),
            &["encoding"],
        ),
        ("version.ply", format!("ply\nformat ascii 2.0\nelement vertex 1\n{good}end_header\n"), &["version"]),
        ("neg_count.ply", format!("ply\nformat ascii 1.0\nelement vertex -5\n{good}end_header\n"), &["count"]),
        ("text_count.ply", format!("ply\nformat ascii 1.0\nelement vertex many\n{good}end_header\n"), &["count"]),
        (
            "huge_count.ply",
            format!("ply\nformat ascii 1.0\nelement vertex 99999999999999999999999\n{good}end_header\n"),
            &["count"],
        ),
        (
            "bad_type.ply",
            format!("ply\nformat ascii 1.0\nelement vertex 1\nproperty half x\n{good}end_header\n"),
            &["type"],
        ),
        (
            "orphan_prop.ply",
            format!("ply\nformat ascii 1.0\nproperty float x\nelement vertex 1\n{good}end_header\n"),
            &["before any element"],
        ),
        ("keyword.ply", format!("ply\nformat ascii 1.0\nelement vertex 1\n{good}banana\nend_header\n"), &["keyword"]),
        (
            "no_vertex.ply",
            "ply\nformat ascii 1.0\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n".into(),
            &["no 'vertex'"],
        ),
    ];
    for (name, text, needles) in cases {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        assert_format_err(load_ply(&p), &p, needles);
    }
}

#[test]
fn truncated_binary_is_refused() {
    let dir = tmp_dir("truncated");
    let bytes = read(&data(FRUIT62));
    let h = header_len(&bytes);
    let p = dir.join("cut.ply");
    std::fs::write(&p, &bytes[..h + 1000 * 248 + 100]).unwrap();
    assert_format_err(
        load_ply(&p),
        &p,
        &["4721 vertices", "248 bytes", format!("{} bytes follow", 1000 * 248 + 100).as_str()],
    );
    // Header only.
    std::fs::write(&p, &bytes[..h]).unwrap();
    assert_format_err(load_ply(&p), &p, &["0 bytes follow"]);
}

#[test]
fn lying_vertex_count_is_refused_before_allocating() {
    let dir = tmp_dir("lying");
    let bytes = read(&data(FRUIT62));
    let text = String::from_utf8(bytes[..header_len(&bytes)].to_vec()).unwrap();
    // 10^15 vertices * 248 bytes would be ~250 PB: must be refused by the size check.
    let lie = text.replace("element vertex 4721", "element vertex 1000000000000000");
    let mut out = lie.into_bytes();
    out.extend_from_slice(&bytes[header_len(&bytes)..]);
    let p = dir.join("lie.ply");
    std::fs::write(&p, &out).unwrap();
    assert_format_err(load_ply(&p), &p, &["1000000000000000 vertices"]);
    // Same lie in ASCII.
    let p2 = dir.join("lie_ascii.ply");
    let names = inria_names(0);
    let mut t = String::from("ply\nformat ascii 1.0\nelement vertex 18446744073709551615\n");
    for n in &names {
        t += &format!("property float {n}\n");
    }
    t += "end_header\n0 0 0 0 0 0 0 0 0 0 0 0 0 1 0 0 0\n";
    std::fs::write(&p2, t).unwrap();
    assert_format_err(load_ply(&p2), &p2, &["18446744073709551615 vertices"]);
}

#[test]
fn ascii_errors_name_vertex() {
    let dir = tmp_dir("ascii_errors");
    let names = inria_names(0);
    let mut head = String::from("ply\nformat ascii 1.0\nelement vertex 3\n");
    for n in &names {
        head += &format!("property float {n}\n");
    }
    head += "end_header\n";
    // Padded values so that a short file still passes the size plausibility check.
    let ok =
        "0.000 0.000 0.000 0.000 0.000 0.000 0.100 0.200 0.300 -1.000 -4.000 -4.000 -4.000 1.000 0.000 0.000 0.000\n";
    let cases: Vec<(&str, String, Vec<&str>)> = vec![
        ("short.ply", format!("{ok}{ok}"), vec!["truncated", "2 of 3"]),
        ("few.ply", format!("{ok}0 0 0\n{ok}"), vec!["vertex 1", "3 values", "17 expected"]),
        ("many.ply", format!("{ok}{ok}{} 5\n", ok.trim_end()), vec!["vertex 2", "18 values"]),
        ("word.ply", format!("{ok}{}{ok}", ok.replace("0.200", "abc")), vec!["vertex 1", "f_dc_1", "'abc'"]),
        (
            "nan.ply",
            format!("{ok}{ok}{}", ok.replace("-1.000 -4.000 -4.000", "-1.000 -4.000 nan")),
            vec!["vertex 2", "scale_1", "NaN"],
        ),
        ("inf.ply", format!("{}{ok}{ok}", ok.replace("0.100", "-inf")), vec!["vertex 0", "f_dc_0", "inf"]),
        (
            "big.ply",
            format!("{}{ok}{ok}", ok.replace("-1.000", "1e39")),
            vec!["vertex 0", "opacity", "1e39 is out of float range"],
        ),
    ];
    for (name, data, needles) in cases {
        let p = dir.join(name);
        std::fs::write(&p, format!("{head}{data}")).unwrap();
        assert_format_err(load_ply(&p), &p, &needles);
    }
    // A double that does not fit f32 is named as out of range.
    let p = dir.join("double.ply");
    let head_d = head.replace("property float x\n", "property double x\n");
    std::fs::write(&p, format!("{head_d}{ok}{}{ok}", ok.replacen("0.000", "1e300", 1))).unwrap();
    assert_format_err(load_ply(&p), &p, &["vertex 1", "'x'", "out of float range"]);
}

#[test]
fn non_finite_binary_values_name_vertex_and_property() {
    let dir = tmp_dir("nan_binary");
    let (header, body) = pc_short_clean();
    let names = inria_names(45);
    for (vertex, prop, value, needle) in [
        (7usize, "opacity", f32::NAN, "NaN"),
        (3, "f_rest_20", f32::INFINITY, "inf"),
        (99, "rot_3", f32::NEG_INFINITY, "-inf"),
    ] {
        let j = names.iter().position(|n| n == prop).unwrap();
        let mut b = body.clone();
        let off = vertex * 248 + j * 4;
        b[off..off + 4].copy_from_slice(&value.to_le_bytes());
        let p = dir.join(format!("bad_{prop}.ply"));
        let mut out = header.clone().into_bytes();
        out.extend(b);
        std::fs::write(&p, out).unwrap();
        assert_format_err(
            load_ply(&p),
            &p,
            &[format!("vertex {vertex}").as_str(), format!("'{prop}'").as_str(), needle],
        );
    }
    // A non-finite value in an ignored extra property is not an error.
    let p = dir.join("extra_nan.ply");
    let mut props = floats(&inria_names(0));
    props.push(("float", "transform".into()));
    let mut b = records(1, props.len());
    let last = b.len() - 4;
    b[last..].copy_from_slice(&f32::NAN.to_le_bytes());
    write_ply(&p, "1", &props, &b);
    assert_eq!(load_ply(&p).unwrap().scene.len(), 1);
}

#[test]
fn bad_vertex_properties_are_refused() {
    let dir = tmp_dir("bad_props");
    let base = inria_names(0);
    let f = floats(&base);
    fn edited(base: &[(&'static str, String)], edit: impl FnOnce(&mut Props)) -> Props {
        let mut p = base.to_vec();
        edit(&mut p);
        p
    }
    let with = |edit: fn(&mut Props)| edited(&f, edit);
    let rest10: Vec<String> = {
        let mut v = inria_names(0);
        v.extend((0..10).map(|i| format!("f_rest_{i}")));
        v
    };
    let gap: Vec<String> = {
        let mut v = inria_names(0);
        v.extend((0..8).chain([9]).map(|i| format!("f_rest_{i}")));
        v
    };
    let cases: Vec<(&str, Props, Vec<&str>)> = vec![
        ("sh10.ply", floats(&rest10), vec!["10 f_rest", "fit no SH degree"]),
        ("gap.ply", floats(&gap), vec!["f_rest_8 is missing"]),
        (
            "list.ply",
            with(|p| p.push(("list uchar int", "vertex_indices".into()))),
            vec!["list property", "vertex_indices"],
        ),
        ("uchar.ply", with(|p| p[9].0 = "uchar"), vec!["'opacity'", "uchar", "float or double"]),
        ("int.ply", with(|p| p[0].0 = "int32"), vec!["'x'", "int"]),
        (
            "missing.ply",
            with(|p| {
                p.pop();
                p.retain(|x| x.1 != "scale_1");
            }),
            vec!["missing", "scale_1", "rot_3"],
        ),
        ("normals.ply", with(|p| p.retain(|x| x.1 != "ny")), vec!["nx, ny, nz"]),
        ("dup.ply", with(|p| p.push(("float", "opacity".into()))), vec!["'opacity'", "twice"]),
    ];
    for (name, props, needles) in cases {
        let p = dir.join(name);
        write_ply(&p, "2", &props, &records(2, props.len()));
        assert_format_err(load_ply(&p), &p, &needles);
    }
    // Zero vertices.
    let p = dir.join("zero.ply");
    write_ply(&p, "0", &f, &[]);
    assert_format_err(load_ply(&p), &p, &["0 vertices"]);
}

#[test]
fn required_doubles_are_converted() {
    let dir = tmp_dir("doubles");
    let names = inria_names(0);
    let mut props: Vec<(&str, String)> = Vec::new();
    let mut b = Vec::new();
    for (j, n) in names.iter().enumerate() {
        props.push(("double", n.clone()));
        b.extend((j as f64 + 0.5).to_le_bytes());
    }
    let p = dir.join("doubles.ply");
    write_ply(&p, "1", &props, &b);
    let l = load_ply(&p).unwrap();
    assert_eq!(l.scene.means[0], [0.5, 1.5, 2.5]);
    assert_eq!(l.normals, Some(vec![[3.5, 4.5, 5.5]]));
    assert_eq!(l.scene.sh, vec![6.5, 7.5, 8.5]);
    assert_eq!(l.scene.opacity_logits, vec![9.5]);
    assert_eq!(l.scene.log_scales[0], [10.5, 11.5, 12.5]);
    assert_eq!(l.scene.quats[0], [13.5, 14.5, 15.5, 16.5]);
}

#[test]
fn save_refuses_bad_scenes() {
    let dir = tmp_dir("save_bad");
    let scene = load_ply(data(PC_SHORT)).unwrap().scene;
    let out = dir.join("out.ply");
    let bad_normals = vec![[0.0f32; 3]; 3];
    assert!(matches!(save_ply(&out, &scene, Some(bad_normals.as_slice())), Err(Error::InvalidArgument(_))));
    assert!(matches!(save_ply(&out, &GaussianScene::default(), None), Err(Error::InvalidArgument(_))));
    let mut nan = scene.clone();
    nan.opacity_logits[42] = f32::NAN;
    let err = save_ply(&out, &nan, None).unwrap_err();
    assert!(err.to_string().contains("Gaussian 42") && err.to_string().contains("opacity"), "{err}");
    let mut short = scene.clone();
    short.sh.pop();
    assert!(matches!(save_ply(&out, &short, None), Err(Error::InvalidArgument(_))));
    assert!(!out.exists(), "a refused save must not create the file");
    // Into a directory that does not exist: an Io error naming the path, nothing left behind.
    let err = save_ply(dir.join("no/such/dir/x.ply"), &scene, None).unwrap_err();
    assert!(matches!(err, Error::Io { .. }) && err.to_string().contains("x.ply"), "{err}");
    assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 0);
}
