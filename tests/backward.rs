//! The GPU 3DGS backward (`Renderer::backward`) against f64 central finite differences of the
//! reference forward (`reference::render`), for every parameter kind, in every accumulation
//! mode (float atomics, CAS loop, deterministic), plus bit-identity of the deterministic mode.
//!
//! The loss is `L = Σ w·rgb + Σ v·depth + Σ u·alpha` with random per-pixel weights (so
//! dL/drgb = w, dL/ddepth = v, dL/dalpha = u), over a random background. The forward is only
//! piecewise smooth (α < 1/255 skips, the T < 1e-4 stop, tile rectangles, depth order, SH
//! clamps), so a finite difference is used only where neither of its two evaluations changes
//! any of those discrete decisions: [`signature`] records them all (per pixel the sequence of
//! (Gaussian, skipped / blended / stopped), per Gaussian visibility, tile rectangle and clamp
//! mask, and the depth order), and a parameter whose ± step changes the signature is skipped
//! (counted and printed; steps are small, so few are). Scenes where the GPU's f32 blend could
//! branch differently from the f64 reference (a pixel within 1e-4 relative of a blend threshold)
//! are regenerated. Errors are relative, `|gpu − fd| / max(|fd|, TINY · largest of the kind)`,
//! and must stay ≤ 1e-3.

mod common;

use common::fd::{self, gpu_values, scene_bits, signature, signature_of, slots, Difference, KINDS};
use common::{renderer, Gen};

use glam::Vec3;
use vksplat::camera::Camera;
use vksplat::reference;
use vksplat::render::{BackwardMode, BackwardOptions, GpuGradients, GpuScene, RenderOptions, Renderer};
use vksplat::scene::{sh_coeffs, GaussianScene};

/// The blend backward's workgroup shapes checked on every device: the device's default (on
/// lavapipe a subgroup or 8 invocations with many pixels each) and the GPU's (256 invocations,
/// one pixel each, several subgroups per tile).
const SHAPES: [Option<u32>; 2] = [None, Some(256)];

fn set_shape(r: &mut Renderer, shape: Option<u32>) {
    r.set_blend_backward_workgroup(shape).expect("backward pipelines");
}

fn camera(g: &mut Gen, width: u32, height: u32) -> Camera {
    common::orbit_camera(g, width, height)
}

/// Well-behaved Gaussians: in front of the camera, opacity in [0.1, 0.9], scales 0.08..0.4.
fn scene(g: &mut Gen, n: usize, degree: u32) -> GaussianScene {
    let mut s = GaussianScene { sh_degree: degree, ..GaussianScene::default() };
    let k = sh_coeffs(degree);
    for _ in 0..n {
        s.means.push([0; 3].map(|_| g.range(-0.9, 0.9)));
        s.log_scales.push([0; 3].map(|_| g.range(0.08f32.ln(), 0.4f32.ln())));
        s.quats.push([0; 4].map(|_| g.range(-1.0, 1.0)));
        let o = g.range(0.1, 0.9);
        s.opacity_logits.push((o / (1.0 - o)).ln());
        s.sh.extend((0..3 * k).map(|j| if j < 3 { g.range(-1.2, 1.2) } else { g.range(-0.3, 0.3) }));
    }
    s
}

struct Weights {
    rgb: Vec<f32>,
    depth: Vec<f32>,
    alpha: Vec<f32>,
    background: [f32; 3],
    /// Whether the depth / alpha terms are in the loss (and their gradients given).
    use_depth: bool,
    use_alpha: bool,
}

fn loss(scene: &GaussianScene, cam: &Camera, w: &Weights) -> f64 {
    let bg = w.background.map(f64::from);
    let img = reference::render(scene, cam, bg, 3).expect("render");
    let mut l = 0.0;
    for (i, px) in img.rgb.iter().enumerate() {
        for (c, v) in px.iter().enumerate() {
            l += f64::from(w.rgb[3 * i + c]) * v;
        }
        if w.use_depth {
            l += f64::from(w.depth[i]) * img.depth[i];
        }
        if w.use_alpha {
            l += f64::from(w.alpha[i]) * img.alpha[i];
        }
    }
    l
}

/// A gradient is "tiny" below this fraction of the largest of its kind (over the scene); the
/// relative error of a tiny one is measured against this floor instead of itself (f32
/// accumulation over pixels leaves an absolute error of ~1e-6 of the largest gradient, which
/// is no relative error at all for a gradient 1e-4 of the largest).
const TINY: f64 = 1e-2;

/// Finite differences of [`loss`] over every parameter (common::fd), skipped where a step
/// changes a pixel's decisions ([`signature`]).
fn finite_differences(scene: &GaussianScene, cam: &Camera, w: &Weights) -> (Vec<Vec<Option<f64>>>, usize) {
    let base_sig = signature(scene, cam);
    fd::finite_differences(scene, Difference::Central, |s| loss(s, cam, w), |s| signature(s, cam) == base_sig)
}

/// A scene whose f64 reference blend stays clear of every threshold (see the module docs), its
/// camera and loss weights.
fn make_case(rng: &mut common::Rng, n: usize, width: u32, height: u32) -> (GaussianScene, Camera, Weights) {
    let mut g = Gen(rng);
    for _ in 0..50 {
        let cam = camera(&mut g, width, height);
        let s = scene(&mut g, n, 3);
        let projected = reference::project(&s, &cam, 3).expect("project");
        if projected.iter().filter(|p| p.visible).count() == 0 {
            continue;
        }
        if common::knife_edges(&projected, width, height, 1e-4).iter().any(|&e| e) {
            continue;
        }
        let p = (width * height) as usize;
        let w = Weights {
            rgb: (0..3 * p).map(|_| g.range(-1.0, 1.0)).collect(),
            depth: (0..p).map(|_| g.range(-0.2, 0.2)).collect(),
            alpha: (0..p).map(|_| g.range(-1.0, 1.0)).collect(),
            background: [g.range(0.0, 1.0), g.range(0.0, 1.0), g.range(0.0, 1.0)],
            use_depth: true,
            use_alpha: true,
        };
        return (s, cam, w);
    }
    panic!("no scene clear of the blend thresholds in 50 tries");
}

fn run_backward(
    r: &mut Renderer,
    scene: &GaussianScene,
    cam: &Camera,
    w: &Weights,
    mode: BackwardMode,
) -> (GaussianScene, GpuGradients) {
    let ctx = common::ctx();
    let gpu = GpuScene::upload(&ctx, scene).expect("upload");
    let options = RenderOptions { background: w.background, active_sh_degree: None, poison: true, antialiased: false };
    r.render(&gpu, cam, &options).expect("render");
    let grads = GpuGradients::new(&ctx, &gpu).expect("gradient buffers");
    let depth = w.use_depth.then_some(w.depth.as_slice());
    let alpha = w.use_alpha.then_some(w.alpha.as_slice());
    r.backward_host(&gpu, &w.rgb, depth, alpha, &grads, &BackwardOptions { mode }).expect("backward");
    common::assert_validation_clean(&ctx);
    (grads.download().expect("download"), grads)
}

#[test]
fn gradients_match_finite_differences() {
    let mut rng = common::Rng::for_test("backward_fd");
    let ctx = common::ctx();
    let mut worst = [0.0f64; 6];
    let mut worst_at: [String; 6] = Default::default();
    let mut total_skipped = 0;
    let mut total = 0;
    let modes: Vec<BackwardMode> = if ctx.info().float32_atomic_add {
        vec![BackwardMode::FloatAtomic, BackwardMode::CasLoop, BackwardMode::Deterministic]
    } else {
        vec![BackwardMode::CasLoop, BackwardMode::Deterministic]
    };
    // (Gaussians, width, height, depth term, alpha term)
    let cases = [
        (1usize, 32u32, 24u32, false, false),
        (4, 40, 30, true, false),
        (12, 40, 30, false, true),
        (20, 40, 30, true, true),
    ];
    for &(n, width, height, use_depth, use_alpha) in &cases {
        let (scene, cam, mut w) = make_case(&mut rng, n, width, height);
        (w.use_depth, w.use_alpha) = (use_depth, use_alpha);
        let (fd, skipped) = finite_differences(&scene, &cam, &w);
        total_skipped += skipped;
        let mut r = renderer();
        for (shape, &mode) in SHAPES.iter().flat_map(|s| modes.iter().map(move |m| (s, m))) {
            set_shape(&mut r, *shape);
            let (grads, _) = run_backward(&mut r, &scene, &cam, &w, mode);
            for kind in 0..KINDS.len() {
                let got = gpu_values(&grads, kind);
                let want = &fd[kind];
                assert_eq!(got.len(), want.len());
                let largest = want.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
                let tiny = TINY * largest;
                for (slot, (g, f)) in got.iter().zip(want).enumerate() {
                    let Some(f) = f else { continue };
                    total += 1;
                    let ctx = || {
                        format!(
                            "{mode:?} workgroup {shape:?} n={n} {} Gaussian {} slot {}: gpu {g:e} fd {f:e}",
                            KINDS[kind],
                            slot / slots(kind, 3),
                            slot % slots(kind, 3)
                        )
                    };
                    assert!(g.is_finite(), "{}", ctx());
                    let err = (g - f).abs() / f.abs().max(tiny).max(1e-30);
                    if err > worst[kind] {
                        worst[kind] = err;
                        worst_at[kind] = format!("{} (|fd| / largest {:.1e})", ctx(), f.abs() / largest);
                    }
                    assert!(err <= 1e-3, "relative error {err:e}: {}", ctx());
                }
            }
        }
        set_shape(&mut r, None);
    }
    for ((kind, e), at) in KINDS.iter().zip(worst).zip(&worst_at) {
        eprintln!("max relative error {kind}: {e:.1e} at {at}");
    }
    eprintln!("finite differences skipped (a step changed a discrete decision): {total_skipped}, compared {total}");
}

/// Gaussians beyond the 1.3·tan(half-FoV) clamp of the EWA Jacobian (large enough to reach
/// into the image) next to ordinary ones: the clamped branch of project_backward.
#[test]
fn clamped_jacobian_gradients_match_finite_differences() {
    let mut rng = common::Rng::for_test("backward_fd_clamped");
    let mut worst = [0.0f64; 6];
    let mut compared = 0;
    let mut tries = 0;
    while compared == 0 || tries < 3 {
        tries += 1;
        assert!(tries < 40, "no usable clamped scene");
        let (mut scene, cam, w) = make_case(&mut rng, 3, 40, 30);
        let mut g = Gen(&mut rng);
        let (tan_x, tan_y) = cam.tan_half_fov();
        let c2w = cam.world_to_camera.inverse();
        for k in 0..3 {
            let z = g.range(3.0, 5.0);
            let side = if g.unit() < 0.5 { -1.0 } else { 1.0 };
            let over = g.range(1.35, 1.6);
            let p = if k == 1 {
                Vec3::new(g.range(-0.3, 0.3) * tan_x * z, side * over * tan_y * z, z)
            } else {
                Vec3::new(side * over * tan_x * z, g.range(-0.3, 0.3) * tan_y * z, z)
            };
            scene.means.push(c2w.transform_point3(p).to_array());
            scene.log_scales.push([0; 3].map(|_| g.range(0.6f32.ln(), 1.0f32.ln())));
            scene.quats.push([0; 4].map(|_| g.range(-1.0, 1.0)));
            scene.opacity_logits.push(g.range(-1.0, 1.5));
            scene.sh.extend((0..48).map(|j| if j < 3 { g.range(-1.0, 1.0) } else { g.range(-0.3, 0.3) }));
        }
        let projected = reference::project(&scene, &cam, 3).expect("project");
        let visible_clamped = projected[3..].iter().filter(|p| p.visible).count();
        if visible_clamped == 0 || common::knife_edges(&projected, 40, 30, 1e-4).iter().any(|&e| e) {
            continue;
        }
        let (fd, _) = finite_differences(&scene, &cam, &w);
        let (grads, _) = run_backward(&mut renderer(), &scene, &cam, &w, BackwardMode::Auto);
        for kind in 0..KINDS.len() {
            let got = gpu_values(&grads, kind);
            let largest = fd[kind].iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
            for (slot, (gv, f)) in got.iter().zip(&fd[kind]).enumerate() {
                let Some(f) = f else { continue };
                let err = (gv - f).abs() / f.abs().max(TINY * largest).max(1e-30);
                worst[kind] = worst[kind].max(err);
                assert!(
                    err <= 1e-3,
                    "{} slot {slot}: gpu {gv:e} fd {f:e} (relative error {err:e}, largest of the kind {largest:e})",
                    KINDS[kind]
                );
                compared += usize::from(slot / slots(kind, 3) >= 3);
            }
        }
    }
    for (kind, e) in KINDS.iter().zip(worst) {
        eprintln!("clamped scenes: max relative error {kind}: {e:e}");
    }
}

/// Deterministic mode gives the same bits on every run (a scene with many overlapping
/// Gaussians, so atomics would add in varying orders), and agrees with the atomic modes.
#[test]
fn deterministic_mode_is_bit_identical() {
    let mut rng = common::Rng::for_test("backward_deterministic");
    let mut g = Gen(&mut rng);
    let (width, height) = (96, 64);
    let cam = camera(&mut g, width, height);
    let scene = scene(&mut g, 400, 3);
    let p = (width * height) as usize;
    let w = Weights {
        rgb: (0..3 * p).map(|_| g.range(-1.0, 1.0)).collect(),
        depth: (0..p).map(|_| g.range(-0.2, 0.2)).collect(),
        alpha: (0..p).map(|_| g.range(-1.0, 1.0)).collect(),
        background: [0.3, 0.6, 0.9],
        use_depth: true,
        use_alpha: true,
    };
    let mut r = renderer();
    let compare = |what: &str, a: &[u32], d: &[u32]| {
        let (mut differ, mut worst) = (0, 0.0f64);
        let largest = d.iter().map(|&b| f64::from(f32::from_bits(b)).abs()).fold(0.0, f64::max);
        for (x, y) in a.iter().zip(d) {
            let (x, y) = (f64::from(f32::from_bits(*x)), f64::from(f32::from_bits(*y)));
            differ += usize::from(x != y);
            worst = worst.max((x - y).abs() / largest);
        }
        eprintln!("{what}: {differ} of {} values differ, max difference {worst:e} of the largest", a.len());
        assert!(worst < 1e-5, "{what}: gradients disagree: {worst:e}");
    };
    let mut per_shape = Vec::new();
    for shape in SHAPES {
        set_shape(&mut r, shape);
        let (first, _) = run_backward(&mut r, &scene, &cam, &w, BackwardMode::Deterministic);
        let screen_first = r.download_screen_gradients().expect("screen gradients");
        for run in 1..4 {
            let (again, _) = run_backward(&mut r, &scene, &cam, &w, BackwardMode::Deterministic);
            assert!(
                scene_bits(&first) == scene_bits(&again),
                "workgroup {shape:?}: deterministic run {run} differs from run 0"
            );
            let screen = r.download_screen_gradients().expect("screen gradients");
            assert!(
                screen.iter().flatten().map(|v| v.to_bits()).eq(screen_first.iter().flatten().map(|v| v.to_bits())),
                "workgroup {shape:?}: deterministic screen gradients of run {run} differ"
            );
        }
        let (atomic, _) = run_backward(&mut r, &scene, &cam, &w, BackwardMode::Auto);
        compare(&format!("workgroup {shape:?}: atomic vs deterministic"), &scene_bits(&atomic), &scene_bits(&first));
        per_shape.push(scene_bits(&first));
    }
    set_shape(&mut r, None);
    compare("deterministic, device shape vs 256 per tile", &per_shape[0], &per_shape[1]);
}

/// Densification accumulators: one backward adds ‖dL/dmean2d‖ (NDC units) and the absgrad
/// norm per visible Gaussian and counts it; a second adds again; culled Gaussians get nothing.
#[test]
fn accumulators_and_culled_gaussians() {
    let mut rng = common::Rng::for_test("backward_accumulators");
    let (mut scene, cam, w) = make_case(&mut rng, 8, 40, 30);
    // One behind the camera and one with a NaN: culled, so every gradient of theirs is 0.
    let behind = cam.world_to_camera.inverse().transform_point3(Vec3::new(0.0, 0.0, -2.0));
    for mean in [behind.to_array(), [f32::NAN, 0.0, 0.0]] {
        scene.means.push(mean);
        scene.log_scales.push([-1.0; 3]);
        scene.quats.push([1.0, 0.0, 0.0, 0.0]);
        scene.opacity_logits.push(0.0);
        scene.sh.extend(std::iter::repeat_n(0.1, 48));
    }
    let ctx = common::ctx();
    let gpu = GpuScene::upload(&ctx, &scene).expect("upload");
    let mut r = renderer();
    let options = RenderOptions { background: w.background, active_sh_degree: None, poison: true, antialiased: false };
    r.render(&gpu, &cam, &options).expect("render");
    let grads = GpuGradients::new(&ctx, &gpu).expect("gradients");
    let opts = BackwardOptions::default();
    for step in 1..=2u32 {
        r.backward_host(&gpu, &w.rgb, None, None, &grads, &opts).expect("backward");
        let screen = r.download_screen_gradients().expect("screen");
        let (acc, abs_acc, count) = grads.download_accumulators().expect("accumulators");
        let projection = r.download_projection().expect("projection");
        let g = grads.download().expect("gradients");
        for i in 0..scene.len() {
            if !projection.visible(i) {
                assert_eq!((acc[i], abs_acc[i], count[i]), (0.0, 0.0, 0), "culled Gaussian {i}");
                assert!(g.means[i].iter().chain(&g.log_scales[i]).chain(&g.quats[i]).all(|&v| v == 0.0));
                assert_eq!(g.opacity_logits[i], 0.0);
                assert!(g.sh[i * 48..(i + 1) * 48].iter().all(|&v| v == 0.0));
                continue;
            }
            assert_eq!(count[i], step, "Gaussian {i}");
            let s = screen[i];
            let norm = (f64::from(s[0]) * 20.0).hypot(f64::from(s[1]) * 15.0);
            let abs_norm = (f64::from(s[10]) * 20.0).hypot(f64::from(s[11]) * 15.0);
            assert!((f64::from(acc[i]) - f64::from(step) * norm).abs() <= 1e-5 * norm.max(1e-12) * 4.0, "{i}");
            assert!((f64::from(abs_acc[i]) - f64::from(step) * abs_norm).abs() <= 1e-5 * abs_norm.max(1e-12) * 4.0);
            assert!(abs_norm + 1e-12 >= norm, "absgrad is at least the gradient norm");
        }
    }
    grads.reset_accumulators().expect("reset");
    assert!(grads.download_accumulators().expect("acc").2.iter().all(|&c| c == 0));
    common::assert_validation_clean(&ctx);
}

/// No Gaussians, nothing visible, and misuse: errors, not panics.
#[test]
fn empty_frames_and_errors() {
    let ctx = common::ctx();
    let mut rng = common::Rng::for_test("backward_errors");
    let (scene, cam, w) = make_case(&mut rng, 2, 32, 24);
    let mut r = renderer();
    let gpu = GpuScene::upload(&ctx, &scene).expect("upload");
    let grads = GpuGradients::new(&ctx, &gpu).expect("gradients");
    let opts = BackwardOptions::default();
    // A projection-only call leaves no rendered frame.
    r.project(&gpu, &cam, &RenderOptions::default()).expect("project");
    assert!(r.backward_host(&gpu, &w.rgb, None, None, &grads, &opts).is_err());
    r.render(&gpu, &cam, &RenderOptions::default()).expect("render");
    assert!(r.backward_host(&gpu, &w.rgb[1..], None, None, &grads, &opts).is_err(), "short rgb");
    assert!(r.backward_host(&gpu, &w.rgb, Some(&w.depth[1..]), None, &grads, &opts).is_err(), "short depth");
    let other = GpuScene::upload(&ctx, &GaussianScene { sh_degree: 3, ..GaussianScene::default() }).expect("empty");
    assert!(r.backward_host(&other, &w.rgb, None, None, &grads, &opts).is_err(), "scene mismatch");
    // Empty scene and everything culled: zero gradients.
    for s in [GaussianScene { sh_degree: 3, ..GaussianScene::default() }, {
        let mut s = scene.clone();
        s.means.iter_mut().for_each(|m| *m = [f32::NAN; 3]);
        s
    }] {
        let gpu = GpuScene::upload(&ctx, &s).expect("upload");
        let grads = GpuGradients::new(&ctx, &gpu).expect("gradients");
        r.render(&gpu, &cam, &RenderOptions::default()).expect("render");
        for mode in [BackwardMode::Auto, BackwardMode::CasLoop, BackwardMode::Deterministic] {
            r.backward_host(&gpu, &w.rgb, Some(&w.depth), Some(&w.alpha), &grads, &BackwardOptions { mode })
                .expect("backward");
            let g = grads.download().expect("download");
            assert!(g.means.iter().flatten().chain(&g.sh).all(|&v| v == 0.0));
        }
    }
    common::assert_validation_clean(&ctx);
}

/// Stage check: the blend backward alone (the screen-space gradient records) against finite
/// differences of `reference::rasterize` over the GPU's own projection (mean2d, conic,
/// opacity, colour and depth of each record perturbed in f64).
#[test]
fn blend_backward_matches_rasterize_finite_differences() {
    let mut rng = common::Rng::for_test("backward_blend_stage");
    let (scene, cam, w) = make_case(&mut rng, 12, 40, 30);
    let mut r = renderer();
    let mut screens = Vec::new();
    for shape in SHAPES {
        set_shape(&mut r, shape);
        let (_, _) = run_backward(&mut r, &scene, &cam, &w, BackwardMode::Auto);
        screens.push((shape, r.download_screen_gradients().expect("screen gradients")));
    }
    set_shape(&mut r, None);
    let projected = reference::gaussians_from_gpu(&r.download_projection().expect("projection"));
    let bg = w.background.map(f64::from);
    let loss_of = |p: &[reference::ProjectedGaussian]| -> f64 {
        let img = reference::rasterize(p, cam.width, cam.height, bg, 16);
        let mut l = 0.0;
        for (i, px) in img.rgb.iter().enumerate() {
            for (c, v) in px.iter().enumerate() {
                l += f64::from(w.rgb[3 * i + c]) * v;
            }
            l += f64::from(w.depth[i]) * img.depth[i] + f64::from(w.alpha[i]) * img.alpha[i];
        }
        l
    };
    assert!(w.use_depth && w.use_alpha);
    let base_sig = signature_of(&projected, &cam);
    // (name, index in the screen record, accessor)
    type Field = fn(&mut reference::ProjectedGaussian) -> &mut f64;
    let fields: [(&str, usize, Field); 10] = [
        ("mean2d.x", 0, |p| &mut p.mean2d[0]),
        ("mean2d.y", 1, |p| &mut p.mean2d[1]),
        ("conic.a", 2, |p| &mut p.conic[0]),
        ("conic.b", 3, |p| &mut p.conic[1]),
        ("conic.c", 4, |p| &mut p.conic[2]),
        ("opacity", 5, |p| &mut p.opacity),
        ("r", 6, |p| &mut p.color[0]),
        ("g", 7, |p| &mut p.color[1]),
        ("b", 8, |p| &mut p.color[2]),
        ("depth", 9, |p| &mut p.depth),
    ];
    let mut worst = [0.0f64; 10];
    for (f, (name, q, field)) in fields.iter().enumerate() {
        let mut fd = vec![None; projected.len()];
        for i in (0..projected.len()).filter(|&i| projected[i].visible) {
            let mut plus = projected.clone();
            let mut minus = projected.clone();
            let h = 1e-6 * field(&mut plus[i]).abs().max(1.0);
            *field(&mut plus[i]) += h;
            *field(&mut minus[i]) -= h;
            if signature_of(&plus, &cam) != base_sig || signature_of(&minus, &cam) != base_sig {
                continue;
            }
            fd[i] = Some((loss_of(&plus) - loss_of(&minus)) / (2.0 * h));
        }
        let largest = fd.iter().flatten().fold(0.0f64, |m, v: &f64| m.max(v.abs()));
        for (shape, screen) in &screens {
            for (i, want) in fd.iter().enumerate() {
                let Some(want) = want else { continue };
                let got = f64::from(screen[i][*q]);
                let err = (got - want).abs() / want.abs().max(TINY * largest).max(1e-30);
                worst[f] = worst[f].max(err);
                assert!(
                    err <= 1e-3,
                    "workgroup {shape:?}: {name} of Gaussian {i}: gpu {got:e} fd {want:e} (relative error {err:e})"
                );
            }
        }
    }
    for ((name, _, _), e) in fields.iter().zip(worst) {
        eprintln!("blend stage: max relative error {name}: {e:.1e}");
    }
}

/// Timing on the test device (not a benchmark: run with `--ignored --nocapture`): forward and
/// backward in each mode on 5000 Gaussians at 160×120.
#[test]
#[ignore]
fn backward_timing() {
    let mut rng = common::Rng::for_test("backward_timing");
    let mut g = Gen(&mut rng);
    let (width, height) = (160, 120);
    let cam = camera(&mut g, width, height);
    let s = scene(&mut g, 5000, 3);
    let p = (width * height) as usize;
    let rgb: Vec<f32> = (0..3 * p).map(|_| g.range(-1.0, 1.0)).collect();
    let depth: Vec<f32> = (0..p).map(|_| g.range(-0.1, 0.1)).collect();
    let ctx = common::ctx();
    let gpu = GpuScene::upload(&ctx, &s).expect("upload");
    let grads = GpuGradients::new(&ctx, &gpu).expect("gradients");
    let mut r = renderer();
    let out = r.render(&gpu, &cam, &RenderOptions::default()).expect("render");
    eprintln!("forward: {:.2} ms GPU, {} intersections", out.gpu_ms, out.num_intersections);
    let mut modes = vec![BackwardMode::CasLoop, BackwardMode::Deterministic];
    if ctx.info().float32_atomic_add {
        modes.push(BackwardMode::FloatAtomic);
    }
    for mode in modes {
        for with_depth in [false, true] {
            let d = with_depth.then_some(depth.as_slice());
            let mut times: Vec<f64> = (0..5)
                .map(|_| r.backward_host(&gpu, &rgb, d, None, &grads, &BackwardOptions { mode }).expect("backward"))
                .collect();
            times.sort_by(f64::total_cmp);
            eprintln!("backward {mode:?} depth={with_depth}: median {:.2} ms GPU", times[2]);
        }
    }
}

/// The blend backward's alpha boxes (`Renderer::set_alpha_bounds`: on the CPU shape a Gaussian
/// visits only the pixel slots its box, outside which alpha < 1/255, touches) change no bit of
/// the deterministic gradients: screen-space records and parameter gradients with the boxes on
/// and off, depth and alpha gradients given (both passes of the blend backward), on a scene of
/// large and small, opaque and faint Gaussians; in the device's shape, 16 invocations and the GPU's.
#[test]
fn alpha_bounds_give_identical_gradients() {
    let mut rng = common::Rng::for_test("alpha_bounds_gradients");
    let mut g = Gen(&mut rng);
    let (width, height) = (90, 70);
    let cam = camera(&mut g, width, height);
    let mut s = scene(&mut g, 600, 2);
    for i in 0..s.opacity_logits.len() {
        if g.range(0.0, 1.0) < 0.6 {
            s.log_scales[i] = [0; 3].map(|_| g.range(0.004f32.ln(), 0.05f32.ln()));
        }
        s.opacity_logits[i] = g.range(-6.5, 5.0);
    }
    let p = (width * height) as usize;
    let w = Weights {
        rgb: (0..3 * p).map(|_| g.range(-1.0, 1.0)).collect(),
        depth: (0..p).map(|_| g.range(-0.2, 0.2)).collect(),
        alpha: (0..p).map(|_| g.range(-1.0, 1.0)).collect(),
        background: [0.3, 0.6, 0.9],
        use_depth: true,
        use_alpha: true,
    };
    let mut r = renderer();
    // 16 invocations: two subgroups at lavapipe's 8, four at 4 (the walks were kept to one
    // subgroup before 2026-12-17).
    for shape in [SHAPES[0], Some(16), SHAPES[1]] {
        set_shape(&mut r, shape);
        let mut runs = Vec::new();
        for on in [true, false] {
            r.set_alpha_bounds(on).expect("pipelines");
            let (grads, _) = run_backward(&mut r, &s, &cam, &w, BackwardMode::Deterministic);
            let screen: Vec<u32> = r
                .download_screen_gradients()
                .expect("screen gradients")
                .iter()
                .flatten()
                .map(|v| v.to_bits())
                .collect();
            assert!(grads.means.iter().flatten().all(|v| v.is_finite()), "{shape:?}: non-finite gradients");
            runs.push((scene_bits(&grads), screen));
        }
        r.set_alpha_bounds(true).expect("pipelines");
        assert!(runs[0].1 == runs[1].1, "workgroup {shape:?}: the alpha boxes change the screen gradients");
        assert!(runs[0].0 == runs[1].0, "workgroup {shape:?}: the alpha boxes change the gradients");
    }
    set_shape(&mut r, None);
}
