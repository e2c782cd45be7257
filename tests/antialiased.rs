//! Antialiased mode (Mip-Splatting's 2D filter, gsplat's `rasterize_mode="antialiased"`,
//! `RenderOptions::antialiased`): each Gaussian's opacity times
//! `sqrt(det(Σ₂ᴅ) / det(Σ₂ᴅ + 0.3·I))`.
//!
//! - The GPU projection's opacities and the rendered images against the f64 reference in that
//!   mode (`ReferenceOptions::antialiased`) on random scenes with sub-pixel, ordinary and flat
//!   Gaussians, 0 and 1 Gaussians included, outputs poisoned.
//! - The backward against f64 central finite differences of the antialiased reference, every
//!   parameter kind, every accumulation mode, both blend workgroup shapes (as tests/backward.rs,
//!   whose module docs explain the skipped steps and the error measure).
//! - Zoomed out, what the mode is for: a cloud of Gaussians a fraction of a pixel wide, rendered
//!   small, against the same cloud rendered 8× larger and box-filtered down (where the 0.3 px²
//!   dilation is negligible): the plain mode's dilation inflates every Gaussian and the image
//!   comes out far too bright; the antialiased one stays close.
//! - Mip-Splatting's 3D filter (a `filter_3d` attribute, PLY `filter_3D`): the same forward and
//!   finite-difference checks on scenes that carry one, its PLY round trip, and that
//!   `train --antialiased` computes and saves it.
//! - Errors: surfels and `--mode 2dgs` refuse the mode; a checkpoint resumes only in its mode.

mod common;

use common::fd::{self, signature_of, Difference, PixelWeights, KINDS};
use common::{renderer, Gen};

use vksplat::camera::Camera;
use vksplat::reference::{self, ReferenceOptions};
use vksplat::render::{BackwardMode, BackwardOptions, GpuGradients, GpuScene, RenderOptions, Renderer};
use vksplat::scene::{sh_coeffs, GaussianScene, SplatKind};

fn options(background: [f32; 3], antialiased: bool) -> RenderOptions {
    RenderOptions { background, active_sh_degree: None, poison: true, antialiased }
}

/// Gaussians in front of the camera: a third ordinary (scales 0.05..0.3), a third sub-pixel
/// (0.003..0.02, where the compensation is far below 1), a third flat (one axis 100× thinner).
fn scene(g: &mut Gen, n: usize, degree: u32) -> GaussianScene {
    let mut s = GaussianScene { sh_degree: degree, ..GaussianScene::default() };
    let k = sh_coeffs(degree);
    for i in 0..n {
        s.means.push([0; 3].map(|_| g.range(-0.9, 0.9)));
        let (lo, hi) = if i % 3 == 1 { (0.003f32, 0.02f32) } else { (0.05, 0.3) };
        let mut ls = [0; 3].map(|_| g.range(lo.ln(), hi.ln()));
        if i % 3 == 2 {
            ls[g.below(3) as usize] -= 100f32.ln();
        }
        s.log_scales.push(ls);
        s.quats.push([0; 4].map(|_| g.range(-1.0, 1.0)));
        let o = g.range(0.2, 0.95);
        s.opacity_logits.push((o / (1.0 - o)).ln());
        s.sh.extend((0..3 * k).map(|j| if j < 3 { g.range(-1.2, 1.2) } else { g.range(-0.3, 0.3) }));
    }
    s
}

/// `s` with a 3D filter of standard deviation 0..`max` per Gaussian (some exactly 0).
fn with_filter(g: &mut Gen, mut s: GaussianScene, max: f32) -> GaussianScene {
    let values = (0..s.len()).map(|i| if i % 4 == 3 { 0.0 } else { g.range(0.0, max) }).collect();
    s.add_attribute(vksplat::attributes::AttributeSpec::filter_3d(), values).expect("filter attribute");
    s
}

fn render_gpu(
    r: &mut Renderer,
    s: &GaussianScene,
    cam: &Camera,
    bg: [f32; 3],
    aa: bool,
) -> vksplat::render::RenderOutputs {
    let ctx = common::ctx();
    let gpu = GpuScene::upload(&ctx, s).expect("upload");
    let out = r.render(&gpu, cam, &options(bg, aa)).expect("render");
    common::assert_validation_clean(&ctx);
    out
}

#[test]
fn projection_and_image_match_the_reference() {
    let mut rng = common::Rng::for_test("antialiased_forward");
    let mut g = Gen(&mut rng);
    let mut r = renderer();
    let aa = ReferenceOptions::antialiased();
    let mut compared = 0usize;
    let mut worst_opacity = 0.0f64;
    let mut smallest_factor = 1.0f64;
    let cases = [
        (0usize, 17u32, 9u32, false),
        (1, 33, 20, false),
        (7, 48, 31, false),
        (60, 64, 48, false),
        (300, 97, 61, false),
    ];
    let filtered = [(0usize, 16u32, 16u32, true), (1, 20, 12, true), (80, 64, 48, true)];
    for &(n, width, height, filter) in cases.iter().chain(&filtered) {
        let s = scene(&mut g, n, 2);
        let s = if filter { with_filter(&mut g, s, 0.05) } else { s };
        let cam = common::orbit_camera(&mut g, width, height);
        let bg = [g.unit(), g.unit(), g.unit()];
        let out = render_gpu(&mut r, &s, &cam, bg, true);
        let gpu = r.download_projection().expect("projection");
        let projected = reference::project_with(&s, &cam, 2, &aa).expect("reference projection");
        let plain = reference::project(&s, &cam, 2).expect("reference projection");
        assert_eq!(gpu.opacities.len(), n);
        for (i, p) in projected.iter().enumerate() {
            assert_eq!(gpu.tiles_touched[i] > 0, p.visible, "Gaussian {i}: visibility");
            if !p.visible {
                continue;
            }
            let got = f64::from(gpu.opacities[i]);
            assert!(got.is_finite(), "Gaussian {i}: opacity {got}");
            // The compensation only lowers the opacity, and is the reference's.
            assert!(p.opacity <= plain[i].opacity, "Gaussian {i}");
            smallest_factor = smallest_factor.min(p.opacity / plain[i].opacity);
            let err = (got - p.opacity).abs();
            worst_opacity = worst_opacity.max(err);
            assert!(err <= 2e-6 + 1e-5 * p.opacity, "Gaussian {i}: opacity gpu {got} reference {}", p.opacity);
        }
        // Blend the GPU's own projection with the reference (the blend is unchanged by the mode)
        // and compare the end-to-end image with the reference render, off knife edges.
        let image = reference::render_with(&s, &cam, bg.map(f64::from), 2, &aa).expect("reference render");
        let edges = common::knife_edges(&projected, width, height, 1e-4);
        for (px, &edge) in edges.iter().enumerate() {
            for c in 0..3 {
                let got = out.rgb[3 * px + c];
                assert!(got.is_finite(), "pixel {px}: rgb {got}");
                if !edge {
                    let want = image.rgb[px][c];
                    assert!(
                        (f64::from(got) - want).abs() <= 1e-4,
                        "pixel {px} channel {c}: gpu {got} reference {want}"
                    );
                }
            }
            if !edge {
                assert!((f64::from(out.alpha[px]) - image.alpha[px]).abs() <= 1e-4, "pixel {px}: alpha");
                compared += 1;
            }
        }
    }
    assert!(smallest_factor < 0.2, "the scenes should hold Gaussians the compensation dims ({smallest_factor})");
    eprintln!(
        "antialiased forward: opacity max abs error {worst_opacity:.1e}, smallest compensation {smallest_factor:.3}, {compared} pixels compared"
    );
}

fn loss(s: &GaussianScene, cam: &Camera, w: &PixelWeights) -> f64 {
    w.loss(s, cam, &ReferenceOptions::antialiased())
}

fn signature(s: &GaussianScene, cam: &Camera) -> Vec<u64> {
    signature_of(&reference::project_with(s, cam, 3, &ReferenceOptions::antialiased()).expect("project"), cam)
}

#[test]
fn gradients_match_finite_differences() {
    let mut rng = common::Rng::for_test("antialiased_fd");
    let ctx = common::ctx();
    let modes: Vec<BackwardMode> = if ctx.info().float32_atomic_add {
        vec![BackwardMode::FloatAtomic, BackwardMode::CasLoop, BackwardMode::Deterministic]
    } else {
        vec![BackwardMode::CasLoop, BackwardMode::Deterministic]
    };
    let mut worst = [0.0f64; 6];
    let (mut skipped_total, mut compared) = (0usize, 0usize);
    let mut r = renderer();
    for &(n, width, height, filter) in &[(3usize, 32u32, 24u32, false), (12, 40, 30, false), (8, 32, 24, true)] {
        // A scene clear of the blend thresholds (tests/backward.rs's make_case).
        let (s, cam, w) = {
            let mut g = Gen(&mut rng);
            let mut found = None;
            for _ in 0..50 {
                let cam = common::orbit_camera(&mut g, width, height);
                let s = scene(&mut g, n, 3);
                let s = if filter { with_filter(&mut g, s, 0.05) } else { s };
                let projected =
                    reference::project_with(&s, &cam, 3, &ReferenceOptions::antialiased()).expect("project");
                if !projected.iter().any(|p| p.visible)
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
        for shape in [None, Some(256)] {
            r.set_blend_backward_workgroup(shape).expect("backward pipelines");
            for &mode in &modes {
                let gpu = GpuScene::upload(&ctx, &s).expect("upload");
                r.render(&gpu, &cam, &options(w.background, true)).expect("render");
                let grads = GpuGradients::new(&ctx, &gpu).expect("gradients");
                r.backward_host(&gpu, &w.rgb, Some(&w.depth), Some(&w.alpha), &grads, &BackwardOptions { mode })
                    .expect("backward");
                common::assert_validation_clean(&ctx);
                let got_scene = grads.download().expect("download");
                let what = format!("{mode:?} workgroup {shape:?} n={n} filter {filter}");
                compared += fd::assert_gradients_match(&got_scene, &fd, &mut worst, &what);
            }
        }
        r.set_blend_backward_workgroup(None).expect("backward pipelines");
    }
    for (kind, e) in KINDS.iter().zip(worst) {
        eprintln!("antialiased backward: max relative error {kind}: {e:.1e}");
    }
    eprintln!("finite differences skipped {skipped_total}, compared {compared}");
}

/// Box-filters an interleaved RGB image by `f` in each direction.
fn downsample(rgb: &[f32], width: u32, height: u32, f: u32) -> Vec<f64> {
    let (w, h) = (width / f, height / f);
    let mut out = vec![0.0f64; (3 * w * h) as usize];
    for y in 0..height {
        for x in 0..width {
            let o = (3 * ((y / f) * w + x / f)) as usize;
            let i = (3 * (y * width + x)) as usize;
            for c in 0..3 {
                out[o + c] += f64::from(rgb[i + c]) / f64::from(f * f);
            }
        }
    }
    out
}

#[test]
fn zoomed_out_renders_match_a_supersampled_render() {
    let mut rng = common::Rng::for_test("antialiased_zoom");
    let mut g = Gen(&mut rng);
    // 4,000 isotropic Gaussians of σ 0.007 in a unit ball, seen from 6 units away at 96×72
    // (fx ≈ 209 px): σ ≈ 0.24 px, σ² ≈ 0.06 px² against the 0.3 px² dilation, which inflates
    // each one's footprint (and energy) about 5.8×; 8× larger σ ≈ 1.95 px and the dilation adds
    // about 7.5%, the reference the small renders are held to after an 8×8 box filter.
    let n = 4000;
    let mut s = GaussianScene { sh_degree: 0, ..GaussianScene::default() };
    while s.len() < n {
        let p = [0; 3].map(|_| g.range(-1.0, 1.0));
        if p.iter().map(|v| v * v).sum::<f32>() > 1.0 {
            continue;
        }
        s.means.push(p);
        s.log_scales.push([0.007f32.ln(); 3]);
        s.quats.push([1.0, 0.0, 0.0, 0.0]);
        s.opacity_logits.push(2.0);
        s.sh.extend([g.range(0.0, 1.5), g.range(0.0, 1.5), g.range(0.0, 1.5)]);
    }
    let (w, h, f) = (96u32, 72u32, 8u32);
    let eye = glam::Vec3::new(0.3, -0.4, -6.0);
    let cam_at = |w: u32, h: u32| {
        let fx = Camera::focal_from_fov(0.45, w);
        Camera::look_at(w, h, fx, fx, eye, glam::Vec3::ZERO, glam::Vec3::NEG_Y)
    };
    let mut r = renderer();
    let truth = {
        let big = render_gpu(&mut r, &s, &cam_at(w * f, h * f), [0.0; 3], false);
        downsample(&big.rgb, w * f, h * f, f)
    };
    let mean_error = |out: &vksplat::render::RenderOutputs| -> f64 {
        out.rgb.iter().zip(&truth).map(|(&a, &b)| (f64::from(a) - b).abs()).sum::<f64>() / truth.len() as f64
    };
    let brightness = |v: &mut dyn Iterator<Item = f64>| v.sum::<f64>() / truth.len() as f64;
    let plain = render_gpu(&mut r, &s, &cam_at(w, h), [0.0; 3], false);
    let aa = render_gpu(&mut r, &s, &cam_at(w, h), [0.0; 3], true);
    let (e_plain, e_aa) = (mean_error(&plain), mean_error(&aa));
    let b_truth = brightness(&mut truth.iter().copied());
    let b_plain = brightness(&mut plain.rgb.iter().map(|&v| f64::from(v)));
    let b_aa = brightness(&mut aa.rgb.iter().map(|&v| f64::from(v)));
    eprintln!(
        "zoomed out ({w}×{h}, {n} Gaussians of σ ≈ 0.24 px): mean |error| vs the 8× supersampled render: plain {e_plain:.4}, antialiased {e_aa:.4}; mean brightness truth {b_truth:.4}, plain {b_plain:.4}, antialiased {b_aa:.4}"
    );
    if std::env::var_os("VKSPLAT_TEST_WRITE_IMAGES").is_some() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("target/antialiased");
        std::fs::create_dir_all(&dir).expect("folder");
        let truth32: Vec<f32> = truth.iter().map(|&v| v as f32).collect();
        vksplat::io::save_png_rgb(dir.join("supersampled.png"), w, h, &truth32).expect("png");
        vksplat::io::save_png_rgb(dir.join("plain.png"), w, h, &plain.rgb).expect("png");
        vksplat::io::save_png_rgb(dir.join("antialiased.png"), w, h, &aa.rgb).expect("png");
    }
    assert!(b_plain > 1.5 * b_truth, "the plain mode should over-brighten sub-pixel Gaussians");
    assert!((b_aa - b_truth).abs() < 0.25 * b_truth, "antialiased brightness {b_aa} vs {b_truth}");
    assert!(e_aa < 0.5 * e_plain, "antialiased error {e_aa} should be well below the plain {e_plain}");
}

#[test]
fn surfels_and_2dgs_training_refuse_the_mode() {
    let ctx = common::ctx();
    let mut g_rng = common::Rng::for_test("antialiased_errors");
    let mut g = Gen(&mut g_rng);
    let s = scene(&mut g, 5, 0);
    let cam = common::orbit_camera(&mut g, 16, 16);
    let gpu = GpuScene::upload_as(&ctx, &s, SplatKind::Surfel2d).expect("upload");
    let mut r = renderer();
    let err = r.render(&gpu, &cam, &options([0.0; 3], true)).expect_err("surfels in antialiased mode");
    assert!(err.to_string().contains("antialiased"), "{err}");
    assert!(reference::render2dgs::project_surfels_with(&s, &cam, 0, &ReferenceOptions::antialiased()).is_err());
    let config = vksplat::train::TrainConfig { antialiased: true, ..vksplat::train::TrainConfig::surfels() };
    let err = config.validate().expect_err("2dgs training in antialiased mode");
    assert!(err.to_string().contains("--antialiased"), "{err}");
    common::assert_validation_clean(&ctx);
}

fn vksplat(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_vksplat")).arg("--validation").args(args).output().expect("run")
}

/// `train --antialiased` trains and records the mode in its checkpoint (a resume in the other
/// mode is refused before any work), `render --antialiased` of its PLY differs from a plain
/// render of it, and `eval --antialiased` scores it.
#[test]
fn cli_trains_renders_and_resumes_in_the_mode() {
    let data = format!("{}/nerf-synthetic-lego-subset", common::train::DATA);
    let out = common::train::out_dir("cli");
    let out_s = out.to_str().expect("utf-8 path");
    let train = |extra: &[&str]| {
        let mut args = vec!["train", &data, "-o", out_s, "--downscale", "8", "--init-points", "2000"];
        args.extend_from_slice(extra);
        vksplat(&args)
    };
    let first = train(&["--iters", "6", "--antialiased", "--seed", "3"]);
    assert!(first.status.success(), "{}", String::from_utf8_lossy(&first.stderr));
    let ckpt = out.join("ckpt");
    let ckpt_s = ckpt.to_str().expect("utf-8 path");
    let wrong = train(&["--iters", "8", "--resume", ckpt_s]);
    assert_eq!(wrong.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&wrong.stderr);
    assert!(stderr.contains("resume it with --antialiased"), "{stderr}");
    let again = train(&["--iters", "8", "--resume", ckpt_s, "--antialiased"]);
    assert!(again.status.success(), "{}", String::from_utf8_lossy(&again.stderr));

    let ply = out.join("point_cloud/iteration_8/point_cloud.ply");
    let ply_s = ply.to_str().expect("utf-8 path");
    let cams = out.join("cameras.json");
    let render = |name: &str, extra: &[&str]| {
        let path = out.join(name);
        let mut args =
            vec!["render", ply_s, "-o", path.to_str().expect("path"), "--camera", cams.to_str().expect("path")];
        args.extend_from_slice(extra);
        let o = vksplat(&args);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        vksplat::io::load_exr(&path).expect("exr")
    };
    let plain = render("plain.exr", &[]);
    let aa = render("aa.exr", &["--antialiased"]);
    assert_ne!(plain.channels[0].1, aa.channels[0].1, "the mode changes the image");
    // The saved PLY carries the 3D filter the run computed (positive: every centre is in front of
    // some training camera or takes the largest distance seen).
    let loaded = vksplat::io::load_ply(&ply).expect("trained PLY");
    let filter = loaded.scene.attribute(vksplat::attributes::FILTER_3D).expect("filter_3D in the PLY");
    assert!(filter.iter().all(|&f| f.is_finite() && f > 0.0), "filter values");
    let eval = vksplat(&["eval", out_s, &data, "--downscale", "8", "--antialiased"]);
    assert!(eval.status.success(), "{}", String::from_utf8_lossy(&eval.stderr));
    assert!(String::from_utf8_lossy(&eval.stdout).contains("psnr"), "{}", String::from_utf8_lossy(&eval.stdout));
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn filter_3d_survives_a_ply_round_trip() {
    let mut rng = common::Rng::for_test("antialiased_ply");
    let mut g = Gen(&mut rng);
    let s = scene(&mut g, 9, 1);
    let s = with_filter(&mut g, s, 0.1);
    let path = common::train::out_dir("ply").with_extension("ply");
    vksplat::io::save_ply(&path, &s, None).expect("save");
    let text = std::fs::read(&path).expect("read");
    let header = String::from_utf8_lossy(&text[..text.windows(10).position(|w| w == b"end_header").expect("header")]);
    assert!(header.contains("property float filter_3D"), "{header}");
    let back = vksplat::io::load_ply(&path).expect("load").scene;
    assert_eq!(back.attribute(vksplat::attributes::FILTER_3D), s.attribute(vksplat::attributes::FILTER_3D));
    let _ = std::fs::remove_file(&path);
}

/// Folding the 3D filter into the scales and opacities (what `convert` writes to SPZ and .splat)
/// renders what the filter renders.
#[test]
fn baked_filter_renders_the_same() {
    let mut rng = common::Rng::for_test("antialiased_bake");
    let mut g = Gen(&mut rng);
    let s = scene(&mut g, 40, 1);
    let s = with_filter(&mut g, s, 0.05);
    let baked = s.baked_filter_3d().expect("a filter to bake");
    assert!(baked.attribute(vksplat::attributes::FILTER_3D).is_none());
    assert!(scene(&mut g, 3, 0).baked_filter_3d().is_none());
    let cam = common::orbit_camera(&mut g, 48, 36);
    let mut r = renderer();
    let a = render_gpu(&mut r, &s, &cam, [0.1, 0.2, 0.3], false);
    let b = render_gpu(&mut r, &baked, &cam, [0.1, 0.2, 0.3], false);
    let worst = a.rgb.iter().zip(&b.rgb).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
    eprintln!("baked 3D filter: max |rgb difference| {worst:.1e}");
    assert!(worst <= 1e-4, "baked vs filtered render: {worst}");
}
