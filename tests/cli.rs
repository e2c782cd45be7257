//! `vksplat render` end to end: the binary on a real PLY writes a readable EXR with all
//! channels and a PNG, and bad arguments are clear errors with exit status 1 (never a panic).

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
