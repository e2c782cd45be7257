//! Linear blend skinning of Gaussians (`kernels::Skinning`) against the f64 reference
//! (`reference::skinning`) and the reference's backward against f64 central differences:
//! - random rigs (1, 7 and 300 joints with rotation, translation and some scale), 1–4
//!   influences per Gaussian (zero weights mixed in), 0, 1, 37 and 5,000 Gaussians, into
//!   poisoned output buffers;
//! - the backward from random upstream gradients, poisoned outputs;
//! - the joint gradient (pose refinement) summed over Gaussians, against the reference and
//!   bit-identical run to run; the reference against central differences;
//! - bad influences (weights not summing to 1, a joint out of range, NaN) and a non-finite
//!   pose are errors.

mod common;

use common::Gen;
use glam::{Mat4, Quat, Vec3};

use vksplat::kernels::{joint_rows_and_rotation, GpuJointPose, GpuSkinWeights, Skinning, JOINT_GRAD_WIDTH};
use vksplat::reference::skinning as reference;
use vksplat::vk::{Buffer, Recorder};

fn random_pose(g: &mut Gen, joints: usize) -> Vec<Mat4> {
    (0..joints)
        .map(|_| {
            let axis = Vec3::new(g.range(-1.0, 1.0), g.range(-1.0, 1.0), g.range(-1.0, 1.0)).normalize_or(Vec3::Y);
            let rotation = Quat::from_axis_angle(axis, g.range(-3.0, 3.0));
            let t = Vec3::new(g.range(-2.0, 2.0), g.range(-2.0, 2.0), g.range(-2.0, 2.0));
            Mat4::from_scale_rotation_translation(Vec3::splat(g.range(0.8, 1.25)), rotation, t)
        })
        .collect()
}

fn random_influences(g: &mut Gen, n: usize, joints: u32) -> (Vec<[u32; 4]>, Vec<[f32; 4]>) {
    let mut js = Vec::with_capacity(n);
    let mut ws = Vec::with_capacity(n);
    for _ in 0..n {
        let used = 1 + g.below(4) as usize;
        let mut w = [0.0f32; 4];
        for v in w.iter_mut().take(used) {
            *v = g.range(0.05, 1.0);
        }
        let sum: f32 = w.iter().sum();
        w.iter_mut().for_each(|v| *v /= sum);
        js.push([0; 4].map(|_| g.below(joints)));
        ws.push(w);
    }
    (js, ws)
}

fn host_pose(pose: &[Mat4]) -> (Vec<[f64; 12]>, Vec<[f64; 4]>) {
    pose.iter()
        .map(|m| {
            let (r, q) = joint_rows_and_rotation(m);
            (r.map(f64::from), q.map(f64::from))
        })
        .unzip()
}

fn close(a: f32, b: f64, tol: f64) -> bool {
    a.is_finite() && (f64::from(a) - b).abs() <= tol * (1.0 + b.abs())
}

#[test]
fn skinning_matches_the_reference() {
    let ctx = common::ctx();
    let passes = Skinning::new(&ctx).unwrap();
    let mut rng = common::Rng::for_test("skinning_forward_backward");
    let mut g = Gen(&mut rng);
    for (joints, n) in [(1usize, 37usize), (7, 5000), (300, 1), (7, 0)] {
        let pose = random_pose(&mut g, joints);
        let (js, ws) = random_influences(&mut g, n, joints as u32);
        let means_c: Vec<f32> = (0..3 * n).map(|_| g.range(-1.0, 1.0)).collect();
        let quats_c: Vec<f32> = (0..4 * n).map(|_| g.range(-1.0, 1.0)).collect();
        let grad_m: Vec<f32> = (0..3 * n).map(|_| g.range(-1.0, 1.0)).collect();
        let grad_q: Vec<f32> = (0..4 * n).map(|_| g.range(-1.0, 1.0)).collect();
        let buf = |name: &str, v: &[f32]| {
            let mut v = v.to_vec();
            v.push(0.0);
            Buffer::from_slice(&ctx, name, &v).unwrap()
        };
        let poisoned = |name: &str, len: usize| Buffer::from_slice(&ctx, name, &vec![f32::NAN; len + 1]).unwrap();
        let skin = GpuSkinWeights::upload(&ctx, &js, &ws, joints as u32).unwrap();
        let gpu_pose = GpuJointPose::upload(&ctx, &pose).unwrap();
        let (mc, qc, gm, gq) =
            (buf("means_c", &means_c), buf("quats_c", &quats_c), buf("gm", &grad_m), buf("gq", &grad_q));
        let (m, q, gmc, gqc) =
            (poisoned("m", 3 * n), poisoned("q", 4 * n), poisoned("gmc", 3 * n), poisoned("gqc", 4 * n));
        let mut rec = Recorder::new(&ctx).unwrap();
        passes.record_forward(&mut rec, &skin, &gpu_pose, &mc, &qc, &m, &q).unwrap();
        passes.record_backward(&mut rec, &skin, &gpu_pose, &gm, &gq, &gmc, &gqc).unwrap();
        rec.submit_and_wait().unwrap();
        let (m, q, gmc, gqc) = (
            m.download::<f32>(3 * n).unwrap(),
            q.download::<f32>(4 * n).unwrap(),
            gmc.download::<f32>(3 * n).unwrap(),
            gqc.download::<f32>(4 * n).unwrap(),
        );
        let (rows, rots) = host_pose(&pose);
        for i in 0..n {
            let w = ws[i].map(f64::from);
            let mean_c = [0, 1, 2].map(|c| f64::from(means_c[3 * i + c]));
            let quat_c = [0, 1, 2, 3].map(|c| f64::from(quats_c[4 * i + c]));
            let (want_m, want_q) = reference::skin(mean_c, quat_c, js[i], w, &rows, &rots);
            let up_m = [0, 1, 2].map(|c| f64::from(grad_m[3 * i + c]));
            let up_q = [0, 1, 2, 3].map(|c| f64::from(grad_q[4 * i + c]));
            let (want_gm, want_gq) = reference::skin_backward(js[i], w, &rows, &rots, up_m, up_q);
            let checks: [(&str, &[f32], &[f64]); 4] = [
                ("mean", &m, &want_m),
                ("grad mean", &gmc, &want_gm),
                ("quat", &q, &want_q),
                ("grad quat", &gqc, &want_gq),
            ];
            for (what, got, want) in checks {
                let w = want.len();
                for c in 0..w {
                    let v = got[w * i + c];
                    assert!(close(v, want[c], 1e-5), "{joints} joints, Gaussian {i} {what} {c}: {v} vs {}", want[c]);
                }
            }
        }
        common::assert_validation_clean(&ctx);
    }
}

/// The reference backward against central differences of `L = u·mean + v·quat`.
#[test]
fn reference_skinning_backward_matches_finite_differences() {
    let mut rng = common::Rng::for_test("skinning_fd");
    let mut g = Gen(&mut rng);
    let pose = random_pose(&mut g, 5);
    let (rows, rots) = host_pose(&pose);
    let (js, ws) = random_influences(&mut g, 20, 5);
    for i in 0..20 {
        let w = ws[i].map(f64::from);
        let mean_c = [0; 3].map(|_| f64::from(g.range(-1.0, 1.0)));
        let quat_c = [0; 4].map(|_| f64::from(g.range(-1.0, 1.0)));
        let u = [0; 3].map(|_| f64::from(g.range(-1.0, 1.0)));
        let v = [0; 4].map(|_| f64::from(g.range(-1.0, 1.0)));
        let loss = |m: [f64; 3], q: [f64; 4]| {
            let (pm, pq) = reference::skin(m, q, js[i], w, &rows, &rots);
            (0..3).map(|c| u[c] * pm[c]).sum::<f64>() + (0..4).map(|c| v[c] * pq[c]).sum::<f64>()
        };
        let (gm, gq) = reference::skin_backward(js[i], w, &rows, &rots, u, v);
        let h = 1e-6;
        for c in 0..3 {
            let (mut a, mut b) = (mean_c, mean_c);
            a[c] += h;
            b[c] -= h;
            let fd = (loss(a, quat_c) - loss(b, quat_c)) / (2.0 * h);
            assert!((fd - gm[c]).abs() < 1e-7 * (1.0 + fd.abs()), "Gaussian {i} mean {c}: {} vs {fd}", gm[c]);
        }
        for c in 0..4 {
            let (mut a, mut b) = (quat_c, quat_c);
            a[c] += h;
            b[c] -= h;
            let fd = (loss(mean_c, a) - loss(mean_c, b)) / (2.0 * h);
            assert!((fd - gq[c]).abs() < 1e-7 * (1.0 + fd.abs()), "Gaussian {i} quat {c}: {} vs {fd}", gq[c]);
        }
    }
}

/// The joint gradient (pose refinement) against the reference summed in f64, at counts that
/// leave the last chunk partial and that take several dispatches, into a poisoned buffer; the
/// same bits run to run; 0 Gaussians give zeros.
#[test]
fn joint_gradient_matches_the_reference() {
    let ctx = common::ctx();
    let passes = Skinning::new(&ctx).unwrap();
    let mut rng = common::Rng::for_test("skinning_joint_gradient");
    let mut g = Gen(&mut rng);
    for (joints, n) in [(1usize, 37usize), (7, 5000), (19, 64 * 256 + 3), (300, 1), (5, 0)] {
        let pose = random_pose(&mut g, joints);
        let (js, ws) = random_influences(&mut g, n, joints as u32);
        let mut draw = |len: usize| -> Vec<f32> { (0..len).map(|_| g.range(-1.0, 1.0)).collect() };
        let (means_c, quats_c, grad_m, grad_q) = (draw(3 * n), draw(4 * n), draw(3 * n), draw(4 * n));
        let buf = |name: &str, v: &[f32]| {
            let mut v = v.to_vec();
            v.push(0.0);
            Buffer::from_slice(&ctx, name, &v).unwrap()
        };
        let skin = GpuSkinWeights::upload(&ctx, &js, &ws, joints as u32).unwrap();
        let gpu_pose = GpuJointPose::upload(&ctx, &pose).unwrap();
        let (mc, qc, gm, gq) =
            (buf("means_c", &means_c), buf("quats_c", &quats_c), buf("gm", &grad_m), buf("gq", &grad_q));
        let scratch = passes.joint_scratch(&ctx, &skin, joints as u32).unwrap();
        let width = JOINT_GRAD_WIDTH as usize;
        let mut runs = Vec::new();
        for _ in 0..2 {
            let out = Buffer::from_slice(&ctx, "grad joints", &vec![f32::NAN; width * joints]).unwrap();
            let mut rec = Recorder::new(&ctx).unwrap();
            passes.record_joint_backward(&mut rec, &skin, &gpu_pose, &mc, &qc, &gm, &gq, &scratch, &out).unwrap();
            rec.submit_and_wait().unwrap();
            runs.push(out.download::<f32>(width * joints).unwrap());
        }
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&runs[0]), bits(&runs[1]), "{joints} joints, {n} Gaussians: not bit-identical");
        let (_, rots) = host_pose(&pose);
        let (mut want, mut scale) = (vec![[0.0f64; 16]; joints], vec![[0.0f64; 16]; joints]);
        for i in 0..n {
            let w = ws[i].map(f64::from);
            let mean_c = [0, 1, 2].map(|c| f64::from(means_c[3 * i + c]));
            let quat_c = [0, 1, 2, 3].map(|c| f64::from(quats_c[4 * i + c]));
            let up_m = [0, 1, 2].map(|c| f64::from(grad_m[3 * i + c]));
            let up_q = [0, 1, 2, 3].map(|c| f64::from(grad_q[4 * i + c]));
            let mut one = vec![[0.0f64; 16]; joints];
            reference::skin_joint_backward(mean_c, quat_c, js[i], w, &rots, up_m, up_q, &mut one);
            for j in 0..joints {
                for e in 0..16 {
                    want[j][e] += one[j][e];
                    scale[j][e] += one[j][e].abs();
                }
            }
        }
        for j in 0..joints {
            for e in 0..16 {
                let v = runs[0][width * j + e];
                let tol = 1e-5 * scale[j][e] + 1e-6;
                assert!(
                    v.is_finite() && (f64::from(v) - want[j][e]).abs() <= tol,
                    "{joints} joints, {n} Gaussians: joint {j} entry {e}: {v} vs {} (tolerance {tol})",
                    want[j][e]
                );
            }
        }
        common::assert_validation_clean(&ctx);
    }
}

/// The reference joint gradient against central differences of `L = Σ u·mean + v·quat` over
/// Gaussians sharing 5 joints, each joint's rows and rotation perturbed entry by entry.
#[test]
fn reference_joint_gradient_matches_finite_differences() {
    let mut rng = common::Rng::for_test("skinning_joint_fd");
    let mut g = Gen(&mut rng);
    let joints = 5;
    let pose = random_pose(&mut g, joints);
    let (rows, rots) = host_pose(&pose);
    let n = 20;
    let (js, ws) = random_influences(&mut g, n, joints as u32);
    let mut draw = |len: usize| -> Vec<f64> { (0..len).map(|_| f64::from(g.range(-1.0, 1.0))).collect() };
    let (means, quats, us, vs) = (draw(3 * n), draw(4 * n), draw(3 * n), draw(4 * n));
    let mean = |i: usize| [0, 1, 2].map(|c| means[3 * i + c]);
    let quat = |i: usize| [0, 1, 2, 3].map(|c| quats[4 * i + c]);
    let loss = |rows: &[[f64; 12]], rots: &[[f64; 4]]| -> f64 {
        (0..n)
            .map(|i| {
                let (pm, pq) = reference::skin(mean(i), quat(i), js[i], ws[i].map(f64::from), rows, rots);
                (0..3).map(|c| us[3 * i + c] * pm[c]).sum::<f64>() + (0..4).map(|c| vs[4 * i + c] * pq[c]).sum::<f64>()
            })
            .sum()
    };
    let mut grad = vec![[0.0f64; 16]; joints];
    for i in 0..n {
        let u = [0, 1, 2].map(|c| us[3 * i + c]);
        let v = [0, 1, 2, 3].map(|c| vs[4 * i + c]);
        reference::skin_joint_backward(mean(i), quat(i), js[i], ws[i].map(f64::from), &rots, u, v, &mut grad);
    }
    let h = 1e-6;
    for j in 0..joints {
        for e in 0..16 {
            let (mut ra, mut rb, mut qa, mut qb) = (rows.clone(), rows.clone(), rots.clone(), rots.clone());
            if e < 12 {
                ra[j][e] += h;
                rb[j][e] -= h;
            } else {
                qa[j][e - 12] += h;
                qb[j][e - 12] -= h;
            }
            let fd = (loss(&ra, &qa) - loss(&rb, &qb)) / (2.0 * h);
            assert!((fd - grad[j][e]).abs() < 1e-6 * (1.0 + fd.abs()), "joint {j} entry {e}: {} vs {fd}", grad[j][e]);
        }
    }
}

#[test]
fn bad_influences_and_poses_are_errors() {
    let ctx = common::ctx();
    let err = |r: vksplat::Result<GpuSkinWeights>| r.err().map(|e| e.to_string()).unwrap_or_default();
    let e = err(GpuSkinWeights::upload(&ctx, &[[0, 1, 0, 0]], &[[0.5, 0.4, 0.0, 0.0]], 2));
    assert!(e.contains("summing to 1"), "{e}");
    let e = err(GpuSkinWeights::upload(&ctx, &[[0, 9, 0, 0]], &[[0.5, 0.5, 0.0, 0.0]], 2));
    assert!(e.contains("joint 9"), "{e}");
    let e = err(GpuSkinWeights::upload(&ctx, &[[0, 0, 0, 0]], &[[f32::NAN, 1.0, 0.0, 0.0]], 2));
    assert!(e.contains("Gaussian 0"), "{e}");
    let e = err(GpuSkinWeights::upload(&ctx, &[[0, 0, 0, 0]; 2], &[[1.0, 0.0, 0.0, 0.0]], 2));
    assert!(e.contains("2 joint rows and 1 weight rows"), "{e}");
    assert!(
        GpuSkinWeights::upload(&ctx, &[[0, 7, 0, 0]], &[[1.0, 0.0, 0.0, 0.0]], 2).is_ok(),
        "unused joint slots may hold anything"
    );
    let mut m = Mat4::IDENTITY;
    m.w_axis.x = f32::INFINITY;
    let e = GpuJointPose::upload(&ctx, &[Mat4::IDENTITY, m]).err().unwrap().to_string();
    assert!(e.contains("joint 1"), "{e}");
    assert!(GpuJointPose::upload(&ctx, &[]).is_err(), "no joints");
    // A skin over more joints than the pose has.
    let skin = GpuSkinWeights::upload(&ctx, &[[2, 0, 0, 0]], &[[1.0, 0.0, 0.0, 0.0]], 3).unwrap();
    let pose = GpuJointPose::upload(&ctx, &[Mat4::IDENTITY; 2]).unwrap();
    let b = Buffer::from_slice(&ctx, "b", &[0.0f32; 4]).unwrap();
    let passes = Skinning::new(&ctx).unwrap();
    let mut rec = Recorder::new(&ctx).unwrap();
    let e = passes.record_forward(&mut rec, &skin, &pose, &b, &b, &b, &b).err().unwrap().to_string();
    assert!(e.contains("skin over 3 joints, pose of 2"), "{e}");
}

/// The GPU skinning of the rigged figure's template vertices (as Gaussian centres) equals the
/// independent f64 skinning of the glTF mesh (`rig::skin_positions_f64`) at both keyframes of its
/// animation and 7 times between them. (RiggedFigure: Khronos glTF sample models, CC-BY 4.0.)
#[test]
fn gpu_skinning_of_the_rigged_figure_matches_the_cpu() {
    use vksplat::rig::{skin_positions_f64, Rig};
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data/gltf-rigged-figure/RiggedFigure.gltf");
    let rig = Rig::load_gltf(path).unwrap();
    let mesh = rig.mesh.as_ref().expect("the figure has a skinned mesh");
    let n = mesh.positions.len();
    let ctx = common::ctx();
    let passes = Skinning::new(&ctx).unwrap();
    let skin = GpuSkinWeights::upload(&ctx, &mesh.joints, &mesh.weights, rig.joints.len() as u32).unwrap();
    let means_c: Vec<f32> = mesh.positions.iter().flatten().copied().collect();
    let quats_c: Vec<f32> = (0..n).flat_map(|_| [1.0f32, 0.0, 0.0, 0.0]).collect();
    let mc = Buffer::from_slice(&ctx, "template", &means_c).unwrap();
    let qc = Buffer::from_slice(&ctx, "template quats", &quats_c).unwrap();
    let m = Buffer::from_slice(&ctx, "posed", &vec![f32::NAN; 3 * n]).unwrap();
    let q = Buffer::from_slice(&ctx, "posed quats", &vec![f32::NAN; 4 * n]).unwrap();
    let duration = rig.animations[0].duration;
    let size = {
        let (lo, hi) = mesh.positions.iter().fold(([f32::MAX; 3], [f32::MIN; 3]), |(lo, hi), p| {
            ([0, 1, 2].map(|a| lo[a].min(p[a])), [0, 1, 2].map(|a| hi[a].max(p[a])))
        });
        f64::from((0..3).map(|a| hi[a] - lo[a]).fold(0.0, f32::max))
    };
    let mut moved = 0.0f64;
    for k in 0..=8 {
        let t = duration * k as f32 / 8.0;
        let matrices = rig.skin_matrices(&rig.world_matrices(&rig.local_pose(0, t).unwrap()));
        let pose = GpuJointPose::upload(&ctx, &matrices).unwrap();
        let mut rec = Recorder::new(&ctx).unwrap();
        passes.record_forward(&mut rec, &skin, &pose, &mc, &qc, &m, &q).unwrap();
        rec.submit_and_wait().unwrap();
        let got = m.download::<f32>(3 * n).unwrap();
        let quats = q.download::<f32>(4 * n).unwrap();
        let want = skin_positions_f64(mesh, &matrices);
        for (i, w) in want.iter().enumerate() {
            for a in 0..3 {
                let g = f64::from(got[3 * i + a]);
                assert!((g - w[a]).abs() <= 1e-5 * size, "t {t}: vertex {i} axis {a}: {g} vs {}", w[a]);
                moved = moved.max((w[a] - f64::from(mesh.positions[i][a])).abs());
            }
            let norm: f32 = quats[4 * i..4 * i + 4].iter().map(|v| v * v).sum::<f32>().sqrt();
            assert!((norm - 1.0).abs() < 1e-5, "vertex {i}'s rotation is a unit quaternion: {norm}");
        }
    }
    assert!(moved > 0.05 * size, "the animation moves the figure: {moved} of {size}");
    common::assert_validation_clean(&ctx);
}
