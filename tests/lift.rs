//! Feature lifting (`train::lift`, `vksplat lift-features`; GeoNVS): `f_g = Σ w·f / (Σ w + ε)`
//! over every view's pixels, L2-normalised.
//!
//! - Against an f64 reference written here from the reference renderer's blend walk
//!   (`reference::render3dgs::walk_pixel`: every contributing Gaussian of every pixel and its
//!   weight `α·T`), on random scenes, feature maps at other resolutions than the cameras (the
//!   view is rendered at the map's size), 0 and 1 Gaussians, several views.
//! - The CLI on the donut PLY from a cameras.json of orbit views with constant feature maps:
//!   every touched Gaussian gets exactly that (normalised) vector, the PLY gains feat_*, and
//!   `render --features` renders it; bad inputs are clean errors.

mod common;

use common::{renderer, Gen};

use vksplat::camera::Camera;
use vksplat::io::{resized_camera, FeatureMap};
use vksplat::reference::{self, render3dgs::walk_pixel};
use vksplat::render::{GpuScene, RenderOptions};
use vksplat::scene::{sh_coeffs, GaussianScene};
use vksplat::train::lift::{lift_features, normalise};

fn scene(g: &mut Gen, n: usize) -> GaussianScene {
    let mut s = GaussianScene { sh_degree: 1, ..GaussianScene::default() };
    for _ in 0..n {
        s.means.push([0; 3].map(|_| g.range(-0.9, 0.9)));
        s.log_scales.push([0; 3].map(|_| g.range(0.03f32.ln(), 0.3f32.ln())));
        s.quats.push([0; 4].map(|_| g.range(-1.0, 1.0)));
        let o = g.range(0.2, 0.95);
        s.opacity_logits.push((o / (1.0 - o)).ln());
        s.sh.extend((0..3 * sh_coeffs(1)).map(|_| g.range(-0.5, 0.5)));
    }
    s
}

/// The f64 sums `[Σ w f_0 … Σ w f_{C-1}, Σ w]` per Gaussian.
fn reference_sums(s: &GaussianScene, views: &[(Camera, &FeatureMap)]) -> Vec<f64> {
    let c = views[0].1.channels as usize;
    let mut sums = vec![0.0f64; s.len() * (c + 1)];
    for (camera, map) in views {
        let cam = resized_camera(camera, map.width, map.height);
        let projected = reference::project(s, &cam, 1).expect("project");
        let grid = reference::tile_grid(cam.width, cam.height, 16);
        let lists = reference::tile_lists(&projected, grid);
        let plane = (map.width * map.height) as usize;
        for y in 0..cam.height {
            for x in 0..cam.width {
                let list = &lists[((y / 16) * grid[0] + x / 16) as usize];
                let p = (y * cam.width + x) as usize;
                walk_pixel(&projected, list, x, y, |step| {
                    let row = &mut sums[step.splat * (c + 1)..(step.splat + 1) * (c + 1)];
                    for (k, v) in row[..c].iter_mut().enumerate() {
                        *v += step.weight * f64::from(map.data[k * plane + p]);
                    }
                    row[c] += step.weight;
                });
            }
        }
    }
    sums
}

#[test]
fn lifting_matches_the_reference() {
    let mut rng = common::Rng::for_test("lift_reference");
    let mut g = Gen(&mut rng);
    let ctx = common::ctx();
    let mut r = renderer();
    let (mut worst_w, mut worst_f, mut compared) = (0.0f64, 0.0f64, 0usize);
    for &(n, c, views) in &[(0usize, 3u32, 1usize), (1, 1, 2), (25, 5, 3), (120, 9, 2)] {
        let s = scene(&mut g, n);
        let cams: Vec<Camera> = (0..views).map(|_| common::orbit_camera(&mut g, 48, 36)).collect();
        // Maps at other sizes than the cameras (the renders follow the maps).
        let maps: Vec<FeatureMap> = (0..views)
            .map(|v| {
                let (w, h) = [(24u32, 18u32), (61, 45), (48, 36)][v % 3];
                FeatureMap {
                    channels: c,
                    height: h,
                    width: w,
                    data: (0..c * w * h).map(|_| g.range(-1.0, 1.0)).collect(),
                }
            })
            .collect();
        let pairs: Vec<(Camera, &FeatureMap)> = cams.iter().copied().zip(&maps).collect();
        let gpu = GpuScene::upload(&ctx, &s).expect("upload");
        let got = lift_features(&ctx, &mut r, &gpu, &pairs, &RenderOptions::default()).expect("lift");
        let want = normalise(&reference_sums(&s, &pairs), c);
        assert_eq!(got.features.len(), n * c as usize);
        assert_eq!(got.untouched, want.untouched, "n={n}");
        let largest = want.weights.iter().fold(0.0f64, |m, w| m.max(*w));
        for i in 0..n {
            let (gw, ww) = (got.weights[i], want.weights[i]);
            let e = (gw - ww).abs() / largest.max(1e-30);
            worst_w = worst_w.max(e);
            assert!(e <= 1e-5, "n={n} Gaussian {i}: Σw gpu {gw} reference {ww}");
            // Features of Gaussians that barely contribute are ill-conditioned ratios: compare
            // those with a weight above 1e-3 of the largest.
            if ww > 1e-3 * largest {
                for k in 0..c as usize {
                    let (a, b) = (got.features[i * c as usize + k], want.features[i * c as usize + k]);
                    assert!(a.is_finite(), "n={n} Gaussian {i}: feature {a}");
                    let e = (f64::from(a) - f64::from(b)).abs();
                    worst_f = worst_f.max(e);
                    assert!(e <= 1e-4, "n={n} Gaussian {i} channel {k}: gpu {a} reference {b}");
                    compared += 1;
                }
            }
        }
    }
    assert!(compared > 100, "too few lifted features compared: {compared}");
    eprintln!("lifting vs f64: Σw max error {worst_w:.1e} of the largest, features max abs error {worst_f:.1e} ({compared} values)");
    common::assert_validation_clean(&ctx);
}

fn vksplat(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_vksplat")).arg("--validation").args(args).output().expect("run")
}

#[test]
fn cli_lifts_constant_features_and_refuses_bad_input() {
    let donut = format!("{}/3dgs-ply-donut-sh0/donut_fused.ply", common::train::DATA);
    if !std::path::Path::new(&donut).is_file() {
        panic!("{donut} missing (../shared/data)");
    }
    let dir = common::train::out_dir("cli");
    let feats = dir.join("features");
    std::fs::create_dir_all(&feats).expect("folder");
    let scene = vksplat::io::load_ply(&donut).expect("donut").scene;
    let named: Vec<vksplat::io::NamedCamera> = (0..3)
        .map(|k| vksplat::io::NamedCamera {
            id: k,
            name: format!("view_{k}.png"),
            camera: scene.framed_orbit_camera(40, 30, 120.0 * k as f32, 20.0, None).expect("camera"),
        })
        .collect();
    let cams = dir.join("cameras.json");
    vksplat::io::save_cameras_json(&cams, &named).expect("cameras.json");
    let constant = [1.0f32, 2.0, 2.0];
    for k in 0..3 {
        let (w, h) = (20u32, 15u32);
        let data: Vec<f32> = constant.iter().flat_map(|&v| std::iter::repeat_n(v, (w * h) as usize)).collect();
        vksplat::io::save_feature_npy(
            feats.join(format!("view_{k}.npy")),
            &FeatureMap { channels: 3, height: h, width: w, data },
        )
        .expect("npy");
    }
    let out = dir.join("lifted.ply");
    let (cams_s, feats_s, out_s) = (cams.to_str().unwrap(), feats.to_str().unwrap(), out.to_str().unwrap());
    let r = vksplat(&["lift-features", &donut, cams_s, "--features", feats_s, "-o", out_s]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let lifted = vksplat::io::load_ply(&out).expect("lifted").scene;
    let f = lifted.attribute(vksplat::attributes::FEATURES).expect("feat_* in the PLY");
    assert_eq!(f.len(), 3 * scene.len());
    let (mut touched, mut zero) = (0, 0);
    for row in f.chunks_exact(3) {
        if row == [0.0; 3] {
            zero += 1;
            continue;
        }
        touched += 1;
        for (a, b) in row.iter().zip([1.0f32 / 3.0, 2.0 / 3.0, 2.0 / 3.0]) {
            assert!((a - b).abs() < 1e-5, "{row:?}");
        }
    }
    eprintln!("lift-features on the donut: {touched} Gaussians lifted, {zero} untouched");
    assert!(touched > scene.len() / 4, "{touched} of {}", scene.len());
    let img = dir.join("f.exr");
    let r = vksplat(&["render", out_s, "-o", img.to_str().unwrap(), "--features", "--width", "32", "--height", "24"]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));

    // A missing map, a map of another channel count, NaN: errors naming the file, nothing written.
    let bad = |setup: &dyn Fn(), wants: &[&str]| {
        let target = dir.join("bad.ply");
        setup();
        let r = vksplat(&["lift-features", &donut, cams_s, "--features", feats_s, "-o", target.to_str().unwrap()]);
        let stderr = String::from_utf8_lossy(&r.stderr).into_owned();
        assert_eq!(r.status.code(), Some(1), "{stderr}");
        assert!(wants.iter().all(|w| stderr.contains(w)) && !stderr.contains("panicked"), "{wants:?} not in {stderr}");
        assert!(!target.exists());
    };
    let map = |c: u32, v: f32| FeatureMap { channels: c, height: 2, width: 2, data: vec![v; (4 * c) as usize] };
    bad(&|| std::fs::remove_file(feats.join("view_1.npy")).expect("rm"), &["view_1.npy: missing"]);
    bad(
        &|| vksplat::io::save_feature_npy(feats.join("view_1.npy"), &map(4, 1.0)).expect("npy"),
        &["view_1.npy: 4 channels"],
    );
    bad(
        &|| vksplat::io::save_feature_npy(feats.join("view_1.npy"), &map(3, f32::NAN)).expect("npy"),
        &["view_1.npy", "NaN"],
    );
    let r = vksplat(&["lift-features", &donut, cams_s, "--features", feats_s, "-o", &donut]);
    assert_eq!(r.status.code(), Some(1), "writing over the scene is refused");
    let _ = std::fs::remove_dir_all(&dir);
}
