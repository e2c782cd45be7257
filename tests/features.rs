//! N-channel feature splatting (`Renderer::render_features`, `backward_with_features`) for both
//! splat kinds, against the f64 reference (`reference::rasterize_features`,
//! `rasterize_surfel_features`) and f64 finite differences:
//! - a 3-channel render whose features are the splats' own colours is the RGB image, bit for bit;
//! - C ∈ {1, 3, 16, 33, 64} match the reference blend of the GPU's own projection (so only the
//!   blend's f32 arithmetic differs; pixels within 1e-5 of a threshold are exempt);
//! - chunked equals unchunked, bit for bit;
//! - the backward: dL/dfeatures against the reference's exact weights, and dL/d(means, scales,
//!   quaternions, opacity) against central differences of the reference loss
//!   `L = Σ u·F (+ Σ w·rgb)`, in every accumulation mode and both workgroup shapes, with steps
//!   that change a discrete decision skipped (as in tests/backward.rs); the deterministic mode is
//!   bit-identical run to run;
//! - misuse is an error.

mod common;

use common::fd::{self, gpu_values, scene_bits, slots, Difference, KINDS};
use common::{renderer, Gen};

use vksplat::attributes::{AttributeSpec, FEATURES};
use vksplat::camera::Camera;
use vksplat::reference::{self, render2dgs};
use vksplat::render::{
    BackwardMode, BackwardOptions, FeatureGradients, FeatureInput, GpuGradients, GpuScene, PixelGradients,
    RenderOptions, Renderer,
};
use vksplat::scene::{sh_coeffs, GaussianScene, SplatKind};
use vksplat::vk::Buffer;

const KINDS_OF_SPLAT: [SplatKind; 2] = [SplatKind::Gaussian3d, SplatKind::Surfel2d];

fn camera(g: &mut Gen, width: u32, height: u32) -> Camera {
    common::orbit_camera(g, width, height)
}

/// `n` splats around the origin (opacity 0.1..0.9, scales 0.08..0.4; surfels ignore the third)
/// with `channels` random features in [-1, 1].
fn scene(g: &mut Gen, n: usize, degree: u32, channels: u32) -> GaussianScene {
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
    let features = (0..n * channels as usize).map(|_| g.range(-1.0, 1.0)).collect();
    s.add_attribute(AttributeSpec::features(channels), features).expect("features");
    s
}

fn features_f64(s: &GaussianScene) -> Vec<f64> {
    s.attribute(FEATURES).expect("features").iter().map(|&v| f64::from(v)).collect()
}

fn channels_of(s: &GaussianScene) -> u32 {
    s.schema().get(FEATURES).expect("features").width
}

fn upload(s: &GaussianScene, kind: SplatKind) -> GpuScene {
    GpuScene::upload_as(&common::ctx(), s, kind).expect("upload")
}

fn poisoned(background: [f32; 3]) -> RenderOptions {
    RenderOptions { background, active_sh_degree: None, poison: true, antialiased: false }
}

/// Renders `s` with its features over `feature_bg`.
fn render(
    r: &mut Renderer,
    s: &GaussianScene,
    kind: SplatKind,
    cam: &Camera,
    feature_bg: &[f32],
) -> (Vec<f32>, Vec<f32>) {
    let gpu = upload(s, kind);
    let input = FeatureInput { background: feature_bg, ..FeatureInput::of_scene(&gpu).expect("features") };
    let out = r.render_features(&gpu, cam, &poisoned([0.2, 0.4, 0.6]), &input).expect("render");
    assert_eq!(out.feature_channels, input.channels);
    assert_eq!(out.features.len(), (input.channels * cam.width * cam.height) as usize);
    (out.features, out.rgb)
}

#[test]
fn features_that_are_the_colours_render_the_rgb_image() {
    let ctx = common::ctx();
    let mut rng = common::Rng::for_test("features_are_colours");
    let mut g = Gen(&mut rng);
    let mut r = renderer();
    for kind in KINDS_OF_SPLAT {
        for &(n, w, h) in &[(1usize, 16u32, 16u32), (60, 61, 47), (400, 100, 75)] {
            let cam = camera(&mut g, w, h);
            let s = scene(&mut g, n, 2, 1);
            let bg = [0.2f32, 0.4, 0.6];
            let gpu = upload(&s, kind);
            let plain = r.render(&gpu, &cam, &poisoned(bg)).expect("render");
            let colors: Vec<f32> = r.download_projection().expect("projection").colors.into_iter().flatten().collect();
            let buffer = Buffer::from_slice(&ctx, "colours as features", &colors).expect("upload");
            let input = FeatureInput { features: &buffer, channels: 3, background: &bg };
            let out = r.render_features(&gpu, &cam, &poisoned(bg), &input).expect("render");
            assert_eq!(out.rgb, plain.rgb, "{kind:?}: the colour frame changed with features on");
            let p = (w * h) as usize;
            for i in 0..p {
                for c in 0..3 {
                    assert_eq!(
                        out.features[c * p + i].to_bits(),
                        plain.rgb[3 * i + c].to_bits(),
                        "{kind:?} n={n} pixel {i} channel {c}: {} vs {}",
                        out.features[c * p + i],
                        plain.rgb[3 * i + c]
                    );
                }
            }
        }
    }
    common::assert_validation_clean(&ctx);
}

#[test]
fn features_match_the_reference_at_every_channel_count() {
    let ctx = common::ctx();
    let mut rng = common::Rng::for_test("features_vs_reference");
    let mut g = Gen(&mut rng);
    let mut r = renderer();
    for kind in KINDS_OF_SPLAT {
        for &(channels, n, w, h) in
            &[(1u32, 300usize, 64u32, 48u32), (3, 50, 33, 17), (16, 200, 48, 40), (33, 120, 40, 30), (64, 80, 32, 32)]
        {
            let cam = camera(&mut g, w, h);
            let s = scene(&mut g, n, 1, channels);
            let bg: Vec<f32> = (0..channels).map(|_| g.range(-1.0, 1.0)).collect();
            let (got, _) = render(&mut r, &s, kind, &cam, &bg);
            let proj = r.download_projection().expect("projection");
            let bg64: Vec<f64> = bg.iter().map(|&v| f64::from(v)).collect();
            let (want, edges) = match kind {
                SplatKind::Gaussian3d => {
                    let projected = reference::gaussians_from_gpu(&proj);
                    let img = reference::rasterize_features(&projected, w, h, &features_f64(&s), channels, &bg64, 16)
                        .expect("reference");
                    (img, common::knife_edges(&projected, w, h, 1e-5))
                }
                SplatKind::Surfel2d => {
                    let projected = reference::surfels_from_gpu(&proj);
                    let near = f64::from(cam.near);
                    let img = reference::rasterize_surfel_features(
                        &projected,
                        w,
                        h,
                        &features_f64(&s),
                        channels,
                        &bg64,
                        near,
                        16,
                    )
                    .expect("reference");
                    (img, common::surfel_knife_edges(&projected, w, h, near, 1e-5))
                }
            };
            let p = (w * h) as usize;
            let mut worst = 0.0f64;
            let mut edge_pixels = 0;
            for i in 0..p {
                let mut ok = true;
                for c in 0..channels as usize {
                    let (a, b) = (f64::from(got[c * p + i]), want.data[c * p + i]);
                    assert!(a.is_finite(), "{kind:?} C={channels}: pixel {i} channel {c} is {a} (unwritten?)");
                    let err = (a - b).abs() / b.abs().max(1.0);
                    if err > 1e-4 {
                        ok = false;
                    } else {
                        worst = worst.max(err);
                    }
                }
                if !ok {
                    assert!(edges[i], "{kind:?} C={channels} n={n}: pixel {i} differs off any knife edge");
                    edge_pixels += 1;
                }
            }
            assert!(edge_pixels <= (p / 1000).max(2), "{kind:?} C={channels}: {edge_pixels} knife-edge pixels");
            eprintln!("{kind:?} C={channels} n={n} {w}x{h}: max error {worst:.1e}, {edge_pixels} knife-edge pixels");
        }
    }
    common::assert_validation_clean(&ctx);
}

#[test]
fn chunked_equals_unchunked() {
    let ctx = common::ctx();
    let mut rng = common::Rng::for_test("features_chunks");
    let mut g = Gen(&mut rng);
    let mut r = renderer();
    for kind in KINDS_OF_SPLAT {
        // The largest chunk of the device (8 channels on lavapipe's CPU shape, 32 on a GPU) in
        // one pass and in chunks; 33 and 64 in chunks of 1 and of the largest (33: the last one
        // partial). (Each chunk size is a pipeline lavapipe compiles: a few sizes.)
        r.set_feature_chunk(Some(32));
        let largest = r.feature_chunk();
        for channels in [largest, 33, 64] {
            let cam = camera(&mut g, 45, 35);
            let s = scene(&mut g, 150, 0, channels);
            let bg: Vec<f32> = (0..channels).map(|_| g.range(0.0, 1.0)).collect();
            let mut images = Vec::new();
            for chunk in [None, Some(1), Some(largest), Some(channels)] {
                r.set_feature_chunk(chunk);
                assert!(r.feature_chunk() <= largest, "chunk {} above {largest}", r.feature_chunk());
                let (f, _) = render(&mut r, &s, kind, &cam, &bg);
                images.push((chunk, f.iter().map(|v| v.to_bits()).collect::<Vec<_>>()));
            }
            r.set_feature_chunk(None);
            for (chunk, bits) in &images[1..] {
                if let Some(i) = bits.iter().zip(&images[0].1).position(|(a, b)| a != b) {
                    let p = (cam.width * cam.height) as usize;
                    let count = bits.iter().zip(&images[0].1).filter(|(a, b)| a != b).count();
                    panic!(
                        "{kind:?} C={channels}: chunk {chunk:?} differs from the default at {count} values, first \
                         channel {} pixel {}: {} vs {}",
                        i / p,
                        i % p,
                        f32::from_bits(bits[i]),
                        f32::from_bits(images[0].1[i])
                    );
                }
            }
        }
    }
    common::assert_validation_clean(&ctx);
}

// ---------------------------------------------------------------------------------------------
// Backward.

/// Per-pixel weights of the loss `L = Σ u·F + Σ w·rgb` (w = 0 without the colour term).
struct Weights {
    features: Vec<f32>,
    rgb: Vec<f32>,
    background: Vec<f32>,
    use_rgb: bool,
}

/// The reference projection of `s` as `kind`.
enum Projected {
    Gaussians(Vec<reference::ProjectedGaussian>),
    Surfels(Vec<reference::ProjectedSurfel>),
}

fn project(s: &GaussianScene, cam: &Camera, kind: SplatKind) -> Projected {
    match kind {
        SplatKind::Gaussian3d => Projected::Gaussians(reference::project(s, cam, s.sh_degree).expect("project")),
        SplatKind::Surfel2d => Projected::Surfels(reference::project_surfels(s, cam, s.sh_degree).expect("project")),
    }
}

fn loss(s: &GaussianScene, cam: &Camera, kind: SplatKind, w: &Weights) -> f64 {
    let c = channels_of(s);
    let bg: Vec<f64> = w.background.iter().map(|&v| f64::from(v)).collect();
    let f = match kind {
        SplatKind::Gaussian3d => reference::render_features(s, cam, &features_f64(s), c, &bg, s.sh_degree),
        SplatKind::Surfel2d => reference::render_surfel_features(s, cam, &features_f64(s), c, &bg, s.sh_degree),
    }
    .expect("reference features");
    let mut l: f64 = f.data.iter().zip(&w.features).map(|(v, &u)| v * f64::from(u)).sum();
    if w.use_rgb {
        let rgb: Vec<f64> = match kind {
            SplatKind::Gaussian3d => {
                reference::render(s, cam, [0.0; 3], s.sh_degree).expect("rgb").rgb.into_iter().flatten().collect()
            }
            SplatKind::Surfel2d => reference::render_surfels(s, cam, [0.0; 3], s.sh_degree)
                .expect("rgb")
                .rgb
                .into_iter()
                .flatten()
                .collect(),
        };
        l += rgb.iter().zip(&w.rgb).map(|(v, &u)| v * f64::from(u)).sum::<f64>();
    }
    l
}

/// Every discrete decision of the reference forward: per splat visibility and tile rectangle,
/// the depth order, per pixel the blended splats (and a surfel's ray-splat vs low-pass branch)
/// and where the walk stopped; SH clamps (colour term only).
fn signature(s: &GaussianScene, cam: &Camera, kind: SplatKind) -> Vec<u64> {
    let mut sig = Vec::new();
    let grid = reference::tile_grid(cam.width, cam.height, 16);
    match project(s, cam, kind) {
        Projected::Gaussians(p) => {
            for g in &p {
                let (lo, hi) = g.tile_rect;
                let cl = g.clamped.map(u64::from);
                sig.push(u64::from(g.visible) | cl[0] << 1 | cl[1] << 2 | cl[2] << 3 | u64::from(lo[0]) << 8);
                sig.push(u64::from(lo[1]) | u64::from(hi[0]) << 16 | u64::from(hi[1]) << 32);
            }
            sig.extend(reference::depth_order(&p).into_iter().map(|i| i as u64));
            let lists = reference::tile_lists(&p, grid);
            for y in 0..cam.height {
                for x in 0..cam.width {
                    let list = &lists[((y / 16) * grid[0] + x / 16) as usize];
                    let end = reference::render3dgs::walk_pixel(&p, list, x, y, |st| sig.push(st.splat as u64));
                    sig.push(u64::MAX - u64::from(end.n_contrib));
                }
            }
        }
        Projected::Surfels(p) => {
            for g in &p {
                let (lo, hi) = g.tile_rect;
                let cl = g.clamped.map(u64::from);
                sig.push(u64::from(g.visible) | cl[0] << 1 | cl[1] << 2 | cl[2] << 3 | u64::from(lo[0]) << 8);
                sig.push(u64::from(lo[1]) | u64::from(hi[0]) << 16 | u64::from(hi[1]) << 32);
            }
            sig.extend(render2dgs::surfel_depth_order(&p).into_iter().map(|i| i as u64));
            let lists = render2dgs::surfel_tile_lists(&p, grid);
            let near = f64::from(cam.near);
            for y in 0..cam.height {
                for x in 0..cam.width {
                    let list = &lists[((y / 16) * grid[0] + x / 16) as usize];
                    let centre = [f64::from(x) + 0.5, f64::from(y) + 0.5];
                    let end = render2dgs::walk_surfel_pixel(&p, list, centre, near, |st| {
                        sig.push((st.splat as u64) << 1 | u64::from(st.hit.rho3d <= st.hit.rho2d))
                    });
                    sig.push(u64::MAX - u64::from(end.n_contrib));
                }
            }
        }
    }
    sig
}

/// dL/dfeatures exactly: Σ over pixels of u · (the splat's blend weight there).
/// The exact feature gradients `Σ_pixels weight · dL/dF` per splat and channel, and the sums of
/// the terms' magnitudes `Σ |weight · dL/dF|` (the scale f32 accumulation errs on: the pixel
/// weights are random-signed, so a sum can be far below its terms).
fn feature_gradients(s: &GaussianScene, cam: &Camera, kind: SplatKind, w: &Weights) -> (Vec<f64>, Vec<f64>) {
    let c = channels_of(s) as usize;
    let p = (cam.width * cam.height) as usize;
    let mut out = vec![0.0; s.len() * c];
    let mut magnitude = vec![0.0; s.len() * c];
    let grid = reference::tile_grid(cam.width, cam.height, 16);
    let mut add = |pixel: usize, splat: usize, weight: f64| {
        for ch in 0..c {
            let term = f64::from(w.features[ch * p + pixel]) * weight;
            out[splat * c + ch] += term;
            magnitude[splat * c + ch] += term.abs();
        }
    };
    match project(s, cam, kind) {
        Projected::Gaussians(pr) => {
            let lists = reference::tile_lists(&pr, grid);
            for y in 0..cam.height {
                for x in 0..cam.width {
                    let list = &lists[((y / 16) * grid[0] + x / 16) as usize];
                    let i = (y * cam.width + x) as usize;
                    reference::render3dgs::walk_pixel(&pr, list, x, y, |st| add(i, st.splat, st.weight));
                }
            }
        }
        Projected::Surfels(pr) => {
            let lists = render2dgs::surfel_tile_lists(&pr, grid);
            let near = f64::from(cam.near);
            for y in 0..cam.height {
                for x in 0..cam.width {
                    let list = &lists[((y / 16) * grid[0] + x / 16) as usize];
                    let i = (y * cam.width + x) as usize;
                    let centre = [f64::from(x) + 0.5, f64::from(y) + 0.5];
                    render2dgs::walk_surfel_pixel(&pr, list, centre, near, |st| add(i, st.splat, st.weight));
                }
            }
        }
    }
    (out, magnitude)
}

/// A case clear of the blend thresholds (so the GPU's f32 blend decides as the reference).
fn make_case(
    rng: &mut common::Rng,
    kind: SplatKind,
    n: usize,
    channels: u32,
    (width, height): (u32, u32),
    use_rgb: bool,
) -> (GaussianScene, Camera, Weights) {
    let mut g = Gen(rng);
    for _ in 0..200 {
        let cam = camera(&mut g, width, height);
        let mut s = scene(&mut g, n, 0, channels);
        if kind == SplatKind::Surfel2d {
            for ls in &mut s.log_scales {
                ls[2] = 0.0;
            }
        }
        let clear = match project(&s, &cam, kind) {
            Projected::Gaussians(p) => {
                p.iter().any(|g| g.visible) && !common::knife_edges(&p, width, height, 1e-4).iter().any(|&e| e)
            }
            Projected::Surfels(p) => {
                p.iter().any(|g| g.visible)
                    && !common::surfel_knife_edges(&p, width, height, f64::from(cam.near), 1e-4).iter().any(|&e| e)
            }
        };
        if !clear {
            continue;
        }
        let pixels = (width * height) as usize;
        let w = Weights {
            features: (0..channels as usize * pixels).map(|_| g.range(-1.0, 1.0)).collect(),
            rgb: (0..3 * pixels).map(|_| if use_rgb { g.range(-1.0, 1.0) } else { 0.0 }).collect(),
            background: (0..channels).map(|_| g.range(-1.0, 1.0)).collect(),
            use_rgb,
        };
        return (s, cam, w);
    }
    panic!("no {kind:?} scene clear of the blend thresholds in 200 tries");
}

/// The GPU backward of the loss: (parameter gradients, dL/dfeatures).
fn run_backward(
    r: &mut Renderer,
    s: &GaussianScene,
    cam: &Camera,
    kind: SplatKind,
    w: &Weights,
    mode: BackwardMode,
) -> (GaussianScene, Vec<f32>) {
    let ctx = common::ctx();
    let gpu = upload(s, kind);
    let input = FeatureInput { background: &w.background, ..FeatureInput::of_scene(&gpu).expect("features") };
    r.render_features(&gpu, cam, &poisoned([0.0; 3]), &input).expect("render");
    let grads = GpuGradients::new(&ctx, &gpu).expect("gradients");
    let out = grads.attribute(FEATURES).expect("feature gradients");
    out.upload(&vec![f32::NAN; (out.size() / 4) as usize]).expect("poison");
    let rgb = Buffer::from_slice(&ctx, "dL/drgb", &w.rgb).expect("upload");
    let pixels = Buffer::from_slice(&ctx, "dL/dF", &w.features).expect("upload");
    let fg = FeatureGradients { features: input.features, pixels: &pixels, out };
    r.backward_with_features(&gpu, &PixelGradients::rgb(&rgb), &fg, &grads, &BackwardOptions { mode })
        .expect("backward");
    common::assert_validation_clean(&ctx);
    let host = grads.download().expect("download");
    let f = host.attribute(FEATURES).expect("features").to_vec();
    (host, f)
}

/// The relative-error floor, as a fraction of the largest gradient of a kind: a gradient below
/// it is measured against it. 3DGS: 1e-2 (tests/backward.rs). Surfels' parameter gradients:
/// 5e-2, tests/backward2dgs.rs's floor and for its reasons (the f32 ray-splat intersection and
/// random-signed pixel weights leave absolute errors up to ~6e-5 of the largest); CI saw a
/// surfel quaternion gradient off by 2.4e-5 of the largest with the 1e-2 floor
/// (VKSPLAT_TEST_SEED=1797599312468494646).
const TINY: f64 = 1e-2;
/// The feature gradients' error floor as a fraction of the sum of their terms' magnitudes.
const FEATURE_MAGNITUDE_FLOOR: f64 = 1e-2;
const TINY_SURFEL_PARAMETERS: f64 = 5e-2;

#[test]
fn feature_gradients_match_finite_differences() {
    check_feature_gradients(None, &[], "features_fd");
}

/// The same cases in the 256-invocation (GPU) blend backward shape, in one accumulation mode (the
/// device's default: float atomics where it has them, else the CAS loop); the modes are the
/// default shape's test, and what each mode adds is the same at every shape (the shared
/// backward body's accumulation macros). One mode: the other two were 2/3 of this test's time,
/// lavapipe compiling their pipelines. tools/test.sh runs it at the default subgroup size only:
/// lavapipe's 4 and 16 say little about a shape meant for GPUs' 32 and 64 (tests/backward.rs
/// covers that shape's colour backward at every width).
#[test]
fn feature_gradients_match_finite_differences_at_256_invocations() {
    let atomic = common::ctx().info().float32_atomic_add;
    let mode = if atomic { BackwardMode::FloatAtomic } else { BackwardMode::CasLoop };
    check_feature_gradients(Some(256), &[mode], "features_fd_256");
}

/// Feature and parameter gradients of five cases (both kinds, C = 1 to 64) against the exact
/// feature weights and f64 central differences, in `modes` (empty: every accumulation mode the
/// device has), at one blend backward shape (`None`: the device's own).
fn check_feature_gradients(shape: Option<u32>, modes: &[BackwardMode], seed_name: &str) {
    let ctx = common::ctx();
    let mut rng = common::Rng::for_test(seed_name);
    let modes: Vec<BackwardMode> = if !modes.is_empty() {
        modes.to_vec()
    } else if ctx.info().float32_atomic_add {
        vec![BackwardMode::FloatAtomic, BackwardMode::CasLoop, BackwardMode::Deterministic]
    } else {
        vec![BackwardMode::CasLoop, BackwardMode::Deterministic]
    };
    // (splat kind, splats, channels, image, colour term too): every channel count of the
    // reference tests, each kind with and without the colour term, small enough for f64
    // central differences of every parameter.
    let cases = [
        (SplatKind::Gaussian3d, 1usize, 1u32, (20u32, 16u32), false),
        (SplatKind::Gaussian3d, 4, 16, (24, 20), true),
        (SplatKind::Gaussian3d, 5, 64, (24, 20), false),
        (SplatKind::Surfel2d, 1, 3, (20, 16), false),
        (SplatKind::Surfel2d, 5, 33, (24, 20), true),
    ];
    let mut worst = [0.0f64; 5];
    let mut compared = 0;
    let mut skipped_total = 0;
    for &(kind, n, channels, size, use_rgb) in &cases {
        let (s, cam, w) = make_case(&mut rng, kind, n, channels, size, use_rgb);
        let base = signature(&s, &cam, kind);
        let (fd, skipped) = fd::finite_differences(
            &s,
            Difference::Central,
            |x| loss(x, &cam, kind, &w),
            |x| signature(x, &cam, kind) == base,
        );
        skipped_total += skipped;
        let (want_features, feature_magnitudes) = feature_gradients(&s, &cam, kind, &w);
        let mut r = renderer();
        {
            r.set_blend_backward_workgroup(shape).expect("backward pipelines");
            for &mode in &modes {
                let (grads, got_features) = run_backward(&mut r, &s, &cam, kind, &w, mode);
                let what = |s: &str| format!("{kind:?} n={n} C={channels} rgb={use_rgb} {mode:?} shape {shape:?}: {s}");
                // Features: exact weights. Surfels' f32 ray-splat weights differ from the f64
                // reference's by up to ~2e-4 of a gradient (worst of 40 seeds of the C = 33 case
                // at subgroup 4: 1.7e-4, the same in every accumulation mode, so the forward's
                // rounding and not the accumulation); 3DGS stays within 1e-4.
                let feature_tolerance = if kind == SplatKind::Surfel2d { 5e-4 } else { 1e-4 };
                let largest = want_features.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                for (i, (&g, &f)) in got_features.iter().zip(&want_features).enumerate() {
                    let g = f64::from(g);
                    assert!(g.is_finite(), "{}", what(&format!("feature gradient {i} is {g}")));
                    // Measured against the sum's terms too: f32 sums of random-signed terms
                    // err by ~1e-7 of the terms' magnitude, which cancellation can make 1e-4 of
                    // the sum (VKSPLAT_TEST_SEED=1797593705050364991: 5.8e-4 of it).
                    let floor = f.abs().max(TINY * largest).max(FEATURE_MAGNITUDE_FLOOR * feature_magnitudes[i]);
                    let err = (g - f).abs() / floor.max(1e-30);
                    worst[4] = worst[4].max(err);
                    assert!(err <= feature_tolerance, "{}", what(&format!("feature {i}: gpu {g:e} want {f:e}")));
                }
                // Means, scales, quaternions, opacity: finite differences (SH has no
                // feature term; with the colour term it is checked too).
                for kind_i in 0..KINDS.len() {
                    if kind_i >= 4 && !use_rgb {
                        continue;
                    }
                    let got = gpu_values(&grads, kind_i);
                    let want = &fd[kind_i];
                    let largest = want.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
                    let tiny = if kind == SplatKind::Surfel2d { TINY_SURFEL_PARAMETERS } else { TINY };
                    for (slot, (g, f)) in got.iter().zip(want).enumerate() {
                        if kind == SplatKind::Surfel2d && kind_i == 1 && slot % 3 == 2 {
                            assert_eq!(*g, 0.0, "{}", what("the ignored third surfel scale"));
                            continue;
                        }
                        let Some(f) = f else { continue };
                        compared += 1;
                        assert!(g.is_finite(), "{}", what(&format!("{} slot {slot} is {g}", KINDS[kind_i])));
                        let err = (g - f).abs() / f.abs().max(tiny * largest).max(1e-30);
                        worst[kind_i.min(3)] = worst[kind_i.min(3)].max(err);
                        assert!(
                            err <= 1e-3,
                            "{}",
                            what(&format!(
                                "{} Gaussian {} slot {}: gpu {g:e} fd {f:e} (error {err:.1e})",
                                KINDS[kind_i],
                                slot / slots(kind_i, 0),
                                slot % slots(kind_i, 0)
                            ))
                        );
                    }
                }
            }
        }
        r.set_blend_backward_workgroup(None).expect("backward pipelines");
    }
    eprintln!(
        "max relative errors: means {:.1e}, log_scales {:.1e}, quats {:.1e}, opacity/sh {:.1e}, features {:.1e}; \
         {compared} compared, {skipped_total} finite differences skipped",
        worst[0], worst[1], worst[2], worst[3], worst[4]
    );
}

#[test]
fn deterministic_feature_backward_is_bit_identical() {
    let mut rng = common::Rng::for_test("features_deterministic");
    let mut r = renderer();
    for kind in KINDS_OF_SPLAT {
        let (s, cam, w) = make_case(&mut rng, kind, 24, 16, (40, 30), true);
        let a = run_backward(&mut r, &s, &cam, kind, &w, BackwardMode::Deterministic);
        let b = run_backward(&mut r, &s, &cam, kind, &w, BackwardMode::Deterministic);
        assert_eq!(scene_bits(&a.0), scene_bits(&b.0), "{kind:?}: parameter gradients differ");
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&a.1), bits(&b.1), "{kind:?}: feature gradients differ");
        // A chunk size does not change the deterministic result either (chunks of 1: sixteen
        // passes instead of two).
        r.set_feature_chunk(Some(1));
        let c = run_backward(&mut r, &s, &cam, kind, &w, BackwardMode::Deterministic);
        r.set_feature_chunk(None);
        assert_eq!(bits(&a.1), bits(&c.1), "{kind:?}: chunk 1 changed the feature gradients");
    }
}

#[test]
fn misuse_is_an_error() {
    let ctx = common::ctx();
    let mut rng = common::Rng::for_test("features_misuse");
    let mut g = Gen(&mut rng);
    let mut r = renderer();
    let cam = camera(&mut g, 32, 24);
    let s = scene(&mut g, 20, 0, 4);
    let gpu = upload(&s, SplatKind::Gaussian3d);
    let f = FeatureInput::of_scene(&gpu).expect("features");
    let options = RenderOptions::default();
    for (channels, bg) in
        [(0u32, &[][..]), (513, &[][..]), (5, &[][..]), (4, &[1.0f32, 2.0][..]), (4, &[f32::NAN; 4][..])]
    {
        let bad = FeatureInput { channels, background: bg, ..f };
        assert!(r.render_features(&gpu, &cam, &options, &bad).is_err(), "C={channels} bg {bg:?}");
    }
    assert!(FeatureInput::of_scene(&GpuScene::upload(&ctx, &GaussianScene::default()).expect("empty")).is_err());
    // The backward needs a frame rendered with features, and buffers of the right sizes.
    r.render(&gpu, &cam, &options).expect("render");
    let grads = GpuGradients::new(&ctx, &gpu).expect("gradients");
    let rgb = Buffer::with_len::<f32>(&ctx, "rgb", 3 * 32 * 24).expect("buffer");
    let px = Buffer::with_len::<f32>(&ctx, "dL/dF", 4 * 32 * 24).expect("buffer");
    let out = grads.attribute(FEATURES).expect("features");
    let fg = FeatureGradients { features: f.features, pixels: &px, out };
    let opts = BackwardOptions::default();
    assert!(r.backward_with_features(&gpu, &PixelGradients::rgb(&rgb), &fg, &grads, &opts).is_err());
    r.render_features(&gpu, &cam, &options, &f).expect("render");
    let small = Buffer::with_len::<f32>(&ctx, "too small", 4).expect("buffer");
    let bad = FeatureGradients { pixels: &small, ..fg };
    assert!(r.backward_with_features(&gpu, &PixelGradients::rgb(&rgb), &bad, &grads, &opts).is_err());
    r.backward_with_features(&gpu, &PixelGradients::rgb(&rgb), &fg, &grads, &opts).expect("backward");
    common::assert_validation_clean(&ctx);
}
