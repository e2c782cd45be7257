//! Tests of the f64 2DGS (surfel) reference (`vksplat::reference::render2dgs`) against
//! hand-computed expectations: the analytic footprint of a surfel facing the camera, exact
//! plane depth of a tilted surfel, the normal's frame and orientation, the distortion's
//! prefix-sum form against the explicit pairwise sum, the median-depth rule, culling, the
//! 3DGS → surfel conversion, and the 2DGS PLY layout.

use std::path::PathBuf;

use glam::{Mat4, Quat, Vec3};
use vksplat::camera::Camera;
use vksplat::io::{load_ply, load_ply_as, save_ply, save_surfel_ply};
use vksplat::reference::render2dgs::{
    distortion_depth, evaluate, project_surfels, rasterize_surfels, render_surfels, surfels_from_3dgs, CUTOFF,
};
use vksplat::reference::render3dgs::{rotation_from_quat, sigmoid};
use vksplat::reference::sh::SH_C0;
use vksplat::reference::{CullReason, Splat};
use vksplat::scene::{GaussianScene, SplatKind};

/// A camera at the origin looking down +z (world = camera frame).
fn camera(w: u32, h: u32, f: f32) -> Camera {
    Camera::new(w, h, f, f, Mat4::IDENTITY)
}

fn logit(p: f32) -> f32 {
    (p / (1.0 - p)).ln()
}

/// Appends a surfel with colour `rgb` (degree 0).
fn push(scene: &mut GaussianScene, mean: [f32; 3], scales: [f32; 2], quat: [f32; 4], opacity: f32, rgb: [f32; 3]) {
    scene.means.push(mean);
    scene.log_scales.push([scales[0].ln(), scales[1].ln(), 0.0]);
    scene.quats.push(quat);
    scene.opacity_logits.push(logit(opacity));
    scene.sh.extend(rgb.map(|c| (c - 0.5) / SH_C0 as f32));
}

fn empty() -> GaussianScene {
    GaussianScene { sh_degree: 0, ..GaussianScene::default() }
}

#[test]
fn surfel_facing_the_camera_has_the_analytic_footprint() {
    let (w, h, f) = (64u32, 48u32, 60.0f32);
    let cam = camera(w, h, f);
    let (z, su, sv, o) = (2.0f64, 0.15f64, 0.08f64, 0.8f32);
    let mut s = empty();
    push(&mut s, [0.0, 0.0, z as f32], [su as f32, sv as f32], [1.0, 0.0, 0.0, 0.0], o, [0.2, 0.5, 0.7]);
    let proj = project_surfels(&s, &cam, 0).unwrap();
    let p = &proj[0];
    assert!(p.visible);
    let (fx, cx, cy) = (f64::from(f), f64::from(cam.cx), f64::from(cam.cy));
    let su = f64::from((su as f32).ln()).exp();
    let sv = f64::from((sv as f32).ln()).exp();
    // Box centre = projected centre, half extent = 3 s f / z.
    assert!((p.mean2d[0] - cx).abs() < 1e-12 && (p.mean2d[1] - cy).abs() < 1e-12, "{:?}", p.mean2d);
    assert!((p.extent[0] - CUTOFF * su * fx / z).abs() < 1e-9, "{:?}", p.extent);
    assert!((p.extent[1] - CUTOFF * sv * fx / z).abs() < 1e-9, "{:?}", p.extent);
    assert_eq!(p.radius, (CUTOFF * su * fx / z).ceil() as u32);
    // Normal +z flipped to face the camera: (0, 0, −1).
    assert_eq!(p.normal, [0.0, 0.0, -1.0]);
    let img = rasterize_surfels(&proj, w, h, [0.0; 3], 0.2, 16);
    let opacity = sigmoid(f64::from(logit(o)));
    let mut checked = 0;
    for y in 0..h {
        for x in 0..w {
            let (px, py) = (f64::from(x) + 0.5, f64::from(y) + 0.5);
            // The ray hits z = const at camera-space ((px − cx) z / fx, (py − cy) z / fy).
            let (u, v) = ((px - cx) * z / fx / su, (py - cy) * z / fx / sv);
            let rho3 = u * u + v * v;
            let rho2 = 2.0 * ((px - cx).powi(2) + (py - cy).powi(2));
            let raw = opacity * (-0.5 * rho3.min(rho2)).exp();
            let inside = p.touches_tile(x / 16, y / 16);
            let alpha = if raw >= 1.0 / 255.0 && inside { raw.min(0.99) } else { 0.0 };
            let i = img.index(x, y);
            assert!((img.alpha[i] - alpha).abs() < 1e-12, "({x},{y}): alpha {} want {alpha}", img.alpha[i]);
            if alpha > 0.0 {
                // Depth is the plane's everywhere (intersection or centre: both z here).
                assert!((img.depth[i] - z).abs() < 1e-12);
                assert!((img.normal[i][2] + alpha).abs() < 1e-12 && img.normal[i][0] == 0.0);
                assert_eq!(img.distortion[i], 0.0);
                checked += 1;
            }
        }
    }
    assert!(checked > 50, "{checked}");
}

#[test]
fn tilted_surfel_depth_is_the_exact_plane_depth() {
    let (w, h, f) = (80u32, 60u32, 70.0f32);
    let cam = camera(w, h, f);
    let q = Quat::from_axis_angle(Vec3::new(1.0, 0.7, 0.2).normalize(), 0.9);
    let quat = [q.w, q.x, q.y, q.z];
    let centre = [0.1f32, -0.05, 3.0];
    let mut s = empty();
    push(&mut s, centre, [0.6, 0.4], quat, 0.9, [0.5; 3]);
    let proj = project_surfels(&s, &cam, 0).unwrap();
    let p = &proj[0];
    assert!(p.visible);
    let r = rotation_from_quat(quat.map(f64::from)).unwrap();
    let n = [r[0][2], r[1][2], r[2][2]];
    let c = centre.map(f64::from);
    let nc: f64 = (0..3).map(|a| n[a] * c[a]).sum();
    // Normal faces the camera (camera frame = world frame here).
    let sign = if nc < 0.0 { 1.0 } else { -1.0 };
    for (got, want) in p.normal.iter().zip(n) {
        assert!((got - sign * want).abs() < 1e-12);
    }
    let (fx, cx, cy) = (f64::from(f), f64::from(cam.cx), f64::from(cam.cy));
    let mut exact = 0;
    for y in 0..h {
        for x in 0..w {
            let px = [f64::from(x) + 0.5, f64::from(y) + 0.5];
            let Some(hit) = evaluate(p, px, 0.2) else { continue };
            if hit.rho3d > hit.rho2d {
                continue; // low-pass fallback: centre depth
            }
            let ray = [(px[0] - cx) / fx, (px[1] - cy) / fx, 1.0];
            let t = nc / (0..3).map(|a| n[a] * ray[a]).sum::<f64>();
            assert!((hit.depth - t).abs() <= 1e-12 * t, "({x},{y}): {} vs {t}", hit.depth);
            exact += 1;
        }
    }
    assert!(exact > 200, "{exact}");
}

#[test]
fn distortion_prefix_sum_equals_the_pairwise_sum_and_median_rule() {
    let cam = camera(32, 32, 40.0);
    let mut s = empty();
    // Three large camera-facing surfels at depths 1, 2, 4; opacities 0.3, 0.5, 0.6.
    for (z, o) in [(1.0f32, 0.3f32), (2.0, 0.5), (4.0, 0.6)] {
        push(&mut s, [0.0, 0.0, z], [5.0, 5.0], [1.0, 0.0, 0.0, 0.0], o, [0.5; 3]);
    }
    let img = render_surfels(&s, &cam, [0.0; 3], 0).unwrap();
    let i = img.index(16, 16);
    let proj = project_surfels(&s, &cam, 0).unwrap();
    let mut t = 1.0;
    let mut wm = Vec::new();
    for p in &proj {
        let hit = evaluate(p, [16.5, 16.5], 0.2).unwrap();
        let a = hit.raw_alpha.min(0.99);
        wm.push((a * t, distortion_depth(hit.depth), hit.depth, t));
        t *= 1.0 - a;
    }
    let mut pairwise = 0.0;
    for (i2, &(wi, mi, _, _)) in wm.iter().enumerate() {
        for &(wj, mj, _, _) in &wm[..i2] {
            pairwise += wi * wj * (mi - mj) * (mi - mj);
        }
    }
    assert!(pairwise > 1e-3);
    assert!((img.distortion[i] - pairwise).abs() <= 1e-12 * pairwise, "{} vs {pairwise}", img.distortion[i]);
    // Median: T before each = 1, 0.7, 0.35 (approximately): the last with T > 0.5 is the second.
    assert!(wm[1].3 > 0.5 && wm[2].3 < 0.5);
    assert_eq!(img.median_depth[i], wm[1].2);
    assert_eq!(img.median_contrib[i], 2);
    assert_eq!(img.n_contrib[i], 3);
    let sum_w: f64 = wm.iter().map(|v| v.0).sum();
    assert!((img.sums[i][0] - sum_w).abs() < 1e-15);
    assert!((img.depth[i] - wm.iter().map(|v| v.0 * v.2).sum::<f64>() / sum_w).abs() < 1e-12);
    // T never reaches 0.5 with one faint surfel: its depth is the median (the reference's rule).
    let mut one = empty();
    push(&mut one, [0.0, 0.0, 3.0], [5.0, 5.0], [1.0, 0.0, 0.0, 0.0], 0.2, [0.5; 3]);
    let img = render_surfels(&one, &cam, [0.0; 3], 0).unwrap();
    assert!((img.median_depth[i] - 3.0).abs() < 1e-12);
}

#[test]
fn culling_and_non_finite() {
    let cam = camera(32, 32, 40.0);
    let mut s = empty();
    push(&mut s, [0.0, 0.0, 0.1], [0.1, 0.1], [1.0, 0.0, 0.0, 0.0], 0.5, [0.5; 3]); // before near
    push(&mut s, [0.0, 0.0, -2.0], [0.1, 0.1], [1.0, 0.0, 0.0, 0.0], 0.5, [0.5; 3]); // behind
                                                                                     // Exactly edge-on: normal = x axis (the 120° turn about (1,1,1) maps z to x exactly),
                                                                                     // centre on the z axis (cos = 0).
    push(&mut s, [0.0, 0.0, 2.0], [0.1, 0.1], [0.5; 4], 0.5, [0.5; 3]);
    push(&mut s, [0.0, f32::NAN, 2.0], [0.1, 0.1], [1.0, 0.0, 0.0, 0.0], 0.5, [0.5; 3]);
    push(&mut s, [0.0, 0.0, 2.0], [0.1, 0.1], [0.0, 0.0, 0.0, 0.0], 0.5, [0.5; 3]);
    push(&mut s, [50.0, 0.0, 2.0], [0.1, 0.1], [1.0, 0.0, 0.0, 0.0], 0.5, [0.5; 3]); // off screen
                                                                                     // Third log-scale is ignored: NaN there does not cull.
    push(&mut s, [0.0, 0.0, 2.0], [0.1, 0.1], [1.0, 0.0, 0.0, 0.0], 0.5, [0.5; 3]);
    s.log_scales[6][2] = f32::NAN;
    let proj = project_surfels(&s, &cam, 0).unwrap();
    let reasons: Vec<Option<CullReason>> = proj.iter().map(|p| p.cull).collect();
    assert_eq!(
        reasons,
        [
            Some(CullReason::NearPlane),
            Some(CullReason::NearPlane),
            Some(CullReason::DegenerateCovariance),
            Some(CullReason::NonFinite),
            Some(CullReason::NonFinite),
            Some(CullReason::OutsideImage),
            None
        ]
    );
}

#[test]
fn conversion_from_3dgs_drops_the_smallest_axis_right_handed() {
    let mut state = 0x1234_5678_9abc_def0u64;
    let mut next = || {
        let mut g = vksplat::rng::SplitMix64(state);
        let v = g.next_u64();
        state = g.0;
        (v >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0
    };
    let mut s = empty();
    for _ in 0..60 {
        s.means.push([next(), next(), next()]);
        s.log_scales.push([next() * 3.0, next() * 3.0, next() * 3.0]);
        s.quats.push([next(), next(), next(), next()]);
        s.opacity_logits.push(next());
        s.sh.extend([next(), next(), next()]);
    }
    let out = surfels_from_3dgs(&s);
    for i in 0..s.len() {
        let ls = s.log_scales[i];
        let drop = (0..3).fold(0, |b, a| if ls[a] < ls[b] { a } else { b });
        let (a, b) = ((drop + 1) % 3, (drop + 2) % 3);
        assert_eq!(out.log_scales[i], [ls[a], ls[b], ls[drop]]);
        let r0 = rotation_from_quat(s.quats[i].map(f64::from)).unwrap();
        let r1 = rotation_from_quat(out.quats[i].map(f64::from)).unwrap();
        for row in 0..3 {
            for (new_col, old_col) in [(0, a), (1, b), (2, drop)] {
                assert!((r1[row][new_col] - r0[row][old_col]).abs() < 1e-5, "gaussian {i}");
            }
        }
        // Same world-space 2D footprint: the two kept scaled axes are the same vectors.
        assert_eq!(out.means[i], s.means[i]);
    }
}

fn tmp_dir(test: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("vksplat-ref2dgs-{}-{test}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn surfel_ply_round_trip_and_mode_errors() {
    let dir = tmp_dir("ply");
    let mut s = GaussianScene { sh_degree: 1, ..GaussianScene::default() };
    for i in 0..5 {
        let v = i as f32 * 0.1;
        s.means.push([v, -v, 1.0 + v]);
        s.log_scales.push([-2.0 + v, -1.5 - v, 0.0]);
        s.quats.push([1.0, v, 0.0, -v]);
        s.opacity_logits.push(v - 0.2);
        s.sh.extend((0..12).map(|k| k as f32 * 0.01 + v));
    }
    let path = dir.join("surfels.ply");
    save_surfel_ply(&path, &s, None).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let header = String::from_utf8_lossy(&bytes[..bytes.windows(10).position(|w| w == b"end_header").unwrap()]);
    assert!(header.contains("property float scale_1\n") && !header.contains("scale_2"), "{header}");
    let back = load_ply_as(&path, SplatKind::Surfel2d, false).unwrap();
    assert_eq!(back.kind, SplatKind::Surfel2d);
    assert_eq!(back.scene, s, "surfel PLY round trip (log_scales[2] reads back as 0)");
    // The 3DGS loader refuses a surfel file, naming the mode to use.
    let err = load_ply(&path).unwrap_err().to_string();
    assert!(err.contains("2DGS") && err.contains("--mode 2dgs"), "{err}");
    // A 3DGS file in 2DGS mode needs the explicit conversion.
    let path3 = dir.join("gaussians.ply");
    let mut g = s.clone();
    for ls in &mut g.log_scales {
        ls[2] = -4.0;
    }
    save_ply(&path3, &g, None).unwrap();
    let err = load_ply_as(&path3, SplatKind::Surfel2d, false).unwrap_err().to_string();
    assert!(err.contains("3DGS") && err.contains("--from-3dgs"), "{err}");
    let conv = load_ply_as(&path3, SplatKind::Surfel2d, true).unwrap();
    assert_eq!(conv.kind, SplatKind::Surfel2d);
    assert_eq!(conv.scene, surfels_from_3dgs(&g));
    assert!(conv.warnings.iter().any(|w| w.contains("converted")));
    assert_eq!(load_ply_as(&path3, SplatKind::Gaussian3d, false).unwrap().kind, SplatKind::Gaussian3d);
    std::fs::remove_dir_all(&dir).ok();
}

/// A surfel whose tangent scale underflows (zero area) is refused by name, in a 2DGS file and
/// after converting a 3DGS file; the smallest normal scale itself is accepted.
#[test]
fn zero_area_surfels_are_refused() {
    let dir = tmp_dir("zero_area");
    let mut s = GaussianScene { sh_degree: 0, ..GaussianScene::default() };
    for i in 0..4 {
        s.means.push([i as f32, 0.0, 2.0]);
        s.log_scales.push([-1.0, -1.0, 0.0]);
        s.quats.push([1.0, 0.0, 0.0, 0.0]);
        s.opacity_logits.push(0.0);
        s.sh.extend([0.5; 3]);
    }
    let path = dir.join("ok.ply");
    s.log_scales[1][0] = f32::MIN_POSITIVE.ln() + 1e-3;
    save_surfel_ply(&path, &s, None).unwrap();
    assert_eq!(load_ply_as(&path, SplatKind::Surfel2d, false).unwrap().scene.len(), 4);
    for axis in 0..2 {
        let mut z = s.clone();
        z.log_scales[2][axis] = -200.0;
        let path = dir.join(format!("zero{axis}.ply"));
        save_surfel_ply(&path, &z, None).unwrap();
        let err = load_ply_as(&path, SplatKind::Surfel2d, false).unwrap_err().to_string();
        assert!(err.contains("vertex 2") && err.contains("zero-area") && err.contains("-200"), "{err}");
        assert!(err.contains(&path.display().to_string()), "{err}");
    }
    // 3DGS -> surfels drops the smallest axis; two underflowing axes leave a zero-area disk.
    let mut g = s.clone();
    g.log_scales[3] = [-150.0, -1.0, -160.0];
    let path3 = dir.join("gaussians.ply");
    save_ply(&path3, &g, None).unwrap();
    let err = load_ply_as(&path3, SplatKind::Surfel2d, true).unwrap_err().to_string();
    assert!(err.contains("vertex 3") && err.contains("zero-area"), "{err}");
    // As 3DGS the same file is fine (the low-pass filter covers a vanishing axis).
    assert_eq!(load_ply(&path3).unwrap().scene.len(), 4);
    std::fs::remove_dir_all(&dir).ok();
}
