//! Orthographic and fisheye (Kannala–Brandt, COLMAP `OPENCV_FISHEYE`) cameras for 3D Gaussians
//! (`CameraModel`; formulas in `vksplat::camera`).
//!
//! - The f64 reference's Jacobians against central differences of its own projection, on the
//!   axis (r = 0), next to it (across the series threshold of h(θ)), and out to θ = 1.4 rad,
//!   with random distortion coefficients; `Camera::pixel_of` agrees with it.
//! - The GPU projection (centres, conics, opacities, depths) and the rendered image against the
//!   reference for both models on random scenes (0, 1 and many Gaussians, outputs poisoned).
//! - The backward against f64 central finite differences of the reference for both models,
//!   every parameter kind (as tests/antialiased.rs and tests/backward.rs).
//! - Surfels refuse fisheye cameras (rendering) and both models (training) with errors naming
//!   them; orthographic surfels are checked in tests/render2dgs.rs and tests/backward2dgs.rs.

mod common;

use common::fd::{self, signature_of, Difference, PixelWeights, KINDS};
use common::{renderer, Gen};

use glam::{Mat4, Vec3};
use vksplat::camera::{Camera, CameraModel};
use vksplat::reference;
use vksplat::reference::projection::View;
use vksplat::render::{BackwardMode, BackwardOptions, GpuGradients, GpuScene, RenderOptions};
use vksplat::scene::{sh_coeffs, GaussianScene};

fn options(background: [f32; 3]) -> RenderOptions {
    RenderOptions { background, active_sh_degree: None, poison: true, antialiased: false }
}

fn random_fisheye(g: &mut Gen) -> CameraModel {
    CameraModel::Fisheye {
        k: [g.range(-0.05, 0.1), g.range(-0.02, 0.02), g.range(-0.005, 0.005), g.range(-0.002, 0.002)],
    }
}

/// A camera of `model` on an orbit: orthographic at 4 units with the pinhole's image scale at
/// the origin; fisheye at 2.2 units with a 2.2..2.8 rad equidistant field of view, so the scene
/// reaches far off the axis.
fn camera(g: &mut Gen, model: CameraModel, width: u32, height: u32) -> Camera {
    let theta = g.range(0.0, std::f32::consts::TAU);
    let phi = g.range(-0.8, 0.8);
    let dir = Vec3::new(phi.cos() * theta.cos(), phi.sin(), phi.cos() * theta.sin());
    match model {
        CameraModel::Orthographic => {
            let dist = 4.0;
            let f = Camera::focal_from_fov(g.range(0.7, 1.1), width) / dist;
            Camera::look_at(width, height, f, f * g.range(0.95, 1.05), dir * dist, Vec3::ZERO, Vec3::Y)
                .with_model(model)
        }
        _ => {
            let f = width as f32 / g.range(2.2, 2.8);
            Camera::look_at(width, height, f, f * g.range(0.95, 1.05), dir * 2.2, Vec3::ZERO, Vec3::Y).with_model(model)
        }
    }
}

/// Gaussians in a box of half-size `extent` (ordinary scales, a third flat).
fn scene(g: &mut Gen, n: usize, degree: u32, extent: f32) -> GaussianScene {
    let mut s = GaussianScene { sh_degree: degree, ..GaussianScene::default() };
    let k = sh_coeffs(degree);
    for i in 0..n {
        s.means.push([0; 3].map(|_| g.range(-extent, extent)));
        let mut ls = [0; 3].map(|_| g.range(0.05f32.ln(), 0.3f32.ln()));
        if i % 3 == 2 {
            ls[g.below(3) as usize] -= 30f32.ln();
        }
        s.log_scales.push(ls);
        s.quats.push([0; 4].map(|_| g.range(-1.0, 1.0)));
        let o = g.range(0.2, 0.95);
        s.opacity_logits.push((o / (1.0 - o)).ln());
        s.sh.extend((0..3 * k).map(|j| if j < 3 { g.range(-1.2, 1.2) } else { g.range(-0.3, 0.3) }));
    }
    s
}

#[test]
fn reference_jacobians_are_the_derivatives_of_the_projection() {
    let mut rng = common::Rng::for_test("camera_models_jacobian");
    let mut g = Gen(&mut rng);
    let base = Camera { near: 0.01, ..Camera::new(64, 48, 40.0, 38.0, Mat4::IDENTITY) };
    let mut worst = 0.0f64;
    let mut points: Vec<[f64; 3]> = vec![[0.0, 0.0, 2.0], [1e-9, -2e-9, 1.5], [3e-5, 1e-5, 0.5], [2e-4, 0.0, 1.0]];
    for _ in 0..200 {
        let theta = f64::from(g.range(0.0, 1.4));
        let phi = f64::from(g.range(0.0, std::f32::consts::TAU));
        let rho = f64::from(g.range(0.5, 8.0));
        points.push([rho * theta.sin() * phi.cos(), rho * theta.sin() * phi.sin(), rho * theta.cos()]);
    }
    for (m, model) in [CameraModel::Orthographic, CameraModel::Fisheye { k: [0.0; 4] }].into_iter().enumerate() {
        for (n, p) in points.iter().enumerate() {
            let model = if m == 1 && n % 2 == 1 { random_fisheye(&mut g) } else { model };
            let cam = base.with_model(model);
            let view = View::new(&cam).expect("view");
            let (uv, j) = view.model_jacobian(*p).expect("visible");
            let px = cam.pixel_of(Vec3::from_array(p.map(|v| v as f32))).expect("pixel");
            for k in 0..2 {
                // pixel_of works on the f32 point: agree to f32 rounding of p.
                let scale = 1e-5 * (1.0 + uv[k].abs());
                assert!((f64::from(px[k]) - uv[k]).abs() <= scale, "{model:?} {p:?}: pixel_of {px} vs {uv:?}");
            }
            let largest = j.iter().flatten().fold(0.0f64, |a, v| a.max(v.abs()));
            let rho = p.iter().map(|v| v * v).sum::<f64>().sqrt();
            for axis in 0..3 {
                let h = 1e-5 * rho;
                let mut plus = *p;
                let mut minus = *p;
                plus[axis] += h;
                minus[axis] -= h;
                let (up, _) = view.model_jacobian(plus).expect("visible");
                let (um, _) = view.model_jacobian(minus).expect("visible");
                for row in 0..2 {
                    let fd = (up[row] - um[row]) / (plus[axis] - minus[axis]);
                    let err = (fd - j[row][axis]).abs() / largest;
                    worst = worst.max(err);
                    assert!(err <= 1e-7, "{model:?} at {p:?}: J[{row}][{axis}] {} vs fd {fd} ({err:e})", j[row][axis]);
                }
            }
        }
    }
    // A fisheye whose distortion folds back within the view culls there.
    let folded = View::new(&base.with_model(CameraModel::Fisheye { k: [-0.5, 0.0, 0.0, 0.0] })).expect("view");
    assert!(folded.model_jacobian([2.0, 0.0, 1.0]).is_err(), "θ_d' < 0 at 63° with k1 = -0.5");
    eprintln!("camera-model Jacobians: max error against central differences {worst:.1e} of the largest entry");
}

#[test]
fn projection_and_image_match_the_reference() {
    let mut rng = common::Rng::for_test("camera_models_forward");
    let mut g = Gen(&mut rng);
    let mut r = renderer();
    let ctx = common::ctx();
    let mut compared = 0usize;
    let mut worst_centre = 0.0f64;
    for model in [CameraModel::Orthographic, CameraModel::Fisheye { k: [0.0; 4] }] {
        for &(n, width, height) in &[(0usize, 17u32, 9u32), (1, 33, 20), (40, 64, 48), (300, 97, 61)] {
            let model =
                if matches!(model, CameraModel::Fisheye { .. }) && n > 1 { random_fisheye(&mut g) } else { model };
            let extent = if model == CameraModel::Orthographic { 0.9 } else { 1.6 };
            let s = scene(&mut g, n, 2, extent);
            let cam = camera(&mut g, model, width, height);
            let bg = [g.unit(), g.unit(), g.unit()];
            let gpu_scene = GpuScene::upload(&ctx, &s).expect("upload");
            let out = r.render(&gpu_scene, &cam, &options(bg)).expect("render");
            common::assert_validation_clean(&ctx);
            let gpu = r.download_projection().expect("projection");
            let projected = reference::project(&s, &cam, 2).expect("reference projection");
            for (i, p) in projected.iter().enumerate() {
                assert_eq!(gpu.tiles_touched[i] > 0, p.visible, "{model:?} Gaussian {i}: visibility");
                if !p.visible {
                    continue;
                }
                for k in 0..2 {
                    let err = (f64::from(gpu.means2d[i][k]) - p.mean2d[k]).abs();
                    worst_centre = worst_centre.max(err);
                    assert!(err <= 5e-5, "{model:?} Gaussian {i}: mean2d {:?} vs {:?}", gpu.means2d[i], p.mean2d);
                }
                let scale = p.conic.iter().fold(0.0f64, |a, v| a.max(v.abs()));
                for k in 0..3 {
                    let err = (f64::from(gpu.conics[i][k]) - p.conic[k]).abs();
                    assert!(err <= 1e-4 * scale, "{model:?} Gaussian {i}: conic {:?} vs {:?}", gpu.conics[i], p.conic);
                }
                assert!((f64::from(gpu.depths[i]) - p.depth).abs() <= 1e-5 * p.depth, "Gaussian {i}: depth");
                assert!((f64::from(gpu.opacities[i]) - p.opacity).abs() <= 1e-6, "Gaussian {i}: opacity");
            }
            let image = reference::render(&s, &cam, bg.map(f64::from), 2).expect("reference render");
            let edges = common::knife_edges(&projected, width, height, 1e-4);
            for (px, &edge) in edges.iter().enumerate() {
                for c in 0..3 {
                    let got = out.rgb[3 * px + c];
                    assert!(got.is_finite(), "pixel {px}: rgb {got}");
                    if !edge {
                        let want = image.rgb[px][c];
                        assert!(
                            (f64::from(got) - want).abs() <= 2e-4,
                            "{model:?} pixel {px} channel {c}: gpu {got} reference {want}"
                        );
                    }
                }
                if !edge {
                    compared += 1;
                }
            }
            if n == 300 {
                let visible = projected.iter().filter(|p| p.visible).count();
                assert!(visible > 50, "{model:?}: only {visible} of 300 visible");
            }
        }
    }
    eprintln!("camera models forward: mean2d max abs error {worst_centre:.1e} px, {compared} pixels compared");
}

fn loss(s: &GaussianScene, cam: &Camera, w: &PixelWeights) -> f64 {
    w.loss(s, cam, &reference::ReferenceOptions::default())
}

fn signature(s: &GaussianScene, cam: &Camera) -> Vec<u64> {
    signature_of(&reference::project(s, cam, 3).expect("project"), cam)
}

#[test]
fn gradients_match_finite_differences() {
    let mut rng = common::Rng::for_test("camera_models_fd");
    let ctx = common::ctx();
    let mode = if ctx.info().float32_atomic_add { BackwardMode::FloatAtomic } else { BackwardMode::CasLoop };
    let mut r = renderer();
    let (mut skipped_total, mut compared) = (0usize, 0usize);
    let mut g0 = Gen(&mut rng);
    let models = [CameraModel::Orthographic, random_fisheye(&mut g0), CameraModel::Fisheye { k: [0.0; 4] }];
    for (case, model) in models.into_iter().enumerate() {
        let mut worst = [0.0f64; 6];
        let (width, height, n) = (32u32, 24u32, if case == 2 { 4usize } else { 8 });
        let (s, cam, w) = {
            let mut g = Gen(&mut rng);
            let mut found = None;
            for _ in 0..50 {
                let mut cam = camera(&mut g, model, width, height);
                let mut s = scene(&mut g, n, 3, if model == CameraModel::Orthographic { 0.9 } else { 1.4 });
                if case == 2 {
                    // On the optical axis and next to it (the fisheye's series branch).
                    cam = Camera::new(width, height, 9.0, 9.5, Mat4::from_translation(Vec3::new(0.0, 0.0, 2.0)))
                        .with_model(model);
                    s.means = vec![[0.0, 0.0, 0.5], [2e-4, -1e-4, -0.3], [0.9, 0.3, 0.0], [-0.5, -0.8, 1.0]];
                }
                let projected = reference::project(&s, &cam, 3).expect("project");
                if projected.iter().filter(|p| p.visible).count() < n / 2
                    || common::knife_edges(&projected, width, height, 1e-4).iter().any(|&e| e)
                {
                    continue;
                }
                let w = PixelWeights::random(&mut g, (width * height) as usize);
                found = Some((s, cam, w));
                break;
            }
            found.expect("no scene clear of the blend thresholds in 50 tries")
        };
        let base = signature(&s, &cam);
        let (fd, skipped) =
            fd::finite_differences(&s, Difference::Central, |t| loss(t, &cam, &w), |t| signature(t, &cam) == base);
        skipped_total += skipped;
        let gpu = GpuScene::upload(&ctx, &s).expect("upload");
        r.render(&gpu, &cam, &options(w.background)).expect("render");
        let grads = GpuGradients::new(&ctx, &gpu).expect("gradients");
        r.backward_host(&gpu, &w.rgb, Some(&w.depth), Some(&w.alpha), &grads, &BackwardOptions { mode })
            .expect("backward");
        common::assert_validation_clean(&ctx);
        let got_scene = grads.download().expect("download");
        compared += fd::assert_gradients_match(&got_scene, &fd, &mut worst, &format!("{model:?}"));
        for (kind, e) in KINDS.iter().zip(worst) {
            eprintln!("{} backward: max relative error {kind}: {e:.1e}", model.name());
        }
    }
    eprintln!("finite differences skipped {skipped_total}, compared {compared}");
}

#[test]
fn surfels_refuse_fisheye_cameras() {
    let mut rng = common::Rng::for_test("camera_models_surfels");
    let mut g = Gen(&mut rng);
    let s = scene(&mut g, 3, 0, 0.5);
    let ctx = common::ctx();
    let mut r = renderer();
    let model = CameraModel::Fisheye { k: [0.0; 4] };
    let cam = camera(&mut g, model, 16, 16);
    let err = reference::render2dgs::project_surfels(&s, &cam, 0).unwrap_err().to_string();
    assert!(err.contains("fisheye"), "{err}");
    let gpu = GpuScene::upload_as(&ctx, &s, vksplat::scene::SplatKind::Surfel2d).expect("upload");
    let Err(err) = r.render(&gpu, &cam, &options([0.0; 3])) else { panic!("surfels rendered through a fisheye") };
    let err = err.to_string();
    assert!(err.contains("fisheye") && err.contains("orthographic"), "{err}");
    // Orthographic surfels render (tests/render2dgs.rs and tests/backward2dgs.rs check them).
    let cam = camera(&mut g, CameraModel::Orthographic, 16, 16);
    r.render(&gpu, &cam, &options([0.0; 3])).expect("orthographic surfels");
    drop(r); // fisheye_capture takes the shared renderer
             // Training surfels needs pinholes (the depth-normal loss unprojects through one).
    let mut dataset_err = None;
    let config = vksplat::train::TrainConfig::surfels();
    let dir = train_common::out_dir("surfel_fisheye");
    fisheye_capture(&dir, &s, model, 2);
    let dataset =
        vksplat::dataset::load_dataset(&dir, &vksplat::dataset::DatasetOptions { eval_every: 0, ..Default::default() })
            .expect("load");
    if let Err(e) = config.validate_for(&dataset) {
        dataset_err = Some(e.to_string());
    }
    let err = dataset_err.expect("2dgs training on fisheye views refused");
    assert!(err.contains("--mode 2dgs") && err.contains("fisheye"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
    common::assert_validation_clean(&ctx);
}

use common::train as train_common;

/// A synthetic COLMAP capture seen through one Kannala–Brandt camera: `views` renders of
/// `truth` (64×48, fx ≈ 137° equidistant field of view, from 0.3 units off the centre looking
/// outwards) written as PNGs, the camera as OPENCV_FISHEYE, the poses in images.txt and the
/// Gaussian centres as points3D.
fn fisheye_capture(dir: &std::path::Path, truth: &GaussianScene, model: CameraModel, views: usize) {
    let (w, h) = (64u32, 48u32);
    let f = w as f32 / 2.4;
    std::fs::create_dir_all(dir.join("sparse/0")).unwrap();
    std::fs::create_dir_all(dir.join("images")).unwrap();
    let ctx = common::ctx();
    let mut r = renderer();
    let gpu = GpuScene::upload(&ctx, truth).expect("upload");
    let k = model.distortion();
    let cameras = format!("1 OPENCV_FISHEYE {w} {h} {f} {f} 32 24 {} {} {} {}\n", k[0], k[1], k[2], k[3]);
    let mut images = String::new();
    for v in 0..views {
        let az = std::f32::consts::TAU * v as f32 / views as f32;
        let eye = Vec3::new(az.cos(), 0.3 * (v % 3) as f32 - 0.3, az.sin()) * 0.3;
        let cam = Camera::look_at(w, h, f, f, eye, eye * 2.0, Vec3::NEG_Y).with_model(model);
        let out = r.render(&gpu, &cam, &options([0.0; 3])).expect("render");
        let bytes: Vec<u8> = out.rgb.iter().map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8).collect();
        image::RgbImage::from_raw(w, h, bytes).unwrap().save(dir.join(format!("images/v{v:02}.png"))).unwrap();
        let m = cam.world_to_camera;
        let q = glam::Quat::from_mat4(&m);
        let t = m.w_axis;
        images.push_str(&format!(
            "{} {} {} {} {} {} {} {} 1 v{v:02}.png\n\n",
            v + 1,
            q.w,
            q.x,
            q.y,
            q.z,
            t.x,
            t.y,
            t.z
        ));
    }
    let mut points = String::new();
    for (i, m) in truth.means.iter().enumerate() {
        points.push_str(&format!("{} {} {} {} 128 128 128 0.5 1 0\n", i + 1, m[0], m[1], m[2]));
    }
    std::fs::write(dir.join("sparse/0/cameras.txt"), cameras).unwrap();
    std::fs::write(dir.join("sparse/0/images.txt"), images).unwrap();
    std::fs::write(dir.join("sparse/0/points3D.txt"), points).unwrap();
    common::assert_validation_clean(&ctx);
}

#[test]
fn a_fisheye_capture_trains_better_as_a_fisheye_and_keeps_its_model() {
    let mut rng = common::Rng::for_test("camera_models_train");
    let mut g = Gen(&mut rng);
    // Gaussians on a shell of radius 2..3 around the cameras, so the views are full of them
    // out to the edge of the fisheye's field.
    let mut truth = scene(&mut g, 600, 0, 1.0);
    for m in &mut truth.means {
        let d = Vec3::from_array(*m).normalize_or(Vec3::X);
        *m = (d * g.range(2.0, 3.0)).to_array();
    }
    let model = CameraModel::Fisheye { k: [0.05, -0.01, 0.0, 0.0] };
    let dir = train_common::out_dir("fisheye_capture");
    fisheye_capture(&dir, &truth, model, 16);
    let dataset = vksplat::dataset::load_dataset(&dir, &vksplat::dataset::DatasetOptions::default()).expect("load");
    assert!(dataset.cameras.iter().all(|v| v.camera.model == model));
    let config = vksplat::train::TrainConfig { iterations: 300, densify_every: 0, seed: 5, ..Default::default() };
    let ctx = common::ctx();
    let run = |dataset: &vksplat::dataset::Dataset, name: &str| {
        let out = train_common::out_dir(name);
        let mut rec = train_common::Record::default();
        let summary =
            vksplat::train::train(&ctx, dataset, &out, &config, None, &Default::default(), &mut rec).expect("train");
        (summary.eval.expect("held-out views").mean_psnr(), out)
    };
    let (psnr, out) = run(&dataset, "fisheye_run");
    // The same photographs taken for pinhole ones: the model is what fits them.
    let mut as_pinhole = dataset.clone();
    for v in &mut as_pinhole.cameras {
        v.camera.model = CameraModel::Pinhole;
    }
    let (psnr_pinhole, out_pinhole) = run(&as_pinhole, "pinhole_run");
    eprintln!("fisheye capture: held-out PSNR {psnr:.2} dB as a fisheye, {psnr_pinhole:.2} dB as a pinhole");
    assert!(psnr > psnr_pinhole + 3.0, "fisheye {psnr} vs pinhole {psnr_pinhole}");
    // cameras.json keeps the model, and `render --camera` of it is the library's render.
    let cams = vksplat::io::load_cameras_json(out.join("cameras.json")).expect("cameras.json");
    assert!(cams.iter().all(|c| c.camera.model == model));
    let ply = out.join("point_cloud/iteration_300/point_cloud.ply");
    let exr = out.join("view0.exr");
    let cli = std::process::Command::new(env!("CARGO_BIN_EXE_vksplat"))
        .args(["--validation", "render", ply.to_str().unwrap(), "-o", exr.to_str().unwrap()])
        .args(["--camera", out.join("cameras.json").to_str().unwrap(), "--view", "0"])
        .output()
        .expect("run vksplat");
    assert!(cli.status.success(), "{}", String::from_utf8_lossy(&cli.stderr));
    let got = vksplat::io::load_exr(&exr).expect("exr");
    let trained = vksplat::io::load_ply(&ply).expect("ply").scene;
    let want =
        renderer().render(&GpuScene::upload(&ctx, &trained).expect("upload"), &cams[0].camera, &options([0.0; 3]));
    let want = want.expect("render");
    let red = got.channel("R").expect("R");
    let worst = red.iter().enumerate().map(|(i, v)| (v - want.rgb[3 * i]).abs()).fold(0.0f32, f32::max);
    assert!(worst <= 1e-6, "CLI render differs from the library's by {worst}");
    for d in [dir, out, out_pinhole] {
        let _ = std::fs::remove_dir_all(d);
    }
    common::assert_validation_clean(&ctx);
}

#[test]
fn cli_orbit_projections_render_what_the_library_renders() {
    let ply = std::path::Path::new(train_common::DATA).join("3dgs-ply-pc-short-truncated/pc_short.ply");
    let scene = vksplat::io::load_ply(&ply).expect("ply").scene;
    let dir = train_common::out_dir("orbit_projections");
    std::fs::create_dir_all(&dir).unwrap();
    let ctx = common::ctx();
    for (name, model, fov) in
        [("orthographic", CameraModel::Orthographic, 60.0f32), ("fisheye", CameraModel::Fisheye { k: [0.0; 4] }, 190.0)]
    {
        let exr = dir.join(format!("{name}.exr"));
        let fov_arg = fov.to_string();
        let cli = std::process::Command::new(env!("CARGO_BIN_EXE_vksplat"))
            .args(["--validation", "render", ply.to_str().unwrap(), "-o", exr.to_str().unwrap()])
            .args(["--width", "48", "--height", "36", "--projection", name, "--fov", &fov_arg])
            .output()
            .expect("run vksplat");
        assert!(cli.status.success(), "{name}: {}", String::from_utf8_lossy(&cli.stderr));
        let got = vksplat::io::load_exr(&exr).expect("exr");
        let cam = scene.framed_orbit_camera_with(48, 36, 30.0, 20.0, None, fov, model).expect("camera");
        let want = renderer().render(&GpuScene::upload(&ctx, &scene).expect("upload"), &cam, &options([0.0; 3]));
        let want = want.expect("render");
        let alpha = got.channel("A").expect("A");
        assert!(alpha.iter().any(|&a| a > 0.5), "{name}: nothing drawn");
        let worst = alpha.iter().zip(&want.alpha).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(worst <= 1e-6, "{name}: CLI alpha differs from the library's by {worst}");
    }
    // A field of view the projection cannot have is a clear error.
    let cli = std::process::Command::new(env!("CARGO_BIN_EXE_vksplat"))
        .args(["render", ply.to_str().unwrap(), "-o", dir.join("x.exr").to_str().unwrap()])
        .args(["--projection", "orthographic", "--fov", "200"])
        .output()
        .expect("run vksplat");
    let err = String::from_utf8_lossy(&cli.stderr);
    assert_eq!(cli.status.code(), Some(1), "{err}");
    assert!(err.contains("field of view 200"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
