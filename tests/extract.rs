//! `vksplat extract`: the Gaussians whose classifier probability summed over `--ids` is above
//! the threshold, on a synthetic scene with a known classifier (the selection checked against
//! an independent softmax in the test, exactly), `--remove` giving the complement, the CLI
//! writing a PLY that loads back with those rows, and the errors (an id ≥ K, a missing
//! classifier, an empty selection, a bad output name, a bad threshold).

mod common;

use std::process::Command;

use common::{Gen, Rng};

use vksplat::attributes::{AttributeSpec, IDENTITY};
use vksplat::kernels::ClassifierParams;
use vksplat::scene::{sh_coeffs, GaussianScene};
use vksplat::train::extract::{extract, extract_indices, inside_dop, ExtractOptions};
use vksplat::train::{save_classifier, CLASSIFIER_FILE};

const DIM: usize = 3;

fn scene(g: &mut Gen, n: usize) -> GaussianScene {
    let mut s = GaussianScene { sh_degree: 0, ..GaussianScene::default() };
    for _ in 0..n {
        s.means.push([0; 3].map(|_| g.range(-0.9, 0.9)));
        s.log_scales.push([0; 3].map(|_| g.range(-2.0, -1.0)));
        s.quats.push([1.0, 0.0, 0.0, 0.0]);
        s.opacity_logits.push(g.range(-1.0, 3.0));
        s.sh.extend((0..3 * sh_coeffs(0)).map(|_| g.range(-1.0, 1.0)));
    }
    let codes = (0..n * DIM).map(|_| g.range(-1.5, 1.5)).collect();
    s.add_attribute(AttributeSpec::identity(DIM as u32), codes).expect("identity");
    s
}

/// Class 0: logit 0; class c ≥ 1: 4 · code[c − 1] + 0.1 c.
fn classifier() -> ClassifierParams {
    let mut weight = vec![0.0f32; 4 * DIM];
    for c in 1..4 {
        weight[c * DIM + c - 1] = 4.0;
    }
    ClassifierParams { in_channels: DIM as u32, out_channels: 4, weight, bias: vec![0.0, 0.1, 0.2, 0.3] }
}

/// The test's own p(ids) of a code.
fn p_ids(code: &[f32], ids: &[u32]) -> f64 {
    let z: Vec<f64> =
        (0..4).map(|c| if c == 0 { 0.0 } else { 4.0 * f64::from(code[c - 1]) + 0.1 * c as f64 }).collect();
    let s: f64 = z.iter().map(|v| v.exp()).sum();
    ids.iter().map(|&i| z[i as usize].exp() / s).sum()
}

fn codes(s: &GaussianScene) -> &[f32] {
    &s.extra.iter().find(|a| a.spec.name == IDENTITY).expect("codes").values
}

#[test]
fn selection_follows_the_probabilities_exactly() {
    let mut rng = Rng::for_test("selection_follows_the_probabilities_exactly");
    let s = scene(&mut Gen(&mut rng), 501);
    let c = classifier();
    for (ids, threshold) in [(vec![1u32], 0.3f32), (vec![2, 3], 0.5), (vec![0], 0.05), (vec![1, 2, 3], 0.9)] {
        let want: Vec<usize> =
            (0..s.len()).filter(|&i| p_ids(&codes(&s)[i * DIM..(i + 1) * DIM], &ids) > f64::from(threshold)).collect();
        let opts = ExtractOptions { ids: ids.clone(), threshold, remove: false, hull: false };
        let got = extract_indices(&s, &c, &opts).expect("selection");
        assert_eq!(got, want, "ids {ids:?} threshold {threshold}");
        let removed = extract_indices(&s, &c, &ExtractOptions { remove: true, ..opts.clone() }).expect("removal");
        assert_eq!(got.len() + removed.len(), s.len());
        assert!(removed.iter().all(|i| !got.contains(i)), "complement");
        let out = extract(&s, &c, &opts).expect("extract");
        assert_eq!(out.means, got.iter().map(|&i| s.means[i]).collect::<Vec<_>>());
        eprintln!("ids {ids:?} > {threshold}: {} of {}", got.len(), s.len());
    }
    // Errors: an id ≥ K, no ids, a threshold outside [0, 1), nothing selected, nothing left.
    let bad = |ids: Vec<u32>, threshold: f32, remove: bool| {
        extract_indices(&s, &c, &ExtractOptions { ids, threshold, remove, hull: false }).expect_err("error").to_string()
    };
    assert!(bad(vec![4], 0.3, false).contains("--ids: object id 4"));
    assert!(bad(vec![], 0.3, false).contains("--ids"));
    assert!(bad(vec![1], 1.0, false).contains("--threshold"));
    assert!(bad(vec![1], f32::NAN, false).contains("--threshold"));
    assert!(bad(vec![0], 0.999_999, false).contains("nothing to extract"));
    assert!(bad(vec![0, 1, 2, 3], 0.5, true).contains("leaves no Gaussian"));
}

fn vksplat(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_vksplat")).args(args).output().expect("run vksplat")
}

#[test]
fn cli_extract_and_remove_write_plys() {
    let mut rng = Rng::for_test("cli_extract_and_remove_write_plys");
    let dir = std::env::temp_dir().join(format!("vksplat-extract-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp");
    let s = scene(&mut Gen(&mut rng), 203);
    let ply = dir.join("point_cloud.ply");
    vksplat::io::save_ply(&ply, &s, None).expect("save");
    save_classifier(dir.join(CLASSIFIER_FILE), &classifier()).expect("classifier");
    let want = extract_indices(
        &s,
        &classifier(),
        &ExtractOptions { ids: vec![2, 3], threshold: 0.3, remove: false, hull: false },
    )
    .expect("selection");
    let (sel, rem) = (dir.join("object.ply"), dir.join("removed.ply"));
    let p = |p: &std::path::Path| p.to_str().expect("utf-8 path").to_string();
    let o = vksplat(&["extract", &p(&ply), "--ids", "2,3", "-o", &p(&sel)]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let got = vksplat::io::load_ply(&sel).expect("load").scene;
    assert_eq!(got.means, want.iter().map(|&i| s.means[i]).collect::<Vec<_>>());
    assert_eq!(codes(&got), want.iter().flat_map(|&i| codes(&s)[i * DIM..(i + 1) * DIM].to_vec()).collect::<Vec<_>>());
    // A training output folder stands for its latest PLY (and the classifier beside it).
    let run = dir.join("run");
    for n in [3, 12] {
        let it = run.join(format!("point_cloud/iteration_{n}"));
        std::fs::create_dir_all(&it).expect("mkdir");
        let scene = if n == 12 { s.clone() } else { s.select(&[0, 1, 2]) };
        vksplat::io::save_ply(it.join("point_cloud.ply"), &scene, None).expect("save");
        save_classifier(it.join(CLASSIFIER_FILE), &classifier()).expect("classifier");
    }
    let from_run = dir.join("from-run.ply");
    let o = vksplat(&["extract", &p(&run), "--ids", "2,3", "-o", &p(&from_run)]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(vksplat::io::load_ply(&from_run).expect("load").scene, got, "the folder's latest PLY");
    let o = vksplat(&["extract", &p(&ply), "--ids", "2,3", "--remove", "-o", &p(&rem)]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(vksplat::io::load_ply(&rem).expect("load").scene.len(), s.len() - want.len());
    // Errors name the files; nothing is written.
    let bad = dir.join("bad.ply");
    for (args, needle) in [
        (vec!["--ids", "9"], "classifier.npz"),
        (vec!["--ids", "0", "--threshold", "0.999999"], "nothing to extract"),
        (vec!["--ids", "1", "--classifier", "/nonexistent/c.npz"], "/nonexistent/c.npz"),
    ] {
        let mut all = vec!["extract", p(&ply).leak() as &str];
        all.extend(args);
        all.extend(["-o", p(&bad).leak()]);
        let o = vksplat(&all);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && err.contains(needle), "{all:?}: {err}");
        assert!(!bad.exists());
    }
    let o = vksplat(&["extract", &p(&ply), "--ids", "1", "-o", &p(&dir.join("x.txt"))]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains(".ply"));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn hull_takes_what_lies_inside_the_selection() {
    // A tetrahedron's corners: inside and on it is taken, beyond any face is not (the
    // (1, 1, 1) direction cuts the slanted face exactly).
    let mut points = vec![[0.0f32, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    let probes: [([f32; 3], bool); 7] = [
        ([0.2, 0.2, 0.2], true),
        ([0.45, 0.45, 0.05], true),
        ([0.5, 0.5, 0.0], true),
        ([0.6, 0.6, 0.6], false),
        ([0.5, 0.5, -0.01], false),
        ([1.01, 0.0, 0.0], false),
        ([-0.1, 0.5, 0.2], false),
    ];
    points.extend(probes.iter().map(|(p, _)| *p));
    let inside = inside_dop(&points, &[0, 1, 2, 3]);
    assert!(inside[..4].iter().all(|&b| b), "the corners themselves");
    for (k, (p, want)) in probes.iter().enumerate() {
        assert_eq!(inside[4 + k], *want, "{p:?}");
    }
    // Through extract: the corners selected by the classifier (class 1), interior points not,
    // yet taken with hull; removal with hull drops them too.
    let mut s = GaussianScene { sh_degree: 0, ..GaussianScene::default() };
    for p in &points {
        s.means.push(*p);
        s.log_scales.push([-2.0; 3]);
        s.quats.push([1.0, 0.0, 0.0, 0.0]);
        s.opacity_logits.push(0.0);
        s.sh.extend([0.0; 3]);
    }
    let codes: Vec<f32> = (0..points.len()).flat_map(|i| if i < 4 { [3.0, -3.0, -3.0] } else { [-3.0; 3] }).collect();
    s.add_attribute(AttributeSpec::identity(DIM as u32), codes).expect("identity");
    let opts = ExtractOptions { ids: vec![1], threshold: 0.3, remove: false, hull: false };
    assert_eq!(extract_indices(&s, &classifier(), &opts).expect("plain"), vec![0, 1, 2, 3]);
    let with_hull = extract_indices(&s, &classifier(), &ExtractOptions { hull: true, ..opts.clone() }).expect("hull");
    assert_eq!(with_hull, vec![0, 1, 2, 3, 4, 5, 6]);
    let removed = extract_indices(&s, &classifier(), &ExtractOptions { hull: true, remove: true, ..opts }).expect("rm");
    assert_eq!(removed, vec![7, 8, 9, 10]);
}
