//! Depth-prior files (io::depth_map): 16-bit PNG, float32 `.npy` and EXR (Z, else Y) read
//! back exactly, the bilinear resize against hand-worked values, and every bad file an error
//! naming it (non-finite value, 8-bit PNG, wrong shape, wrong aspect ratio), never a panic.

mod common;

use std::path::Path;

use vksplat::io::{depth_map_path, load_depth_map, save_exr, save_npy_f32, ChannelImage, DepthMap};

fn dir(name: &str) -> std::path::PathBuf {
    let d = common::train::out_dir(name);
    std::fs::create_dir_all(&d).expect("mkdir");
    d
}

#[test]
fn formats_read_back() {
    let d = dir("formats");
    let (w, h) = (7u32, 5u32);
    let grey: Vec<u16> = (0..w * h).map(|i| (i * 1777 % 65536) as u16).collect();
    let png = d.join("a.png");
    image::ImageBuffer::<image::Luma<u16>, _>::from_raw(w, h, grey.clone()).expect("buffer").save(&png).expect("png");
    let map = load_depth_map(&png).expect("png16");
    assert_eq!((map.width, map.height), (w, h));
    for (v, g) in map.data.iter().zip(&grey) {
        assert_eq!(*v, f32::from(*g) / 65536.0);
    }
    let values: Vec<f32> = (0..w * h).map(|i| 0.25 + i as f32 * 0.5).collect();
    let npy = d.join("b.npy");
    save_npy_f32(&npy, &[h as usize, w as usize], &values).expect("npy");
    assert_eq!(load_depth_map(&npy).expect("npy").data, values);
    save_npy_f32(&npy, &[1, h as usize, w as usize], &values).expect("npy");
    assert_eq!(load_depth_map(&npy).expect("(1, H, W)").data, values);
    for (i, chans) in [vec!["Z", "A"], vec!["Y"]].into_iter().enumerate() {
        let exr = d.join(format!("c{i}.exr"));
        let channels = chans
            .iter()
            .enumerate()
            .map(|(k, n)| (n.to_string(), values.iter().map(|v| v + k as f32).collect()))
            .collect();
        save_exr(&exr, &ChannelImage { width: w, height: h, channels }).expect("exr");
        assert_eq!(load_depth_map(&exr).expect("exr").data, values, "{chans:?}");
    }
    // Lookup: <stem>.png before .npy before .exr; the image's folders and extension dropped.
    assert_eq!(depth_map_path(&d, Path::new("train/a.jpg")), Some(d.join("a.png")));
    assert_eq!(depth_map_path(&d, Path::new("b.png")), Some(d.join("b.npy")));
    assert_eq!(depth_map_path(&d, Path::new("zzz.png")), None);
}

#[test]
fn bilinear_resize() {
    let map = DepthMap { width: 2, height: 2, data: vec![1.0, 2.0, 3.0, 4.0] };
    let up = map.clone().resized(4, 4, Path::new("m")).expect("same aspect");
    // Half-pixel centres: source x = (x + 0.5)/2 − 0.5 → −0.25 (clamped 0), 0.25, 0.75, 1.25 (1).
    let row = |y0: f32| [0.0f32, 0.25, 0.75, 1.0].map(|fx| y0 + fx);
    let want: Vec<f32> = [0.0f32, 0.5, 1.5, 2.0].iter().flat_map(|&fy| row(1.0 + fy)).collect();
    for (g, w) in up.data.iter().zip(&want) {
        assert!((g - w).abs() < 1e-6, "{:?} vs {want:?}", up.data);
    }
    assert_eq!(map.clone().resized(2, 2, Path::new("m")).expect("same"), map);
    // A tap on an invalid (≤ 0) pixel makes the result invalid.
    let holes = DepthMap { width: 2, height: 2, data: vec![1.0, 0.0, 3.0, 4.0] };
    let r = holes.resized(1, 1, Path::new("m")).expect("resize");
    assert_eq!(r.data, vec![0.0]);
    let err = map.resized(6, 2, Path::new("m.npy")).expect_err("aspect").to_string();
    assert!(err.contains("m.npy") && err.contains("aspect"), "{err}");
}

#[test]
fn bad_files_are_errors_naming_them() {
    let d = dir("bad");
    let nan = d.join("nan.npy");
    save_npy_f32(&nan, &[2, 3], &[1.0, 2.0, f32::NAN, 1.0, 1.0, 1.0]).expect("npy");
    let inf = d.join("inf.npy");
    save_npy_f32(&inf, &[2, 3], &[1.0, 2.0, 1.0, 1.0, f32::INFINITY, 1.0]).expect("npy");
    let cube = d.join("cube.npy");
    save_npy_f32(&cube, &[2, 2, 2], &[1.0; 8]).expect("npy");
    let png8 = d.join("eight.png");
    image::GrayImage::from_raw(3, 2, vec![1; 6]).expect("buffer").save(&png8).expect("png");
    let junk = d.join("junk.exr");
    std::fs::write(&junk, b"not an exr").expect("write");
    let txt = d.join("x.txt");
    std::fs::write(&txt, b"1").expect("write");
    for (path, what) in [
        (&nan, "(x 2, y 0) is not finite"),
        (&inf, "(x 1, y 1) is not finite"),
        (&cube, "shape"),
        (&png8, "16-bit grey"),
        (&junk, "EXR"),
        (&txt, ".png, .npy or .exr"),
        (&d.join("missing.npy"), "missing.npy"),
    ] {
        let err = load_depth_map(path).expect_err("bad file").to_string();
        assert!(err.contains(&path.display().to_string()) && err.contains(what), "{err}");
    }
}
