//! Dataset loading on the real fixtures in shared/data (NeRF-synthetic lego, instant-ngp fox,
//! a tiny COLMAP model) and on bad inputs generated in temporary folders. Few images are
//! decoded, to stay fast.

use std::path::{Path, PathBuf};

use glam::{Mat3, Vec3};
use vksplat::camera::CameraModel as Projection;
use vksplat::dataset::colmap::{
    read_cameras_bin, read_cameras_txt, read_images_bin, read_images_txt, read_points3d_bin, read_points3d_txt,
    CameraModel,
};
use vksplat::dataset::{
    image_size, load_dataset, load_image, load_mask, random_points_in_frusta, DatasetFormat, DatasetOptions,
};
use vksplat::Error;

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data");

fn data(rel: &str) -> PathBuf {
    Path::new(DATA).join(rel)
}

fn tmp_dir(test: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("vksplat-dataset-{}-{test}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The `Error::Format` reason, with its path checked to end in `file`.
fn format_reason(r: Result<impl std::fmt::Debug, Error>, file: &str) -> String {
    match r {
        Err(Error::Format { path, reason }) => {
            assert!(path.ends_with(file), "error names {}, expected …/{file}: {reason}", path.display());
            reason
        }
        other => panic!("expected a format error for {file}, got {other:?}"),
    }
}

fn read_json(path: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
}

fn c2w_of(frame: &serde_json::Value) -> [[f64; 4]; 4] {
    serde_json::from_value(frame["transform_matrix"].clone()).unwrap()
}

// ---------------------------------------------------------------------------------------------
// NeRF-synthetic lego

#[test]
fn lego_views_intrinsics_split_and_poses() {
    let root = data("nerf-synthetic-lego-subset");
    let ds = load_dataset(&root, &DatasetOptions::default()).unwrap();
    assert_eq!(ds.format, DatasetFormat::NerfSynthetic);
    assert_eq!(ds.cameras.len(), 20);
    assert!(ds.points.is_none());
    let angle = 0.6911112070083618f64;
    let f = (0.5 * 800.0 / (0.5 * angle).tan()) as f32;
    assert!((f - 1111.111).abs() < 0.01, "{f}");
    for v in &ds.cameras {
        let c = &v.camera;
        assert_eq!((c.width, c.height), (800, 800));
        assert_eq!(v.image_size, [800, 800]);
        assert!((c.fx - f).abs() < 1e-3 && (c.fy - f).abs() < 1e-3);
        assert_eq!((c.cx, c.cy), (400.0, 400.0));
        assert!(v.image_path.is_file());
    }
    // Sorted by name; no test file, so every 8th by name is held out.
    let names: Vec<&str> = ds.cameras.iter().map(|v| v.name.as_str()).collect();
    let mut sorted = names.clone();
    sorted.sort();
    assert_eq!(names, sorted);
    let eval: Vec<&str> = ds.eval_views().map(|v| v.name.as_str()).collect();
    assert_eq!(eval, ["train/r_0.png", "train/r_45.png", "train/r_80.png"]);
    assert_eq!(ds.train_views().count(), 17);

    // Poses: the camera centre is the c2w translation, and the camera looks at the object at
    // the origin (Blender cameras track it): it projects near the image centre, in front.
    let json = read_json(&root.join("transforms_train.json"));
    for frame in json["frames"].as_array().unwrap() {
        let m = c2w_of(frame);
        let name = format!("{}.png", frame["file_path"].as_str().unwrap().trim_start_matches("./"));
        let v = ds.cameras.iter().find(|v| v.name == name).unwrap();
        let c = v.camera.position();
        let t = Vec3::new(m[0][3] as f32, m[1][3] as f32, m[2][3] as f32);
        assert!(c.distance(t) < 1e-4, "{name}: centre {c} vs c2w translation {t}");
        // Camera +z (OpenCV forward) in world = −(OpenGL z column).
        let fwd = Vec3::new(-m[0][2] as f32, -m[1][2] as f32, -m[2][2] as f32);
        let w2c = v.camera.world_to_camera;
        let rot = Mat3::from_mat4(w2c);
        assert!((rot.transpose() * Vec3::Z - fwd).length() < 1e-5);
        // OpenGL y is up, OpenCV y is down.
        let up_gl = Vec3::new(m[0][1] as f32, m[1][1] as f32, m[2][1] as f32);
        assert!((rot.transpose() * Vec3::NEG_Y - up_gl).length() < 1e-5);
        assert!(fwd.dot(-c.normalize()) > 0.99, "{name} does not look at the origin");
        let o = w2c.transform_point3(Vec3::ZERO);
        assert!(o.z > 3.0);
        let (u, vv) = (v.camera.fx * o.x / o.z + v.camera.cx, v.camera.fy * o.y / o.z + v.camera.cy);
        assert!((u - 400.0).abs() < 20.0 && (vv - 400.0).abs() < 20.0, "{name}: origin at ({u}, {vv})");
    }

    // getNerfppNorm over the 17 training cameras.
    let centres: Vec<Vec3> = ds.train_views().map(|v| v.camera.position()).collect();
    let mean = centres.iter().copied().sum::<Vec3>() / centres.len() as f32;
    let max = centres.iter().map(|c| c.distance(mean)).fold(0.0, f32::max);
    assert!(ds.normalization.center.distance(mean) < 1e-5);
    assert!((ds.normalization.radius - 1.1 * max).abs() < 1e-5);
    assert!(ds.normalization.radius > 3.0 && ds.normalization.radius < 6.0, "{:?}", ds.normalization);
}

#[test]
fn lego_downscale_4_composites_over_the_background() {
    let root = data("nerf-synthetic-lego-subset");
    let opts = DatasetOptions { downscale: 4, background: [1.0; 3], ..Default::default() };
    let ds = load_dataset(&root, &opts).unwrap();
    assert_eq!(ds.background, [1.0; 3]);
    let v = &ds.cameras[0];
    assert_eq!((v.camera.width, v.camera.height), (200, 200));
    assert!((v.camera.fx - 1111.111 / 4.0).abs() < 0.01);
    assert_eq!((v.camera.cx, v.camera.cy), (100.0, 100.0));
    let white = load_image(v, [1.0; 3]).unwrap();
    let black = load_image(v, [0.0; 3]).unwrap();
    assert_eq!((white.width, white.height), (200, 200));
    assert_eq!(white.rgb.len(), 200 * 200 * 3);
    let alpha = white.alpha.as_ref().expect("lego PNGs are RGBA");
    assert_eq!(alpha.len(), 200 * 200);
    // Corners are background; the object covers the centre.
    assert_eq!(alpha[0], 0.0);
    assert_eq!(&white.rgb[..3], &[1.0; 3]);
    assert_eq!(&black.rgb[..3], &[0.0; 3]);
    assert!(alpha[100 * 200 + 100] > 0.99);
    let covered = alpha.iter().filter(|&&a| a > 0.5).count();
    assert!(covered > 2000 && covered < 30000, "{covered} covered pixels");
    // rgb = c·a + bg·(1 − a), and the area filter is linear: white − black = 1 − alpha.
    for (i, &a) in alpha.iter().enumerate() {
        for c in 0..3 {
            let d = white.rgb[i * 3 + c] - black.rgb[i * 3 + c];
            assert!((d - (1.0 - a)).abs() < 1e-4, "pixel {i}: {d} vs 1 − {a}");
        }
    }
    assert!(white.rgb.iter().all(|v| (0.0..=1.0 + 1e-6).contains(v)));
}

#[test]
fn lego_random_points_lie_in_the_frusta() {
    let ds = load_dataset(data("nerf-synthetic-lego-subset"), &DatasetOptions::default()).unwrap();
    let a = random_points_in_frusta(&ds, 3000, 7);
    let b = random_points_in_frusta(&ds, 3000, 7);
    let c = random_points_in_frusta(&ds, 3000, 8);
    assert_eq!(a, b);
    assert_ne!(a.positions, c.positions);
    assert_eq!((a.positions.len(), a.colors.len()), (3000, 3000));
    let n = ds.normalization;
    for p in &a.positions {
        let p = Vec3::from_array(*p);
        assert!(p.distance(n.center) <= n.radius * 1.0001);
        let seen = ds.train_views().any(|v| {
            let q = v.camera.world_to_camera.transform_point3(p);
            let u = v.camera.fx * q.x / q.z + v.camera.cx;
            let w = v.camera.fy * q.y / q.z + v.camera.cy;
            q.z > v.camera.near && u >= 0.0 && w >= 0.0 && u < 800.0 && w < 800.0
        });
        assert!(seen, "{p} is in no training frustum");
    }
    // The object region (the unit cube at the origin) gets its share of points.
    let inside = a.positions.iter().filter(|p| p.iter().all(|x| x.abs() < 1.0)).count();
    assert!(inside > 10, "{inside} points near the object");
}

#[test]
fn nerf_synthetic_test_split_is_used() {
    let root = data("nerf-synthetic-lego-subset");
    let dir = tmp_dir("split");
    let mut json = read_json(&root.join("transforms_train.json"));
    // Frames point back at the real images.
    let frames = json["frames"].as_array_mut().unwrap();
    for f in frames.iter_mut() {
        let p = f["file_path"].as_str().unwrap().trim_start_matches("./").to_string();
        f["file_path"] = serde_json::Value::String(root.join(p).to_str().unwrap().to_string());
    }
    let test: Vec<_> = frames.drain(15..).collect();
    std::fs::write(dir.join("transforms_train.json"), serde_json::to_string(&json).unwrap()).unwrap();
    json["frames"] = serde_json::Value::Array(test);
    std::fs::write(dir.join("transforms_test.json"), serde_json::to_string(&json).unwrap()).unwrap();
    let ds = load_dataset(&dir, &DatasetOptions::default()).unwrap();
    assert_eq!(ds.cameras.len(), 20);
    assert_eq!(ds.eval_views().count(), 5);
    assert!(ds.eval_views().all(|v| ["r_75", "r_80", "r_85", "r_90", "r_95"].iter().any(|n| v.name.contains(n))));
    // eval_every = 0: the test views train too.
    let ds = load_dataset(&dir, &DatasetOptions { eval_every: 0, ..Default::default() }).unwrap();
    assert_eq!(ds.train_views().count(), 20);
}

// ---------------------------------------------------------------------------------------------
// instant-ngp fox

#[test]
fn fox_distortion_is_refused_unless_allowed() {
    let root = data("instant-ngp-fox");
    let reason = format_reason(load_dataset(&root, &DatasetOptions::default()), "transforms.json");
    assert!(
        reason.contains("distortion") && reason.contains("k1=0.0578421") && reason.contains("undistort"),
        "{reason}"
    );

    let opts = DatasetOptions { allow_distortion: true, ..Default::default() };
    let ds = load_dataset(&root, &opts).unwrap();
    assert_eq!(ds.format, DatasetFormat::Transforms);
    assert_eq!(ds.cameras.len(), 50);
    assert!(ds.warnings.iter().any(|w| w.contains("distortion") && w.contains("approximate")), "{:?}", ds.warnings);
    assert_eq!(ds.eval_views().count(), 7); // indices 0, 8, …, 48
    for v in &ds.cameras {
        let c = &v.camera;
        assert_eq!((c.width, c.height), (1080, 1920));
        assert_eq!(v.image_size, [1080, 1920]);
        assert_eq!((c.fx, c.fy, c.cx, c.cy), (1375.52, 1374.49, 554.558, 965.268));
    }
    assert_eq!(image_size(&ds.cameras[0].image_path).unwrap(), (1080, 1920));
    // Camera centres are the c2w translations.
    let json = read_json(&root.join("transforms.json"));
    for frame in json["frames"].as_array().unwrap() {
        let m = c2w_of(frame);
        let v = ds.cameras.iter().find(|v| v.name == frame["file_path"].as_str().unwrap()).unwrap();
        let t = Vec3::new(m[0][3] as f32, m[1][3] as f32, m[2][3] as f32);
        assert!(v.camera.position().distance(t) < 1e-4);
    }

    // Downscale 8: 135x240, intrinsics scaled; one image decoded at that size.
    let ds = load_dataset(&root, &DatasetOptions { downscale: 8, ..opts.clone() }).unwrap();
    let v = &ds.cameras[1];
    let c = &v.camera;
    assert_eq!((c.width, c.height), (135, 240));
    assert!((c.fx - 1375.52 / 8.0).abs() < 1e-3 && (c.cy - 965.268 / 8.0).abs() < 1e-3);
    let img = load_image(v, [0.0; 3]).unwrap();
    assert_eq!((img.width, img.height, img.rgb.len()), (135, 240, 135 * 240 * 3));
    assert!(img.alpha.is_none());
    let mean = img.rgb.iter().sum::<f32>() / img.rgb.len() as f32;
    assert!(mean > 0.05 && mean < 0.95, "{mean}");
}

#[test]
fn fox_upstream_file_names_all_missing_images() {
    let path = data("instant-ngp-fox/transforms.upstream.json");
    let opts = DatasetOptions { allow_distortion: true, ..Default::default() };
    let reason = format_reason(load_dataset(&path, &opts), "transforms.upstream.json");
    assert!(reason.contains("17 of 67 images are missing"), "{reason}");
    assert!(reason.contains("images/0005.jpg") && reason.contains("and 12 more"), "{reason}");
}

// ---------------------------------------------------------------------------------------------
// COLMAP tiny laptop

#[test]
fn colmap_binary_and_text_parsers_agree() {
    let bin = data("colmap-tiny-laptop/colmap_sparse/0");
    let txt = data("colmap-tiny-laptop/colmap_text");
    let cams = read_cameras_bin(bin.join("cameras.bin")).unwrap();
    assert_eq!(cams, read_cameras_txt(txt.join("cameras.txt")).unwrap());
    assert_eq!(cams.len(), 1);
    assert_eq!((cams[0].id, cams[0].model, cams[0].width, cams[0].height), (1, CameraModel::Opencv, 1152, 864));
    assert_eq!(cams[0].params.len(), 8);
    assert!((cams[0].params[0] - 566.191_211_780_802).abs() < 1e-9);

    let images = read_images_bin(bin.join("images.bin")).unwrap();
    assert_eq!(images, read_images_txt(txt.join("images.txt")).unwrap());
    let summary: Vec<(u32, &str, usize)> = images.iter().map(|i| (i.id, i.name.as_str(), i.points2d.len())).collect();
    assert_eq!(summary, [(2, "2.jpeg", 1393), (3, "1.jpeg", 1876), (5, "3.jpeg", 2726)]);

    let points = read_points3d_bin(bin.join("points3D.bin")).unwrap();
    let mut points_txt = read_points3d_txt(txt.join("points3D.txt")).unwrap();
    // COLMAP writes points from a hash map: the two files list them in different orders.
    assert_ne!(points, points_txt);
    let mut sorted = points.clone();
    sorted.sort_by_key(|p| p.id);
    points_txt.sort_by_key(|p| p.id);
    assert!(sorted == points_txt, "points3D.bin and points3D.txt differ");
    assert_eq!(points.len(), 256);
    assert_eq!(points.iter().map(|p| p.track.len()).sum::<usize>(), 602);
    // Every track element points at a 2D feature that points back at the 3D point.
    for p in &points {
        for t in &p.track {
            let img = images.iter().find(|i| i.id == t.image_id).unwrap();
            assert_eq!(img.points2d[t.point2d_idx as usize].point3d_id, Some(p.id));
        }
    }
}

#[test]
fn colmap_opencv_is_refused_with_a_clear_message() {
    let root = data("colmap-tiny-laptop");
    let reason = format_reason(load_dataset(&root, &DatasetOptions::default()), "cameras.bin");
    assert!(
        reason.contains("OPENCV") && reason.contains("undistort") && reason.contains("image_undistorter"),
        "{reason}"
    );
    // Refused before the images are looked for (they are in fotos/, not images/).
}

/// OPENCV projection (SPECS.md §2).
fn project_opencv(p: &[f64], x: Vec3) -> [f64; 2] {
    let (x, y) = (x.x as f64 / x.z as f64, x.y as f64 / x.z as f64);
    let (fx, fy, cx, cy, k1, k2, p1, p2) = (p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7]);
    let r2 = x * x + y * y;
    let radial = 1.0 + k1 * r2 + k2 * r2 * r2;
    let xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
    let yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
    [fx * xd + cx, fy * yd + cy]
}

#[test]
fn colmap_laptop_loads_with_allow_distortion_and_poses_follow_colmap() {
    let root = data("colmap-tiny-laptop");
    let opts = DatasetOptions { allow_distortion: true, images_dir: Some("fotos".into()), ..Default::default() };
    let ds = load_dataset(&root, &opts).unwrap();
    assert_eq!(ds.format, DatasetFormat::Colmap);
    assert!(ds.warnings.iter().any(|w| w.contains("OPENCV") && w.contains("approximate")));
    let names: Vec<&str> = ds.cameras.iter().map(|v| v.name.as_str()).collect();
    assert_eq!(names, ["1.jpeg", "2.jpeg", "3.jpeg"]);
    assert_eq!(ds.eval_views().map(|v| v.name.as_str()).collect::<Vec<_>>(), ["1.jpeg"]);
    let pts = ds.points.as_ref().unwrap();
    assert_eq!((pts.len(), pts.colors.len()), (256, 256));
    assert_eq!(pts.colors[0], [49, 78, 86]);

    let model = data("colmap-tiny-laptop/colmap_sparse/0");
    let images = read_images_bin(model.join("images.bin")).unwrap();
    let cam = &read_cameras_bin(model.join("cameras.bin")).unwrap()[0];
    let points = read_points3d_bin(model.join("points3D.bin")).unwrap();
    let mut err_sum = 0.0;
    let mut n = 0;
    for img in &images {
        let v = ds.cameras.iter().find(|v| v.name == img.name).unwrap();
        assert_eq!((v.camera.width, v.camera.height), (1152, 864));
        assert_eq!(v.camera.fx, cam.params[0] as f32);
        assert_eq!(v.camera.cy, cam.params[3] as f32);
        // Camera centre = −Rᵀ t with R from (w, x, y, z).
        let [w, x, y, z] = img.qvec;
        let r = [
            [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
            [2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
            [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)],
        ];
        let c: Vec<f64> = (0..3).map(|i| -(0..3).map(|k| r[k][i] * img.tvec[k]).sum::<f64>()).collect();
        let got = v.camera.position();
        assert!((got - Vec3::new(c[0] as f32, c[1] as f32, c[2] as f32)).length() < 1e-4, "{}: {got}", img.name);
        // Points reproject onto their features (with the OPENCV distortion the camera had).
        for p2 in &img.points2d {
            let Some(id) = p2.point3d_id else { continue };
            let p = points.iter().find(|p| p.id == id).unwrap();
            let q =
                v.camera.world_to_camera.transform_point3(Vec3::new(p.xyz[0] as f32, p.xyz[1] as f32, p.xyz[2] as f32));
            assert!(q.z > 0.0);
            let uv = project_opencv(&cam.params, q);
            err_sum += ((uv[0] - p2.xy[0]).powi(2) + (uv[1] - p2.xy[1]).powi(2)).sqrt();
            n += 1;
        }
    }
    assert_eq!(n, 602);
    let mean = err_sum / n as f64;
    assert!(mean < 1.0, "mean reprojection error {mean} px");
    // The laptop's transforms.json has the same distortion: refused too.
    let reason = format_reason(
        load_dataset(&root, &DatasetOptions { format: Some(DatasetFormat::Transforms), ..Default::default() }),
        "transforms.json",
    );
    assert!(reason.contains("distortion"), "{reason}");
}

// ---------------------------------------------------------------------------------------------
// Generated datasets and bad inputs

use vksplat::dataset::colmap::{ColmapCamera, ColmapImage, ColmapPoint3D};

/// An RGB PNG whose pixel (x, y) has red = (x + 10·y) / 255, green = 0.5, blue = x / 255.
fn write_png(path: &Path, w: u32, h: u32) {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    let img = image::RgbImage::from_fn(w, h, |x, y| image::Rgb([(x + 10 * y) as u8, 128, x as u8]));
    img.save(path).unwrap();
}

const CAMERAS_TXT: &str = "# Camera list\n1 PINHOLE 8 6 10 11 4 3\n2 SIMPLE_PINHOLE 8 6 9 4.5 2.5\n";
const IMAGES_TXT: &str = "# Image list\n\
1 1 0 0 0 0 0 5 1 a.png\n1.5 2.5 1 3.5 2.5 -1\n\
2 0.9950041652780258 0 0.09983341664682815 0 1 0 5 2 b.png\n\
\n\
3 1 0 0 0 -1 0.5 5 1 c.png\n4 3 2\n";
const POINTS_TXT: &str = "# points\n1 0 0 0 255 0 0 0.5 1 1\n2 0.1 0.2 0.3 0 255 0 0.25 3 0 1 0\n";

/// A COLMAP text model in `dir/sparse/0` and its three 8x6 images in `dir/images`.
fn colmap_text_dataset(test: &str) -> PathBuf {
    let dir = tmp_dir(test);
    let m = dir.join("sparse/0");
    std::fs::create_dir_all(&m).unwrap();
    std::fs::write(m.join("cameras.txt"), CAMERAS_TXT).unwrap();
    std::fs::write(m.join("images.txt"), IMAGES_TXT).unwrap();
    std::fs::write(m.join("points3D.txt"), POINTS_TXT).unwrap();
    for n in ["a.png", "b.png", "c.png"] {
        write_png(&dir.join("images").join(n), 8, 6);
    }
    dir
}

fn cameras_bin(cams: &[ColmapCamera]) -> Vec<u8> {
    let mut b = (cams.len() as u64).to_le_bytes().to_vec();
    for c in cams {
        b.extend(c.id.to_le_bytes());
        b.extend(c.model.id().to_le_bytes());
        b.extend(c.width.to_le_bytes());
        b.extend(c.height.to_le_bytes());
        c.params.iter().for_each(|p| b.extend(p.to_le_bytes()));
    }
    b
}

fn images_bin(images: &[ColmapImage]) -> Vec<u8> {
    let mut b = (images.len() as u64).to_le_bytes().to_vec();
    for i in images {
        b.extend(i.id.to_le_bytes());
        i.qvec.iter().chain(&i.tvec).for_each(|v| b.extend(v.to_le_bytes()));
        b.extend(i.camera_id.to_le_bytes());
        b.extend(i.name.as_bytes());
        b.push(0);
        b.extend((i.points2d.len() as u64).to_le_bytes());
        for p in &i.points2d {
            b.extend(p.xy[0].to_le_bytes());
            b.extend(p.xy[1].to_le_bytes());
            b.extend(p.point3d_id.unwrap_or(u64::MAX).to_le_bytes());
        }
    }
    b
}

fn points_bin(points: &[ColmapPoint3D]) -> Vec<u8> {
    let mut b = (points.len() as u64).to_le_bytes().to_vec();
    for p in points {
        b.extend(p.id.to_le_bytes());
        p.xyz.iter().for_each(|v| b.extend(v.to_le_bytes()));
        b.extend(p.rgb);
        b.extend(p.error.to_le_bytes());
        b.extend((p.track.len() as u64).to_le_bytes());
        for t in &p.track {
            b.extend(t.image_id.to_le_bytes());
            b.extend(t.point2d_idx.to_le_bytes());
        }
    }
    b
}

/// Writes the binary form of `dir/sparse/0`'s text model next to it and removes the text.
fn to_binary(dir: &Path) -> PathBuf {
    let m = dir.join("sparse/0");
    let cams = read_cameras_txt(m.join("cameras.txt")).unwrap();
    let images = read_images_txt(m.join("images.txt")).unwrap();
    let points = read_points3d_txt(m.join("points3D.txt")).unwrap();
    std::fs::write(m.join("cameras.bin"), cameras_bin(&cams)).unwrap();
    std::fs::write(m.join("images.bin"), images_bin(&images)).unwrap();
    std::fs::write(m.join("points3D.bin"), points_bin(&points)).unwrap();
    for f in ["cameras.txt", "images.txt", "points3D.txt"] {
        std::fs::remove_file(m.join(f)).unwrap();
    }
    m
}

#[test]
fn colmap_generated_model_loads_in_both_forms() {
    let dir = colmap_text_dataset("gen");
    let m = dir.join("sparse/0");
    let images = read_images_txt(m.join("images.txt")).unwrap();
    assert_eq!(images.len(), 3);
    assert_eq!(images[0].points2d.len(), 2);
    assert_eq!(images[0].points2d[1].point3d_id, None);
    assert!(images[1].points2d.is_empty(), "an empty points2D line is an image without features");
    assert_eq!(images[2].points2d[0].point3d_id, Some(2));
    let opts = DatasetOptions { eval_every: 0, ..Default::default() };
    let text = load_dataset(&dir, &opts).unwrap();
    assert_eq!(text.cameras.len(), 3);
    assert!(text.eval_views().next().is_none());
    let (a, b) = (&text.cameras[0].camera, &text.cameras[1].camera);
    assert_eq!((a.fx, a.fy, a.cx, a.cy), (10.0, 11.0, 4.0, 3.0));
    assert_eq!((b.fx, b.fy, b.cx, b.cy), (9.0, 9.0, 4.5, 2.5));
    assert!((a.position() - Vec3::new(0.0, 0.0, -5.0)).length() < 1e-6);
    let pts = text.points.as_ref().unwrap();
    assert_eq!(pts.positions, [[0.0, 0.0, 0.0], [0.1, 0.2, 0.3]]);
    assert_eq!(pts.colors, [[255, 0, 0], [0, 255, 0]]);

    let bin_dir = to_binary(&dir);
    assert_eq!(read_images_bin(bin_dir.join("images.bin")).unwrap(), images);
    let bin = load_dataset(&dir, &opts).unwrap();
    assert_eq!(bin.cameras, text.cameras);
    assert_eq!(bin.points, text.points);

    // Downscale 2: 4x3, intrinsics halved, pixels are 2x2 block means.
    let ds = load_dataset(&dir, &DatasetOptions { downscale: 2, ..opts.clone() }).unwrap();
    let v = &ds.cameras[0];
    assert_eq!((v.camera.width, v.camera.height, v.camera.fx, v.camera.cx), (4, 3, 5.0, 2.0));
    let img = load_image(v, [0.0; 3]).unwrap();
    assert_eq!((img.width, img.height), (4, 3));
    assert!(img.alpha.is_none());
    for (y, x) in [(0u32, 0u32), (1, 2), (2, 3)] {
        let px = &img.rgb[((y * 4 + x) * 3) as usize..][..3];
        let red = (2.0 * x as f32 + 0.5 + 10.0 * (2.0 * y as f32 + 0.5)) / 255.0;
        assert!((px[0] - red).abs() < 1e-5, "({x}, {y}): {} vs {red}", px[0]);
        assert!((px[1] - 128.0 / 255.0).abs() < 1e-6);
        assert!((px[2] - (2.0 * x as f32 + 0.5) / 255.0).abs() < 1e-5);
    }
    // Odd sizes round half to even like Python: 8x6 / 4 = 2x1.5 -> 2x2.
    let ds = load_dataset(&dir, &DatasetOptions { downscale: 4, ..opts }).unwrap();
    assert_eq!((ds.cameras[0].camera.width, ds.cameras[0].camera.height), (2, 2));
    assert_eq!(load_image(&ds.cameras[0], [0.0; 3]).unwrap().rgb.len(), 2 * 2 * 3);
}

#[test]
fn colmap_missing_and_mismatched_images_are_reported_up_front() {
    let dir = colmap_text_dataset("missing");
    std::fs::remove_file(dir.join("images/a.png")).unwrap();
    std::fs::remove_file(dir.join("images/c.png")).unwrap();
    let reason = format_reason(load_dataset(&dir, &DatasetOptions::default()), "images.txt");
    assert!(reason.contains("2 of 3 images are missing"), "{reason}");
    assert!(reason.contains("a.png") && reason.contains("c.png") && !reason.contains("b.png"), "{reason}");

    let dir = colmap_text_dataset("mismatch");
    write_png(&dir.join("images/c.png"), 9, 6);
    let reason = format_reason(load_dataset(&dir, &DatasetOptions::default()), "c.png");
    assert!(reason.contains("9x6") && reason.contains("camera 1") && reason.contains("8x6"), "{reason}");

    // Another image folder.
    let dir = colmap_text_dataset("images-dir");
    std::fs::rename(dir.join("images"), dir.join("pictures")).unwrap();
    assert!(load_dataset(&dir, &DatasetOptions::default()).is_err());
    let opts = DatasetOptions { images_dir: Some("pictures".into()), ..Default::default() };
    assert_eq!(load_dataset(&dir, &opts).unwrap().cameras.len(), 3);
}

#[test]
fn colmap_bad_models_are_clear_errors() {
    let write = |test: &str, file: &str, text: &str| {
        let dir = colmap_text_dataset(test);
        std::fs::write(dir.join("sparse/0").join(file), text).unwrap();
        dir
    };
    let load = |dir: &Path| load_dataset(dir, &DatasetOptions::default());

    let dir = write("model", "cameras.txt", "1 WEIRD 8 6 1 2 3\n");
    let reason = format_reason(load(&dir), "cameras.txt");
    assert!(reason.contains("line 1") && reason.contains("unknown camera model 'WEIRD'"), "{reason}");

    let dir = write("params", "cameras.txt", "1 PINHOLE 8 6 10 11 4\n");
    assert!(format_reason(load(&dir), "cameras.txt").contains("4 parameters"));

    let dir = write("radial", "cameras.txt", "1 SIMPLE_RADIAL 8 6 10 4 3 0.1\n2 PINHOLE 8 6 9 9 4 3\n");
    let reason = format_reason(load(&dir), "cameras.txt");
    assert!(reason.contains("SIMPLE_RADIAL") && reason.contains("undistort"), "{reason}");
    // Zero distortion is a pinhole camera.
    let dir = write("radial0", "cameras.txt", "1 SIMPLE_RADIAL 8 6 10 4 3 0\n2 PINHOLE 8 6 9 9 4 3\n");
    assert_eq!(load(&dir).unwrap().cameras[0].camera.fx, 10.0);
    // Kannala-Brandt fisheyes load natively, with their coefficients.
    let dir = write(
        "fisheye",
        "cameras.txt",
        "1 OPENCV_FISHEYE 8 6 10 11 4 3 0.1 -0.02 0.003 -0.0004\n2 RADIAL_FISHEYE 8 6 9 4.5 3.5 0.2 0.01\n",
    );
    let loaded = load(&dir).unwrap();
    let a = &loaded.cameras[0].camera;
    assert_eq!((a.fx, a.fy, a.cx, a.cy), (10.0, 11.0, 4.0, 3.0));
    assert_eq!(a.model, Projection::Fisheye { k: [0.1, -0.02, 0.003, -0.0004] });
    let b = &loaded.cameras[1].camera;
    assert_eq!((b.fx, b.fy, b.cx, b.cy), (9.0, 9.0, 4.5, 3.5));
    assert_eq!(b.model, Projection::Fisheye { k: [0.2, 0.01, 0.0, 0.0] });
    let dir = write("fisheye1", "cameras.txt", "1 SIMPLE_RADIAL_FISHEYE 8 6 10 4 3 0.05\n2 PINHOLE 8 6 9 9 4 3\n");
    assert_eq!(load(&dir).unwrap().cameras[0].camera.model, Projection::Fisheye { k: [0.05, 0.0, 0.0, 0.0] });
    // The FOV and thin-prism fisheyes are refused, even when distortion is allowed.
    let dir = write("fov", "cameras.txt", "1 FOV 8 6 10 10 4 3 0.9\n2 PINHOLE 8 6 9 9 4 3\n");
    let opts = DatasetOptions { allow_distortion: true, ..Default::default() };
    let reason = format_reason(load_dataset(&dir, &opts), "cameras.txt");
    assert!(reason.contains("FOV") && reason.contains("does not project"), "{reason}");
    let dir = write("fisheye_nan", "cameras.txt", "1 OPENCV_FISHEYE 8 6 10 10 4 3 nan 0 0 0\n2 PINHOLE 8 6 9 9 4 3\n");
    let reason = format_reason(load(&dir), "cameras.txt");
    assert!(reason.contains("camera 1") && reason.contains("not finite"), "{reason}");

    let dir = write("nan", "images.txt", &IMAGES_TXT.replace("1 1 0 0 0 0 0 5 1 a.png", "1 nan 0 0 0 0 0 5 1 a.png"));
    let reason = format_reason(load(&dir), "images.txt");
    assert!(reason.contains("image 1") && reason.contains("a.png") && reason.contains("not finite"), "{reason}");

    let dir = write("nanpt", "points3D.txt", "1 0 inf 0 255 0 0 0.5 1 1\n");
    let reason = format_reason(load(&dir), "points3D.txt");
    assert!(reason.contains("point3D_id 1") && reason.contains("not finite"), "{reason}");

    let dir = write("camref", "images.txt", &IMAGES_TXT.replace("5 2 b.png", "5 7 b.png"));
    let reason = format_reason(load(&dir), "images.txt");
    assert!(reason.contains("camera 7") && reason.contains("b.png"), "{reason}");

    let dir = write("garbage", "images.txt", "1 1 0 0 zero 0 0 5 1 a.png\n\n");
    let reason = format_reason(load(&dir), "images.txt");
    assert!(reason.contains("line 1") && reason.contains("'zero'"), "{reason}");

    let dir = write("pts2d", "images.txt", "1 1 0 0 0 0 0 5 1 a.png\n1 2\n");
    assert!(format_reason(load(&dir), "images.txt").contains("multiple of 3"));
}

#[test]
fn colmap_truncated_and_lying_binaries_are_refused() {
    let dir = colmap_text_dataset("bin");
    let m = to_binary(&dir);
    let files = ["cameras.bin", "images.bin", "points3D.bin"];
    let good: Vec<Vec<u8>> = files.iter().map(|f| std::fs::read(m.join(f)).unwrap()).collect();
    let read = |f: &str, p: &Path| -> Result<(), Error> {
        match f {
            "cameras.bin" => read_cameras_bin(p).map(drop),
            "images.bin" => read_images_bin(p).map(drop),
            _ => read_points3d_bin(p).map(drop),
        }
    };
    for (f, bytes) in files.iter().zip(&good) {
        let p = m.join(f);
        // Every proper prefix is an error naming the file, never a panic.
        for cut in 0..bytes.len() {
            std::fs::write(&p, &bytes[..cut]).unwrap();
            let reason = format_reason(read(f, &p), f);
            assert!(reason.contains("truncated") || reason.contains("corrupt"), "{f} cut at {cut}: {reason}");
        }
        // Trailing bytes.
        let mut more = bytes.clone();
        more.extend([0u8; 5]);
        std::fs::write(&p, &more).unwrap();
        assert!(format_reason(read(f, &p), f).contains("5 unexpected bytes"));
        // A count of 2^40 records: refused against the file size, nothing allocated.
        let mut lying = bytes.clone();
        lying[..8].copy_from_slice(&(1u64 << 40).to_le_bytes());
        std::fs::write(&p, &lying).unwrap();
        let reason = format_reason(read(f, &p), f);
        assert!(reason.contains("1099511627776") && reason.contains("bytes follow"), "{reason}");
        lying[..8].copy_from_slice(&u64::MAX.to_le_bytes());
        std::fs::write(&p, &lying).unwrap();
        assert!(read(f, &p).is_err());
        std::fs::write(&p, bytes).unwrap();
    }
    // A lying points2D count inside the first image (after 8 + 64 + "a.png\0").
    let mut images = good[1].clone();
    let at = 8 + 64 + 6;
    images[at..at + 8].copy_from_slice(&(1u64 << 50).to_le_bytes());
    std::fs::write(m.join("images.bin"), &images).unwrap();
    let reason = format_reason(read_images_bin(m.join("images.bin")), "images.bin");
    assert!(reason.contains("image 0") && reason.contains("number of points2D"), "{reason}");
    std::fs::write(m.join("images.bin"), &good[1]).unwrap();
    // A lying track length in the first point (after 8 + 8 + 24 + 3 + 8).
    let mut points = good[2].clone();
    let at = 8 + 8 + 24 + 3 + 8;
    points[at..at + 8].copy_from_slice(&(1u64 << 50).to_le_bytes());
    std::fs::write(m.join("points3D.bin"), &points).unwrap();
    let reason = format_reason(read_points3d_bin(m.join("points3D.bin")), "points3D.bin");
    assert!(reason.contains("point 0") && reason.contains("track length"), "{reason}");
    std::fs::write(m.join("points3D.bin"), &good[2]).unwrap();
    // Unknown model id.
    let mut cams = good[0].clone();
    cams[12..16].copy_from_slice(&99i32.to_le_bytes());
    std::fs::write(m.join("cameras.bin"), &cams).unwrap();
    let reason = format_reason(read_cameras_bin(m.join("cameras.bin")), "cameras.bin");
    assert!(reason.contains("unknown camera model id 99"), "{reason}");
    // NaN translation in the binary model, through the loader.
    std::fs::write(m.join("cameras.bin"), &good[0]).unwrap();
    let mut images = good[1].clone();
    images[8 + 4 + 32..8 + 4 + 40].copy_from_slice(&f64::NAN.to_le_bytes());
    std::fs::write(m.join("images.bin"), &images).unwrap();
    let reason = format_reason(load_dataset(&dir, &DatasetOptions::default()), "images.bin");
    assert!(reason.contains("a.png") && reason.contains("not finite"), "{reason}");
}

/// A transforms.json dataset with one 8x6 PNG and the given top-level JSON (frames added).
fn transforms_dataset(test: &str, top: serde_json::Value, matrix: serde_json::Value) -> PathBuf {
    let dir = tmp_dir(test);
    write_png(&dir.join("img/f0.png"), 8, 6);
    let mut top = top;
    top["frames"] = serde_json::json!([{ "file_path": "img/f0.png", "transform_matrix": matrix }]);
    std::fs::write(dir.join("transforms.json"), serde_json::to_string_pretty(&top).unwrap()).unwrap();
    dir
}

fn identity() -> serde_json::Value {
    serde_json::json!([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 2], [0, 0, 0, 1]])
}

#[test]
fn transforms_intrinsics_and_bad_inputs() {
    let no_eval = DatasetOptions { eval_every: 0, ..Default::default() };
    // Size from the image, fx from camera_angle_x, fy = fx, principal point at the centre.
    let dir = transforms_dataset("angle", serde_json::json!({ "camera_angle_x": 1.0 }), identity());
    let ds = load_dataset(&dir, &no_eval).unwrap();
    let c = &ds.cameras[0].camera;
    let f = (4.0 / 0.5f64.tan()) as f32;
    assert_eq!((c.width, c.height, c.cx, c.cy), (8, 6, 4.0, 3.0));
    assert!((c.fx - f).abs() < 1e-4 && c.fy == c.fx);
    // OpenGL camera at (0, 0, 2) with identity rotation looks down −z: the origin is in front.
    assert!((c.position() - Vec3::new(0.0, 0.0, 2.0)).length() < 1e-6);
    assert!((c.world_to_camera.transform_point3(Vec3::ZERO) - Vec3::new(0.0, 0.0, 2.0)).length() < 1e-6);
    // One view: with eval_every = 8 it would be the only (evaluation) view.
    let reason =
        format_reason(load_dataset(&dir, &DatasetOptions::default()), &dir.file_name().unwrap().to_string_lossy());
    assert!(reason.contains("none is left to train on"), "{reason}");
    // images_dir is COLMAP-only.
    let opts = DatasetOptions { images_dir: Some("x".into()), ..no_eval.clone() };
    assert!(matches!(load_dataset(&dir, &opts), Err(Error::InvalidArgument(_))));

    // A nerfstudio OPENCV_FISHEYE and an instant-ngp is_fisheye load as Kannala-Brandt
    // cameras; a fisheye's camera_angle_x is equidistant (fx = w / angle).
    let top = serde_json::json!({ "fl_x": 5, "camera_model": "OPENCV_FISHEYE", "k1": 0.1, "k2": -0.01, "k4": 0.002 });
    let ds = load_dataset(transforms_dataset("ns_fisheye", top, identity()), &no_eval).unwrap();
    assert_eq!(ds.cameras[0].camera.model, Projection::Fisheye { k: [0.1, -0.01, 0.0, 0.002] });
    let top = serde_json::json!({ "camera_angle_x": 2.0, "is_fisheye": true });
    let ds = load_dataset(transforms_dataset("ngp_fisheye", top, identity()), &no_eval).unwrap();
    let c = &ds.cameras[0].camera;
    assert_eq!(c.model, Projection::Fisheye { k: [0.0; 4] });
    assert!((c.fx - 4.0).abs() < 1e-6, "fx {}", c.fx);
    let top = serde_json::json!({ "fl_x": 5, "is_fisheye": true, "p1": 0.01 });
    let reason =
        format_reason(load_dataset(transforms_dataset("fisheye_p1", top, identity()), &no_eval), "transforms.json");
    assert!(reason.contains("tangential"), "{reason}");

    // w/h that disagree with the image.
    let top = serde_json::json!({ "fl_x": 5, "fl_y": 6, "cx": 4, "cy": 3, "w": 16, "h": 12 });
    let dir = transforms_dataset("size", top, identity());
    let reason = format_reason(load_dataset(&dir, &no_eval), "f0.png");
    assert!(reason.contains("8x6") && reason.contains("16x12"), "{reason}");

    let cases: [(&str, serde_json::Value, serde_json::Value, &str); 7] = [
        ("nofocal", serde_json::json!({}), identity(), "no focal length"),
        (
            "ortho",
            serde_json::json!({ "camera_angle_x": 1.0 }),
            serde_json::json!([[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]),
            "not orthonormal",
        ),
        (
            "lastrow",
            serde_json::json!({ "camera_angle_x": 1.0 }),
            serde_json::json!([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [1, 0, 0, 1]]),
            "last row",
        ),
        ("shape", serde_json::json!({ "camera_angle_x": 1.0 }), serde_json::json!([[1, 0, 0], [0, 1, 0]]), "4x4"),
        (
            "equirect",
            serde_json::json!({ "fl_x": 5, "camera_model": "EQUIRECTANGULAR" }),
            identity(),
            "EQUIRECTANGULAR",
        ),
        ("strfocal", serde_json::json!({ "fl_x": "five" }), identity(), "'fl_x' (top level) is not a number"),
        ("distort", serde_json::json!({ "fl_x": 5, "k1": 0.0, "p2": 0.01 }), identity(), "p2=0.01"),
    ];
    for (test, top, matrix, want) in cases {
        let dir = transforms_dataset(test, top, matrix);
        let reason = format_reason(load_dataset(&dir, &no_eval), "transforms.json");
        assert!(reason.contains(want), "{test}: {reason}");
    }

    // Broken files.
    let dir = tmp_dir("json");
    let p = dir.join("transforms.json");
    for (text, want) in [
        ("{\"frames\": [", "malformed JSON"),
        ("{\"fl_x\": NaN, \"frames\": []}", "NaN or Infinity"),
        ("[1, 2]", "JSON object"),
        ("{\"fl_x\": 3}", "missing 'frames'"),
        ("{\"frames\": []}", "'frames' is empty"),
        ("{\"frames\": [{\"transform_matrix\": []}]}", "missing 'file_path'"),
        ("{\"fl_x\": 3, \"frames\": [{\"file_path\": \"gone.png\", \"transform_matrix\": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}]}", "1 of 1 images are missing"),
    ] {
        std::fs::write(&p, text).unwrap();
        let reason = format_reason(load_dataset(&dir, &no_eval), "transforms.json");
        assert!(reason.contains(want), "{text}: {reason}");
    }
}

#[test]
fn detection_and_options() {
    let dir = tmp_dir("empty");
    let reason =
        format_reason(load_dataset(&dir, &DatasetOptions::default()), &dir.file_name().unwrap().to_string_lossy());
    assert!(reason.contains("not a dataset folder"), "{reason}");
    assert!(matches!(load_dataset(dir.join("nope"), &DatasetOptions::default()), Err(Error::Io { .. })));
    let opts = DatasetOptions { downscale: 0, ..Default::default() };
    assert!(matches!(load_dataset(&dir, &opts), Err(Error::InvalidArgument(_))));
    // A transforms_train.json given as a file is NeRF-synthetic.
    let ds =
        load_dataset(data("nerf-synthetic-lego-subset/transforms_train.json"), &DatasetOptions::default()).unwrap();
    assert_eq!((ds.format, ds.cameras.len()), (DatasetFormat::NerfSynthetic, 20));
    // A corrupt image header is an error naming the image.
    let dir = transforms_dataset("badpng", serde_json::json!({ "camera_angle_x": 1.0 }), identity());
    std::fs::write(dir.join("img/f0.png"), b"\x89PNG\r\n\x1a\nnot really").unwrap();
    let opts = DatasetOptions { eval_every: 0, ..Default::default() };
    assert!(matches!(load_dataset(&dir, &opts), Err(Error::Format { path, .. }) if path.ends_with("f0.png")));
}

// ---------------------------------------------------------------------------------------------
// Masks

/// A grey mask PNG: pixel (x, y) is 255 where `keep(x, y)`, else 0.
fn write_mask(path: &Path, w: u32, h: u32, keep: impl Fn(u32, u32) -> bool) {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    image::GrayImage::from_fn(w, h, |x, y| image::Luma([if keep(x, y) { 255 } else { 0 }])).save(path).unwrap();
}

#[test]
fn mask_folder_is_matched_by_stem_and_downscaled() {
    let dir = colmap_text_dataset("masks");
    // a: by stem (left half kept), b: COLMAP's name + .png convention (rows 2.. kept).
    write_mask(&dir.join("masks/a.png"), 8, 6, |x, _| x < 4);
    write_mask(&dir.join("masks/b.png.png"), 8, 6, |_, y| y >= 2);
    // c: one kept pixel only, at (5, 3).
    write_mask(&dir.join("masks/c.png"), 8, 6, |x, y| (x, y) == (5, 3));
    let opts = DatasetOptions { eval_every: 0, masks_dir: Some(dir.join("masks")), ..Default::default() };
    let ds = load_dataset(&dir, &opts).unwrap();
    let paths: Vec<PathBuf> = ds.cameras.iter().map(|v| v.mask_path.clone().unwrap()).collect();
    assert!(paths[0].ends_with("masks/a.png") && paths[1].ends_with("masks/b.png.png"), "{paths:?}");
    let v = &ds.cameras[0];
    let img = load_image(v, [0.0; 3]).unwrap();
    let m = load_mask(v, &img, false).unwrap().unwrap();
    assert_eq!(m.len(), 48);
    assert!((0..48).all(|p| m[p] == (p % 8 < 4)), "{m:?}");
    // Downscale 2 (4x3): a 2x2 block is kept where any of its pixels is.
    let ds2 = load_dataset(&dir, &DatasetOptions { downscale: 2, ..opts.clone() }).unwrap();
    let v = &ds2.cameras[2];
    let m = load_mask(v, &load_image(v, [0.0; 3]).unwrap(), false).unwrap().unwrap();
    assert_eq!(m.iter().filter(|&&k| k).count(), 1);
    assert!(m[4 + 2], "block (2, 1) holds pixel (5, 3)");
    // No mask without the option.
    let plain = load_dataset(&dir, &DatasetOptions { eval_every: 0, ..Default::default() }).unwrap();
    assert!(plain.cameras[0].mask_path.is_none());
    let v = &plain.cameras[0];
    assert_eq!(load_mask(v, &load_image(v, [0.0; 3]).unwrap(), false).unwrap(), None);
}

#[test]
fn bad_masks_are_clear_errors() {
    let dir = colmap_text_dataset("bad-masks");
    write_mask(&dir.join("masks/a.png"), 8, 6, |_, _| true);
    let opts = DatasetOptions { eval_every: 0, masks_dir: Some(dir.join("masks")), ..Default::default() };
    // Missing masks for b and c, reported together.
    let reason = format_reason(load_dataset(&dir, &opts), "");
    assert!(reason.contains("2 of 3 views have no mask"), "{reason}");
    assert!(reason.contains("b.png") && reason.contains("c.png") && !reason.contains("a.png"), "{reason}");
    // A mask of the wrong size (b.jpg holds PNG data: formats are sniffed, not taken from names).
    write_mask(&dir.join("masks/b.jpg"), 8, 6, |_, _| true);
    write_mask(&dir.join("masks/c.png"), 7, 6, |_, _| true);
    let reason = format_reason(load_dataset(&dir, &opts), "c.png");
    assert!(reason.contains("7x6") && reason.contains("8x6"), "{reason}");
    // A mask that keeps nothing: refused when its pixels are read.
    write_mask(&dir.join("masks/c.png"), 8, 6, |_, _| false);
    let ds = load_dataset(&dir, &opts).unwrap();
    let v = &ds.cameras[2];
    let reason = format_reason(load_mask(v, &load_image(v, [0.0; 3]).unwrap(), false), "c.png");
    assert!(reason.contains("keeps no pixel"), "{reason}");
    // --alpha-mask on an RGB image.
    let v = &ds.cameras[0];
    let reason = format_reason(load_mask(v, &load_image(v, [0.0; 3]).unwrap(), true), "a.png");
    assert!(reason.contains("no alpha"), "{reason}");
    // A missing folder.
    let opts = DatasetOptions { masks_dir: Some(dir.join("nope")), ..opts };
    assert!(load_dataset(&dir, &opts).is_err());
}

#[test]
fn lego_alpha_mask_keeps_the_object_and_still_composites() {
    let root = data("nerf-synthetic-lego-subset");
    let opts = DatasetOptions { downscale: 8, background: [1.0; 3], alpha_mask: true, ..Default::default() };
    let ds = load_dataset(&root, &opts).unwrap();
    assert!(ds.alpha_mask);
    let v = &ds.cameras[0];
    let img = load_image(v, ds.background).unwrap();
    let m = load_mask(v, &img, true).unwrap().unwrap();
    let alpha = img.alpha.as_ref().unwrap();
    assert_eq!(m.len(), alpha.len());
    assert!(m.iter().zip(alpha).all(|(&k, &a)| k == (a != 0.0)));
    let kept = m.iter().filter(|&&k| k).count();
    assert!(kept > 100 && kept < m.len() / 2, "lego covers part of the frame: {kept} of {}", m.len());
    // Partially transparent kept pixels are still composited over the background.
    let p = alpha.iter().position(|&a| a > 0.0 && a < 0.9).expect("an edge pixel");
    let white = &img.rgb[3 * p..3 * p + 3];
    let black = load_image(v, [0.0; 3]).unwrap();
    assert!(white.iter().zip(&black.rgb[3 * p..3 * p + 3]).all(|(w, b)| w > b), "pixel {p} not composited");
}
