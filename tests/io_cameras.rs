//! cameras.json reader/writer tests on files written here in the 3DGS trainer's format.

use std::path::{Path, PathBuf};

use glam::{Mat4, Vec3};
use vksplat::camera::{Camera, CameraModel};
use vksplat::io::{load_cameras_json, save_cameras_json, NamedCamera};
use vksplat::Error;

fn tmp_dir(test: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("vksplat-io-cams-{}-{test}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

type M3 = [[f64; 3]; 3];

fn mul(a: &M3, b: &M3) -> M3 {
    std::array::from_fn(|i| std::array::from_fn(|j| (0..3).map(|k| a[i][k] * b[k][j]).sum()))
}

/// A proper rotation from three angles (radians), as the camera-to-world matrix.
fn rotation(ax: f64, ay: f64, az: f64) -> M3 {
    let (sx, cx) = ax.sin_cos();
    let (sy, cy) = ay.sin_cos();
    let (sz, cz) = az.sin_cos();
    let rx = [[1.0, 0.0, 0.0], [0.0, cx, -sx], [0.0, sx, cx]];
    let ry = [[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]];
    let rz = [[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]];
    mul(&rz, &mul(&ry, &rx))
}

/// One entry exactly as the 3DGS trainer's `camera_to_JSON` + `json.dump` lays it out.
/// `size` is (width, height), `focal` is (fy, fx) in the trainer's key order.
fn entry_json(id: i64, name: &str, size: (i64, i64), pos: [f64; 3], rot: &M3, focal: (f64, f64)) -> String {
    let ((w, h), (fy, fx)) = (size, focal);
    let v = |a: &[f64]| a.iter().map(|x| format!("{x:?}")).collect::<Vec<_>>().join(", ");
    format!(
        "{{\"id\": {id}, \"img_name\": \"{name}\", \"width\": {w}, \"height\": {h}, \"position\": [{}], \"rotation\": [[{}], [{}], [{}]], \"fy\": {fy:?}, \"fx\": {fx:?}}}",
        v(&pos),
        v(&rot[0]),
        v(&rot[1]),
        v(&rot[2])
    )
}

struct Cam {
    pos: [f64; 3],
    rot: M3,
}

fn cams() -> [Cam; 2] {
    [
        Cam { pos: [1.5, -2.0, 3.25], rot: rotation(0.3, -0.7, 2.1) },
        Cam { pos: [0.0, 0.0, -4.0], rot: rotation(0.0, 0.0, 0.0) },
    ]
}

fn write_file(dir: &Path) -> PathBuf {
    let c = cams();
    let text = format!(
        "[{}, {}]",
        entry_json(0, "DSC_0001", (1600, 1200), c[0].pos, &c[0].rot, (1150.5, 1161.25)),
        entry_json(1, "DSC_0002", (800, 600), c[1].pos, &c[1].rot, (500.0, 510.0)),
    );
    let path = dir.join("cameras.json");
    std::fs::write(&path, text).unwrap();
    path
}

fn close(a: Vec3, b: Vec3, tol: f32) -> bool {
    (a - b).abs().max_element() <= tol
}

#[test]
fn trainer_file_converts_to_world_to_camera() {
    let dir = tmp_dir("convert");
    let loaded = load_cameras_json(write_file(&dir)).unwrap();
    assert_eq!(loaded.len(), 2);
    let c = cams();
    let first = &loaded[0];
    assert_eq!((first.id, first.name.as_str()), (0, "DSC_0001"));
    let cam = &first.camera;
    assert_eq!((cam.width, cam.height), (1600, 1200));
    assert_eq!((cam.fx, cam.fy), (1161.25, 1150.5));
    assert_eq!((cam.cx, cam.cy), (800.0, 600.0));
    assert_eq!((loaded[1].id, loaded[1].name.as_str()), (1, "DSC_0002"));
    assert_eq!((loaded[1].camera.cx, loaded[1].camera.cy), (400.0, 300.0));
    for (nc, cj) in loaded.iter().zip(&c) {
        let centre = Vec3::new(cj.pos[0] as f32, cj.pos[1] as f32, cj.pos[2] as f32);
        assert!(close(nc.camera.position(), centre, 1e-5), "{:?}", nc.camera.position());
        // A point at camera-space d lies at C + R·d in world space (R = camera-to-world).
        let d = [0.3, -0.2, 4.0];
        let world: Vec<f64> = (0..3).map(|i| cj.pos[i] + (0..3).map(|j| cj.rot[i][j] * d[j]).sum::<f64>()).collect();
        let world = Vec3::new(world[0] as f32, world[1] as f32, world[2] as f32);
        let got = nc.camera.world_to_camera.transform_point3(world);
        assert!(close(got, Vec3::new(0.3, -0.2, 4.0), 1e-5), "{got:?}");
        // The rotation block is Rᵀ.
        let m = nc.camera.world_to_camera;
        for i in 0..3 {
            for j in 0..3 {
                assert!((m.col(j)[i] as f64 - cj.rot[j][i]).abs() < 1e-7);
            }
        }
        assert_eq!(m.row(3), glam::Vec4::W);
    }
}

#[test]
fn save_then_load_round_trips_with_trainer_shape() {
    let dir = tmp_dir("roundtrip");
    let loaded = load_cameras_json(write_file(&dir)).unwrap();
    let out = dir.join("out.json");
    save_cameras_json(&out, &loaded).unwrap();
    let again = load_cameras_json(&out).unwrap();
    assert_eq!(again.len(), loaded.len());
    for (a, b) in loaded.iter().zip(&again) {
        assert_eq!((a.id, &a.name), (b.id, &b.name));
        let (ca, cb) = (&a.camera, &b.camera);
        assert_eq!(
            (ca.width, ca.height, ca.fx, ca.fy, ca.cx, ca.cy),
            (cb.width, cb.height, cb.fx, cb.fy, cb.cx, cb.cy)
        );
        let diff = (ca.world_to_camera - cb.world_to_camera).abs().to_cols_array();
        assert!(diff.iter().all(|&d| d < 1e-5), "{diff:?}");
    }
    // Same shape as the trainer's: a list of objects with exactly these keys, in this order.
    let text = std::fs::read_to_string(&out).unwrap();
    let value: serde_json::Value = serde_json::from_str(&text).unwrap();
    let list = value.as_array().unwrap();
    assert_eq!(list.len(), 2);
    let keys = ["id", "img_name", "width", "height", "position", "rotation", "fy", "fx"];
    for e in list {
        let obj = e.as_object().unwrap();
        assert_eq!(obj.len(), keys.len());
        for k in keys {
            assert!(obj.contains_key(k), "missing {k}");
        }
        assert_eq!(obj["position"].as_array().unwrap().len(), 3);
        let rot = obj["rotation"].as_array().unwrap();
        assert!(rot.len() == 3 && rot.iter().all(|r| r.as_array().unwrap().len() == 3));
    }
    let first = &text[..text.find('}').unwrap()];
    let pos: Vec<usize> = keys.iter().map(|k| first.find(&format!("\"{k}\"")).unwrap()).collect();
    assert!(pos.windows(2).all(|w| w[0] < w[1]), "key order {pos:?}");
    // Values written are the trainer's: rotation rows are camera-to-world, position = centre.
    let c = cams();
    let rot0 = &list[0]["rotation"];
    for i in 0..3 {
        for j in 0..3 {
            assert!((rot0[i][j].as_f64().unwrap() - c[0].rot[i][j]).abs() < 1e-6);
        }
        assert!((list[0]["position"][i].as_f64().unwrap() - c[0].pos[i]).abs() < 1e-5);
    }
    assert_eq!(list[0]["fx"].as_f64(), Some(1161.25));
    assert_eq!(list[1]["img_name"].as_str(), Some("DSC_0002"));
    // No temporary file left behind.
    let names: Vec<String> =
        std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
    assert!(names.iter().all(|n| !n.contains(".tmp-")), "{names:?}");
}

#[test]
fn look_at_camera_round_trips() {
    let dir = tmp_dir("look_at");
    let cam = Camera::look_at(640, 480, 500.0, 520.0, Vec3::new(2.0, -1.0, 3.0), Vec3::ZERO, Vec3::new(0.0, -1.0, 0.0));
    let out = dir.join("cams.json");
    save_cameras_json(&out, &[NamedCamera { id: 7, name: "view".into(), camera: cam }]).unwrap();
    let back = load_cameras_json(&out).unwrap();
    assert_eq!(back.len(), 1);
    assert_eq!((back[0].id, back[0].name.as_str()), (7, "view"));
    let b = &back[0].camera;
    assert!(close(b.position(), Vec3::new(2.0, -1.0, 3.0), 1e-5));
    // The target projects to the principal point.
    let p = b.world_to_camera.transform_point3(Vec3::ZERO);
    assert!(p.x.abs() < 1e-5 && p.y.abs() < 1e-5 && p.z > 0.0, "{p:?}");
    let diff = (b.world_to_camera - cam.world_to_camera).abs().to_cols_array();
    assert!(diff.iter().all(|&d| d < 1e-5), "{diff:?}");
}

#[test]
fn orthographic_and_fisheye_cameras_round_trip() {
    let dir = tmp_dir("models");
    let base = Camera::look_at(64, 48, 50.0, 52.0, Vec3::new(1.0, -2.0, 3.0), Vec3::ZERO, Vec3::new(0.0, -1.0, 0.0));
    let models =
        [CameraModel::Pinhole, CameraModel::Orthographic, CameraModel::Fisheye { k: [0.1, -0.02, 0.003, -0.0004] }];
    let named: Vec<NamedCamera> = models
        .iter()
        .enumerate()
        .map(|(i, &m)| NamedCamera { id: i as u64, name: format!("v{i}"), camera: base.with_model(m) })
        .collect();
    let out = dir.join("cameras.json");
    save_cameras_json(&out, &named).unwrap();
    let text = std::fs::read_to_string(&out).unwrap();
    // A pinhole entry is the original trainer's shape; the others add camera_model (+ distortion).
    let json: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert!(json[0].get("camera_model").is_none() && json[0].get("distortion").is_none(), "{text}");
    assert_eq!(json[1]["camera_model"], "ORTHOGRAPHIC");
    assert_eq!(json[2]["camera_model"], "OPENCV_FISHEYE");
    assert_eq!(json[2]["distortion"], serde_json::json!([0.1, -0.02, 0.003, -0.0004]));
    let back = load_cameras_json(&out).unwrap();
    for (b, m) in back.iter().zip(models) {
        assert_eq!(b.camera.model, m);
        assert_eq!((b.camera.fx, b.camera.fy), (50.0, 52.0));
    }
    // Bad model entries are errors naming the entry.
    let entry = |extra: &str| {
        format!(
            "[{{\"id\": 0, \"img_name\": \"m\", \"width\": 8, \"height\": 6, \"position\": [0, 0, 0], \"rotation\": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], \"fy\": 5, \"fx\": 5{extra}}}]"
        )
    };
    for (extra, want) in [
        (", \"camera_model\": \"EQUIRECTANGULAR\"", "not one of"),
        (", \"camera_model\": 3", "camera_model"),
        (", \"distortion\": [0, 0, 0, 0]", "without camera_model"),
        (", \"camera_model\": \"ORTHOGRAPHIC\", \"distortion\": [0, 0, 0, 0]", "only OPENCV_FISHEYE"),
        (", \"camera_model\": \"OPENCV_FISHEYE\", \"distortion\": [0, 0, 0]", "distortion"),
        (", \"camera_model\": \"OPENCV_FISHEYE\", \"distortion\": [0, 1e60, 0, 0]", "not a finite float"),
    ] {
        let p = dir.join("bad.json");
        std::fs::write(&p, entry(extra)).unwrap();
        assert_format_err(&p, &["entry 0", want]);
    }
    // Without distortion, OPENCV_FISHEYE is the equidistant fisheye.
    let p = dir.join("equidistant.json");
    std::fs::write(&p, entry(", \"camera_model\": \"OPENCV_FISHEYE\"")).unwrap();
    assert_eq!(load_cameras_json(&p).unwrap()[0].camera.model, CameraModel::Fisheye { k: [0.0; 4] });
}

#[test]
fn empty_list_is_no_cameras() {
    let dir = tmp_dir("empty");
    let p = dir.join("cameras.json");
    std::fs::write(&p, "[]").unwrap();
    assert!(load_cameras_json(&p).unwrap().is_empty());
}

fn assert_format_err(path: &Path, needles: &[&str]) {
    let err = load_cameras_json(path).expect_err("expected an error");
    assert!(matches!(err, Error::Format { .. }), "{err:?}");
    let msg = err.to_string();
    assert!(msg.contains(path.file_name().unwrap().to_str().unwrap()), "file not named: {msg}");
    for n in needles {
        assert!(msg.contains(n), "error lacks {n:?}: {msg}");
    }
}

#[test]
fn bad_files_are_refused_naming_file_and_entry() {
    let dir = tmp_dir("bad");
    let id = rotation(0.0, 0.0, 0.0);
    let good = entry_json(0, "a", (100, 80), [0.0; 3], &id, (90.0, 90.0));
    let mut scaled = rotation(0.1, 0.2, 0.3);
    scaled[1] = scaled[1].map(|x| x * 1.01);
    let mut slightly = rotation(0.1, 0.2, 0.3);
    slightly[0][0] += 2e-4; // within the 1e-3 tolerance: accepted
    let mut mirror = rotation(0.1, 0.2, 0.3);
    mirror[2] = mirror[2].map(|x| -x);
    let one = |e: String| format!("[{good}, {e}]");
    let cases: Vec<(&str, String, Vec<&str>)> = vec![
        ("malformed.json", format!("[{good}, {{\"id\": 1,"), vec!["malformed JSON"]),
        ("nan.json", good.replace("90.0, \"fx\"", "NaN, \"fx\""), vec!["malformed JSON"]),
        ("not_list.json", good.clone(), vec!["list"]),
        ("not_object.json", format!("[{good}, 5]"), vec!["entry 1", "not a JSON object"]),
        ("missing.json", one(good.replace(", \"fx\": 90.0", "")), vec!["entry 1", "\"a\"", "missing field 'fx'"]),
        ("bad_type.json", one(good.replace("\"width\": 100", "\"width\": \"100\"")), vec!["entry 1", "field 'width'"]),
        (
            "bad_shape.json",
            one(good.replace("[0.0, 0.0, 0.0], \"rotation\"", "[0.0, 0.0], \"rotation\"")),
            vec!["field 'position'"],
        ),
        ("neg_id.json", one(good.replace("\"id\": 0", "\"id\": -1")), vec!["field 'id'"]),
        ("zero_w.json", one(good.replace("\"width\": 100", "\"width\": 0")), vec!["entry 1", "width = 0"]),
        ("neg_h.json", one(good.replace("\"height\": 80", "\"height\": -3")), vec!["height = -3"]),
        ("zero_fx.json", one(good.replace("\"fx\": 90.0", "\"fx\": 0.0")), vec!["fx = 0"]),
        ("neg_fy.json", one(good.replace("\"fy\": 90.0", "\"fy\": -5.0")), vec!["fy = -5"]),
        ("huge_fx.json", one(good.replace("\"fx\": 90.0", "\"fx\": 1e39")), vec!["fx = 1e39 is not a finite float"]),
        (
            "huge_pos.json",
            one(good.replace("[0.0, 0.0, 0.0], \"rotation\"", "[0.0, 1e300, 0.0], \"rotation\"")),
            vec!["position[1]", "not a finite float"],
        ),
        (
            "scaled.json",
            one(entry_json(3, "s", (10, 10), [0.0; 3], &scaled, (5.0, 5.0))),
            vec!["entry 1", "\"s\"", "not orthonormal"],
        ),
        ("mirror.json", one(entry_json(3, "m", (10, 10), [0.0; 3], &mirror, (5.0, 5.0))), vec!["reflection"]),
    ];
    for (name, text, needles) in cases {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        assert_format_err(&p, &needles);
    }
    let p = dir.join("slightly.json");
    std::fs::write(&p, one(entry_json(3, "s", (10, 10), [0.0; 3], &slightly, (5.0, 5.0)))).unwrap();
    assert_eq!(load_cameras_json(&p).unwrap().len(), 2);
    // Missing file.
    let err = load_cameras_json(dir.join("absent.json")).unwrap_err();
    assert!(matches!(err, Error::Io { .. }) && err.to_string().contains("absent.json"), "{err}");
}

#[test]
fn save_refuses_cameras_the_format_cannot_hold() {
    let dir = tmp_dir("save_bad");
    let out = dir.join("cams.json");
    let good = Camera::new(100, 80, 90.0, 90.0, Mat4::IDENTITY);
    let named = |camera: Camera| [NamedCamera { id: 0, name: "x".into(), camera }];
    let mut off_centre = good;
    off_centre.cx = 10.0;
    let scaled = Camera::new(100, 80, 90.0, 90.0, Mat4::from_scale(Vec3::splat(2.0)));
    let zero_f = Camera::new(100, 80, 0.0, 90.0, Mat4::IDENTITY);
    let nan_t = Camera::new(100, 80, 90.0, 90.0, Mat4::from_translation(Vec3::new(f32::NAN, 0.0, 0.0)));
    for (cam, needle) in
        [(off_centre, "principal point"), (scaled, "not orthonormal"), (zero_f, "fx = 0"), (nan_t, "position")]
    {
        let err = save_cameras_json(&out, &named(cam)).unwrap_err();
        assert!(matches!(err, Error::InvalidArgument(_)), "{err:?}");
        assert!(err.to_string().contains(needle) && err.to_string().contains("cams.json"), "{err}");
    }
    assert!(!out.exists());
    save_cameras_json(&out, &named(good)).unwrap();
    assert_eq!(load_cameras_json(&out).unwrap()[0].camera, good);
}
