//! `--train-views K` (dataset::sparse): FSGS's `linspace(0, n − 1, K)` rounded half-to-even
//! over the sorted training views, applied to a real dataset after the every-8th split.

mod common;

use common::train::DATA;
use vksplat::dataset::{keep_sparse_train_views, load_dataset, sparse_view_indices, DatasetOptions};

#[test]
fn indices_follow_linspace_rounded_half_to_even() {
    // Values of Python's [round(i) for i in np.linspace(0, n - 1, k)], worked by hand.
    let cases: [(usize, usize, &[usize]); 8] = [
        (17, 3, &[0, 8, 16]),
        (8, 3, &[0, 4, 7]), // 3.5 -> 4 (even)
        (6, 3, &[0, 2, 5]), // 2.5 -> 2 (even)
        (10, 4, &[0, 3, 6, 9]),
        (5, 5, &[0, 1, 2, 3, 4]),
        (1, 1, &[0]),
        (9, 1, &[0]),
        (12, 2, &[0, 11]),
    ];
    for (n, k, want) in cases {
        assert_eq!(sparse_view_indices(n, k).expect("valid"), want, "n={n} k={k}");
    }
    // Every n, k: k distinct ascending indices in 0..n, first 0 and last n − 1 (k > 1), each
    // within half a step of i·(n−1)/(k−1).
    for n in 1..80usize {
        for k in 1..=n {
            let got = sparse_view_indices(n, k).expect("valid");
            assert_eq!(got.len(), k);
            assert!(got.windows(2).all(|w| w[0] < w[1]), "n={n} k={k}: {got:?}");
            assert_eq!(got[0], 0);
            if k > 1 {
                assert_eq!(got[k - 1], n - 1);
                let step = (n - 1) as f64 / (k - 1) as f64;
                for (i, &j) in got.iter().enumerate() {
                    assert!((j as f64 - i as f64 * step).abs() <= 0.5, "n={n} k={k} i={i}: {j}");
                }
            }
        }
    }
    for (n, k) in [(5, 0), (5, 6), (0, 1), (0, 0)] {
        let err = sparse_view_indices(n, k).expect_err("out of range").to_string();
        assert!(err.contains("--train-views"), "{err}");
    }
}

#[test]
fn sparse_views_of_a_dataset_keep_the_eval_split() {
    let opts = DatasetOptions { downscale: 8, ..Default::default() };
    let full = load_dataset(format!("{DATA}/nerf-synthetic-lego-subset"), &opts).expect("lego");
    let train: Vec<String> = full.train_views().map(|v| v.name.clone()).collect();
    let eval: Vec<String> = full.eval_views().map(|v| v.name.clone()).collect();
    assert_eq!(train.len(), 17);
    let mut ds = full.clone();
    keep_sparse_train_views(&mut ds, 3).expect("3 views");
    let kept: Vec<String> = ds.train_views().map(|v| v.name.clone()).collect();
    assert_eq!(kept, [train[0].clone(), train[8].clone(), train[16].clone()]);
    let eval_after: Vec<String> = ds.eval_views().map(|v| v.name.clone()).collect();
    assert_eq!(eval_after, eval, "the held-out views stay");
    assert_eq!(ds.cameras.len(), 3 + eval.len());
    // The normalisation is over the kept cameras.
    let centres: Vec<_> = ds.train_views().map(|v| v.camera.position()).collect();
    assert_eq!(ds.normalization, vksplat::dataset::nerfpp_normalization(&centres));
    assert_ne!(ds.normalization, full.normalization);
    // All of them: unchanged.
    let mut all = full.clone();
    keep_sparse_train_views(&mut all, 17).expect("all views");
    assert_eq!(all, full);
    let err = keep_sparse_train_views(&mut full.clone(), 18).expect_err("too many").to_string();
    assert!(err.contains("17 training views"), "{err}");
}

fn vksplat(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_vksplat"))
        .arg("--validation")
        .args(args)
        .output()
        .expect("run vksplat")
}

#[test]
fn cli_train_views_and_random_init() {
    let lego = format!("{DATA}/nerf-synthetic-lego-subset");
    let out = common::train::out_dir("cli");
    let o = out.to_string_lossy().to_string();
    // Bad values: errors, the output folder untouched.
    for (args, want) in [
        (vec!["--init", "random:0"], "random:N with N ≥ 1"),
        (vec!["--init", "sfm"], "random:N"),
        (vec!["--train-views", "18"], "--train-views 18"),
        (vec!["--train-views", "0"], "--train-views 0"),
    ] {
        let mut a = vec!["train", lego.as_str(), "-o", o.as_str(), "--downscale", "8", "--iters", "1"];
        a.extend(args.iter().copied());
        let run = vksplat(&a);
        let err = String::from_utf8_lossy(&run.stderr).to_string();
        assert!(!run.status.success() && err.contains(want), "{args:?}: {err}");
        assert!(!out.exists(), "{args:?} touched the output folder");
    }
    // 3 views from N random points: the run names its views and starts from N Gaussians.
    let run = vksplat(&[
        "train",
        &lego,
        "-o",
        &o,
        "--downscale",
        "8",
        "--iters",
        "2",
        "--train-views",
        "3",
        "--init",
        "random:321",
    ]);
    let text = format!("{}{}", String::from_utf8_lossy(&run.stdout), String::from_utf8_lossy(&run.stderr));
    assert!(run.status.success(), "{text}");
    assert!(text.contains("--train-views 3: training on train/r_1"), "{text}");
    assert!(text.contains("321 random points") && text.contains("gaussians 321"), "{text}");
}
