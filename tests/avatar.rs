//! Avatars (issue 12) on the Khronos "Rigged Figure" (© 2017 Cesium, CC BY 4.0, from
//! KhronosGroup/glTF-Sample-Models, unmodified; ../shared/data/gltf-rigged-figure/README.md):
//! - the dataset tool's CPU rasteriser: the silhouette of the skinned mesh covers exactly the
//!   pixels its projected vertices span (bounding boxes within a pixel), frames differ as the
//!   figure moves;
//! - the dataset reader: splits, cameras, poses; errors that name the file, frame and key;
//! - training end to end on a small dataset: the loss falls, held-out views and novel poses
//!   score far above the untrained avatar and above the trained one left in its bind pose (the
//!   skinning is what carries it to the frame's pose), and a posed export equals the CPU
//!   skinning of the canonical means.

mod common;

use std::path::{Path, PathBuf};

use vksplat::avatar::{
    evaluate_avatar, make_avatar_dataset, render_skinned_mesh, train_avatar, AvatarConfig, AvatarDataset, AvatarModel,
    FrameSplit, GpuAvatar, SynthOptions,
};
use vksplat::rig::{skin_positions_f64, Rig, SkinnedMesh};
use vksplat::train::Quiet;

const FIGURE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data/gltf-rigged-figure/RiggedFigure.gltf");

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("vksplat-avatar-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn small(frames: u32, size: u32) -> SynthOptions {
    SynthOptions { frames, width: size, height: size, supersample: 2, eval_every: 4, ..SynthOptions::default() }
}

#[test]
fn the_rasterised_silhouette_matches_the_projected_vertices() {
    let rig = Rig::load_gltf(FIGURE).unwrap();
    let mesh = rig.mesh.as_ref().unwrap();
    let opts = small(5, 64);
    let mut previous: Option<Vec<f32>> = None;
    for (k, time) in [(0u32, 0.0f32), (4, 1.25)] {
        let camera = vksplat::avatar::synth::frame_camera(&rig, mesh, k, &opts).unwrap();
        let skin = rig.skin_matrices_world(&rig.world_matrices(&rig.local_pose(0, time).unwrap()));
        let (rgb, coverage) = render_skinned_mesh(mesh, &skin, &camera, 2);
        assert!(rgb.iter().all(|v| v.is_finite() && (0.0..=1.0).contains(v)));
        // Pixels any sample of the mesh covers, and the span of the projected vertices.
        let (w, h) = (camera.width as usize, camera.height as usize);
        let covered: Vec<(usize, usize)> = (0..w * h).filter(|&p| coverage[p] > 0.0).map(|p| (p % w, p / w)).collect();
        assert!(covered.len() > 200, "the figure covers {} pixels", covered.len());
        let w2c = camera.world_to_camera.as_dmat4();
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for p in skin_positions_f64(mesh, &skin) {
            let q = w2c.transform_point3(glam::DVec3::from_array(p));
            let [u, v] = camera.project_f64(q.to_array()).unwrap();
            lo = [lo[0].min(u), lo[1].min(v)];
            hi = [hi[0].max(u), hi[1].max(v)];
        }
        let (cx0, cx1) = (covered.iter().map(|c| c.0).min().unwrap(), covered.iter().map(|c| c.0).max().unwrap());
        let (cy0, cy1) = (covered.iter().map(|c| c.1).min().unwrap(), covered.iter().map(|c| c.1).max().unwrap());
        for (got, want) in
            [(cx0 as f64, lo[0]), (cy0 as f64, lo[1]), (cx1 as f64 + 1.0, hi[0]), (cy1 as f64 + 1.0, hi[1])]
        {
            assert!((got - want).abs() <= 1.0, "silhouette edge {got} vs projected vertices {want} (frame {k})");
        }
        if let Some(p) = &previous {
            let diff: f32 = p.iter().zip(&rgb).map(|(a, b)| (a - b).abs()).sum();
            assert!(diff > 10.0, "the figure did not move between the frames (|Δ| {diff})");
        }
        previous = Some(rgb);
    }
}

#[test]
fn the_dataset_reader_checks_frames_poses_and_cameras() {
    let dir = scratch("reader");
    let opts = SynthOptions { novel_poses: (0.4, 0.6), ..small(10, 32) };
    let summary = make_avatar_dataset(Path::new(FIGURE), &dir, &opts).unwrap();
    let data = AvatarDataset::load(&dir).unwrap();
    assert_eq!(data.frames.len(), 10);
    let count = |s| data.split(s).count();
    assert_eq!(
        (count(FrameSplit::Train), count(FrameSplit::EvalView), count(FrameSplit::NovelPose)),
        (summary.train, summary.eval_views, summary.novel_poses)
    );
    assert!(summary.novel_poses >= 1 && summary.eval_views >= 1 && summary.train >= 5, "{summary:?}");
    for f in data.split(FrameSplit::NovelPose) {
        let vksplat::avatar::dataset::PoseSpec::Animation { time, .. } = f.pose else { panic!("{:?}", f.pose) };
        assert!((0.4..=0.6).contains(&(time / 1.25)), "novel pose at {time} s");
        assert!(f.view.is_eval && f.view.mask_path.is_some());
    }
    // A second run into the same folder is refused; nothing is overwritten.
    let before = std::fs::read(dir.join("avatar.json")).unwrap();
    assert!(make_avatar_dataset(Path::new(FIGURE), &dir, &opts).is_err());
    assert_eq!(std::fs::read(dir.join("avatar.json")).unwrap(), before);

    let expect_err = |what: &str, needles: &[&str]| {
        let err = AvatarDataset::load(&dir).expect_err(what).to_string();
        for n in needles {
            assert!(err.contains(n), "{what}: {err:?} does not name {n:?}");
        }
    };
    let pose = dir.join("poses/0003.json");
    std::fs::write(&pose, r#"{"animation": 0}"#).unwrap();
    expect_err("no time", &["0003", "time"]);
    std::fs::write(&pose, r#"{"animation": 7, "time": 0.1}"#).unwrap();
    expect_err("bad animation", &["0003", "animation"]);
    std::fs::write(&pose, "{\"time\": ").unwrap();
    expect_err("garbled pose", &["0003.json", "JSON"]);
    std::fs::write(&pose, r#"{"time": 0.3, "rotation_offsets": {"no_such_joint": [0, 0, 0.1]}}"#).unwrap();
    expect_err("unknown joint", &["0003", "no_such_joint"]);
    std::fs::write(&pose, r#"{"time": 0.3, "rotation_offsets": {"neck_joint_1": [0, "x", 0.1]}}"#).unwrap();
    expect_err("offset not numbers", &["0003", "neck_joint_1", "3 numbers"]);
    std::fs::write(&pose, r#"{"time": 0.3, "rotation_offsets": {"neck_joint_1": [0, 0, 0.1]}}"#).unwrap();
    let data = AvatarDataset::load(&dir).unwrap();
    let f = &data.frames[3];
    let neck = data.rig.joints.iter().position(|j| j.name == "neck_joint_1").unwrap();
    assert_eq!(f.rotation_offsets, vec![(neck, [0.0, 0.0, 0.1])]);
    let (plain, offset) = (data.rig.local_pose(0, 0.3).unwrap(), data.local_pose(f).unwrap());
    let turned = plain[neck].rotation.angle_between(offset[neck].rotation);
    assert!((turned - 0.1).abs() < 1e-4, "the offset turned the neck by {turned} rad");
    std::fs::write(&pose, r#"{"animation": 0, "time": 0.3}"#).unwrap();
    AvatarDataset::load(&dir).unwrap();

    let desc = std::fs::read_to_string(dir.join("avatar.json")).unwrap();
    std::fs::write(dir.join("avatar.json"), desc.replacen("\"train\"", "\"training\"", 1)).unwrap();
    expect_err("bad split", &["split", "training"]);
    std::fs::write(dir.join("avatar.json"), desc.replacen("\"0002\"", "\"0099\"", 1)).unwrap();
    expect_err("no camera", &["cameras.json", "0099"]);
    std::fs::write(dir.join("avatar.json"), desc.replace("\"version\": 1", "\"version\": 9")).unwrap();
    expect_err("version", &["version 9"]);
    std::fs::write(dir.join("avatar.json"), &desc).unwrap();
    let image = dir.join("images/0005.png");
    vksplat::io::save_png_rgb(&image, 16, 16, &[0.5; 3 * 256]).unwrap();
    expect_err("image size", &["0005", "16×16"]);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn an_avatar_trains_and_follows_the_pose() {
    let ctx = common::ctx();
    let dir = scratch("train");
    make_avatar_dataset(Path::new(FIGURE), &dir, &small(24, 48)).unwrap();
    let data = AvatarDataset::load(&dir).unwrap();
    let config = AvatarConfig { gaussians: 1_500, iterations: 150, ..AvatarConfig::default() };
    let result = train_avatar(&ctx, &data, &config, &mut Quiet).unwrap();
    let (first, last) = (result.losses[..10].iter().sum::<f32>(), result.losses[140..].iter().sum::<f32>());
    assert!(last < 0.6 * first, "loss {first} -> {last} (sums of 10)");
    let (views, novel) = (result.eval_views.mean_psnr(), result.novel_poses.mean_psnr());
    assert!(!result.eval_views.views.is_empty() && !result.novel_poses.views.is_empty());

    // The untrained avatar (grey, on the template) and the trained one left in its bind pose.
    let rig = &data.rig;
    let init = vksplat::rig::gaussians_on_surface(rig.mesh.as_ref().unwrap(), 1_500, 1, 1).unwrap();
    let untrained = AvatarModel { canonical: init.scene, joints: init.joints, weights: init.weights };
    let held_out: Vec<_> = data.frames.iter().filter(|f| f.split != FrameSplit::Train).collect();
    let gpu = GpuAvatar::new(&ctx, &untrained, rig).unwrap();
    let before = evaluate_avatar(&ctx, &gpu, &data, &held_out, None).unwrap().mean_psnr();
    let trained = GpuAvatar::new(&ctx, &result.model, rig).unwrap();
    let mut renderer = vksplat::render::Renderer::new(&ctx).unwrap();
    let dataset = data.as_dataset(&held_out);
    let unposed = vksplat::train::evaluate(&ctx, &mut renderer, &trained.posed, &dataset, dataset.cameras.iter())
        .unwrap()
        .mean_psnr();
    eprintln!("held-out PSNR: untrained {before:.2}, bind pose {unposed:.2}, views {views:.2}, novel poses {novel:.2}");
    assert!(views > before + 5.0 && novel > before + 5.0, "{before} -> {views} / {novel}");
    assert!(novel > unposed + 1.0, "posed {novel} vs bind pose {unposed}");

    // A posed export: the GPU posing equals the CPU skinning of the canonical means.
    let frame = held_out[0];
    let skin = data.skin_matrices(frame).unwrap();
    trained.pose(&ctx, &skin, 0.0).unwrap();
    let posed = trained.posed.download().unwrap();
    let m = &result.model;
    let as_mesh = SkinnedMesh {
        positions: m.canonical.means.clone(),
        normals: None,
        joints: m.joints.clone(),
        weights: m.weights.clone(),
        indices: Vec::new(),
    };
    let want = skin_positions_f64(&as_mesh, &skin);
    for (i, (g, w)) in posed.means.iter().zip(&want).enumerate() {
        for a in 0..3 {
            assert!((f64::from(g[a]) - w[a]).abs() < 1e-4, "Gaussian {i} axis {a}: {} vs {}", g[a], w[a]);
        }
    }
    assert_eq!(posed.log_scales, m.canonical.log_scales);
    assert_eq!(posed.sh, m.canonical.sh);
    // Influences round-trip through skin.npz.
    let npz = dir.join("skin.npz");
    m.save_skin(&npz).unwrap();
    let back = AvatarModel::load(m.canonical.clone(), &npz, rig.joints.len()).unwrap();
    assert_eq!((back.joints, back.weights), (m.joints.clone(), m.weights.clone()));
    assert!(AvatarModel::load(m.canonical.clone(), &npz, 2).is_err(), "joints past the rig's are refused");
    common::assert_validation_clean(&ctx);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The pose-refinement chain: the GPU's joint gradient carried through the f64 kinematics
/// (`avatar::pose::correction_gradient`) equals central differences of
/// `L = Σ u·mean + v·quat` (posed by the f64 reference skinning) in the correction's tangent
/// parameters, at a corrected pose of the rigged figure.
#[test]
fn pose_correction_gradient_matches_finite_differences() {
    use vksplat::avatar::pose::{
        correction_gradient, rows_and_rotation_f64, skin_matrices_f64, to_f32, PoseCorrection,
    };
    use vksplat::reference::skinning as reference;
    let ctx = common::ctx();
    let mut rng = common::Rng::for_test("avatar_pose_gradient");
    let mut g = common::Gen(&mut rng);
    let rig = Rig::load_gltf(FIGURE).unwrap();
    let mesh = rig.mesh.as_ref().unwrap();
    let n = 300;
    let init = vksplat::rig::gaussians_on_surface(mesh, n, 0, u64::from(g.0.next_u32())).unwrap();
    let local = rig.local_pose(0, g.range(0.0, 1.25)).unwrap();
    let mut correction = PoseCorrection::identity(rig.joints.len());
    let step: Vec<f64> = (0..correction.parameter_count()).map(|_| f64::from(g.range(-0.2, 0.2))).collect();
    correction.retract(&step);
    let (us, vs): (Vec<[f32; 3]>, Vec<[f32; 4]>) =
        (0..n).map(|_| ([0; 3].map(|_| g.range(-1.0, 1.0)), [0; 4].map(|_| g.range(-1.0, 1.0)))).unzip();

    // GPU: the joint gradient at this pose, from upstream gradients (us, vs) on the posed scene.
    let model =
        AvatarModel { canonical: init.scene.clone(), joints: init.joints.clone(), weights: init.weights.clone() };
    let avatar = GpuAvatar::new(&ctx, &model, &rig).unwrap();
    avatar.set_pose(&to_f32(&skin_matrices_f64(&rig, &local, &correction))).unwrap();
    let upstream = vksplat::scene::GaussianScene { means: us.clone(), quats: vs.clone(), ..init.scene.clone() };
    let upstream = vksplat::render::GpuScene::upload(&ctx, &upstream).unwrap();
    let scratch = avatar.joint_scratch(&ctx).unwrap();
    let joints = rig.joints.len();
    let out = vksplat::vk::Buffer::from_slice(&ctx, "grad joints", &vec![f32::NAN; 16 * joints]).unwrap();
    let mut rec = vksplat::vk::Recorder::new(&ctx).unwrap();
    avatar.record_joint_backward(&mut rec, &upstream, &scratch, &out).unwrap();
    rec.submit_and_wait().unwrap();
    let flat = out.download::<f32>(16 * joints).unwrap();
    let grad_joints: Vec<[f64; 16]> = flat.chunks_exact(16).map(|c| std::array::from_fn(|e| f64::from(c[e]))).collect();
    let got = correction_gradient(&rig, &local, &correction, &grad_joints);

    // f64: the loss as a function of the correction.
    let loss = |c: &PoseCorrection| -> f64 {
        let (rows, rots): (Vec<[f64; 12]>, Vec<[f64; 4]>) =
            skin_matrices_f64(&rig, &local, c).iter().map(rows_and_rotation_f64).unzip();
        (0..n)
            .map(|i| {
                let s = &init.scene;
                let (m, q) = (s.means[i].map(f64::from), s.quats[i].map(f64::from));
                let (pm, pq) = reference::skin(m, q, init.joints[i], init.weights[i].map(f64::from), &rows, &rots);
                (0..3).map(|k| f64::from(us[i][k]) * pm[k]).sum::<f64>()
                    + (0..4).map(|k| f64::from(vs[i][k]) * pq[k]).sum::<f64>()
            })
            .sum()
    };
    let h = 1e-5;
    let scale = got.iter().map(|v| v.abs()).fold(0.0, f64::max);
    for (p, &gp) in got.iter().enumerate() {
        let mut step = vec![0.0; got.len()];
        step[p] = h;
        let mut plus = correction.clone();
        plus.retract(&step);
        step[p] = -h;
        let mut minus = correction.clone();
        minus.retract(&step);
        let fd = (loss(&plus) - loss(&minus)) / (2.0 * h);
        assert!(
            gp.is_finite() && (gp - fd).abs() <= 1e-3 * scale + 1e-6,
            "parameter {p}: {gp} vs {fd} (scale {scale})"
        );
    }
    assert!(scale > 1e-3, "a zero gradient checks nothing");
    common::assert_validation_clean(&ctx);
}

/// `--refine-poses` on a film whose training poses are off by ~8° per joint: the corrected
/// poses put the surface nearer to where the images show it.
#[test]
fn pose_refinement_moves_noisy_poses_towards_the_images() {
    let ctx = common::ctx();
    let dir = scratch("refine");
    let opts = SynthOptions { pose_noise_degrees: 8.0, ..small(24, 48) };
    make_avatar_dataset(Path::new(FIGURE), &dir, &opts).unwrap();
    let data = AvatarDataset::load(&dir).unwrap();
    assert!(data.split(FrameSplit::Train).all(|f| f.rotation_offsets.len() == data.rig.joints.len()));
    assert!(data.frames.iter().filter(|f| f.split != FrameSplit::Train).all(|f| f.rotation_offsets.is_empty()));
    let config = AvatarConfig {
        gaussians: 1_500,
        iterations: 300,
        refine_poses: true,
        deterministic: true,
        ..AvatarConfig::default()
    };
    let result = train_avatar(&ctx, &data, &config, &mut Quiet).unwrap();
    // Seen on lavapipe: 0.053 -> 0.039 (300 iterations; 2,000 on a larger film: 0.050 -> 0.016).
    let (before, after) = result.pose_vertex_error;
    eprintln!("surface error over the figure's height: {before:.4} -> {after:.4}");
    assert!(before > 0.02, "the noise moved the surface by only {before}");
    assert!(after < 0.85 * before, "refinement: {before} -> {after}");
    common::assert_validation_clean(&ctx);
    std::fs::remove_dir_all(&dir).unwrap();
}
