//! The multi-object test dataset (`vksplat::dataset::composite`, tools/make-composite-dataset.sh)
//! at a small size: the trainer's loaders read it whole (views, object masks, depth priors);
//! its exact id maps (f64 reference, one-hot ids rendered as features) agree with the GPU
//! renderer's one-hot render of the written ground-truth scene; the mask noise only touches id
//! boundaries; the depth prior is the stated affine map of the true disparity plus noise; bad
//! options are errors.

mod common;

use std::path::Path;

use common::train::{out_dir, DATA};
use vksplat::dataset::composite::{make_composite, CompositeOptions, PRIOR_OFFSET, PRIOR_SCALE};
use vksplat::dataset::{load_dataset, DatasetOptions};
use vksplat::io::{load_depth_map, load_ply};
use vksplat::reference::depth_loss::PriorKind;
use vksplat::render::{FeatureInput, GpuScene, RenderOptions};
use vksplat::train::depth::{load_depth_priors, DepthLossKind, DepthTraining};
use vksplat::train::segment::read_ids_for_test;
use vksplat::train::{load_object_masks, IdentityTraining};
use vksplat::vk::Buffer;

#[test]
fn a_small_composite_loads_and_its_ids_match_the_gpu_render() {
    let out = out_dir("small");
    let options = CompositeOptions {
        data: DATA.into(),
        size: 48,
        views: 9,
        per_object: Some(700),
        seed: common::Rng::for_test("composite").next_u64(),
        ..CompositeOptions::default()
    };
    let summary = make_composite(&options, &out).expect("composite");
    assert_eq!(summary.objects.len(), 3);
    assert!(summary.objects.iter().all(|o| o.gaussians == 700), "{:?}", summary.objects);
    assert!(summary.covered > 0.05, "objects cover {:.3} of the pixels", summary.covered);
    assert!(summary.relabelled > 0.0 && summary.relabelled < 0.1, "relabelled {:.4}", summary.relabelled);

    // The trainer's loaders: views, masks (K = 3 objects + background), priors.
    let dataset = load_dataset(&out, &DatasetOptions::default()).expect("dataset");
    assert_eq!(dataset.cameras.len(), 9);
    let masks =
        load_object_masks(&IdentityTraining { dir: out.join("object_mask"), ..IdentityTraining::default() }, &dataset)
            .expect("masks");
    assert_eq!(masks.classes, 4);
    let depth = DepthTraining {
        dir: out.join("depth"),
        kind: PriorKind::Disparity,
        loss: DepthLossKind::Pearson,
        lambda: 0.05,
    };
    let priors = load_depth_priors(&depth, &dataset).expect("priors");

    // The ground-truth scene on the GPU with one-hot ids as features.
    let ctx = common::ctx();
    let scene = load_ply(out.join("truth/scene.ply")).expect("scene").scene;
    assert_eq!(scene.len(), summary.ids.len());
    let gpu = GpuScene::upload(&ctx, &scene).expect("upload");
    let one_hot: Vec<f32> =
        summary.ids.iter().flat_map(|&id| (0..4u32).map(move |c| if c == id { 1.0 } else { 0.0 })).collect();
    let features = Buffer::from_slice(&ctx, "one-hot ids", &one_hot).expect("upload");
    let input = FeatureInput { features: &features, channels: 4, background: &[] };
    let mut r = common::renderer();
    let (mut agree, mut total, mut checked_priors) = (0usize, 0usize, 0usize);
    for v in &dataset.cameras {
        let stem = Path::new(&v.name).file_stem().expect("stem").to_string_lossy().to_string();
        let (w, h, truth) = read_ids_for_test(&out.join("truth/ids").join(format!("{stem}.png")));
        assert_eq!((w, h), (48, 48));
        let (_, _, noised) = read_ids_for_test(&out.join("object_mask").join(format!("{stem}.png")));
        // Noise only where a 4-neighbour has another id.
        for (i, (&a, &b)) in truth.iter().zip(&noised).enumerate() {
            if a != b {
                let (x, y) = (i as i64 % 48, i as i64 / 48);
                let on_edge = [(x - 1, y), (x + 1, y), (x, y - 1), (x, y + 1)]
                    .iter()
                    .filter(|(nx, ny)| (0..48).contains(nx) && (0..48).contains(ny))
                    .any(|(nx, ny)| truth[(ny * 48 + nx) as usize] != a);
                assert!(on_edge, "{stem}: pixel {i} relabelled away from an id boundary");
            }
        }
        let o = r.render_features(&gpu, &v.camera, &RenderOptions::default(), &input).expect("render");
        let p = (w * h) as usize;
        for (i, &want) in truth.iter().enumerate() {
            let id = if o.alpha[i] < 0.5 {
                0
            } else {
                (0..4usize)
                    .max_by(|&a, &b| o.features[a * p + i].total_cmp(&o.features[b * p + i]).then(b.cmp(&a)))
                    .unwrap_or(0) as u32
            };
            agree += usize::from(id == want);
            total += 1;
        }
        // The prior: a / z + b (+ noise) where an object is, 0 elsewhere.
        let z = load_depth_map(&out.join("truth/depth").join(format!("{stem}.npy"))).expect("truth depth").data;
        if let Some(prior) = dataset.train_views().position(|t| t.name == v.name).map(|j| &priors[j]) {
            let sigma = options.depth_noise * PRIOR_SCALE / 2.0;
            for i in 0..p {
                assert_eq!(prior.valid[i] && prior.values[i] > 0.0, truth[i] != 0, "{stem}: prior validity at {i}");
                if truth[i] != 0 {
                    let want = PRIOR_SCALE / f64::from(z[i]) + PRIOR_OFFSET;
                    assert!((prior.values[i] - want).abs() <= 6.0 * sigma + 1e-3, "{stem}: prior {i}");
                    checked_priors += 1;
                }
            }
        }
    }
    eprintln!("GPU ids agree with the exact ids on {agree} of {total} pixels; {checked_priors} prior pixels checked");
    // Disagreement only where the alpha or two objects' weights sit on the knife edge.
    assert!(agree as f64 >= 0.995 * total as f64, "GPU ids agree on {agree} of {total} pixels");
    assert!(checked_priors > 100, "{checked_priors} prior pixels checked");
    common::assert_validation_clean(&ctx);

    let bad = |o: CompositeOptions| make_composite(&o, &out_dir("bad")).is_err();
    assert!(bad(CompositeOptions { size: 0, ..options.clone() }));
    assert!(bad(CompositeOptions { label_noise: 2.0, ..options.clone() }));
    assert!(bad(CompositeOptions { depth_noise: f64::NAN, ..options.clone() }));
    assert!(bad(CompositeOptions { data: "/nonexistent".into(), ..options }));
    let _ = std::fs::remove_dir_all(out);
}
