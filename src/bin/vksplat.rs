//! `vksplat`: the command-line front end. Thin: parses arguments, calls the library, prints.
//! Every failure is printed as `error: ...` with exit status 1; nothing here panics on input.
//! A training run stopped by SIGINT, SIGTERM or SIGHUP saves a checkpoint and a PLY and exits
//! 130, 143 or 129. Output goes through `say!` / `note!`, which never panic: a closed stdout
//! (`vksplat render ... | head -1`) silences the remaining lines, and the files are still written.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, AtomicI32, Ordering};

/// Set once a write to stdout failed (its reader is gone): later lines are dropped.
static STDOUT_GONE: AtomicBool = AtomicBool::new(false);
/// The first SIGINT / SIGTERM / SIGHUP received during training (0: none).
static INTERRUPTED_BY: AtomicI32 = AtomicI32::new(0);

/// `println!` that never panics: a closed stdout drops the line (and every later one).
macro_rules! say {
    ($($arg:tt)*) => { crate::say_line(format_args!($($arg)*)) };
}

/// `eprintln!` that never panics (a closed stderr, e.g. after SIGHUP, drops the line).
macro_rules! note {
    ($($arg:tt)*) => { crate::note_line(format_args!($($arg)*)) };
}

fn say_line(args: std::fmt::Arguments) {
    if STDOUT_GONE.load(Ordering::Relaxed) {
        return;
    }
    let mut out = std::io::stdout().lock();
    if writeln!(out, "{args}").and_then(|()| out.flush()).is_err() {
        STDOUT_GONE.store(true, Ordering::Relaxed);
    }
}

fn note_line(args: std::fmt::Arguments) {
    let mut err = std::io::stderr().lock();
    let _ = writeln!(err, "{args}");
}

#[path = "vksplat/avatar.rs"]
mod avatar;

use clap::{Parser, Subcommand};
use vksplat::camera::Camera;
use vksplat::io::{load_cameras_json, load_ply_detect, resized_camera, LoadedPly};
use vksplat::render::{GpuScene, RenderOptions, Renderer};
use vksplat::scene::SplatKind;
use vksplat::vk::{Context, ContextOptions, ProfileOverride};

#[derive(Parser)]
#[command(name = "vksplat", version, about = "Gaussian splatting on raw Vulkan compute")]
struct Cli {
    /// Vulkan device: index or name substring (default: discrete > integrated > CPU; env VKSPLAT_DEVICE).
    #[arg(long, global = true)]
    device: Option<String>,
    /// Enable the Khronos validation layer (env VKSPLAT_VALIDATION=1).
    #[arg(long, global = true)]
    validation: bool,
    /// Override a kernel-shape knob of the device profile, e.g. `--tune blend_wg=16`
    /// (repeatable, all on one side of the subcommand; `vksplat info` lists the keys and the
    /// device's values).
    #[arg(long, global = true, value_name = "KEY=VALUE")]
    tune: Vec<String>,
    /// Upper bound in seconds on any wait for the GPU; a hang becomes an error (default 300).
    #[arg(long, global = true, value_name = "SECONDS")]
    fence_timeout: Option<f64>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print the chosen device's name, driver, subgroup size and operations, limits, float
    /// atomics, and its kernel profile (the shapes `--tune` overrides); with a scene, first its
    /// kind (3DGS or 2DGS), Gaussian count, SH degree and bounds.
    Info {
        /// A 3DGS (Inria) or 2DGS (surfel) PLY, a .splat or an .spz to describe.
        scene: Option<PathBuf>,
    },
    /// Render a 3DGS or 2DGS (surfel) PLY, a .splat or an .spz to an image: .exr (R, G, B, A, Z = expected depth,
    /// Zmed = median depth; for surfels also N.x, N.y, N.z = camera-frame rendered normal and
    /// distortion; f32) or .png (8-bit RGB).
    Render(RenderArgs),
    /// Look at a scene (PLY, .splat or .spz) in a window: drag = orbit / look, right-drag = pan,
    /// wheel = zoom, W A S D Q E = move, Tab = orbit <-> fly, N / P = next / previous cameras.json
    /// view, 1-9 = view k, R = first camera, Esc = quit. The title shows the frame time.
    #[cfg(feature = "viewer")]
    View(ViewArgs),
    /// Train a 3DGS scene (or, with --mode 2dgs, 2DGS surfels) on a dataset; writes the original trainer's output layout.
    Train(Box<TrainArgs>),
    /// Render a scene from a dataset's views and report PSNR / SSIM / L1 per view and mean; with
    /// --objects also the segmentation's mean IoU (background 0 included) and pixel accuracy.
    Eval(EvalArgs),
    /// Extract a mesh: render the median depth of every view, fuse it into a TSDF volume on the
    /// GPU, marching cubes, write a binary PLY mesh with vertex colours.
    Mesh(MeshArgs),
    /// Per-pixel object ids of a scene trained with --objects: the identity codes rendered from
    /// a camera, the classifier (classifier.npz beside the scene) per pixel, the argmax id
    /// (0 where the accumulated alpha is below 0.5), written as an 8-bit grey PNG.
    Segment(SegmentArgs),
    /// Object extraction from a scene trained with --objects: keep (or with --remove drop) the Gaussians whose
    /// classifier probability summed over --ids exceeds --threshold; writes a PLY.
    Extract(ExtractArgs),
    /// Convert a scene file by extension: .ply (Inria 3DGS or 2DGS), .splat (antimatter15) or .spz
    /// (Niantic SPZ, written as version 3). .splat keeps SH degree 0 only; extra attributes are
    /// dropped (a note says so); a 2DGS scene can only be written as .ply. Needs no device.
    Convert {
        /// The scene to read (.ply, .splat or .spz).
        input: PathBuf,
        /// The file to write (.ply, .splat or .spz).
        output: PathBuf,
    },
    /// Lift 2D feature maps into the Gaussians (GeoNVS): each Gaussian's feature is the
    /// blend-weight-weighted mean of the features of the pixels it contributes to over the views,
    /// L2-normalised; the PLY gains feat_0 .. feat_{C-1} (render them with render --features).
    LiftFeatures(LiftArgs),
    /// Refine a base scene (e.g. a feed-forward model's prediction) with a residual Gaussian
    /// adapter (UFV-Splatter): a small per-Gaussian MLP trained on the dataset's views adds
    /// residuals to the positions, scales, rotations, opacities and DC colours; the base stays
    /// fixed. Writes OUT/point_cloud/iteration_<N>/point_cloud.ply and OUT/adapter.npz; with
    /// --adapter, applies trained weights to the base without training (no dataset needed).
    Adapt(AdaptArgs),
    /// Skeleton-driven avatars: make-dataset (film a rigged glTF), train, export (a posed frame
    /// as a PLY).
    Avatar {
        #[command(subcommand)]
        what: avatar::AvatarCommand,
    },
    /// Benchmark one pass with GPU timestamps.
    Bench {
        #[command(subcommand)]
        what: BenchWhat,
    },
}

#[derive(clap::Args)]
struct SegmentArgs {
    /// The scene: a PLY with identity codes (obj_dc_0 ...), e.g. OUTDIR/point_cloud/iteration_N/point_cloud.ply.
    scene: PathBuf,
    /// A 3DGS cameras.json (e.g. OUTDIR/cameras.json).
    #[arg(long, visible_alias = "cameras")]
    camera: PathBuf,
    /// Which camera of --camera to use (0-based position in the list).
    #[arg(long, visible_alias = "view", default_value_t = 0)]
    camera_index: usize,
    /// The ids: an 8-bit grey PNG, value = object id.
    #[arg(short, long)]
    output: PathBuf,
    /// Also a picture of the ids (a distinct hue per id, black for 0), 8-bit RGB PNG.
    #[arg(long, value_name = "FILE")]
    color: Option<PathBuf>,
    /// The classifier (default: classifier.npz beside the scene).
    #[arg(long, value_name = "FILE")]
    classifier: Option<PathBuf>,
}

#[derive(clap::Args)]
struct ExtractArgs {
    /// The scene: a PLY with identity codes (obj_dc_0 ...), or a training output folder (its
    /// latest point_cloud/iteration_N/point_cloud.ply).
    scene: PathBuf,
    /// Object ids, comma-separated (e.g. 4,5).
    #[arg(long, value_delimiter = ',', required = true)]
    ids: Vec<u32>,
    /// A Gaussian is selected when its probability summed over --ids is above this.
    #[arg(long, default_value_t = vksplat::train::extract::DEFAULT_EXTRACT_THRESHOLD)]
    threshold: f32,
    /// Keep the Gaussians that are not selected (object removal).
    #[arg(long)]
    remove: bool,
    /// Also select the Gaussians inside the selection's hull (a 26-DOP of the selected centres, which contains their
    /// convex hull).
    #[arg(long)]
    hull: bool,
    /// The output PLY.
    #[arg(short, long)]
    output: PathBuf,
    /// The classifier (default: classifier.npz beside the scene).
    #[arg(long, value_name = "FILE")]
    classifier: Option<PathBuf>,
}

#[derive(clap::Args)]
struct TrainArgs {
    /// The dataset: a COLMAP model folder, a NeRF-synthetic folder or a transforms.json.
    dataset: PathBuf,
    /// Output folder: point_cloud/iteration_<N>/point_cloud.ply, cameras.json, cfg_args, ckpt.
    #[arg(short, long)]
    output: PathBuf,
    /// Training iterations.
    #[arg(long, default_value_t = 30_000)]
    iters: u32,
    /// Maximum SH degree (raised by one every --sh-increase-every iterations).
    #[arg(long, default_value_t = 3)]
    sh_degree: u32,
    /// Image downscale factor (1, 2, 4, 8).
    #[arg(long, default_value_t = 1)]
    downscale: u32,
    /// Evaluate on the held-out views every K iterations (0 = at the end only).
    #[arg(long, default_value_t = 0)]
    eval_every: u32,
    /// Save a PLY and a checkpoint every K iterations (0 = at the end only).
    #[arg(long, default_value_t = 0)]
    save_every: u32,
    /// Upper bound on the Gaussian count (default 3000000; with --strategy mcmc the budget the
    /// scene grows to, 5 % per refinement, default 1000000 as gsplat's cap_max).
    #[arg(long)]
    max_gaussians: Option<u32>,
    /// Densification strategy: default (3DGS: clone, split and prune by gradient, opacity
    /// resets) or mcmc (3DGS as Markov chain Monte Carlo, gsplat's MCMCStrategy: dead Gaussians
    /// relocated onto live ones, growth up to --max-gaussians, position noise, opacity and
    /// scale regularisers; starts at opacity 0.5 and 0.1 × the kNN scale; refines until 25000).
    #[arg(long, value_enum, default_value = "default")]
    strategy: StrategyArg,
    /// Initial opacity of the Gaussians of a new run (default 0.1; with --strategy mcmc 0.5).
    #[arg(long, value_name = "O")]
    init_opacity: Option<f32>,
    /// Initial scales of a new run as a factor of the mean distance to the 3 nearest points
    /// (default 1; with --strategy mcmc 0.1).
    #[arg(long, value_name = "F")]
    init_scale: Option<f32>,
    /// MCMC: weight of the mean opacity in the loss (default 0.01).
    #[arg(long, value_name = "λ")]
    opacity_reg: Option<f32>,
    /// MCMC: weight of the mean scale in the loss (default 0.01).
    #[arg(long, value_name = "λ")]
    scale_reg: Option<f32>,
    /// MCMC: position noise scale, times the position learning rate (default 5e5).
    #[arg(long, value_name = "F")]
    mcmc_noise_lr: Option<f32>,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Continue from a checkpoint (OUTDIR/ckpt). It must come from the same dataset (views and
    /// sizes) and be at most at --iters.
    #[arg(long)]
    resume: Option<PathBuf>,
    /// Replace the run already in the output folder: its point_cloud/iteration_* and
    /// eval/iteration_* folders and its checkpoint are removed before training (without it, a
    /// folder holding another run is an error). With --resume, only those past the checkpoint.
    #[arg(long)]
    overwrite: bool,
    /// Bit-identical runs for the same seed and data (fixed-order gradient reduction).
    #[arg(long)]
    deterministic: bool,
    /// Hold out no views (train on all of them).
    #[arg(long)]
    no_eval_split: bool,
    /// Composite RGBA images over white and render on white.
    #[arg(long)]
    white_background: bool,
    /// Load cameras with lens distortion as if they were pinhole (approximate).
    #[arg(long)]
    allow_distortion: bool,
    /// Densify every K iterations (3DGS: 100; 0 = never), at iterations strictly between
    /// --densify-from and --densify-until (Inria's window: 600 .. 14900 by default).
    #[arg(long, default_value_t = 100)]
    densify_every: u32,
    /// Densification starts after this iteration (with --white-background, opacities are also
    /// reset at it, as Inria's trainer does).
    #[arg(long, default_value_t = 500)]
    densify_from: u32,
    /// Densification and opacity resets stop before this iteration (default 15000; with
    /// --strategy mcmc 25000).
    #[arg(long)]
    densify_until: Option<u32>,
    /// Number of random initial points when the dataset has no SfM points (at most
    /// --max-gaussians).
    #[arg(long, default_value_t = 100_000)]
    init_points: usize,
    /// `random:N`: start from N random points in the training cameras' joint view volume even
    /// when the dataset has SfM points (the sparse-view papers' random initialisation).
    #[arg(long, value_name = "random:N", value_parser = parse_init)]
    init: Option<usize>,
    /// Train on K views picked evenly from the sorted training views (FSGS / DNGaussian's LLFF
    /// protocol: 3, after the every-8th held-out split); the other training views are dropped.
    #[arg(long, value_name = "K")]
    train_views: Option<usize>,
    /// After the first opacity reset, prune Gaussians whose screen radius exceeded PX pixels
    /// since the last densification (0 = off, as Inria's released code behaves; the paper states 20).
    #[arg(long, value_name = "PX", default_value_t = 0.0)]
    max_screen_size: f32,
    /// Print GPU time per pass (mean ms per iteration over the run: forward stages, loss and
    /// backward passes, Adam, densification) and the GPU memory held (bytes per Gaussian, per
    /// pixel, per intersection, at the run's largest point).
    #[arg(long)]
    profile: bool,
    /// Raise the active SH degree by one every K iterations.
    #[arg(long, value_name = "K", default_value_t = 1000)]
    sh_increase_every: u32,
    /// Weight λ of the SSIM term: loss = (1 − λ) L1 + λ (1 − SSIM).
    #[arg(long, value_name = "λ", default_value_t = 0.2)]
    lambda_dssim: f32,
    /// Weight of the high-frequency loss: an L1 between the Haar wavelet detail bands of render
    /// and target (--hf-levels levels), added to the photometric loss; pulls training towards
    /// the target's edges and texture. 0 = off.
    #[arg(long, value_name = "λ", default_value_t = 0.0)]
    lambda_hf: f32,
    /// Levels of the high-frequency loss's Haar pyramid (1..=8).
    #[arg(long, value_name = "L", default_value_t = 3)]
    hf_levels: u32,
    /// Initial position learning rate (× scene extent), decayed exponentially to the final one.
    #[arg(long, default_value_t = 1.6e-4)]
    position_lr_init: f64,
    /// Final position learning rate (× scene extent), reached at --position-lr-max-steps.
    #[arg(long, default_value_t = 1.6e-6)]
    position_lr_final: f64,
    #[arg(long, default_value_t = 30_000)]
    position_lr_max_steps: u32,
    /// Do not write the side-by-side eval PNGs (OUTDIR/eval/iteration_<N>/).
    #[arg(long)]
    no_eval_images: bool,
    #[command(flatten)]
    masks: MaskArgs,
    /// Train 3D Gaussians (3dgs) or 2DGS surfels (2dgs: hbb1/2d-gaussian-splatting's train.py
    /// with its defaults: opacity lr 0.05, opacity pruning below 0.05, the surface losses
    /// below; the output PLY has scale_0, scale_1 and no scale_2).
    #[arg(long, value_enum, default_value = "3dgs")]
    mode: Mode,
    /// Antialiased mode (Mip-Splatting's 2D filter, gsplat's rasterize_mode="antialiased"):
    /// opacities compensated for the 0.3 px low-pass dilation, so zoomed-out views do not
    /// bloat. Render and evaluate the result with --antialiased too. 3DGS only.
    #[arg(long)]
    antialiased: bool,
    /// 2DGS: weight of the normal-consistency loss (default 0.05).
    #[arg(long, value_name = "λ")]
    lambda_normal: Option<f32>,
    /// 2DGS: weight of the depth-distortion loss (default 0, for unbounded scenes; 2DGS uses
    /// 100 to 1000 for objects such as DTU).
    #[arg(long, value_name = "λ")]
    lambda_dist: Option<f32>,
    /// 2DGS: the normal loss is on after this iteration (default 7000).
    #[arg(long, value_name = "ITER")]
    normal_from: Option<u32>,
    /// 2DGS: the distortion loss is on after this iteration (default 3000).
    #[arg(long, value_name = "ITER")]
    dist_from: Option<u32>,
    /// 2DGS: surface depth for the normal from depth, (1 − r)·expected + r·median (default 0 =
    /// expected depth, for unbounded scenes; 1 = median depth, for objects).
    #[arg(long, value_name = "r")]
    depth_ratio: Option<f32>,
    /// Depth priors: DIR holds one map per training view, <image stem>.png (16-bit grey),
    /// .npy (float32 H×W) or .exr (channel Z, else Y), at the training resolution or resized to
    /// it (bilinear); values ≤ 0 mark pixels without a prior. With 3DGS or --mode 2dgs,
    /// --features or --objects.
    #[arg(long, value_name = "DIR")]
    depth: Option<PathBuf>,
    /// What the maps hold: disparity (relative inverse depth, as monocular estimators give) or
    /// depth.
    #[arg(long, value_enum, requires = "depth", default_value = "disparity")]
    depth_kind: DepthKindArg,
    /// pearson (FSGS), patch-pearson (DNGaussian / SparseGS: 5-17 px patches plus the global
    /// term) or aligned (Inria 2024: inverse-depth L1 after a per-image scale and offset from
    /// sparse/0/depth_params.json, else fitted to the SfM points; weight 1 -> 0.01).
    #[arg(long, value_enum, requires = "depth", default_value = "pearson")]
    depth_loss: DepthLossArg,
    /// Weight of the depth loss (default: pearson 0.05, patch-pearson 1 times 0.05 global +
    /// 0.15 local, aligned 1).
    #[arg(long, value_name = "λ", requires = "depth")]
    lambda_depth: Option<f32>,
    /// Feature distillation (Feature 3DGS): DIR holds one <image stem>.npy per training view,
    /// float32 or float16 of shape (C, h, w) at any resolution (the render is resized to it
    /// bilinearly, align_corners=True). The PLY gains feat_0 .. feat_{C-1}.
    #[arg(long, value_name = "DIR")]
    features: Option<PathBuf>,
    /// Weight of the feature loss beside the photometric loss.
    #[arg(long, value_name = "λ", requires = "features")]
    lambda_feature: Option<f32>,
    /// The feature loss: l1 (Feature 3DGS) or cosine (1 − cosine similarity per pixel).
    #[arg(long, value_enum, requires = "features")]
    feature_loss: Option<FeatureLossArg>,
    /// Render C feature channels and train a 1x1 decoder C -> the targets' channels (its own Adam,
    /// lr 1e-4; Feature 3DGS's speed-up mode); saved beside each PLY as feature_decoder.npy.
    #[arg(long, value_name = "C", requires = "features")]
    feature_decoder: Option<u32>,
    /// Identity training (Gaussian Grouping): DIR holds one <image stem>.png object mask per
    /// training view (8-bit grey or palette PNG, value = object id, 0 = background; at the
    /// training resolution or an integer multiple, downscaled by the top-left pixel of each
    /// block). Default with --identity-dim, --num-classes or --lambda-identity: <dataset>/object_mask.
    /// The PLY gains obj_dc_0 .. obj_dc_{D-1}, classifier.npz is saved beside it.
    #[arg(long, value_name = "DIR")]
    objects: Option<PathBuf>,
    /// Width D of the per-Gaussian identity codes (default 16).
    #[arg(long, value_name = "D")]
    identity_dim: Option<u32>,
    /// Classes K of the identity classifier (default: the largest id in the masks + 1, at least 2; at most 256).
    #[arg(long, value_name = "K")]
    num_classes: Option<u32>,
    /// Weight of the identity loss (cross-entropy over ln K) beside the photometric loss (default 1).
    #[arg(long, value_name = "λ")]
    lambda_identity: Option<f32>,
    /// With --objects: Gaussian Grouping's 3D consistency term (KL between the classifier's softmaxes of each of 1,000
    /// sampled Gaussians and its 5 nearest by centre) every N iterations (default 5; 0 = off).
    #[arg(long, value_name = "N")]
    identity_3d_every: Option<u32>,
    /// Weight of the 3D consistency term (default 2).
    #[arg(long, value_name = "λ")]
    lambda_identity_3d: Option<f32>,
    /// Target-specific training (TSGaussian; needs --objects): object ids, comma-separated (e.g.
    /// 4,5,8), each present in some mask. Other ids become background 0, the images' non-target
    /// pixels the background colour (only the targets are learnt; K still covers ids up to the
    /// largest target), and from --semantic-densify-from only Gaussians whose classifier
    /// probability of some target is above 0.3 are densified, the others pruned at each
    /// densification step.
    #[arg(long, value_delimiter = ',', value_name = "IDS")]
    targets: Vec<u32>,
    /// With --targets: the first iteration of semantic densification (default 3000).
    #[arg(long, value_name = "N")]
    semantic_densify_from: Option<u32>,
}

/// `--depth-kind`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum DepthKindArg {
    Disparity,
    Depth,
}

/// `--depth-loss`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum DepthLossArg {
    Pearson,
    PatchPearson,
    Aligned,
}

/// `--feature-loss`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum FeatureLossArg {
    L1,
    Cosine,
}

/// Loss masks (train) / metric masks (eval).
#[derive(clap::Args)]
struct MaskArgs {
    /// Folder of per-image masks (same file stems as the images, .png/.jpg/.jpeg, or the image
    /// name + .png; full-resolution size): pixels whose mask is 0 are left out of the loss and
    /// the metrics.
    #[arg(long, value_name = "DIR")]
    masks: Option<PathBuf>,
    /// Use each RGBA image's alpha as its mask (pixels with alpha 0 are left out); the image is
    /// still composited over the background (--white-background) for partially transparent pixels.
    #[arg(long)]
    alpha_mask: bool,
}

#[derive(clap::Args)]
struct LiftArgs {
    /// The scene: a 3DGS or 2DGS PLY, a .splat or an .spz.
    scene: PathBuf,
    /// The views: a dataset (COLMAP, NeRF-synthetic, transforms.json; its training views, or all
    /// with --views all) or a 3DGS cameras.json (every camera).
    dataset: PathBuf,
    /// One <image stem>.npy per view: float32 or float16 of shape (C, h, w), any resolution (each
    /// view is rendered at its map's size).
    #[arg(long, value_name = "DIR")]
    features: PathBuf,
    /// The PLY to write (the scene plus feat_0 .. feat_{C-1}; existing features are replaced).
    #[arg(short, long)]
    output: PathBuf,
    /// Which dataset views: train (the trainer's split) or all.
    #[arg(long, value_enum, default_value_t = MeshViews::Train)]
    views: MeshViews,
    /// Load cameras with lens distortion as if they were pinhole (approximate).
    #[arg(long)]
    allow_distortion: bool,
}

#[derive(clap::Args)]
struct AdaptArgs {
    /// The base scene: a 3DGS or 2DGS PLY, a .splat or an .spz (features feat_* in it, e.g. from
    /// lift-features, are fed to the adapter).
    base: PathBuf,
    /// The training views: a COLMAP model folder, a NeRF-synthetic folder or a transforms.json
    /// (its training split). Not needed with --adapter.
    dataset: Option<PathBuf>,
    /// The output folder (created; an existing adapter.npz in it is not overwritten).
    #[arg(short, long)]
    output: PathBuf,
    /// Apply this trained adapter.npz instead of training one.
    #[arg(long, value_name = "NPZ")]
    adapter: Option<PathBuf>,
    /// Lift these per-view feature maps (<image stem>.npy, as lift-features) into the base first
    /// and feed them to the adapter.
    #[arg(long, value_name = "DIR")]
    features: Option<PathBuf>,
    #[arg(long, default_value_t = 1000)]
    iters: u32,
    /// Adam's learning rate (decays to a tenth by the last iteration).
    #[arg(long, default_value_t = 1e-3)]
    lr: f32,
    /// Hidden layer widths, comma-separated (1 to 3 layers of at most 64).
    #[arg(long, value_delimiter = ',', default_value = "64,64")]
    hidden: Vec<u32>,
    /// Weight of 1 - SSIM in the photometric loss.
    #[arg(long, value_name = "λ", default_value_t = 0.2)]
    lambda_dssim: f32,
    /// Weight of the high-frequency loss (as train's --lambda-hf). 0 = off.
    #[arg(long, value_name = "λ", default_value_t = 0.0)]
    lambda_hf: f32,
    /// Levels of the high-frequency loss's Haar pyramid (1..=8).
    #[arg(long, value_name = "L", default_value_t = 3)]
    hf_levels: u32,
    /// Positional-encoding frequencies of the position input.
    #[arg(long, default_value_t = 4)]
    frequencies: u32,
    /// Image downscale factor (1, 2, 4, 8).
    #[arg(long, default_value_t = 1)]
    downscale: u32,
    /// Composite RGBA images (NeRF-synthetic) over white instead of black.
    #[arg(long)]
    white_background: bool,
    /// Load cameras with lens distortion as if they were pinhole (approximate).
    #[arg(long)]
    allow_distortion: bool,
    /// The deterministic backward: the same weights run to run.
    #[arg(long)]
    deterministic: bool,
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

#[derive(clap::Args)]
struct EvalArgs {
    /// A 3DGS or 2DGS PLY (the kind is read from the file), or a training output folder (its
    /// latest point_cloud/iteration_<N>/point_cloud.ply).
    scene: PathBuf,
    /// The dataset: a COLMAP model folder, a NeRF-synthetic folder or a transforms.json.
    dataset: PathBuf,
    /// Image downscale factor (1, 2, 4, 8), as for training.
    #[arg(long, default_value_t = 1)]
    downscale: u32,
    /// Which views: the held-out ones (every 8th, or the dataset's test split), the training
    /// ones, or all.
    #[arg(long, value_enum, default_value_t = Split::Eval)]
    split: Split,
    /// Composite RGBA images (NeRF-synthetic) over white instead of black.
    #[arg(long)]
    white_background: bool,
    /// Load cameras with lens distortion as if they were pinhole (approximate).
    #[arg(long)]
    allow_distortion: bool,
    /// Render in antialiased mode (for scenes trained with --antialiased; 3D Gaussians only).
    #[arg(long)]
    antialiased: bool,
    #[command(flatten)]
    masks: MaskArgs,
    /// Also score the segmentation (as `segment`: the argmax of the classifier over the rendered
    /// identity, 0 where the alpha is below 0.5) against DIR's object masks (one <image stem>.png
    /// per evaluated view, as for `train --objects`, downscaled the same way): mean IoU over the
    /// ids present in the predictions or the masks, background 0 included, each IoU counted over
    /// all evaluated pixels; and pixel accuracy. The scene needs identity codes and a classifier.
    #[arg(long, value_name = "DIR")]
    objects: Option<PathBuf>,
    /// The classifier for --objects (default: classifier.npz beside the scene's PLY).
    #[arg(long, value_name = "FILE", requires = "objects")]
    classifier: Option<PathBuf>,
    /// TSGaussian's target evaluation: PSNR, SSIM and L1 over the pixels whose --objects mask id
    /// is one of these (comma-separated, e.g. 4,5; each present in some evaluated view's mask),
    /// on top of any --masks; views showing none of them are left out and listed.
    #[arg(long, value_delimiter = ',', value_name = "IDS", requires = "objects")]
    targets: Vec<u32>,
}

#[derive(clap::Args)]
struct MeshArgs {
    /// A 3DGS or 2DGS PLY, or a training output folder (its latest
    /// point_cloud/iteration_<N>/point_cloud.ply).
    scene: PathBuf,
    /// Depth from 3D Gaussians (3dgs) or from 2DGS surfels (2dgs: the median depth at the
    /// ray-splat intersections, what 2DGS meshes from). Default: what the PLY holds (2DGS PLYs
    /// have no scale_2).
    #[arg(long, value_enum)]
    mode: Option<Mode>,
    /// Mesh a 3DGS PLY as surfels (implies --mode 2dgs): each Gaussian's smallest axis is
    /// dropped and becomes the surfel normal.
    #[arg(long)]
    from_3dgs: bool,
    /// The views: a dataset (COLMAP model folder, NeRF-synthetic folder, transforms.json) or a
    /// 3DGS cameras.json (e.g. OUTDIR/cameras.json).
    dataset: PathBuf,
    /// Output mesh (.ply), written atomically.
    #[arg(short, long)]
    output: PathBuf,
    /// Voxel edge in world units (default: depth_trunc / 1024, coarsened to fit --max-voxels).
    #[arg(long)]
    voxel_size: Option<f64>,
    /// TSDF truncation distance (default: 5 voxels).
    #[arg(long)]
    sdf_trunc: Option<f64>,
    /// Ignore depths beyond this (default: 2x the smallest camera distance from the point the
    /// cameras look at, as 2DGS).
    #[arg(long)]
    depth_trunc: Option<f64>,
    /// Image downscale factor for the depth renders (1, 2, 4, 8).
    #[arg(long, default_value_t = 1)]
    downscale: u32,
    /// Which dataset views: the training ones (every 8th held out, as `train`) or all.
    #[arg(long, value_enum, default_value_t = MeshViews::Train)]
    views: MeshViews,
    /// Pixels with less coverage (1 - final transmittance) are not fused.
    #[arg(long, default_value_t = 0.5)]
    min_alpha: f32,
    /// Upper bound on the dense TSDF volume (20 bytes per voxel on the GPU; 1 ..= 2^32; above
    /// the default a note gives the memory it takes).
    #[arg(long, default_value_t = vksplat::mesh::DEFAULT_MAX_VOXELS)]
    max_voxels: u64,
    /// Drop connected components with fewer triangles (floaters); 0 keeps everything.
    #[arg(long, default_value_t = 0)]
    min_component_triangles: usize,
    /// Load cameras with lens distortion as if they were pinhole (approximate).
    #[arg(long)]
    allow_distortion: bool,
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum MeshViews {
    Train,
    All,
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Split {
    Eval,
    Train,
    All,
}

/// `--mode`: what the splats are.
/// The projection of orbit views (`render --projection`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum Projection {
    Pinhole,
    Orthographic,
    Fisheye,
}

impl Projection {
    fn model(self) -> vksplat::camera::CameraModel {
        use vksplat::camera::CameraModel;
        match self {
            Self::Pinhole => CameraModel::Pinhole,
            Self::Orthographic => CameraModel::Orthographic,
            Self::Fisheye => CameraModel::Fisheye { k: [0.0; 4] },
        }
    }
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum StrategyArg {
    Default,
    Mcmc,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum Mode {
    /// 3D Gaussians (3DGS).
    #[value(name = "3dgs")]
    Gaussian3d,
    /// 2D Gaussian surfels (2DGS).
    #[value(name = "2dgs")]
    Surfel2d,
}

#[cfg(feature = "viewer")]
#[derive(clap::Args)]
struct ViewArgs {
    /// The scene: an Inria 3DGS PLY, a 2DGS PLY, a .splat or an .spz (by extension).
    scene: PathBuf,
    /// Show as 3D Gaussians (3dgs) or as 2DGS surfels (2dgs). Default: what the PLY holds.
    #[arg(long, value_enum)]
    mode: Option<Mode>,
    /// Show a 3DGS PLY as surfels (implies --mode 2dgs).
    #[arg(long)]
    from_3dgs: bool,
    /// A 3DGS cameras.json whose views N / P / 1-9 jump to (default: cameras.json beside the
    /// scene or up to three folders above it, as the trainer lays them out).
    #[arg(long, visible_alias = "camera")]
    cameras: Option<PathBuf>,
    /// Start at this view of the cameras (0-based; default: an orbit view framing the scene).
    #[arg(long)]
    view: Option<usize>,
    /// Window width in pixels (default: the start view's, or 1280).
    #[arg(long)]
    width: Option<u32>,
    /// Window height in pixels (default: the start view's, or 720).
    #[arg(long)]
    height: Option<u32>,
    /// Orbit start: degrees around the up axis (world -y).
    #[arg(long, default_value_t = 30.0, allow_negative_numbers = true)]
    azimuth: f32,
    /// Orbit start: degrees above the horizon (-90 ..= 90).
    #[arg(long, default_value_t = 20.0, allow_negative_numbers = true)]
    elevation: f32,
    /// Background colour as r,g,b (0..1 each).
    #[arg(long, default_value = "0,0,0")]
    background: String,
    /// SH degree to evaluate (0..=3; default and maximum: the scene's).
    #[arg(long)]
    sh_degree: Option<u32>,
    /// Antialiased mode (for scenes trained with --antialiased). 3D Gaussians only.
    #[arg(long)]
    antialiased: bool,
    /// Close after N frames (tests, timing); with --screenshot the last one is saved.
    #[arg(long, value_name = "N")]
    frames: Option<u64>,
    /// After the last of --frames, write the window's image (8-bit RGB PNG, as `vksplat render`
    /// writes it; written atomically).
    #[arg(long, value_name = "FILE", requires = "frames")]
    screenshot: Option<PathBuf>,
    /// Present without waiting for vertical sync (MAILBOX or IMMEDIATE where offered), to see
    /// the frame time the engine alone takes.
    #[arg(long)]
    no_vsync: bool,
}

#[derive(clap::Args)]
struct RenderArgs {
    /// The scene: an Inria 3DGS PLY, a 2DGS PLY (no scale_2), a .splat or an .spz (by extension).
    scene: PathBuf,
    /// Render as 3D Gaussians (3dgs) or as 2DGS surfels (2dgs). Default: what the PLY holds.
    #[arg(long, value_enum)]
    mode: Option<Mode>,
    /// Render a 3DGS PLY as surfels (implies --mode 2dgs): each Gaussian's smallest axis is
    /// dropped and becomes the surfel normal. Without it a 3DGS PLY with --mode 2dgs is an
    /// error.
    #[arg(long)]
    from_3dgs: bool,
    /// Output image (.exr or .png); written atomically. With --orbit N > 1, view k goes to
    /// <stem>_<kkk>.<ext> next to it (out_000.exr, out_001.exr, ...).
    #[arg(short, long)]
    output: PathBuf,
    /// Image width in pixels, 1 ..= 16384 (default: the camera's, or 640 for the orbit view). With
    /// --camera, a different size rescales the focal lengths and principal point.
    #[arg(long)]
    width: Option<u32>,
    /// Image height in pixels (default: the camera's, or width * 3/4 for the orbit view).
    #[arg(long)]
    height: Option<u32>,
    /// A 3DGS cameras.json; without it the view orbits the scene's centre.
    #[arg(long, visible_alias = "cameras", conflicts_with = "orbit")]
    camera: Option<PathBuf>,
    /// Which camera of --camera to use (0-based position in the list).
    #[arg(long, visible_alias = "view", default_value_t = 0)]
    camera_index: usize,
    /// Render N orbit views, evenly spaced in azimuth starting at --azimuth.
    #[arg(long, value_name = "N")]
    orbit: Option<usize>,
    /// Orbit view: degrees around the up axis (world -y).
    #[arg(long, default_value_t = 30.0, allow_negative_numbers = true, conflicts_with = "camera")]
    azimuth: f32,
    /// Orbit view: degrees above the horizon (-90 ..= 90).
    #[arg(long, default_value_t = 20.0, allow_negative_numbers = true, conflicts_with = "camera")]
    elevation: f32,
    /// Orbit view: distance of the camera from the scene's centre (default: 2.2x the scene's
    /// 90th-percentile radius). The near plane always lies below the scene's nearest Gaussians.
    #[arg(long, allow_negative_numbers = true, conflicts_with = "camera")]
    distance: Option<f32>,
    /// Orbit view: the projection (a cameras.json view keeps its own). orthographic shows the
    /// scene centre's plane at the pinhole's scale (3D Gaussians and surfels); fisheye is
    /// equidistant (Kannala-Brandt without distortion; 3D Gaussians only).
    #[arg(long, value_enum, default_value_t = Projection::Pinhole, conflicts_with = "camera")]
    projection: Projection,
    /// Orbit view: horizontal field of view in degrees (pinhole and orthographic below 180,
    /// fisheye below 360).
    #[arg(long, default_value_t = 60.0, conflicts_with = "camera")]
    fov: f32,
    /// Background colour as r,g,b (0..1 each, e.g. 1,1,1 for white).
    #[arg(long, default_value = "0,0,0")]
    background: String,
    /// SH degree to evaluate (0..=3; default and maximum: the scene's).
    #[arg(long)]
    sh_degree: Option<u32>,
    /// PNG output: RGBA with alpha = 1 - final transmittance (default: RGB).
    #[arg(long)]
    png_alpha: bool,
    /// Antialiased mode (Mip-Splatting's 2D filter; for scenes trained with --antialiased).
    /// 3D Gaussians only.
    #[arg(long)]
    antialiased: bool,
    /// Also render the scene's `features` attribute (feat_0 .. feat_{C-1} in the PLY): an .exr
    /// output gains the channels feat.0 .. feat.{C-1}; with a .png output give --features-npy or
    /// --features-png.
    #[arg(long)]
    features: bool,
    /// Write the rendered features as a float32 .npy of shape (C, H, W) (implies --features;
    /// with --orbit N > 1, <stem>_<kkk>.npy per view).
    #[arg(long, value_name = "FILE")]
    features_npy: Option<PathBuf>,
    /// Write a PCA picture of the rendered features (first three principal components as RGB,
    /// 8-bit PNG; implies --features; with --orbit N > 1, <stem>_<kkk>.png per view).
    #[arg(long, value_name = "FILE")]
    features_png: Option<PathBuf>,
    /// Also write each pixel's first K contributing splats (1..=256) beside the output:
    /// <stem>.contrib_ids.npy (int32, H x W x K, the splat's index in the scene, -1 past the
    /// last) and <stem>.contrib_weights.npy (float32, H x W x K, blend weight alpha T, 0 there).
    #[arg(long, value_name = "K")]
    contributors: Option<u32>,
}

#[derive(Subcommand)]
enum BenchWhat {
    /// Radix sort of random u32 key / u32 value pairs against a single-threaded CPU sort.
    Sort {
        /// Number of pairs.
        #[arg(long, default_value_t = 1 << 20)]
        n: usize,
        /// Key bits to sort (1..=32).
        #[arg(long, default_value_t = 32)]
        bits: u32,
        /// Timed runs after two warm-up runs.
        #[arg(long, default_value_t = 10)]
        runs: usize,
        /// Also write the result as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Exclusive prefix scan of random u32 against a CPU loop.
    Scan {
        #[arg(long, default_value_t = 1 << 20)]
        n: usize,
        #[arg(long, default_value_t = 10)]
        runs: usize,
        #[arg(long)]
        json: Option<PathBuf>,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = run(cli);
    let signal = INTERRUPTED_BY.load(Ordering::SeqCst);
    match result {
        Err(e) => {
            note!("error: {e}");
            ExitCode::FAILURE
        }
        // Interrupted (and saved): 128 + the signal, as a shell reports a process it killed.
        Ok(()) if signal > 0 => ExitCode::from((128 + signal).clamp(0, 255) as u8),
        Ok(()) => ExitCode::SUCCESS,
    }
}

/// `--init random:N` (N ≥ 1).
fn parse_init(s: &str) -> Result<usize, String> {
    s.strip_prefix("random:")
        .and_then(|n| n.parse::<usize>().ok())
        .filter(|&n| n > 0)
        .ok_or_else(|| format!("--init {s:?}: expected random:N with N ≥ 1 (e.g. random:10000)"))
}

/// `--downscale`: the factors the image pipeline and the help promise.
fn check_downscale(d: u32) -> Result<(), String> {
    match d {
        1 | 2 | 4 | 8 => Ok(()),
        _ => Err(format!("--downscale {d}: must be one of 1, 2, 4, 8")),
    }
}

/// A signal's name for messages.
fn signal_name(signal: i32) -> String {
    use signal_hook::consts::{SIGHUP, SIGINT, SIGTERM};
    match signal {
        SIGINT => "SIGINT".into(),
        SIGTERM => "SIGTERM".into(),
        SIGHUP => "SIGHUP".into(),
        other => format!("signal {other}"),
    }
}

/// SIGINT, SIGTERM and SIGHUP set `stop` (the trainer finishes its step, saves a checkpoint and
/// a PLY, and returns); the first one is remembered for the exit status. Later ones only say
/// that the save is under way: the process ends when the save is done, never in the middle.
fn stop_on_signals(stop: std::sync::Arc<AtomicBool>) -> std::io::Result<()> {
    use signal_hook::consts::{SIGHUP, SIGINT, SIGTERM};
    let mut signals = signal_hook::iterator::Signals::new([SIGINT, SIGTERM, SIGHUP])?;
    std::thread::spawn(move || {
        for signal in signals.forever() {
            let first = INTERRUPTED_BY.compare_exchange(0, signal, Ordering::SeqCst, Ordering::SeqCst).is_ok();
            stop.store(true, Ordering::SeqCst);
            if first {
                note!(
                    "{}: stopping after this training step to save a checkpoint and a PLY, then exiting with status {} \
                     (another signal waits for the save)",
                    signal_name(signal),
                    128 + signal
                );
            } else {
                note!(
                    "{}: still saving; the program exits once the checkpoint and the PLY are written",
                    signal_name(signal)
                );
            }
        }
    });
    Ok(())
}

/// The output file checks every command runs before its work: the folder exists, the path
/// is no folder, the output is none of the inputs; stale temporary files of killed runs of
/// this program in that folder are removed.
fn check_output(path: &Path, inputs: &[(&str, &Path)]) -> vksplat::Result<()> {
    check_output_as(path, "-o", inputs)
}

/// [`check_output`] for the output of option `what`.
fn check_output_as(path: &Path, what: &str, inputs: &[(&str, &Path)]) -> vksplat::Result<()> {
    use vksplat::io::guard;
    guard::check_output_file(path, what)?;
    guard::refuse_overwriting_inputs(path, what, inputs)?;
    for stale in guard::remove_stale_temp_files(&guard::parent_dir(path))? {
        note!("removed {}, a temporary file of a run that was killed", stale.display());
    }
    Ok(())
}

fn context(cli: &Cli) -> vksplat::Result<std::sync::Arc<Context>> {
    Context::with_options(&context_options(cli)?)
}

/// The device options: the environment's, then the global flags.
fn context_options(cli: &Cli) -> vksplat::Result<ContextOptions> {
    let mut opts = ContextOptions::from_env();
    if cli.device.is_some() {
        opts.device = cli.device.clone();
    }
    opts.validation |= cli.validation;
    // clap keeps only the subcommand's occurrences of a global flag given on both sides.
    let given = std::env::args_os().filter(|a| a == "--tune" || a.to_string_lossy().starts_with("--tune=")).count();
    if given != cli.tune.len() {
        return Err(vksplat::Error::InvalidArgument(
            "--tune: give every --tune before the subcommand or every one after it, not both".into(),
        ));
    }
    // `--tune KEY=VALUE`: a known key and a value it takes (the error lists the keys).
    opts.tune = cli.tune.iter().map(|t| t.parse::<ProfileOverride>()).collect::<vksplat::Result<_>>()?;
    if let Some(secs) = cli.fence_timeout {
        if !(secs.is_finite() && secs > 0.0 && secs < 1e9) {
            return Err(vksplat::Error::InvalidArgument(format!(
                "--fence-timeout {secs}: expected a positive number of seconds"
            )));
        }
        opts.fence_timeout = std::time::Duration::from_secs_f64(secs);
    }
    Ok(opts)
}

/// `r,g,b` with three finite numbers.
fn parse_background(text: &str) -> Result<[f32; 3], String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    let bad = || format!("--background {text:?}: expected three comma-separated numbers, e.g. 0.5,0.5,0.5");
    if parts.len() != 3 {
        return Err(bad());
    }
    let mut rgb = [0.0f32; 3];
    for (v, p) in rgb.iter_mut().zip(&parts) {
        *v = p.parse::<f32>().map_err(|_| bad())?;
        if !(0.0..=1.0).contains(v) {
            return Err(format!("--background {text:?}: each of r, g, b must be in [0, 1]"));
        }
    }
    Ok(rgb)
}

/// The cameras `args` asks for, with the file each goes to: entry `--camera-index` of
/// `--camera` (optionally resized), or `--orbit N` (default 1) orbit views of the scene.
fn render_cameras(args: &RenderArgs, scene: &vksplat::scene::GaussianScene) -> Result<Vec<(Camera, PathBuf)>, String> {
    let size_ok = |v: Option<u32>, what: &str| match v {
        Some(n) if !(1..=16384).contains(&n) => Err(format!("--{what} {n}: must be 1..=16384")),
        _ => Ok(()),
    };
    size_ok(args.width, "width")?;
    size_ok(args.height, "height")?;
    if let Some(path) = &args.camera {
        let cams = load_cameras_json(path).map_err(|e| e.to_string())?;
        let n = cams.len();
        let named = cams.into_iter().nth(args.camera_index).ok_or_else(|| {
            format!(
                "--camera-index {}: {} holds {n} cameras (0..{})",
                args.camera_index,
                path.display(),
                n.saturating_sub(1)
            )
        })?;
        let cam = named.camera;
        let (w, h) = (args.width.unwrap_or(cam.width), args.height.unwrap_or(cam.height));
        say!("camera: {} index {} ({:?}), {w}x{h}", path.display(), args.camera_index, named.name);
        return Ok(vec![(resized_camera(&cam, w, h), args.output.clone())]);
    }
    let views = args.orbit.unwrap_or(1);
    if views == 0 || views > 100_000 {
        return Err(format!("--orbit {views}: must be 1..=100000"));
    }
    let w = args.width.unwrap_or(640);
    let h = args.height.unwrap_or((w * 3 / 4).max(1));
    if !args.azimuth.is_finite() {
        return Err(format!("--azimuth {}: must be a finite number of degrees", args.azimuth));
    }
    if !(-90.0..=90.0).contains(&args.elevation) {
        return Err(format!("--elevation {}: must be -90..=90 degrees", args.elevation));
    }
    let model = args.projection.model();
    let orbit = |azimuth: f32| {
        scene
            .framed_orbit_camera_with(w, h, azimuth, args.elevation, args.distance, args.fov, model)
            .map_err(|e| format!("{}: {e}", args.scene.display()))
    };
    let first = orbit(args.azimuth)?;
    say!(
        "camera: {views} {} orbit view(s) around the scene centre from azimuth {}°, elevation {}°, {w}x{h}, near plane {}",
        model.name(),
        args.azimuth,
        args.elevation,
        first.near
    );
    (0..views)
        .map(|k| {
            let azimuth = args.azimuth + 360.0 * k as f32 / views as f32;
            let path = view_path(&args.output, k, views);
            let camera = orbit(azimuth);
            camera.map(|c| (c, path))
        })
        .collect::<Result<Vec<_>, String>>()
}

/// The contributor maps of the image `path`: `<stem>.contrib_ids.npy`, `<stem>.contrib_weights.npy`
/// beside it.
fn contributor_paths(path: &Path) -> [PathBuf; 2] {
    let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    ["ids", "weights"].map(|what| path.with_file_name(format!("{stem}.contrib_{what}.npy")))
}

/// The file of view `k` of `views` for the output `path`: `path` itself for a single view, else
/// `<stem>_<kkk>.<ext>` beside it.
fn view_path(path: &Path, k: usize, views: usize) -> PathBuf {
    if views == 1 {
        return path.to_path_buf();
    }
    let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let ext = path.extension().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    path.with_file_name(format!("{stem}_{k:03}.{ext}"))
}

/// Whether `path` ends in `.ext` (any case).
fn has_extension(path: &Path, ext: &str) -> bool {
    path.extension().and_then(|e| e.to_str()).is_some_and(|e| e.eq_ignore_ascii_case(ext))
}

/// Loads `path` as `mode` (None: whatever the file holds; `--from-3dgs` implies 2dgs) and
/// prints the loader's warnings.
fn load_scene(path: &std::path::Path, mode: Option<Mode>, from_3dgs: bool) -> Result<LoadedPly, String> {
    let kind = match (mode, from_3dgs) {
        (Some(Mode::Gaussian3d), true) => {
            return Err("--from-3dgs converts a 3DGS PLY to surfels; it cannot go with --mode 3dgs".into())
        }
        (Some(Mode::Gaussian3d), false) => Some(SplatKind::Gaussian3d),
        (Some(Mode::Surfel2d), _) | (None, true) => Some(SplatKind::Surfel2d),
        (None, false) => None,
    };
    let loaded = match kind {
        Some(kind) => vksplat::io::load_scene_as(path, kind, from_3dgs),
        None => vksplat::io::load_scene(path),
    }
    .map_err(|e| e.to_string())?;
    for w in &loaded.warnings {
        note!("warning: {}: {w}", path.display());
    }
    Ok(loaded)
}

fn render(ctx: &std::sync::Arc<Context>, args: &RenderArgs) -> Result<(), Box<dyn std::error::Error>> {
    let background = parse_background(&args.background)?;
    if let Some(d) = args.sh_degree {
        if d > 3 {
            return Err(format!("--sh-degree {d}: must be 0..=3").into());
        }
    }
    let png = match args.output.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref() {
        Some("exr") => false,
        Some("png") => true,
        _ => return Err(format!("{}: the output must end in .exr or .png", args.output.display()).into()),
    };
    let mut inputs: Vec<(&str, &Path)> = vec![("scene", args.scene.as_path())];
    if let Some(c) = &args.camera {
        inputs.push(("--camera file", c.as_path()));
    }
    check_output(&args.output, &inputs)?;
    // The feature outputs: their kind, their folders, distinct from the inputs and each other.
    let feature_files = [("--features-npy", &args.features_npy, "npy"), ("--features-png", &args.features_png, "png")];
    let want_features = args.features || feature_files.iter().any(|(_, p, _)| p.is_some());
    if args.features && png && feature_files.iter().all(|(_, p, _)| p.is_none()) {
        return Err(format!(
            "--features with the .png output {}: a PNG holds only the colour; give --features-npy FILE and/or \
             --features-png FILE, or render to .exr (channels feat.0 ...)",
            args.output.display()
        )
        .into());
    }
    let mut written: Vec<(&str, &Path)> = vec![("-o output", args.output.as_path())];
    for (flag, path, ext) in feature_files {
        let Some(path) = path else { continue };
        if !has_extension(path, ext) {
            return Err(format!("{flag} {}: the file must end in .{ext}", path.display()).into());
        }
        check_output_as(path, flag, &inputs)?;
        vksplat::io::guard::refuse_overwriting_inputs(path, flag, &written)?;
        written.push((flag, path.as_path()));
    }
    let loaded = load_scene(&args.scene, args.mode, args.from_3dgs)?;
    let kind = loaded.kind;
    let scene = loaded.scene;
    let feature_channels =
        scene.extra.iter().find(|a| a.spec.name == vksplat::attributes::FEATURES).map(|a| a.spec.width);
    if want_features && feature_channels.is_none() {
        return Err(format!(
            "{}: has no features attribute (feat_0 ... properties), so --features has nothing to render; train one \
             with `vksplat train --features DIR`",
            args.scene.display()
        )
        .into());
    }
    say!(
        "scene: {} ({} {}, SH degree {})",
        args.scene.display(),
        scene.len(),
        if kind == SplatKind::Surfel2d { "surfels" } else { "Gaussians" },
        scene.sh_degree
    );
    let views = render_cameras(args, &scene)?;
    for (_, path) in &views {
        vksplat::io::guard::refuse_overwriting_inputs(path, "-o", &inputs)?;
    }
    // Per view: (npy, png) feature files, numbered as the images.
    let feature_paths: Vec<(Option<PathBuf>, Option<PathBuf>)> = (0..views.len())
        .map(|k| {
            let numbered = |p: &Option<PathBuf>| p.as_ref().map(|p| view_path(p, k, views.len()));
            (numbered(&args.features_npy), numbered(&args.features_png))
        })
        .collect();
    let images: Vec<(&str, &Path)> = views.iter().map(|(_, p)| ("-o output", p.as_path())).collect();
    for (npy, fpng) in &feature_paths {
        for (flag, path) in [("--features-npy", npy), ("--features-png", fpng)] {
            if let Some(path) = path {
                vksplat::io::guard::refuse_overwriting_inputs(path, flag, &inputs)?;
                vksplat::io::guard::refuse_overwriting_inputs(path, flag, &images)?;
            }
        }
    }
    if let Some(k) = args.contributors {
        if !(1..=vksplat::render::MAX_CONTRIBUTORS).contains(&k) {
            return Err(format!("--contributors {k}: must be 1..={}", vksplat::render::MAX_CONTRIBUTORS).into());
        }
        for (_, path) in &views {
            for file in contributor_paths(path) {
                check_output_as(&file, "--contributors", &inputs)?;
                vksplat::io::guard::refuse_overwriting_inputs(&file, "--contributors", &inputs)?;
            }
        }
    }
    let gpu_scene = GpuScene::upload_as(ctx, &scene, kind)?;
    let mut renderer = Renderer::new(ctx)?;
    let options =
        RenderOptions { background, active_sh_degree: args.sh_degree, poison: false, antialiased: args.antialiased };
    if let Some(c) = feature_channels.filter(|_| want_features) {
        say!("features: {c} channels");
    }
    for ((camera, path), (npy, fpng)) in views.iter().zip(&feature_paths) {
        let out = if want_features {
            let input = vksplat::render::FeatureInput::of_scene(&gpu_scene)?;
            renderer.render_features(&gpu_scene, camera, &options, &input)?
        } else {
            renderer.render(&gpu_scene, camera, &options)?
        };
        if out.num_intersections == 0 {
            note!(
                "warning: {}: no Gaussian is visible from this camera, the image is the background alone (they are \
                 all outside the view or in front of its near plane at {}{})",
                path.display(),
                camera.near,
                if args.camera.is_some() { "; check --camera-index" } else { "; try another --distance" }
            );
        }
        if png {
            vksplat::io::save_render_png(path, &out, args.png_alpha)?;
        } else {
            vksplat::io::save_render(path, &out)?;
        }
        if let Some(k) = args.contributors {
            let maps = renderer.contributors(k)?;
            let shape = [maps.height as usize, maps.width as usize, k as usize];
            let ids: Vec<i32> = maps.ids.iter().map(|&i| i32::try_from(i).unwrap_or(-1)).collect();
            let [ids_path, weights_path] = contributor_paths(path);
            vksplat::io::save_npy_i32(&ids_path, &shape, &ids)?;
            vksplat::io::save_npy_f32(&weights_path, &shape, &maps.weights)?;
            say!(
                "wrote {} and {} ({} x {} x {k})",
                ids_path.display(),
                weights_path.display(),
                maps.height,
                maps.width
            );
        }
        if npy.is_some() || fpng.is_some() {
            let map = vksplat::io::FeatureMap::new(out.feature_channels, out.height, out.width, out.features.clone())?;
            if let Some(npy) = npy {
                vksplat::io::save_feature_npy(npy, &map)?;
                say!("wrote {} ({} x {} x {} float32)", npy.display(), map.channels, map.height, map.width);
            }
            if let Some(fpng) = fpng {
                vksplat::io::save_feature_pca_png(fpng, &map)?;
                say!("wrote {} (PCA of the features)", fpng.display());
            }
        }
        say!(
            "rendered {}x{}: {} intersections, {:.3} ms GPU; wrote {}",
            out.width,
            out.height,
            out.num_intersections,
            out.gpu_ms,
            path.display()
        );
    }
    Ok(())
}

/// `explicit`, else `classifier.npz` beside `scene`.
fn scene_classifier_path(scene: &Path, explicit: Option<&Path>) -> PathBuf {
    match explicit {
        Some(p) => p.to_path_buf(),
        None => vksplat::io::guard::parent_dir(scene).join(vksplat::train::CLASSIFIER_FILE),
    }
}

/// The classifier at `path`; a missing file is an error saying where it comes from.
fn load_scene_classifier(path: &Path) -> Result<vksplat::kernels::ClassifierParams, Box<dyn std::error::Error>> {
    if !path.is_file() {
        return Err(format!(
            "{}: no classifier (train with --objects, which writes classifier.npz beside each PLY, or give --classifier)",
            path.display()
        )
        .into());
    }
    Ok(vksplat::train::load_classifier(path)?)
}

fn extract(args: &ExtractArgs) -> Result<(), Box<dyn std::error::Error>> {
    // A training output folder stands for its latest PLY (as for eval).
    let scene = vksplat::train::find_scene_ply(&args.scene)?;
    let classifier_path = scene_classifier_path(&scene, args.classifier.as_deref());
    let inputs: Vec<(&str, &Path)> = vec![("scene", scene.as_path()), ("classifier", classifier_path.as_path())];
    if !["ply", "splat", "spz"].iter().any(|e| has_extension(&args.output, e)) {
        return Err(format!("-o {}: the file must end in .ply, .splat or .spz", args.output.display()).into());
    }
    check_output_as(&args.output, "-o", &inputs)?;
    let classifier = load_scene_classifier(&classifier_path)?;
    let loaded = load_scene(&scene, None, false)?;
    let options = vksplat::train::extract::ExtractOptions {
        ids: args.ids.clone(),
        threshold: args.threshold,
        remove: args.remove,
        hull: args.hull,
    };
    let out = vksplat::train::extract::extract(&loaded.scene, &classifier, &options)
        .map_err(|e| format!("{} with {}: {e}", scene.display(), classifier_path.display()))?;
    for n in vksplat::io::save_scene(&args.output, &out, loaded.kind)? {
        note!("note: {}: {n}", args.output.display());
    }
    say!(
        "{} {} of {} Gaussians (ids {:?}, threshold {}); wrote {}",
        if args.remove { "kept" } else { "extracted" },
        out.len(),
        loaded.scene.len(),
        args.ids,
        args.threshold,
        args.output.display()
    );
    Ok(())
}

fn segment(ctx: &std::sync::Arc<Context>, args: &SegmentArgs) -> Result<(), Box<dyn std::error::Error>> {
    let classifier_path = scene_classifier_path(&args.scene, args.classifier.as_deref());
    let inputs: Vec<(&str, &Path)> = vec![
        ("scene", args.scene.as_path()),
        ("--camera file", args.camera.as_path()),
        ("classifier", classifier_path.as_path()),
    ];
    for (flag, path) in [("-o", Some(&args.output)), ("--color", args.color.as_ref())] {
        let Some(path) = path else { continue };
        if !has_extension(path, "png") {
            return Err(format!("{flag} {}: the file must end in .png", path.display()).into());
        }
        check_output_as(path, flag, &inputs)?;
    }
    if let Some(c) = &args.color {
        vksplat::io::guard::refuse_overwriting_inputs(c, "--color", &[("-o output", args.output.as_path())])?;
    }
    let classifier = load_scene_classifier(&classifier_path)?;
    let loaded = load_scene(&args.scene, None, false)?;
    let cams = load_cameras_json(&args.camera)?;
    let n = cams.len();
    let named = cams.into_iter().nth(args.camera_index).ok_or_else(|| {
        format!(
            "--camera-index {}: {} holds {n} cameras (0..{})",
            args.camera_index,
            args.camera.display(),
            n.saturating_sub(1)
        )
    })?;
    let gpu_scene = GpuScene::upload_as(ctx, &loaded.scene, loaded.kind)?;
    let mut renderer = Renderer::new(ctx)?;
    let seg = vksplat::train::segment(ctx, &mut renderer, &gpu_scene, &named.camera, &classifier)
        .map_err(|e| format!("{}: {e}", args.scene.display()))?;
    vksplat::train::save_ids_png(&args.output, &seg)?;
    let mut present: Vec<u32> = seg.ids.clone();
    present.sort_unstable();
    present.dedup();
    say!(
        "segmented {}x{} from camera {} ({:?}): ids {:?}; wrote {}",
        seg.width,
        seg.height,
        args.camera_index,
        named.name,
        present,
        args.output.display()
    );
    if let Some(c) = &args.color {
        vksplat::io::save_png_rgb(c, seg.width, seg.height, &vksplat::train::id_colors(&seg))?;
        say!("wrote {}", c.display());
    }
    Ok(())
}

/// `vksplat convert IN OUT`: reads IN and writes OUT, each in the format of its extension.
fn convert(input: &Path, output: &Path) -> Result<(), Box<dyn std::error::Error>> {
    check_output_as(output, "output", &[("input", input)])?;
    let loaded = vksplat::io::load_scene(input)?;
    for w in &loaded.warnings {
        note!("warning: {}: {w}", input.display());
    }
    for n in vksplat::io::save_scene(output, &loaded.scene, loaded.kind)? {
        note!("note: {}: {n}", output.display());
    }
    say!(
        "converted {} {} ({}) to {} ({})",
        loaded.scene.len(),
        if loaded.kind == SplatKind::Surfel2d { "surfels" } else { "Gaussians" },
        input.display(),
        output.display(),
        vksplat::io::SceneFormat::of(output).name()
    );
    Ok(())
}

/// `vksplat info SCENE.ply`: count, SH degree, bounds of the finite means, robust centre/radius.
fn scene_info(path: &std::path::Path) -> Result<(), Box<dyn std::error::Error>> {
    let loaded = match vksplat::io::SceneFormat::of(path) {
        vksplat::io::SceneFormat::Ply => load_ply_detect(path)?,
        _ => vksplat::io::load_scene(path)?,
    };
    for w in &loaded.warnings {
        note!("warning: {}: {w}", path.display());
    }
    let s = &loaded.scene;
    say!("scene: {}", path.display());
    match loaded.kind {
        SplatKind::Gaussian3d => {
            say!("  kind: 3dgs (3D Gaussians; --mode 2dgs --from-3dgs renders them as surfels)")
        }
        SplatKind::Surfel2d => say!("  kind: 2dgs (surfels; render with --mode 2dgs)"),
    }
    say!("  gaussians: {}", s.len());
    say!("  sh degree: {} ({} coefficients per channel)", s.sh_degree, s.coeffs());
    let finite: Vec<&[f32; 3]> = s.means.iter().filter(|m| m.iter().all(|v| v.is_finite())).collect();
    if finite.len() < s.len() {
        say!("  non-finite means: {}", s.len() - finite.len());
    }
    if let Some(first) = finite.first() {
        let (mut lo, mut hi) = (**first, **first);
        for m in &finite {
            for a in 0..3 {
                lo[a] = lo[a].min(m[a]);
                hi[a] = hi[a].max(m[a]);
            }
        }
        say!("  bounds: min [{:.4}, {:.4}, {:.4}] max [{:.4}, {:.4}, {:.4}]", lo[0], lo[1], lo[2], hi[0], hi[1], hi[2]);
    }
    if let Some((c, r)) = s.robust_bounds() {
        say!("  robust centre [{:.4}, {:.4}, {:.4}], 90th-percentile radius {r:.4}", c[0], c[1], c[2]);
    }
    Ok(())
}

struct ProgressObserver {
    bar: indicatif::ProgressBar,
}

impl ProgressObserver {
    /// Through the bar on a terminal; plain lines on stderr otherwise (CI logs, pipes).
    fn line(&self, text: &str) {
        if self.bar.is_hidden() {
            note!("{text}");
        } else {
            self.bar.println(text);
        }
    }
}

impl vksplat::train::TrainObserver for ProgressObserver {
    fn step(&mut self, info: &vksplat::train::StepInfo) {
        self.bar.set_position(u64::from(info.iteration));
        let mut feature = info.feature_loss.map(|f| format!(" feat {f:.4}")).unwrap_or_default();
        if let Some(i) = info.identity_loss {
            feature.push_str(&format!(" id {i:.4}"));
        }
        if let Some(h) = info.hf_loss {
            feature.push_str(&format!(" hf {h:.4}"));
        }
        if let Some(d) = info.depth_loss {
            feature.push_str(&format!(" depth {d:.4}"));
        }
        let status = format!("loss {:.4}{feature} psnr {:.2} gaussians {}", info.loss, info.psnr, info.gaussians);
        if info.iteration.is_multiple_of(10) || info.iteration == 1 {
            self.bar.set_message(status.clone());
        }
        if self.bar.is_hidden() && (info.iteration.is_multiple_of(100) || info.iteration == 1) {
            note!("iteration {}: {status}", info.iteration);
        }
    }
    fn message(&mut self, text: &str) {
        self.line(text);
    }
    fn eval(&mut self, iteration: u32, report: &vksplat::train::EvalReport) {
        self.line(&format!(
            "[eval {iteration}] {} views: PSNR {:.3} SSIM {:.4} L1 {:.4}",
            report.views.len(),
            report.mean_psnr(),
            report.mean_ssim(),
            report.mean_l1()
        ));
    }
}

/// `--train-views K` and `--init random:N` applied to the loaded dataset.
fn sparse_views(
    mut dataset: vksplat::dataset::Dataset,
    args: &TrainArgs,
) -> vksplat::Result<vksplat::dataset::Dataset> {
    if let Some(k) = args.train_views {
        vksplat::dataset::keep_sparse_train_views(&mut dataset, k)?;
        let names: Vec<&str> = dataset.train_views().map(|v| v.name.as_str()).collect();
        note!("--train-views {k}: training on {}", names.join(", "));
    }
    if args.init.is_some() {
        // The trainer then starts from `random_init_points` (= N) random points.
        dataset.points = None;
    }
    Ok(dataset)
}

/// Loads a dataset for `train` / `eval`, printing its warnings.
fn open_dataset(
    path: &std::path::Path,
    downscale: u32,
    eval_every: u32,
    white_background: bool,
    allow_distortion: bool,
    masks: &MaskArgs,
) -> vksplat::Result<vksplat::dataset::Dataset> {
    let opts = vksplat::dataset::DatasetOptions {
        downscale,
        eval_every,
        background: if white_background { [1.0; 3] } else { [0.0; 3] },
        allow_distortion,
        masks_dir: masks.masks.clone(),
        alpha_mask: masks.alpha_mask,
        ..Default::default()
    };
    let dataset = vksplat::dataset::load_dataset(path, &opts)?;
    for w in &dataset.warnings {
        note!("warning: {w}");
    }
    Ok(dataset)
}

fn train(ctx: &std::sync::Arc<Context>, args: &TrainArgs) -> Result<(), Box<dyn std::error::Error>> {
    let surfel_only = [
        ("--lambda-normal", args.lambda_normal.is_some()),
        ("--lambda-dist", args.lambda_dist.is_some()),
        ("--normal-from", args.normal_from.is_some()),
        ("--dist-from", args.dist_from.is_some()),
        ("--depth-ratio", args.depth_ratio.is_some()),
    ];
    let base = match args.mode {
        Mode::Gaussian3d => {
            if let Some((flag, _)) = surfel_only.iter().find(|(_, given)| *given) {
                return Err(format!("{flag} is a 2DGS surface-loss option; it needs --mode 2dgs").into());
            }
            vksplat::train::TrainConfig::default()
        }
        Mode::Surfel2d => vksplat::train::TrainConfig::surfels(),
    };
    let mcmc_only = [
        ("--opacity-reg", args.opacity_reg.is_some()),
        ("--scale-reg", args.scale_reg.is_some()),
        ("--mcmc-noise-lr", args.mcmc_noise_lr.is_some()),
    ];
    let base = match args.strategy {
        StrategyArg::Default => {
            if let Some((flag, _)) = mcmc_only.iter().find(|(_, given)| *given) {
                return Err(format!("{flag} is an MCMC option; it needs --strategy mcmc").into());
            }
            base
        }
        StrategyArg::Mcmc => {
            let mut b = base.with_mcmc();
            if let Some(m) = b.mcmc.as_mut() {
                m.opacity_reg = args.opacity_reg.unwrap_or(m.opacity_reg);
                m.scale_reg = args.scale_reg.unwrap_or(m.scale_reg);
                m.noise_lr = args.mcmc_noise_lr.unwrap_or(m.noise_lr);
            }
            b
        }
    };
    let features = args.features.as_ref().map(|dir| vksplat::train::FeatureTraining {
        dir: dir.clone(),
        loss: match args.feature_loss {
            Some(FeatureLossArg::Cosine) => vksplat::kernels::FeatureLossKind::Cosine,
            Some(FeatureLossArg::L1) | None => vksplat::kernels::FeatureLossKind::L1,
        },
        lambda: args.lambda_feature.unwrap_or(1.0),
        decoder_channels: args.feature_decoder,
    });
    let semantics = args.identity_dim.is_some()
        || args.num_classes.is_some()
        || args.lambda_identity.is_some()
        || args.identity_3d_every.is_some()
        || args.lambda_identity_3d.is_some();
    if !args.targets.is_empty() && args.objects.is_none() {
        return Err("--targets needs --objects DIR (the object masks the target ids refer to)".into());
    }
    if args.semantic_densify_from.is_some() && args.targets.is_empty() {
        return Err("--semantic-densify-from needs --targets (and --objects)".into());
    }
    let objects_dir = match (&args.objects, semantics) {
        (Some(dir), _) => Some(dir.clone()),
        (None, true) => {
            let dataset_dir = if args.dataset.is_dir() {
                args.dataset.clone()
            } else {
                vksplat::io::guard::parent_dir(&args.dataset)
            };
            let dir = dataset_dir.join(vksplat::train::identity::DEFAULT_OBJECTS_DIR);
            if !dir.is_dir() {
                return Err(format!(
                    "--identity-dim / --num-classes / --lambda-identity need object masks: give --objects DIR (the \
                     default {} does not exist)",
                    dir.display()
                )
                .into());
            }
            Some(dir)
        }
        (None, false) => None,
    };
    let identity = objects_dir.map(|dir| vksplat::train::IdentityTraining {
        dir,
        dim: args.identity_dim.unwrap_or(vksplat::train::identity::DEFAULT_IDENTITY_DIM),
        num_classes: args.num_classes,
        lambda: args.lambda_identity.unwrap_or(1.0),
        every_3d: args.identity_3d_every.unwrap_or(vksplat::train::identity_3d::DEFAULT_EVERY_3D),
        lambda_3d: args.lambda_identity_3d.unwrap_or(vksplat::train::identity_3d::DEFAULT_LAMBDA_3D),
        targets: args.targets.clone(),
        semantic_densify_from: args
            .semantic_densify_from
            .unwrap_or(vksplat::train::identity::DEFAULT_SEMANTIC_DENSIFY_FROM),
        ..Default::default()
    });
    let depth = args.depth.clone().map(|dir| {
        use vksplat::train::depth::{DepthLossKind, DepthTraining};
        let loss = match args.depth_loss {
            DepthLossArg::Pearson => DepthLossKind::Pearson,
            DepthLossArg::PatchPearson => DepthLossKind::PatchPearson,
            DepthLossArg::Aligned => DepthLossKind::Aligned,
        };
        let kind = match args.depth_kind {
            DepthKindArg::Disparity => vksplat::reference::depth_loss::PriorKind::Disparity,
            DepthKindArg::Depth => vksplat::reference::depth_loss::PriorKind::Depth,
        };
        DepthTraining { dir, kind, loss, lambda: args.lambda_depth.unwrap_or(loss.default_lambda()) }
    });
    let config = vksplat::train::TrainConfig {
        features,
        identity,
        depth,
        antialiased: args.antialiased,
        lambda_normal: args.lambda_normal.unwrap_or(base.lambda_normal),
        lambda_dist: args.lambda_dist.unwrap_or(base.lambda_dist),
        normal_from: args.normal_from.unwrap_or(base.normal_from),
        dist_from: args.dist_from.unwrap_or(base.dist_from),
        depth_ratio: args.depth_ratio.unwrap_or(base.depth_ratio),
        iterations: args.iters,
        sh_degree: args.sh_degree,
        eval_every: args.eval_every,
        save_every: args.save_every,
        max_gaussians: args.max_gaussians.unwrap_or(base.max_gaussians),
        init_opacity: args.init_opacity.unwrap_or(base.init_opacity),
        init_scale: args.init_scale.unwrap_or(base.init_scale),
        seed: args.seed,
        deterministic: args.deterministic,
        white_background: args.white_background,
        densify_every: args.densify_every,
        densify_from: args.densify_from,
        densify_until: args.densify_until.unwrap_or(base.densify_until),
        random_init_points: args.init.unwrap_or(args.init_points),
        max_screen_size: args.max_screen_size,
        profile: args.profile,
        sh_increase_every: args.sh_increase_every,
        ssim_lambda: args.lambda_dssim,
        lambda_hf: args.lambda_hf,
        hf_levels: args.hf_levels,
        lr_position_init: args.position_lr_init,
        lr_position_final: args.position_lr_final,
        lr_position_max_steps: args.position_lr_max_steps,
        eval_images: !args.no_eval_images,
        ..base
    };
    // Everything is checked before the output folder is touched: the options, the dataset, a
    // checkpoint to resume (its header: kind, step, dataset), then the folder itself.
    config.validate()?;
    check_downscale(args.downscale)?;
    let eval_every = if args.no_eval_split { 0 } else { 8 };
    let dataset = open_dataset(
        &args.dataset,
        args.downscale,
        eval_every,
        args.white_background,
        args.allow_distortion,
        &args.masks,
    )?;
    let dataset = sparse_views(dataset, args)?;
    config.validate_for(&dataset)?;
    if let Some(d) = &config.depth {
        // Every map read and checked before the output folder is touched.
        vksplat::train::depth::load_depth_priors(d, &dataset)?;
    }
    let dataset_dir =
        if args.dataset.is_dir() { args.dataset.clone() } else { vksplat::io::guard::parent_dir(&args.dataset) };
    if vksplat::io::guard::same_file(&args.output, &dataset_dir) {
        return Err(format!("-o {}: is the dataset's folder; write the run elsewhere", args.output.display()).into());
    }
    if let Some(f) = &config.features {
        if vksplat::io::guard::same_file(&args.output, &f.dir) {
            return Err(
                format!("-o {}: is the --features folder; write the run elsewhere", args.output.display()).into()
            );
        }
        // Every view's file, its shape and one channel count (headers; the values are read, and
        // checked finite, before the first step).
        let c = vksplat::train::check_feature_targets(&f.dir, &dataset)?;
        let rendered = f.rendered_channels(c);
        if rendered > vksplat::render::MAX_FEATURE_CHANNELS {
            return Err(format!(
                "--features {}: targets of {c} channels; at most {} can be rendered (use --feature-decoder C)",
                f.dir.display(),
                vksplat::render::MAX_FEATURE_CHANNELS
            )
            .into());
        }
        say!(
            "features: {} targets of {c} channels from {}{}",
            dataset.train_views().count(),
            f.dir.display(),
            match f.decoder_channels {
                Some(d) => format!(", rendered at {d} channels through a 1x1 decoder"),
                None => String::new(),
            }
        );
    }
    if let Some(i) = &config.identity {
        if vksplat::io::guard::same_file(&args.output, &i.dir) {
            return Err(
                format!("-o {}: is the --objects folder; write the run elsewhere", args.output.display()).into()
            );
        }
        // Every view's mask read and checked (format, size, ids) before the folder is touched.
        let masks = vksplat::train::load_object_masks(i, &dataset)?;
        say!(
            "identity: {} object masks from {}, {} classes, {}-dimensional codes",
            masks.masks.len(),
            i.dir.display(),
            masks.classes,
            i.dim
        );
    }
    let resume_step = match &args.resume {
        Some(path) => {
            let header = vksplat::train::Checkpoint::read_header(path)?;
            let step = header
                .get("step")
                .and_then(|v| v.as_u64())
                .and_then(|v| u32::try_from(v).ok())
                .ok_or_else(|| format!("{}: the checkpoint header has no step", path.display()))?;
            let extra = header.get("extra").cloned().unwrap_or_else(|| serde_json::json!({}));
            vksplat::train::check_resume(path, step, &extra, &dataset, &config)?;
            Some(step)
        }
        None => None,
    };
    let policy = vksplat::train::OutputPolicy { resume_step, overwrite: args.overwrite };
    let plan = vksplat::train::plan_output_dir(&args.output, policy)?;
    for line in vksplat::train::prepare_output_dir(&plan)? {
        note!("{line}");
    }
    let stop = std::sync::Arc::new(AtomicBool::new(false));
    stop_on_signals(stop.clone())?;
    let bar = indicatif::ProgressBar::new(u64::from(args.iters));
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} {per_sec} ETA {eta} {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let mut observer = ProgressObserver { bar };
    let summary =
        vksplat::train::train(ctx, &dataset, &args.output, &config, args.resume.as_deref(), &stop, &mut observer)?;
    observer.bar.finish_and_clear();
    let signal = INTERRUPTED_BY.load(Ordering::SeqCst);
    if signal > 0 {
        let ckpt = args.output.join("ckpt");
        if summary.interrupted {
            note!(
                "interrupted by {} at iteration {} of {}: saved {} and {}; continue with --resume {} (exit status {})",
                signal_name(signal),
                summary.iterations,
                args.iters,
                summary.final_ply.display(),
                ckpt.display(),
                ckpt.display(),
                128 + signal
            );
        } else {
            note!(
                "{} arrived after the last iteration: the run is complete and saved ({}), its final evaluation was \
                 skipped (exit status {})",
                signal_name(signal),
                summary.final_ply.display(),
                128 + signal
            );
        }
    }
    say!(
        "trained {} iterations in {:.1} s ({:.2} it/s), {} Gaussians -> {}{}",
        summary.iterations,
        summary.seconds,
        f64::from(summary.iterations) / summary.seconds.max(1e-9),
        summary.gaussians,
        summary.final_ply.display(),
        if summary.interrupted { " (interrupted; resume with --resume OUTDIR/ckpt)" } else { "" }
    );
    if let Some(r) = &summary.eval {
        say!("eval views={} psnr={:.3} ssim={:.4} l1={:.4}", r.views.len(), r.mean_psnr(), r.mean_ssim(), r.mean_l1());
    }
    if let Some(f) = summary.feature_loss {
        say!("feature loss (mean over the last pass over the training views, unweighted) {f:.5}");
    }
    if let Some(d) = &summary.feature_decoder {
        say!("feature decoder -> {}", d.display());
    }
    if let Some(l) = summary.identity_loss {
        say!("identity loss (mean over the last pass over the training views, unweighted) {l:.5}");
    }
    if let Some(c) = &summary.classifier {
        say!("identity classifier -> {}", c.display());
    }
    if let Some(p) = &summary.profile {
        print_profile(p, summary.seconds);
    }
    Ok(())
}

fn print_profile(p: &vksplat::train::TrainProfile, seconds: f64) {
    use vksplat::render::MemoryScale;
    let means = p.mean_ms_per_iteration();
    let gpu: f64 = means.iter().map(|(_, ms)| ms).sum();
    say!("GPU time per iteration, mean over {} iterations:", p.iterations);
    for ((pass, ms), (_, total, calls)) in means.iter().zip(&p.passes) {
        let share = 100.0 * ms / gpu.max(1e-12);
        say!("  {pass:<40} {ms:>9.3} ms {share:>5.1}%  ({calls} calls, {:.3} ms each)", total / f64::from(*calls));
    }
    let wall = 1e3 * seconds / f64::from(p.iterations.max(1));
    say!("  {:<40} {gpu:>9.3} ms (wall {wall:.3} ms per iteration, loading and eval included)", "GPU total");
    let m = &p.peak_memory;
    say!("GPU memory at the largest point ({} Gaussians): {}", p.peak_gaussians, m.summary_line());
    for (scale, unit) in [(MemoryScale::Gaussian, "Gaussian"), (MemoryScale::Pixel, "pixel")] {
        let parts: Vec<String> = m.breakdown(scale).iter().map(|(k, v)| format!("{k} {v:.0}")).collect();
        say!("  B/{unit}: {}", parts.join(", "));
    }
    say!(
        "  training targets: {:.0} B per dataset pixel ({:.1} MiB)",
        m.bytes_per_element(MemoryScale::DatasetPixel),
        m.bytes(MemoryScale::DatasetPixel) as f64 / (1 << 20) as f64
    );
}

fn eval(ctx: &std::sync::Arc<Context>, args: &EvalArgs) -> Result<(), Box<dyn std::error::Error>> {
    check_downscale(args.downscale)?;
    let ply = vksplat::train::find_scene_ply(&args.scene)?;
    // The kind comes from the file: a 2DGS PLY (no scale_2) is evaluated as surfels.
    let loaded = vksplat::io::load_scene(&ply)?;
    for w in &loaded.warnings {
        note!("warning: {}: {w}", ply.display());
    }
    let what = if loaded.kind == SplatKind::Surfel2d { "surfels" } else { "Gaussians" };
    say!("scene: {} ({} {what})", ply.display(), loaded.scene.len());
    let dataset =
        open_dataset(&args.dataset, args.downscale, 8, args.white_background, args.allow_distortion, &args.masks)?;
    let views: Vec<&vksplat::dataset::DatasetView> = dataset
        .cameras
        .iter()
        .filter(|v| match args.split {
            Split::Eval => v.is_eval,
            Split::Train => !v.is_eval,
            Split::All => true,
        })
        .collect();
    if views.is_empty() {
        return Err("no views in the chosen split (try --split all)".into());
    }
    // --objects: the classifier, the codes and every view's mask checked before any rendering.
    let segmentation = match &args.objects {
        None => None,
        Some(dir) => {
            if !dir.is_dir() {
                return Err(format!(
                    "--objects {}: not a folder (it holds one <image stem>.png object mask per evaluated view)",
                    dir.display()
                )
                .into());
            }
            let classifier_path = scene_classifier_path(&ply, args.classifier.as_deref());
            let classifier = load_scene_classifier(&classifier_path)?;
            vksplat::train::segment::check_identity(&loaded.scene, &classifier)
                .map_err(|e| format!("{} with {}: {e}", ply.display(), classifier_path.display()))?;
            let masks = views
                .iter()
                .map(|v| vksplat::train::load_view_object_mask(dir, v).map(|(m, _)| m))
                .collect::<vksplat::Result<Vec<_>>>()?;
            Some((classifier, masks))
        }
    };
    // --targets: the pixels of the target ids in each view's object mask.
    let keep: Option<Vec<Vec<bool>>> = match (&segmentation, &args.objects, args.targets.is_empty()) {
        (Some((_, masks)), Some(dir), false) => {
            let views: Vec<&vksplat::train::ObjectMask> = masks.iter().collect();
            vksplat::train::identity::check_targets_present(&args.targets, &views, dir)?;
            Some(masks.iter().map(|m| vksplat::train::identity::target_pixels(&m.ids, &args.targets)).collect())
        }
        _ => None,
    };
    let scene = GpuScene::upload_as(ctx, &loaded.scene, loaded.kind)?;
    let mut renderer = Renderer::new(ctx)?;
    let options = vksplat::train::EvalOptions { image_dir: None, antialiased: args.antialiased, keep: keep.as_deref() };
    let report =
        vksplat::train::evaluate_with_images(ctx, &mut renderer, &scene, &dataset, views.iter().copied(), &options)?;
    if keep.is_some() {
        let ids: Vec<String> = args.targets.iter().map(|t| t.to_string()).collect();
        say!("PSNR, SSIM and L1 over the pixels of target ids {}", ids.join(","));
        for name in &report.skipped {
            note!("note: view {name} shows no target pixel; left out of the target metrics");
        }
    }
    let seg = match &segmentation {
        Some((classifier, masks)) => Some(
            vksplat::train::evaluate_segmentation(ctx, &mut renderer, &scene, classifier, &views, masks)
                .map_err(|e| format!("{}: {e}", ply.display()))?,
        ),
        None => None,
    };
    match &seg {
        None => say!("{:<32} {:>8} {:>8} {:>8}", "view", "PSNR", "SSIM", "L1"),
        Some(_) => say!("{:<32} {:>8} {:>8} {:>8} {:>8} {:>8}", "view", "PSNR", "SSIM", "L1", "mIoU", "acc"),
    }
    for v in &report.views {
        match seg.as_ref().and_then(|s| s.views.iter().find(|(name, _)| name == &v.name)) {
            None => say!("{:<32} {:>8.3} {:>8.4} {:>8.4}", v.name, v.psnr, v.ssim, v.l1),
            Some((_, m)) => say!(
                "{:<32} {:>8.3} {:>8.4} {:>8.4} {:>8.4} {:>8.4}",
                v.name,
                v.psnr,
                v.ssim,
                v.l1,
                m.mean_iou(),
                m.pixel_accuracy()
            ),
        }
    }
    let seg_summary = seg.as_ref().map_or(String::new(), |s| {
        format!(" miou={:.4} pixel_acc={:.4}", s.total.mean_iou(), s.total.pixel_accuracy())
    });
    say!(
        "eval views={} psnr={:.3} ssim={:.4} l1={:.4}{seg_summary}",
        report.views.len(),
        report.mean_psnr(),
        report.mean_ssim(),
        report.mean_l1()
    );
    if let Some(s) = &seg {
        let per_id: Vec<String> = s.total.class_iou().iter().map(|(c, v)| format!("{c}:{v:.4}")).collect();
        say!(
            "segmentation: {} of {} pixels correct; IoU per id (the mean includes background 0) {}",
            s.total.correct,
            s.total.pixels,
            per_id.join(" ")
        );
    }
    Ok(())
}

/// Lifts the per-view feature maps in `features` (one <image stem>.npy per view of `dataset`,
/// a dataset or a cameras.json) into `loaded`'s splats as its `features` attribute (replacing
/// any); returns the channel count.
fn lift_into(
    ctx: &std::sync::Arc<Context>,
    loaded: &mut vksplat::io::LoadedPly,
    dataset: &Path,
    features: &Path,
    views: MeshViews,
    allow_distortion: bool,
) -> Result<u32, Box<dyn std::error::Error>> {
    let cameras: Vec<(String, Camera)> = if is_cameras_json(dataset) {
        load_cameras_json(dataset)?.into_iter().map(|c| (c.name, c.camera)).collect()
    } else {
        let no_masks = MaskArgs { masks: None, alpha_mask: false };
        let dataset = open_dataset(dataset, 1, 8, false, allow_distortion, &no_masks)?;
        dataset
            .cameras
            .iter()
            .filter(|v| views == MeshViews::All || !v.is_eval)
            .map(|v| (v.name.clone(), v.camera))
            .collect()
    };
    if cameras.is_empty() {
        return Err(format!("{}: no views to lift from", dataset.display()).into());
    }
    let mut maps = Vec::with_capacity(cameras.len());
    for (name, _) in &cameras {
        let path = vksplat::io::feature_npy_path(features, Path::new(name));
        if !path.is_file() {
            return Err(format!("{}: missing: the feature map of view {name:?}", path.display()).into());
        }
        let map = vksplat::io::load_feature_npy(&path)?;
        if let Some(first) = maps.first().map(|(_, m): &(PathBuf, vksplat::io::FeatureMap)| m.channels) {
            if map.channels != first {
                return Err(format!("{}: {} channels, the first map has {first}", path.display(), map.channels).into());
            }
        }
        if map.data.iter().any(|v| !v.is_finite()) {
            return Err(format!("{}: holds NaN or Inf", path.display()).into());
        }
        maps.push((path, map));
    }
    let c = maps[0].1.channels;
    say!("lifting {c} channels from {} views into {} splats", maps.len(), loaded.scene.len());
    let scene = GpuScene::upload_as(ctx, &loaded.scene, loaded.kind)?;
    let mut renderer = Renderer::new(ctx)?;
    let views: Vec<(Camera, &vksplat::io::FeatureMap)> =
        cameras.iter().zip(&maps).map(|((_, cam), (_, map))| (*cam, map)).collect();
    let lifted = vksplat::train::lift::lift_features(ctx, &mut renderer, &scene, &views, &RenderOptions::default())?;
    if lifted.untouched > 0 {
        note!(
            "note: {} of {} splats contribute to no pixel of any view; their features are 0",
            lifted.untouched,
            loaded.scene.len()
        );
    }
    loaded.scene.extra.retain(|a| a.spec.name != vksplat::attributes::FEATURES);
    loaded.scene.add_attribute(vksplat::attributes::AttributeSpec::features(c), lifted.features)?;
    Ok(c)
}

/// `vksplat lift-features`: every view's feature map checked before any rendering, then lifted.
fn lift_features(ctx: &std::sync::Arc<Context>, args: &LiftArgs) -> Result<(), Box<dyn std::error::Error>> {
    let ply = vksplat::train::find_scene_ply(&args.scene)?;
    check_output(&args.output, &[("scene", ply.as_path()), ("dataset", args.dataset.as_path())])?;
    if !args.features.is_dir() {
        return Err(format!(
            "--features {}: not a folder (it holds one <image stem>.npy per view)",
            args.features.display()
        )
        .into());
    }
    let mut loaded = vksplat::io::load_scene(&ply)?;
    for w in &loaded.warnings {
        note!("warning: {}: {w}", ply.display());
    }
    let c = lift_into(ctx, &mut loaded, &args.dataset, &args.features, args.views, args.allow_distortion)?;
    for n in vksplat::io::save_scene(&args.output, &loaded.scene, loaded.kind)? {
        note!("note: {}: {n}", args.output.display());
    }
    say!("wrote {} ({} splats, feat_0 .. feat_{})", args.output.display(), loaded.scene.len(), c - 1);
    Ok(())
}

/// `vksplat adapt`: train a residual adapter over the base (or apply one) and write the result.
fn adapt(ctx: &std::sync::Arc<Context>, args: &AdaptArgs) -> Result<(), Box<dyn std::error::Error>> {
    use vksplat::train::adapt::{adapt, adapt_views, apply_adapter, AdaptConfig, AdapterModel};
    check_downscale(args.downscale)?;
    let ply = vksplat::train::find_scene_ply(&args.base)?;
    let npz_out = args.output.join("adapter.npz");
    let iterations = if args.adapter.is_some() { 0 } else { args.iters };
    let ply_out = args.output.join(format!("point_cloud/iteration_{iterations}/point_cloud.ply"));
    for existing in [&npz_out, &ply_out] {
        if existing.exists() {
            return Err(
                format!("{}: exists; choose another -o folder (nothing was overwritten)", existing.display()).into()
            );
        }
    }
    let mut inputs = vec![("base", ply.as_path())];
    if let Some(d) = &args.dataset {
        inputs.push(("dataset", d.as_path()));
    }
    if args.output.exists() && !args.output.is_dir() {
        return Err(format!("-o {}: not a folder", args.output.display()).into());
    }
    vksplat::io::guard::refuse_overwriting_inputs(&npz_out, "-o", &inputs)?;
    let mut loaded = vksplat::io::load_scene(&ply)?;
    for w in &loaded.warnings {
        note!("warning: {}: {w}", ply.display());
    }
    say!("base: {} ({} splats)", ply.display(), loaded.scene.len());
    if let Some(dir) = &args.features {
        let dataset = args.dataset.as_ref().ok_or("--features needs the dataset (the views the maps belong to)")?;
        let c = lift_into(ctx, &mut loaded, dataset, dir, MeshViews::Train, args.allow_distortion)?;
        say!("lifted {c} feature channels into the base");
    }
    let (scene, model) = match &args.adapter {
        Some(path) => {
            let model = AdapterModel::load(path)?;
            say!("applying {} ({} parameters)", path.display(), model.params.flat.len());
            (apply_adapter(ctx, &loaded.scene, loaded.kind, &model)?, model)
        }
        None => {
            let dataset_path =
                args.dataset.as_ref().ok_or("adapt: give the dataset to train on (or --adapter to apply one)")?;
            let no_masks = MaskArgs { masks: None, alpha_mask: false };
            let dataset =
                open_dataset(dataset_path, args.downscale, 8, args.white_background, args.allow_distortion, &no_masks)?;
            let background = if args.white_background { [1.0; 3] } else { [0.0; 3] };
            let views = adapt_views(&dataset, background)?;
            let config = AdaptConfig {
                iterations: args.iters,
                hidden: args.hidden.clone(),
                lr: args.lr,
                lambda_dssim: args.lambda_dssim,
                lambda_hf: args.lambda_hf,
                hf_levels: args.hf_levels,
                frequencies: args.frequencies,
                seed: args.seed,
                white_background: args.white_background,
                deterministic: args.deterministic,
                ..AdaptConfig::default()
            };
            say!("training an adapter on {} views for {} iterations", views.len(), args.iters);
            let result = adapt(ctx, &loaded.scene, loaded.kind, &views, &config, None, &mut CliObserver)?;
            say!("trained in {:.1} s", result.seconds);
            (result.scene, result.model)
        }
    };
    std::fs::create_dir_all(&args.output).map_err(|e| format!("{}: {e}", args.output.display()))?;
    let written = vksplat::train::write_point_cloud_as(&args.output, iterations, &scene, loaded.kind)?;
    model.save(&npz_out)?;
    say!("wrote {} and {}", written.display(), npz_out.display());
    Ok(())
}

/// Progress lines of `adapt` (the library's messages) on stderr.
struct CliObserver;

impl vksplat::train::TrainObserver for CliObserver {
    fn message(&mut self, text: &str) {
        note!("{text}");
    }
}

/// Whether `path` is a 3DGS cameras.json (a file holding a JSON list) rather than a dataset.
fn is_cameras_json(path: &Path) -> bool {
    path.is_file()
        && std::fs::read(path).map(|b| b.iter().find(|c| !c.is_ascii_whitespace()) == Some(&b'[')).unwrap_or(false)
}

/// The cameras of `path`: a 3DGS cameras.json (a JSON list) or a dataset.
fn mesh_cameras(args: &MeshArgs) -> Result<Vec<Camera>, Box<dyn std::error::Error>> {
    if is_cameras_json(&args.dataset) {
        let cams = load_cameras_json(&args.dataset)?;
        if args.views == MeshViews::Train {
            say!("views: all {} cameras of {} (a cameras.json has no split)", cams.len(), args.dataset.display());
        }
        return Ok(cams.iter().map(|c| vksplat::dataset::downscale_camera(&c.camera, args.downscale)).collect());
    }
    let no_masks = MaskArgs { masks: None, alpha_mask: false };
    let dataset = open_dataset(&args.dataset, args.downscale, 8, false, args.allow_distortion, &no_masks)?;
    Ok(dataset.cameras.iter().filter(|v| args.views == MeshViews::All || !v.is_eval).map(|v| v.camera).collect())
}

fn mesh(ctx: &std::sync::Arc<Context>, args: &MeshArgs) -> Result<(), Box<dyn std::error::Error>> {
    check_downscale(args.downscale)?;
    if args.output.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref() != Some("ply") {
        return Err(format!("{}: the mesh output must end in .ply", args.output.display()).into());
    }
    let positive = |v: Option<f64>, name: &str| match v {
        Some(x) if !(x.is_finite() && x > 0.0) => Err(format!("--{name} {x}: must be a positive number")),
        _ => Ok(()),
    };
    positive(args.voxel_size, "voxel-size")?;
    positive(args.sdf_trunc, "sdf-trunc")?;
    positive(args.depth_trunc, "depth-trunc")?;
    if !(0.0..=1.0).contains(&args.min_alpha) {
        return Err(format!("--min-alpha {}: must be in [0, 1]", args.min_alpha).into());
    }
    if !(1..=1u64 << 32).contains(&args.max_voxels) {
        return Err(format!("--max-voxels {}: must be 1..=2^32 (20 bytes of GPU memory each)", args.max_voxels).into());
    }
    let ply = vksplat::train::find_scene_ply(&args.scene)?;
    check_output(&args.output, &[("scene", ply.as_path()), ("dataset", args.dataset.as_path())])?;
    let loaded = load_scene(&ply, args.mode, args.from_3dgs)?;
    let kind = loaded.kind;
    let what = if kind == SplatKind::Surfel2d { "surfels" } else { "Gaussians" };
    say!("scene: {} ({} {what})", ply.display(), loaded.scene.len());
    let cameras = mesh_cameras(args)?;
    if cameras.is_empty() {
        return Err(format!("{}: no views to fuse (try --views all)", args.dataset.display()).into());
    }
    say!("views: {} ({}x{} for the first)", cameras.len(), cameras[0].width, cameras[0].height);
    let start = std::time::Instant::now();
    let gpu_scene = GpuScene::upload_as(ctx, &loaded.scene, kind)?;
    let mut renderer = Renderer::new(ctx)?;
    let options = vksplat::mesh::MeshOptions {
        voxel_size: args.voxel_size,
        sdf_trunc: args.sdf_trunc,
        depth_trunc: args.depth_trunc,
        min_alpha: args.min_alpha,
        max_voxels: args.max_voxels,
        min_component_triangles: args.min_component_triangles,
        ..Default::default()
    };
    // The depth renderer: median depth of the scene's kind (3DGS or surfels).
    let mut source = vksplat::mesh::GaussianMedianDepth {
        renderer: &mut renderer,
        scene: &gpu_scene,
        options: RenderOptions::default(),
    };
    let total = cameras.len();
    let every = (total / 10).max(1);
    let mut progress = |line: &str| {
        let quiet = ["rendered view ", "fused view "].iter().any(|p| {
            line.strip_prefix(p)
                .and_then(|r| r.split('/').next())
                .and_then(|k| k.parse::<usize>().ok())
                .is_some_and(|k| k % every != 0 && k != total)
        });
        if !quiet {
            note!("{line}");
        }
    };
    let (mesh, report) = vksplat::mesh::extract_mesh(ctx, &mut source, &cameras, &options, &mut progress)?;
    vksplat::io::save_mesh_ply(&args.output, &mesh)?;
    if report.removed_triangles > 0 {
        say!("removed {} triangles in components under {}", report.removed_triangles, args.min_component_triangles);
    }
    say!(
        "timings: render {:.2} s, TSDF integration {:.2} s ({} chunk(s)), download {:.2} s, marching cubes {:.2} s, total {:.2} s",
        report.render_s,
        report.integrate_s,
        report.chunks,
        report.download_s,
        report.marching_cubes_s,
        start.elapsed().as_secs_f64()
    );
    say!(
        "mesh: {} vertices, {} triangles ({} observed voxels, {}/{} views saw the surface) -> {}",
        mesh.positions.len(),
        mesh.triangles.len(),
        report.observed_voxels,
        report.views_with_surface,
        report.views,
        args.output.display()
    );
    Ok(())
}

/// `vksplat view`: the scene and its cameras from the files, then the window.
#[cfg(feature = "viewer")]
fn view(context: ContextOptions, args: &ViewArgs) -> Result<(), Box<dyn std::error::Error>> {
    let background = parse_background(&args.background)?;
    if let Some(d) = args.sh_degree {
        if d > 3 {
            return Err(format!("--sh-degree {d}: must be 0..=3").into());
        }
    }
    for (v, what) in [(args.width, "width"), (args.height, "height")] {
        if let Some(n) = v.filter(|n| !(1..=16384).contains(n)) {
            return Err(format!("--{what} {n}: must be 1..=16384").into());
        }
    }
    if args.frames == Some(0) {
        return Err("--frames 0: give at least one frame".into());
    }
    if !(-90.0..=90.0).contains(&args.elevation) || !args.azimuth.is_finite() {
        return Err(format!(
            "--azimuth {} / --elevation {}: finite degrees, elevation -90..=90",
            args.azimuth, args.elevation
        )
        .into());
    }
    if let Some(shot) = &args.screenshot {
        if !has_extension(shot, "png") {
            return Err(format!("--screenshot {}: the file must end in .png", shot.display()).into());
        }
        check_output_as(shot, "--screenshot", &[("scene", args.scene.as_path())])?;
    }
    let loaded = load_scene(&args.scene, args.mode, args.from_3dgs)?;
    let (kind, scene) = (loaded.kind, loaded.scene);
    let cameras_path = match &args.cameras {
        Some(p) => Some(p.clone()),
        None => args.scene.ancestors().skip(1).take(4).map(|d| d.join("cameras.json")).find(|p| p.is_file()),
    };
    let cameras = match &cameras_path {
        Some(p) => load_cameras_json(p)?,
        None => Vec::new(),
    };
    if let Some(v) = args.view {
        if cameras_path.is_none() {
            return Err(format!("--view {v}: no cameras.json (give --cameras FILE)").into());
        }
        if v >= cameras.len() {
            let p = cameras_path.as_deref().unwrap_or(Path::new("cameras.json"));
            return Err(format!(
                "--view {v}: {} holds {} cameras (0..{})",
                p.display(),
                cameras.len(),
                cameras.len().saturating_sub(1)
            )
            .into());
        }
    }
    let start = args.view.map(|v| &cameras[v].camera);
    let (w, h) = match start {
        Some(c) => (args.width.unwrap_or(c.width), args.height.unwrap_or(c.height)),
        None => (args.width.unwrap_or(1280), args.height.unwrap_or(720)),
    };
    let orbit = scene
        .framed_orbit_camera(w, h, args.azimuth, args.elevation, None)
        .map_err(|e| format!("{}: {e}", args.scene.display()))?;
    say!(
        "scene: {} ({} {}), {}",
        args.scene.display(),
        scene.len(),
        if kind == SplatKind::Surfel2d { "surfels" } else { "Gaussians" },
        match &cameras_path {
            Some(p) => format!("{} views from {}", cameras.len(), p.display()),
            None => "no cameras.json".into(),
        }
    );
    let title = args.scene.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let options = vksplat::viewer::ViewOptions {
        scene,
        kind,
        title,
        cameras,
        start_view: args.view,
        orbit,
        size: Some((w, h)),
        render: RenderOptions {
            background,
            active_sh_degree: args.sh_degree,
            poison: false,
            antialiased: args.antialiased,
        },
        frames: args.frames,
        screenshot: args.screenshot.clone(),
        vsync: !args.no_vsync,
        context,
    };
    let report = vksplat::viewer::run(options)?;
    say!(
        "viewed {} frames at {}x{} on {}: median {:.2} ms/frame{}",
        report.frames,
        report.size.0,
        report.size.1,
        report.device,
        report.median_frame_ms,
        report.median_gpu_ms.map(|g| format!(", GPU {g:.2} ms")).unwrap_or_default()
    );
    if let Some(shot) = &args.screenshot {
        say!("wrote {}", shot.display());
    }
    Ok(())
}

/// `vksplat bench`: `--n` 1 ..= 2^28 elements, `--runs` 1 ..= 10000, a writable `--json`.
fn bench_checks(n: usize, runs: usize, json: Option<&Path>) -> Result<(), Box<dyn std::error::Error>> {
    if !(1..=1 << 28).contains(&n) {
        return Err(format!("--n {n}: must be 1..=268435456").into());
    }
    if !(1..=10_000).contains(&runs) {
        return Err(format!("--runs {runs}: must be 1..=10000").into());
    }
    if let Some(path) = json {
        check_output(path, &[])?;
    }
    Ok(())
}

fn run(cli: Cli) -> Result<(), Box<dyn std::error::Error>> {
    #[cfg(feature = "viewer")]
    if let Command::View(args) = &cli.command {
        // The viewer makes its own device (with a window surface) and hands it to vksplat.
        return view(context_options(&cli)?, args);
    }
    if let Command::Info { scene: Some(path) } = &cli.command {
        scene_info(path)?; // the scene first: it needs no device
    }
    if let Command::Convert { input, output } = &cli.command {
        return convert(input, output);
    }
    if let Command::Avatar { what } = &cli.command {
        if !what.needs_device() {
            return avatar::run(None, what);
        }
    }
    let ctx = context(&cli)?;
    match &cli.command {
        Command::Info { .. } => {
            say!("{}", ctx.info());
            say!("kernel profile (--tune KEY=VALUE overrides):");
            for line in ctx.profile().to_string().lines() {
                say!("  {line}");
            }
        }
        Command::Render(args) => render(&ctx, args)?,
        Command::Eval(args) => eval(&ctx, args)?,
        Command::Train(args) => train(&ctx, args)?,
        Command::Mesh(args) => mesh(&ctx, args)?,
        Command::Segment(args) => segment(&ctx, args)?,
        Command::Extract(args) => extract(args)?,
        Command::LiftFeatures(args) => lift_features(&ctx, args)?,
        Command::Adapt(args) => adapt(&ctx, args)?,
        Command::Avatar { what } => avatar::run(Some(&ctx), what)?,
        Command::Convert { .. } => unreachable!("converted above, without a device"),
        #[cfg(feature = "viewer")]
        Command::View(_) => unreachable!("viewed above, on the viewer's own device"),
        Command::Bench { what: BenchWhat::Sort { n, bits, runs, json } } => {
            if !(1..=32).contains(bits) {
                return Err(format!("--bits {bits}: must be 1..=32").into());
            }
            bench_checks(*n, *runs, json.as_deref())?;
            say!("device: {} (subgroup {})", ctx.info().name, ctx.info().subgroup_size);
            let bw = vksplat::bench::memcpy_bandwidth(5);
            let r = vksplat::bench::bench_sort(&ctx, *n, *bits, *runs, bw)?;
            say!(
                "gpu median {:.3} ms (min {:.3}, wall {:.3}), cpu sort_unstable_by_key {:.3} ms, {} dispatches",
                r.gpu_median_ms,
                r.gpu_min_ms,
                r.wall_median_ms,
                r.cpu_median_ms,
                r.dispatches
            );
            say!(
                "moved {:.1} MB at {:.2} GB/s; memcpy {:.2} GB/s -> {:.2}x the bandwidth floor",
                r.bytes_moved / 1e6,
                r.effective_gb_s,
                r.memcpy_gb_s,
                r.floor_ratio
            );
            if let Some(path) = json {
                vksplat::bench::write_json(path, &[r.to_json()])?;
            }
            say!("{}", r.summary_line());
        }
        Command::Bench { what: BenchWhat::Scan { n, runs, json } } => {
            bench_checks(*n, *runs, json.as_deref())?;
            let bw = vksplat::bench::memcpy_bandwidth(5);
            let r = vksplat::bench::bench_scan(&ctx, *n, *runs, bw)?;
            if let Some(path) = json {
                vksplat::bench::write_json(path, &[r.to_json()])?;
            }
            say!("{}", r.summary_line());
        }
    }
    Ok(())
}
