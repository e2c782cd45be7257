//! The GPU 2DGS (surfel) backward (`Renderer::backward` on a `SplatKind::Surfel2d` scene)
//! against f64 central finite differences of the surfel reference forward
//! (`reference::render2dgs`), for every parameter kind (centre, log scales, quaternion,
//! opacity logit, SH DC and rest), with the loss on RGB, depth, alpha, normal, distortion and
//! median depth separately and all together, in every accumulation mode (all together through an
//! orthographic camera too); bit-identity of the
//! deterministic mode; the densification accumulators; misuse.
//!
//! The loss is `L = Σ w·rgb + Σ v·depth + Σ u·alpha + Σ a·normal + Σ b·distortion + Σ c·median`
//! with random per-pixel weights (the pixel gradients given to the backward), over a random
//! background. The forward is piecewise smooth (skips, the T < 1e-4 stop, the ray-splat vs
//! low-pass branch, tile rectangles, depth order, SH clamps, the normal's facing flip, which
//! contributor is the median one), so a finite difference
//! is used only where neither evaluation changes any of those decisions ([`signature`]), and
//! scenes where the GPU's f32 blend could branch differently from the f64 reference (a pixel
//! near a threshold) are regenerated. Errors are relative,
//! `|gpu − fd| / max(|fd|, TINY · largest of the kind)`, and must stay ≤ 1e-3; a kind the loss
//! does not depend on (the median depth's log scales, opacity, colour) must read within that
//! absolute floor, 1e-3 · TINY of the largest gradient of any kind.

mod common;

use common::fd::{self, gpu_values, scene_bits, slots, Difference, KINDS};
use common::{renderer, Gen};

use glam::Vec3;
use vksplat::camera::Camera;
use vksplat::reference::render2dgs::{self, ProjectedSurfel};
use vksplat::reference::surfels_from_gpu;
use vksplat::render::{
    BackwardMode, BackwardOptions, GpuGradients, GpuScene, HostPixelGradients, PixelGradients, RenderOptions, Renderer,
    SURFEL_SCREEN_GRADIENT_LEN,
};
use vksplat::scene::{sh_coeffs, GaussianScene, SplatKind};
use vksplat::vk::Buffer;

fn camera(g: &mut Gen, width: u32, height: u32) -> Camera {
    let mut cam = common::orbit_camera(g, width, height);
    cam.cx += g.range(-2.0, 2.0);
    cam.cy += g.range(-2.0, 2.0);
    cam
}

/// Well-behaved surfels: opacity in [0.1, 0.9], tangent scales 0.06..0.5, the ignored third
/// log-scale random too (its gradient must be 0).
fn scene(g: &mut Gen, n: usize, degree: u32) -> GaussianScene {
    let mut s = GaussianScene { sh_degree: degree, ..GaussianScene::default() };
    let k = sh_coeffs(degree);
    for _ in 0..n {
        s.means.push([0; 3].map(|_| g.range(-0.9, 0.9)));
        s.log_scales.push([0; 3].map(|_| g.range(0.06f32.ln(), 0.5f32.ln())));
        s.quats.push([0; 4].map(|_| g.range(-1.0, 1.0)));
        let o = g.range(0.1, 0.9);
        s.opacity_logits.push((o / (1.0 - o)).ln());
        s.sh.extend((0..3 * k).map(|j| if j < 3 { g.range(-1.2, 1.2) } else { g.range(-0.3, 0.3) }));
    }
    s
}

fn project(scene: &GaussianScene, cam: &Camera) -> Vec<ProjectedSurfel> {
    render2dgs::project_surfels(scene, cam, 3).expect("project")
}

/// Every discrete decision of the reference forward, and (second) whether some pixel passes
/// within `rel` of a threshold where f32 and f64 may decide differently.
fn signature_of(projected: &[ProjectedSurfel], cam: &Camera, rel: f64) -> (Vec<u64>, bool) {
    let mut sig = Vec::new();
    let mut edge = false;
    let near_t = |v: f64, t: f64| (v - t).abs() <= rel * t.abs();
    for p in projected {
        let (lo, hi) = p.tile_rect;
        let c = p.clamped.map(u64::from);
        sig.push(u64::from(p.visible) | c[0] << 1 | c[1] << 2 | c[2] << 3);
        sig.push(u64::from(lo[0]) | u64::from(lo[1]) << 16 | u64::from(hi[0]) << 32 | u64::from(hi[1]) << 48);
    }
    sig.extend(render2dgs::surfel_depth_order(projected).into_iter().map(|i| i as u64));
    let grid = vksplat::reference::tile_grid(cam.width, cam.height, 16);
    let lists = render2dgs::surfel_tile_lists(projected, grid);
    let near = f64::from(cam.near);
    for y in 0..cam.height {
        for x in 0..cam.width {
            let list = &lists[((y / 16) * grid[0] + x / 16) as usize];
            let centre = [f64::from(x) + 0.5, f64::from(y) + 0.5];
            let mut t = 1.0f64;
            let mut median = 0u64; // list position + 1 << 1 | on the splat
            for (position, &gi) in list.iter().enumerate() {
                let s = &projected[gi];
                let code = match render2dgs::evaluate(s, centre, near) {
                    None => 1,
                    Some(hit) => {
                        edge |= (hit.rho3d - hit.rho2d).abs() <= 1e-3 * hit.rho3d.max(hit.rho2d);
                        edge |= near_t(hit.raw_alpha, render2dgs::ALPHA_MIN) || near_t(hit.raw_alpha, 0.99);
                        let alpha = hit.raw_alpha.min(render2dgs::ALPHA_MAX);
                        if alpha < render2dgs::ALPHA_MIN {
                            1
                        } else {
                            let test_t = t * (1.0 - alpha);
                            edge |= near_t(test_t, render2dgs::TRANSMITTANCE_MIN);
                            if test_t < render2dgs::TRANSMITTANCE_MIN {
                                2
                            } else {
                                // The median contributor: the last that saw T > 0.5.
                                edge |= near_t(t, render2dgs::MEDIAN_TRANSMITTANCE);
                                if t > render2dgs::MEDIAN_TRANSMITTANCE {
                                    median = (position as u64 + 1) << 1 | u64::from(hit.rho3d <= hit.rho2d);
                                }
                                t = test_t;
                                3 | u64::from(hit.rho3d <= hit.rho2d) << 2
                            }
                        }
                    }
                };
                sig.push((gi as u64) << 3 | code);
                if code == 2 {
                    break;
                }
            }
            // Code 4 (no splat decision has it): the median contributor's list position + 1
            // and whether it is on the splat (0: no contributor).
            sig.push(median << 3 | 4);
            sig.push(u64::MAX);
        }
    }
    (sig, edge)
}

fn signature(scene: &GaussianScene, cam: &Camera) -> Vec<u64> {
    let projected = project(scene, cam);
    let mut sig = signature_of(&projected, cam, 0.0).0;
    // The facing flip of each surfel's normal (n = W R[:,2] or its negation).
    for (i, p) in projected.iter().enumerate() {
        if !p.visible {
            continue;
        }
        let q = scene.quats[i].map(f64::from);
        let r = vksplat::reference::render3dgs::rotation_from_quat(q).expect("rotation");
        let w = cam.world_to_camera.to_cols_array_2d();
        let n: [f64; 3] = [0, 1, 2].map(|row| (0..3).map(|c| f64::from(w[c][row]) * r[c][2]).sum());
        let same = (0..3).map(|a| n[a] * p.normal[a]).sum::<f64>() > 0.0;
        sig.push(u64::from(same));
    }
    sig
}

/// Which terms are in the loss: rgb, depth, alpha, normal, distortion, median depth.
#[derive(Clone, Copy, Debug)]
struct Terms([bool; 6]);

const TERM_NAMES: [&str; 6] = ["rgb", "depth", "alpha", "normal", "distortion", "median"];

struct Weights {
    rgb: Vec<f32>,
    depth: Vec<f32>,
    alpha: Vec<f32>,
    normal: Vec<f32>,
    distortion: Vec<f32>,
    median: Vec<f32>,
    background: [f32; 3],
    terms: Terms,
}

impl Weights {
    fn random(g: &mut Gen, pixels: usize, terms: Terms) -> Self {
        let mut v = |n: usize, scale: f32, on: bool| -> Vec<f32> {
            (0..n).map(|_| if on { g.range(-scale, scale) } else { 0.0 }).collect()
        };
        let [rgb, depth, alpha, normal, distortion, median] = terms.0;
        let w = Self {
            rgb: v(3 * pixels, 1.0, rgb),
            depth: v(pixels, 0.2, depth),
            alpha: v(pixels, 1.0, alpha),
            normal: v(3 * pixels, 1.0, normal),
            // Non-negative, as the distortion regularizer's own gradient (λ / pixels): random
            // signs would cancel the per-pixel terms and amplify the f32 rounding of the
            // forward's NDC depth (see TINY).
            distortion: v(pixels, 100.0, distortion).into_iter().map(f32::abs).collect(),
            median: v(pixels, 0.2, median),
            background: [0.0; 3],
            terms,
        };
        Self { background: [g.range(0.0, 1.0), g.range(0.0, 1.0), g.range(0.0, 1.0)], ..w }
    }
}

fn loss(scene: &GaussianScene, cam: &Camera, w: &Weights) -> f64 {
    let bg = w.background.map(f64::from);
    let img = render2dgs::render_surfels(scene, cam, bg, 3).expect("render");
    let [use_rgb, use_depth, use_alpha, use_normal, use_dist, use_median] = w.terms.0;
    let mut l = 0.0;
    for i in 0..img.rgb.len() {
        for c in 0..3 {
            if use_rgb {
                l += f64::from(w.rgb[3 * i + c]) * img.rgb[i][c];
            }
            if use_normal {
                l += f64::from(w.normal[3 * i + c]) * img.normal[i][c];
            }
        }
        if use_depth {
            l += f64::from(w.depth[i]) * img.depth[i];
        }
        if use_alpha {
            l += f64::from(w.alpha[i]) * img.alpha[i];
        }
        if use_dist {
            l += f64::from(w.distortion[i]) * img.distortion[i];
        }
        if use_median {
            l += f64::from(w.median[i]) * img.median_depth[i];
        }
    }
    l
}

/// The relative-error floor, as a fraction of the largest gradient of a kind (tests/backward.rs
/// uses 1e-2): a gradient below it is measured against it, i.e. its absolute error may reach
/// 1e-3·TINY = 5e-5 of the largest. Surfels need the wider floor: the f32 forward rounds the
/// NDC-like distortion depth m ≈ 0.95 before shifting it by m₀ (≈ 5e-5 relative error on the
/// differences of surfels 0.1 apart in depth) and its ray-splat intersection carries ~1e-5
/// (tests/common's bound), and a loss with random-signed pixel weights sums per-pixel terms of
/// both signs: measured absolute errors up to 6e-5 of the largest (3.7e-5 on an opacity
/// gradient 3e-3 of the largest, distortion loss) where the 3DGS backward stays near 1e-6.
const TINY: f64 = 5e-2;

/// Finite differences of [`loss`] over every parameter (common::fd), skipped where a step
/// changes a pixel's decisions ([`signature`]). Richardson-extrapolated: nearly edge-on
/// surfels make the ray-splat intersection strongly curved (measured: a plain 1e-4 central
/// step left a 1% truncation error on one centre gradient).
fn finite_differences(scene: &GaussianScene, cam: &Camera, w: &Weights) -> (Vec<Vec<Option<f64>>>, usize) {
    let base_sig = signature(scene, cam);
    fd::finite_differences(scene, Difference::Richardson, |s| loss(s, cam, w), |s| signature(s, cam) == base_sig)
}

/// A scene with some visible surfels, some pixels on the splat and some under the low-pass
/// fallback, clear of every threshold; its camera and loss weights.
fn make_case(
    rng: &mut common::Rng,
    n: usize,
    width: u32,
    height: u32,
    terms: Terms,
) -> (GaussianScene, Camera, Weights) {
    make_case_with(rng, n, width, height, terms, false)
}

/// [`make_case`], through an orthographic camera where `orthographic`.
fn make_case_with(
    rng: &mut common::Rng,
    n: usize,
    width: u32,
    height: u32,
    terms: Terms,
    orthographic: bool,
) -> (GaussianScene, Camera, Weights) {
    let mut g = Gen(rng);
    for _ in 0..400 {
        let cam = camera(&mut g, width, height);
        let cam = if orthographic { common::orthographic(&cam) } else { cam };
        let s = scene(&mut g, n, 3);
        let projected = project(&s, &cam);
        if projected.iter().filter(|p| p.visible).count() == 0 {
            continue;
        }
        let (sig, mut edge) = signature_of(&projected, &cam, 1e-4);
        // The f32 error bound of the ray-splat intersection (tests/common).
        edge |= common::surfel_knife_edges(&projected, width, height, f64::from(cam.near), 1e-4).iter().any(|&e| e);
        let blended = |on: u64| sig.iter().any(|&c| c != u64::MAX && c & 7 == 3 | on << 2);
        if edge || !blended(1) || (n > 1 && !blended(0)) {
            continue;
        }
        // With a median-depth loss: median contributors on the splat (the (u, v) chain) and,
        // with several surfels, under the low-pass fallback (Tw.z).
        let median = |on: u64| sig.iter().any(|&c| c != u64::MAX && c & 7 == 4 && c >> 3 > 0 && (c >> 3) & 1 == on);
        if terms.0[5] && (!median(1) || (n > 1 && !median(0))) {
            continue;
        }
        return (s, cam, Weights::random(&mut g, (width * height) as usize, terms));
    }
    panic!("no surfel scene clear of the blend thresholds in 400 tries");
}

fn poison(buffer: &Buffer) {
    let words = (buffer.size() / 4) as usize;
    buffer.upload(&vec![f32::NAN; words]).expect("poison");
}

fn run_backward(
    r: &mut Renderer,
    scene: &GaussianScene,
    cam: &Camera,
    w: &Weights,
    mode: BackwardMode,
) -> (GaussianScene, GpuGradients) {
    let ctx = common::ctx();
    let gpu = GpuScene::upload_as(&ctx, scene, SplatKind::Surfel2d).expect("upload");
    let options = RenderOptions { background: w.background, active_sh_degree: None, poison: true, antialiased: false };
    r.render(&gpu, cam, &options).expect("render");
    let grads = GpuGradients::new(&ctx, &gpu).expect("gradient buffers");
    for b in [grads.means(), grads.log_scales(), grads.quats(), grads.opacity_logits(), grads.sh()] {
        poison(b);
    }
    let [_, depth, alpha, normal, dist, median] = w.terms.0;
    let host = HostPixelGradients {
        rgb: &w.rgb,
        depth: depth.then_some(w.depth.as_slice()),
        alpha: alpha.then_some(w.alpha.as_slice()),
        normal: normal.then_some(w.normal.as_slice()),
        distortion: dist.then_some(w.distortion.as_slice()),
        median_depth: median.then_some(w.median.as_slice()),
    };
    r.backward_host_with(&gpu, &host, &grads, &BackwardOptions { mode }).expect("backward");
    common::assert_validation_clean(&ctx);
    (grads.download().expect("download"), grads)
}

fn modes() -> Vec<BackwardMode> {
    if common::ctx().info().float32_atomic_add {
        vec![BackwardMode::FloatAtomic, BackwardMode::CasLoop, BackwardMode::Deterministic]
    } else {
        vec![BackwardMode::CasLoop, BackwardMode::Deterministic]
    }
}

#[test]
fn gradients_match_finite_differences() {
    let mut rng = common::Rng::for_test("backward2dgs_fd");
    let mut worst = [[0.0f64; 6]; 7];
    let mut worst_abs = [0.0f64; 6];
    let mut worst_independent = [0.0f64; 6];
    let mut worst_at: [[String; 6]; 7] = Default::default();
    let (mut total_skipped, mut total) = (0, 0);
    let only = |t: usize| Terms(std::array::from_fn(|i| i == t));
    // (surfels, width, height, terms)
    let cases = [
        (1usize, 32u32, 24u32, only(0)),
        (6, 40, 30, only(0)),
        (6, 40, 30, only(1)),
        (6, 40, 30, only(2)),
        (6, 40, 30, only(3)),
        (6, 40, 30, only(4)),
        (6, 40, 30, only(5)),
        (12, 40, 30, Terms([true; 6])),
        // The last case through an orthographic camera.
        (8, 32, 24, Terms([true; 6])),
    ];
    for (case, &(n, width, height, terms)) in cases.iter().enumerate() {
        let orthographic = case + 1 == cases.len();
        let (scene, cam, w) = make_case_with(&mut rng, n, width, height, terms, orthographic);
        let (fd, skipped) = finite_differences(&scene, &cam, &w);
        total_skipped += skipped;
        let row = if terms.0.iter().all(|&t| t) { 6 } else { terms.0.iter().position(|&t| t).unwrap_or(0) };
        let mut r = renderer();
        let largest_of = |v: &[Option<f64>]| v.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
        let largest_all = fd.iter().map(|v| largest_of(v)).fold(0.0, f64::max);
        for mode in modes() {
            let (grads, _) = run_backward(&mut r, &scene, &cam, &w, mode);
            for kind in 0..KINDS.len() {
                let got = gpu_values(&grads, kind);
                let want = &fd[kind];
                assert_eq!(got.len(), want.len());
                let largest = largest_of(want);
                if largest <= 1e-6 * largest_all {
                    // A kind the loss does not depend on (the median depth, a ray-plane
                    // intersection, has no tangent-scale, opacity or colour gradient; its
                    // finite differences are f64 rounding): the GPU's must be rounding too,
                    // within the absolute error the other kinds may have (1e-3 of the floor).
                    for (slot, (g, _)) in got.iter().zip(want).enumerate().filter(|(_, (_, f))| f.is_some()) {
                        total += 1;
                        let rel = g.abs() / largest_all.max(1e-30);
                        worst_independent[kind] = worst_independent[kind].max(rel);
                        assert!(
                            rel <= 1e-3 * TINY,
                            "case {case} ({terms:?}) {mode:?} {} slot {slot}: gpu {g:e}, the loss does not depend \
                             on it (largest gradient of any kind {largest_all:e})",
                            KINDS[kind]
                        );
                    }
                    continue;
                }
                let tiny = TINY * largest;
                for (slot, (g, f)) in got.iter().zip(want).enumerate() {
                    let Some(f) = f else { continue };
                    total += 1;
                    let ctx = || {
                        format!(
                            "case {case} ({terms:?}) {mode:?} n={n} {} surfel {} slot {}: gpu {g:e} fd {f:e}",
                            KINDS[kind],
                            slot / slots(kind, 3),
                            slot % slots(kind, 3)
                        )
                    };
                    assert!(g.is_finite(), "{}", ctx());
                    let err = (g - f).abs() / f.abs().max(tiny).max(1e-30);
                    worst_abs[kind] = worst_abs[kind].max((g - f).abs() / largest.max(1e-30));
                    if err > worst[row][kind] {
                        worst[row][kind] = err;
                        worst_at[row][kind] = format!("{} (|fd| / largest {:.1e})", ctx(), f.abs() / largest);
                    }
                    assert!(
                        err <= 1e-3,
                        "relative error {err:e}: {} (|fd| / largest {:.1e})",
                        ctx(),
                        f.abs() / largest
                    );
                }
            }
        }
    }
    for (row, name) in TERM_NAMES.iter().chain(&["all"]).enumerate() {
        for (kind, k) in KINDS.iter().enumerate() {
            eprintln!("loss on {name}: max relative error {k}: {:.1e} at {}", worst[row][kind], worst_at[row][kind]);
        }
    }
    for (kind, k) in KINDS.iter().enumerate() {
        eprintln!(
            "max |gpu - fd| / largest of the kind, {k}: {:.1e}; where the loss does not depend on it, max |gpu| / \
             largest of any kind {:.1e}",
            worst_abs[kind], worst_independent[kind]
        );
    }
    eprintln!("finite differences skipped (a step changed a discrete decision): {total_skipped}, compared {total}");
}

/// Stage check: the blend backward alone (the screen-space gradient records) against finite
/// differences of `rasterize_surfels` over the GPU's own projection (mean2d, normal, opacity,
/// colour and the nine transform entries of each record perturbed in f64), all six terms.
#[test]
fn blend_backward_matches_rasterize_finite_differences() {
    let mut rng = common::Rng::for_test("backward2dgs_blend_stage");
    let (scene, cam, w) = make_case(&mut rng, 8, 40, 30, Terms([true; 6]));
    stage_check(&scene, &cam, &w);
}

fn stage_check(scene: &GaussianScene, cam: &Camera, w: &Weights) {
    let mut r = renderer();
    let _ = run_backward(&mut r, scene, cam, w, BackwardMode::CasLoop);
    let screen = r.download_surfel_screen_gradients().expect("screen gradients");
    let projected = surfels_from_gpu(&r.download_projection().expect("projection"));
    let bg = w.background.map(f64::from);
    let near = f64::from(cam.near);
    let loss_of = |p: &[ProjectedSurfel]| -> f64 {
        let img = render2dgs::rasterize_surfels(p, cam.width, cam.height, bg, near, 16);
        let mut l = 0.0;
        for i in 0..img.rgb.len() {
            for c in 0..3 {
                l += f64::from(w.rgb[3 * i + c]) * img.rgb[i][c] + f64::from(w.normal[3 * i + c]) * img.normal[i][c];
            }
            l += f64::from(w.depth[i]) * img.depth[i] + f64::from(w.alpha[i]) * img.alpha[i];
            l += f64::from(w.distortion[i]) * img.distortion[i] + f64::from(w.median[i]) * img.median_depth[i];
        }
        l
    };
    let base_sig = signature_of(&projected, cam, 0.0).0;
    type Field = fn(&mut ProjectedSurfel, usize) -> &mut f64;
    // (name, first index in the record, entries, accessor)
    let fields: [(&str, usize, usize, Field); 6] = [
        ("mean2d", 0, 2, |p, j| &mut p.mean2d[j]),
        ("normal", 2, 3, |p, j| &mut p.normal[j]),
        ("opacity", 5, 1, |p, _| &mut p.opacity),
        ("colour", 6, 3, |p, j| &mut p.color[j]),
        ("transform", 9, 9, |p, j| &mut p.transform[j / 3][j % 3]),
        ("(unused)", 0, 0, |p, _| &mut p.opacity),
    ];
    let mut worst = [0.0f64; 6];
    for (f, &(name, first, entries, field)) in fields.iter().enumerate() {
        for j in 0..entries {
            let mut fd = vec![None; projected.len()];
            for i in (0..projected.len()).filter(|&i| projected[i].visible) {
                let mut plus = projected.clone();
                let mut minus = projected.clone();
                let h = 1e-6 * field(&mut plus[i], j).abs().max(1.0);
                *field(&mut plus[i], j) += h;
                *field(&mut minus[i], j) -= h;
                if signature_of(&plus, cam, 0.0).0 != base_sig || signature_of(&minus, cam, 0.0).0 != base_sig {
                    continue;
                }
                fd[i] = Some((loss_of(&plus) - loss_of(&minus)) / (2.0 * h));
            }
            let largest = fd.iter().flatten().fold(0.0f64, |m, v: &f64| m.max(v.abs()));
            for (i, want) in fd.iter().enumerate() {
                let Some(want) = want else { continue };
                let got = f64::from(screen[i][first + j]);
                let err = (got - want).abs() / want.abs().max(TINY * largest).max(1e-30);
                worst[f] = worst[f].max(err);
                assert!(err <= 1e-3, "{name}[{j}] of surfel {i}: gpu {got:e} fd {want:e} (relative error {err:e})");
            }
        }
    }
    for ((name, _, _, _), e) in fields.iter().zip(worst).take(5) {
        eprintln!("blend stage: max relative error {name}: {e:.1e}");
    }
    assert_eq!(screen[0].len(), SURFEL_SCREEN_GRADIENT_LEN);
}

/// Deterministic mode gives the same bits on every run (many overlapping surfels, every loss
/// term), and every mode agrees with it.
#[test]
fn deterministic_mode_is_bit_identical() {
    let mut rng = common::Rng::for_test("backward2dgs_deterministic");
    let mut g = Gen(&mut rng);
    let (width, height) = (97, 63);
    let cam = camera(&mut g, width, height);
    let scene = scene(&mut g, 300, 3);
    let w = Weights::random(&mut g, (width * height) as usize, Terms([true; 6]));
    let mut r = renderer();
    let (first, _) = run_backward(&mut r, &scene, &cam, &w, BackwardMode::Deterministic);
    let screen_first = r.download_surfel_screen_gradients().expect("screen gradients");
    assert!(scene_bits(&first).iter().all(|&b| f32::from_bits(b).is_finite()), "non-finite gradient");
    for run in 1..3 {
        let (again, _) = run_backward(&mut r, &scene, &cam, &w, BackwardMode::Deterministic);
        assert!(scene_bits(&first) == scene_bits(&again), "deterministic run {run} differs from run 0");
        let screen = r.download_surfel_screen_gradients().expect("screen gradients");
        assert!(
            screen.iter().flatten().map(|v| v.to_bits()).eq(screen_first.iter().flatten().map(|v| v.to_bits())),
            "deterministic screen gradients of run {run} differ"
        );
    }
    let d = scene_bits(&first);
    let largest = d.iter().map(|&b| f64::from(f32::from_bits(b)).abs()).fold(0.0, f64::max);
    assert!(largest > 0.0);
    for mode in modes().into_iter().filter(|&m| m != BackwardMode::Deterministic) {
        let (other, _) = run_backward(&mut r, &scene, &cam, &w, mode);
        let a = scene_bits(&other);
        let (mut differ, mut worst) = (0, 0.0f64);
        for (x, y) in a.iter().zip(&d) {
            let (x, y) = (f64::from(f32::from_bits(*x)), f64::from(f32::from_bits(*y)));
            differ += usize::from(x != y);
            worst = worst.max((x - y).abs() / largest);
        }
        eprintln!(
            "{mode:?} vs deterministic: {differ} of {} values differ, max difference {worst:e} of the largest",
            a.len()
        );
        assert!(worst < 1e-5, "{mode:?} and deterministic gradients disagree: {worst:e}");
    }
}

/// Densification accumulators (diff-surfel-rasterization's dL/dTu.z, dL/dTv.z signal) and culled
/// surfels (behind the camera, NaN): every gradient of theirs 0 over poisoned buffers.
#[test]
fn accumulators_and_culled_surfels() {
    let mut rng = common::Rng::for_test("backward2dgs_accumulators");
    let (mut scene, cam, w) = make_case(&mut rng, 8, 40, 30, Terms([true; 6]));
    let behind = cam.world_to_camera.inverse().transform_point3(Vec3::new(0.0, 0.0, -2.0));
    for mean in [behind.to_array(), [f32::NAN, 0.0, 0.0]] {
        scene.means.push(mean);
        scene.log_scales.push([-1.0; 3]);
        scene.quats.push([1.0, 0.0, 0.0, 0.0]);
        scene.opacity_logits.push(0.0);
        scene.sh.extend(std::iter::repeat_n(0.1, 48));
    }
    let ctx = common::ctx();
    let gpu = GpuScene::upload_as(&ctx, &scene, SplatKind::Surfel2d).expect("upload");
    let mut r = renderer();
    let options = RenderOptions { background: w.background, active_sh_degree: None, poison: true, antialiased: false };
    r.render(&gpu, &cam, &options).expect("render");
    let grads = GpuGradients::new(&ctx, &gpu).expect("gradients");
    for b in [grads.means(), grads.log_scales(), grads.quats(), grads.opacity_logits(), grads.sh()] {
        poison(b);
    }
    let host = HostPixelGradients {
        rgb: &w.rgb,
        depth: Some(&w.depth),
        alpha: Some(&w.alpha),
        normal: Some(&w.normal),
        distortion: Some(&w.distortion),
        median_depth: Some(&w.median),
    };
    let mut some_lowpass = false;
    let mut some_signal = false;
    for step in 1..=2u32 {
        r.backward_host_with(&gpu, &host, &grads, &BackwardOptions::default()).expect("backward");
        let screen = r.download_surfel_screen_gradients().expect("screen");
        assert!(r.download_screen_gradients().is_err(), "3DGS records of a surfel frame");
        let (acc, abs_acc, count) = grads.download_accumulators().expect("accumulators");
        let projection = r.download_projection().expect("projection");
        let g = grads.download().expect("gradients");
        for i in 0..scene.len() {
            if !projection.visible(i) {
                assert_eq!((acc[i], abs_acc[i], count[i]), (0.0, 0.0, 0), "culled surfel {i}");
                assert!(g.means[i].iter().chain(&g.log_scales[i]).chain(&g.quats[i]).all(|&v| v == 0.0));
                assert_eq!(g.opacity_logits[i], 0.0);
                assert!(g.sh[i * 48..(i + 1) * 48].iter().all(|&v| v == 0.0));
                continue;
            }
            assert_eq!(count[i], step, "surfel {i}");
            assert_eq!(g.log_scales[i][2], 0.0, "the ignored third log-scale");
            let s = screen[i];
            // diff-surfel-rasterization's densification gradient: (dL/dTu.z, dL/dTv.z) times
            // the depth Tw.z, in NDC units (W/2, H/2).
            let z = f64::from(projection.transforms[i][8]);
            let (hw, hh) = (f64::from(cam.width) / 2.0, f64::from(cam.height) / 2.0);
            let norm = (f64::from(s[11]) * z * hw).hypot(f64::from(s[14]) * z * hh);
            let abs_norm = (f64::from(s[18]) * z * hw).hypot(f64::from(s[19]) * z * hh);
            some_lowpass |= s[0] != 0.0 || s[1] != 0.0;
            some_signal |= norm > 0.0;
            assert!((f64::from(acc[i]) - f64::from(step) * norm).abs() <= 4e-5 * norm.max(1e-12), "{i}");
            assert!((f64::from(abs_acc[i]) - f64::from(step) * abs_norm).abs() <= 4e-5 * abs_norm.max(1e-12));
            assert!(abs_norm + 1e-12 >= norm, "absgrad is at least the gradient norm");
        }
        assert!(scene_bits(&g).iter().all(|&b| f32::from_bits(b).is_finite()));
    }
    assert!(some_lowpass, "no surfel had a low-pass pixel");
    assert!(some_signal, "no surfel had a densification gradient");
    common::assert_validation_clean(&ctx);
}

/// Empty and all-culled surfel frames (zero gradients in every mode), and misuse: errors, not
/// panics.
#[test]
fn empty_frames_and_errors() {
    let ctx = common::ctx();
    let mut rng = common::Rng::for_test("backward2dgs_errors");
    let (scene, cam, w) = make_case(&mut rng, 2, 32, 24, Terms([true; 6]));
    let mut r = renderer();
    let surfels = GpuScene::upload_as(&ctx, &scene, SplatKind::Surfel2d).expect("upload");
    let gaussians = GpuScene::upload(&ctx, &scene).expect("upload");
    let grads = GpuGradients::new(&ctx, &surfels).expect("gradients");
    let opts = BackwardOptions::default();
    let host = |normal: Option<&'static [f32]>| HostPixelGradients { rgb: &w.rgb, normal, ..Default::default() };
    // Normal / distortion gradients on a 3DGS frame.
    r.render(&gaussians, &cam, &RenderOptions::default()).expect("render");
    let normal: &'static [f32] = Box::leak(w.normal.clone().into_boxed_slice());
    let err = r.backward_host_with(&gaussians, &host(Some(normal)), &grads, &opts).unwrap_err().to_string();
    assert!(err.contains("surfel"), "{err}");
    let median = HostPixelGradients { rgb: &w.rgb, median_depth: Some(&w.median), ..Default::default() };
    let err = r.backward_host_with(&gaussians, &median, &grads, &opts).unwrap_err().to_string();
    assert!(err.contains("surfel"), "median depth gradient on a 3DGS frame: {err}");
    // A surfel frame: short normal / distortion, a 3DGS scene.
    r.render(&surfels, &cam, &RenderOptions::default()).expect("render");
    assert!(r.backward_host_with(&surfels, &host(Some(&normal[1..])), &grads, &opts).is_err(), "short normal");
    let short = HostPixelGradients { rgb: &w.rgb, distortion: Some(&w.distortion[1..]), ..Default::default() };
    assert!(r.backward_host_with(&surfels, &short, &grads, &opts).is_err(), "short distortion");
    let short = HostPixelGradients { rgb: &w.rgb, median_depth: Some(&w.median[1..]), ..Default::default() };
    assert!(r.backward_host_with(&surfels, &short, &grads, &opts).is_err(), "short median depth");
    assert!(r.backward_host_with(&gaussians, &host(None), &grads, &opts).is_err(), "kind mismatch");
    let pg = PixelGradients::rgb(grads.means());
    assert!(r.backward(&surfels, &pg, &grads, &opts).is_err(), "rgb buffer too small");
    // Empty scene and everything culled: zero gradients over poisoned buffers.
    for s in [GaussianScene { sh_degree: 3, ..GaussianScene::default() }, {
        let mut s = scene.clone();
        s.means.iter_mut().for_each(|m| *m = [f32::NAN; 3]);
        s
    }] {
        let gpu = GpuScene::upload_as(&ctx, &s, SplatKind::Surfel2d).expect("upload");
        let grads = GpuGradients::new(&ctx, &gpu).expect("gradients");
        r.render(&gpu, &cam, &RenderOptions::default()).expect("render");
        for mode in modes() {
            for b in [grads.means(), grads.log_scales(), grads.quats(), grads.opacity_logits(), grads.sh()] {
                poison(b);
            }
            let all = HostPixelGradients {
                rgb: &w.rgb,
                depth: Some(&w.depth),
                alpha: Some(&w.alpha),
                normal: Some(&w.normal),
                distortion: Some(&w.distortion),
                median_depth: Some(&w.median),
            };
            r.backward_host_with(&gpu, &all, &grads, &BackwardOptions { mode }).expect("backward");
            let g = grads.download().expect("download");
            assert!(scene_bits(&g).iter().all(|&b| b == 0), "{mode:?}");
        }
    }
    common::assert_validation_clean(&ctx);
}

/// `Renderer::blend_backward_shape`: what each kind's blend backward pipelines were built with.
/// Nothing before a backward; the 3DGS shape after `set_blend_backward_workgroup`, the surfel one
/// only after a surfel backward; both follow the requested workgroup (rounded to whole
/// subgroups) and cover a 16×16 tile, and the surfel batch fits its larger staged record. The
/// surfel gradients (all five loss terms) agree across the two shapes up to summation order.
#[test]
fn blend_backward_shapes() {
    let ctx = common::ctx();
    let info = ctx.info();
    let mut rng = common::Rng::for_test("backward2dgs_shapes");
    let (scene, cam, w) = make_case(&mut rng, 7, 37, 29, Terms([true; 6]));
    assert_eq!(Renderer::new(&ctx).expect("renderer").blend_backward_shape(SplatKind::Gaussian3d), None);
    let mut r = renderer();
    let gpu = GpuScene::upload_as(&ctx, &scene, SplatKind::Surfel2d).expect("upload");
    let grads = GpuGradients::new(&ctx, &gpu).expect("gradients");
    let host = HostPixelGradients {
        rgb: &w.rgb,
        depth: Some(&w.depth),
        alpha: Some(&w.alpha),
        normal: Some(&w.normal),
        distortion: Some(&w.distortion),
        median_depth: Some(&w.median),
    };
    let s = info.subgroup_size.max(1);
    let default_wg = if info.device_type == "CPU" { 8.max(s) } else { 256 };
    let mut results = Vec::new();
    for (asked, want) in [(None, info.workgroup_size(default_wg)), (Some(4 * s + 1), info.workgroup_size(4 * s + 1))] {
        r.set_blend_backward_workgroup(asked).expect("backward pipelines");
        let g = r.blend_backward_shape(SplatKind::Gaussian3d).expect("3DGS shape after set_blend_backward_workgroup");
        assert_eq!(r.blend_backward_shape(SplatKind::Surfel2d), None, "surfel pipelines before a surfel backward");
        r.render(&gpu, &cam, &RenderOptions::default()).expect("render");
        r.backward_host_with(&gpu, &host, &grads, &BackwardOptions::default()).expect("backward");
        let sf = r.blend_backward_shape(SplatKind::Surfel2d).expect("surfel shape after a surfel backward");
        eprintln!("asked {asked:?}: 3DGS {g:?}, 2DGS {sf:?}");
        for shape in [g, sf] {
            assert_eq!(shape.workgroup, want, "{asked:?}");
            assert_eq!(shape.pixels_per_invocation, 256u32.div_ceil(shape.workgroup), "{shape:?}");
            // Counted with the smallest subgroup size the device may pick.
            assert!(shape.subgroups >= shape.workgroup.div_ceil(s).max(1), "{shape:?}");
            assert!(shape.batch >= 1 && shape.det_batch >= 1 && shape.det_batch <= shape.batch, "{shape:?}");
        }
        // Same tile walk, more shared memory per surfel: never a larger batch.
        assert_eq!((sf.workgroup, sf.pixels_per_invocation), (g.workgroup, g.pixels_per_invocation));
        assert!(sf.batch <= g.batch && sf.det_batch <= g.det_batch, "3DGS {g:?}, 2DGS {sf:?}");
        results.push(grads.download().expect("download"));
    }
    r.set_blend_backward_workgroup(None).expect("backward pipelines");
    assert_ne!(info.workgroup_size(default_wg), info.workgroup_size(4 * s + 1), "two different shapes");
    let fields = |g: &GaussianScene| -> Vec<Vec<f32>> {
        vec![
            g.means.concat(),
            g.log_scales.iter().map(|l| [l[0], l[1]]).collect::<Vec<_>>().concat(),
            g.quats.concat(),
            g.opacity_logits.clone(),
            g.sh.clone(),
        ]
    };
    for (k, (a, b)) in fields(&results[0]).iter().zip(&fields(&results[1])).enumerate() {
        let scale = a.iter().fold(0f32, |m, v| m.max(v.abs()));
        assert!(scale > 0.0 && scale.is_finite(), "field {k}: largest gradient {scale}");
        let worst = a.iter().zip(b).fold(0f32, |m, (x, y)| m.max((x - y).abs()));
        eprintln!("field {k}: largest difference across the shapes {:.2e} of the largest gradient", worst / scale);
        for (x, y) in a.iter().zip(b) {
            assert!(x.is_finite() && y.is_finite(), "field {k}: {x} vs {y}");
            assert!((x - y).abs() <= 1e-4 * scale, "field {k}: {x} vs {y} (largest {scale})");
        }
    }
    common::assert_validation_clean(&ctx);
}

/// Timing on the test device (not a benchmark: run with `--ignored --nocapture`): the 2DGS
/// backward of 5000 surfels at 160×120 in each mode, beside the 3DGS backward of the same
/// scene (same run, same device).
#[test]
#[ignore]
fn backward_timing() {
    let mut rng = common::Rng::for_test("backward2dgs_timing");
    let mut g = Gen(&mut rng);
    let (width, height) = (160, 120);
    let cam = camera(&mut g, width, height);
    let s = scene(&mut g, 5000, 3);
    let p = (width * height) as usize;
    let w = Weights::random(&mut g, p, Terms([true; 6]));
    let ctx = common::ctx();
    let mut r = renderer();
    let mut modes = vec![BackwardMode::CasLoop, BackwardMode::Deterministic];
    if ctx.info().float32_atomic_add {
        modes.push(BackwardMode::FloatAtomic);
    }
    for kind in [SplatKind::Gaussian3d, SplatKind::Surfel2d] {
        let gpu = GpuScene::upload_as(&ctx, &s, kind).expect("upload");
        let grads = GpuGradients::new(&ctx, &gpu).expect("gradients");
        let out = r.render(&gpu, &cam, &RenderOptions::default()).expect("render");
        eprintln!("{kind:?} forward: {:.2} ms GPU, {} intersections", out.gpu_ms, out.num_intersections);
        let surfel = kind == SplatKind::Surfel2d;
        let host = HostPixelGradients {
            rgb: &w.rgb,
            depth: Some(&w.depth),
            alpha: None,
            normal: surfel.then_some(w.normal.as_slice()),
            distortion: surfel.then_some(w.distortion.as_slice()),
            median_depth: surfel.then_some(w.median.as_slice()),
        };
        for &mode in &modes {
            let mut times: Vec<f64> = (0..5)
                .map(|_| r.backward_host_with(&gpu, &host, &grads, &BackwardOptions { mode }).expect("backward"))
                .collect();
            times.sort_by(f64::total_cmp);
            eprintln!(
                "{kind:?} backward {mode:?} (rgb, depth{}): median {:.2} ms GPU",
                if surfel { ", normal, distortion" } else { "" },
                times[2]
            );
        }
    }
}
