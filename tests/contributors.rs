//! Top-K contributor maps (`Renderer::contributors`, `render --contributors K`): per pixel the
//! first K contributing splats and their blend weights.
//!
//! - 3DGS and 2DGS frames against the f64 reference walk (`reference::contributors`) over the
//!   GPU's own projection, on random scenes (0, 1 and many splats, odd image sizes), K = 1, 7 and
//!   256: ids equal and weights within 2e-6 (surfels: 2e-5) off knife-edge pixels; with every contributor kept,
//!   Σ w = alpha of the image.
//! - A frame whose maps exceed the storage-buffer range (512×500 at K = 256: 262 MB per map), done
//!   in bands, equals the reference everywhere it is compared.
//! - Errors: K out of range, no frame; the CLI writes both `.npy` files, equal to the library's.

mod common;

use common::{renderer, Gen};

use glam::Vec3;
use vksplat::camera::Camera;
use vksplat::reference::{self, contributors::contributors as reference_contributors};
use vksplat::render::{GpuScene, RenderOptions, MAX_CONTRIBUTORS, NO_CONTRIBUTOR};
use vksplat::scene::{sh_coeffs, GaussianScene, SplatKind};

fn options(background: [f32; 3]) -> RenderOptions {
    RenderOptions { background, active_sh_degree: None, poison: true, antialiased: false }
}

fn scene(g: &mut Gen, n: usize) -> GaussianScene {
    let mut s = GaussianScene { sh_degree: 1, ..GaussianScene::default() };
    let k = sh_coeffs(1);
    for _ in 0..n {
        s.means.push([0; 3].map(|_| g.range(-0.9, 0.9)));
        s.log_scales.push([0; 3].map(|_| g.range(0.03f32.ln(), 0.3f32.ln())));
        s.quats.push([0; 4].map(|_| g.range(-1.0, 1.0)));
        let o = g.range(0.2, 0.95);
        s.opacity_logits.push((o / (1.0 - o)).ln());
        s.sh.extend((0..3 * k).map(|_| g.range(-0.5, 0.5)));
    }
    s
}

/// Compares the GPU maps of the frame just rendered with the reference walk over the GPU's own
/// projection, off `edges`; returns (pixels compared, largest weight error).
fn compare(
    maps: &vksplat::render::ContributorMaps,
    want: &reference::contributors::ReferenceContributors,
    edges: &[bool],
    tolerance: f64,
    what: &str,
) -> (usize, f64) {
    assert_eq!((maps.width, maps.height, maps.k), (want.width, want.height, want.k), "{what}");
    let k = maps.k as usize;
    assert_eq!(maps.ids.len(), edges.len() * k, "{what}: id count");
    assert_eq!(maps.weights.len(), edges.len() * k, "{what}: weight count");
    let (mut compared, mut worst) = (0usize, 0.0f64);
    for (px, &edge) in edges.iter().enumerate() {
        for s in 0..k {
            let (id, w) = (maps.ids[px * k + s], maps.weights[px * k + s]);
            assert!(w.is_finite() && w >= 0.0, "{what} pixel {px} slot {s}: weight {w}");
            assert!(id == NO_CONTRIBUTOR || w > 0.0, "{what} pixel {px} slot {s}: id {id} with weight {w}");
            if edge {
                continue;
            }
            assert_eq!(id, want.ids[px * k + s], "{what} pixel {px} slot {s}: id");
            let err = (f64::from(w) - want.weights[px * k + s]).abs();
            worst = worst.max(err);
            assert!(err <= tolerance, "{what} pixel {px} slot {s}: weight {w} vs {}", want.weights[px * k + s]);
        }
        compared += usize::from(!edge);
    }
    (compared, worst)
}

#[test]
fn gaussian_maps_match_the_reference() {
    let mut rng = common::Rng::for_test("contributors_3dgs");
    let mut g = Gen(&mut rng);
    let ctx = common::ctx();
    let mut r = renderer();
    let (mut compared, mut worst) = (0usize, 0.0f64);
    for &(n, width, height, k) in &[(0usize, 17u32, 9u32, 3u32), (1, 33, 20, 1), (60, 64, 48, 7), (400, 97, 61, 256)] {
        let s = scene(&mut g, n);
        let cam = common::orbit_camera(&mut g, width, height);
        let out =
            r.render(&GpuScene::upload(&ctx, &s).expect("upload"), &cam, &options([0.2, 0.1, 0.3])).expect("render");
        let maps = r.contributors(k).expect("contributors");
        let projected = reference::gaussians_from_gpu(&r.download_projection().expect("projection"));
        let want = reference_contributors(&projected, width, height, 0.0, 16, k);
        let edges = common::knife_edges(&projected, width, height, 1e-4);
        let (c, w) = compare(&maps, &want, &edges, 2e-6, &format!("3dgs n={n} k={k}"));
        compared += c;
        worst = worst.max(w);
        if k == MAX_CONTRIBUTORS {
            // Every contributor kept (no pixel here has more): the weights sum to the alpha.
            for px in 0..(width * height) as usize {
                let sum: f32 = maps.weights[px * k as usize..(px + 1) * k as usize].iter().sum();
                assert!((sum - out.alpha[px]).abs() <= 1e-5, "pixel {px}: Σw {sum} vs alpha {}", out.alpha[px]);
            }
            assert!(maps.ids.iter().filter(|&&i| i != NO_CONTRIBUTOR).count() > 1000, "vacuous");
        }
    }
    common::assert_validation_clean(&ctx);
    eprintln!("3DGS contributor maps: {compared} pixels compared, largest weight error {worst:.1e}");
}

#[test]
fn surfel_maps_match_the_reference() {
    let mut rng = common::Rng::for_test("contributors_2dgs");
    let mut g = Gen(&mut rng);
    let ctx = common::ctx();
    let mut r = renderer();
    let (mut compared, mut worst) = (0usize, 0.0f64);
    for &(n, width, height, k) in &[(1usize, 24u32, 18u32, 2u32), (80, 64, 48, 5), (300, 81, 57, 256)] {
        let s = scene(&mut g, n);
        let cam = common::orbit_camera(&mut g, width, height);
        let gpu = GpuScene::upload_as(&ctx, &s, SplatKind::Surfel2d).expect("upload");
        r.render(&gpu, &cam, &options([0.0; 3])).expect("render");
        let maps = r.contributors(k).expect("contributors");
        let projected = reference::surfels_from_gpu(&r.download_projection().expect("projection"));
        let near = f64::from(cam.near);
        let want = reference_contributors(&projected, width, height, near, 16, k);
        let edges = common::surfel_knife_edges(&projected, width, height, near, 1e-4);
        // The surfels' f32 ray-splat intersection carries ~1e-5 (tests/common's bound).
        let (c, w) = compare(&maps, &want, &edges, 2e-5, &format!("2dgs n={n} k={k}"));
        compared += c;
        worst = worst.max(w);
    }
    assert!(compared > 2000, "too few pixels off knife edges: {compared}");
    common::assert_validation_clean(&ctx);
    eprintln!("2DGS contributor maps: {compared} pixels compared, largest weight error {worst:.1e}");
}

#[test]
fn maps_beyond_the_storage_range_are_done_in_bands() {
    let mut rng = common::Rng::for_test("contributors_bands");
    let mut g = Gen(&mut rng);
    let ctx = common::ctx();
    let (width, height, k) = (512u32, 500u32, MAX_CONTRIBUTORS);
    let bytes = u64::from(width) * u64::from(height) * u64::from(k) * 4;
    let range = u64::from(ctx.info().max_storage_buffer_range);
    assert!(bytes > range, "{bytes} bytes fit in one {range}-byte range: no bands to test");
    let s = scene(&mut g, 300);
    let f = Camera::focal_from_fov(0.9, width);
    let cam = Camera::look_at(width, height, f, f, Vec3::new(0.4, -0.3, -3.5), Vec3::ZERO, Vec3::NEG_Y);
    let mut r = renderer();
    r.render(&GpuScene::upload(&ctx, &s).expect("upload"), &cam, &options([0.0; 3])).expect("render");
    let maps = r.contributors(k).expect("contributors");
    let projected = reference::gaussians_from_gpu(&r.download_projection().expect("projection"));
    let want = reference_contributors(&projected, width, height, 0.0, 16, k);
    let edges = common::knife_edges(&projected, width, height, 1e-4);
    let (compared, worst) = compare(&maps, &want, &edges, 2e-6, "bands");
    // Every band holds contributors (the last rows included).
    let row_has = |y: u32| (0..width).any(|x| maps.at(x, y, 0).0 != NO_CONTRIBUTOR);
    assert!((0..height).step_by(60).filter(|&y| row_has(y)).count() >= 5, "the scene should cover the rows");
    common::assert_validation_clean(&ctx);
    eprintln!(
        "banded contributor maps ({:.0} MB per map, {range}-byte range): {compared} pixels compared, largest weight error {worst:.1e}",
        bytes as f64 / 1e6
    );
}

#[test]
fn bad_requests_are_errors() {
    let ctx = common::ctx();
    let mut fresh = vksplat::render::Renderer::new(&ctx).expect("renderer");
    let err = fresh.contributors(4).expect_err("no frame yet").to_string();
    assert!(err.contains("no frame"), "{err}");
    let mut rng = common::Rng::for_test("contributors_errors");
    let mut g = Gen(&mut rng);
    let s = scene(&mut g, 5);
    let cam = common::orbit_camera(&mut g, 16, 16);
    fresh.render(&GpuScene::upload(&ctx, &s).expect("upload"), &cam, &options([0.0; 3])).expect("render");
    for k in [0, MAX_CONTRIBUTORS + 1] {
        let err = fresh.contributors(k).expect_err("k out of range").to_string();
        assert!(err.contains("1 ..= 256"), "{err}");
    }
    common::assert_validation_clean(&ctx);
}

fn read_npy(path: &std::path::Path) -> (String, Vec<usize>, Vec<u8>) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(bytes.starts_with(b"\x93NUMPY\x01\x00"), "{}", path.display());
    let len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
    let header = String::from_utf8(bytes[10..10 + len].to_vec()).expect("header");
    let shape_text = header.split("'shape': (").nth(1).and_then(|t| t.split(')').next()).expect("shape");
    let shape = shape_text.split(',').filter_map(|d| d.trim().parse().ok()).collect();
    let descr = header.split("'descr': '").nth(1).and_then(|t| t.split('\'').next()).expect("descr").to_string();
    (descr, shape, bytes[10 + len..].to_vec())
}

#[test]
fn cli_writes_the_maps_beside_the_image() {
    let ply = std::path::Path::new(common::train::DATA).join("3dgs-ply-pc-short-truncated/pc_short.ply");
    let dir = common::train::out_dir("contributors_cli");
    std::fs::create_dir_all(&dir).unwrap();
    let exr = dir.join("view.exr");
    let run = |extra: &[&str]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_vksplat"))
            .args(["--validation", "render", ply.to_str().unwrap(), "-o", exr.to_str().unwrap()])
            .args(["--width", "40", "--height", "30"])
            .args(extra)
            .output()
            .expect("run vksplat")
    };
    let out = run(&["--contributors", "6"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let (descr, shape, ids) = read_npy(&dir.join("view.contrib_ids.npy"));
    assert_eq!((descr.as_str(), shape.as_slice()), ("<i4", &[30usize, 40, 6][..]));
    let (descr, shape, weights) = read_npy(&dir.join("view.contrib_weights.npy"));
    assert_eq!((descr.as_str(), shape.as_slice()), ("<f4", &[30usize, 40, 6][..]));
    let ids: Vec<i32> = ids.chunks_exact(4).map(|c| i32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
    let weights: Vec<f32> = weights.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
    // The library's maps of the same view.
    let scene = vksplat::io::load_ply(&ply).expect("ply").scene;
    let cam = scene.framed_orbit_camera(40, 30, 30.0, 20.0, None).expect("camera");
    let ctx = common::ctx();
    let mut r = renderer();
    r.render(&GpuScene::upload(&ctx, &scene).expect("upload"), &cam, &options([0.0; 3])).expect("render");
    let maps = r.contributors(6).expect("contributors");
    let want_ids: Vec<i32> = maps.ids.iter().map(|&i| if i == NO_CONTRIBUTOR { -1 } else { i as i32 }).collect();
    assert_eq!(ids, want_ids);
    assert_eq!(weights, maps.weights);
    assert!(ids.iter().any(|&i| i >= 0) && ids.contains(&-1), "both filled and empty slots");
    let out = run(&["--contributors", "300"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("--contributors 300"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let _ = std::fs::remove_dir_all(&dir);
    common::assert_validation_clean(&ctx);
}
