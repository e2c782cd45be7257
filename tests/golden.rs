//! Golden renders of the real scenes in ../shared/data (three PLYs from an orbit view at 64×48
//! and 160×120; gsplat's test garden, `io::gsplat_test_scene`, from its own cameras: view 0 at
//! 648×420 and views 0, 1, 2 at 324×210): the GPU renderer must reproduce
//! `tests/golden/*.exr` (channels R, G, B, A, Z = expected depth, Zmed = median depth).
//!
//! The goldens are written only by `tools/regen_golden.sh`, which runs the ignored test
//! `regenerate_goldens` below: it renders each view on the GPU *and* with the f64 reference
//! (`reference::render`, end to end) and refuses to write a golden whose RGB differs from the
//! reference by more than 1e-4 at any pixel off a knife edge, or at more than 0.2% of the pixels
//! on knife edges (pixels whose reference blend passes within 1e-4 relative of a threshold).
//!
//! 2DGS goldens (`*_2dgs_*.exr`, channels R, G, B, A, Z, Zmed, N.x, N.y, N.z, distortion): the
//! donut PLY converted to surfels (`reference::surfels_from_3dgs`) and a seeded synthetic surfel
//! scene (a sphere shell, a tilted plane and scattered surfels, SH degree 1), orbit views at
//! 64×48 and 160×120. Their regeneration (`regenerate_surfel_goldens`) checks every output
//! channel against `reference::render_surfels` (RGB, A, N, distortion absolute, Z, Zmed
//! relative, all ≤ 1e-4 off knife edges); the comparison uses the same tolerances (N and
//! distortion absolute).
//!
//! Tolerance of the comparison: per pixel |ΔR,G,B,A| ≤ 1e-4 and |ΔZ|, |ΔZmed| ≤ 1e-4 ·
//! max(depth, 1e-3), except that at most 0.2% of the pixels (at least 2) may exceed it, by at
//! most 1e-2. The per-pixel bound covers the f32 rounding of another device or driver
//! (different exp implementations, FMA contraction); the few outliers are knife edges, pixels
//! where some Gaussian's alpha sits within rounding of 1/255 (or T of 1e-4) and another f32
//! implementation takes the other branch, moving the pixel by about T/255 (regeneration sees
//! one such pixel per view against the f64 reference). A real change of semantics moves many
//! pixels by far more. On failure a diff EXR (per-channel absolute differences plus the new
//! render) is written under target/golden-diff/ and the max / mean error of every channel is
//! printed.

mod common;

use std::path::{Path, PathBuf};

use vksplat::camera::Camera;
use vksplat::io::{
    gsplat_test_scene, load_exr, load_npz, load_ply, render_channels, resized_camera, save_exr, ChannelImage,
    GsplatSceneOptions,
};
use vksplat::reference;
use vksplat::render::{GpuScene, RenderOptions, RenderOutputs, Renderer};
use vksplat::scene::{GaussianScene, SplatKind};

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data");
const GOLDEN: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/golden");

/// (golden name, PLY under ../shared/data).
const SCENES: [(&str, &str); 3] = [
    ("fruit_drops", "3dgs-ply-fruit-drops/fruit_drops_minimal_inria62.ply"),
    ("donut", "3dgs-ply-donut-sh0/donut_fused.ply"),
    ("pc_short", "3dgs-ply-pc-short-truncated/pc_short.ply"),
];
const SIZES: [(u32, u32); 2] = [(64, 48), (160, 120)];
/// gsplat's test data: means, colours, 3 cameras (viewmats, Ks) at 648×420.
const GARDEN: &str = "gsplat-test-garden/test_garden.npz";
/// Garden goldens: (camera index, full size 648×420 or half size 324×210).
const GARDEN_SIZES: [(usize, bool); 4] = [(0, true), (0, false), (1, false), (2, false)];
/// Orbit angles of the golden views, degrees.
const AZIMUTH: f32 = 30.0;
const ELEVATION: f32 = 20.0;
const BACKGROUND: [f32; 3] = [0.0, 0.0, 0.0];
/// Per-pixel tolerance (absolute on R, G, B, A; relative on Z, Zmed).
const TOLERANCE: f32 = 1e-4;
/// Bound for the few knife-edge pixels allowed past TOLERANCE (one flipped alpha >= 1/255
/// test moves a pixel by about T/255).
const OUTLIER_BOUND: f64 = 1e-2;
/// What regeneration accepts: max |GPU − f64 reference| on R, G, B, away from knife edges.
const REFERENCE_TOLERANCE: f64 = 1e-4;
/// A pixel is on a knife edge when the reference's walk through its Gaussians passes within
/// this relative margin of a blend threshold (alpha = 1/255, T = 1e-4, ...), where f32 and f64
/// may take different branches (see tests/common::knife_edges).
const KNIFE_EDGE: f64 = 1e-4;

/// Pixels that may differ beyond the tolerance on knife edges: 0.2% of the image, at least 2.
fn max_edge_pixels((w, h): (u32, u32)) -> usize {
    2 + (w * h) as usize / 500
}

/// (max |ΔRGB| off knife edges, max |ΔRGB| on them, knife-edge pixels over the tolerance).
fn reference_errors(out: &RenderOutputs, want: &reference::ReferenceImage, edges: &[bool]) -> (f64, f64, usize) {
    let (mut max_off, mut max_on, mut over) = (0.0f64, 0.0f64, 0usize);
    for (i, (g, w)) in out.rgb.chunks_exact(3).zip(&want.rgb).enumerate() {
        let e = (0..3).map(|c| (f64::from(g[c]) - w[c]).abs()).fold(0.0f64, |m, e| {
            if e.is_nan() {
                f64::INFINITY
            } else {
                m.max(e)
            }
        });
        if edges[i] {
            max_on = max_on.max(e);
            over += usize::from(e > REFERENCE_TOLERANCE);
        } else {
            max_off = max_off.max(e);
        }
    }
    (max_off, max_on, over)
}

fn scene(rel: &str) -> GaussianScene {
    let loaded = load_ply(Path::new(DATA).join(rel)).unwrap_or_else(|e| panic!("{e}"));
    loaded.scene
}

fn camera(scene: &GaussianScene, width: u32, height: u32) -> Camera {
    scene.orbit_camera(width, height, AZIMUTH, ELEVATION)
}

fn golden_path(name: &str, (w, h): (u32, u32)) -> PathBuf {
    Path::new(GOLDEN).join(format!("{name}_{w}x{h}.exr"))
}

/// gsplat's test scene (`GARDEN`, built by `io::gsplat_test_scene` with the default options:
/// 138,766 SfM points cropped to [-2, 2]³, point colours, isotropic scales U[1e-4, 0.02] and
/// unit quaternions from a fixed splitmix64 seed, opacity 0.8) and its real cameras.
fn garden() -> (GaussianScene, Vec<Camera>) {
    let path = Path::new(DATA).join(GARDEN);
    let npz = load_npz(&path).unwrap_or_else(|e| panic!("{e}"));
    gsplat_test_scene(&path, &npz, &GsplatSceneOptions::default()).unwrap_or_else(|e| panic!("{e}"))
}

/// One golden: its file and camera.
type GoldenView = (PathBuf, Camera);

/// Every golden: (scene name, scene, [(golden file, camera)]). The PLY scenes at `SIZES`
/// from the orbit view; the garden from its `GARDEN_VIEWS` at 648×420 and 324×210.
fn golden_set() -> Vec<(String, GaussianScene, Vec<GoldenView>)> {
    let mut set = Vec::new();
    for (name, rel) in SCENES {
        let scene = scene(rel);
        let views = SIZES.iter().map(|&size| (golden_path(name, size), camera(&scene, size.0, size.1))).collect();
        set.push((name.to_string(), scene, views));
    }
    let (scene, cams) = garden();
    let mut views = Vec::new();
    for (k, full) in GARDEN_SIZES {
        let cam = cams[k];
        let cam = if full { cam } else { resized_camera(&cam, cam.width / 2, cam.height / 2) };
        views.push((golden_path(&format!("garden_view{k}"), (cam.width, cam.height)), cam));
    }
    set.push(("garden".to_string(), scene, views));
    set
}

/// The synthetic surfel scene: 1500 surfels tangent to a sphere, 1000 on a tilted plane behind
/// it, 500 scattered with random orientations; SH degree 1, fixed splitmix64 seed.
fn synthetic_surfels() -> GaussianScene {
    let mut g = vksplat::rng::SplitMix64(0x2d65_5f73_7572_6665);
    let mut u = |lo: f64, hi: f64| (lo + (hi - lo) * g.next_f64()) as f32;
    let mut s = GaussianScene { sh_degree: 1, ..GaussianScene::default() };
    for k in 0..3000 {
        let (mean, normal, scale) = if k < 1500 {
            let (z, phi) = (u(-1.0, 1.0), u(0.0, std::f64::consts::TAU));
            let r = (1.0 - z * z).sqrt();
            let d = glam::Vec3::new(r * phi.cos(), z, r * phi.sin());
            (d * 0.8, d, [u(0.04, 0.09), u(0.04, 0.09)])
        } else if k < 2500 {
            let n = glam::Vec3::new(0.2, -0.3, 1.0).normalize();
            let e1 = n.cross(glam::Vec3::Y).normalize();
            let e2 = n.cross(e1);
            (-1.2 * n + u(-2.0, 2.0) * e1 + u(-2.0, 2.0) * e2, n, [u(0.05, 0.12), u(0.05, 0.12)])
        } else {
            let n = glam::Vec3::new(u(-1.0, 1.0), u(-1.0, 1.0), u(-1.0, 1.0)).normalize_or(glam::Vec3::Z);
            let m = glam::Vec3::new(u(-1.5, 1.5), u(-1.5, 1.5), u(-1.5, 1.5));
            (m, n, [u(0.01, 0.2), u(0.01, 0.2)])
        };
        let q = glam::Quat::from_axis_angle(normal, u(0.0, 6.2)) * glam::Quat::from_rotation_arc(glam::Vec3::Z, normal);
        s.means.push(mean.to_array());
        s.log_scales.push([scale[0].ln(), scale[1].ln(), 0.0]);
        s.quats.push([q.w, q.x, q.y, q.z]);
        s.opacity_logits.push(u(-1.0, 4.0));
        s.sh.extend((0..12).map(|j| if j < 3 { u(-1.5, 1.5) } else { u(-0.4, 0.4) }));
    }
    s
}

/// Every 2DGS golden: (scene, [(golden file, camera)]) at `SIZES` from the orbit view.
fn surfel_golden_set() -> Vec<(GaussianScene, Vec<GoldenView>)> {
    let donut = reference::surfels_from_3dgs(&scene(SCENES[1].1));
    [("donut_2dgs", donut), ("synthetic_2dgs", synthetic_surfels())]
        .into_iter()
        .map(|(name, scene)| {
            let views = SIZES.iter().map(|&size| (golden_path(name, size), camera(&scene, size.0, size.1))).collect();
            (scene, views)
        })
        .collect()
}

fn render_surfels(r: &mut Renderer, scene: &GaussianScene, cam: &Camera) -> RenderOutputs {
    let gpu = GpuScene::upload_as(r.context(), scene, SplatKind::Surfel2d).unwrap();
    let options = RenderOptions { background: BACKGROUND, active_sh_degree: None, poison: true, antialiased: false };
    r.render(&gpu, cam, &options).unwrap()
}

fn render(r: &mut Renderer, scene: &GaussianScene, cam: &Camera) -> RenderOutputs {
    let gpu = GpuScene::upload(r.context(), scene).unwrap();
    let options = RenderOptions { background: BACKGROUND, active_sh_degree: None, poison: true, antialiased: false };
    r.render(&gpu, cam, &options).unwrap()
}

#[test]
fn garden_npz_is_gsplats_test_data() {
    let npz = load_npz(Path::new(DATA).join(GARDEN)).unwrap();
    assert_eq!(npz.get("means3d").unwrap().shape, [138_766, 3]);
    assert!(matches!(npz.get("colors").unwrap().data, vksplat::io::NpyData::U8(_)));
    let (scene, cams) = garden();
    scene.validate().unwrap();
    assert!(scene.len() > 1000 && scene.len() <= 138_766, "{} after the crop", scene.len());
    assert!(scene.means.iter().all(|m| m.iter().all(|v| (-2.0..=2.0).contains(v))));
    assert_eq!(cams.len(), 3);
    for c in &cams {
        assert_eq!((c.width, c.height), (648, 420));
        assert!((c.fx - 480.61).abs() < 0.01 && (c.fy - 481.54).abs() < 0.01, "{c:?}");
        assert!((c.cx - 324.19).abs() < 0.01 && (c.cy - 210.06).abs() < 0.01, "{c:?}");
    }
    // Deterministic: the same options give the same scene.
    assert_eq!(garden().0, scene);
}

#[test]
fn renders_match_goldens() {
    let ctx = common::ctx();
    let mut r = Renderer::new(&ctx).unwrap();
    let mut failures = Vec::new();
    for (name, scene, views) in golden_set() {
        for (path, cam) in views {
            let golden =
                load_exr(&path).unwrap_or_else(|e| panic!("{e} (run tools/regen_golden.sh to create the goldens)"));
            let out = render(&mut r, &scene, &cam);
            let got = render_channels(&out);
            if let Err(report) = compare(&got, &golden) {
                let diff = write_diff(&path, &got, &golden);
                failures.push(format!("{}: {report}\n  diff EXR: {}", path.display(), diff.display()));
            } else {
                eprintln!("{}: matches ({name}, {} intersections)", path.display(), out.num_intersections);
            }
        }
    }
    assert!(failures.is_empty(), "golden mismatches:\n{}", failures.join("\n"));
    common::assert_validation_clean(&ctx);
}

#[test]
fn surfel_renders_match_goldens() {
    let ctx = common::ctx();
    let mut r = Renderer::new(&ctx).unwrap();
    let mut failures = Vec::new();
    for (scene, views) in surfel_golden_set() {
        for (path, cam) in views {
            let golden =
                load_exr(&path).unwrap_or_else(|e| panic!("{e} (run tools/regen_golden.sh to create the goldens)"));
            let out = render_surfels(&mut r, &scene, &cam);
            let got = render_channels(&out);
            assert_eq!(got.channels.len(), 10, "2DGS channels");
            if let Err(report) = compare(&got, &golden) {
                let diff = write_diff(&path, &got, &golden);
                failures.push(format!("{}: {report}\n  diff EXR: {}", path.display(), diff.display()));
            } else {
                eprintln!("{}: matches ({} intersections)", path.display(), out.num_intersections);
            }
        }
    }
    assert!(failures.is_empty(), "golden mismatches:\n{}", failures.join("\n"));
    common::assert_validation_clean(&ctx);
}

/// Per-pixel error of channel `name` (absolute, or relative to max(golden, 1e-3) for the
/// depth channels Z and Zmed); NaN counts as infinite.
fn pixel_errors(name: &str, got: &[f32], want: &[f32]) -> Vec<f64> {
    let relative = name.starts_with('Z');
    got.iter()
        .zip(want)
        .map(|(&g, &w)| {
            let scale = if relative { w.abs().max(1e-3) } else { 1.0 };
            let e = f64::from((g - w).abs() / scale);
            if e.is_nan() {
                f64::INFINITY
            } else {
                e
            }
        })
        .collect()
}

fn compare(got: &ChannelImage, golden: &ChannelImage) -> Result<(), String> {
    if (got.width, got.height) != (golden.width, golden.height) {
        return Err(format!("size {}x{} vs golden {}x{}", got.width, got.height, golden.width, golden.height));
    }
    let pixels = (got.width * got.height) as usize;
    let mut worst = vec![0.0f64; pixels];
    let mut report = Vec::new();
    for (name, values) in &got.channels {
        let Some(want) = golden.channel(name) else {
            return Err(format!("golden has no channel {name}"));
        };
        let errors = pixel_errors(name, values, want);
        let max = errors.iter().fold(0.0f64, |m, &e| m.max(e));
        let mean = errors.iter().sum::<f64>() / pixels.max(1) as f64;
        report.push(format!("{name}: max {max:.3e} mean {mean:.3e}"));
        for (w, e) in worst.iter_mut().zip(errors) {
            *w = w.max(e);
        }
    }
    let over = worst.iter().filter(|&&e| e > f64::from(TOLERANCE)).count();
    let beyond = worst.iter().filter(|&&e| e > OUTLIER_BOUND).count();
    let allowed = max_edge_pixels((got.width, got.height));
    if over <= allowed && beyond == 0 {
        Ok(())
    } else {
        Err(format!(
            "{over} pixels over {TOLERANCE:e} (at most {allowed} allowed), {beyond} over {OUTLIER_BOUND:e}; {}",
            report.join(", ")
        ))
    }
}

/// Writes |got − golden| per channel (`dR`, `dG`, ...) and the new render under target/.
fn write_diff(golden_path: &Path, got: &ChannelImage, golden: &ChannelImage) -> PathBuf {
    let (w, h) = (got.width, got.height);
    let name = golden_path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/golden-diff");
    let _ = std::fs::create_dir_all(&dir);
    let mut channels = Vec::new();
    for (cname, values) in &got.channels {
        if let Some(want) = golden.channel(cname) {
            channels.push((format!("d{cname}"), values.iter().zip(want).map(|(g, w)| (g - w).abs()).collect()));
        }
        channels.push((format!("new.{cname}"), values.clone()));
    }
    let path = dir.join(format!("{name}_diff.exr"));
    if let Err(e) = save_exr(&path, &ChannelImage { width: w, height: h, channels }) {
        eprintln!("could not write the diff EXR: {e}");
    }
    path
}

/// Whether tools/regen_golden.sh asked for regeneration (VKSPLAT_REGEN_GOLDEN=1); says how
/// when not.
fn regeneration_requested() -> bool {
    let asked = std::env::var("VKSPLAT_REGEN_GOLDEN").as_deref() == Ok("1");
    if !asked {
        eprintln!("set VKSPLAT_REGEN_GOLDEN=1 (tools/regen_golden.sh) to rewrite tests/golden");
    }
    asked
}

/// Writes `out` as the golden at `path` if the reference check `accepted` it, else records
/// the refusal.
fn keep_or_refuse(path: PathBuf, out: &RenderOutputs, accepted: bool, refused: &mut Vec<PathBuf>) {
    if !accepted {
        eprintln!("REFUSED {}", path.display());
        refused.push(path);
        return;
    }
    save_exr(&path, &render_channels(out)).unwrap();
    eprintln!("wrote {} ({} intersections)", path.display(), out.num_intersections);
}

/// Regenerates the goldens (tools/regen_golden.sh sets VKSPLAT_REGEN_GOLDEN=1). Refuses to
/// write a golden whose render differs from the f64 reference by more than 1e-4 on RGB.
#[test]
#[ignore = "writes tests/golden; run tools/regen_golden.sh"]
fn regenerate_goldens() {
    if !regeneration_requested() {
        return;
    }
    let ctx = common::ctx();
    let mut r = Renderer::new(&ctx).unwrap();
    let mut refused = Vec::new();
    for (_, scene, views) in golden_set() {
        for (path, cam) in views {
            let size = (cam.width, cam.height);
            let t = std::time::Instant::now();
            let out = render(&mut r, &scene, &cam);
            let bg = BACKGROUND.map(f64::from);
            let projected = reference::project(&scene, &cam, scene.sh_degree).unwrap();
            let want = reference::rasterize(&projected, size.0, size.1, bg, 16);
            let edges = common::knife_edges(&projected, size.0, size.1, KNIFE_EDGE);
            let (max_rgb, max_edge, edge_pixels) = reference_errors(&out, &want, &edges);
            eprintln!("{}: GPU + f64 reference in {:.1} s", path.display(), t.elapsed().as_secs_f64());
            let allowed = max_edge_pixels(size);
            eprintln!(
                "{}: max |GPU − reference| on RGB {max_rgb:.3e} off knife edges; {edge_pixels} knife-edge pixels \
                 over {REFERENCE_TOLERANCE:e} (allowed {allowed}, max {max_edge:.3e})",
                path.display()
            );
            keep_or_refuse(path, &out, max_rgb <= REFERENCE_TOLERANCE && edge_pixels <= allowed, &mut refused);
        }
    }
    assert!(refused.is_empty(), "goldens refused (render disagrees with the f64 reference): {refused:?}");
    common::assert_validation_clean(&ctx);
}

/// Regenerates the 2DGS goldens (tools/regen_golden.sh). Refuses a golden any of whose
/// channels differs from `reference::render_surfels` by more than 1e-4 (absolute; relative for
/// Z, Zmed) at a pixel off the knife edges (`common::surfel_end_to_end_edges`), or at more than
/// 0.2% of the pixels on them.
#[test]
#[ignore = "writes tests/golden; run tools/regen_golden.sh"]
fn regenerate_surfel_goldens() {
    if !regeneration_requested() {
        return;
    }
    let ctx = common::ctx();
    let mut r = Renderer::new(&ctx).unwrap();
    let mut refused = Vec::new();
    for (scene, views) in surfel_golden_set() {
        for (path, cam) in views {
            let size = (cam.width, cam.height);
            let out = render_surfels(&mut r, &scene, &cam);
            let gpu = reference::surfels_from_gpu(&r.download_projection().unwrap());
            let projected = reference::project_surfels(&scene, &cam, scene.sh_degree).unwrap();
            let near = f64::from(cam.near);
            let want = reference::rasterize_surfels(&projected, size.0, size.1, BACKGROUND.map(f64::from), near, 16);
            let edges = common::surfel_end_to_end_edges(&projected, &gpu, size.0, size.1, near, KNIFE_EDGE);
            let (mut max_off, mut max_on, mut over) = (0.0f64, 0.0f64, 0usize);
            for (i, &edge) in edges.iter().enumerate() {
                let rel = |g: f32, w: f64| (f64::from(g) - w).abs() / w.abs().max(1e-3);
                let mut e = (f64::from(out.alpha[i]) - want.alpha[i])
                    .abs()
                    .max(rel(out.depth[i], want.depth[i]))
                    .max(rel(out.median_depth[i], want.median_depth[i]))
                    .max((f64::from(out.distortion[i]) - want.distortion[i]).abs());
                for c in 0..3 {
                    e = e
                        .max((f64::from(out.rgb[3 * i + c]) - want.rgb[i][c]).abs())
                        .max((f64::from(out.normal[3 * i + c]) - want.normal[i][c]).abs());
                }
                let e = if e.is_nan() { f64::INFINITY } else { e };
                if edge {
                    max_on = max_on.max(e);
                    over += usize::from(e > REFERENCE_TOLERANCE);
                } else {
                    max_off = max_off.max(e);
                }
            }
            let allowed = max_edge_pixels(size);
            let edge_count = edges.iter().filter(|&&e| e).count();
            // The check must mean something: knife edges (mostly grazing surfels, where f32's
            // ray-splat intersection is ill-conditioned; the converted donut has many) stay a
            // minority of the pixels.
            assert!(edge_count <= edges.len() / 3, "{}: {edge_count} knife-edge pixels", path.display());
            eprintln!(
                "{}: {edge_count} knife-edge pixels; max |GPU − reference| over all channels {max_off:.3e} off knife edges; {over} knife-edge \
                 pixels over {REFERENCE_TOLERANCE:e} (allowed {allowed}, max {max_on:.3e})",
                path.display()
            );
            keep_or_refuse(path, &out, max_off <= REFERENCE_TOLERANCE && over <= allowed, &mut refused);
        }
    }
    assert!(refused.is_empty(), "goldens refused (render disagrees with the f64 reference): {refused:?}");
    common::assert_validation_clean(&ctx);
}
