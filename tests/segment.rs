//! `train::segment` (`vksplat segment`): per-pixel object ids of a scene with identity codes
//! against the f64 reference (reference identity render, classifier, argmax, alpha < 0.5 → 0),
//! pixels within a hair of alpha 0.5, or of a tie between the two best logits where alpha ≥ 0.5,
//! exempt; and the
//! ids PNG reads back as written.

mod common;

use common::{renderer, Gen, Rng};

use vksplat::attributes::{AttributeSpec, IDENTITY};
use vksplat::kernels::ClassifierParams;
use vksplat::reference::{self, feature_loss::decode};
use vksplat::render::GpuScene;
use vksplat::scene::{sh_coeffs, GaussianScene};
use vksplat::train::{read_ids_for_test, save_ids_png, segment};

fn scene(g: &mut Gen, n: usize, dim: u32) -> GaussianScene {
    let mut s = GaussianScene { sh_degree: 0, ..GaussianScene::default() };
    for _ in 0..n {
        s.means.push([0; 3].map(|_| g.range(-0.9, 0.9)));
        s.log_scales.push([0; 3].map(|_| g.range(0.25f32.ln(), 0.6f32.ln())));
        s.quats.push([0; 4].map(|_| g.range(-1.0, 1.0)));
        let o = g.range(0.7, 0.99);
        s.opacity_logits.push((o / (1.0 - o)).ln());
        s.sh.extend((0..3 * sh_coeffs(0)).map(|_| g.range(-1.2, 1.2)));
    }
    let codes = (0..n * dim as usize).map(|_| g.range(-1.7, 1.7)).collect();
    s.add_attribute(AttributeSpec::identity(dim), codes).expect("identity");
    s
}

#[test]
fn segmentation_matches_the_reference() {
    let ctx = common::ctx();
    let mut rng = Rng::for_test("segment");
    let mut g = Gen(&mut rng);
    let mut compared = 0;
    let mut exempt = 0;
    let mut labelled = 0;
    for &(n, dim, classes, width, height) in
        &[(6usize, 3u32, 4u32, 40u32, 30u32), (12, 16, 2, 33, 17), (9, 5, 256, 21, 25)]
    {
        let cam = common::orbit_camera(&mut g, width, height);
        let s = scene(&mut g, n, dim);
        let mut cls = ClassifierParams::kaiming_uniform(dim, classes, g.0.next_u64()).expect("classifier");
        for w in &mut cls.weight {
            *w *= 3.0;
        }
        let gpu = GpuScene::upload(&ctx, &s).expect("upload");
        let seg = segment(&ctx, &mut renderer(), &gpu, &cam, &cls).expect("segment");
        assert_eq!((seg.width, seg.height), (width, height));
        let codes: Vec<f64> = s.attribute(IDENTITY).expect("codes").iter().map(|&v| f64::from(v)).collect();
        let img = reference::render_features(&s, &cam, &codes, dim, &vec![0.0; dim as usize], 0).expect("reference");
        let p = (width * height) as usize;
        let w64: Vec<f64> = cls.weight.iter().map(|&v| f64::from(v)).collect();
        let b64: Vec<f64> = cls.bias.iter().map(|&v| f64::from(v)).collect();
        let z = decode(&w64, &b64, &img.data, dim as usize, p);
        for i in 0..p {
            let alpha = 1.0 - img.final_t[i];
            let mut order: Vec<usize> = (0..classes as usize).collect();
            order.sort_by(|&a, &b| z[b * p + i].total_cmp(&z[a * p + i]));
            let gap = z[order[0] * p + i] - z[order[1] * p + i];
            if (alpha - 0.5).abs() < 1e-3 || (alpha >= 0.5 && gap < 1e-3) {
                exempt += 1;
                continue;
            }
            let want = if alpha < 0.5 { 0 } else { order[0] as u32 };
            assert_eq!(seg.ids[i], want, "D {dim} K {classes}: pixel {i} (alpha {alpha}, gap {gap})");
            compared += 1;
            labelled += usize::from(want != 0);
        }
        // The ids PNG holds the same values.
        let dir = std::env::temp_dir().join(format!("vksplat-segment-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("tmp");
        let path = dir.join("ids.png");
        if classes <= 256 {
            save_ids_png(&path, &seg).expect("save");
            assert_eq!(read_ids_for_test(&path), (width, height, seg.ids.clone()));
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
    eprintln!("{compared} pixels compared ({labelled} with an object id), {exempt} exempt");
    assert!(labelled > 100, "too few labelled pixels to test anything: {labelled}");
    common::assert_validation_clean(&ctx);
}
