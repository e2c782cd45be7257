//! Training datasets: posed images plus optional initial points, from a COLMAP sparse model
//! (`colmap`), a NeRF-synthetic / Blender folder (`nerf_synthetic`) or an instant-ngp /
//! nerfstudio `transforms.json` (`transforms`).
//!
//! `load_dataset` detects the format, reads the poses and intrinsics into `Camera`s (OpenCV
//! axes, world-to-camera, already scaled by `DatasetOptions::downscale`), and checks every
//! image up front — that it exists and that its size matches its camera — so a run never
//! starts on half a dataset. Pixels are read later, one view at a time, by `load_image`.
//!
//! Conventions follow the original 3DGS trainer (graphdeco-inria `scene/dataset_readers.py`):
//! views are sorted by name; with `eval_every = N` every N-th view by sorted name is held out
//! for evaluation unless the dataset has its own test split (`transforms_test.json`);
//! `normalization` is its `getNerfppNorm` over the training cameras; downscaled sizes are
//! `round(w / d)` with Python's round-half-to-even.

pub mod colmap;
pub mod composite;
mod init;
pub mod nerf_synthetic;
mod pixels;
mod sparse;
pub mod transforms;

pub use init::random_points_in_frusta;
pub use pixels::{image_size, load_image, load_mask, Image};
pub use sparse::{keep_sparse_train_views, sparse_view_indices};

use std::path::{Path, PathBuf};

use glam::Vec3;

use crate::camera::Camera;
use crate::error::{Error, Result};
use crate::io::format_err;

/// The on-disk layouts `load_dataset` understands.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DatasetFormat {
    /// COLMAP sparse model (`sparse/0`, `sparse`, `colmap_sparse/0`, … with cameras/images/points3D).
    Colmap,
    /// NeRF-synthetic / Blender: `transforms_train.json` (+ optional `transforms_test.json`).
    NerfSynthetic,
    /// instant-ngp / nerfstudio `transforms.json`.
    Transforms,
}

/// How to load a dataset.
#[derive(Clone, Debug, PartialEq)]
pub struct DatasetOptions {
    /// Integer image downscale (1, 2, 4, 8, …): sizes become `round(w / d)`, intrinsics scale
    /// by the same ratio. 0 is refused.
    pub downscale: u32,
    /// Hold out every N-th view (by sorted name) for evaluation, as 3DGS's `--eval` does with
    /// `llffhold = 8`. A dataset with its own test split (`transforms_test.json`) uses that
    /// split instead. 0: no evaluation views; a dataset's test views then train too.
    pub eval_every: u32,
    /// COLMAP only: the image folder, relative to the dataset folder unless absolute
    /// (default `images`). Transforms-based formats name each image themselves; setting this
    /// for them is an error.
    pub images_dir: Option<PathBuf>,
    /// The background the trainer composites RGBA images over; stored in `Dataset::background`
    /// for `load_image`.
    pub background: [f32; 3],
    /// Load cameras with lens distortion (COLMAP SIMPLE_RADIAL / RADIAL / OPENCV /
    /// FULL_OPENCV, transforms.json k1 k2 k3 k4 p1 p2) as plain pinhole cameras, ignoring the
    /// distortion. Approximate: straight lines stay bent in the images while the renderer
    /// projects without distortion, so expect blur towards the image borders. Fisheye and other
    /// non-pinhole models are refused regardless.
    pub allow_distortion: bool,
    /// Skip detection and read this format.
    pub format: Option<DatasetFormat>,
    /// A folder of per-image masks that exclude pixels from the training loss: for an image
    /// named `a/b.jpg`, the first of `DIR/a/b.{png,jpg,jpeg}` (any case), `DIR/a/b.jpg.png`,
    /// `DIR/b.{png,jpg,jpeg}`, `DIR/b.jpg.png` that exists. Each mask has its image's
    /// full-resolution size; a pixel whose colour channels are all 0 is excluded, any other
    /// is kept. Every view must have a mask (checked at load).
    pub masks_dir: Option<PathBuf>,
    /// Use each RGBA image's alpha as its mask (excluded where alpha is 0), in addition to
    /// `masks_dir` if both are given (kept where both keep). The colour target is still the
    /// image composited over `background`, so `background` decides only the colour of
    /// partially transparent kept pixels (and what the trainer renders behind the Gaussians).
    /// An image without alpha is an error when its pixels are read.
    pub alpha_mask: bool,
}

impl Default for DatasetOptions {
    fn default() -> Self {
        Self {
            downscale: 1,
            eval_every: 8,
            images_dir: None,
            background: [0.0; 3],
            allow_distortion: false,
            format: None,
            masks_dir: None,
            alpha_mask: false,
        }
    }
}

/// One posed image.
#[derive(Clone, Debug, PartialEq)]
pub struct DatasetView {
    /// The image's name: COLMAP's image name, or the transforms file's `file_path` (without a
    /// leading `./`, with the extension that was found).
    pub name: String,
    pub image_path: PathBuf,
    /// The camera at the downscaled size; `load_image` returns pixels of this size.
    pub camera: Camera,
    pub is_eval: bool,
    /// Width and height of the image file (before downscaling).
    pub image_size: [u32; 2],
    /// The view's mask file (`DatasetOptions::masks_dir`), checked to exist at `image_size`.
    pub mask_path: Option<PathBuf>,
}

/// Initial points with 8-bit colours.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PointCloud {
    pub positions: Vec<[f32; 3]>,
    pub colors: Vec<[u8; 3]>,
}

impl PointCloud {
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }
}

/// 3DGS's `getNerfppNorm`: the mean of the training camera centres and 1.1 × the largest
/// distance of a centre from it. The trainer's scene extent (densification thresholds,
/// position learning rate) is `radius`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Normalization {
    pub center: Vec3,
    pub radius: f32,
}

/// A loaded dataset: views sorted by name, all images checked.
#[derive(Clone, Debug, PartialEq)]
pub struct Dataset {
    /// The path given to `load_dataset`.
    pub source: PathBuf,
    pub format: DatasetFormat,
    pub cameras: Vec<DatasetView>,
    /// Sparse points from the dataset (COLMAP points3D); None if it has none (see
    /// `random_points_in_frusta`).
    pub points: Option<PointCloud>,
    pub normalization: Normalization,
    /// `DatasetOptions::background`.
    pub background: [f32; 3],
    /// `DatasetOptions::alpha_mask`.
    pub alpha_mask: bool,
    /// Non-fatal remarks (ignored distortion, missing points, …).
    pub warnings: Vec<String>,
}

impl Dataset {
    pub fn train_views(&self) -> impl Iterator<Item = &DatasetView> {
        self.cameras.iter().filter(|v| !v.is_eval)
    }

    pub fn eval_views(&self) -> impl Iterator<Item = &DatasetView> {
        self.cameras.iter().filter(|v| v.is_eval)
    }
}

/// A view as a format reader produces it: full-resolution camera, before the split.
pub(crate) struct RawView {
    pub name: String,
    pub image_path: PathBuf,
    pub camera: Camera,
    /// In the dataset's own test split.
    pub is_test: bool,
    /// Where the camera's size came from, for the size-mismatch error.
    pub size_from: String,
    /// The file that names this view.
    pub ref_file: PathBuf,
}

/// What a format reader returns.
pub(crate) struct Loaded {
    pub views: Vec<RawView>,
    /// Image file sizes, one per view.
    pub sizes: Vec<(u32, u32)>,
    pub points: Option<PointCloud>,
    pub warnings: Vec<String>,
    pub has_test_split: bool,
}

/// Where COLMAP models are looked for, relative to the dataset folder.
const COLMAP_DIRS: [&str; 5] = ["sparse/0", "sparse", "colmap_sparse/0", "colmap_sparse", "."];

fn colmap_dir(root: &Path) -> Option<PathBuf> {
    COLMAP_DIRS.iter().map(|d| root.join(d)).find(|d| colmap::is_model_dir(d))
}

/// Loads the dataset at `path`: a folder (detected: a COLMAP model in `sparse/0`, `sparse`,
/// `colmap_sparse/0`, `colmap_sparse` or the folder itself, else `transforms_train.json`,
/// else `transforms.json`) or a transforms JSON file.
pub fn load_dataset(path: impl AsRef<Path>, opts: &DatasetOptions) -> Result<Dataset> {
    let path = path.as_ref();
    if opts.downscale == 0 {
        return Err(Error::InvalidArgument("dataset downscale must be at least 1".into()));
    }
    if opts.background.iter().any(|v| !v.is_finite()) {
        return Err(Error::InvalidArgument(format!("dataset background {:?} is not finite", opts.background)));
    }
    let meta = std::fs::metadata(path).map_err(|e| crate::io::io_err(path, e))?;
    let (format, loaded) = if meta.is_file() {
        let is_train = path.file_name().is_some_and(|n| n == "transforms_train.json");
        match opts.format {
            Some(DatasetFormat::Colmap) => {
                return Err(format_err(path, "a COLMAP dataset is a folder, not a file"));
            }
            Some(DatasetFormat::NerfSynthetic) => (DatasetFormat::NerfSynthetic, nerf_synthetic::load(path, opts)?),
            None if is_train => (DatasetFormat::NerfSynthetic, nerf_synthetic::load(path, opts)?),
            _ => (DatasetFormat::Transforms, transforms::load(path, opts)?),
        }
    } else {
        let train = path.join("transforms_train.json");
        let ngp = path.join("transforms.json");
        let colmap = || {
            colmap_dir(path).ok_or_else(|| {
                format_err(path, "no COLMAP model (cameras.bin/.txt) in sparse/0, sparse, colmap_sparse/0, colmap_sparse or the folder itself")
            })
        };
        let format = match opts.format {
            Some(f) => f,
            None if colmap_dir(path).is_some() => DatasetFormat::Colmap,
            None if train.is_file() => DatasetFormat::NerfSynthetic,
            None if ngp.is_file() => DatasetFormat::Transforms,
            None => {
                return Err(format_err(
                    path,
                    "not a dataset folder: no COLMAP model (sparse/0, sparse, colmap_sparse/0, colmap_sparse), transforms_train.json or transforms.json",
                ))
            }
        };
        let loaded = match format {
            DatasetFormat::Colmap => colmap::load(path, &colmap()?, opts)?,
            DatasetFormat::NerfSynthetic => nerf_synthetic::load(&train, opts)?,
            DatasetFormat::Transforms => transforms::load(&ngp, opts)?,
        };
        (format, loaded)
    };
    finish(path, format, loaded, opts)
}

/// `round(x)` with ties to even, as Python's `round` (used by 3DGS for downscaled sizes).
fn round_py(x: f64) -> f64 {
    x.round_ties_even()
}

/// The camera for an image downscaled by `d`: size `round(w / d)`, intrinsics scaled by the
/// actual size ratio (so the image's extent maps onto the same rays).
pub fn downscale_camera(cam: &Camera, d: u32) -> Camera {
    if d == 1 {
        return *cam;
    }
    let w = (round_py(cam.width as f64 / d as f64) as u32).max(1);
    let h = (round_py(cam.height as f64 / d as f64) as u32).max(1);
    let sx = w as f32 / cam.width as f32;
    let sy = h as f32 / cam.height as f32;
    Camera { width: w, height: h, fx: cam.fx * sx, cx: cam.cx * sx, fy: cam.fy * sy, cy: cam.cy * sy, ..*cam }
}

/// 3DGS's `getNerfppNorm` over `centres` (camera positions). A radius of 0 (one camera, or
/// all at one place) would zero every extent-relative setting, so it is replaced by 1.
pub fn nerfpp_normalization(centres: &[Vec3]) -> Normalization {
    if centres.is_empty() {
        return Normalization { center: Vec3::ZERO, radius: 1.0 };
    }
    let center = centres.iter().copied().sum::<Vec3>() / centres.len() as f32;
    let max = centres.iter().map(|c| c.distance(center)).fold(0.0f32, f32::max);
    let radius = if max > 0.0 { max * 1.1 } else { 1.0 };
    Normalization { center, radius }
}

/// At most this many paths are listed in an error.
const LIST_MAX: usize = 5;

fn list_paths<'a>(paths: impl ExactSizeIterator<Item = &'a Path>) -> String {
    let n = paths.len();
    let mut s = paths.take(LIST_MAX).map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ");
    if n > LIST_MAX {
        s.push_str(&format!(" and {} more", n - LIST_MAX));
    }
    s
}

/// Checks that every image exists (all of them, the missing ones reported together) and reads
/// each image's size from its header.
pub(crate) fn image_sizes(ref_file: &Path, paths: &[&Path]) -> Result<Vec<(u32, u32)>> {
    let missing: Vec<&Path> = paths.iter().copied().filter(|p| !p.is_file()).collect();
    if !missing.is_empty() {
        return Err(format_err(
            ref_file,
            format!("{} of {} images are missing: {}", missing.len(), paths.len(), list_paths(missing.into_iter())),
        ));
    }
    paths.iter().map(image_size).collect()
}

fn finish(source: &Path, format: DatasetFormat, loaded: Loaded, opts: &DatasetOptions) -> Result<Dataset> {
    let Loaded { views, sizes, points, mut warnings, has_test_split } = loaded;
    if views.is_empty() {
        return Err(format_err(source, "the dataset has no views"));
    }
    for (v, &(w, h)) in views.iter().zip(&sizes) {
        if (w, h) != (v.camera.width, v.camera.height) {
            return Err(format_err(
                &v.image_path,
                format!(
                    "image is {w}x{h} but {} says {}x{}: the images do not match the cameras (for smaller copies such as images_2, load the full-size images with the downscale option instead)",
                    v.size_from, v.camera.width, v.camera.height
                ),
            ));
        }
    }
    for v in &views {
        check_intrinsics(v)?;
    }
    let mut views: Vec<(RawView, (u32, u32))> = views.into_iter().zip(sizes).collect();
    views.sort_by(|a, b| a.0.name.cmp(&b.0.name));
    for pair in views.windows(2) {
        if pair[0].0.name == pair[1].0.name {
            return Err(format_err(&pair[1].0.ref_file, format!("two views use the same image {:?}", pair[1].0.name)));
        }
    }
    let n = views.len();
    let cameras: Vec<DatasetView> = views
        .into_iter()
        .enumerate()
        .map(|(i, (v, (w, h)))| {
            let is_eval = match (opts.eval_every, has_test_split) {
                (0, _) => false,
                (_, true) => v.is_test,
                (k, false) => i % k as usize == 0,
            };
            DatasetView {
                name: v.name,
                image_path: v.image_path,
                camera: downscale_camera(&v.camera, opts.downscale),
                is_eval,
                image_size: [w, h],
                mask_path: None,
            }
        })
        .collect();
    let mut cameras = cameras;
    if let Some(dir) = &opts.masks_dir {
        attach_masks(source, dir, &mut cameras)?;
    }
    if cameras.iter().all(|v| v.is_eval) {
        return Err(format_err(
            source,
            format!(
                "all {n} views are evaluation views (eval_every = {}), none is left to train on; use eval_every = 0",
                opts.eval_every
            ),
        ));
    }
    let centres: Vec<Vec3> = cameras.iter().filter(|v| !v.is_eval).map(|v| v.camera.position()).collect();
    let normalization = nerfpp_normalization(&centres);
    if centres.iter().all(|c| *c == centres[0]) {
        warnings.push("all training cameras are at one place; the scene radius is set to 1".into());
    }
    Ok(Dataset {
        source: source.to_path_buf(),
        format,
        cameras,
        points,
        normalization,
        background: opts.background,
        alpha_mask: opts.alpha_mask,
        warnings,
    })
}

/// A view's camera against what it means: positive finite focal lengths, the principal point
/// inside the image (`0 ≤ cx ≤ w`, `0 ≤ cy ≤ h`), a finite pose.
fn check_intrinsics(v: &RawView) -> Result<()> {
    let c = &v.camera;
    let (w, h) = (c.width as f32, c.height as f32);
    let problem = if !(c.fx.is_finite() && c.fy.is_finite() && c.fx > 0.0 && c.fy > 0.0) {
        Some(format!("focal lengths fx = {}, fy = {} must be positive", c.fx, c.fy))
    } else if !(c.cx.is_finite() && c.cy.is_finite() && (0.0..=w).contains(&c.cx) && (0.0..=h).contains(&c.cy)) {
        Some(format!("principal point (cx, cy) = ({}, {}) lies outside its {}x{} image", c.cx, c.cy, c.width, c.height))
    } else if !c.world_to_camera.is_finite() {
        Some("the pose is not finite".to_string())
    } else {
        None
    };
    match problem {
        Some(p) => Err(format_err(&v.ref_file, format!("view {:?}: {p}", v.name))),
        None => Ok(()),
    }
}

/// Where the mask of the image named `name` may be, in the order they are tried.
fn mask_candidates(dir: &Path, name: &str) -> Vec<PathBuf> {
    let rel = Path::new(name);
    let file = rel.file_name().map(PathBuf::from).unwrap_or_else(|| rel.to_path_buf());
    let mut out = Vec::new();
    for base in [rel.to_path_buf(), file] {
        for ext in ["png", "jpg", "jpeg", "PNG", "JPG", "JPEG"] {
            out.push(dir.join(base.with_extension(ext)));
        }
        let mut full = base.into_os_string();
        full.push(".png");
        out.push(dir.join(full));
    }
    out
}

/// Finds every view's mask in `dir` and checks its size against the image's (all missing
/// masks are reported together).
fn attach_masks(source: &Path, dir: &Path, views: &mut [DatasetView]) -> Result<()> {
    if !dir.is_dir() {
        return Err(format_err(dir, "the mask folder does not exist"));
    }
    let mut missing = Vec::new();
    for v in views.iter_mut() {
        v.mask_path = mask_candidates(dir, &v.name).into_iter().find(|p| p.is_file());
        if v.mask_path.is_none() {
            missing.push(dir.join(Path::new(&v.name).with_extension("png")));
        }
    }
    if !missing.is_empty() {
        return Err(format_err(
            source,
            format!(
                "{} of {} views have no mask in {} (looked for the image's name with .png/.jpg/.jpeg, also without \
                 its subfolder, and name + .png): {}",
                missing.len(),
                views.len(),
                dir.display(),
                list_paths(missing.iter().map(PathBuf::as_path))
            ),
        ));
    }
    for v in views.iter() {
        if let Some(path) = &v.mask_path {
            let (w, h) = image_size(path)?;
            if [w, h] != v.image_size {
                return Err(format_err(
                    path,
                    format!(
                        "mask is {w}x{h} but its image {} is {}x{}",
                        v.image_path.display(),
                        v.image_size[0],
                        v.image_size[1]
                    ),
                ));
            }
        }
    }
    Ok(())
}
