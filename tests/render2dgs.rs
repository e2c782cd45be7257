//! The GPU 2DGS (surfel) forward against the f64 reference (`reference::render2dgs`), stage by
//! stage as tests/render.rs does for 3DGS: the projection (project_2dgs + the shared sh_color)
//! on random scenes full of awkward surfels (behind the camera, edge-on, on tile borders, huge,
//! tiny, zero scale, NaN/Inf), the blend (the GPU's own projection fed to
//! `reference::rasterize_surfels`), and end-to-end renders; plus analytic plane and sphere
//! scenes (depth and normal against the true surface). Every output buffer is poisoned with
//! NaN bits first.

mod common;

use common::{renderer, Gen};

use glam::{Mat4, Quat, Vec3};
use vksplat::camera::Camera;
use vksplat::reference::render2dgs::{project_surfels, rasterize_surfels, ProjectedSurfel, SurfelImage};
use vksplat::reference::{surfels_from_gpu, CullReason};
use vksplat::render::{GpuProjection, GpuScene, RenderOptions, RenderOutputs};
use vksplat::scene::{sh_coeffs, GaussianScene, SplatKind};

fn poisoned(background: [f32; 3]) -> RenderOptions {
    RenderOptions { background, active_sh_degree: None, poison: true, antialiased: false }
}

fn upload(scene: &GaussianScene) -> GpuScene {
    GpuScene::upload_as(&common::ctx(), scene, SplatKind::Surfel2d).unwrap()
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Kind {
    Normal,
    Wide,
    TileBorder,
    Huge,
    Tiny,
    /// Normal almost perpendicular to the view ray (within ~1e-3 rad).
    EdgeOn,
    /// One or both tangent scales e^-200 (0 in f32).
    ZeroScale,
    NonFinite,
}

const KINDS: [Kind; 8] = [
    Kind::Normal,
    Kind::Wide,
    Kind::TileBorder,
    Kind::Huge,
    Kind::Tiny,
    Kind::EdgeOn,
    Kind::ZeroScale,
    Kind::NonFinite,
];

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

fn camera_centre(cam: &Camera) -> Vec3 {
    cam.world_to_camera.inverse().transform_point3(Vec3::ZERO)
}

fn push_surfel(g: &mut Gen, scene: &mut GaussianScene, kind: Kind, cam: &Camera) {
    let mut mean = [g.range(-1.5, 1.5), g.range(-1.5, 1.5), g.range(-1.5, 1.5)];
    let mut log_scale = [g.range((0.01f32).ln(), (0.3f32).ln()), g.range((0.01f32).ln(), (0.3f32).ln()), 0.0];
    let mut quat = [g.range(-1.0, 1.0), g.range(-1.0, 1.0), g.range(-1.0, 1.0), g.range(-1.0, 1.0)];
    match kind {
        Kind::Wide => mean = mean.map(|v| v * 6.0),
        Kind::TileBorder => {
            let u = 16.0 * g.below(cam.width.div_ceil(16) + 1) as f32;
            let v = 16.0 * g.below(cam.height.div_ceil(16) + 1) as f32;
            let z = g.range(1.0, 6.0);
            let p_cam = Vec3::new((u - cam.cx) / cam.fx * z, (v - cam.cy) / cam.fy * z, z);
            mean = cam.world_to_camera.inverse().transform_point3(p_cam).to_array();
        }
        Kind::Huge => log_scale = [g.range(0.5, 3.0), g.range(0.5, 3.0), 0.0],
        Kind::Tiny => log_scale = [g.range(-10.0, -6.0), g.range(-10.0, -6.0), 0.0],
        Kind::EdgeOn => {
            // A frame whose normal is perpendicular to the view ray, tilted by ~1e-3.
            let ray = (Vec3::from(mean) - camera_centre(cam)).normalize();
            let side = ray.cross(Vec3::new(g.range(-1.0, 1.0), 1.0, g.range(-1.0, 1.0))).normalize();
            let normal = (side + ray * g.range(-1e-3, 1e-3)).normalize();
            let spin = Quat::from_axis_angle(normal, g.range(0.0, 6.0));
            let q = spin * Quat::from_rotation_arc(Vec3::Z, normal);
            quat = [q.w, q.x, q.y, q.z];
        }
        Kind::ZeroScale => {
            log_scale[g.below(2) as usize] = -200.0;
            if g.below(2) == 0 {
                log_scale = [-200.0, -200.0, 0.0];
            }
        }
        _ => {}
    }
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
            1 => scene.log_scales[i][g.below(2) as usize] = if bad.is_nan() { bad } else { f32::INFINITY },
            2 => scene.quats[i][g.below(4) as usize] = bad,
            3 => scene.opacity_logits[i] = f32::NAN,
            _ => sh[g.below(3 * k as u32) as usize] = bad,
        }
    } else if g.below(4) == 0 {
        // The ignored third log-scale may hold anything.
        let i = scene.means.len() - 1;
        scene.log_scales[i][2] = [f32::NAN, f32::INFINITY, 1e30][g.below(3) as usize];
    }
    scene.sh.extend(sh);
}

fn random_scene(g: &mut Gen, n: usize, degree: u32, cam: &Camera, awkward: bool) -> GaussianScene {
    let mut scene = GaussianScene { sh_degree: degree, ..GaussianScene::default() };
    for _ in 0..n {
        let kind = if awkward && g.below(3) == 0 { KINDS[g.below(KINDS.len() as u32) as usize] } else { Kind::Normal };
        push_surfel(g, &mut scene, kind, cam);
    }
    scene
}

// ---------------------------------------------------------------------------------------------
// Projection.

#[derive(Default, Debug)]
struct ProjectionStats {
    visible: usize,
    /// Visible on one side only: culled as edge-on / degenerate box on a knife edge.
    cull_flips: usize,
    radius_differs: usize,
    rect_differs: usize,
    max_rel_mean2d: f64,
    max_rel_transform: f64,
    max_abs_normal: f64,
    max_abs_color: f64,
}

/// Whether the reference surfel sits where f32 may cull differently: nearly edge-on
/// (|cos| ≤ 1e-5 of |p|) or a box determinant d near 0.
fn near_cull_edge(r: &ProjectedSurfel, scene: &GaussianScene, i: usize, cam: &Camera) -> bool {
    let _ = r;
    // Recompute cos and d in f64 from the parameters (the record of a culled surfel is empty).
    let mean = Vec3::from(scene.means[i]).as_dvec3();
    let w = cam.world_to_camera.as_dmat4();
    let p = w.transform_point3(mean);
    let q = scene.quats[i].map(f64::from);
    let Some(rot) = vksplat::reference::render3dgs::rotation_from_quat(q) else { return false };
    let n = w.transform_vector3(glam::DVec3::new(rot[0][2], rot[1][2], rot[2][2]));
    let cos = p.dot(n) / p.length();
    let tz = |k: usize, s: f64| w.transform_vector3(glam::DVec3::new(rot[0][k], rot[1][k], rot[2][k])).z * s;
    let s = [0, 1].map(|k| f64::from(scene.log_scales[i][k]).exp());
    let d = 9.0 * (tz(0, s[0]).powi(2) + tz(1, s[1]).powi(2)) - p.z * p.z;
    cos.abs() <= 1e-5 || d.abs() <= 1e-4 * p.z * p.z
}

fn compare_projection(
    gpu: &GpuProjection,
    want: &[ProjectedSurfel],
    scene: &GaussianScene,
    cam: &Camera,
    what: &str,
) -> ProjectionStats {
    assert_eq!(gpu.len(), want.len(), "{what}: record count");
    assert_eq!(gpu.kind, SplatKind::Surfel2d);
    for i in 0..gpu.len() {
        let floats = [gpu.depths[i], gpu.means2d[i][0], gpu.means2d[i][1], gpu.opacities[i]]
            .into_iter()
            .chain(gpu.normals[i])
            .chain(gpu.transforms[i])
            .chain(gpu.colors[i]);
        let words = [gpu.radii[i], gpu.tiles_touched[i], gpu.clamped[i], gpu.cull_reasons[i], gpu.depth_keys_lo[i]]
            .into_iter()
            .chain(gpu.tile_rects[i]);
        assert!(
            floats.into_iter().all(f32::is_finite) && words.into_iter().all(|w| w != 0x7FC0_0000),
            "{what}: surfel {i} has an unwritten (poisoned) field"
        );
    }
    let got = surfels_from_gpu(gpu);
    let mut st = ProjectionStats::default();
    for (i, (g, r)) in got.iter().zip(want).enumerate() {
        let ctx = || format!("{what}: surfel {i}\n  gpu {g:?}\n  ref {r:?}");
        if g.visible != r.visible {
            let culled_degenerate = [g.cull, r.cull].contains(&Some(CullReason::DegenerateCovariance));
            assert!(
                culled_degenerate && near_cull_edge(r, scene, i, cam),
                "visible flag differs off a knife edge: {}",
                ctx()
            );
            st.cull_flips += 1;
            continue;
        }
        if !r.visible {
            if r.cull != Some(CullReason::NonFinite) && g.cull != Some(CullReason::DegenerateCovariance) {
                assert_eq!(g.cull, r.cull, "cull reason differs: {}", ctx());
            }
            assert_eq!(gpu.tiles_touched[i], 0, "{}", ctx());
            continue;
        }
        st.visible += 1;
        // Depth: correctly rounded centre z (compensated dot product), as 3DGS.
        let z = gpu.depths[i];
        let ulp = f64::from(f32::from_bits(z.to_bits() & 0x7f80_0000)) * f64::from(f32::EPSILON);
        assert!((f64::from(z) - r.depth).abs() <= 0.5 * ulp * (1.0 + 1e-6), "depth not correctly rounded: {}", ctx());
        // Transform rows, relative to each row's size or, where K's two terms cancel
        // (f·x + c·z for a centre near the image border), to the size of those terms.
        let pp = [f64::from(cam.cx).abs(), f64::from(cam.cy).abs(), 0.0];
        for (row, pp_row) in pp.iter().enumerate() {
            let row_max = r.transform[row].iter().fold(0.0f64, |m, v| m.max(v.abs()));
            for c in 0..3 {
                let terms = r.transform[row][c].abs() + 2.0 * pp_row * r.transform[2][c].abs();
                let scale = row_max.max(terms);
                let e = (g.transform[row][c] - r.transform[row][c]).abs() / scale.max(1e-30);
                st.max_rel_transform = st.max_rel_transform.max(e);
                assert!(e <= 1e-5, "transform[{row}][{c}] rel error {e:e}: {}", ctx());
            }
        }
        let mut normal_flip = false;
        for c in 0..3 {
            let e = (g.normal[c] - r.normal[c]).abs();
            normal_flip |= e > 1.0;
            if !normal_flip {
                st.max_abs_normal = st.max_abs_normal.max(e);
            }
        }
        if normal_flip {
            assert!(near_cull_edge(r, scene, i, cam), "normal orientation differs off edge-on: {}", ctx());
            st.cull_flips += 1;
        } else {
            assert!(st.max_abs_normal <= 1e-5, "normal: {}", ctx());
        }
        // Box centre and extent divide by d = 9(Tw.x² + Tw.y²) − Tw.z², which cancels when the
        // 3σ ellipse nearly reaches the camera plane (a box of 10⁴+ pixels): the error bound
        // scales with the condition number of d.
        let tw = r.transform[2];
        let (a2, b2) = (9.0 * (tw[0] * tw[0] + tw[1] * tw[1]), tw[2] * tw[2]);
        let cond = ((a2 + b2) / (a2 - b2).abs()).max(1.0);
        // The centre is a ratio of products of the transform's rows: its f32 error scales with
        // the pixel size of the terms that cancel, |Tu|/|Tw| and |Tv|/|Tw|, not only with the
        // result (a surfel near pixel (0.4, -1.3) with |Tu|/|Tw| ≈ 40 was 2.9e-5 px off).
        let norm = |v: [f64; 3]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        let tw_norm = norm(tw).max(1e-300);
        let terms = (norm(r.transform[0]) / tw_norm).max(norm(r.transform[1]) / tw_norm);
        let m_scale = r.mean2d[0].abs().max(r.mean2d[1].abs()).max(r.extent[0].max(r.extent[1])).max(terms).max(1.0);
        for a in 0..2 {
            let e = (g.mean2d[a] - r.mean2d[a]).abs() / m_scale / cond;
            st.max_rel_mean2d = st.max_rel_mean2d.max(e);
            assert!(e <= 1e-5, "mean2d[{a}] rel error {e:e} / cond {cond:e}: {}", ctx());
        }
        for c in 0..3 {
            let e = (g.color[c] - r.color[c]).abs();
            st.max_abs_color = st.max_abs_color.max(e);
            assert!(e <= 1e-4 * r.color[c].abs().max(1.0), "colour[{c}]: {}", ctx());
        }
        assert!((g.opacity - r.opacity).abs() <= 1e-5 * r.opacity.max(1e-3), "opacity: {}", ctx());
        let dr = i64::from(g.radius) - i64::from(r.radius);
        let e = r.extent[0].max(r.extent[1]);
        let slack = (1e-5 * cond * e).ceil() as i64;
        assert!(dr.abs() <= 1 + slack, "radius differs by {dr} (cond {cond:e}): {}", ctx());
        if dr != 0 && slack == 0 {
            st.radius_differs += 1;
            // Only where ceil sits on a knife edge of the extent.
            assert!((e - e.round()).abs() <= 1e-3 * e.max(1.0), "radius flip off a ceil edge: {}", ctx());
        }
        if g.tile_rect != r.tile_rect {
            if slack == 0 {
                st.rect_differs += 1;
            }
        } else {
            assert_eq!(g.tiles_touched, r.tiles_touched, "{}", ctx());
        }
    }
    let flips = st.radius_differs + st.rect_differs + st.cull_flips;
    assert!(flips <= 2 + st.visible / 200, "{what}: {flips} knife-edge flips among {} visible: {st:?}", st.visible);
    st
}

#[test]
fn surfel_projection_matches_reference_on_random_scenes() {
    let ctx = common::ctx();
    let mut rng = common::Rng::for_test("surfel_projection_random");
    let mut g = Gen(&mut rng);
    let mut r = renderer();
    // (surfels, width, height, SH degree, orthographic camera)
    let cases: &[(usize, u32, u32, u32, bool)] = &[
        (1, 64, 48, 0, false),
        (10, 64, 48, 1, false),
        (257, 100, 75, 2, false),
        (1000, 200, 150, 3, false),
        (5000, 97, 61, 0, false),
        (1, 64, 48, 0, true),
        (1000, 120, 90, 2, true),
    ];
    let mut visible = 0;
    for &(n, w, h, degree, ortho) in cases {
        let cam = random_camera(&mut g, w, h);
        let cam = if ortho { common::orthographic(&cam) } else { cam };
        let scene = random_scene(&mut g, n, degree, &cam, true);
        let got = r.project(&upload(&scene), &cam, &poisoned([0.0; 3])).unwrap();
        let want = project_surfels(&scene, &cam, degree).unwrap();
        let st = compare_projection(&got, &want, &scene, &cam, &format!("n={n} {w}x{h} sh{degree} ortho {ortho}"));
        eprintln!("n={n} {w}x{h} ortho {ortho}: {st:?}");
        visible += st.visible;
    }
    assert!(visible > 500, "too few visible surfels: {visible}");
    // Every awkward kind alone.
    for kind in KINDS {
        let cam = random_camera(&mut g, 80, 64);
        let mut scene = GaussianScene { sh_degree: 1, ..GaussianScene::default() };
        for _ in 0..300 {
            push_surfel(&mut g, &mut scene, kind, &cam);
        }
        let got = r.project(&upload(&scene), &cam, &poisoned([0.0; 3])).unwrap();
        let want = project_surfels(&scene, &cam, 1).unwrap();
        let st = compare_projection(&got, &want, &scene, &cam, &format!("{kind:?}"));
        eprintln!("{kind:?}: {st:?}");
        if kind == Kind::NonFinite {
            assert_eq!(st.visible, 0, "every surfel with a NaN/Inf must be culled");
        }
    }
    common::assert_validation_clean(&ctx);
}

// ---------------------------------------------------------------------------------------------
// Blend.

#[derive(Default, Debug)]
struct ImageStats {
    max_rgb: f64,
    max_alpha: f64,
    max_rel_depth: f64,
    max_rel_median: f64,
    max_normal: f64,
    max_distortion: f64,
    knife_edge_pixels: usize,
}

/// Compares every output of a GPU surfel frame with the reference: rgb, alpha, final T, normal
/// within `tol` absolute; depth and median depth within `tol` relative; distortion within
/// `tol`·(Σw)² (it scales with the squared weights); n_contrib and median_contrib equal.
fn compare_images(
    got: &RenderOutputs,
    want: &SurfelImage,
    tol: f64,
    edges: &[bool],
    max_edge: usize,
    what: &str,
) -> ImageStats {
    assert_eq!((got.width, got.height), (want.width, want.height), "{what}: size");
    let n = want.rgb.len();
    assert_eq!(got.kind, SplatKind::Surfel2d);
    assert_eq!(
        (got.rgb.len(), got.normal.len(), got.distortion.len(), got.median_contrib.len(), got.surfel_state.len()),
        (3 * n, 3 * n, n, n, 4 * n),
        "{what}: output lengths"
    );
    let mut st = ImageStats::default();
    let mut bad = Vec::new();
    for (i, &edge) in edges.iter().enumerate().take(n) {
        let mut errs = [0.0f64; 6];
        for c in 0..3 {
            errs[0] = errs[0].max((f64::from(got.rgb[3 * i + c]) - want.rgb[i][c]).abs());
            errs[4] = errs[4].max((f64::from(got.normal[3 * i + c]) - want.normal[i][c]).abs());
        }
        errs[1] =
            (f64::from(got.alpha[i]) - want.alpha[i]).abs().max((f64::from(got.final_t[i]) - want.final_t[i]).abs());
        let rel = |g: f32, w: f64| (f64::from(g) - w).abs() / w.abs().max(1e-3);
        errs[2] = rel(got.depth[i], want.depth[i]);
        errs[3] = rel(got.median_depth[i], want.median_depth[i]);
        let w2 = want.sums[i][0].powi(2).max(1e-6);
        errs[5] = (f64::from(got.distortion[i]) - want.distortion[i]).abs() / w2;
        // The state: Σw equals the reference's, the shifted moments reproduce its M₁, M₂.
        let s = &got.surfel_state[4 * i..4 * i + 4];
        let (sw, m1s, m2s, m0) = (f64::from(s[0]), f64::from(s[1]), f64::from(s[2]), f64::from(s[3]));
        let m1 = m1s + m0 * sw;
        let m2 = m2s + 2.0 * m0 * m1s + m0 * m0 * sw;
        let state_ok = (sw - want.sums[i][0]).abs() <= tol
            && (m1 - want.sums[i][1]).abs() <= tol
            && (m2 - want.sums[i][2]).abs() <= tol;
        let ok = errs.iter().all(|&e| e <= tol)
            && state_ok
            && got.n_contrib[i] == want.n_contrib[i]
            && got.median_contrib[i] == want.median_contrib[i];
        if ok || !edge {
            let maxes = [
                &mut st.max_rgb,
                &mut st.max_alpha,
                &mut st.max_rel_depth,
                &mut st.max_rel_median,
                &mut st.max_normal,
                &mut st.max_distortion,
            ];
            for (m, e) in maxes.into_iter().zip(errs) {
                *m = if e.is_nan() || m.is_nan() { f64::NAN } else { m.max(e) };
            }
        }
        if !ok {
            if edge {
                st.knife_edge_pixels += 1;
            } else {
                bad.push(i);
            }
        }
    }
    if !bad.is_empty() || st.knife_edge_pixels > max_edge {
        let i = bad.first().copied().unwrap_or(0);
        panic!(
            "{what}: {} pixels differ, {} more on knife edges (max {max_edge}); first ({}, {}): gpu rgb {:?} a {} z {} \
             zmed {} n {:?} dist {} nc {} mc {} state {:?}; ref rgb {:?} a {} z {} zmed {} n {:?} dist {} nc {} mc {} \
             sums {:?}; {st:?}",
            bad.len(),
            st.knife_edge_pixels,
            i as u32 % want.width,
            i as u32 / want.width,
            &got.rgb[3 * i..3 * i + 3],
            got.alpha[i],
            got.depth[i],
            got.median_depth[i],
            &got.normal[3 * i..3 * i + 3],
            got.distortion[i],
            got.n_contrib[i],
            got.median_contrib[i],
            &got.surfel_state[4 * i..4 * i + 4],
            want.rgb[i],
            want.alpha[i],
            want.depth[i],
            want.median_depth[i],
            want.normal[i],
            want.distortion[i],
            want.n_contrib[i],
            want.median_contrib[i],
            want.sums[i],
        );
    }
    st
}

fn f64s(c: [f32; 3]) -> [f64; 3] {
    c.map(f64::from)
}

#[test]
fn surfel_blend_matches_reference_rasterize_of_gpu_projection() {
    let ctx = common::ctx();
    let mut rng = common::Rng::for_test("surfel_blend_vs_rasterize");
    let mut g = Gen(&mut rng);
    let mut r = renderer();
    let cases: &[(usize, u32, u32, u32)] =
        &[(1, 64, 48, 0), (50, 64, 48, 1), (500, 100, 75, 3), (3000, 200, 150, 3), (10_000, 160, 120, 0)];
    for &(n, w, h, degree) in cases {
        let cam = random_camera(&mut g, w, h);
        let scene = random_scene(&mut g, n, degree, &cam, true);
        let bg = [g.range(0.0, 1.0), g.range(0.0, 1.0), g.range(0.0, 1.0)];
        let out = r.render(&upload(&scene), &cam, &poisoned(bg)).unwrap();
        let projected = surfels_from_gpu(&r.download_projection().unwrap());
        let near = f64::from(cam.near);
        let want = rasterize_surfels(&projected, w, h, f64s(bg), near, 16);
        let edges = common::surfel_knife_edges(&projected, w, h, near, 1e-4);
        let st = compare_images(&out, &want, 1e-4, &edges, 2 + (w * h) as usize / 1000, &format!("n={n} {w}x{h}"));
        eprintln!("blend n={n} {w}x{h} isect {}: {st:?}", out.num_intersections);
    }
    common::assert_validation_clean(&ctx);
}

#[test]
fn surfel_render_matches_reference_end_to_end() {
    let ctx = common::ctx();
    let mut rng = common::Rng::for_test("surfel_end_to_end");
    let mut g = Gen(&mut rng);
    // (surfels, width, height, SH degree, awkward, orthographic camera)
    let cases: &[(usize, u32, u32, u32, bool, bool)] = &[
        (1, 64, 48, 0, false, false),
        (200, 64, 48, 3, false, false),
        (1000, 160, 120, 3, false, false),
        (5000, 100, 75, 1, true, false),
        (300, 96, 72, 2, false, true),
    ];
    let (mut plain_edges, mut plain_pixels) = (0usize, 0usize);
    for &(n, w, h, degree, awkward, ortho) in cases {
        let cam = random_camera(&mut g, w, h);
        let cam = if ortho { common::orthographic(&cam) } else { cam };
        let scene = random_scene(&mut g, n, degree, &cam, awkward);
        let bg = [g.range(0.0, 1.0), g.range(0.0, 1.0), g.range(0.0, 1.0)];
        // One lock for the frame and its projection: another test's frame in between would
        // replace the projection (this made 92% of a view "knife edges" once).
        let mut r = renderer();
        let out = r.render(&upload(&scene), &cam, &poisoned(bg)).unwrap();
        let projected = project_surfels(&scene, &cam, degree).unwrap();
        let gpu = surfels_from_gpu(&r.download_projection().unwrap());
        drop(r);
        let near = f64::from(cam.near);
        let want = rasterize_surfels(&projected, w, h, f64s(bg), near, 16);
        // The projections differ in f32 rounding and in knife-edge radii/rects/culls: pixels
        // whose walk is near a threshold under either projection, or in a tile where the two
        // projections list different surfels, may differ.
        let edges = common::surfel_end_to_end_edges(&projected, &gpu, w, h, near, 1e-4);
        let edge_count = edges.iter().filter(|&&e| e).count();
        // Awkward scenes (huge and edge-on surfels over everything) are mostly knife edges end to
        // end; the blend test above covers them on a shared projection. Plain scenes must be
        // compared on the bulk of their pixels, taken together (one surfel seen edge-on can make
        // a whole small image ill-conditioned; dense scenes have 10-28% knife edges).
        if !awkward {
            plain_edges += edge_count;
            plain_pixels += edges.len();
        }
        let st = compare_images(&out, &want, 1e-4, &edges, 2 + (w * h) as usize / 100, &format!("n={n} {w}x{h}"));
        eprintln!("end to end n={n} {w}x{h} ({edge_count} knife-edge pixels): {st:?}");
    }
    assert!(plain_edges <= plain_pixels / 3, "{plain_edges} of {plain_pixels} pixels on knife edges: vacuous");
    common::assert_validation_clean(&ctx);
}

#[test]
fn surfel_edge_cases_and_errors() {
    let ctx = common::ctx();
    let bg = [0.25, 0.5, 0.75];
    let mut r = renderer();
    // No surfels; 1x1 and off-grid images; a single surfel.
    let empty = GaussianScene::default();
    let mut one = GaussianScene { sh_degree: 0, ..GaussianScene::default() };
    one.means.push([0.0, 0.0, 3.0]);
    one.log_scales.push([(0.3f32).ln(), (0.2f32).ln(), 0.0]);
    one.quats.push([0.9, 0.1, 0.2, 0.0]);
    one.opacity_logits.push(2.0);
    one.sh.extend([0.5, -0.2, 0.1]);
    for scene in [&empty, &one] {
        for (w, h) in [(64, 48), (1, 1), (17, 33), (31, 47)] {
            let cam = Camera::new(w, h, 40.0, 40.0, Mat4::IDENTITY);
            let out = r.render(&upload(scene), &cam, &poisoned(bg)).unwrap();
            let projected = project_surfels(scene, &cam, 0).unwrap();
            let want = rasterize_surfels(&projected, w, h, f64s(bg), 0.2, 16);
            let edges = common::surfel_knife_edges(&projected, w, h, 0.2, 1e-4);
            compare_images(&out, &want, 1e-4, &edges, 1, &format!("n={} {w}x{h}", scene.len()));
            if scene.is_empty() {
                assert!(out.rgb.chunks(3).all(|p| p == bg) && out.distortion.iter().all(|&d| d == 0.0));
            } else if w > 1 {
                assert!(out.alpha[out.index(w / 2, h / 2)] > 0.5);
            }
        }
    }
    // 3DGS and 2DGS frames alternate on one renderer: each keeps its own semantics.
    let cam = Camera::new(64, 48, 40.0, 40.0, Mat4::IDENTITY);
    let as_3dgs = r.render(&GpuScene::upload(&ctx, &one).unwrap(), &cam, &poisoned(bg)).unwrap();
    assert_eq!(as_3dgs.kind, SplatKind::Gaussian3d);
    assert!(as_3dgs.normal.is_empty() && as_3dgs.distortion.is_empty());
    assert_eq!(vksplat::io::render_channels(&as_3dgs).channels.len(), 6);
    let as_2dgs = r.render(&upload(&one), &cam, &poisoned(bg)).unwrap();
    let names: Vec<String> = vksplat::io::render_channels(&as_2dgs).channels.into_iter().map(|c| c.0).collect();
    assert_eq!(names, ["R", "G", "B", "A", "Z", "Zmed", "N.x", "N.y", "N.z", "distortion"]);
    // A surfel frame differentiated as a 3DGS scene: a clear error, not a wrong gradient.
    let as_3dgs_scene = GpuScene::upload(&ctx, &one).unwrap();
    let grads = vksplat::render::GpuGradients::new(&ctx, &as_3dgs_scene).unwrap();
    let d_rgb = vec![0.0f32; 3 * 64 * 48];
    let err = r
        .backward_host(&as_3dgs_scene, &d_rgb, None, None, &grads, &vksplat::render::BackwardOptions::default())
        .unwrap_err()
        .to_string();
    assert!(err.contains("Surfel2d"), "{err}");
    common::assert_validation_clean(&ctx);
}

// ---------------------------------------------------------------------------------------------
// Analytic surfaces: surfels sampled densely on a plane and on a sphere.

/// A surfel at `centre` whose normal is `normal`, isotropic scale `sigma`, grey colour.
fn push_tangent_surfel(scene: &mut GaussianScene, centre: Vec3, normal: Vec3, sigma: f32, opacity: f32) {
    let q = Quat::from_rotation_arc(Vec3::Z, normal.normalize());
    scene.means.push(centre.to_array());
    scene.log_scales.push([sigma.ln(), sigma.ln(), 0.0]);
    scene.quats.push([q.w, q.x, q.y, q.z]);
    scene.opacity_logits.push((opacity / (1.0 - opacity)).ln());
    scene.sh.extend([0.3, 0.1, -0.2]);
}

/// Checks a render of an analytic surface on the pixels it covers well (alpha > 0.999 and the
/// ray meeting the surface at less than `max_incidence` from its normal): expected and median
/// depth within `depth_rel` of the analytic depth, the rendered normal (normalised Σwn) within
/// `max_deg` degrees of the analytic one. `surface(ray)` gives (camera depth, camera-frame
/// unit normal facing the camera) of the first hit of the ray `(x', y', 1)`, or None.
fn check_surface(
    out: &RenderOutputs,
    cam: &Camera,
    surface: impl Fn(Vec3) -> Option<(f64, Vec3)>,
    max_incidence_deg: f64,
    depth_rel: f64,
    max_deg: f64,
    what: &str,
) {
    let (mut covered, mut max_depth, mut max_median, mut max_angle) = (0usize, 0.0f64, 0.0f64, 0.0f64);
    let mut worst = (0, 0, 0.0);
    for y in 0..cam.height {
        for x in 0..cam.width {
            let i = out.index(x, y);
            if out.alpha[i] <= 0.999 {
                continue;
            }
            let ray = Vec3::new((x as f32 + 0.5 - cam.cx) / cam.fx, (y as f32 + 0.5 - cam.cy) / cam.fy, 1.0);
            let Some((z, n)) = surface(ray) else { continue };
            let incidence = f64::from(n.dot(-ray.normalize())).clamp(-1.0, 1.0).acos().to_degrees();
            if incidence > max_incidence_deg {
                continue;
            }
            covered += 1;
            let dz = (f64::from(out.depth[i]) - z).abs() / z;
            let dm = (f64::from(out.median_depth[i]) - z).abs() / z;
            let got = Vec3::from_slice(&out.normal[3 * i..3 * i + 3]).normalize();
            let angle = f64::from(got.dot(n)).clamp(-1.0, 1.0).acos().to_degrees();
            assert!(
                dz <= depth_rel && dm <= depth_rel && angle <= max_deg,
                "{what}: pixel ({x}, {y}): depth {} median {} want {z} (rel {dz:e}, {dm:e}); normal {got} want {n} \
                 ({angle:.3}°)",
                out.depth[i],
                out.median_depth[i]
            );
            if angle > max_angle {
                worst = (x, y, incidence);
            }
            (max_depth, max_median, max_angle) = (max_depth.max(dz), max_median.max(dm), max_angle.max(angle));
        }
    }
    eprintln!(
        "{what}: {covered} covered pixels, max rel depth {max_depth:e}, median {max_median:e}, normal {max_angle:.4}° \
         (worst at pixel {:?}, incidence {:.1}°)",
        (worst.0, worst.1),
        worst.2
    );
    assert!(covered as u32 > cam.width * cam.height / 8, "{what}: only {covered} well-covered pixels");
}

/// Surfels on a tilted plane: every intersection lies on the plane, so depth and normal are
/// exact up to f32 rounding (the bounds are 1e-3 relative and 1°; measured ~1e-6 and ~1e-4°).
#[test]
fn surfels_on_a_plane_render_its_depth_and_normal() {
    let ctx = common::ctx();
    let cam = Camera::new(160, 120, 100.0, 100.0, Mat4::IDENTITY);
    let n = Vec3::new(0.3, -0.2, -1.0).normalize(); // facing the camera at the origin
    let c = Vec3::new(0.1, -0.1, 3.0);
    let e1 = n.cross(Vec3::Y).normalize();
    let e2 = n.cross(e1);
    let mut scene = GaussianScene { sh_degree: 0, ..GaussianScene::default() };
    // σ = 0.1 is ~3 pixels: the surfels are resolved, so the low-pass fallback (which takes the
    // centre depth) stays out of the way.
    let steps = 80;
    for a in 0..=steps {
        for b in 0..=steps {
            let (u, v) = (-2.5 + 5.0 * a as f32 / steps as f32, -2.0 + 4.0 * b as f32 / steps as f32);
            // Alternate the normal's sign: the renderer turns every normal to the camera.
            let sign = if (a + b) % 2 == 0 { 1.0 } else { -1.0 };
            push_tangent_surfel(&mut scene, c + u * e1 + v * e2, sign * n, 0.1, 0.8);
        }
    }
    let out = renderer().render(&upload(&scene), &cam, &poisoned([0.0; 3])).unwrap();
    let (nd, cd) = (n.as_dvec3(), c.as_dvec3());
    let plane = |ray: Vec3| {
        let r = ray.as_dvec3();
        let t = nd.dot(cd) / nd.dot(r);
        (t > 0.0).then_some((t, n))
    };
    check_surface(&out, &cam, plane, 75.0, 1e-3, 1.0, "plane");
    common::assert_validation_clean(&ctx);
}

/// Surfels tangent to a sphere (Fibonacci lattice, spacing ≈ σ = 0.012ρ, ≈ 3 pixels at the
/// front so the low-pass fallback, which takes the centre depth, stays out of the way). A
/// tangent disk lies outside the sphere by t²/(2ρ) at distance t from its centre, so the
/// blended depth is biased outward by about E[t²]/(2ρ) = σ²/ρ ≈ 1.4e-4 ρ, within 1e-3 relative
/// of the depth (relative because both this bias and the f32 rounding scale with the scene;
/// the depth here is ≥ 2.2ρ). The normal is the weighted mean of the tangent normals of the
/// surfels the ray meets first; on a convex surface seen obliquely the first ones are those
/// whose disks stick out toward the camera, which tilts the mean toward the viewer by
/// O(σ/ρ · tan(incidence)), and where one surfel dominates a pixel (opacity 0.9) its normal is
/// off by its distance t/ρ from the hit (measured max 0.93° at σ = 0.012ρ; ~2° at σ = 0.025ρ,
/// hence the small σ; bound 1°).
/// Only the hemisphere facing the camera is sampled (up to 10° past the rim): otherwise the far
/// side, seen through the front's residual transmittance (up to 1e-3 on a pixel of alpha
/// 0.999), pulls the expected depth back by up to 1e-3 × the sphere's depth extent, a true
/// property of the expected depth, not an error of the renderer.
/// Grazing pixels (incidence > 50°) are left out: there the tilt and the sagitta of whole
/// disks show (at 60° the normal error reaches 0.95°).
#[test]
fn surfels_on_a_sphere_render_its_depth_and_normal() {
    let ctx = common::ctx();
    let cam = Camera::new(640, 480, 600.0, 600.0, Mat4::IDENTITY);
    let (centre, radius) = (Vec3::new(0.05, -0.03, 3.2), 1.0f32);
    let count = 90_000;
    let sigma = 0.012f32;
    let mut scene = GaussianScene { sh_degree: 0, ..GaussianScene::default() };
    let golden = std::f32::consts::PI * (3.0 - 5f32.sqrt());
    for k in 0..count {
        let y = 1.0 - 2.0 * (k as f32 + 0.5) / count as f32;
        let r = (1.0 - y * y).sqrt();
        let phi = golden * k as f32;
        let dir = Vec3::new(r * phi.cos(), y, r * phi.sin());
        if dir.dot(centre.normalize()) > 0.17 {
            continue; // the far side
        }
        push_tangent_surfel(&mut scene, centre + radius * dir, dir, sigma, 0.9);
    }
    let out = renderer().render(&upload(&scene), &cam, &poisoned([0.0; 3])).unwrap();
    let (cd, rd) = (centre.as_dvec3(), f64::from(radius));
    let sphere = |ray: Vec3| {
        let r = ray.as_dvec3();
        // |t r − c|² = ρ²: the nearer root.
        let (a, b, c) = (r.dot(r), -2.0 * r.dot(cd), cd.dot(cd) - rd * rd);
        let disc = b * b - 4.0 * a * c;
        if disc <= 0.0 {
            return None;
        }
        let t = (-b - disc.sqrt()) / (2.0 * a);
        let hit = r * t;
        Some((hit.z, ((hit - cd) / rd).as_vec3()))
    };
    check_surface(&out, &cam, sphere, 50.0, 1e-3, 1.0, "sphere");
    common::assert_validation_clean(&ctx);
}

/// The embedding path (prepare_frame / record_frame / frame_status) renders surfel scenes bit
/// for bit as `render` does.
#[test]
fn surfel_record_frame_equals_render() {
    use vksplat::vk::{Buffer, Recorder};
    let mut rng = common::Rng::for_test("surfel_record_frame");
    let mut g = Gen(&mut rng);
    let mut r = renderer();
    let ctx = r.context().clone();
    let cam = random_camera(&mut g, 100, 70);
    let scene = random_scene(&mut g, 2000, 1, &cam, true);
    let gpu = upload(&scene);
    let opts = poisoned([0.25, 0.5, 1.0]);
    let want = r.render(&gpu, &cam, &opts).unwrap();
    let m = want.num_intersections;
    assert!(m > 0);
    let p = (cam.width * cam.height) as usize;
    let color = Buffer::with_len::<f32>(&ctx, "caller color", 3 * p).unwrap();
    let depth = Buffer::with_len::<f32>(&ctx, "caller depth", p).unwrap();
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<u32>>();
    for capacity in [m, 2 * m + 7] {
        let plan = r.prepare_frame(&gpu, &cam, &opts, capacity).unwrap();
        let mut rec = Recorder::new(&ctx).unwrap();
        r.record_frame(&mut rec, &gpu, &plan, &color, Some(&depth)).unwrap();
        rec.submit_and_wait().unwrap();
        drop(rec);
        let status = r.frame_status(&plan).unwrap();
        assert_eq!((status.num_intersections, status.overflowed), (m, false));
        assert_eq!(bits(&color.download::<f32>(3 * p).unwrap()), bits(&want.rgb), "colour, capacity {capacity}");
        assert_eq!(bits(&depth.download::<f32>(p).unwrap()), bits(&want.depth), "depth, capacity {capacity}");
    }
    common::assert_validation_clean(&ctx);
}
