//! The avatar's structure-aware decoder (`avatar::decoder`: feature planes and an MLP giving
//! per-Gaussian residuals before the skinning) on the Khronos "Rigged Figure" (© 2017 Cesium,
//! CC BY 4.0, unmodified; ../shared/data/gltf-rigged-figure/README.md):
//! - the posed scene of a decoder avatar (random planes and MLP, a triplane and a hexplane)
//!   against the f64 chain: reference planes at the canonical means and the frame time, the
//!   dominant joint's rotation, the reference MLP, the residuals, the reference skinning;
//! - the decoder's gradients (planes with their regularisers, MLP) from random posed-scene
//!   gradients against the f64 chain backwards (skinning, residuals, MLP, planes);
//! - a body part's decoder over the avatar's last Gaussians beside the body's (forward and
//!   MLP gradients per row range against the same chain);
//! - training with planes: the loss falls, the held-out frames score far above the untrained
//!   avatar, the decoder moved off its start; decoder.npz round-trips (the reloaded avatar
//!   poses to the same bits) and a bad one is an error naming the file;
//! - a run stopped and resumed equals one run bit for bit (with pose refinement and a part).

mod common;

use std::path::{Path, PathBuf};

use common::Gen;
use vksplat::avatar::decoder::{dominant_joints, DECODER_OUT, POSE_INPUTS};
use vksplat::avatar::{
    evaluate_avatar, make_avatar_dataset, train_avatar, AvatarConfig, AvatarDataset, AvatarModel, AvatarSteps,
    CanonicalAdam, DecoderConfig, DecoderModel, FrameSplit, GpuAvatar, PartConfig, PlaneKind, SynthOptions,
};
use vksplat::kernels::{joint_rows_and_rotation, PlaneRegularizer};
use vksplat::reference::{adapter as mlp_ref, planes as planes_ref, skinning as skin_ref};
use vksplat::render::GpuScene;
use vksplat::rig::{gaussians_on_surface, Rig};
use vksplat::scene::GaussianScene;
use vksplat::train::Quiet;
use vksplat::vk::{Buffer, Recorder};

const FIGURE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data/gltf-rigged-figure/RiggedFigure.gltf");

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("vksplat-avatar-decoder-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn bounds(means: &[[f32; 3]]) -> ([f32; 3], [f32; 3]) {
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for m in means {
        for a in 0..3 {
            lo[a] = lo[a].min(m[a] - 0.05);
            hi[a] = hi[a].max(m[a] + 0.05);
        }
    }
    (lo, hi)
}

fn configs() -> Vec<(&'static str, DecoderConfig)> {
    let base = DecoderConfig::default();
    vec![
        ("triplane", DecoderConfig { channels: 4, resolutions: vec![5, 9], hidden: vec![8], ..base.clone() }),
        (
            "hexplane",
            DecoderConfig {
                planes: PlaneKind::Hexplane { time_resolution: 4 },
                channels: 3,
                resolutions: vec![4, 6],
                hidden: vec![8, 8],
                ..base
            },
        ),
    ]
}

/// A decoder with random planes and a random MLP (its last layer not zero), so every residual
/// moves something.
fn random_decoder(g: &mut Gen, config: &DecoderConfig, model: &AvatarModel) -> DecoderModel {
    let (lo, hi) = bounds(&model.canonical.means);
    let mut d = DecoderModel::new(config, lo, hi, 1.8, 3).expect("decoder");
    d.planes.iter_mut().for_each(|v| *v += g.range(-0.2, 0.2));
    d.mlp = common::mlp::random_params(g, &d.mlp.dims);
    d
}

struct Case {
    rig: Rig,
    model: AvatarModel,
    skin: Vec<glam::Mat4>,
    time: f32,
}

fn case(g: &mut Gen, n: usize) -> Case {
    let rig = Rig::load_gltf(FIGURE).expect("rig");
    let init = gaussians_on_surface(rig.mesh.as_ref().expect("mesh"), n, 1, u64::from(g.0.next_u32())).expect("init");
    let mut canonical = init.scene;
    // Colours and scales off their defaults, so a residual that lands in the wrong slot shows.
    canonical.sh.iter_mut().for_each(|v| *v = g.range(-0.5, 0.5));
    canonical.log_scales.iter_mut().flatten().for_each(|v| *v += g.range(-0.3, 0.3));
    let model = AvatarModel { canonical, joints: init.joints, weights: init.weights };
    let local = rig.local_pose(0, g.range(0.2, 1.5)).expect("pose");
    let skin = rig.skin_matrices_world(&rig.world_matrices(&local));
    Case { rig, model, skin, time: g.range(0.0, 1.0) }
}

/// The f64 decoder inputs of every Gaussian (plane features, then the dominant joint's
/// sign-fixed rotation).
fn reference_inputs(c: &Case, d: &DecoderModel) -> Vec<Vec<f64>> {
    let planes: Vec<f64> = d.planes.iter().map(|&v| f64::from(v)).collect();
    let means: Vec<[f64; 3]> = c.model.canonical.means.iter().map(|m| m.map(f64::from)).collect();
    let features = planes_ref::sample(&d.layout, &planes, &means, f64::from(c.time));
    let f = d.layout.features() as usize;
    let dominant = dominant_joints(&c.model.joints, &c.model.weights);
    (0..means.len())
        .map(|i| {
            let mut x = features[i * f..(i + 1) * f].to_vec();
            let (_, mut q) = joint_rows_and_rotation(&c.skin[dominant[i] as usize]);
            if q[0] < 0.0 {
                q = q.map(|v| -v);
            }
            x.extend(q.iter().map(|&v| f64::from(v)));
            x
        })
        .collect()
}

fn host_pose(skin: &[glam::Mat4]) -> (Vec<[f64; 12]>, Vec<[f64; 4]>) {
    skin.iter()
        .map(|m| {
            let (r, q) = joint_rows_and_rotation(m);
            (r.map(f64::from), q.map(f64::from))
        })
        .unzip()
}

/// Random gradients shaped like `m` (the posed scene's, what the decoder's backward starts from).
fn random_upstream(g: &mut Gen, m: &GaussianScene) -> GaussianScene {
    let n = m.len();
    let k = m.sh.len() / n;
    GaussianScene {
        means: (0..n).map(|_| [0; 3].map(|_| g.range(-1.0, 1.0))).collect(),
        log_scales: (0..n).map(|_| [0; 3].map(|_| g.range(-1.0, 1.0))).collect(),
        quats: (0..n).map(|_| [0; 4].map(|_| g.range(-1.0, 1.0))).collect(),
        opacity_logits: (0..n).map(|_| g.range(-1.0, 1.0)).collect(),
        sh: (0..n * k).map(|_| g.range(-1.0, 1.0)).collect(),
        ..m.clone()
    }
}

/// The avatar's forward at the case's time and the backward of `upstream` with every rate 0
/// (the gradients are computed, nothing moves), regularised by `regularizer`.
fn backward_at_rest(avatar: &GpuAvatar, c: &Case, upstream: &GaussianScene, regularizer: PlaneRegularizer) {
    let ctx = common::ctx();
    let grads = GpuScene::upload(&ctx, upstream).expect("grads");
    let canonical_adam = CanonicalAdam::new(&ctx, avatar).expect("adam");
    let gate = Buffer::from_slice(&ctx, "gate", &[0u32]).expect("gate");
    let mut steps = AvatarSteps::uniform(0.0, 0.0, 1);
    for s in [&mut steps.scale, &mut steps.colour, &mut steps.plane, &mut steps.mlp] {
        s.lr = 0.0;
    }
    steps.regularizer = regularizer;
    let mut rec = Recorder::new(&ctx).expect("recorder");
    avatar.record_forward(&mut rec, c.time).expect("forward");
    canonical_adam.record(&mut rec, avatar, &grads, &steps, &gate).expect("backward");
    rec.submit_and_wait().expect("submit");
    common::assert_validation_clean(&ctx);
}

/// The f64 gradient of Gaussian i's decoder outputs (scales `s`) from `upstream`: the skinning
/// backward of its means and rotations, then each residual's scale.
fn output_gradient(c: &Case, upstream: &GaussianScene, i: usize, s: [f64; 4]) -> Vec<f64> {
    let (rows, rotations) = host_pose(&c.skin);
    let k = upstream.sh.len() / upstream.len();
    let weights = c.model.weights[i].map(f64::from);
    let gm = upstream.means[i].map(f64::from);
    let gq = upstream.quats[i].map(f64::from);
    let (gem, geq) = skin_ref::skin_backward(c.model.joints[i], weights, &rows, &rotations, gm, gq);
    let mut up = Vec::with_capacity(DECODER_OUT as usize);
    up.extend(gem.iter().map(|v| s[0] * v));
    up.extend(upstream.log_scales[i].iter().map(|&v| s[1] * f64::from(v)));
    up.extend(geq.iter().map(|v| s[2] * v));
    up.extend(upstream.sh[i * k..i * k + 3].iter().map(|&v| s[3] * f64::from(v)));
    up
}

#[test]
fn decoder_avatar_poses_as_the_reference_chain() {
    let ctx = common::ctx();
    let mut rng = common::Rng::for_test("avatar_decoder_forward");
    let mut g = Gen(&mut rng);
    for (name, config) in configs() {
        let c = case(&mut g, 301);
        let d = random_decoder(&mut g, &config, &c.model);
        let avatar = GpuAvatar::with_decoder(&ctx, &c.model, &c.rig, Some(&d), false).expect("avatar");
        avatar.pose(&ctx, &c.skin, c.time).expect("pose");
        let posed = avatar.posed.download().expect("download");
        let inputs = reference_inputs(&c, &d);
        let params: Vec<f64> = d.mlp.flat.iter().map(|&v| f64::from(v)).collect();
        let (rows, rotations) = host_pose(&c.skin);
        let s = d.scales.map(f64::from);
        let m = &c.model.canonical;
        let stride = m.sh.len() / m.len();
        let mut worst = 0.0f64;
        for (i, x) in inputs.iter().enumerate() {
            let out = mlp_ref::forward(&d.mlp.dims, &params, x);
            let r = out.last().expect("layers");
            assert_eq!(r.len(), DECODER_OUT as usize);
            let mean = [0, 1, 2].map(|a| f64::from(m.means[i][a]) + s[0] * r[a]);
            let quat = [0, 1, 2, 3].map(|a| f64::from(m.quats[i][a]) + s[2] * r[6 + a]);
            let weights = c.model.weights[i].map(f64::from);
            let (want_mean, want_quat) = skin_ref::skin(mean, quat, c.model.joints[i], weights, &rows, &rotations);
            let mut close = |got: f32, want: f64, what: &str| {
                let err = (f64::from(got) - want).abs();
                worst = worst.max(err);
                assert!(
                    got.is_finite() && err <= 2e-4 * (1.0 + want.abs()),
                    "{name}: Gaussian {i} {what}: gpu {got} want {want}"
                );
            };
            for a in 0..3 {
                close(posed.means[i][a], want_mean[a], "mean");
                close(posed.log_scales[i][a], f64::from(m.log_scales[i][a]) + s[1] * r[3 + a], "log-scale");
                close(posed.sh[i * stride + a], f64::from(m.sh[i * stride + a]) + s[3] * r[10 + a], "SH DC");
            }
            for (a, &w) in want_quat.iter().enumerate() {
                close(posed.quats[i][a], w, "rotation");
            }
            // The higher SH coefficients and the opacity are the canonical ones.
            assert_eq!(posed.sh[i * stride + 3..(i + 1) * stride], m.sh[i * stride + 3..(i + 1) * stride]);
            assert_eq!(posed.opacity_logits[i], m.opacity_logits[i]);
        }
        eprintln!("{name}: worst absolute error {worst:.1e}");
        common::assert_validation_clean(&ctx);
    }
}

/// A body decoder over the first Gaussians and a part's decoder over the last ones
/// (`GpuAvatar::with_decoders`): each row posed by its own decoder's reference chain, and each
/// decoder's gradients those of its own rows only.
#[test]
fn a_part_decoder_covers_the_last_rows() {
    let ctx = common::ctx();
    let mut rng = common::Rng::for_test("avatar_part_decoder");
    let mut g = Gen(&mut rng);
    let (_, config) = configs().remove(0);
    let c = case(&mut g, 203);
    let n = c.model.canonical.len();
    let first = 120 + g.below(60) as usize;
    let body = random_decoder(&mut g, &config, &c.model);
    let part_config = DecoderConfig { resolutions: vec![7, 11], ..config.clone() };
    let part = random_decoder(&mut g, &part_config, &c.model);
    let avatar = GpuAvatar::with_decoders(&ctx, &c.model, &c.rig, Some(&body), Some((&part, first as u32)), true)
        .expect("avatar");
    assert!(GpuAvatar::with_decoders(&ctx, &c.model, &c.rig, None, Some((&part, 5)), false).is_err(), "no body");
    for bad in [0u32, n as u32] {
        let r = GpuAvatar::with_decoders(&ctx, &c.model, &c.rig, Some(&body), Some((&part, bad)), false);
        assert!(r.is_err(), "part from {bad}");
    }
    avatar.pose(&ctx, &c.skin, c.time).expect("pose");
    let posed = avatar.posed.download().expect("download");
    let (rows, rotations) = host_pose(&c.skin);
    let m = &c.model.canonical;
    let stride = m.sh.len() / n;
    let inputs = [reference_inputs(&c, &body), reference_inputs(&c, &part)];
    for i in 0..n {
        let d = if i < first { &body } else { &part };
        let params: Vec<f64> = d.mlp.flat.iter().map(|&v| f64::from(v)).collect();
        let x = &inputs[usize::from(i >= first)][i];
        let r = mlp_ref::forward(&d.mlp.dims, &params, x).pop().expect("layers");
        let s = d.scales.map(f64::from);
        let mean = [0, 1, 2].map(|a| f64::from(m.means[i][a]) + s[0] * r[a]);
        let quat = [0, 1, 2, 3].map(|a| f64::from(m.quats[i][a]) + s[2] * r[6 + a]);
        let weights = c.model.weights[i].map(f64::from);
        let (want_mean, _) = skin_ref::skin(mean, quat, c.model.joints[i], weights, &rows, &rotations);
        for a in 0..3 {
            let close =
                |got: f32, want: f64| got.is_finite() && (f64::from(got) - want).abs() <= 2e-4 * (1.0 + want.abs());
            assert!(close(posed.means[i][a], want_mean[a]), "Gaussian {i} (part from {first}): mean");
            let ls = f64::from(m.log_scales[i][a]) + s[1] * r[3 + a];
            assert!(close(posed.log_scales[i][a], ls), "Gaussian {i} (part from {first}): log-scale");
            let dc = f64::from(m.sh[i * stride + a]) + s[3] * r[10 + a];
            assert!(close(posed.sh[i * stride + a], dc), "Gaussian {i} (part from {first}): SH DC");
        }
    }
    // Backward: random posed-scene gradients; each decoder's MLP gradient from its own rows.
    let upstream = random_upstream(&mut g, m);
    backward_at_rest(&avatar, &c, &upstream, PlaneRegularizer::default());
    for (which, d, range) in [("body", &body, 0..first), ("part", &part, first..n)] {
        let gpu = if which == "body" { avatar.decoder() } else { avatar.part_decoder() };
        let (_, got_mlp) = gpu.expect("decoder").gradients().expect("gradients");
        let params: Vec<f64> = d.mlp.flat.iter().map(|&v| f64::from(v)).collect();
        let s = d.scales.map(f64::from);
        let mut want = vec![0.0; params.len()];
        for i in range {
            let up = output_gradient(&c, &upstream, i, s);
            let x = &inputs[usize::from(which == "part")][i];
            mlp_ref::backward(&d.mlp.dims, &params, x, &up, &mut want);
        }
        let scale = want.iter().fold(1e-3f64, |a, x| a.max(x.abs()));
        for (p, (&a, &b)) in got_mlp.iter().zip(&want).enumerate() {
            assert!(
                a.is_finite() && (f64::from(a) - b).abs() <= 1e-4 * scale,
                "{which}: MLP parameter {p}: {a} vs {b}"
            );
        }
    }
    common::assert_validation_clean(&ctx);
}

#[test]
fn decoder_gradients_match_the_reference_chain() {
    let ctx = common::ctx();
    let mut rng = common::Rng::for_test("avatar_decoder_backward");
    let mut g = Gen(&mut rng);
    for (name, config) in configs() {
        for deterministic in [false, true] {
            let c = case(&mut g, 257);
            let d = random_decoder(&mut g, &config, &c.model);
            let avatar = GpuAvatar::with_decoder(&ctx, &c.model, &c.rig, Some(&d), deterministic).expect("avatar");
            avatar.pose(&ctx, &c.skin, c.time).expect("pose");
            let n = c.model.canonical.len();
            let upstream = random_upstream(&mut g, &c.model.canonical);
            let regularizer = PlaneRegularizer { tv: 0.3, time_smoothness: 0.2, time_l1: 0.1 };
            backward_at_rest(&avatar, &c, &upstream, regularizer);
            let (got_planes, got_mlp) = avatar.decoder().expect("decoder").gradients().expect("gradients");

            // The chain backwards in f64.
            let inputs = reference_inputs(&c, &d);
            let params: Vec<f64> = d.mlp.flat.iter().map(|&v| f64::from(v)).collect();
            let s = d.scales.map(f64::from);
            let f = d.layout.features() as usize;
            let mut want_mlp = vec![0.0; params.len()];
            let mut grad_features = vec![0.0; n * f];
            for i in 0..n {
                let up = output_gradient(&c, &upstream, i, s);
                let dx = mlp_ref::backward(&d.mlp.dims, &params, &inputs[i], &up, &mut want_mlp);
                assert_eq!(dx.len(), f + POSE_INPUTS as usize);
                grad_features[i * f..(i + 1) * f].copy_from_slice(&dx[..f]);
            }
            let planes: Vec<f64> = d.planes.iter().map(|&v| f64::from(v)).collect();
            let means: Vec<[f64; 3]> = c.model.canonical.means.iter().map(|m| m.map(f64::from)).collect();
            let mut want_planes = planes_ref::backward(&d.layout, &planes, &means, f64::from(c.time), &grad_features);
            let (_, reg) = planes_ref::regularizer(&d.layout, &planes, &regularizer);
            want_planes.iter_mut().zip(&reg).for_each(|(w, r)| *w += r);
            let what = format!("{name} deterministic={deterministic}");
            let scale = |v: &[f64]| v.iter().fold(1e-3f64, |m, x| m.max(x.abs()));
            let (sm, sp) = (scale(&want_mlp), scale(&want_planes));
            for (p, (&a, &b)) in got_mlp.iter().zip(&want_mlp).enumerate() {
                assert!(
                    a.is_finite() && (f64::from(a) - b).abs() <= 1e-4 * sm,
                    "{what}: MLP parameter {p}: gpu {a} want {b}"
                );
            }
            for (p, (&a, &b)) in got_planes.iter().zip(&want_planes).enumerate() {
                assert!(
                    a.is_finite() && (f64::from(a) - b).abs() <= 1e-4 * sp,
                    "{what}: plane float {p}: gpu {a} want {b}"
                );
            }
        }
    }
}

#[test]
fn an_avatar_with_planes_trains_and_its_decoder_round_trips() {
    let ctx = common::ctx();
    let dir = scratch("train");
    let opts =
        SynthOptions { frames: 24, width: 48, height: 48, supersample: 2, eval_every: 4, ..SynthOptions::default() };
    make_avatar_dataset(Path::new(FIGURE), &dir, &opts).expect("dataset");
    let data = AvatarDataset::load(&dir).expect("load");
    let decoder =
        DecoderConfig { channels: 8, resolutions: vec![16, 32], hidden: vec![32], ..DecoderConfig::default() };
    let config = AvatarConfig { gaussians: 1_500, iterations: 150, decoder: Some(decoder), ..AvatarConfig::default() };
    let result = train_avatar(&ctx, &data, &config, &mut Quiet).expect("train");
    let (first, last) = (result.losses[..10].iter().sum::<f32>(), result.losses[140..].iter().sum::<f32>());
    assert!(last < 0.6 * first, "loss {first} -> {last} (sums of 10)");
    let trained = result.decoder.clone().expect("a decoder");
    // The MLP's last layer started at zero; training moved it.
    let last_layer = trained.mlp.flat.len() - (DECODER_OUT as usize) * (32 + 1);
    assert!(trained.mlp.flat[last_layer..].iter().any(|&v| v != 0.0), "the decoder's output layer never moved");

    let rig = &data.rig;
    let init = gaussians_on_surface(rig.mesh.as_ref().expect("mesh"), 1_500, 1, 1).expect("init");
    let untrained = AvatarModel { canonical: init.scene, joints: init.joints, weights: init.weights };
    let held_out: Vec<_> = data.frames.iter().filter(|f| f.split != FrameSplit::Train).collect();
    let gpu = GpuAvatar::new(&ctx, &untrained, rig).expect("avatar");
    let before = evaluate_avatar(&ctx, &gpu, &data, &held_out, None).expect("eval").mean_psnr();
    let (views, novel) = (result.eval_views.mean_psnr(), result.novel_poses.mean_psnr());
    eprintln!("held-out PSNR with planes: untrained {before:.2}, views {views:.2}, novel poses {novel:.2}");
    assert!(views > before + 5.0 && novel > before + 5.0, "{before} -> {views} / {novel}");

    // decoder.npz round-trips, and the reloaded avatar poses to the same bits.
    let path = dir.join("decoder.npz");
    trained.save(&path).expect("save");
    let back = DecoderModel::load(&path).expect("load");
    assert_eq!(back, trained);
    let frame = held_out[0];
    let skin = data.skin_matrices(frame).expect("skin");
    let t = data.frame_time(frame);
    let a = GpuAvatar::with_decoder(&ctx, &result.model, rig, Some(&trained), false).expect("avatar");
    let b = GpuAvatar::with_decoder(&ctx, &result.model, rig, Some(&back), false).expect("avatar");
    a.pose(&ctx, &skin, t).expect("pose");
    b.pose(&ctx, &skin, t).expect("pose");
    let (pa, pb) = (a.posed.download().expect("download"), b.posed.download().expect("download"));
    assert_eq!(pa.means, pb.means);
    assert_eq!(pa.sh, pb.sh);

    // Bad files: errors that name the file.
    let bad = dir.join("bad.npz");
    std::fs::write(&bad, b"not a zip").expect("write");
    let err = DecoderModel::load(&bad).expect_err("garbled").to_string();
    assert!(err.contains("bad.npz"), "{err}");
    let mut short = trained.clone();
    short.planes.pop();
    short.save(&bad).expect("save");
    let err = DecoderModel::load(&bad).expect_err("short planes").to_string();
    assert!(err.contains("bad.npz") && err.contains("planes"), "{err}");
    common::assert_validation_clean(&ctx);
    std::fs::remove_dir_all(&dir).expect("clean up");
}

/// Sets the flag at the first progress message (iteration 100): the run stops there.
struct StopAtFirstMessage<'a>(&'a std::sync::atomic::AtomicBool);

impl vksplat::train::TrainObserver for StopAtFirstMessage<'_> {
    fn message(&mut self, _text: &str) {
        self.0.store(true, std::sync::atomic::Ordering::SeqCst);
    }
}

#[test]
fn an_interrupted_and_resumed_run_equals_one_run() {
    use std::sync::atomic::AtomicBool;
    let ctx = common::ctx();
    let dir = scratch("resume");
    let opts = SynthOptions {
        frames: 12,
        width: 32,
        height: 32,
        supersample: 1,
        eval_every: 4,
        pose_noise_degrees: 5.0,
        ..SynthOptions::default()
    };
    make_avatar_dataset(Path::new(FIGURE), &dir, &opts).expect("dataset");
    let data = AvatarDataset::load(&dir).expect("load");
    let decoder = DecoderConfig { channels: 4, resolutions: vec![8], hidden: vec![8], ..DecoderConfig::default() };
    let base = AvatarConfig {
        gaussians: 400,
        iterations: 150,
        deterministic: true,
        refine_poses: true,
        refine_from: 0.3,
        decoder: Some(decoder.clone()),
        // A part with its own Gaussians, decoder and loss weight: checkpointed and resumed too.
        part: Some(PartConfig {
            spec: "hands=arm_joint_L_3,arm_joint_R_3".parse().expect("part"),
            gaussians: 60,
            loss_weight: 3.0,
            decoder: Some(DecoderConfig { resolutions: vec![12], ..decoder }),
        }),
        ..AvatarConfig::default()
    };
    let once = train_avatar(&ctx, &data, &base, &mut Quiet).expect("one run");
    let first = once.part_first.expect("a part") as usize;
    assert!(first < once.model.canonical.len() && once.model.canonical.len() - first >= 60, "part from {first}");
    let (a, b) = once.part_psnr.expect("part PSNR");
    assert!(a.is_finite() && b.is_finite(), "part PSNR {a} / {b}");

    let ckpt = dir.join("avatar-ckpt.npz");
    let stop = AtomicBool::new(false);
    let config = AvatarConfig { checkpoint: Some(ckpt.clone()), ..base.clone() };
    let first = vksplat::avatar::train_avatar_until(&ctx, &data, &config, &stop, &mut StopAtFirstMessage(&stop))
        .expect("interrupted run");
    assert!(first.interrupted && first.iterations == 100, "stopped at {}", first.iterations);
    assert!(first.eval_views.views.is_empty(), "an interrupted run is not scored");
    let resumed = AvatarConfig { resume: Some(ckpt.clone()), ..config.clone() };
    let second = train_avatar(&ctx, &data, &resumed, &mut Quiet).expect("resumed run");
    assert!(!second.interrupted && second.iterations == 150);
    let bits = |s: &GaussianScene| -> Vec<u32> {
        s.means
            .iter()
            .flatten()
            .chain(s.quats.iter().flatten())
            .chain(&s.sh)
            .chain(&s.opacity_logits)
            .map(|v| v.to_bits())
            .collect()
    };
    assert_eq!(bits(&once.model.canonical), bits(&second.model.canonical), "the resumed avatar differs");
    assert_eq!(once.decoder, second.decoder, "the resumed decoder differs");
    assert_eq!(once.part_decoder, second.part_decoder, "the resumed part decoder differs");
    assert_eq!(once.part_psnr, second.part_psnr);
    assert_eq!(once.corrections, second.corrections, "the resumed pose corrections differ");
    assert_eq!(once.losses.len(), second.losses.len());
    assert_eq!(once.eval_views.mean_psnr(), second.eval_views.mean_psnr());

    // Another run's checkpoint, one past --iters and a garbled one are refused.
    let other = AvatarConfig { gaussians: 401, resume: Some(ckpt.clone()), ..base.clone() };
    let err = train_avatar(&ctx, &data, &other, &mut Quiet).expect_err("another run").to_string();
    assert!(err.contains("another run"), "{err}");
    let short = AvatarConfig { iterations: 120, resume: Some(ckpt.clone()), ..base.clone() };
    assert!(train_avatar(&ctx, &data, &short, &mut Quiet).is_err(), "a checkpoint past --iters");
    std::fs::write(&ckpt, b"garbage").expect("write");
    let err = train_avatar(&ctx, &data, &resumed, &mut Quiet).expect_err("garbled").to_string();
    assert!(err.contains("avatar-ckpt.npz"), "{err}");
    common::assert_validation_clean(&ctx);
    std::fs::remove_dir_all(&dir).expect("clean up");
}
