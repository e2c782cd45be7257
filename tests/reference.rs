//! Tests of the f64 CPU reference renderer (`vksplat::reference`) against hand-computed
//! expectations: projection, SH colour, culling, tile rectangles and blending semantics.

use glam::{Mat4, Vec3};
use vksplat::camera::Camera;
use vksplat::reference::render3dgs::sigmoid;
use vksplat::reference::sh::{num_coeffs, SH_C0, SH_C1, SH_C2, SH_C3};
use vksplat::reference::{
    depth_order, eval_sh, project, render, sh_basis, tile_grid, tile_lists, CullReason, ProjectedGaussian,
    ReferenceImage,
};
use vksplat::scene::GaussianScene;

const BG: [f64; 3] = [0.1, 0.2, 0.3];

/// One Gaussian's raw parameters.
#[derive(Clone)]
struct G {
    mean: [f32; 3],
    log_scale: [f32; 3],
    quat: [f32; 4],
    logit: f32,
    /// `[coefficient][rgb]`, at least the scene's coefficient count.
    sh: Vec<f32>,
}

/// Isotropic Gaussian with standard deviation `sigma`, opacity `opacity`, SH degree 0 colour
/// `rgb` (stored as the DC coefficient `(rgb − 0.5) / C0`).
fn iso(mean: [f32; 3], sigma: f32, opacity: f32, rgb: [f32; 3]) -> G {
    G {
        mean,
        log_scale: [sigma.ln(); 3],
        quat: [1.0, 0.0, 0.0, 0.0],
        logit: logit(opacity),
        sh: rgb.map(|c| (c - 0.5) / SH_C0 as f32).to_vec(),
    }
}

fn logit(p: f32) -> f32 {
    (p / (1.0 - p)).ln()
}

/// The opacity the renderer sees for a Gaussian (sigmoid of the stored f32 logit).
fn opacity_of(g: &G) -> f64 {
    sigmoid(f64::from(g.logit))
}

/// The degree-0 colour a Gaussian gets: 0.5 + C0·dc (tests keep it away from the clamp at 0).
fn dc_color(g: &G) -> [f64; 3] {
    [0, 1, 2].map(|c| 0.5 + SH_C0 * f64::from(g.sh[c]))
}

/// A scene of SH degree `degree`; each Gaussian's SH is zero-padded to the degree's size.
fn scene(degree: u32, gaussians: &[G]) -> GaussianScene {
    let k = num_coeffs(degree) * 3;
    let mut sh = Vec::new();
    for g in gaussians {
        let mut block = g.sh.clone();
        block.resize(k, 0.0);
        sh.extend(block);
    }
    GaussianScene {
        means: gaussians.iter().map(|g| g.mean).collect(),
        log_scales: gaussians.iter().map(|g| g.log_scale).collect(),
        quats: gaussians.iter().map(|g| g.quat).collect(),
        opacity_logits: gaussians.iter().map(|g| g.logit).collect(),
        sh_degree: degree,
        sh,
        extra: Vec::new(),
    }
}

/// Identity-pose camera (camera = world), focal `f`, principal point `(cx, cy)`.
fn camera(width: u32, height: u32, f: f32, cx: f32, cy: f32) -> Camera {
    let mut cam = Camera::new(width, height, f, f, Mat4::IDENTITY);
    cam.cx = cx;
    cam.cy = cy;
    cam
}

/// 64×64, f = 100, principal point on the centre of pixel (32, 32).
fn centred_camera() -> Camera {
    camera(64, 64, 100.0, 32.5, 32.5)
}

fn project_one(g: &G, cam: &Camera) -> ProjectedGaussian {
    project(&scene(0, std::slice::from_ref(g)), cam, 0).expect("valid scene")[0]
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * (1.0 + b.abs())
}

fn assert_close(what: &str, got: f64, want: f64, tol: f64) {
    assert!(close(got, want, tol), "{what}: got {got}, want {want}");
}

fn assert_rgb(what: &str, got: [f64; 3], want: [f64; 3], tol: f64) {
    for c in 0..3 {
        assert!(close(got[c], want[c], tol), "{what}[{c}]: got {got:?}, want {want:?}");
    }
}

fn pixel_rgb(img: &ReferenceImage, x: u32, y: u32) -> [f64; 3] {
    img.rgb[img.index(x, y)]
}

#[test]
fn isotropic_gaussian_at_centre() {
    let cam = centred_camera();
    let g = iso([0.0, 0.0, 5.0], 0.1, 0.8, [0.9, 0.4, 0.2]);
    let p = project_one(&g, &cam);
    assert!(p.visible && p.cull.is_none());
    assert_eq!(p.depth, 5.0);
    assert_eq!(p.mean2d, [32.5, 32.5]);

    // Σ = σ² I; at the optical axis J = diag(f/z, f/z), so cov2d = σ² f²/z² + 0.3.
    let sigma = f64::from(g.log_scale[0]).exp();
    let s = sigma * sigma * 100.0 * 100.0 / 25.0 + 0.3;
    assert_close("cov a", p.cov2d[0], s, 1e-12);
    assert_close("cov c", p.cov2d[2], s, 1e-12);
    assert_eq!(p.cov2d[1], 0.0);
    assert_close("conic a", p.conic[0], 1.0 / s, 1e-12);
    assert_close("conic c", p.conic[2], 1.0 / s, 1e-12);
    assert_eq!(p.conic[1], 0.0);

    // Equal eigenvalues: mid² − det = 0 is floored at 0.1, λ = s + sqrt(0.1) ≈ 4.616.
    let radius = (3.0 * (s + 0.1f64.sqrt()).sqrt()).ceil();
    assert_eq!(radius, 7.0);
    assert_eq!(p.radius, 7);
    // Inria centre 32, r = 7: min trunc(25/16) = 1, max trunc(54/16) = 3.
    assert_eq!(p.tile_rect, ([1, 1], [3, 3]));
    assert_eq!(p.tiles_touched, 4);
    assert_eq!(p.opacity, opacity_of(&g));
    assert_rgb("colour", p.color, [0.9, 0.4, 0.2], 1e-6);
    assert_eq!(p.clamped, [false; 3]);

    let img = render(&scene(0, std::slice::from_ref(&g)), &cam, BG, 0).expect("render");
    let op = opacity_of(&g);
    let color = dc_color(&g);
    let i = img.index(32, 32);
    let want = [0, 1, 2].map(|c| op * color[c] + (1.0 - op) * BG[c]);
    assert_rgb("centre pixel", img.rgb[i], want, 1e-12);
    assert_close("alpha", img.alpha[i], op, 1e-12);
    assert_close("final T", img.final_t[i], 1.0 - op, 1e-12);
    assert_eq!(img.depth[i], 5.0);
    assert_eq!(img.median_depth[i], 5.0);
    assert_eq!(img.n_contrib[i], 1);

    // One pixel to the right: d = (−1, 0), α = op·exp(−0.5/s).
    let alpha = op * (-0.5 / s).exp();
    let want = [0, 1, 2].map(|c| alpha * color[c] + (1.0 - alpha) * BG[c]);
    assert_rgb("neighbour pixel", pixel_rgb(&img, 33, 32), want, 1e-12);

    // Outside the tile rectangle only the background shows.
    let corner = img.index(0, 0);
    assert_eq!(img.rgb[corner], BG);
    assert_eq!((img.n_contrib[corner], img.final_t[corner], img.depth[corner]), (0, 1.0, 0.0));
}

#[test]
fn rotated_anisotropic_gaussian() {
    let cam = centred_camera();
    // 90° about z, stored unnormalised (×3): the x scale ends up along y.
    let h = std::f32::consts::FRAC_1_SQRT_2 * 3.0;
    let g = G {
        mean: [0.0, 0.0, 5.0],
        log_scale: [0.2f32.ln(), 0.1f32.ln(), 0.1f32.ln()],
        quat: [h, 0.0, 0.0, h],
        logit: 0.0,
        sh: vec![0.0; 3],
    };
    let p = project_one(&g, &cam);
    // Σ = diag(0.01, 0.04, 0.01); (f/z)² = 400.
    assert_close("cov a", p.cov2d[0], 400.0 * 0.01 + 0.3, 1e-6);
    assert_close("cov c", p.cov2d[2], 400.0 * 0.04 + 0.3, 1e-6);
    assert!(p.cov2d[1].abs() < 1e-6);
    // conic · cov2d = I.
    let [a, b, c] = p.cov2d;
    let [ia, ib, ic] = p.conic;
    assert_close("(conic·cov)00", ia * a + ib * b, 1.0, 1e-12);
    assert_close("(conic·cov)11", ib * b + ic * c, 1.0, 1e-12);
    assert!((ia * b + ib * c).abs() < 1e-12);
    // Distinct eigenvalues: λmax = 16.3, radius ceil(3·sqrt(16.3)) = 13.
    assert_eq!(p.radius, 13);
    assert_eq!(p.opacity, 0.5);
}

#[test]
fn sh_degree0_colour_and_clamp() {
    let cam = centred_camera();
    let dc = [0.3f32, -0.2, -5.0];
    let mut g = iso([0.0, 0.0, 5.0], 0.1, 0.5, [0.0; 3]);
    g.sh = dc.to_vec();
    let p = project_one(&g, &cam);
    assert_close("r", p.color[0], 0.5 + SH_C0 * f64::from(dc[0]), 1e-15);
    assert_close("g", p.color[1], 0.5 + SH_C0 * f64::from(dc[1]), 1e-15);
    assert_eq!(p.color[2], 0.0, "0.5 + C0·(−5) < 0 is clamped");
    assert_eq!(p.clamped, [false, false, true]);
}

#[test]
fn sh_degree1_direction_signs() {
    let cam = centred_camera();
    let k = 0.4f32;
    let one_hot = |coeff: usize| {
        let mut sh = vec![0.0f32; 12];
        sh[coeff * 3] = k; // red channel of `coeff`
        sh
    };
    let red = |mean: [f32; 3], coeff: usize, degree: u32| {
        let g = G { sh: one_hot(coeff), ..iso(mean, 0.1, 0.5, [0.5; 3]) };
        project(&scene(1, &[g]), &cam, degree).expect("valid")[0].color[0]
    };
    let k = f64::from(k);
    let inv = 1.0 / 26f64.sqrt();
    // Straight ahead: dir = +z, coefficient 2 is +C1·z.
    assert_close("+z", red([0.0, 0.0, 5.0], 2, 1), 0.5 + SH_C1 * k, 1e-7);
    // dir = (1, 0, 5)/√26: coefficient 3 is −C1·x.
    assert_close("+x", red([1.0, 0.0, 5.0], 3, 1), 0.5 - SH_C1 * k * inv, 1e-7);
    assert_close("−x", red([-1.0, 0.0, 5.0], 3, 1), 0.5 + SH_C1 * k * inv, 1e-7);
    // dir = (0, 1, 5)/√26: coefficient 1 is −C1·y.
    assert_close("+y", red([0.0, 1.0, 5.0], 1, 1), 0.5 - SH_C1 * k * inv, 1e-7);
    // Coefficient 2 off-axis: +C1·z = C1·5/√26.
    assert_close("z off-axis", red([0.0, 1.0, 5.0], 2, 1), 0.5 + SH_C1 * k * 5.0 * inv, 1e-7);
    // Active degree 0 ignores the degree-1 coefficients.
    assert_eq!(red([1.0, 0.0, 5.0], 3, 0), 0.5);
    // An active degree above the scene's is lowered to it.
    assert_close("degree 3 on a degree-1 scene", red([1.0, 0.0, 5.0], 3, 3), 0.5 - SH_C1 * k * inv, 1e-7);
}

#[test]
fn sh_direction_is_world_space_from_camera_centre() {
    // Camera translated so that its centre is at (0, 0, −5) in the world.
    let mut cam = centred_camera();
    cam.world_to_camera = Mat4::from_translation(Vec3::new(0.0, 0.0, 5.0));
    let mut sh = vec![0.0f32; 12];
    sh[2 * 3] = 1.0; // coefficient 2 (C1·z), red
    let g = G { sh, ..iso([0.0, 0.0, 0.0], 0.1, 0.5, [0.5; 3]) };
    let p = project(&scene(1, &[g]), &cam, 1).expect("valid")[0];
    assert_eq!(p.depth, 5.0);
    assert_eq!(p.mean2d, [32.5, 32.5]);
    assert_close("red", p.color[0], 0.5 + SH_C1, 1e-12);
}

#[test]
fn look_at_camera_matches_identity_camera() {
    // Looking at the origin from +x: the Gaussian lands on the principal point at depth 5.
    let mut cam = Camera::look_at(64, 64, 100.0, 100.0, Vec3::new(5.0, 0.0, 0.0), Vec3::ZERO, Vec3::Y);
    cam.cx = 32.5;
    cam.cy = 32.5;
    let g = iso([0.0, 0.0, 0.0], 0.1, 0.8, [0.9, 0.4, 0.2]);
    let p = project_one(&g, &cam);
    let q = project_one(&iso([0.0, 0.0, 5.0], 0.1, 0.8, [0.9, 0.4, 0.2]), &centred_camera());
    assert_close("depth", p.depth, 5.0, 1e-6);
    for k in 0..2 {
        assert_close("mean2d", p.mean2d[k], 32.5, 1e-5);
    }
    for k in 0..3 {
        assert_close("cov2d", p.cov2d[k], q.cov2d[k], 1e-5);
    }
    assert_eq!(p.radius, q.radius);
}

#[test]
fn sh_values_on_the_z_axis() {
    let mut sh = vec![0.0f32; 48];
    sh[6 * 3 + 1] = 1.0; // Y6 = C2[2]·(2zz − xx − yy), green
    sh[12 * 3 + 2] = 1.0; // Y12 = C3[3]·z·(2zz − 3xx − 3yy), blue
    let v = eval_sh(3, &sh, [0.0, 0.0, 1.0]);
    assert_eq!(v[0], 0.0);
    assert_close("Y6(+z)", v[1], 2.0 * SH_C2[2], 1e-15);
    assert_close("Y12(+z)", v[2], 2.0 * SH_C3[3], 1e-15);
    // At degree 1 those coefficients are ignored.
    assert_eq!(eval_sh(1, &sh, [0.0, 0.0, 1.0]), [0.0; 3]);
}

#[test]
fn sh_basis_is_orthonormal() {
    // Fibonacci-sphere quadrature of ∫ Y_k Y_l dω over the unit sphere (area 4π).
    let n = 20000;
    let mut gram = [[0.0f64; 16]; 16];
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    for i in 0..n {
        let z = 1.0 - (2.0 * i as f64 + 1.0) / n as f64;
        let r = (1.0 - z * z).sqrt();
        let phi = golden * i as f64;
        let y = sh_basis(3, [r * phi.cos(), r * phi.sin(), z]);
        for k in 0..16 {
            for l in 0..16 {
                gram[k][l] += y[k] * y[l];
            }
        }
    }
    let w = 4.0 * std::f64::consts::PI / n as f64;
    for (k, row) in gram.iter().enumerate() {
        for (l, &value) in row.iter().enumerate() {
            let want = if k == l { 1.0 } else { 0.0 };
            assert!((value * w - want).abs() < 2e-3, "<Y{k}, Y{l}> = {}", value * w);
        }
    }
}

#[test]
fn invalid_gaussians_are_culled() {
    let cam = centred_camera();
    let good = iso([0.0, 0.0, 5.0], 0.1, 0.8, [0.9, 0.4, 0.2]);
    let mut cases: Vec<(&str, G, Option<CullReason>)> = Vec::new();
    let mut g = good.clone();
    g.mean = [0.0, 0.0, -5.0];
    cases.push(("behind the camera", g, Some(CullReason::NearPlane)));
    let mut g = good.clone();
    g.mean = [0.0, 0.0, 0.2];
    cases.push(("exactly on the near plane", g, Some(CullReason::NearPlane)));
    let mut g = good.clone();
    g.mean = [0.0, 0.0, 0.21];
    cases.push(("just past the near plane", g, None));
    let mut g = good.clone();
    g.mean[1] = f32::NAN;
    cases.push(("NaN mean", g, Some(CullReason::NonFinite)));
    let mut g = good.clone();
    g.log_scale[2] = f32::NAN;
    cases.push(("NaN scale", g, Some(CullReason::NonFinite)));
    let mut g = good.clone();
    g.log_scale[0] = 60.0;
    cases.push(("scale beyond f32 range", g, Some(CullReason::NonFinite)));
    let mut g = good.clone();
    g.quat = [0.0; 4];
    cases.push(("zero quaternion", g, Some(CullReason::NonFinite)));
    let mut g = good.clone();
    g.quat[3] = f32::INFINITY;
    cases.push(("infinite quaternion", g, Some(CullReason::NonFinite)));
    let mut g = good.clone();
    g.logit = f32::NAN;
    cases.push(("NaN opacity", g, Some(CullReason::NonFinite)));
    let mut g = good.clone();
    g.sh[1] = f32::INFINITY;
    cases.push(("infinite DC", g, Some(CullReason::NonFinite)));

    for (what, g, want) in &cases {
        let p = project_one(g, &cam);
        assert_eq!(p.cull, *want, "{what}");
        assert_eq!(p.visible, want.is_none(), "{what}");
        if !p.visible {
            assert_eq!(p, ProjectedGaussian::culled(p.cull.unwrap_or(CullReason::NonFinite)), "{what}");
        }
    }

    // Unused higher SH coefficients may hold anything when the active degree ignores them.
    let mut g = good.clone();
    g.sh = [good.sh.clone(), vec![f32::NAN; 9]].concat();
    let s = scene(1, &[g]);
    assert!(project(&s, &cam, 0).expect("valid")[0].visible);
    assert_eq!(project(&s, &cam, 1).expect("valid")[0].cull, Some(CullReason::NonFinite));

    // Culled Gaussians leave no trace: the image equals that of the good Gaussian alone.
    let mut all: Vec<G> = cases.iter().filter(|c| c.2.is_some()).map(|c| c.1.clone()).collect();
    all.insert(3, good.clone());
    let with = render(&scene(0, &all), &cam, BG, 0).expect("render");
    let alone = render(&scene(0, &[good]), &cam, BG, 0).expect("render");
    assert!(with.rgb.iter().flatten().all(|v| v.is_finite()));
    assert_eq!(with.rgb, alone.rgb);
    assert_eq!(with.final_t, alone.final_t);
    assert_eq!(with.depth, alone.depth);
}

#[test]
fn large_offscreen_gaussian_colours_the_edge() {
    let cam = centred_camera();
    // Centre at u = −20 (left of the image): x = (−20 − 32.5)·z/f.
    let g = iso([-2.625, 0.0, 5.0], 0.5, 0.9, [0.2, 0.9, 0.4]);
    let p = project_one(&g, &cam);
    assert!(p.visible, "{:?}", p.cull);
    assert_close("u", p.mean2d[0], -20.0, 1e-12);
    assert_eq!(p.mean2d[1], 32.5);

    // x/z = −0.525 is beyond the guard 1.3·tan(fov_x/2) = 1.3·64/200 = 0.416, so J is
    // evaluated at tx = −0.416·z: J = [[20, 0, 100·0.416·5/25], [0, 20, 0]].
    let sigma2 = f64::from(g.log_scale[0]).exp().powi(2);
    let j13 = 100.0 * (1.3 * 64.0 / 200.0) * 5.0 / 25.0;
    let a = sigma2 * (400.0 + j13 * j13) + 0.3;
    let c = sigma2 * 400.0 + 0.3;
    assert_close("cov a (clamped Jacobian)", p.cov2d[0], a, 1e-12);
    assert_close("cov c", p.cov2d[2], c, 1e-12);
    // λmax = a (b = 0, (a − c)²/4 > 0.1): radius = ceil(3·sqrt(117.6)) = 33.
    assert_eq!(p.radius, 33);
    // Inria x = −20.5: min trunc(−53.5/16) = −3 → 0, max trunc(27.5/16) = 1;
    // y = 32: min trunc(−1/16) = 0, max trunc(80/16) = 5 → 4.
    assert_eq!(p.tile_rect, ([0, 0], [1, 4]));

    let img = render(&scene(0, std::slice::from_ref(&g)), &cam, BG, 0).expect("render");
    let op = opacity_of(&g);
    let color = dc_color(&g);
    for x in [0u32, 5] {
        let dx = -20.0 - (f64::from(x) + 0.5);
        let alpha = op * (-0.5 * dx * dx / a).exp();
        let want = [0, 1, 2].map(|k| alpha * color[k] + (1.0 - alpha) * BG[k]);
        assert_rgb("edge pixel", pixel_rgb(&img, x, 32), want, 1e-12);
    }

    // A small Gaussian at the same place has a radius box that misses the image.
    let small = iso([-2.625, 0.0, 5.0], 0.05, 0.9, [0.2, 0.9, 0.4]);
    assert_eq!(project_one(&small, &cam).cull, Some(CullReason::OutsideImage));
}

#[test]
fn early_stop_before_the_saturating_gaussian() {
    let cam = centred_camera();
    let colours = [[0.9, 0.1, 0.1], [0.1, 0.9, 0.1], [0.1, 0.1, 0.9], [0.9, 0.9, 0.9], [0.9, 0.1, 0.9]];
    // A faint Gaussian in front (α < 1/255: skipped, but it is list entry 1), then five
    // opaque layers straight ahead at depths 2..6.
    let mut gaussians = vec![iso([0.0, 0.0, 1.5], 0.1, 0.002, [0.5; 3])];
    for (k, rgb) in colours.iter().enumerate() {
        gaussians.push(iso([0.0, 0.0, 2.0 + k as f32], 0.1, 0.95, *rgb));
    }
    // Store them back to front to show that depth, not index, orders the list.
    gaussians.reverse();
    let s = scene(0, &gaussians);
    let img = render(&s, &cam, BG, 0).expect("render");
    let i = img.index(32, 32);

    // Transmittance after layers: 0.05, 0.0025, 1.25e-4; the fourth would give 6.25e-6 < 1e-4,
    // so blending stops before it and it adds nothing.
    let layers: Vec<&G> = gaussians.iter().rev().skip(1).collect();
    let mut t = 1.0;
    let mut color = [0.0; 3];
    let (mut wz, mut w) = (0.0, 0.0);
    for g in &layers[..3] {
        let alpha = opacity_of(g);
        let c = dc_color(g);
        for k in 0..3 {
            color[k] += c[k] * alpha * t;
        }
        wz += f64::from(g.mean[2]) * alpha * t;
        w += alpha * t;
        t *= 1.0 - alpha;
    }
    assert!(t > 1e-4 && t * (1.0 - opacity_of(layers[3])) < 1e-4);
    let want = [0, 1, 2].map(|k| color[k] + t * BG[k]);
    assert_rgb("pixel", img.rgb[i], want, 1e-12);
    assert_close("final T", img.final_t[i], t, 1e-12);
    assert_close("alpha", img.alpha[i], 1.0 - t, 1e-12);
    assert_close("depth", img.depth[i], wz / w, 1e-12);
    // T drops below 0.5 after the first layer.
    assert_eq!(img.median_depth[i], 2.0);
    // Faint entry + 3 layers; the stopping layer does not count.
    assert_eq!(img.n_contrib[i], 4);
}

#[test]
fn tile_rect_on_tile_borders() {
    // f = 128, z = 2: Inria x = 64·X + 32 exactly; y fixed at Inria 40.
    let cam = camera(64, 64, 128.0, 32.5, 32.5);
    let at = |u_inria: f32| iso([(u_inria - 32.0) / 64.0, 8.0 / 64.0, 2.0], 1e-9, 0.5, [0.5; 3]);
    // A point-like Gaussian: cov = 0.3·I, λ = 0.3 + sqrt(0.1), radius ceil(2.35) = 3.
    assert_eq!(project_one(&at(16.0), &cam).radius, 3);
    let cases = [
        // (Inria x, [min.x, max.x)); y is always [trunc(37/16), trunc(58/16)) = [2, 3).
        (13.0, [0, 1]), // max trunc(31/16) = 1: the box [10, 16] touches x = 16 (tile 1) but Inria excludes it
        (14.0, [0, 2]), // max trunc(32/16) = 2
        (16.0, [0, 2]), // centre on the border: min trunc(13/16) = 0
        (18.5, [0, 2]), // min trunc(15.5/16) = 0
        (19.0, [1, 2]), // min trunc(16/16) = 1
        (-2.0, [0, 1]), // min trunc(−5/16) = 0 (toward zero), max trunc(16/16) = 1
        (61.0, [3, 4]), // max trunc(79/16) = 4 = grid
    ];
    for (u, want) in cases {
        let p = project_one(&at(u), &cam);
        assert_eq!(p.tile_rect, ([want[0], 2], [want[1], 3]), "Inria x {u}");
        assert_eq!(p.tiles_touched, want[1] - want[0], "Inria x {u}");
    }
    // Boxes that end before the first pixel centre or start beyond the grid are culled.
    for u in [-3.0, 67.0] {
        assert_eq!(project_one(&at(u), &cam).cull, Some(CullReason::OutsideImage), "Inria x {u}");
    }

    // Tile lists hold a Gaussian exactly in the tiles of its rectangle.
    let s = scene(0, &[at(13.0), at(16.0)]);
    let projected = project(&s, &cam, 0).expect("valid");
    let grid = tile_grid(64, 64, 16);
    assert_eq!(grid, [4, 4]);
    let lists = tile_lists(&projected, grid);
    for ty in 0..4 {
        for tx in 0..4 {
            let want: Vec<usize> = match (tx, ty) {
                (0, 2) => vec![0, 1],
                (1, 2) => vec![1],
                _ => vec![],
            };
            assert_eq!(lists[(ty * 4 + tx) as usize], want, "tile ({tx}, {ty})");
        }
    }

    // A width that is not a multiple of 16: 70 px → 5 tiles, the last one partial.
    let cam = camera(70, 20, 128.0, 35.5, 10.5);
    let at = |u_inria: f32| iso([(u_inria - 35.0) / 64.0, 0.0, 2.0], 1e-9, 0.5, [0.5; 3]);
    let p = project_one(&at(69.0), &cam);
    assert_eq!(p.tile_rect, ([4, 0], [5, 1]));
    assert_eq!(project_one(&at(100.0), &cam).cull, Some(CullReason::OutsideImage));
}

#[test]
fn front_gaussian_dominates() {
    let cam = centred_camera();
    let blue_back = iso([0.0, 0.0, 6.0], 0.2, 0.6, [0.05, 0.05, 0.95]);
    let red_front = iso([0.0, 0.0, 3.0], 0.1, 0.7, [0.95, 0.05, 0.05]);
    let s = scene(0, &[blue_back.clone(), red_front.clone()]);
    let projected = project(&s, &cam, 0).expect("valid");
    assert_eq!(depth_order(&projected), vec![1, 0]);
    let img = render(&s, &cam, BG, 0).expect("render");
    let i = img.index(32, 32);
    let (a1, a2) = (opacity_of(&red_front), opacity_of(&blue_back));
    let (c1, c2) = (dc_color(&red_front), dc_color(&blue_back));
    let want = [0, 1, 2].map(|k| a1 * c1[k] + (1.0 - a1) * a2 * c2[k] + (1.0 - a1) * (1.0 - a2) * BG[k]);
    assert_rgb("pixel", img.rgb[i], want, 1e-12);
    assert!(img.rgb[i][0] > 2.0 * img.rgb[i][2], "red in front dominates: {:?}", img.rgb[i]);
    let (w1, w2) = (a1, (1.0 - a1) * a2);
    assert_close("depth", img.depth[i], (w1 * 3.0 + w2 * 6.0) / (w1 + w2), 1e-12);
    assert_eq!(img.median_depth[i], 3.0);
    assert_eq!(img.n_contrib[i], 2);

    // Equal depths keep index order: index 0 is blended first.
    let first = iso([0.0, 0.0, 4.0], 0.1, 0.7, [0.95, 0.05, 0.05]);
    let second = iso([0.0, 0.0, 4.0], 0.1, 0.6, [0.05, 0.05, 0.95]);
    let s = scene(0, &[first.clone(), second.clone()]);
    assert_eq!(depth_order(&project(&s, &cam, 0).expect("valid")), vec![0, 1]);
    let img = render(&s, &cam, BG, 0).expect("render");
    let (a1, a2) = (opacity_of(&first), opacity_of(&second));
    let (c1, c2) = (dc_color(&first), dc_color(&second));
    let want = [0, 1, 2].map(|k| a1 * c1[k] + (1.0 - a1) * a2 * c2[k] + (1.0 - a1) * (1.0 - a2) * BG[k]);
    assert_rgb("tie pixel", pixel_rgb(&img, 32, 32), want, 1e-12);
}

#[test]
fn faint_alpha_is_skipped() {
    let cam = centred_camera();
    // 0.003 < 1/255 ≈ 0.00392: skipped entirely.
    let faint = iso([0.0, 0.0, 5.0], 0.1, 0.003, [1.0, 1.0, 1.0]);
    let img = render(&scene(0, std::slice::from_ref(&faint)), &cam, BG, 0).expect("render");
    let i = img.index(32, 32);
    assert_eq!(img.rgb[i], BG);
    assert_eq!((img.alpha[i], img.final_t[i], img.depth[i], img.n_contrib[i]), (0.0, 1.0, 0.0, 0));

    // 0.005 > 1/255 contributes.
    let visible = iso([0.0, 0.0, 5.0], 0.1, 0.005, [1.0, 1.0, 1.0]);
    let img = render(&scene(0, std::slice::from_ref(&visible)), &cam, BG, 0).expect("render");
    let op = opacity_of(&visible);
    assert_close("alpha", img.alpha[i], op, 1e-12);
    assert_eq!(img.n_contrib[i], 1);

    // Falloff: an opaque Gaussian (s = 4.3 px²) is below 1/255 four pixels out:
    // 0.9·exp(−0.5·16/4.3) ≈ 0.14 contributes, 0.9·exp(−0.5·36/4.3) ≈ 0.014 too, but
    // 0.9·exp(−0.5·49/4.3) ≈ 0.0030 at dx = 7 does not.
    let opaque = iso([0.0, 0.0, 5.0], 0.1, 0.9, [1.0, 1.0, 1.0]);
    let img = render(&scene(0, &[opaque]), &cam, BG, 0).expect("render");
    assert_eq!(img.n_contrib[img.index(36, 32)], 1);
    assert_eq!(img.n_contrib[img.index(38, 32)], 1);
    let far = img.index(39, 32);
    assert_eq!((img.n_contrib[far], img.rgb[far]), (0, BG));
}

#[test]
fn empty_inputs_and_bad_arguments() {
    let cam = centred_camera();
    let img = render(&scene(0, &[]), &cam, BG, 0).expect("render");
    assert_eq!(img.rgb.len(), 64 * 64);
    assert!(img.rgb.iter().all(|&c| c == BG));
    assert!(img.final_t.iter().all(|&t| t == 1.0));

    let g = iso([0.0, 0.0, 5.0], 0.1, 0.8, [0.9, 0.4, 0.2]);
    let zero = camera(0, 0, 100.0, 0.0, 0.0);
    let img = render(&scene(0, std::slice::from_ref(&g)), &zero, BG, 0).expect("render");
    assert!(img.rgb.is_empty());
    assert_eq!(project_one(&g, &zero).cull, Some(CullReason::OutsideImage));

    let mut bad = scene(0, std::slice::from_ref(&g));
    bad.opacity_logits.clear();
    assert!(render(&bad, &cam, BG, 0).is_err());
    let mut bad_cam = cam;
    bad_cam.fx = 0.0;
    assert!(render(&scene(0, &[g]), &bad_cam, BG, 0).is_err());
}
