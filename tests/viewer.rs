//! `vksplat view` under Xvfb with lavapipe (X11 surface, swapchain, validation on): the image
//! the window shows equals `vksplat render` of the same camera byte for byte, read back from the
//! swapchain image (`--screenshot`, 3D Gaussians and surfels) and grabbed from the X server
//! (`xwd`); bad arguments and a missing display are errors. Needs `Xvfb` and `xwd` (tools/setup.sh installs them).
#![cfg(feature = "viewer")]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use vksplat::io::{load_scene, save_cameras_json, NamedCamera};

const DONUT: &str = "../shared/data/3dgs-ply-donut-sh0/donut_fused.ply";

/// A private X server for one test, killed on drop.
struct Xvfb {
    child: Child,
    display: String,
}

impl Xvfb {
    fn start() -> Xvfb {
        let first = 100 + std::process::id() % 400;
        for n in first..first + 50 {
            let socket = PathBuf::from(format!("/tmp/.X11-unix/X{n}"));
            if socket.exists() {
                continue;
            }
            let mut child = Command::new("Xvfb")
                .args([&format!(":{n}"), "-screen", "0", "640x480x24", "-nolisten", "tcp"])
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .expect("Xvfb is not installed (run tools/setup.sh: apt-get install xvfb x11-apps)");
            let start = Instant::now();
            while start.elapsed() < Duration::from_secs(20) {
                if socket.exists() {
                    return Xvfb { child, display: format!(":{n}") };
                }
                if child.try_wait().ok().flatten().is_some() {
                    break; // display taken meanwhile: try the next
                }
                std::thread::sleep(Duration::from_millis(50));
            }
            let _ = child.kill();
            let _ = child.wait();
        }
        panic!("could not start Xvfb on any display in {first}..{}", first + 50);
    }
}

impl Drop for Xvfb {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn vksplat(display: Option<&str>) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_vksplat"));
    c.arg("--validation").env_remove("WAYLAND_DISPLAY");
    match display {
        Some(d) => c.env("DISPLAY", d),
        None => c.env_remove("DISPLAY"),
    };
    c
}

/// Runs to completion, killed after two minutes.
fn run_bounded(mut cmd: Command) -> Output {
    let mut child = cmd.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().expect("spawn vksplat");
    let start = Instant::now();
    while child.try_wait().expect("wait").is_none() {
        if start.elapsed() > Duration::from_secs(120) {
            let _ = child.kill();
            let out = child.wait_with_output().expect("output");
            panic!("vksplat did not finish in 120 s: {}", String::from_utf8_lossy(&out.stderr));
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    child.wait_with_output().expect("output")
}

fn ok(out: &Output, what: &str) -> String {
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{what} failed ({:?}):\n{text}", out.status);
    text
}

fn rgb8(path: &Path) -> (u32, u32, Vec<u8>) {
    let img = image::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display())).to_rgb8();
    (img.width(), img.height(), img.into_raw())
}

/// Two cameras.json views of the donut (the second at another size and from another side).
fn write_cameras(dir: &Path) -> PathBuf {
    let scene = load_scene(DONUT).expect("donut").scene;
    let views: Vec<NamedCamera> = [(0, 160, 120, 30.0, 20.0), (1, 144, 96, -70.0, 35.0)]
        .into_iter()
        .map(|(id, w, h, az, el)| NamedCamera {
            id,
            name: format!("view{id}"),
            camera: scene.framed_orbit_camera(w, h, az, el, None).expect("orbit"),
        })
        .collect();
    let path = dir.join("cameras.json");
    save_cameras_json(&path, &views).expect("cameras.json");
    path
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("vksplat-viewer-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

fn assert_same_image(shot: &Path, reference: &Path, what: &str) {
    let (a, b) = (rgb8(shot), rgb8(reference));
    assert_eq!((a.0, a.1), (b.0, b.1), "{what}: size");
    let differ = a.2.iter().zip(&b.2).filter(|(x, y)| x != y).count();
    let max = a.2.iter().zip(&b.2).map(|(x, y)| x.abs_diff(*y)).max().unwrap_or(0);
    assert_eq!(differ, 0, "{what}: {differ} of {} bytes differ (max {max})", a.2.len());
    assert!(b.2.iter().any(|&v| v > 0), "{what}: the reference is black, the test would prove nothing");
}

#[test]
fn screenshot_of_the_window_equals_render() {
    let x = Xvfb::start();
    let dir = temp_dir("screenshot");
    let cameras = write_cameras(&dir);
    // A cameras.json view at its own size, then the same view in a window of another size (the
    // intrinsics rescaled as `render --width --height` does), the orbit view, and the scene as
    // 2DGS surfels.
    let cases: [(&str, Vec<String>, Vec<String>); 4] = [
        (
            "view 1",
            vec!["--cameras".into(), cameras.display().to_string(), "--view".into(), "1".into()],
            vec!["--camera".into(), cameras.display().to_string(), "--camera-index".into(), "1".into()],
        ),
        (
            "view 0 at 131x77",
            ["--cameras", &cameras.display().to_string(), "--view", "0", "--width", "131", "--height", "77"]
                .map(String::from)
                .to_vec(),
            ["--camera", &cameras.display().to_string(), "--camera-index", "0", "--width", "131", "--height", "77"]
                .map(String::from)
                .to_vec(),
        ),
        (
            "orbit",
            ["--width", "120", "--height", "90", "--azimuth", "200", "--background", "0.2,0.3,1"]
                .map(String::from)
                .to_vec(),
            ["--width", "120", "--height", "90", "--azimuth", "200", "--background", "0.2,0.3,1"]
                .map(String::from)
                .to_vec(),
        ),
        (
            "surfels",
            ["--from-3dgs", "--width", "96", "--height", "64"].map(String::from).to_vec(),
            ["--from-3dgs", "--width", "96", "--height", "64"].map(String::from).to_vec(),
        ),
    ];
    for (what, view_args, render_args) in cases {
        let shot = dir.join("shot.png");
        let reference = dir.join("render.png");
        let mut view = vksplat(Some(&x.display));
        view.args(["view", DONUT, "--frames", "3", "--screenshot"]).arg(&shot).args(&view_args);
        let text = ok(&run_bounded(view), &format!("view ({what})"));
        assert!(text.contains("viewed 3 frames"), "{what}: {text}");
        let mut render = vksplat(None);
        render.args(["render", DONUT, "-o"]).arg(&reference).args(&render_args);
        ok(&run_bounded(render), &format!("render ({what})"));
        assert_same_image(&shot, &reference, what);
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// An XWD dump (`xwd -root`): 32-bit ZPixmap pixels as 8-bit RGB rows.
fn parse_xwd(bytes: &[u8]) -> (u32, u32, Vec<u8>) {
    let field = |i: usize| u32::from_be_bytes(bytes[4 * i..4 * i + 4].try_into().expect("header"));
    let (header_size, format, width, height) = (field(0) as usize, field(2), field(4), field(5));
    let (byte_order, bpp, bytes_per_line) = (field(7), field(11), field(12) as usize);
    let (red, green, blue, ncolors) = (field(14), field(15), field(16), field(19) as usize);
    assert_eq!((format, bpp), (2, 32), "expected a 32-bit ZPixmap dump");
    let start = header_size + 12 * ncolors;
    let channel = |p: u32, mask: u32| ((p & mask) >> mask.trailing_zeros()) as u8;
    let mut rgb = Vec::with_capacity((width * height * 3) as usize);
    for y in 0..height as usize {
        for x in 0..width as usize {
            let o = start + y * bytes_per_line + 4 * x;
            let raw: [u8; 4] = bytes[o..o + 4].try_into().expect("pixel");
            let p = if byte_order == 0 { u32::from_le_bytes(raw) } else { u32::from_be_bytes(raw) };
            rgb.extend([channel(p, red), channel(p, green), channel(p, blue)]);
        }
    }
    (width, height, rgb)
}

/// Where `small` appears in `big` (both RGB8), if anywhere.
fn find(big: &(u32, u32, Vec<u8>), small: &(u32, u32, Vec<u8>)) -> Option<(u32, u32)> {
    let (bw, bh, b) = big;
    let (sw, sh, s) = small;
    let row = |img: &[u8], w: u32, x: u32, y: u32, n: u32| {
        let o = 3 * (y * w + x) as usize;
        img[o..o + 3 * n as usize].to_vec()
    };
    for oy in 0..=bh.checked_sub(*sh)? {
        for ox in 0..=bw.checked_sub(*sw)? {
            if (0..*sh).all(|y| row(b, *bw, ox, oy + y, *sw) == row(s, *sw, 0, y, *sw)) {
                return Some((ox, oy));
            }
        }
    }
    None
}

#[test]
fn the_x_server_shows_the_rendered_image() {
    let x = Xvfb::start();
    let dir = temp_dir("xwd");
    let cameras = write_cameras(&dir);
    let reference = dir.join("render.png");
    let mut render = vksplat(None);
    render.args(["render", DONUT, "-o"]).arg(&reference).arg("--camera").arg(&cameras).args(["--camera-index", "1"]);
    ok(&run_bounded(render), "render");
    let want = rgb8(&reference);
    assert!(want.2.iter().any(|&v| v > 0), "the reference is black, the test would prove nothing");
    // The viewer keeps drawing the same view; grab the screen until the window shows it.
    let mut view = vksplat(Some(&x.display));
    view.args(["view", DONUT, "--frames", "100000", "--cameras"]).arg(&cameras).args(["--view", "1"]);
    let mut child = view.stdout(Stdio::null()).stderr(Stdio::piped()).spawn().expect("spawn view");
    let start = Instant::now();
    let mut found = None;
    while found.is_none() && start.elapsed() < Duration::from_secs(90) {
        std::thread::sleep(Duration::from_millis(500));
        if let Some(status) = child.try_wait().expect("wait") {
            let out = child.wait_with_output().expect("output");
            panic!("the viewer exited ({status}): {}", String::from_utf8_lossy(&out.stderr));
        }
        let dump = Command::new("xwd")
            .args(["-root", "-silent", "-display", &x.display])
            .output()
            .expect("xwd is not installed (run tools/setup.sh: apt-get install x11-apps)");
        assert!(dump.status.success(), "xwd: {}", String::from_utf8_lossy(&dump.stderr));
        found = find(&parse_xwd(&dump.stdout), &want);
    }
    let _ = child.kill();
    let _ = child.wait();
    assert!(found.is_some(), "the screen never showed `vksplat render`'s image within 90 s");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_arguments_and_no_display_are_errors() {
    let dir = temp_dir("errors");
    let cameras = write_cameras(&dir);
    let cam = cameras.display().to_string();
    let cases: [(Vec<&str>, &str); 6] = [
        (vec!["view", DONUT, "--frames", "1"], "cannot open a window"),
        (vec!["view", DONUT, "--cameras", &cam, "--view", "2"], "holds 2 cameras"),
        (vec!["view", DONUT, "--view", "0"], "no cameras.json"),
        (vec!["view", DONUT, "--frames", "0"], "--frames 0"),
        (vec!["view", DONUT, "--frames", "1", "--screenshot", "/tmp/x.jpg"], "must end in .png"),
        (vec!["view", "/nonexistent/scene.ply"], "/nonexistent/scene.ply"),
    ];
    for (args, want) in cases {
        // No display at all: a window error, never a panic or a hang.
        let out = run_bounded({
            let mut c = vksplat(None);
            c.args(&args);
            c
        });
        let text = String::from_utf8_lossy(&out.stderr).to_string();
        assert!(!out.status.success(), "{args:?} succeeded");
        assert!(text.contains(want), "{args:?}: expected {want:?} in: {text}");
        assert!(!text.contains("panicked"), "{args:?} panicked: {text}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
