//! Attributes as data (`vksplat::attributes`): an attribute added by one spec, with no pass of
//! its own, survives every stage that iterates over the schema — a PLY round trip (3DGS and
//! 2DGS layouts), densification (copied to clones and split children, or filled), Adam steps
//! (trained with its own group's rate, or frozen) and a checkpoint/resume of a training run that
//! equals the uninterrupted run.

mod common;

use common::train::{lego, out_dir, Record};

use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use vksplat::attributes::{AttributeSpec, DensifyRule, LearningRates, Optimizer, FEATURES, IDENTITY};
use vksplat::camera::Camera;
use vksplat::io::{load_ply_expecting, save_ply, save_surfel_ply};
use vksplat::render::{GpuScene, RenderOptions};
use vksplat::scene::GaussianScene;
use vksplat::train::{train, Checkpoint, Densifier, DensifyParams, DensifyStats, StepView, TrainConfig, TrainStep};
use vksplat::vk::Buffer;

/// A trained 3-float attribute (its own Adam group, copied by densification).
fn tag() -> AttributeSpec {
    AttributeSpec::trained("tag", 3, 0.01, "tag")
}

/// A frozen 1-float attribute that new Gaussians get as 7.
fn marker() -> AttributeSpec {
    AttributeSpec {
        optimizer: Optimizer::Frozen,
        densify: DensifyRule::Fill(7.0),
        init: -1.0,
        ..AttributeSpec::trained("marker", 1, 0.0, "mark")
    }
}

/// `n` Gaussians in front of a camera at the origin looking down +z, SH degree 1; tag row i is
/// (i, i + ¼, i + ½) so every row names its parent, marker row i is −i, features and identity
/// codes (Gaussian Grouping's `obj_dc_*`) random.
fn scene(rng: &mut common::Rng, n: usize) -> GaussianScene {
    let mut g = common::Gen(rng);
    let mut s = GaussianScene { sh_degree: 1, ..GaussianScene::default() };
    for i in 0..n {
        s.means.push([g.range(-0.6, 0.6), g.range(-0.45, 0.45), g.range(2.5, 4.0)]);
        // Odd rows large (split), even rows small (clone).
        let ls = if i % 2 == 0 { g.range(-5.0, -4.0) } else { g.range(-2.0, -1.5) };
        s.log_scales.push([ls, ls - 0.1, ls - 0.2]);
        s.quats.push([g.range(0.5, 1.0), g.range(-0.5, 0.5), g.range(-0.5, 0.5), g.range(-0.5, 0.5)]);
        s.opacity_logits.push(g.range(-1.0, 2.0));
        s.sh.extend((0..12).map(|_| g.range(-0.5, 0.5)));
    }
    let tags = (0..n).flat_map(|i| [i as f32, i as f32 + 0.25, i as f32 + 0.5]).collect();
    s.add_attribute(tag(), tags).unwrap();
    s.add_attribute(marker(), (0..n).map(|i| -(i as f32)).collect()).unwrap();
    let features = (0..5 * n).map(|_| g.range(-1.0, 1.0)).collect();
    s.add_attribute(AttributeSpec::features(5), features).unwrap();
    let codes = (0..4 * n).map(|_| g.range(-1.7, 1.7)).collect();
    s.add_attribute(AttributeSpec::identity(4), codes).unwrap();
    s
}

#[test]
fn attributes_round_trip_through_ply_files() {
    let mut rng = common::Rng::for_test("attributes_ply");
    let s = scene(&mut rng, 37);
    let dir = out_dir("ply");
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("tagged.ply");
    save_ply(&path, &s, None).unwrap();
    let loaded = load_ply_expecting(&path, &[tag(), marker()]).unwrap();
    assert_eq!(loaded.scene, s, "PLY round trip");
    // Features and identity codes (`obj_dc_*`, as a Gaussian Grouping PLY has them) are
    // families every loader knows: found without being asked for; the others are skipped like
    // any unknown property.
    let plain = vksplat::io::load_ply(&path).unwrap().scene;
    assert_eq!(plain.extra.iter().map(|a| a.spec.name.as_str()).collect::<Vec<_>>(), [FEATURES, IDENTITY]);
    assert_eq!(plain.attribute(FEATURES), s.attribute(FEATURES));
    assert_eq!(plain.attribute(IDENTITY), s.attribute(IDENTITY));
    assert_eq!(plain.schema().get(IDENTITY), Some(&AttributeSpec::identity(4)));
    // The 2DGS layout carries them the same way.
    let mut surfels = s.clone();
    for ls in &mut surfels.log_scales {
        ls[2] = 0.0;
    }
    save_surfel_ply(&path, &surfels, None).unwrap();
    assert_eq!(load_ply_expecting(&path, &[tag(), marker()]).unwrap().scene, surfels);
    // An expected attribute that is missing is an error naming its properties.
    save_ply(&path, &plain, None).unwrap();
    let err = load_ply_expecting(&path, &[tag()]).unwrap_err().to_string();
    assert!(err.contains("tag_0") && err.contains("tag_2"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn densification_copies_or_fills_every_attribute() {
    let ctx = common::ctx();
    let mut rng = common::Rng::for_test("attributes_densify");
    let n = 64;
    let s = scene(&mut rng, n);
    // Every third Gaussian densifies; a very low opacity prunes Gaussian 5. Moments = params.
    let count = vec![1u32; n];
    let accum: Vec<f32> = (0..n).map(|i| if i % 3 == 0 { 1e-3 } else { 0.0 }).collect();
    let mut pruned = s.clone();
    pruned.opacity_logits[5] = -20.0;
    let gpu = GpuScene::upload(&ctx, &pruned).unwrap();
    let m = GpuScene::upload(&ctx, &s).unwrap();
    let v = GpuScene::upload(&ctx, &s).unwrap();
    let acc = Buffer::from_slice(&ctx, "acc", &accum).unwrap();
    let cnt = Buffer::from_slice(&ctx, "cnt", &count).unwrap();
    let stats = DensifyStats { grad_accum: &acc, grad_count: &cnt, max_radii: None };
    let params = DensifyParams { dense_scale_limit: (-3.0f32).exp(), seed: 5, ..DensifyParams::paper_defaults(1.0) };
    let (out, out_m, out_v, report) = Densifier::new(&ctx).unwrap().run(&ctx, &gpu, &m, &v, &stats, &params).unwrap();
    assert_eq!(out.schema(), gpu.schema());
    let got = out.download().unwrap();
    let moments = out_m.download().unwrap();
    assert_eq!(out_v.download().unwrap().extra.len(), 4);
    let densified = (0..n).filter(|i| i % 3 == 0).count();
    assert_eq!(report.pruned, 1);
    assert_eq!(report.cloned + report.split, densified as u32);
    assert_eq!(got.len() as u32, report.after);
    let (tags, markers, features) =
        (got.attribute("tag").unwrap(), got.attribute("marker").unwrap(), got.attribute(FEATURES).unwrap());
    let mut children = vec![0usize; n];
    for row in 0..got.len() {
        let parent = tags[3 * row] as usize;
        assert_eq!(&tags[3 * row..3 * row + 3], &s.attribute("tag").unwrap()[3 * parent..3 * parent + 3], "row {row}");
        assert_eq!(&features[5 * row..5 * row + 5], &s.attribute(FEATURES).unwrap()[5 * parent..5 * parent + 5]);
        let codes = got.attribute(IDENTITY).unwrap();
        assert_eq!(&codes[4 * row..4 * row + 4], &s.attribute(IDENTITY).unwrap()[4 * parent..4 * parent + 4]);
        children[parent] += 1;
        let kept = row < report.kept as usize;
        // Kept rows keep their values and moments; new rows get the fill value and zero moments.
        assert_eq!(markers[row], if kept { -(parent as f32) } else { 7.0 }, "marker of row {row}");
        let m_tag = &moments.attribute("tag").unwrap()[3 * row..3 * row + 3];
        if kept {
            assert_eq!(m_tag, &s.attribute("tag").unwrap()[3 * parent..3 * parent + 3]);
        } else {
            assert_eq!(m_tag, [0.0; 3]);
        }
    }
    for (i, &c) in children.iter().enumerate() {
        let want = if i == 5 {
            0
        } else if i % 3 == 0 {
            2 // a clone beside its parent, or two split children replacing it
        } else {
            1
        };
        assert_eq!(c, want, "rows descending from Gaussian {i}");
    }
    common::assert_validation_clean(&ctx);
}

#[test]
fn adam_trains_each_attribute_with_its_own_group() {
    let ctx = common::ctx();
    let mut rng = common::Rng::for_test("attributes_adam");
    let n = 50;
    let s = scene(&mut rng, n);
    let gpu = GpuScene::upload(&ctx, &s).unwrap();
    let m = GpuScene::zeros_like(&ctx, &gpu).unwrap();
    let v = GpuScene::zeros_like(&ctx, &gpu).unwrap();
    let (w, h) = (40u32, 30u32);
    let camera = Camera::look_at(w, h, 40.0, 40.0, glam::Vec3::ZERO, glam::Vec3::Z, glam::Vec3::NEG_Y);
    let target = Buffer::from_slice(&ctx, "target", &vec![0.5f32; (3 * w * h) as usize]).unwrap();
    let mut step = TrainStep::new(&ctx, &gpu, (w * h) as usize, false).unwrap();
    // No pass writes these gradients: give the tag and marker known ones.
    let g_tag: Vec<f32> = (0..3 * n).map(|i| if i % 2 == 0 { 0.5 } else { -2.0 }).collect();
    step.grads.attribute("tag").unwrap().upload(&g_tag).unwrap();
    step.grads.attribute("marker").unwrap().upload(&vec![1.0f32; n]).unwrap();
    let mut lrs = LearningRates::new();
    lrs.set("tag", 0.125);
    let view = StepView { camera: &camera, target: &target, mask: None, features: None, objects: None };
    step.run(&gpu, &m, &v, &view, &RenderOptions::default(), 0.2, &lrs, 1).unwrap();
    let after = gpu.download().unwrap();
    // Adam's first step moves every float by lr · g / |g| (bias-corrected m / √v = sign g).
    let (t0, t1) = (s.attribute("tag").unwrap(), after.attribute("tag").unwrap());
    for i in 0..3 * n {
        let want = t0[i] - 0.125 * g_tag[i].signum();
        assert!((t1[i] - want).abs() <= 1e-5 * want.abs().max(1.0), "tag[{i}]: {} -> {} (want {want})", t0[i], t1[i]);
    }
    let (m_after, v_after) = (m.download().unwrap(), v.download().unwrap());
    for (i, (&got, &g)) in m_after.attribute("tag").unwrap().iter().zip(&g_tag).enumerate() {
        assert!((got - 0.1 * g).abs() <= 1e-6, "exp_avg tag[{i}] = {got}, (1 - β1) g = {}", 0.1 * g);
    }
    // Frozen: untouched, moments stay 0; untouched features (zero gradient) do not move.
    assert_eq!(after.attribute("marker"), s.attribute("marker"));
    assert!(m_after.attribute("marker").unwrap().iter().chain(v_after.attribute("marker").unwrap()).all(|x| *x == 0.0));
    assert_eq!(after.attribute(FEATURES), s.attribute(FEATURES));
    assert_ne!(after.means, s.means, "the core attributes trained as before");
    common::assert_validation_clean(&ctx);
}

#[test]
fn a_resumed_run_with_extra_attributes_equals_the_uninterrupted_one() {
    let ctx = common::ctx();
    let dataset = lego();
    let config = TrainConfig {
        iterations: 24,
        random_init_points: 800,
        densify_from: 9,
        densify_every: 8,
        densify_until: 24,
        opacity_reset_every: 100,
        seed: 11,
        deterministic: true,
        save_every: 16,
        extra_attributes: vec![tag(), marker()],
        ..TrainConfig::default()
    };
    let never = AtomicBool::new(false);
    let a = out_dir("resume-a");
    let full = train(&ctx, &dataset, &a, &config, None, &never, &mut Record::default()).unwrap();
    let c = out_dir("resume-c");
    let flag = Arc::new(AtomicBool::new(false));
    let mut rec = Record { stop_at: Some((16, flag.clone())), ..Record::default() };
    let part = train(&ctx, &dataset, &c, &config, None, &flag, &mut rec).unwrap();
    assert!(part.interrupted && part.iterations == 16);
    let ckpt = Checkpoint::load(c.join("ckpt")).unwrap();
    assert_eq!(ckpt.scene.schema().extra(), &[tag(), marker()]);
    let resumed = train(&ctx, &dataset, &c, &config, Some(&c.join("ckpt")), &never, &mut Record::default()).unwrap();
    let bytes = std::fs::read(&full.final_ply).unwrap();
    assert_eq!(bytes, std::fs::read(&resumed.final_ply).unwrap(), "resumed run differs");
    let out = load_ply_expecting(&full.final_ply, &[tag(), marker()]).unwrap().scene;
    assert_eq!(out.len() as u32, full.gaussians);
    // Densified from 800: new Gaussians carry the fill value, the rest the initial one.
    let markers = out.attribute("marker").unwrap();
    assert!(markers.iter().all(|&x| x == -1.0 || x == 7.0), "{:?}", &markers[..8]);
    assert!(out.attribute("tag").unwrap().iter().all(|&x| x == 0.0), "tag has no gradient: stays at init");
    // A resume that asks for other attributes is refused, naming both lists.
    let other = TrainConfig { extra_attributes: vec![tag()], ..config.clone() };
    let err = train(&ctx, &dataset, &c, &other, Some(&c.join("ckpt")), &never, &mut Record::default())
        .unwrap_err()
        .to_string();
    assert!(err.contains("marker (1)") && err.contains("tag (3)"), "{err}");
    for d in [a, c] {
        let _ = std::fs::remove_dir_all(d);
    }
    common::assert_validation_clean(&ctx);
}
