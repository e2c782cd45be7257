//! The GPU 3DGS forward renderer against the f64 reference (`vksplat::reference`), stage by
//! stage: projection (project + sh_color) on random scenes full of awkward Gaussians, blending
//! (the GPU's own projection fed to `reference::rasterize`), end-to-end renders, and the edge
//! cases (no Gaussians, 1×1 images, sizes off the tile grid, everything culled). Every output
//! is poisoned with NaN bits first, so a pixel or record a pass forgets to write fails.

mod common;

use common::{renderer, Gen};
use std::path::Path;

use glam::{Mat4, Vec3};
use vksplat::camera::Camera;
use vksplat::reference::{self, CullReason, ProjectedGaussian, ReferenceImage};
use vksplat::render::{GpuProjection, GpuScene, RenderOptions, RenderOutputs, Renderer};
use vksplat::scene::{sh_coeffs, GaussianScene, SplatKind};

/// One renderer per test binary (pipelines are built once); tests take turns.
fn poisoned(background: [f32; 3], degree: Option<u32>) -> RenderOptions {
    RenderOptions { background, active_sh_degree: degree, poison: true, antialiased: false }
}

// ---------------------------------------------------------------------------------------------
// Random scenes and cameras.

/// What kind of Gaussian to make.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Kind {
    Normal,
    /// Anywhere in a large box, so some are behind the camera or beside it.
    Wide,
    /// Centre projected onto a tile border (pixel coordinate a multiple of 16).
    TileBorder,
    Huge,
    Tiny,
    /// One scale ~ e^-30: a flat disk.
    Degenerate,
    /// A NaN or ±Inf in one parameter.
    NonFinite,
}

const KINDS: [Kind; 7] =
    [Kind::Normal, Kind::Wide, Kind::TileBorder, Kind::Huge, Kind::Tiny, Kind::Degenerate, Kind::NonFinite];

/// A camera looking at the origin from a random direction at distance 3..6, random field of
/// view, principal point near (not always at) the centre.
fn random_camera(g: &mut Gen, width: u32, height: u32) -> Camera {
    let theta = g.range(0.0, std::f32::consts::TAU);
    let phi = g.range(-1.2, 1.2);
    let dist = g.range(3.0, 6.0);
    let eye = Vec3::new(phi.cos() * theta.cos(), phi.sin(), phi.cos() * theta.sin()) * dist;
    let target = Vec3::new(g.range(-0.3, 0.3), g.range(-0.3, 0.3), g.range(-0.3, 0.3));
    let fov = g.range(0.6, 1.6);
    let fx = Camera::focal_from_fov(fov, width);
    let fy = fx * g.range(0.9, 1.1);
    let mut cam = Camera::look_at(width, height, fx, fy, eye, target, Vec3::Y);
    cam.cx += g.range(-3.0, 3.0);
    cam.cy += g.range(-3.0, 3.0);
    cam
}

/// Appends one Gaussian of `kind` to `scene` (seen from `cam`).
fn push_gaussian(g: &mut Gen, scene: &mut GaussianScene, kind: Kind, cam: &Camera) {
    let mut mean = [g.range(-1.5, 1.5), g.range(-1.5, 1.5), g.range(-1.5, 1.5)];
    let mut log_scale = [0.0f32; 3].map(|_| g.range((0.01f32).ln(), (0.3f32).ln()));
    match kind {
        Kind::Wide => mean = mean.map(|v| v * 6.0),
        Kind::TileBorder => {
            // Unproject a pixel position on the tile grid at a random depth.
            let u = 16.0 * g.below(cam.width.div_ceil(16) + 1) as f32;
            let v = 16.0 * g.below(cam.height.div_ceil(16) + 1) as f32;
            let z = g.range(1.0, 6.0);
            let p_cam = Vec3::new((u - cam.cx) / cam.fx * z, (v - cam.cy) / cam.fy * z, z);
            let w = cam.world_to_camera.inverse().transform_point3(p_cam);
            mean = w.to_array();
        }
        Kind::Huge => log_scale = log_scale.map(|_| g.range(0.5, 3.0)),
        Kind::Tiny => log_scale = log_scale.map(|_| g.range(-10.0, -6.0)),
        Kind::Degenerate => log_scale[g.below(3) as usize] = g.range(-31.0, -29.0),
        _ => {}
    }
    let quat = [g.range(-1.0, 1.0), g.range(-1.0, 1.0), g.range(-1.0, 1.0), g.range(-1.0, 1.0)];
    let logit = g.range(-5.0, 5.0);
    let k = sh_coeffs(scene.sh_degree);
    let mut sh: Vec<f32> = (0..3 * k).map(|j| if j < 3 { g.range(-2.2, 2.2) } else { g.range(-0.6, 0.6) }).collect();
    scene.means.push(mean);
    scene.log_scales.push(log_scale);
    scene.quats.push(quat);
    scene.opacity_logits.push(logit);
    if kind == Kind::NonFinite {
        let bad = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY][g.below(3) as usize];
        let i = scene.means.len() - 1;
        match g.below(5) {
            0 => scene.means[i][g.below(3) as usize] = bad,
            1 => scene.log_scales[i][g.below(3) as usize] = if bad.is_nan() { bad } else { f32::INFINITY },
            2 => scene.quats[i][g.below(4) as usize] = bad,
            3 => scene.opacity_logits[i] = f32::NAN,
            _ => sh[g.below(3 * k as u32) as usize] = bad,
        }
    }
    scene.sh.extend(sh);
}

/// A scene of `n` Gaussians, mostly normal ones with every awkward kind mixed in.
fn random_scene(g: &mut Gen, n: usize, degree: u32, cam: &Camera, awkward: bool) -> GaussianScene {
    let mut scene = GaussianScene { sh_degree: degree, ..GaussianScene::default() };
    for _ in 0..n {
        let kind = if awkward && g.below(3) == 0 { KINDS[g.below(KINDS.len() as u32) as usize] } else { Kind::Normal };
        push_gaussian(g, &mut scene, kind, cam);
    }
    scene
}

// ---------------------------------------------------------------------------------------------
// Comparisons.

/// `|got − want| ≤ tol · scale`, with a readable failure.
fn close(got: f64, want: f64, tol: f64, scale: f64) -> bool {
    (got - want).abs() <= tol * scale.max(f64::MIN_POSITIVE)
}

/// Where `x` (a tile-rect argument before truncation) is within `eps` of an integer.
fn near_integer(x: f64, eps: f64) -> bool {
    (x - x.round()).abs() <= eps
}

/// Whether any side of the reference's tile rectangle of `r` sits on a truncation knife edge
/// (the f32 and f64 arguments may land on either side).
fn rect_on_knife_edge(r: &ProjectedGaussian) -> bool {
    let radius = f64::from(r.radius);
    (0..2).any(|a| {
        let m = r.mean2d[a] - 0.5;
        near_integer((m - radius) / 16.0, 1e-4) || near_integer((m + radius + 15.0) / 16.0, 1e-4)
    })
}

#[derive(Default, Debug)]
struct ProjectionStats {
    visible: usize,
    radius_differs: usize,
    rect_differs_with_radius: usize,
    rect_on_knife_edge: usize,
    max_rel_mean2d: f64,
    max_rel_conic: f64,
    max_rel_depth: f64,
    max_abs_color: f64,
}

/// Compares the GPU projection against the reference; panics with the first real mismatch.
fn compare_projection(gpu: &GpuProjection, want: &[ProjectedGaussian], what: &str) -> ProjectionStats {
    assert_eq!(gpu.len(), want.len(), "{what}: record count");
    // Every record is written, culled or not: no NaN poison may survive in any field.
    for i in 0..gpu.len() {
        let floats = [gpu.depths[i], gpu.means2d[i][0], gpu.means2d[i][1], gpu.opacities[i]]
            .into_iter()
            .chain(gpu.conics[i])
            .chain(gpu.colors[i]);
        let words = [gpu.radii[i], gpu.tiles_touched[i], gpu.clamped[i], gpu.cull_reasons[i], gpu.depth_keys_lo[i]]
            .into_iter()
            .chain(gpu.tile_rects[i]);
        assert!(
            floats.into_iter().all(f32::is_finite) && words.into_iter().all(|w| w != 0x7FC0_0000),
            "{what}: Gaussian {i} has an unwritten (poisoned) field"
        );
    }
    let got = reference::gaussians_from_gpu(gpu);
    let mut st = ProjectionStats::default();
    for (i, (g, r)) in got.iter().zip(want).enumerate() {
        let ctx = || format!("{what}: Gaussian {i}\n  gpu {g:?}\n  ref {r:?}");
        assert_eq!(g.visible, r.visible, "visible flag differs: {}", ctx());
        if !r.visible {
            // The reference checks every input first; the GPU checks SH inputs in sh_color, so
            // a Gaussian with a bad SH coefficient may be culled for an earlier geometric reason.
            if r.cull != Some(CullReason::NonFinite) {
                assert_eq!(g.cull, r.cull, "cull reason differs: {}", ctx());
            }
            assert_eq!(gpu.tiles_touched[i], 0, "{}", ctx());
            continue;
        }
        st.visible += 1;
        let m_scale = r.mean2d[0].abs().max(r.mean2d[1].abs()).max(1.0);
        for a in 0..2 {
            let e = (g.mean2d[a] - r.mean2d[a]).abs() / m_scale;
            st.max_rel_mean2d = st.max_rel_mean2d.max(e);
            assert!(e <= 1e-4, "mean2d[{a}] rel error {e:e}: {}", ctx());
        }
        let c_scale = r.conic.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        for k in 0..3 {
            let e = (g.conic[k] - r.conic[k]).abs() / c_scale;
            st.max_rel_conic = st.max_rel_conic.max(e);
            assert!(e <= 1e-4, "conic[{k}] rel error {e:e}: {}", ctx());
        }
        // `g.depth` is the GPU's sort depth: the f32 depth plus the 16-bit sub-ulp key. The
        // f32 depth is the correctly rounded camera z (compensated dot product) and the key
        // places the exact value within 1/65536 ulp, so the depth order is the reference's.
        let z = gpu.depths[i];
        let e = (f64::from(z) - r.depth).abs() / r.depth.abs();
        st.max_rel_depth = st.max_rel_depth.max(e);
        let ulp = f64::from(f32::from_bits(z.to_bits() & 0x7f80_0000)) * f64::from(f32::EPSILON);
        assert!((f64::from(z) - r.depth).abs() <= 0.5 * ulp * (1.0 + 1e-6), "depth not correctly rounded: {}", ctx());
        let sub_ulp = (g.depth - r.depth).abs() / ulp;
        assert!(sub_ulp <= 2.0 / 65536.0, "sub-ulp depth key off by {sub_ulp:e} ulp: {}", ctx());
        for c in 0..3 {
            let e = (g.color[c] - r.color[c]).abs();
            st.max_abs_color = st.max_abs_color.max(e / r.color[c].abs().max(1.0));
            assert!(close(g.color[c], r.color[c], 1e-4, r.color[c].abs().max(1.0)), "colour[{c}]: {}", ctx());
            if (r.color[c] - 0.0).abs() > 1e-5 || r.clamped[c] {
                assert_eq!(g.clamped[c], r.clamped[c], "clamped[{c}]: {}", ctx());
            }
        }
        assert!(close(g.opacity, r.opacity, 1e-5, r.opacity.max(1e-3)), "opacity: {}", ctx());
        let dr = i64::from(g.radius) - i64::from(r.radius);
        assert!(dr.abs() <= 1, "radius differs by {dr}: {}", ctx());
        if dr != 0 {
            st.radius_differs += 1;
        }
        if g.tile_rect != r.tile_rect {
            if dr != 0 {
                st.rect_differs_with_radius += 1;
            } else {
                assert!(rect_on_knife_edge(r), "tile rect differs with equal radius: {}", ctx());
                st.rect_on_knife_edge += 1;
            }
        } else {
            assert_eq!(g.tiles_touched, r.tiles_touched, "{}", ctx());
        }
    }
    // f32 vs f64 flips a ceil or a trunc only on knife edges: a handful per 10k at most.
    let flips = st.radius_differs + st.rect_on_knife_edge;
    assert!(flips <= 2 + st.visible / 500, "{what}: {flips} radius/rect flips among {} visible: {st:?}", st.visible);
    st
}

#[derive(Default, Debug)]
struct ImageStats {
    max_rgb: f64,
    max_alpha: f64,
    max_rel_depth: f64,
    max_rel_median: f64,
    /// Pixels that differ beyond the tolerance (or in n_contrib) but whose reference blend
    /// came within the knife-edge margin of a threshold.
    knife_edge_pixels: usize,
}

/// Compares a GPU render against a reference image: rgb, alpha and final T within `tol`
/// (absolute), depth and median depth within `tol` relative, n_contrib equal. Pixels where
/// `edges` is set may differ (they are counted; at most `max_edge` of them).
fn compare_images(
    got: &RenderOutputs,
    want: &ReferenceImage,
    tol: f64,
    edges: Option<&[bool]>,
    max_edge: usize,
    what: &str,
) -> ImageStats {
    assert_eq!((got.width, got.height), (want.width, want.height), "{what}: size");
    let n = want.rgb.len();
    assert_eq!(got.rgb.len(), 3 * n, "{what}: rgb length");
    let mut st = ImageStats::default();
    let mut bad = Vec::new();
    for i in 0..n {
        let (x, y) = (i as u32 % want.width, i as u32 / want.width);
        let mut ok = true;
        let mut track = |e: f64, max: &mut f64| {
            ok &= e <= tol; // also false for NaN
            if e.is_nan() {
                *max = f64::NAN;
            } else if !max.is_nan() {
                *max = max.max(e);
            }
        };
        let mut max_rgb = st.max_rgb;
        for c in 0..3 {
            track((f64::from(got.rgb[3 * i + c]) - want.rgb[i][c]).abs(), &mut max_rgb);
        }
        let mut max_alpha = st.max_alpha;
        track((f64::from(got.alpha[i]) - want.alpha[i]).abs(), &mut max_alpha);
        let mut unused = 0.0;
        track((f64::from(got.final_t[i]) - want.final_t[i]).abs(), &mut unused);
        let rel = |g: f32, w: f64| (f64::from(g) - w).abs() / w.abs().max(1e-3);
        let mut max_depth = st.max_rel_depth;
        track(rel(got.depth[i], want.depth[i]), &mut max_depth);
        let mut max_median = st.max_rel_median;
        track(rel(got.median_depth[i], want.median_depth[i]), &mut max_median);
        ok &= got.n_contrib[i] == want.n_contrib[i];
        let edge = edges.is_some_and(|e| e[i]);
        if ok || !edge {
            (st.max_rgb, st.max_alpha, st.max_rel_depth, st.max_rel_median) =
                (max_rgb, max_alpha, max_depth, max_median);
        }
        if !ok {
            if edge {
                st.knife_edge_pixels += 1;
            } else {
                bad.push((x, y));
            }
        }
    }
    if !bad.is_empty() || st.knife_edge_pixels > max_edge {
        let (x, y) = bad.first().copied().unwrap_or((0, 0));
        let i = want.index(x, y);
        panic!(
            "{what}: {} pixels differ, {} more on knife edges (max {max_edge}); first ({x}, {y}): gpu rgb {:?} a {} z {} zmed {} n {} T {}; ref rgb {:?} a {} z {} zmed {} n {} T {}; {st:?}",
            bad.len(),
            st.knife_edge_pixels,
            got.rgb_at(x, y),
            got.alpha[i],
            got.depth[i],
            got.median_depth[i],
            got.n_contrib[i],
            got.final_t[i],
            want.rgb[i],
            want.alpha[i],
            want.depth[i],
            want.median_depth[i],
            want.n_contrib[i],
            want.final_t[i],
        );
    }
    st
}

fn f64s(c: [f32; 3]) -> [f64; 3] {
    c.map(f64::from)
}

// ---------------------------------------------------------------------------------------------
// (a) Projection.

#[test]
fn projection_matches_reference_on_random_scenes() {
    let ctx = common::ctx();
    let mut rng = common::Rng::for_test("projection_random");
    let mut g = Gen(&mut rng);
    let mut r = renderer();
    let cases: &[(usize, u32, u32, u32, Option<u32>)] = &[
        (1, 64, 48, 0, None),
        (10, 64, 48, 1, None),
        (257, 100, 75, 2, None),
        (1000, 200, 150, 3, None),
        (1000, 200, 150, 3, Some(1)),
        (10_000, 200, 150, 3, None),
        (3000, 97, 61, 0, None),
    ];
    let mut total = ProjectionStats::default();
    for &(n, w, h, degree, active) in cases {
        let cam = random_camera(&mut g, w, h);
        let scene = random_scene(&mut g, n, degree, &cam, true);
        let gpu_scene = GpuScene::upload(&ctx, &scene).unwrap();
        let got = r.project(&gpu_scene, &cam, &poisoned([0.0; 3], active)).unwrap();
        let want = reference::project(&scene, &cam, active.unwrap_or(degree)).unwrap();
        let st = compare_projection(&got, &want, &format!("n={n} {w}x{h} sh{degree} active {active:?}"));
        eprintln!("n={n} {w}x{h}: {st:?}");
        total.visible += st.visible;
        total.radius_differs += st.radius_differs;
        total.rect_on_knife_edge += st.rect_on_knife_edge;
        total.max_rel_mean2d = total.max_rel_mean2d.max(st.max_rel_mean2d);
        total.max_rel_conic = total.max_rel_conic.max(st.max_rel_conic);
        total.max_rel_depth = total.max_rel_depth.max(st.max_rel_depth);
        total.max_abs_color = total.max_abs_color.max(st.max_abs_color);
    }
    eprintln!("projection total: {total:?}");
    assert!(total.visible > 1000, "too few visible Gaussians to mean anything: {total:?}");
    common::assert_validation_clean(&ctx);
}

/// Every awkward kind alone, so each is certain to be exercised, and exact culling checks.
#[test]
fn projection_culls_like_the_reference() {
    let ctx = common::ctx();
    let mut rng = common::Rng::for_test("projection_culls");
    let mut g = Gen(&mut rng);
    let mut r = renderer();
    for kind in KINDS {
        let cam = random_camera(&mut g, 80, 64);
        let mut scene = GaussianScene { sh_degree: 3, ..GaussianScene::default() };
        for _ in 0..400 {
            push_gaussian(&mut g, &mut scene, kind, &cam);
        }
        let gpu_scene = GpuScene::upload(&ctx, &scene).unwrap();
        let got = r.project(&gpu_scene, &cam, &poisoned([0.0; 3], None)).unwrap();
        let want = reference::project(&scene, &cam, 3).unwrap();
        let st = compare_projection(&got, &want, &format!("{kind:?}"));
        eprintln!("{kind:?}: {st:?}");
        if kind == Kind::NonFinite {
            assert_eq!(st.visible, 0, "every Gaussian with a NaN/Inf must be culled");
        }
    }
    // Behind the camera and exactly at the near plane.
    let cam = Camera::new(64, 48, 50.0, 50.0, Mat4::IDENTITY);
    let mut scene = GaussianScene { sh_degree: 0, ..GaussianScene::default() };
    for z in [-1.0f32, 0.0, 0.1, 0.2, 0.2001, 1.0] {
        scene.means.push([0.0, 0.0, z]);
        scene.log_scales.push([-2.0; 3]);
        scene.quats.push([1.0, 0.0, 0.0, 0.0]);
        scene.opacity_logits.push(0.0);
        scene.sh.extend([0.1, 0.2, 0.3]);
    }
    let gpu_scene = GpuScene::upload(&ctx, &scene).unwrap();
    let got = r.project(&gpu_scene, &cam, &poisoned([0.0; 3], None)).unwrap();
    let vis: Vec<bool> = (0..got.len()).map(|i| got.visible(i)).collect();
    assert_eq!(vis, [false, false, false, false, true, true]);
    assert_eq!(got.cull_reason(0), Some(CullReason::NearPlane));
    common::assert_validation_clean(&ctx);
}

// ---------------------------------------------------------------------------------------------
// (b) Blending: the GPU's own projection, blended by the reference.

#[test]
fn blend_matches_reference_rasterize_of_gpu_projection() {
    let ctx = common::ctx();
    let mut rng = common::Rng::for_test("blend_vs_rasterize");
    let mut g = Gen(&mut rng);
    let mut r = renderer();
    let cases: &[(usize, u32, u32, u32)] =
        &[(1, 64, 48, 0), (50, 64, 48, 1), (500, 100, 75, 3), (3000, 200, 150, 3), (10_000, 160, 120, 0)];
    for &(n, w, h, degree) in cases {
        let cam = random_camera(&mut g, w, h);
        let scene = random_scene(&mut g, n, degree, &cam, true);
        let bg = [g.range(0.0, 1.0), g.range(0.0, 1.0), g.range(0.0, 1.0)];
        let gpu_scene = GpuScene::upload(&ctx, &scene).unwrap();
        let out = r.render(&gpu_scene, &cam, &poisoned(bg, None)).unwrap();
        let proj = r.download_projection().unwrap();
        let projected = reference::gaussians_from_gpu(&proj);
        let want = reference::rasterize(&projected, w, h, f64s(bg), 16);
        // Same projection on both sides: only the blend's f32 arithmetic differs, so a pixel
        // may differ only where its walk passes within 1e-5 of a threshold.
        // At most 1 in 2000 pixels (at least 2) on a knife edge may differ: 10,000 Gaussians
        // at 160x120 gave 3 on seed 1797484760831887527, every one within 1e-5 of a threshold.
        let edges = common::knife_edges(&projected, w, h, 1e-5);
        let max_edge = (w * h / 2000).max(2) as usize;
        let st = compare_images(&out, &want, 1e-4, Some(&edges), max_edge, &format!("n={n} {w}x{h}"));
        eprintln!("n={n} {w}x{h} isect {}: {st:?}", out.num_intersections);
    }
    common::assert_validation_clean(&ctx);
}

// ---------------------------------------------------------------------------------------------
// (d) Edge cases.

fn one_gaussian(mean: [f32; 3], sigma: f32, opacity: f32, rgb: [f32; 3]) -> GaussianScene {
    let c0 = reference::sh::SH_C0 as f32;
    GaussianScene {
        means: vec![mean],
        log_scales: vec![[sigma.ln(); 3]],
        quats: vec![[1.0, 0.0, 0.0, 0.0]],
        opacity_logits: vec![(opacity / (1.0 - opacity)).ln()],
        sh_degree: 0,
        sh: rgb.map(|c| (c - 0.5) / c0).to_vec(),
        extra: Vec::new(),
    }
}

/// GPU render and reference render of `scene`, compared.
fn render_both(scene: &GaussianScene, cam: &Camera, bg: [f32; 3], what: &str) -> RenderOutputs {
    let ctx = common::ctx();
    let gpu_scene = GpuScene::upload(&ctx, scene).unwrap();
    let (out, gpu_projection) = {
        let mut r = renderer();
        let out = r.render(&gpu_scene, cam, &poisoned(bg, None)).unwrap();
        (out, r.project(&gpu_scene, cam, &poisoned(bg, None)).unwrap())
    };
    let projected = reference::project(scene, cam, scene.sh_degree).unwrap();
    let want = reference::rasterize(&projected, cam.width, cam.height, f64s(bg), 16);
    // The projections differ in f32 rounding (~1e-6 relative), so knife edges are wider.
    let mut edges = common::knife_edges(&projected, cam.width, cam.height, 1e-4);
    // A radius or tile-rectangle flip (f32 vs f64 on a truncation's knife edge, bounded in the
    // projection tests) bins a Gaussian into a tile on one side only: the tile's pixels may then
    // differ (its 3σ cut) and count the extra list entry in n_contrib; they are left out, beyond
    // the knife-edge budget (seed 1797420936347662937 had a 761-pixel tile of such a flip).
    let flipped = binning_differs(&gpu_projection, &projected, cam.width, cam.height);
    let flipped_pixels = flipped.iter().filter(|&&f| f).count();
    for (e, f) in edges.iter_mut().zip(&flipped) {
        *e |= *f;
    }
    compare_images(&out, &want, 1e-4, Some(&edges), 2 + want.rgb.len() / 1000 + flipped_pixels, what);
    out
}

/// Pixels of the tiles whose list of Gaussians (as sets) differs between the GPU's projection
/// and the reference's.
fn binning_differs(gpu: &GpuProjection, want: &[ProjectedGaussian], width: u32, height: u32) -> Vec<bool> {
    let grid = reference::tile_grid(width, height, 16);
    let lists = reference::tile_lists(want, grid);
    let mut out = vec![false; (width * height) as usize];
    for ty in 0..grid[1] {
        for tx in 0..grid[0] {
            let mut reference_set = lists[(ty * grid[0] + tx) as usize].clone();
            reference_set.sort_unstable();
            let gpu_set: Vec<usize> = (0..gpu.len())
                .filter(|&i| {
                    let [x0, y0, x1, y1] = gpu.tile_rects[i];
                    gpu.tiles_touched[i] > 0 && (x0..x1).contains(&tx) && (y0..y1).contains(&ty)
                })
                .collect();
            if gpu_set != reference_set {
                for y in ty * 16..((ty + 1) * 16).min(height) {
                    for x in tx * 16..((tx + 1) * 16).min(width) {
                        out[(y * width + x) as usize] = true;
                    }
                }
            }
        }
    }
    out
}

#[test]
fn edge_cases() {
    let ctx = common::ctx();
    let bg = [0.25, 0.5, 0.75];
    let empty = GaussianScene::default();
    for (w, h) in [(64, 48), (1, 1), (17, 33), (200, 150)] {
        let cam = Camera::new(w, h, 40.0, 40.0, Mat4::IDENTITY);
        let out = render_both(&empty, &cam, bg, &format!("no Gaussians {w}x{h}"));
        assert!(out.rgb.chunks(3).all(|p| p == bg), "background everywhere");
        assert!(out.n_contrib.iter().all(|&n| n == 0));
        assert_eq!(out.num_intersections, 0);
    }
    let single = one_gaussian([0.0, 0.0, 3.0], 0.3, 0.8, [0.9, 0.2, 0.1]);
    for (w, h) in [(64, 48), (1, 1), (2, 1), (17, 33), (16, 16), (31, 47), (200, 150)] {
        let cam = Camera::new(w, h, 40.0, 40.0, Mat4::IDENTITY);
        let out = render_both(&single, &cam, bg, &format!("one Gaussian {w}x{h}"));
        let centre = out.index(w / 2, h / 2);
        assert!(out.alpha[centre] > 0.5, "{w}x{h}: the Gaussian covers the centre");
    }
    // Looking away: everything culled, background only.
    let mut rng = common::Rng::for_test("edge_cases");
    let mut g = Gen(&mut rng);
    let toward = random_camera(&mut g, 64, 48);
    let scene = random_scene(&mut g, 2000, 1, &toward, false);
    let away = Camera::look_at(64, 48, 50.0, 50.0, Vec3::new(0.0, 0.0, 10.0), Vec3::new(0.0, 0.0, 20.0), Vec3::Y);
    let out = render_both(&scene, &away, bg, "looking away");
    assert!(out.rgb.chunks(3).all(|p| p == bg));
    assert_eq!(out.num_intersections, 0);
    // Renders of different sizes and scene sizes in a row reuse and grow the buffers.
    let big = random_scene(&mut g, 5000, 2, &toward, false);
    for (scene, w, h) in [(&big, 64, 48), (&single, 200, 150), (&big, 160, 120), (&empty, 64, 48), (&big, 97, 61)] {
        let mut cam = toward;
        cam.width = w;
        cam.height = h;
        cam.cx = w as f32 / 2.0;
        cam.cy = h as f32 / 2.0;
        render_both(scene, &cam, bg, &format!("sequence {w}x{h} n={}", scene.len()));
    }
    common::assert_validation_clean(&ctx);
}

#[test]
fn bad_arguments_are_errors() {
    let ctx = common::ctx();
    let scene = GpuScene::upload(&ctx, &one_gaussian([0.0, 0.0, 3.0], 0.3, 0.8, [0.9, 0.2, 0.1])).unwrap();
    let mut r = renderer();
    let mut cam = Camera::new(64, 48, 40.0, 40.0, Mat4::IDENTITY);
    cam.fx = f32::NAN;
    assert!(r.render(&scene, &cam, &RenderOptions::default()).is_err());
    cam.fx = -1.0;
    assert!(r.render(&scene, &cam, &RenderOptions::default()).is_err());
    let cam = Camera::new(64, 48, 40.0, 40.0, Mat4::IDENTITY);
    let bad_bg = RenderOptions { background: [f32::NAN, 0.0, 0.0], ..RenderOptions::default() };
    assert!(r.render(&scene, &cam, &bad_bg).is_err());
    // A zero-sized image renders nothing.
    let zero = Camera::new(0, 10, 40.0, 40.0, Mat4::IDENTITY);
    let out = r.render(&scene, &zero, &RenderOptions::default()).unwrap();
    assert!(out.rgb.is_empty());
    // An inconsistent scene is refused at upload.
    let mut broken = one_gaussian([0.0, 0.0, 3.0], 0.3, 0.8, [0.9, 0.2, 0.1]);
    broken.sh.pop();
    assert!(GpuScene::upload(&ctx, &broken).is_err());
    common::assert_validation_clean(&ctx);
}

// ---------------------------------------------------------------------------------------------
// (c) End to end: GPU render vs reference::render on scenes built away from thresholds.

/// Drops the Gaussians whose GPU and reference projections disagree on the radius or the tile
/// rectangle (a ceil or trunc on a knife edge, where f32 and f64 may differ by design), so
/// that the end-to-end comparison tests the renderer rather than those edges. Returns how many
/// were dropped.
fn away_from_rect_edges(scene: &mut GaussianScene, cam: &Camera, r: &mut Renderer) -> usize {
    let ctx = common::ctx();
    let gpu = r.project(&GpuScene::upload(&ctx, scene).unwrap(), cam, &RenderOptions::default()).unwrap();
    let want = reference::project(scene, cam, scene.sh_degree).unwrap();
    let got = reference::gaussians_from_gpu(&gpu);
    let keep: Vec<bool> =
        got.iter().zip(&want).map(|(g, w)| g.radius == w.radius && g.tile_rect == w.tile_rect).collect();
    let k = sh_coeffs(scene.sh_degree) * 3;
    let mut out = GaussianScene { sh_degree: scene.sh_degree, ..GaussianScene::default() };
    for (i, _) in keep.iter().enumerate().filter(|(_, &k)| k) {
        out.means.push(scene.means[i]);
        out.log_scales.push(scene.log_scales[i]);
        out.quats.push(scene.quats[i]);
        out.opacity_logits.push(scene.opacity_logits[i]);
        out.sh.extend_from_slice(&scene.sh[i * k..(i + 1) * k]);
    }
    let dropped = scene.len() - out.len();
    *scene = out;
    dropped
}

#[test]
fn render_matches_reference_end_to_end() {
    let ctx = common::ctx();
    let mut rng = common::Rng::for_test("render_end_to_end");
    let mut g = Gen(&mut rng);
    let cases: &[(usize, u32, u32, u32, bool)] = &[
        (1, 64, 48, 0, false),
        (200, 64, 48, 3, false),
        (2000, 160, 120, 3, true),
        (5000, 200, 150, 1, false),
        (10_000, 100, 75, 0, true),
    ];
    for &(n, w, h, degree, awkward) in cases {
        let cam = random_camera(&mut g, w, h);
        let mut scene = random_scene(&mut g, n, degree, &cam, awkward);
        let dropped = away_from_rect_edges(&mut scene, &cam, &mut renderer());
        let bg = [g.range(0.0, 1.0), g.range(0.0, 1.0), g.range(0.0, 1.0)];
        let gpu_scene = GpuScene::upload(&ctx, &scene).unwrap();
        let out = renderer().render(&gpu_scene, &cam, &poisoned(bg, None)).unwrap();
        let projected = reference::project(&scene, &cam, degree).unwrap();
        let want = reference::rasterize(&projected, w, h, f64s(bg), 16);
        let edges = common::knife_edges(&projected, w, h, 1e-4);
        let st =
            compare_images(&out, &want, 1e-4, Some(&edges), 2 + (w * h) as usize / 1000, &format!("n={n} {w}x{h}"));
        eprintln!("end to end n={n} {w}x{h} (dropped {dropped} on rect edges): {st:?}");
    }
    common::assert_validation_clean(&ctx);
}

/// A frame whose buffers exceed the device's storage-buffer range is refused with the
/// buffer's name (lavapipe: 128 MiB; a 4096×4096 RGB image needs 192 MiB).
#[test]
fn oversized_buffers_are_named_errors() {
    let ctx = common::ctx();
    let scene = GpuScene::upload(&ctx, &one_gaussian([0.0, 0.0, 3.0], 0.3, 0.8, [0.9, 0.2, 0.1])).unwrap();
    let (w, h) = (4096u32, 4096u32);
    let color_bytes = 12 * u64::from(w) * u64::from(h);
    if color_bytes <= u64::from(ctx.info().max_storage_buffer_range) {
        eprintln!("device storage-buffer range is large enough for {w}x{h}; nothing to refuse");
        return;
    }
    let cam = Camera::new(w, h, 2000.0, 2000.0, Mat4::IDENTITY);
    let err = renderer().render(&scene, &cam, &RenderOptions::default()).expect_err("must be refused");
    let msg = err.to_string();
    assert!(msg.contains("out_color") && msg.contains("storage-buffer range"), "{msg}");
    // The renderer still works afterwards.
    let cam = Camera::new(64, 48, 40.0, 40.0, Mat4::IDENTITY);
    render_both(&one_gaussian([0.0, 0.0, 3.0], 0.3, 0.8, [0.9, 0.2, 0.1]), &cam, [0.0; 3], "after refusal");
    common::assert_validation_clean(&ctx);
}

/// The embedding path: `prepare_frame` + `record_frame` into a caller's `Recorder` and caller
/// buffers gives bit for bit `Renderer::render`'s colour and depth, at the exact intersection
/// capacity and at a larger one (sentinel keys behind every tile); a too small capacity is
/// reported as an overflow after the submission, and bad buffers are errors.
#[test]
fn record_frame_into_caller_buffers_equals_render() {
    use vksplat::vk::{Buffer, Recorder};
    let mut rng = common::Rng::for_test("record_frame");
    let mut g = Gen(&mut rng);
    let mut r = renderer();
    let ctx = r.context().clone();
    let cam = random_camera(&mut g, 100, 70);
    let scene = random_scene(&mut g, 3000, 1, &cam, true);
    let gpu = GpuScene::upload(&ctx, &scene).unwrap();
    let opts = poisoned([0.25, 0.5, 1.0], None);
    let want = r.render(&gpu, &cam, &opts).unwrap();
    let m = want.num_intersections;
    assert!(m > 0, "the scene should cover some tiles");
    let p = (cam.width * cam.height) as usize;
    let color = Buffer::with_len::<f32>(&ctx, "caller color", 3 * p + 5).unwrap();
    let depth = Buffer::with_len::<f32>(&ctx, "caller depth", p).unwrap();
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<u32>>();
    for capacity in [m, 2 * m + 7, m / 2] {
        let plan = r.prepare_frame(&gpu, &cam, &opts, capacity.max(1)).unwrap();
        let mut rec = Recorder::new(&ctx).unwrap();
        rec.fill(&color, 0x7FC0_0000, None).unwrap();
        r.record_frame(&mut rec, &gpu, &plan, &color, Some(&depth)).unwrap();
        rec.submit_and_wait().unwrap();
        drop(rec);
        let status = r.frame_status(&plan).unwrap();
        assert_eq!(status.num_intersections, m, "capacity {capacity}");
        assert_eq!(status.overflowed, capacity < m, "capacity {capacity}");
        if !status.overflowed {
            assert_eq!(bits(&color.download::<f32>(3 * p).unwrap()), bits(&want.rgb), "colour, capacity {capacity}");
            assert_eq!(bits(&depth.download::<f32>(p).unwrap()), bits(&want.depth), "depth, capacity {capacity}");
        }
    }
    // Colour only, no depth buffer.
    let plan = r.prepare_frame(&gpu, &cam, &opts, m).unwrap();
    let mut rec = Recorder::new(&ctx).unwrap();
    r.record_frame(&mut rec, &gpu, &plan, &color, None).unwrap();
    rec.submit_and_wait().unwrap();
    drop(rec);
    assert_eq!(bits(&color.download::<f32>(3 * p).unwrap()), bits(&want.rgb));
    // Bad buffers and plans are errors.
    let small = Buffer::with_len::<f32>(&ctx, "small", 3 * p - 1).unwrap();
    let mut rec = Recorder::new(&ctx).unwrap();
    let err = r.record_frame(&mut rec, &gpu, &plan, &small, None).unwrap_err().to_string();
    assert!(err.contains("small") && err.contains("bytes"), "{err}");
    let err = r.record_frame(&mut rec, &gpu, &plan, &color, Some(&small)).err();
    assert!(err.is_none(), "a depth buffer of >= p floats is enough");
    drop(rec);
    let other = GpuScene::upload(&ctx, &one_gaussian([0.0, 0.0, 3.0], 0.1, 0.5, [1.0; 3])).unwrap();
    let mut rec = Recorder::new(&ctx).unwrap();
    assert!(r.record_frame(&mut rec, &other, &plan, &color, None).is_err());
    drop(rec);
    assert!(r.prepare_frame(&gpu, &cam, &opts, 0).is_err());
    common::assert_validation_clean(&ctx);
}

/// The forward blends' workgroup shape (256 invocations of one pixel on a GPU, a subgroup of
/// many pixels each on a CPU device) changes nothing in the images: each pixel is blended by one
/// invocation in list order. Both shapes and a middle one run here, 3DGS and 2DGS, bit for bit.
#[test]
fn blend_workgroup_shapes_give_identical_images() {
    let ctx = common::ctx();
    let mut rng = common::Rng::for_test("blend_workgroup_shapes");
    let mut g = Gen(&mut rng);
    let cam = random_camera(&mut g, 83, 61);
    let scene = random_scene(&mut g, 3000, 2, &cam, true);
    let bits = |o: &RenderOutputs| -> Vec<u32> {
        [&o.rgb, &o.alpha, &o.depth, &o.median_depth, &o.final_t, &o.normal, &o.distortion]
            .into_iter()
            .flat_map(|v| v.iter().map(|x| x.to_bits()))
            .chain(o.n_contrib.iter().copied())
            .collect()
    };
    let mut r = Renderer::new(&ctx).unwrap();
    for kind in [SplatKind::Gaussian3d, SplatKind::Surfel2d] {
        let gpu_scene = GpuScene::upload_as(&ctx, &scene, kind).unwrap();
        let mut images = Vec::new();
        for wg in [Some(256), Some(64), Some(8), None] {
            r.set_blend_workgroup(wg).unwrap();
            let out = r.render(&gpu_scene, &cam, &poisoned([0.2, 0.3, 0.4], None)).unwrap();
            assert!(out.rgb.iter().all(|v| v.is_finite()), "{kind:?} wg {wg:?}: non-finite colour");
            images.push((wg, bits(&out)));
        }
        for (wg, img) in &images[1..] {
            assert!(img == &images[0].1, "{kind:?}: blend workgroup {wg:?} differs from 256");
        }
    }
    common::assert_validation_clean(&ctx);
}

/// The 3DGS blend's alpha boxes (`Renderer::set_alpha_bounds`: on the CPU shape each Gaussian
/// visits only the pixel slots its box, outside which alpha < 1/255, touches) leave out only
/// pixels that would skip it: every output is the same bits with them off. Scenes: the
/// awkward mix (tiny to huge, degenerate, non-finite, on tile borders) and a dense one of small,
/// faint (opacities from below 1/255 up) and needle-like Gaussians, where most (pixel, Gaussian)
/// pairs are left out; and the real donut from the golden view at 64×48, where the walks of
/// 2026-12-16 (a dynamic slot index) stopped two pixels early in one subgroup and left the
/// second subgroup of a 16-invocation workgroup NaN on lavapipe. In the device's shape and
/// workgroups of 16, 32 and 64 (one to sixteen subgroups, several pixels per invocation).
#[test]
fn alpha_bounds_give_identical_images() {
    let ctx = common::ctx();
    let mut rng = common::Rng::for_test("alpha_bounds_images");
    let mut g = Gen(&mut rng);
    let bits = |o: &RenderOutputs| -> Vec<u32> {
        [&o.rgb, &o.alpha, &o.depth, &o.median_depth, &o.final_t]
            .into_iter()
            .flat_map(|v| v.iter().map(|x| x.to_bits()))
            .chain(o.n_contrib.iter().copied())
            .collect()
    };
    let cam = random_camera(&mut g, 83, 61);
    let awkward = random_scene(&mut g, 3000, 2, &cam, true);
    let dense_cam = random_camera(&mut g, 100, 75);
    let mut dense = random_scene(&mut g, 4000, 1, &dense_cam, false);
    for i in 0..dense.len() {
        dense.log_scales[i] = [0; 3].map(|_| g.range(0.002f32.ln(), 0.04f32.ln()));
        if g.below(4) == 0 {
            dense.log_scales[i][g.below(3) as usize] += 3.0; // a needle or a thin disc
        }
        dense.opacity_logits[i] = g.range(-6.5, 6.0); // opacity 0.0015 .. 0.9975
    }
    let donut_path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/3dgs-ply-donut-sh0/donut_fused.ply");
    let donut = vksplat::io::load_ply(&donut_path).unwrap_or_else(|e| panic!("{e}")).scene;
    let donut_cam = donut.orbit_camera(64, 48, 30.0, 20.0);
    let mut r = Renderer::new(&ctx).unwrap();
    for (what, scene, cam) in
        [("awkward", &awkward, &cam), ("dense", &dense, &dense_cam), ("donut", &donut, &donut_cam)]
    {
        let gpu_scene = GpuScene::upload(&ctx, scene).unwrap();
        for wg in [None, Some(16), Some(32), Some(64)] {
            r.set_blend_workgroup(wg).unwrap();
            let mut images = Vec::new();
            for on in [true, false] {
                r.set_alpha_bounds(on).unwrap();
                let out = r.render(&gpu_scene, cam, &poisoned([0.2, 0.3, 0.4], None)).unwrap();
                assert!(out.rgb.iter().all(|v| v.is_finite()), "{what} wg {wg:?}: non-finite colour");
                images.push(bits(&out));
            }
            assert!(images[0] == images[1], "{what}, blend workgroup {wg:?}: the alpha boxes change the image");
        }
    }
    common::assert_validation_clean(&ctx);
}
