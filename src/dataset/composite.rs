//! A multi-object test dataset composed from real splats (issue 11's verification data):
//! several trained or measured Gaussian scenes (the donut and fruit-drops PLYs, a crop of
//! gsplat's garden points) normalised, placed at known spots, and filmed by the f64 reference
//! renderer from an orbit of cameras. Per view it writes the image, the **exact** object-id map
//! (each Gaussian carries its object's one-hot id, rendered like features with the reference;
//! the pixel's id is the argmax, 0 where the alpha is below [`SEGMENT_ALPHA`], the rule of
//! `vksplat segment`), the ground-truth depth, a label-noised mask in the DEVA / Gaussian
//! Grouping layout and a depth prior (an affine transform of the true disparity plus noise, as
//! a monocular estimator gives). `tools/make-composite-dataset.sh` runs it
//! (`examples/make_composite.rs`); the output is not committed (the sources are research-only
//! or carry their own licences, which `SOURCES.txt` names).
//!
//! Layout of the output folder: `transforms_train.json` (NeRF-synthetic; the trainer holds out
//! every 8th view), `images/<view>.png`, `object_mask/<view>.png` (noised ids),
//! `depth/<view>.npy` (the prior, 0 where no object), `truth/ids/<view>.png` (exact ids),
//! `truth/depth/<view>.npy` (expected depth, 0 where alpha < 0.5), `truth/scene.ply` (the
//! composed scene), `objects.json` (each object's id, source, Gaussian count, centre and scale)
//! and `SOURCES.txt`.
//!
//! Colours: every object is reduced to its SH DC term (view-independent; the sources have
//! different degrees), so the images are exact functions of the composed scene.

use std::path::{Path, PathBuf};

use glam::{Mat4, Vec3};

use crate::camera::Camera;
use crate::error::{Error, Result};
use crate::io::{load_npz, load_ply, save_npy_f32, save_ply, save_png_rgb, write_atomic, GsplatSceneOptions};
use crate::reference::{render, render_features};
use crate::rng::SplitMix64;
use crate::scene::{sh_coeffs, GaussianScene};
use crate::train::segment::{save_ids_png, Segmentation, SEGMENT_ALPHA};

/// Where the composite's objects come from, relative to the data folder.
pub const DONUT: &str = "3dgs-ply-donut-sh0/donut_fused.ply";
pub const FRUIT_DROPS: &str = "3dgs-ply-fruit-drops/fruit_drops_minimal_inria62.ply";
pub const GARDEN: &str = "gsplat-test-garden/test_garden.npz";

/// What to make.
#[derive(Clone, Debug)]
pub struct CompositeOptions {
    /// The folder holding the sources (`../shared/data`).
    pub data: PathBuf,
    /// Image side in pixels (square views).
    pub size: u32,
    /// Number of views on the orbit.
    pub views: u32,
    /// At most this many Gaussians per object (a seeded random subset; `None`: all).
    pub per_object: Option<usize>,
    /// Fraction of the pixels on an id boundary whose label is replaced by a neighbour's in
    /// the mask (exact ids stay in `truth/ids`).
    pub label_noise: f64,
    /// Standard deviation of the noise added to the prior, as a fraction of the disparity
    /// term at depth 2 (`PRIOR_SCALE / 2`; the objects lie at depths of about 2 to 4).
    pub depth_noise: f64,
    pub seed: u64,
}

impl Default for CompositeOptions {
    fn default() -> Self {
        Self {
            data: PathBuf::from("../shared/data"),
            size: 128,
            views: 32,
            per_object: None,
            label_noise: 0.3,
            depth_noise: 0.02,
            seed: 1,
        }
    }
}

/// One placed object.
#[derive(Clone, Debug, serde::Serialize)]
pub struct CompositeObject {
    pub id: u32,
    pub name: String,
    pub source: String,
    pub gaussians: usize,
    /// Where its centre was put, and the factor its size was multiplied by.
    pub centre: [f32; 3],
    pub scale: f32,
}

/// What was written.
#[derive(Clone, Debug)]
pub struct CompositeSummary {
    pub objects: Vec<CompositeObject>,
    pub views: Vec<String>,
    /// The composed scene (degree 0), in object order.
    pub scene: GaussianScene,
    /// Per Gaussian, its object id (1-based).
    pub ids: Vec<u32>,
    /// Fraction of the views' pixels with an object (exact ids), and of the mask pixels the
    /// label noise changed.
    pub covered: f64,
    pub relabelled: f64,
}

/// The prior's affine map of the true disparity: `a / z + b`.
pub const PRIOR_SCALE: f64 = 2.5;
pub const PRIOR_OFFSET: f64 = 0.3;

/// Object radius after normalisation (95th percentile of the centres' distances) and the
/// placement circle's radius.
const OBJECT_RADIUS: f32 = 0.45;
const RING_RADIUS: f32 = 0.75;

/// Builds the composite into `out` (created; files written atomically).
pub fn make_composite(options: &CompositeOptions, out: &Path) -> Result<CompositeSummary> {
    if options.size == 0 || options.views == 0 || !(0.0..=1.0).contains(&options.label_noise) {
        return Err(Error::InvalidArgument(format!(
            "composite: size {}, views {}, label noise {} (size and views ≥ 1, noise in [0, 1])",
            options.size, options.views, options.label_noise
        )));
    }
    if !(options.depth_noise.is_finite() && options.depth_noise >= 0.0) {
        return Err(Error::InvalidArgument(format!("composite: depth noise {}", options.depth_noise)));
    }
    let mut rng = SplitMix64(options.seed);
    let sources: Vec<(&str, &str, GaussianScene)> = vec![
        ("donut", DONUT, dc_only(&load_ply(options.data.join(DONUT))?.scene)),
        ("fruit drops", FRUIT_DROPS, dc_only(&load_ply(options.data.join(FRUIT_DROPS))?.scene)),
        ("garden crop", GARDEN, garden_crop(&options.data.join(GARDEN))?),
    ];
    let mut scene = GaussianScene { sh_degree: 0, ..GaussianScene::default() };
    let mut ids = Vec::new();
    let mut objects = Vec::new();
    let count = sources.len();
    for (k, (name, source, s)) in sources.into_iter().enumerate() {
        let s = match options.per_object {
            Some(n) if n < s.len() => s.select(&random_subset(&mut rng, s.len(), n)),
            _ => s,
        };
        if s.is_empty() {
            return Err(Error::InvalidArgument(format!("composite: {source} has no Gaussians")));
        }
        let angle = std::f32::consts::TAU * k as f32 / count as f32 + std::f32::consts::FRAC_PI_2;
        let centre = [RING_RADIUS * angle.cos(), RING_RADIUS * angle.sin(), 0.0];
        let (placed, scale) = normalise(&s, centre);
        let id = k as u32 + 1;
        ids.extend(std::iter::repeat_n(id, placed.len()));
        objects.push(CompositeObject {
            id,
            name: name.to_string(),
            source: source.to_string(),
            gaussians: placed.len(),
            centre,
            scale,
        });
        append(&mut scene, &placed);
    }
    for dir in ["images", "object_mask", "depth", "truth/ids", "truth/depth"] {
        let path = out.join(dir);
        std::fs::create_dir_all(&path).map_err(|source| Error::Io { path, source })?;
    }
    let classes = count as u32 + 1;
    let one_hot: Vec<f64> =
        ids.iter().flat_map(|&id| (0..classes).map(move |c| if c == id { 1.0 } else { 0.0 })).collect();
    let size = options.size;
    let focal = 1.2 * size as f32;
    let (mut covered, mut boundary_changed, mut pixels) = (0usize, 0usize, 0usize);
    let mut frames = Vec::new();
    let mut names = Vec::new();
    for v in 0..options.views {
        let camera = orbit_camera(v, options.views, size, focal);
        let name = format!("view_{v:03}");
        let image = render(&scene, &camera, [0.0; 3], 0)?;
        let features = render_features(&scene, &camera, &one_hot, classes, &[], 0)?;
        let n = (size * size) as usize;
        let truth: Vec<u32> = (0..n)
            .map(|i| {
                if image.alpha[i] < f64::from(SEGMENT_ALPHA) {
                    return 0;
                }
                let (x, y) = ((i as u32) % size, (i as u32) / size);
                let mut best = (0u32, f64::NEG_INFINITY);
                for c in 0..classes {
                    let w = features.data[features.index(c, x, y)];
                    if w > best.1 {
                        best = (c, w);
                    }
                }
                best.0
            })
            .collect();
        covered += truth.iter().filter(|&&id| id != 0).count();
        pixels += n;
        let noised = label_noise(&mut rng, &truth, size, options.label_noise);
        boundary_changed += noised.iter().zip(&truth).filter(|(a, b)| a != b).count();
        let rgb: Vec<f32> = image.rgb.iter().flat_map(|c| c.map(|x| x as f32)).collect();
        save_png_rgb(out.join("images").join(format!("{name}.png")), size, size, &rgb)?;
        let seg = |ids: Vec<u32>| Segmentation { width: size, height: size, ids };
        save_ids_png(&out.join("object_mask").join(format!("{name}.png")), &seg(noised))?;
        save_ids_png(&out.join("truth/ids").join(format!("{name}.png")), &seg(truth.clone()))?;
        let depth: Vec<f32> =
            (0..n).map(|i| if truth[i] != 0 && image.depth[i] > 0.0 { image.depth[i] as f32 } else { 0.0 }).collect();
        let shape = [size as usize, size as usize];
        save_npy_f32(out.join("truth/depth").join(format!("{name}.npy")), &shape, &depth)?;
        // The noise's σ: a fraction of the prior at depth 2 (the objects lie at depths ≈ 2–4).
        let spread = PRIOR_SCALE / 2.0;
        let prior: Vec<f32> = depth
            .iter()
            .map(|&z| {
                if z > 0.0 {
                    (PRIOR_SCALE / f64::from(z) + PRIOR_OFFSET + options.depth_noise * spread * rng.next_normal())
                        .max(1e-3) as f32
                } else {
                    0.0
                }
            })
            .collect();
        save_npy_f32(out.join("depth").join(format!("{name}.npy")), &shape, &prior)?;
        frames.push(serde_json::json!({
            "file_path": format!("./images/{name}"),
            "transform_matrix": nerf_transform(&camera),
        }));
        names.push(name);
    }
    let fov = 2.0 * (0.5 * size as f64 / f64::from(focal)).atan();
    write_json(&out.join("transforms_train.json"), &serde_json::json!({ "camera_angle_x": fov, "frames": frames }))?;
    write_json(&out.join("objects.json"), &serde_json::json!({ "objects": objects, "background": 0 }))?;
    save_ply(out.join("truth/scene.ply"), &scene, None)?;
    let sources_txt = "Composed by vksplat (src/dataset/composite.rs) from ../shared/data:\n\
         - 3dgs-ply-donut-sh0/donut_fused.ply (see that folder's SOURCE.md and LICENSE.GSHairLoD)\n\
         - 3dgs-ply-fruit-drops/fruit_drops_minimal_inria62.ply (SOURCE.md, LICENSE.supersplat)\n\
         - gsplat-test-garden/test_garden.npz (Apache-2.0, gsplat; Mip-NeRF 360 garden, research data)\n\
         Research use only; do not redistribute.\n";
    write_atomic(&out.join("SOURCES.txt"), |w| std::io::Write::write_all(w, sources_txt.as_bytes()))?;
    Ok(CompositeSummary {
        objects,
        views: names,
        scene,
        ids,
        covered: covered as f64 / pixels.max(1) as f64,
        relabelled: boundary_changed as f64 / pixels.max(1) as f64,
    })
}

/// The scene with only its SH DC term.
fn dc_only(s: &GaussianScene) -> GaussianScene {
    let k3 = sh_coeffs(s.sh_degree) * 3;
    GaussianScene {
        means: s.means.clone(),
        log_scales: s.log_scales.clone(),
        quats: s.quats.clone(),
        opacity_logits: s.opacity_logits.clone(),
        sh_degree: 0,
        sh: s.sh.chunks_exact(k3).flat_map(|c| c[..3].iter().copied()).collect(),
        extra: Vec::new(),
    }
}

/// gsplat's garden points (its test scene, degree 0) within a ball around their median: a
/// patch of real measured geometry and colour. The points' scales (gsplat's U[1e-4, 0.02]) are
/// replaced by one isotropic scale from the crop's point spacing, so the patch is a surface.
fn garden_crop(path: &Path) -> Result<GaussianScene> {
    let npz = load_npz(path)?;
    let (s, _) = crate::io::gsplat_test_scene(path, &npz, &GsplatSceneOptions::default())?;
    let centre = median_point(&s.means);
    let radius = 0.6f32;
    let keep: Vec<usize> =
        (0..s.len()).filter(|&i| (Vec3::from(s.means[i]) - Vec3::from(centre)).length() <= radius).collect();
    if keep.len() < 16 {
        return Err(Error::InvalidArgument(format!("{}: only {} points near the centre", path.display(), keep.len())));
    }
    let mut crop = s.select(&keep);
    // Points spread over a surface of about π r²: spacing ≈ r·sqrt(π / n).
    let spacing = radius * (std::f32::consts::PI / crop.len() as f32).sqrt();
    let log_scale = (0.8 * spacing).ln();
    for l in &mut crop.log_scales {
        *l = [log_scale; 3];
    }
    Ok(crop)
}

/// Per-axis median of `points`.
fn median_point(points: &[[f32; 3]]) -> [f32; 3] {
    let mut m = [0.0f32; 3];
    for (a, slot) in m.iter_mut().enumerate() {
        let mut v: Vec<f32> = points.iter().map(|p| p[a]).collect();
        v.sort_by(f32::total_cmp);
        *slot = v.get(v.len() / 2).copied().unwrap_or(0.0);
    }
    m
}

/// `s` moved so its median centre is at `centre` and scaled so the 95th percentile of the
/// centres' distances from it is [`OBJECT_RADIUS`]; returns it and the scale factor.
fn normalise(s: &GaussianScene, centre: [f32; 3]) -> (GaussianScene, f32) {
    let m = Vec3::from(median_point(&s.means));
    let mut d: Vec<f32> = s.means.iter().map(|p| (Vec3::from(*p) - m).length()).collect();
    d.sort_by(f32::total_cmp);
    let r95 = d.get(d.len() * 95 / 100).copied().unwrap_or(1.0).max(1e-6);
    let k = OBJECT_RADIUS / r95;
    let mut out = s.clone();
    for p in &mut out.means {
        *p = ((Vec3::from(*p) - m) * k + Vec3::from(centre)).to_array();
    }
    for l in &mut out.log_scales {
        *l = l.map(|x| x + k.ln());
    }
    (out, k)
}

fn append(into: &mut GaussianScene, s: &GaussianScene) {
    into.means.extend_from_slice(&s.means);
    into.log_scales.extend_from_slice(&s.log_scales);
    into.quats.extend_from_slice(&s.quats);
    into.opacity_logits.extend_from_slice(&s.opacity_logits);
    into.sh.extend_from_slice(&s.sh);
}

/// `n` distinct indices below `len`, sorted (partial Fisher–Yates).
fn random_subset(rng: &mut SplitMix64, len: usize, n: usize) -> Vec<usize> {
    let mut idx: Vec<usize> = (0..len).collect();
    for i in 0..n.min(len) {
        let j = i + (rng.next_u64() % (len - i) as u64) as usize;
        idx.swap(i, j);
    }
    idx.truncate(n);
    idx.sort_unstable();
    idx
}

/// View `v` of `views` on an orbit around the origin (up = +z): distance 3, azimuths by the
/// golden angle, elevations from 15° to 60°.
pub fn orbit_camera(v: u32, views: u32, size: u32, focal: f32) -> Camera {
    let golden = std::f32::consts::PI * (3.0 - 5f32.sqrt());
    let azimuth = golden * v as f32;
    let t = if views > 1 { v as f32 / (views - 1) as f32 } else { 0.5 };
    let elevation = (15.0 + 45.0 * t).to_radians();
    let eye = 3.0 * Vec3::new(elevation.cos() * azimuth.cos(), elevation.cos() * azimuth.sin(), elevation.sin());
    Camera::look_at(size, size, focal, focal, eye, Vec3::ZERO, Vec3::Z)
}

/// NeRF's camera-to-world matrix (OpenGL axes: x right, y up, z backwards) of `camera`.
fn nerf_transform(camera: &Camera) -> Vec<Vec<f32>> {
    let c2w = camera.world_to_camera.inverse() * Mat4::from_diagonal(glam::Vec4::new(1.0, -1.0, -1.0, 1.0));
    (0..4).map(|r| (0..4).map(|c| c2w.col(c)[r]).collect()).collect()
}

/// Replaces the label of a `label_noise` fraction of the pixels on an id boundary (a
/// 4-neighbour with another id) by that neighbour's: the boundary errors of video masks.
fn label_noise(rng: &mut SplitMix64, ids: &[u32], size: u32, fraction: f64) -> Vec<u32> {
    let mut out = ids.to_vec();
    let s = size as i64;
    for i in 0..ids.len() {
        let (x, y) = (i as i64 % s, i as i64 / s);
        let neighbours = [(x - 1, y), (x + 1, y), (x, y - 1), (x, y + 1)];
        let other = neighbours
            .iter()
            .filter(|(nx, ny)| (0..s).contains(nx) && (0..s).contains(ny))
            .map(|(nx, ny)| ids[(ny * s + nx) as usize])
            .find(|&id| id != ids[i]);
        if let Some(id) = other {
            if unit(rng) < fraction {
                out[i] = id;
            }
        }
    }
    out
}

fn unit(rng: &mut SplitMix64) -> f64 {
    (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64
}

fn write_json(path: &Path, value: &serde_json::Value) -> Result<()> {
    let text = serde_json::to_string_pretty(value).map_err(|e| Error::InvalidArgument(format!("json: {e}")))?;
    write_atomic(path, |w| std::io::Write::write_all(w, text.as_bytes()))
}
