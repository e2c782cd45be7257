//! Issue 16, "no run is lost and nothing is silently wrong": the binary against the faults
//! users meet. Reused output folders, each of SIGINT / SIGTERM / SIGHUP during training and a
//! second signal during the save (the checkpoint resumes to the uninterrupted result), closed
//! stdout, tiny scenes and invisible ones, truncated images, damaged and mismatched
//! checkpoints, out-of-range options and misleading errors. Runs are tiny (the lego subset at
//! downscale 8 with 300 points and a few iterations).

use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data");

fn lego() -> String {
    format!("{DATA}/nerf-synthetic-lego-subset")
}

fn pc_short() -> String {
    format!("{DATA}/3dgs-ply-pc-short-truncated/pc_short.ply")
}

fn vksplat(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_vksplat")).arg("--validation").args(args).output().expect("run vksplat")
}

/// A fresh folder for `name` in this process's scratch space.
fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("vksplat-faults-{}", std::process::id())).join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

/// The run failed cleanly (exit 1 or clap's 2, `error:`, no panic) with `needle` in its message.
fn assert_clean_error(out: &Output, needle: &str, what: &str) {
    let err = text(&out.stderr);
    assert!(matches!(out.status.code(), Some(1 | 2)), "{what}: status {:?}\n{err}", out.status);
    assert!(err.contains("error") && err.contains(needle), "{what}: {needle:?} missing from:\n{err}");
    assert!(!err.contains("panicked"), "{what}: {err}");
}

fn assert_ok(out: &Output, what: &str) {
    assert!(out.status.success(), "{what}: {:?}\n{}\n{}", out.status, text(&out.stdout), text(&out.stderr));
    assert!(!text(&out.stderr).contains("panicked"), "{what}");
}

const TINY: [&str; 6] = ["--downscale", "8", "--init-points", "300", "--no-eval-images", "--deterministic"];

fn train_args<'a>(out: &'a str, iters: &'a str, extra: &[&'a str]) -> Vec<String> {
    let mut v: Vec<String> = vec!["train".into(), lego(), "-o".into(), out.into(), "--iters".into(), iters.into()];
    v.extend(TINY.iter().map(|s| s.to_string()));
    v.extend(extra.iter().map(|s| s.to_string()));
    v
}

fn run_train(out: &Path, iters: u32, extra: &[&str]) -> Output {
    let (o, n) = (out.to_str().unwrap(), iters.to_string());
    let args = train_args(o, &n, extra);
    vksplat(&args.iter().map(String::as_str).collect::<Vec<_>>())
}

fn ply_of(out: &Path, iteration: u32) -> PathBuf {
    out.join(format!("point_cloud/iteration_{iteration}/point_cloud.ply"))
}

#[test]
fn reused_output_folders_are_refused_overwrite_clears_them_and_outputs_never_replace_inputs() {
    let dir = scratch("reuse");
    let run = dir.join("run");
    let r = run.to_str().unwrap();
    // A first run, with its stdout closed from the start: it still finishes and writes everything.
    let args = train_args(r, "2", &[]);
    let mut child = Command::new(env!("CARGO_BIN_EXE_vksplat"))
        .arg("--validation")
        .args(&args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    assert_ok(&out, "train with a closed stdout");
    assert!(ply_of(&run, 2).is_file() && run.join("ckpt").is_file());
    let cfg = std::fs::read_to_string(run.join("cfg_args")).unwrap();
    assert!(cfg.contains("resolution=8,"), "cfg_args gives the downscale: {cfg}");

    // The same folder again: refused, naming what is there; nothing changed.
    let out = run_train(&run, 3, &[]);
    assert_clean_error(&out, "holds another run", "reused folder");
    let err = text(&out.stderr);
    assert!(err.contains("point_cloud/iteration_2") && err.contains("checkpoint at iteration 2"), "{err}");
    assert!(err.contains("--resume") && err.contains("--overwrite"), "{err}");
    assert!(ply_of(&run, 2).is_file());

    // --overwrite clears the old iteration folders (and a dead run's temp file).
    let stale = run.join(format!("ckpt.tmp-{}", u32::MAX - 1));
    std::fs::write(&stale, b"half a checkpoint").unwrap();
    let out = run_train(&run, 3, &["--overwrite"]);
    assert_ok(&out, "--overwrite");
    assert!(!stale.exists(), "the stale temp file is removed");
    assert!(text(&out.stderr).contains("temporary file of a run that was killed"));
    let iterations: Vec<String> = std::fs::read_dir(run.join("point_cloud"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(iterations, vec!["iteration_3".to_string()], "only the new run's PLY is left");

    // eval and mesh say which PLY they read.
    let out = vksplat(&["eval", r, &lego(), "--downscale", "8"]);
    assert_ok(&out, "eval");
    let want = format!("scene: {}", ply_of(&run, 3).display());
    assert!(text(&out.stdout).contains(&want), "{}", text(&out.stdout));

    // No output over an input: mesh -o the scene PLY, render -o the scene, and the checks come
    // before any work (a missing output folder, a file as the training folder).
    let ply3 = ply_of(&run, 3);
    let p3 = ply3.to_str().unwrap();
    let before = std::fs::read(&ply3).unwrap();
    let out = vksplat(&["mesh", p3, &lego(), "-o", p3, "--downscale", "8"]);
    assert_clean_error(&out, "replace its own input", "mesh -o the scene");
    assert_eq!(std::fs::read(&ply3).unwrap(), before);
    let missing = dir.join("no/such/folder/mesh.ply");
    let out = vksplat(&["mesh", r, &lego(), "-o", missing.to_str().unwrap(), "--downscale", "8"]);
    assert_clean_error(&out, "no/such/folder", "mesh into a missing folder");
    assert!(!text(&out.stderr).contains("rendered view"), "checked before the work");
    let out = vksplat(&["render", &pc_short(), "-o", dir.join("nope/x.png").to_str().unwrap()]);
    assert_clean_error(&out, "create it first", "render into a missing folder");
    let file = dir.join("a-file");
    std::fs::write(&file, b"x").unwrap();
    let out = run_train(&file, 2, &[]);
    assert_clean_error(&out, "not a folder", "train -o a file");
    assert!(!text(&out.stderr).contains("File exists"));
    let _ = std::fs::remove_dir_all(&dir);
}

/// A training run on a background thread: its stderr, line by line, into `log`.
struct Training {
    child: Child,
    log: Arc<Mutex<String>>,
}

impl Training {
    fn start(out: &Path, extra: &[&str]) -> Self {
        let args = train_args(out.to_str().unwrap(), "100000", extra);
        let mut child = Command::new(env!("CARGO_BIN_EXE_vksplat"))
            .arg("--validation")
            .args(&args)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let log = Arc::new(Mutex::new(String::new()));
        let (stderr, sink) = (child.stderr.take().unwrap(), log.clone());
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                let mut l = sink.lock().unwrap();
                l.push_str(&line);
                l.push('\n');
            }
        });
        Self { child, log }
    }

    fn wait_for(&self, needle: &str) {
        let start = Instant::now();
        while !self.log.lock().unwrap().contains(needle) {
            assert!(start.elapsed() < Duration::from_secs(300), "no {needle:?} in:\n{}", self.log.lock().unwrap());
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    fn signal(&self, name: &str) {
        let pid = self.child.id().to_string();
        let status = Command::new("kill").args(["-s", name, &pid]).status().unwrap();
        assert!(status.success(), "kill -s {name} {pid}");
    }

    fn finish(mut self) -> (Option<i32>, String) {
        let start = Instant::now();
        let status = loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                break s;
            }
            assert!(start.elapsed() < Duration::from_secs(120), "did not exit:\n{}", self.log.lock().unwrap());
            std::thread::sleep(Duration::from_millis(20));
        };
        std::thread::sleep(Duration::from_millis(100)); // the reader's last lines
        let log = self.log.lock().unwrap().clone();
        (status.code(), log)
    }
}

/// Interrupts a run with `signal` (twice in a row with `twice`: the second lands while it
/// stops and saves); checks the status, the message and the checkpoint; returns its step.
fn interrupt(out: &Path, signal: &str, status: i32, twice: bool) -> u32 {
    let run = Training::start(out, &["--densify-every", "0"]);
    run.wait_for("iteration 1:");
    run.signal(signal);
    if twice {
        std::thread::sleep(Duration::from_millis(10));
        run.signal(signal);
    }
    let (code, log) = run.finish();
    assert_eq!(code, Some(status), "{signal}: exit status\n{log}");
    assert!(log.contains(&format!("interrupted by SIG{signal} at iteration")), "{log}");
    if twice {
        assert!(log.contains("still saving"), "{log}");
    }
    assert!(!log.contains("panicked"), "{log}");
    let ckpt = vksplat::train::Checkpoint::load(out.join("ckpt")).unwrap();
    assert!(ckpt.step >= 1);
    let ply = vksplat::io::load_ply(ply_of(out, ckpt.step)).unwrap();
    assert_eq!(ply.scene, ckpt.scene, "the PLY is the checkpoint's scene");
    ckpt.step
}

#[test]
fn sigterm_saves_a_checkpoint_that_resumes_to_the_uninterrupted_result() {
    let dir = scratch("sigterm");
    let (part, whole) = (dir.join("part"), dir.join("whole"));
    let step = interrupt(&part, "TERM", 143, false);
    let end = step + 2;
    let resumed = run_train(&part, end, &["--densify-every", "0", "--resume", part.join("ckpt").to_str().unwrap()]);
    assert_ok(&resumed, "resume");
    let straight = run_train(&whole, end, &["--densify-every", "0"]);
    assert_ok(&straight, "uninterrupted");
    assert_eq!(
        std::fs::read(ply_of(&part, end)).unwrap(),
        std::fs::read(ply_of(&whole, end)).unwrap(),
        "interrupted at {step} and resumed to {end} differs from the uninterrupted run"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn sigint_twice_and_sighup_save_and_exit_130_and_129() {
    let dir = scratch("sigint");
    interrupt(&dir.join("int"), "INT", 130, true);
    interrupt(&dir.join("hup"), "HUP", 129, false);
    let _ = std::fs::remove_dir_all(&dir);
}

/// `render --orbit 5 | head -1`, `info` and `bench` with stdout closed: all outputs, status 0.
#[test]
fn a_closed_stdout_ends_quietly_after_the_outputs() {
    let dir = scratch("stdout");
    let png = dir.join("o.png");
    let ply = pc_short();
    let runs: [Vec<&str>; 3] = [
        vec!["render", &ply, "-o", png.to_str().unwrap(), "--orbit", "5", "--width", "16", "--height", "12"],
        vec!["info", &ply],
        vec!["bench", "sort", "--n", "1000", "--runs", "1"],
    ];
    for args in &runs {
        let mut child = Command::new(env!("CARGO_BIN_EXE_vksplat"))
            .arg("--validation")
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        drop(child.stdout.take());
        let out = child.wait_with_output().unwrap();
        assert_ok(&out, &format!("{args:?}"));
    }
    for k in 0..5 {
        assert!(dir.join(format!("o_{k:03}.png")).is_file(), "view {k}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// pc_short scaled by `factor` about the origin.
fn scaled_scene(factor: f32) -> vksplat::scene::GaussianScene {
    let mut scene = vksplat::io::load_ply(pc_short()).unwrap().scene;
    for m in &mut scene.means {
        *m = m.map(|v| v * factor);
    }
    for s in &mut scene.log_scales {
        *s = s.map(|v| v + factor.ln());
    }
    scene
}

#[test]
fn tiny_scenes_are_framed_invisible_ones_warn_and_huge_ones_are_named() {
    let dir = scratch("tiny");
    let tiny = dir.join("tiny.ply");
    vksplat::io::save_ply(&tiny, &scaled_scene(0.01), None).unwrap();
    let png = dir.join("tiny.png");
    let out = vksplat(&["render", tiny.to_str().unwrap(), "-o", png.to_str().unwrap(), "--png-alpha", "--width", "32"]);
    assert_ok(&out, "tiny scene");
    assert!(!text(&out.stderr).contains("no Gaussian is visible"), "{}", text(&out.stderr));
    let img = image::open(&png).unwrap().to_rgba8();
    let covered = img.pixels().filter(|p| p.0[3] > 128).count();
    assert!(covered > 20, "a 0.01-scale scene covers only {covered} of {} pixels", img.pixels().len());
    // --distance moves the camera: twice as far, less coverage.
    let far = vksplat::io::load_ply(&tiny).unwrap().scene;
    let (_, r) = far.robust_bounds().unwrap();
    let d = format!("{}", 4.4 * r);
    let out = vksplat(&[
        "render",
        tiny.to_str().unwrap(),
        "-o",
        png.to_str().unwrap(),
        "--png-alpha",
        "--width",
        "32",
        "--distance",
        &d,
    ]);
    assert_ok(&out, "--distance");
    let further = image::open(&png).unwrap().to_rgba8().pixels().filter(|p| p.0[3] > 128).count();
    assert!(further > 0 && further < covered, "{further} vs {covered}");
    // A camera that looks away: the image is the background, and the run says so.
    let cams = dir.join("away.json");
    let away = vksplat::camera::Camera::look_at(
        16,
        12,
        20.0,
        20.0,
        glam::Vec3::new(0.0, 0.0, 50.0),
        glam::Vec3::new(0.0, 0.0, 100.0),
        glam::Vec3::NEG_Y,
    );
    let named = vksplat::io::NamedCamera { id: 0, name: "away".into(), camera: away };
    vksplat::io::save_cameras_json(&cams, &[named]).unwrap();
    // With a UTF-8 byte-order mark, as Windows editors write it.
    let mut bom = b"\xEF\xBB\xBF".to_vec();
    bom.extend(std::fs::read(&cams).unwrap());
    std::fs::write(&cams, bom).unwrap();
    let out =
        vksplat(&["render", tiny.to_str().unwrap(), "-o", png.to_str().unwrap(), "--camera", cams.to_str().unwrap()]);
    assert_ok(&out, "camera looking away (with a BOM in cameras.json)");
    assert!(text(&out.stderr).contains("warning") && text(&out.stderr).contains("no Gaussian is visible"));
    // Positions at 1e38: an error naming the file and the cause.
    let huge = dir.join("huge.ply");
    vksplat::io::save_ply(&huge, &scaled_scene(1e37), None).unwrap();
    let out = vksplat(&["render", huge.to_str().unwrap(), "-o", png.to_str().unwrap()]);
    assert_clean_error(&out, "too large", "1e38 positions");
    assert!(text(&out.stderr).contains("huge.ply"));
    let _ = std::fs::remove_dir_all(&dir);
}

/// A 3-view transforms.json dataset of 48×32 images (`ext` png or jpg) in `dir`, `cx` for the
/// principal point.
fn small_dataset(dir: &Path, ext: &str, cx: f64) {
    let mut frames = Vec::new();
    for k in 0..3 {
        let img = image::RgbImage::from_fn(48, 32, |x, y| image::Rgb([(x * 5) as u8, (y * 7) as u8, (k * 60) as u8]));
        img.save(dir.join(format!("v{k}.{ext}"))).unwrap();
        let x = k as f64 * 0.3;
        frames.push(serde_json::json!({
            "file_path": format!("v{k}.{ext}"),
            "transform_matrix": [[1, 0, 0, x], [0, 1, 0, 0], [0, 0, 1, 3], [0, 0, 0, 1]],
        }));
    }
    let json =
        serde_json::json!({ "fl_x": 40.0, "fl_y": 40.0, "cx": cx, "cy": 16.0, "w": 48, "h": 32, "frames": frames });
    std::fs::write(dir.join("transforms.json"), json.to_string()).unwrap();
}

#[test]
fn truncated_images_and_impossible_cameras_are_errors_naming_the_file() {
    for ext in ["jpg", "png"] {
        let dir = scratch(&format!("truncated-{ext}"));
        small_dataset(&dir, ext, 24.0);
        let image = dir.join(format!("v1.{ext}"));
        let bytes = std::fs::read(&image).unwrap();
        std::fs::write(&image, &bytes[..bytes.len() * 2 / 3]).unwrap();
        let out_dir = dir.join("out");
        let args = ["train", dir.to_str().unwrap(), "-o", out_dir.to_str().unwrap(), "--iters", "1"];
        let out = vksplat(&args);
        assert_clean_error(&out, &format!("truncated {}", ext.replace("jpg", "JPEG").replace("png", "PNG")), ext);
        assert!(text(&out.stderr).contains(image.to_str().unwrap()), "{}", text(&out.stderr));
        assert!(!out_dir.exists(), "nothing is written");
        // The whole file again: the dataset loads; a principal point far outside does not.
        std::fs::write(&image, &bytes).unwrap();
        small_dataset(&dir, ext, 5000.0);
        let out = vksplat(&args);
        assert_clean_error(&out, "principal point", "cx = 5000");
        assert!(text(&out.stderr).contains("transforms.json"));
        let _ = std::fs::remove_dir_all(&dir);
    }
}

/// A checkpoint for the lego subset at downscale 8 (10 Gaussians), from the library.
fn lego_checkpoint(step: u32, order: serde_json::Value) -> vksplat::train::Checkpoint {
    let opts = vksplat::dataset::DatasetOptions { downscale: 8, ..Default::default() };
    let dataset = vksplat::dataset::load_dataset(lego(), &opts).unwrap();
    let n = 10;
    let scene = vksplat::scene::GaussianScene {
        means: (0..n).map(|i| [i as f32 * 0.1, 0.0, 0.0]).collect(),
        log_scales: vec![[-3.0; 3]; n],
        quats: vec![[1.0, 0.0, 0.0, 0.0]; n],
        opacity_logits: vec![0.0; n],
        sh_degree: 3,
        sh: vec![0.1; n * 48],
        extra: Vec::new(),
    };
    let zeros = vksplat::scene::GaussianScene {
        means: vec![[0.0; 3]; n],
        log_scales: vec![[0.0; 3]; n],
        quats: vec![[0.0; 4]; n],
        opacity_logits: vec![0.0; n],
        sh: vec![0.0; n * 48],
        ..scene.clone()
    };
    let identity = vksplat::train::dataset_identity(&dataset);
    vksplat::train::Checkpoint {
        step,
        scene,
        exp_avg: zeros.clone(),
        exp_avg_sq: zeros,
        extra: serde_json::json!({ "rng": 7u64, "order": order, "kind": "3dgs", "dataset": identity }),
    }
}

#[test]
fn damaged_and_mismatched_checkpoints_are_refused_before_training() {
    let dir = scratch("ckpt");
    let ckpt = dir.join("ckpt");
    let resume = |iters: &str, extra: &[&str]| {
        let out = dir.join("out");
        let _ = std::fs::remove_dir_all(&out);
        let mut args = train_args(out.to_str().unwrap(), iters, &["--resume", ckpt.to_str().unwrap()]);
        args.extend(extra.iter().map(|s| s.to_string()));
        vksplat(&args.iter().map(String::as_str).collect::<Vec<_>>())
    };
    // A flipped bit in the arrays.
    lego_checkpoint(5, serde_json::json!([0, 1])).save(&ckpt).unwrap();
    let mut bytes = std::fs::read(&ckpt).unwrap();
    let at = bytes.len() - 100;
    bytes[at] ^= 0x04;
    std::fs::write(&ckpt, &bytes).unwrap();
    assert_clean_error(&resume("10", &[]), "checksum", "bit flip");
    // NaN in the data (a valid checksum): named as such, not blamed on the output PLY.
    let mut nan = lego_checkpoint(5, serde_json::json!([0, 1]));
    nan.scene.means[4][1] = f32::NAN;
    nan.save(&ckpt).unwrap();
    let out = resume("10", &[]);
    assert_clean_error(&out, "non-finite", "NaN in the checkpoint");
    assert!(text(&out.stderr).contains("Gaussian 4") && !text(&out.stderr).contains("point_cloud.ply"));
    // Another downscale (another dataset), a step past --iters, an invalid view order.
    lego_checkpoint(5, serde_json::json!([0, 1])).save(&ckpt).unwrap();
    let mut other = train_args(dir.join("o2").to_str().unwrap(), "10", &["--resume", ckpt.to_str().unwrap()]);
    other[7] = "4".into(); // --downscale 4
    assert_eq!(other[6], "--downscale");
    let out = vksplat(&other.iter().map(String::as_str).collect::<Vec<_>>());
    assert_clean_error(&out, "another dataset", "other downscale");
    assert_clean_error(&resume("3", &[]), "past --iters 3", "step above --iters");
    lego_checkpoint(5, serde_json::json!([0, 99])).save(&ckpt).unwrap();
    assert_clean_error(&resume("10", &[]), "view order", "order index out of range");
    lego_checkpoint(5, serde_json::json!([1, 1])).save(&ckpt).unwrap();
    assert_clean_error(&resume("10", &[]), "twice", "repeated view");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn out_of_range_options_and_misleading_inputs_are_clear_errors() {
    let dir = scratch("options");
    let (out, png) = (dir.join("run"), dir.join("x.png"));
    let (o, p) = (out.to_str().unwrap(), png.to_str().unwrap());
    let surfels = dir.join("surfels.ply");
    let scene = vksplat::io::load_ply_as(pc_short(), vksplat::scene::SplatKind::Surfel2d, true).unwrap().scene;
    vksplat::io::save_surfel_ply(&surfels, &scene, None).unwrap();
    let cams = dir.join("cams.json");
    let cam = vksplat::io::NamedCamera { id: 0, name: "c".into(), camera: scene.orbit_camera(8, 8, 0.0, 0.0) };
    vksplat::io::save_cameras_json(&cams, &[cam]).unwrap();
    let (lego, ply, s, c) = (lego(), pc_short(), surfels.to_str().unwrap(), cams.to_str().unwrap());
    let base = ["train", lego.as_str(), "-o", o, "--iters", "2"];
    let train = |extra: &[&'static str]| [&base[..], extra].concat();
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (train(&["--downscale", "3"]), "must be one of 1, 2, 4, 8"),
        (train(&["--downscale", "16"]), "must be one of 1, 2, 4, 8"),
        (train(&["--downscale", "1000"]), "must be one of 1, 2, 4, 8"),
        (train(&["--downscale", "8", "--init-points", "100000000"]), "--max-gaussians"),
        (train(&["--downscale", "8", "--max-gaussians", "0"]), "--max-gaussians"),
        (train(&["--downscale", "8", "--sh-degree", "4"]), "--sh-degree"),
        (train(&["--downscale", "8", "--opacity-reg", "0.1"]), "needs --strategy mcmc"),
        (train(&["--downscale", "8", "--strategy", "mcmc", "--scale-reg=-1"]), "--scale-reg"),
        (vec!["render", &ply, "-o", p, "--background", "2,2,2"], "[0, 1]"),
        (vec!["render", &ply, "-o", p, "--camera", c, "--azimuth", "10"], "--azimuth"),
        (vec!["render", &ply, "-o", p, "--elevation", "120"], "--elevation"),
        (vec!["render", &ply, "-o", p, "--distance", "-1"], "--distance"),
        (vec!["render", &ply, "-o", p, "--width", "100000"], "--width"),
        (vec!["render", s, "-o", p, "--from-3dgs"], "already a 2DGS"),
        (vec!["mesh", &ply, &lego, "-o", "m.ply", "--max-voxels", "18446744073709551615"], "--max-voxels"),
        (vec!["mesh", &ply, &lego, "-o", "m.ply", "--downscale", "0"], "must be one of 1, 2, 4, 8"),
        (vec!["eval", "/nonexistent.ply", &lego], "/nonexistent.ply"),
        (vec!["eval", dir.to_str().unwrap(), &lego], "neither a PLY file nor a training output folder"),
        (vec!["bench", "sort", "--runs", "0"], "--runs"),
    ];
    for (args, needle) in &cases {
        let out = vksplat(args);
        assert_clean_error(&out, needle, &format!("{args:?}"));
        assert!(!text(&out.stderr).contains("/nonexistent.ply/point_cloud"), "{}", text(&out.stderr));
    }
    assert!(!out.exists() && !png.exists(), "no case wrote anything");
    // --densify-every 0 means never (it used to mean every iteration).
    let never = vksplat::train::TrainConfig { densify_every: 0, densify_from: 0, ..Default::default() };
    assert!((1..20_000).all(|i| !never.densifies_at(i)));
    let every = vksplat::train::TrainConfig { densify_every: 1, densify_from: 0, ..Default::default() };
    assert!(every.densifies_at(1));
    let _ = std::fs::remove_dir_all(&dir);
}

/// A PLY read from a pipe (`/dev/stdin`), which has no length to check the header against.
#[test]
fn a_ply_from_a_pipe_loads() {
    let bytes = std::fs::read(pc_short()).unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_vksplat"))
        .args(["info", "/dev/stdin"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdin = child.stdin.take().unwrap();
    let writer = std::thread::spawn(move || {
        let _ = stdin.write_all(&bytes);
    });
    let out = child.wait_with_output().unwrap();
    writer.join().unwrap();
    assert_ok(&out, "info /dev/stdin");
    assert!(text(&out.stdout).contains("gaussians: 100"), "{}", text(&out.stdout));
}
