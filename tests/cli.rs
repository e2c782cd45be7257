//! `vksplat` end to end: `render` on a real PLY writes a readable EXR with all channels and a
//! PNG, `train --profile` reports; bad arguments are clear errors with exit status 1 (never a panic).

use std::path::{Path, PathBuf};
use std::process::Command;

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data");

fn vksplat(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_vksplat")).arg("--validation").args(args).output().expect("run vksplat")
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("vksplat-cli-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

#[test]
fn render_writes_exr_and_png() {
    let ply = Path::new(DATA).join("3dgs-ply-pc-short-truncated/pc_short.ply");
    let exr = tmp("pc.exr");
    let out =
        vksplat(&["render", ply.to_str().unwrap(), "-o", exr.to_str().unwrap(), "--width", "40", "--height", "30"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let img = vksplat::io::load_exr(&exr).unwrap();
    assert_eq!((img.width, img.height), (40, 30));
    for c in ["R", "G", "B", "A", "Z", "Zmed"] {
        assert!(img.channel(c).is_some_and(|v| v.iter().all(|x| x.is_finite())), "channel {c}");
    }
    let png = tmp("pc.png");
    let out = vksplat(&["render", ply.to_str().unwrap(), "-o", png.to_str().unwrap(), "--background", "1,1,1"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(std::fs::read(&png).unwrap().starts_with(b"\x89PNG"));
}

#[test]
fn render_errors_are_clear() {
    let ply = Path::new(DATA).join("3dgs-ply-pc-short-truncated/pc_short.ply");
    let ply = ply.to_str().unwrap();
    let o = tmp("bad.png");
    let o = o.to_str().unwrap();
    for (args, needle) in [
        (vec!["render", "/nonexistent/scene.ply", "-o", o], "/nonexistent/scene.ply"),
        (vec!["render", ply, "-o", "out.jpg"], ".exr or .png"),
        (vec!["render", ply, "-o", o, "--background", "1,x,1"], "--background"),
        (vec!["render", ply, "-o", o, "--sh-degree", "4"], "--sh-degree"),
        (vec!["render", ply, "-o", o, "--cameras", "/nonexistent/cameras.json"], "cameras.json"),
    ] {
        let out = vksplat(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
        assert!(err.contains("error:") && err.contains(needle), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
}

#[test]
fn render_orbit_views_and_camera_flags() {
    let ply = Path::new(DATA).join("3dgs-ply-pc-short-truncated/pc_short.ply");
    let ply = ply.to_str().unwrap();
    // --orbit 3 writes out_000.exr .. out_002.exr, the views differ.
    let out_path = tmp("orbit.exr");
    let out =
        vksplat(&["render", ply, "-o", out_path.to_str().unwrap(), "--orbit", "3", "--width", "24", "--height", "16"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(!out_path.exists(), "with --orbit 3 the -o path itself is not written");
    let views: Vec<_> = (0..3).map(|k| vksplat::io::load_exr(tmp(&format!("orbit_{k:03}.exr"))).unwrap()).collect();
    assert!(views.iter().all(|v| (v.width, v.height) == (24, 16)));
    assert_ne!(views[0].channel("R"), views[1].channel("R"));
    // --orbit 1 writes exactly the -o path.
    let one = tmp("one.png");
    let out = vksplat(&["render", ply, "-o", one.to_str().unwrap(), "--orbit", "1", "--width", "8", "--height", "8"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(one.exists() && !tmp("one_000.png").exists());
    // --camera / --camera-index and the old spellings --cameras / --view agree.
    let cams = tmp("cams.json");
    let scene = vksplat::io::load_ply(Path::new(ply)).unwrap().scene;
    let named = |k: usize| vksplat::io::NamedCamera {
        id: k as u64,
        name: format!("v{k}"),
        camera: scene.orbit_camera(20, 12, 40.0 * k as f32, 10.0),
    };
    vksplat::io::save_cameras_json(&cams, &[named(0), named(1)]).unwrap();
    let (a, b) = (tmp("cam_a.exr"), tmp("cam_b.exr"));
    let cams = cams.to_str().unwrap();
    let out = vksplat(&["render", ply, "-o", a.to_str().unwrap(), "--camera", cams, "--camera-index", "1"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let out = vksplat(&["render", ply, "-o", b.to_str().unwrap(), "--cameras", cams, "--view", "1"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let (a, b) = (vksplat::io::load_exr(&a).unwrap(), vksplat::io::load_exr(&b).unwrap());
    assert_eq!((a.width, a.height), (20, 12));
    assert_eq!(a.channels, b.channels);
    // Bad combinations are errors, not panics.
    for (args, needle) in [
        (vec!["render", ply, "-o", "x.exr", "--camera", cams, "--orbit", "2"], "--orbit"),
        (vec!["render", ply, "-o", "x.exr", "--orbit", "0"], "--orbit"),
        (vec!["render", ply, "-o", "x.exr", "--camera", cams, "--camera-index", "2"], "--camera-index"),
    ] {
        let out = vksplat(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && err.contains("error") && err.contains(needle), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
}

#[test]
fn png_rgb_and_rgba() {
    let ply = Path::new(DATA).join("3dgs-ply-pc-short-truncated/pc_short.ply");
    let ply = ply.to_str().unwrap();
    let (rgb, rgba) = (tmp("plain.png"), tmp("alpha.png"));
    for (path, extra) in [(&rgb, None), (&rgba, Some("--png-alpha"))] {
        let mut args = vec!["render", ply, "-o", path.to_str().unwrap(), "--width", "16", "--height", "12"];
        args.extend(extra);
        let out = vksplat(&args);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    }
    let (rgb, rgba) = (image_of(&rgb), image_of(&rgba));
    assert_eq!(rgb.color(), image::ColorType::Rgb8);
    assert_eq!(rgba.color(), image::ColorType::Rgba8);
    let (rgb, rgba) = (rgb.to_rgb8(), rgba.to_rgba8());
    assert!(rgb.pixels().zip(rgba.pixels()).all(|(a, b)| a.0 == [b.0[0], b.0[1], b.0[2]]));
    assert!(rgba.pixels().any(|p| p.0[3] > 0), "some pixel has coverage");
}

fn image_of(path: &Path) -> image::DynamicImage {
    image::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn info_prints_scene_and_device() {
    let ply = Path::new(DATA).join("3dgs-ply-donut-sh0/donut_fused.ply");
    let out = vksplat(&["info", ply.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let scene = vksplat::io::load_ply(&ply).unwrap().scene;
    assert!(text.contains(&format!("gaussians: {}", scene.len())), "{text}");
    assert!(text.contains("sh degree: 0") && text.contains("bounds: min ["), "{text}");
    let device = vksplat(&["info"]);
    assert!(device.status.success());
    let device = String::from_utf8_lossy(&device.stdout);
    assert!(!device.is_empty() && text.contains(device.lines().next().unwrap()), "{text}\n---\n{device}");
    let bad = vksplat(&["info", "/nonexistent/x.ply"]);
    assert_eq!(bad.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("/nonexistent/x.ply"));
}

/// `vksplat train --profile` prints per-pass GPU times and the memory per Gaussian; mask and
/// schedule mistakes are clear errors.
#[test]
fn train_profile_and_bad_training_flags() {
    let lego = format!("{DATA}/nerf-synthetic-lego-subset");
    let out = tmp("train-profile");
    let out_s = out.to_str().unwrap();
    let base = ["train", lego.as_str(), "-o", out_s, "--downscale", "8", "--iters", "3", "--init-points", "300"];
    let run = vksplat(&[&base[..], &["--profile", "--alpha-mask"]].concat());
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(run.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&run.stderr));
    for want in ["GPU time per iteration", "forward: blend", "backward: blend_backward", "adam", "B/Gaussian"] {
        assert!(stdout.contains(want), "{want:?} missing from:\n{stdout}");
    }
    assert!(out.join("eval/iteration_3").read_dir().unwrap().count() > 0, "eval side-by-side PNGs");
    for (flags, want) in [
        (&["--masks", "/no/such/mask/folder"][..], "mask folder"),
        (&["--lambda-dssim", "2"][..], "lambda-dssim"),
        (&["--sh-increase-every", "0"][..], "sh-increase-every"),
        (&["--max-screen-size=-3"][..], "max-screen-size"),
    ] {
        let r = vksplat(&[&base[..], flags].concat());
        let stderr = String::from_utf8_lossy(&r.stderr);
        assert_eq!(r.status.code(), Some(1), "{flags:?}: {stderr}");
        assert!(stderr.contains("error:") && stderr.contains(want), "{flags:?}: {stderr}");
        assert!(!stderr.contains("panicked"), "{stderr}");
    }
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn render_2dgs_mode_writes_normal_and_distortion_channels() {
    let ply = Path::new(DATA).join("3dgs-ply-pc-short-truncated/pc_short.ply");
    let ply = ply.to_str().unwrap();
    let exr = tmp("pc_2dgs.exr");
    let size = ["--width", "40", "--height", "30"];
    // A 3DGS PLY in 2DGS mode needs the explicit conversion.
    let out = vksplat(&[&["render", ply, "-o", exr.to_str().unwrap(), "--mode", "2dgs"][..], &size].concat());
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("--from-3dgs") && !err.contains("panicked"), "{err}");
    let out =
        vksplat(&[&["render", ply, "-o", exr.to_str().unwrap(), "--mode", "3dgs", "--from-3dgs"][..], &size].concat());
    assert_eq!(out.status.code(), Some(1), "--from-3dgs with --mode 3dgs");
    assert!(String::from_utf8_lossy(&out.stderr).contains("--from-3dgs"));
    // --from-3dgs alone implies 2DGS; the same image as with --mode 2dgs.
    let out = vksplat(&[&["render", ply, "-o", exr.to_str().unwrap(), "--from-3dgs"][..], &size].concat());
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let implied = vksplat::io::load_exr(&exr).unwrap();
    let out =
        vksplat(&[&["render", ply, "-o", exr.to_str().unwrap(), "--mode", "2dgs", "--from-3dgs"][..], &size].concat());
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let img = vksplat::io::load_exr(&exr).unwrap();
    for c in ["R", "G", "B", "A", "Z", "Zmed", "N.x", "N.y", "N.z", "distortion"] {
        assert!(img.channel(c).is_some_and(|v| v.iter().all(|x| x.is_finite())), "channel {c}");
        assert_eq!(img.channel(c), implied.channel(c), "channel {c}: --from-3dgs alone vs with --mode 2dgs");
    }
    // The converted scene saved as a 2DGS PLY renders in 2DGS mode without the flag, and
    // without --mode at all (the file's kind), the same image; `info` names its kind; the 3DGS
    // mode refuses it.
    let scene = vksplat::io::load_ply_as(ply, vksplat::scene::SplatKind::Surfel2d, true).unwrap().scene;
    let surfels = tmp("pc_surfels.ply");
    vksplat::io::save_surfel_ply(&surfels, &scene, None).unwrap();
    let s = surfels.to_str().unwrap();
    let out = vksplat(&[&["render", s, "-o", exr.to_str().unwrap(), "--mode", "2dgs"][..], &size].concat());
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let explicit = vksplat::io::load_exr(&exr).unwrap();
    let out = vksplat(&[&["render", s, "-o", exr.to_str().unwrap()][..], &size].concat());
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stdout).contains("surfels"), "{}", String::from_utf8_lossy(&out.stdout));
    assert_eq!(vksplat::io::load_exr(&exr).unwrap().channel("N.x"), explicit.channel("N.x"), "detected kind");
    let out = vksplat(&[&["render", s, "-o", exr.to_str().unwrap(), "--mode", "3dgs"][..], &size].concat());
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--mode 2dgs"));
    let out = vksplat(&["info", s]);
    assert!(out.status.success());
    assert!(String::from_utf8_lossy(&out.stdout).contains("kind: 2dgs"), "{}", String::from_utf8_lossy(&out.stdout));
    let out = vksplat(&["info", ply]);
    assert!(String::from_utf8_lossy(&out.stdout).contains("kind: 3dgs"));
}

/// A copy of pc_short.ply with a `features` attribute of `c` channels (feat_0 .. feat_{c-1}).
fn ply_with_features(c: u32) -> PathBuf {
    let ply = Path::new(DATA).join("3dgs-ply-pc-short-truncated/pc_short.ply");
    let mut scene = vksplat::io::load_ply(&ply).unwrap().scene;
    let n = scene.len();
    let values = (0..n * c as usize).map(|i| ((i % 97) as f32 / 97.0) - 0.3 * (i % c as usize) as f32).collect();
    scene.add_attribute(vksplat::attributes::AttributeSpec::features(c), values).unwrap();
    let path = tmp(&format!("pc_feat{c}.ply"));
    vksplat::io::save_ply(&path, &scene, None).unwrap();
    path
}

/// `render --features`: EXR channels feat.N beside the colour ones, the (C, H, W) .npy and the
/// PCA PNG, numbered per orbit view; the errors name what is wrong before any work.
#[test]
fn render_features_writes_exr_channels_npy_and_pca_png() {
    let ply = ply_with_features(5);
    let ply = ply.to_str().unwrap();
    let size = ["--width", "24", "--height", "16"];
    let (exr, npy, png) = (tmp("feat.exr"), tmp("feat.npy"), tmp("feat_pca.png"));
    let out = vksplat(
        &[
            &["render", ply, "-o", exr.to_str().unwrap(), "--features"][..],
            &["--features-npy", npy.to_str().unwrap(), "--features-png", png.to_str().unwrap()],
            &size,
        ]
        .concat(),
    );
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let img = vksplat::io::load_exr(&exr).unwrap();
    let map = vksplat::io::load_feature_npy(&npy).unwrap();
    assert_eq!((map.channels, map.height, map.width), (5, 16, 24));
    for c in ["R", "G", "B", "A", "Z", "Zmed"] {
        assert!(img.channel(c).is_some(), "channel {c}");
    }
    for c in 0..5 {
        let plane = img.channel(&format!("feat.{c}")).unwrap_or_else(|| panic!("feat.{c}"));
        assert_eq!(plane, map.channel(c), "EXR feat.{c} = the .npy's channel {c}");
    }
    assert!(img.channel("feat.5").is_none());
    assert!(map.data.iter().any(|v| *v != 0.0));
    assert_eq!(image_of(&png).to_rgb8().dimensions(), (24, 16));
    // Without --features the EXR has no feat channels; --features-npy alone implies them.
    let plain = tmp("plain_feat.exr");
    let out = vksplat(&[&["render", ply, "-o", plain.to_str().unwrap()][..], &size].concat());
    assert!(out.status.success());
    assert!(vksplat::io::load_exr(&plain).unwrap().channel("feat.0").is_none());
    // --orbit 3 with a .png colour output: numbered .npy and PCA files per view.
    let (opng, onpy, opca) = (tmp("forbit.png"), tmp("forbit.npy"), tmp("forbit_pca.png"));
    let out = vksplat(
        &[
            &["render", ply, "-o", opng.to_str().unwrap(), "--orbit", "3"][..],
            &["--features-npy", onpy.to_str().unwrap(), "--features-png", opca.to_str().unwrap()],
            &size,
        ]
        .concat(),
    );
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(!onpy.exists() && !opca.exists());
    let maps: Vec<_> =
        (0..3).map(|k| vksplat::io::load_feature_npy(tmp(&format!("forbit_{k:03}.npy"))).unwrap()).collect();
    assert!((0..3).all(|k| tmp(&format!("forbit_pca_{k:03}.png")).is_file()));
    assert_ne!(maps[0].data, maps[1].data, "the views differ");

    let no_features = Path::new(DATA).join("3dgs-ply-pc-short-truncated/pc_short.ply");
    let nf = no_features.to_str().unwrap();
    let e = |n: &str| tmp(n).to_str().unwrap().to_string();
    let (o_exr, o_png, o_npy) = (e("ferr.exr"), e("ferr.png"), e("ferr.npy"));
    for (args, needle) in [
        (vec!["render", nf, "-o", o_exr.as_str(), "--features"], "pc_short.ply: has no features"),
        (vec!["render", ply, "-o", o_png.as_str(), "--features"], "--features-npy"),
        (vec!["render", ply, "-o", o_exr.as_str(), "--features-npy", o_png.as_str()], "must end in .npy"),
        (vec!["render", ply, "-o", o_exr.as_str(), "--features-png", o_npy.as_str()], "must end in .png"),
        (vec!["render", ply, "-o", o_png.as_str(), "--features-png", o_png.as_str()], "--features-png"),
        (vec!["render", ply, "-o", o_exr.as_str(), "--features-npy", "/no/such/dir/f.npy"], "/no/such/dir"),
        (vec!["render", ply, "-o", o_exr.as_str(), "--features-npy", ply], "must end in .npy"),
    ] {
        let out = vksplat(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
        assert!(err.contains("error:") && err.contains(needle), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
    assert!(!Path::new(&o_exr).exists() && !Path::new(&o_png).exists() && !Path::new(&o_npy).exists());
}

/// `train --features DIR --feature-decoder C`: the run writes feat_* and the decoder, prints
/// the feature loss; a missing or mis-shaped file is an error naming it before the output
/// folder is touched.
#[test]
fn train_features_cli_writes_the_decoder_and_checks_the_folder_first() {
    let lego = format!("{DATA}/nerf-synthetic-lego-subset");
    let opts = vksplat::dataset::DatasetOptions { downscale: 8, ..Default::default() };
    let dataset = vksplat::dataset::load_dataset(&lego, &opts).unwrap();
    let dir = tmp("feature-targets");
    std::fs::create_dir_all(&dir).unwrap();
    let map = vksplat::io::FeatureMap::new(6, 10, 12, (0..720).map(|i| (i % 13) as f32 / 13.0).collect()).unwrap();
    for v in dataset.train_views() {
        vksplat::io::save_feature_npy(vksplat::io::feature_npy_path(&dir, Path::new(&v.name)), &map).unwrap();
    }
    let out = tmp("train-features");
    let _ = std::fs::remove_dir_all(&out);
    let (out_s, dir_s) = (out.to_str().unwrap(), dir.to_str().unwrap());
    let base = ["train", lego.as_str(), "-o", out_s, "--downscale", "8", "--iters", "3", "--init-points", "300"];
    let feat = ["--features", dir_s, "--feature-decoder", "4", "--lambda-feature", "0.5", "--feature-loss", "cosine"];
    let run = vksplat(&[&base[..], &feat].concat());
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(run.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&run.stderr));
    assert!(stdout.contains("feature loss") && stdout.contains("feature_decoder.npy"), "{stdout}");
    let iteration = out.join("point_cloud/iteration_3");
    let decoder = vksplat::train::load_feature_decoder(iteration.join("feature_decoder.npy")).unwrap();
    assert_eq!((decoder.in_channels, decoder.out_channels), (4, 6));
    let scene = vksplat::io::load_ply(iteration.join("point_cloud.ply")).unwrap().scene;
    assert_eq!(scene.extra.iter().find(|a| a.spec.name == "features").map(|a| a.spec.width), Some(4));
    let _ = std::fs::remove_dir_all(&out);

    // A mis-shaped file (other C), a missing one: named, exit 1, no output folder.
    let views: Vec<_> = dataset.train_views().collect();
    let odd = vksplat::io::feature_npy_path(&dir, Path::new(&views[2].name));
    let other = vksplat::io::FeatureMap::new(5, 10, 12, vec![0.0; 600]).unwrap();
    vksplat::io::save_feature_npy(&odd, &other).unwrap();
    let missing = vksplat::io::feature_npy_path(&dir, Path::new(&views[4].name));
    for (setup, culprit, needle) in [(0, &odd, "same C"), (1, &missing, "missing")] {
        if setup == 1 {
            vksplat::io::save_feature_npy(&odd, &map).unwrap();
            std::fs::remove_file(&missing).unwrap();
        }
        let r = vksplat(&[&base[..], &["--features", dir_s]].concat());
        let stderr = String::from_utf8_lossy(&r.stderr);
        let name = culprit.file_name().unwrap().to_string_lossy().into_owned();
        assert_eq!(r.status.code(), Some(1), "{stderr}");
        assert!(stderr.contains("error:") && stderr.contains(&name) && stderr.contains(needle), "{stderr}");
        assert!(!out.exists(), "the output folder was created before the check");
    }
    // Flags that need --features are usage errors.
    let r = vksplat(&[&base[..], &["--feature-decoder", "4"]].concat());
    assert_eq!(r.status.code(), Some(2), "{}", String::from_utf8_lossy(&r.stderr));
    let r = vksplat(&[&base[..], &["--features", "/no/such/features"]].concat());
    assert_eq!(r.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&r.stderr).contains("/no/such/features"));
    let _ = std::fs::remove_dir_all(&dir);
}

/// An 8-bit grey PNG of `ids` (`w × h`).
fn write_grey_png(path: &Path, w: u32, h: u32, ids: &[u8]) {
    let file = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut enc = png::Encoder::new(file, w, h);
    enc.set_depth(png::BitDepth::Eight);
    enc.set_color(png::ColorType::Grayscale);
    enc.write_header().unwrap().write_image_data(ids).unwrap();
}

/// `train --objects DIR --identity-dim D`: the run writes obj_dc_* and classifier.npz, prints
/// the identity loss, and `segment` labels its views; a mask of the wrong size is an error naming it before the output folder
/// is touched; identity options without masks are an error naming the default folder.
#[test]
fn train_objects_cli_writes_the_classifier_and_checks_the_masks_first() {
    let lego = format!("{DATA}/nerf-synthetic-lego-subset");
    let opts = vksplat::dataset::DatasetOptions { downscale: 8, ..Default::default() };
    let dataset = vksplat::dataset::load_dataset(&lego, &opts).unwrap();
    let dir = tmp("object-masks");
    std::fs::create_dir_all(&dir).unwrap();
    // Three vertical bands: ids 0, 1, 2 (K = 3).
    let ids: Vec<u8> = (0..100 * 100).map(|i| ((i % 100) / 34) as u8).collect();
    let views: Vec<_> = dataset.train_views().collect();
    for v in &views {
        write_grey_png(&vksplat::train::identity::object_mask_path(&dir, v), 100, 100, &ids);
    }
    let out = tmp("train-objects");
    let _ = std::fs::remove_dir_all(&out);
    let (out_s, dir_s) = (out.to_str().unwrap(), dir.to_str().unwrap());
    let base = ["train", lego.as_str(), "-o", out_s, "--downscale", "8", "--iters", "3", "--init-points", "300"];
    let run = vksplat(&[&base[..], &["--objects", dir_s, "--identity-dim", "4", "--lambda-identity", "0.5"]].concat());
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(run.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&run.stderr));
    assert!(stdout.contains("identity loss") && stdout.contains("classifier.npz"), "{stdout}");
    assert!(stdout.contains("3 classes"), "{stdout}");
    let iteration = out.join("point_cloud/iteration_3");
    let classifier = vksplat::train::load_classifier(iteration.join("classifier.npz")).unwrap();
    assert_eq!((classifier.in_channels, classifier.out_channels), (4, 3));
    let scene = vksplat::io::load_ply(iteration.join("point_cloud.ply")).unwrap().scene;
    assert_eq!(scene.extra.iter().find(|a| a.spec.name == "identity").map(|a| a.spec.width), Some(4));
    // `segment` the trained scene from its first camera: ids < 3, a colour picture.
    let ply = iteration.join("point_cloud.ply");
    let (ids, vis) = (tmp("segment-ids.png"), tmp("segment-vis.png"));
    let cams = out.join("cameras.json");
    let seg = [
        "segment",
        ply.to_str().unwrap(),
        "--camera",
        cams.to_str().unwrap(),
        "--camera-index",
        "1",
        "-o",
        ids.to_str().unwrap(),
        "--color",
        vis.to_str().unwrap(),
    ];
    let r = vksplat(&seg);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let (w, h, got) = vksplat::train::read_ids_for_test(&ids);
    assert_eq!((w, h), (100, 100));
    assert!(got.iter().all(|&id| id < 3), "ids of a 3-class classifier");
    assert!(vis.is_file());
    // Without the classifier beside the scene: an error naming the file it looked for.
    std::fs::remove_file(iteration.join("classifier.npz")).unwrap();
    let r = vksplat(&seg);
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("classifier.npz") && !stderr.contains("panicked"), "{stderr}");
    for f in [ids, vis] {
        let _ = std::fs::remove_file(f);
    }
    let _ = std::fs::remove_dir_all(&out);

    // A mask of the wrong size: named, exit 1, no output folder.
    let odd = vksplat::train::identity::object_mask_path(&dir, views[3]);
    write_grey_png(&odd, 37, 37, &[0; 37 * 37]);
    let r = vksplat(&[&base[..], &["--objects", dir_s]].concat());
    let stderr = String::from_utf8_lossy(&r.stderr);
    let name = odd.file_name().unwrap().to_string_lossy().into_owned();
    assert_eq!(r.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("error:") && stderr.contains(&name) && stderr.contains("integer multiple"), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(!out.exists(), "the output folder was created before the check");
    // Identity options without --objects: the default folder, which lego does not have.
    let r = vksplat(&[&base[..], &["--identity-dim", "4"]].concat());
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("object_mask"), "{stderr}");
    assert!(!out.exists());
    let _ = std::fs::remove_dir_all(&dir);
}

/// `vksplat adapt` trains on a dataset and writes the refined PLY and adapter.npz, applies a
/// trained adapter to a scene without a dataset (the same result on the same base), refuses to
/// overwrite an adapter.npz, and bad input (no dataset, a garbled npz, a truncated base) is a clear
/// error that writes nothing.
#[test]
fn adapt_trains_writes_and_applies_the_adapter() {
    let lego = format!("{DATA}/nerf-synthetic-lego-subset");
    let out = tmp("adapt-train");
    let applied = tmp("adapt-apply");
    for d in [&out, &applied] {
        let _ = std::fs::remove_dir_all(d);
    }
    // A small base around the origin (where the lego cameras look), SH degree 1.
    let mut scene = vksplat::scene::GaussianScene { sh_degree: 1, ..Default::default() };
    let mut x = 1u32;
    let mut u = move || {
        x = x.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
        (x >> 8) as f32 / (1u32 << 24) as f32 * 2.0 - 1.0
    };
    for _ in 0..500 {
        scene.means.push([u(), u(), u()]);
        scene.log_scales.push([-3.0 + 0.2 * u(); 3]);
        scene.quats.push([1.0, 0.1 * u(), 0.1 * u(), 0.1 * u()]);
        scene.opacity_logits.push(u());
        scene.sh.extend((0..12).map(|_| 0.3 * u()));
    }
    let base_ply = tmp("adapt-base.ply");
    vksplat::io::save_ply(&base_ply, &scene, None).unwrap();
    let base = base_ply.to_string_lossy().into_owned();
    let (out_s, applied_s) = (out.to_str().unwrap(), applied.to_str().unwrap());
    let train = [
        "adapt",
        base.as_str(),
        lego.as_str(),
        "-o",
        out_s,
        "--downscale",
        "8",
        "--iters",
        "4",
        "--hidden",
        "16",
        "--lambda-hf",
        "0.1",
    ];
    let run = vksplat(&[&train[..], &["--deterministic"]].concat());
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(run.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&run.stderr));
    let npz = out.join("adapter.npz");
    let model = vksplat::train::adapt::AdapterModel::load(&npz).unwrap();
    assert_eq!(model.params.dims, vec![38, 16, 14]);
    let refined = vksplat::io::load_ply(out.join("point_cloud/iteration_4/point_cloud.ply")).unwrap().scene;
    let npz_s = npz.to_str().unwrap();
    let run = vksplat(&["adapt", base.as_str(), "-o", applied_s, "--adapter", npz_s]);
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let again = vksplat::io::load_ply(applied.join("point_cloud/iteration_0/point_cloud.ply")).unwrap().scene;
    assert_eq!(again.means, refined.means, "applying the adapter to its base gives the adapted scene");

    let expect_error = |args: &[&str], needle: &str| {
        let r = vksplat(args);
        let stderr = String::from_utf8_lossy(&r.stderr);
        assert_eq!(r.status.code(), Some(1), "{args:?}: {stderr}");
        assert!(stderr.contains("error:") && stderr.contains(needle), "{args:?}: {stderr}");
        assert!(!stderr.contains("panicked"), "{stderr}");
    };
    expect_error(&train, "exists");
    let fresh = tmp("adapt-fresh");
    let fresh_s = fresh.to_str().unwrap();
    expect_error(&["adapt", base.as_str(), "-o", fresh_s], "dataset");
    let garbled = tmp("garbled.npz");
    std::fs::write(&garbled, b"PK\x03\x04 not really").unwrap();
    expect_error(&["adapt", base.as_str(), "-o", fresh_s, "--adapter", garbled.to_str().unwrap()], "garbled.npz");
    // A truncated base (the library refuses non-finite bases too: tests/adapter.rs).
    let bytes = std::fs::read(&base).unwrap();
    let cut = tmp("cut-base.ply");
    std::fs::write(&cut, &bytes[..bytes.len() - 100]).unwrap();
    expect_error(&["adapt", cut.to_str().unwrap(), "-o", fresh_s, "--adapter", npz_s], "cut-base.ply");
    assert!(!fresh.join("adapter.npz").exists(), "nothing written on error");
    for d in [&out, &applied, &fresh] {
        let _ = std::fs::remove_dir_all(d);
    }
}

#[test]
fn avatar_make_dataset_train_and_export() {
    let figure = format!("{DATA}/gltf-rigged-figure/RiggedFigure.gltf");
    let (data, out) = (tmp("avatar-data"), tmp("avatar-out"));
    for d in [&data, &out] {
        let _ = std::fs::remove_dir_all(d);
    }
    let (data_s, out_s) = (data.to_str().unwrap(), out.to_str().unwrap());
    let make = ["avatar", "make-dataset", figure.as_str(), "-o", data_s, "--frames", "12", "--size", "40,32"];
    let made = vksplat(&[&make[..], &["--attribution", "credit line"]].concat());
    assert!(made.status.success(), "{}", String::from_utf8_lossy(&made.stderr));
    assert_eq!(std::fs::read_to_string(data.join("ATTRIBUTION.txt")).unwrap(), "credit line\n");
    assert_eq!(image_of(&data.join("images/0007.png")).width(), 40);
    let again = vksplat(&make);
    assert!(!again.status.success() && String::from_utf8_lossy(&again.stderr).contains("not overwriting"));
    let bad_size = vksplat(&["avatar", "make-dataset", figure.as_str(), "-o", out_s, "--size", "40"]);
    assert!(!bad_size.status.success() && String::from_utf8_lossy(&bad_size.stderr).contains("width,height"));

    let train = ["avatar", "train", data_s, "-o", out_s, "--iters", "30", "--gaussians", "400"];
    let trained = vksplat(&train);
    let stdout = String::from_utf8_lossy(&trained.stdout);
    assert!(trained.status.success(), "{}", String::from_utf8_lossy(&trained.stderr));
    assert!(stdout.contains("held-out views: PSNR") && stdout.contains("novel poses: PSNR"), "{stdout}");
    let desc: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("avatar.json")).unwrap()).unwrap();
    assert_eq!(desc["gaussians"], 400);
    assert!(desc["novel_poses"]["psnr"].as_f64().is_some_and(|p| p > 10.0), "{desc}");
    assert!(out.join("ATTRIBUTION.txt").is_file() && out.join("RiggedFigure.gltf").is_file());
    assert!(std::fs::read_dir(out.join("eval/novel_poses")).unwrap().count() >= 1);
    let again = vksplat(&train);
    assert!(!again.status.success() && String::from_utf8_lossy(&again.stderr).contains("nothing was overwritten"));

    // Render the dataset's cameras in their own poses (a PNG per camera) and all at one time.
    let frames = out.join("frames");
    let cameras = data.join("cameras.json");
    let poses = data.join("poses");
    let (cameras_s, frames_s) = (cameras.to_str().unwrap(), frames.to_str().unwrap());
    let rendered = vksplat(&[
        "avatar",
        "render",
        out_s,
        "--camera",
        cameras_s,
        "--poses",
        poses.to_str().unwrap(),
        "-o",
        frames_s,
    ]);
    assert!(rendered.status.success(), "{}", String::from_utf8_lossy(&rendered.stderr));
    assert_eq!(std::fs::read_dir(&frames).unwrap().count(), 12);
    assert_eq!(image_of(&frames.join("0003.png")).width(), 40);
    let at_time =
        vksplat(&["avatar", "render", out_s, "--camera", cameras_s, "--time", "0.2", "--exr", "-o", frames_s]);
    assert!(at_time.status.success() && frames.join("0003.exr").is_file());
    let neither = vksplat(&["avatar", "render", out_s, "--camera", cameras_s, "-o", frames_s]);
    assert!(!neither.status.success() && String::from_utf8_lossy(&neither.stderr).contains("--poses DIR or --time"));

    let posed = out.join("posed.ply");
    let export = ["avatar", "export", out_s, "--time", "0.6", "-o", posed.to_str().unwrap()];
    let exported = vksplat(&export);
    assert!(exported.status.success(), "{}", String::from_utf8_lossy(&exported.stderr));
    let scene = vksplat::io::load_ply(&posed).unwrap().scene;
    let canonical = vksplat::io::load_ply(out.join("canonical.ply")).unwrap().scene;
    assert_eq!(scene.len(), 400);
    assert_ne!(scene.means, canonical.means, "posing moved nothing");
    let canonical_ply = out.join("canonical.ply");
    let onto_input = ["avatar", "export", out_s, "--time", "0.6", "-o", canonical_ply.to_str().unwrap()];
    assert!(!vksplat(&onto_input).status.success());
    let bad_time = vksplat(&["avatar", "export", out_s, "--time", "NaN", "-o", posed.to_str().unwrap()]);
    assert!(!bad_time.status.success() && String::from_utf8_lossy(&bad_time.stderr).contains("not finite"));

    // With a hexplane decoder: decoder.npz written, read back by render and export (the export
    // carries its residuals: the posed log-scales are not the canonical ones).
    let out2 = tmp("avatar-out-planes");
    let _ = std::fs::remove_dir_all(&out2);
    let out2_s = out2.to_str().unwrap();
    // With a hand part too (its own Gaussians, decoder and loss weight; the figure's hands are
    // the ends of its arms).
    let planes = [
        "--planes",
        "hexplane",
        "--plane-res",
        "8,16",
        "--time-res",
        "4",
        "--mlp-hidden",
        "16",
        "--part",
        "hands=arm_joint_L_3,arm_joint_R_3",
        "--part-gaussians",
        "80",
    ];
    let unknown = vksplat(&["avatar", "train", data_s, "-o", out2_s, "--iters", "5", "--part", "hands=wrist_L"]);
    assert!(!unknown.status.success() && String::from_utf8_lossy(&unknown.stderr).contains("wrist_L"));
    let _ = std::fs::remove_dir_all(&out2);
    let trained = vksplat(
        &[&["avatar", "train", data_s, "-o", out2_s, "--iters", "30", "--gaussians", "400"][..], &planes].concat(),
    );
    assert!(trained.status.success(), "{}", String::from_utf8_lossy(&trained.stderr));
    let desc: serde_json::Value = serde_json::from_slice(&std::fs::read(out2.join("avatar.json")).unwrap()).unwrap();
    assert_eq!(desc["decoder"], "decoder.npz");
    assert!(out2.join("decoder.npz").is_file());
    let first = desc["part"]["first_gaussian"].as_u64().expect("the part's first Gaussian");
    assert!(first > 0 && first + 80 <= desc["gaussians"].as_u64().unwrap(), "{desc}");
    let (_, at) = vksplat::avatar::load_part_decoder(&out2.join("decoder.npz")).unwrap().expect("a part decoder");
    assert_eq!(u64::from(at), first);
    let frames2 = out2.join("frames");
    let rendered =
        vksplat(&["avatar", "render", out2_s, "--camera", cameras_s, "--time", "0.4", "-o", frames2.to_str().unwrap()]);
    assert!(
        rendered.status.success() && frames2.join("0003.png").is_file(),
        "{}",
        String::from_utf8_lossy(&rendered.stderr)
    );
    let posed2 = out2.join("posed.ply");
    let exported = vksplat(&["avatar", "export", out2_s, "--time", "0.6", "-o", posed2.to_str().unwrap()]);
    assert!(exported.status.success(), "{}", String::from_utf8_lossy(&exported.stderr));
    let scene = vksplat::io::load_ply(&posed2).unwrap().scene;
    let canonical = vksplat::io::load_ply(out2.join("canonical.ply")).unwrap().scene;
    assert_ne!(scene.log_scales, canonical.log_scales, "the decoder's residuals are not in the export");
    std::fs::write(out2.join("decoder.npz"), b"garbled").unwrap();
    let broken = vksplat(&["avatar", "export", out2_s, "--time", "0.6", "-o", posed2.to_str().unwrap()]);
    assert!(!broken.status.success() && String::from_utf8_lossy(&broken.stderr).contains("decoder.npz"));
    for d in [&data, &out, &out2] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

/// `avatar train` stopped by SIGINT: exit status 130, the avatar so far and its checkpoint
/// written (no avatar.json), a new run into the folder refused, `--resume` finishing the run.
#[test]
fn avatar_train_interrupted_by_sigint_resumes() {
    use std::io::{BufRead, BufReader};
    use std::process::{Command, Stdio};
    let figure = format!("{DATA}/gltf-rigged-figure/RiggedFigure.gltf");
    let (data, out) = (tmp("avatar-sig-data"), tmp("avatar-sig-out"));
    for d in [&data, &out] {
        let _ = std::fs::remove_dir_all(d);
    }
    let (data_s, out_s) = (data.to_str().unwrap(), out.to_str().unwrap());
    let made = vksplat(&["avatar", "make-dataset", figure.as_str(), "-o", data_s, "--frames", "8", "--size", "24,24"]);
    assert!(made.status.success(), "{}", String::from_utf8_lossy(&made.stderr));
    let mut child = Command::new(env!("CARGO_BIN_EXE_vksplat"))
        .args(["--validation", "avatar", "train", data_s, "-o", out_s, "--iters", "1000000", "--gaussians", "300"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = child.stderr.take().unwrap();
    let mut log = String::new();
    let mut lines = BufReader::new(stderr).lines();
    for line in lines.by_ref() {
        let line = line.unwrap();
        log.push_str(&line);
        log.push('\n');
        if line.contains("avatar 100/") {
            break;
        }
    }
    assert!(log.contains("avatar 100/"), "{log}");
    let status = Command::new("kill").args(["-s", "INT", &child.id().to_string()]).status().unwrap();
    assert!(status.success());
    for line in lines {
        log.push_str(&line.unwrap());
        log.push('\n');
    }
    let code = child.wait().unwrap().code();
    assert_eq!(code, Some(130), "{log}");
    let ckpt = out.join("avatar-ckpt.npz");
    assert!(out.join("canonical.ply").is_file() && ckpt.is_file() && !out.join("avatar.json").exists(), "{log}");
    let at = vksplat::avatar::AvatarCheckpoint::load(&ckpt).unwrap().iteration;
    assert!(at >= 100, "checkpoint at {at}");

    let again = vksplat(&["avatar", "train", data_s, "-o", out_s, "--iters", "10", "--gaussians", "300"]);
    assert!(!again.status.success() && String::from_utf8_lossy(&again.stderr).contains("--resume"));
    let end = (at + 5).to_string();
    let resumed = vksplat(&[
        "avatar",
        "train",
        data_s,
        "-o",
        out_s,
        "--iters",
        &end,
        "--gaussians",
        "300",
        "--resume",
        ckpt.to_str().unwrap(),
    ]);
    assert!(resumed.status.success(), "{}", String::from_utf8_lossy(&resumed.stderr));
    assert!(out.join("avatar.json").is_file());
    assert_eq!(vksplat::avatar::AvatarCheckpoint::load(&ckpt).unwrap().iteration, at + 5);
    for d in [&data, &out] {
        std::fs::remove_dir_all(d).unwrap();
    }
}
