//! GPU densification against a plain CPU model of Inria's densify_and_prune rules.

mod common;

use glam::Vec3;
use vksplat::camera::Camera;
use vksplat::render::{BackwardOptions, GpuGradients, GpuScene, RenderOptions, Renderer};
use vksplat::scene::{GaussianScene, SplatKind};
use vksplat::train::{Densifier, DensifyParams, DensifyStats};
use vksplat::vk::Buffer;

fn hash_u32(v: u32) -> u32 {
    let state = v.wrapping_mul(747796405).wrapping_add(2891336453);
    let word = ((state >> ((state >> 28) + 4)) ^ state).wrapping_mul(277803737);
    (word >> 22) ^ word
}

fn uniform01(key: u32) -> f64 {
    ((hash_u32(key) >> 8) as f64 + 1.0) / 16777216.0
}

/// The split offset z of new row `row` (same hash and Box-Muller as glsl/train/densify_split.comp).
fn normal3(seed: u32, row: u32) -> [f64; 3] {
    let key = hash_u32(seed ^ hash_u32(row));
    let (u1, u2, u3, u4) = (uniform01(key), uniform01(key + 1), uniform01(key + 2), uniform01(key + 3));
    let tau = std::f64::consts::TAU;
    let (r1, r2) = ((-2.0 * u1.ln()).sqrt(), (-2.0 * u3.ln()).sqrt());
    [r1 * (tau * u2).cos(), r1 * (tau * u2).sin(), r2 * (tau * u4).cos()]
}

fn random_scene(rng: &mut common::Rng, n: usize) -> GaussianScene {
    let f = |rng: &mut common::Rng, lo: f32, hi: f32| lo + (hi - lo) * (rng.below(1 << 20) as f32 / (1 << 20) as f32);
    GaussianScene {
        means: (0..n).map(|_| [f(rng, -1.0, 1.0), f(rng, -1.0, 1.0), f(rng, -1.0, 1.0)]).collect(),
        // Largest scales well away from the clone/split limit exp(-3) (0.0498).
        log_scales: (0..n)
            .map(|i| if i % 2 == 0 { [f(rng, -6.0, -4.0); 3] } else { [f(rng, -2.5, -1.0), -5.0, -5.0] })
            .collect(),
        quats: (0..n).map(|_| [f(rng, 0.5, 1.0), f(rng, -0.5, 0.5), f(rng, -0.5, 0.5), f(rng, -0.5, 0.5)]).collect(),
        // Opacities either clearly above or clearly below 0.005 (logit -5.29).
        opacity_logits: (0..n).map(|i| if i % 7 == 3 { -8.0 } else { f(rng, -2.0, 3.0) }).collect(),
        sh_degree: 1,
        sh: (0..n * 12).map(|_| f(rng, -1.0, 1.0)).collect(),
        extra: Vec::new(),
    }
}

#[test]
fn densify_matches_cpu_rules() {
    let ctx = common::ctx();
    let dens = Densifier::new(&ctx).unwrap();
    let mut rng = common::Rng::for_test("densify");
    // (count, cap, screen-radius limit, world-scale limit): pruning by size off, then on.
    let cases = [
        (1usize, u32::MAX, 0.0f32, 0.0f32),
        (300, u32::MAX, 0.0, 0.0),
        (300, 320, 0.0, 0.0),
        (301, u32::MAX, 20.0, 0.2),
        (300, 330, 20.0, 0.2),
    ];
    // Each case also with an eligibility mask (`run_masked`, target-specific training): the
    // Gaussians left out are pruned, the others follow the rules as before.
    let cases = cases.iter().flat_map(|&c| [(c, false), (c, true)]);
    for ((n, cap, screen_limit, world_limit), masked) in cases {
        let scene = random_scene(&mut rng, n);
        let eligible: Vec<bool> = (0..n).map(|i| !masked || i % 4 != 1).collect();
        // Mean gradient either clearly above or below the 2e-4 threshold.
        let count: Vec<u32> = (0..n).map(|i| (i % 3) as u32).collect();
        let accum: Vec<f32> = (0..n).map(|i| count[i] as f32 * if rng.below(2) == 0 { 5e-4 } else { 5e-5 }).collect();
        let gpu = GpuScene::upload(&ctx, &scene).unwrap();
        let m = GpuScene::upload(&ctx, &GaussianScene { ..scene.clone() }).unwrap(); // moments = params
        let v = GpuScene::upload(&ctx, &scene).unwrap();
        let acc_buf = Buffer::from_slice(&ctx, "acc", &accum).unwrap();
        let cnt_buf = Buffer::from_slice(&ctx, "cnt", &count).unwrap();
        // Integer radii (as the projection makes them), around the limit: 20 stays, 21 goes.
        let radii: Vec<f32> =
            (0..n).map(|i| if i % 5 == 0 { 20.0 + (i % 2) as f32 } else { rng.below(41) as f32 }).collect();
        let radii_buf = Buffer::from_slice(&ctx, "radii", &radii).unwrap();
        let tracked = screen_limit > 0.0;
        let stats = DensifyStats {
            grad_accum: &acc_buf,
            grad_count: &cnt_buf,
            max_radii: if tracked { Some(&radii_buf) } else { None },
        };
        let params = DensifyParams {
            dense_scale_limit: (-3.0f32).exp(),
            max_gaussians: cap,
            seed: 99,
            prune_screen_radius: screen_limit,
            prune_world_scale: world_limit,
            ..DensifyParams::paper_defaults(1.0)
        };
        let (out, out_m, _out_v, report) = if masked {
            dens.run_masked(&ctx, &gpu, &m, &v, &stats, &params, Some(&eligible)).unwrap()
        } else {
            dens.run(&ctx, &gpu, &m, &v, &stats, &params).unwrap()
        };

        // CPU model.
        let mut keep = vec![];
        let mut clone = vec![];
        let mut split = vec![];
        for i in 0..n {
            let g = if count[i] > 0 { f64::from(accum[i]) / f64::from(count[i]) } else { 0.0 };
            let big = scene.log_scales[i].iter().fold(f32::MIN, |a, b| a.max(*b)).exp();
            let opacity = 1.0 / (1.0 + (-f64::from(scene.opacity_logits[i])).exp());
            // Inria's big_points_vs (max_radii2D > max_screen_size) and big_points_ws.
            let prune = !eligible[i]
                || opacity < 0.005
                || (screen_limit > 0.0 && radii[i] > screen_limit)
                || (world_limit > 0.0 && big > world_limit);
            let dense = g >= 2e-4;
            let is_split = dense && big > params.dense_scale_limit;
            if prune {
                continue;
            }
            if is_split {
                split.push(i);
            } else {
                keep.push(i);
                if dense {
                    clone.push(i);
                }
            }
        }
        let cap_total = (cap as usize).max(keep.len() + split.len());
        let n_clone = clone.len().min(cap_total - keep.len() - split.len());
        let n_split = split.len().min(cap_total - keep.len() - split.len() - n_clone);
        let mut rows: Vec<usize> = keep.clone();
        rows.extend(&split[n_split..]);
        let kept_rows = rows.len();
        rows.extend(&clone[..n_clone]);
        rows.extend(&split[..n_split]);
        rows.extend(&split[..n_split]);
        assert_eq!(report.after as usize, rows.len(), "n={n} cap={cap}: {report:?}");
        let pruned = n - keep.len() - split.len();
        assert_eq!(report.pruned as usize, pruned, "n={n} screen {screen_limit} world {world_limit} masked {masked}");
        if masked && n > 1 {
            let left_out = eligible.iter().filter(|&&e| !e).count();
            assert!(left_out > 0 && pruned >= left_out, "every Gaussian left out is pruned: {pruned} < {left_out}");
            let short = dens.run_masked(&ctx, &gpu, &m, &v, &stats, &params, Some(&eligible[..1]));
            assert!(short.is_err(), "a mask of the wrong length is an error");
        }
        if tracked {
            let by_size = (0..n).filter(|&i| radii[i] > screen_limit).count();
            assert!(by_size > 0 && pruned > by_size / 2, "the size rules prune: {pruned} of {n}");
        }
        assert_eq!(out.len() as usize, rows.len());
        let got = out.download().unwrap();
        let got_m = out_m.download().unwrap();
        let first_split = kept_rows + n_clone;
        for (row, &src) in rows.iter().enumerate() {
            assert_eq!(got.quats[row], scene.quats[src]);
            assert_eq!(got.opacity_logits[row], scene.opacity_logits[src]);
            assert_eq!(got.sh_of(row), scene.sh_of(src));
            // Moments: carried for kept rows, zero for new ones.
            let want_m = if row < kept_rows { scene.opacity_logits[src] } else { 0.0 };
            assert_eq!(got_m.opacity_logits[row], want_m, "row {row}");
            if row < first_split {
                assert_eq!(got.means[row], scene.means[src]);
                assert_eq!(got.log_scales[row], scene.log_scales[src]);
            } else {
                let z = normal3(params.seed, row as u32);
                let s = scene.log_scales[src].map(|l| f64::from(l).exp());
                let q = scene.quats[src].map(f64::from);
                let r = vksplat::reference::render3dgs::rotation_from_quat(q).unwrap();
                for (a, r_row) in r.iter().enumerate() {
                    let off: f64 = (0..3).map(|k| r_row[k] * s[k] * z[k]).sum();
                    let want = f64::from(scene.means[src][a]) + off;
                    assert!((f64::from(got.means[row][a]) - want).abs() < 1e-5, "row {row} axis {a}");
                    let ls = f64::from(scene.log_scales[src][a]) - 1.6f64.ln();
                    assert!((f64::from(got.log_scales[row][a]) - ls).abs() < 1e-5);
                }
            }
        }
    }
    common::assert_validation_clean(&ctx);
}

/// Inria's `max_radii2D`: per training step, for the Gaussians visible in it (radius > 0),
/// the largest screen radius so far; reset with the other statistics. The backward keeps it
/// (`GpuGradients::max_radii`); checked against the projection's radii of every frame.
#[test]
fn max_radii_accumulate_over_frames_and_prune() {
    max_radii_case(SplatKind::Gaussian3d, "densify_max_radii");
}

/// The same for 2DGS surfels: project_2dgs_backward keeps the surfel's screen radius (its 3σ
/// box, at least the low-pass footprint: what project_2dgs reports), so `--max-screen-size`
/// prunes surfels too; the projection's radii are also checked against the f64 reference's.
#[test]
fn surfel_max_radii_accumulate_over_frames_and_prune() {
    max_radii_case(SplatKind::Surfel2d, "densify_surfel_max_radii");
}

fn max_radii_case(kind: SplatKind, seed_name: &str) {
    let ctx = common::ctx();
    let mut rng = common::Rng::for_test(seed_name);
    let f = |rng: &mut common::Rng, lo: f32, hi: f32| lo + (hi - lo) * (rng.below(1 << 20) as f32 / (1 << 20) as f32);
    let n = 157;
    let mut scene = GaussianScene {
        means: (0..n).map(|_| [f(&mut rng, -1.5, 1.5), f(&mut rng, -1.5, 1.5), f(&mut rng, -1.5, 1.5)]).collect(),
        log_scales: (0..n)
            .map(|_| [f(&mut rng, -4.0, -0.5), f(&mut rng, -4.0, -1.0), f(&mut rng, -4.0, -1.0)])
            .collect(),
        quats: (0..n).map(|_| [f(&mut rng, 0.5, 1.0), f(&mut rng, -0.5, 0.5), f(&mut rng, -0.5, 0.5), 0.1]).collect(),
        opacity_logits: (0..n).map(|_| f(&mut rng, -1.0, 2.0)).collect(),
        sh_degree: 0,
        sh: (0..n * 3).map(|_| f(&mut rng, -1.0, 1.0)).collect(),
        extra: Vec::new(),
    };
    // The last one sits high above every camera's view: never visible.
    scene.means[n - 1] = [0.0, 100.0, 0.0];
    let gpu = GpuScene::upload_as(&ctx, &scene, kind).unwrap();
    let mut renderer = Renderer::new(&ctx).unwrap();
    let grads = GpuGradients::new(&ctx, &gpu).unwrap();
    // The gradient outputs poisoned (every backward overwrites them); the statistics start at 0.
    for b in [grads.means(), grads.log_scales(), grads.quats(), grads.opacity_logits(), grads.sh()] {
        b.upload(&vec![f32::NAN; (b.size() / 4) as usize]).unwrap();
    }
    let (w, h) = (61u32, 47u32);
    let mut want = vec![0.0f32; n];
    let mut frames_seen = vec![0u32; n];
    for frame in 0..4 {
        // Cameras around the scene at different distances: radii change from frame to frame,
        // and some Gaussians leave the view.
        let angle = frame as f32 * 1.3 + f(&mut rng, 0.0, 0.3);
        let dist = 3.0 + frame as f32;
        let eye = Vec3::new(dist * angle.cos(), 0.5, dist * angle.sin());
        let cam = Camera::look_at(w, h, 50.0, 50.0, eye, Vec3::ZERO, Vec3::Y);
        renderer.render(&gpu, &cam, &RenderOptions { poison: true, ..RenderOptions::default() }).unwrap();
        let projection = renderer.download_projection().unwrap();
        if kind == SplatKind::Surfel2d {
            // The GPU radius is the reference's (a ceil: equal unless the f32 box edge sits on
            // an integer).
            let reference = vksplat::reference::render2dgs::project_surfels(&scene, &cam, 0).unwrap();
            // (Visibility itself is tests/render2dgs's; a surfel at the image edge may differ.)
            let mut compared = 0;
            for (i, refp) in reference.iter().enumerate() {
                if refp.visible && projection.visible(i) {
                    compared += 1;
                    let e = refp.extent[0].max(refp.extent[1]);
                    let near_integer = (e - e.round()).abs() < 1e-4 * e.max(1.0);
                    assert!(
                        projection.radii[i] == refp.radius || near_integer,
                        "surfel {i}: radius {} vs reference {}",
                        projection.radii[i],
                        refp.radius
                    );
                }
            }
            assert!(compared > n / 4, "frame {frame}: {compared} surfels visible in both");
        }
        let pixel_grad: Vec<f32> = (0..3 * w * h).map(|_| f(&mut rng, -1.0, 1.0)).collect();
        renderer.backward_host(&gpu, &pixel_grad, None, None, &grads, &BackwardOptions::default()).unwrap();
        let g = grads.download().unwrap();
        assert!(g.means.iter().flatten().chain(g.quats.iter().flatten()).all(|v| v.is_finite()), "frame {frame}");
        for i in 0..n {
            if projection.visible(i) {
                assert!(projection.radii[i] > 0);
                want[i] = want[i].max(projection.radii[i] as f32);
                frames_seen[i] += 1;
            }
        }
        let got = grads.download_max_radii().unwrap();
        assert_eq!(got, want, "frame {frame}: max radii");
        assert_eq!(grads.download_accumulators().unwrap().2, frames_seen);
    }
    assert_eq!(want[n - 1], 0.0, "never visible");
    assert!(want.iter().any(|&r| r > 20.0) && want.iter().any(|&r| r > 0.0 && r <= 20.0), "{want:?}");

    // Densify with them: the prune count follows the CPU rule on the accumulated radii.
    let params = DensifyParams {
        prune_screen_radius: 20.0,
        grad_threshold: f32::INFINITY,
        ..DensifyParams::paper_defaults(1.0)
    };
    let stats = DensifyStats {
        grad_accum: &grads.grad2d_accum,
        grad_count: &grads.visible_count,
        max_radii: Some(&grads.max_radii),
    };
    let zeros = GpuScene::zeros(&ctx, gpu.len(), 0).unwrap();
    let (out, _, _, report) = Densifier::new(&ctx).unwrap().run(&ctx, &gpu, &zeros, &zeros, &stats, &params).unwrap();
    let opacity_ok = |i: usize| 1.0 / (1.0 + (-f64::from(scene.opacity_logits[i])).exp()) >= 0.005;
    let kept: Vec<usize> = (0..n).filter(|&i| opacity_ok(i) && want[i] <= 20.0).collect();
    assert_eq!(report.after as usize, kept.len(), "{report:?}");
    let got = out.download().unwrap();
    for (row, &src) in kept.iter().enumerate() {
        assert_eq!(got.means[row], scene.means[src], "row {row}");
    }

    // Reset: every statistic restarts from zero.
    grads.reset_accumulators().unwrap();
    assert!(grads.download_max_radii().unwrap().iter().all(|&r| r == 0.0));
    common::assert_validation_clean(&ctx);
}
