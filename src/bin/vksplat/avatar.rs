//! `vksplat avatar …`: make an avatar dataset from a rigged glTF, train an avatar on one, export
//! a posed frame as a 3DGS PLY.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use vksplat::avatar::dataset::{clip_time, PoseSpec};
use vksplat::avatar::{
    make_avatar_dataset, train_avatar_until, AvatarConfig, AvatarDataset, AvatarModel, DecoderConfig, DecoderModel,
    GpuAvatar, PartConfig, PlaneKind, SynthOptions, AVATAR_CHECKPOINT, AVATAR_JSON, DECODER_NPZ, SKIN_NPZ,
};
use vksplat::rig::Rig;
use vksplat::vk::Context;

use super::{check_output, CliObserver};

#[derive(clap::Subcommand)]
pub enum AvatarCommand {
    /// Film a rigged glTF's animation into an avatar dataset: the skinned mesh rasterised on the
    /// CPU (shaded, a checker fixed to the surface) from a slowly turning camera, with masks,
    /// cameras.json, poses/<frame>.json and avatar.json (frames held out as views and as novel
    /// poses). Needs no device.
    MakeDataset(MakeDatasetArgs),
    /// Train an avatar: canonical Gaussians on the rig's template, skinned to each frame's pose,
    /// rendered and back-propagated through the skinning; with --planes, a decoder of feature
    /// planes and an MLP adds per-Gaussian residuals before the skinning. Writes
    /// OUT/canonical.ply, OUT/skin.npz, OUT/decoder.npz (with --planes), OUT/avatar.json (with
    /// the held-out scores), OUT/eval/ (each held-out frame's render beside its image), a copy
    /// of the rig and OUT/avatar-ckpt.npz (a checkpoint; Ctrl-C saves one and the avatar so far,
    /// --resume continues).
    Train(TrainArgs),
    /// Render a trained avatar from the cameras of a cameras.json, each posed by its pose file
    /// (DIR/<img_name>.json, the dataset layout) or all at --time: DIR/<img_name>.png or .exr
    /// (novel poses and views).
    Render(RenderArgs),
    /// Pose a trained avatar at an animation time and write it as a 3DGS PLY (any viewer shows it).
    Export(ExportArgs),
}

#[derive(clap::Args)]
pub struct RenderArgs {
    /// A folder written by `avatar train`.
    avatar: PathBuf,
    /// The cameras (a 3DGS cameras.json; each entry's img_name names its frame).
    #[arg(long)]
    camera: PathBuf,
    /// A folder of pose files named by the cameras' img_name (as an avatar dataset's poses/).
    #[arg(long, value_name = "DIR", conflicts_with = "time")]
    poses: Option<PathBuf>,
    /// Pose every camera at this animation time (seconds) instead.
    #[arg(long)]
    time: Option<f32>,
    #[arg(long, default_value_t = 0)]
    animation: usize,
    /// Write EXR (R, G, B, A, Z, Zmed) instead of PNG.
    #[arg(long)]
    exr: bool,
    /// The folder to write the frames into (created).
    #[arg(short, long)]
    output: PathBuf,
}

impl AvatarCommand {
    pub fn needs_device(&self) -> bool {
        !matches!(self, Self::MakeDataset(_))
    }
}

#[derive(clap::Args)]
pub struct MakeDatasetArgs {
    /// The rigged glTF 2.0 file (.gltf or .glb; its first skin and mesh).
    rig: PathBuf,
    /// The dataset folder to create (refused if it holds an avatar.json).
    #[arg(short, long)]
    output: PathBuf,
    #[arg(long, default_value_t = 60)]
    frames: u32,
    /// Image width and height in pixels.
    #[arg(long, value_delimiter = ',', default_value = "128,128")]
    size: Vec<u32>,
    /// Which animation of the rig to play.
    #[arg(long, default_value_t = 0)]
    animation: usize,
    /// The camera's turn over the frames, in degrees.
    #[arg(long, default_value_t = 90.0)]
    sweep: f32,
    /// Hold out every N-th frame as a view (0: none).
    #[arg(long, default_value_t = 8)]
    eval_every: u32,
    /// Hold out frames whose clip time lies in this fraction of the clip as novel poses.
    #[arg(long, value_delimiter = ',', default_value = "0.55,0.7")]
    novel_poses: Vec<f32>,
    /// Text for ATTRIBUTION.txt beside the copied rig (a CC-BY model needs its credit kept).
    #[arg(long)]
    attribution: Option<String>,
    /// Write the training frames' poses off by a random rotation of about this many degrees per
    /// joint (rotation_offsets; the images show the true pose), to exercise --refine-poses.
    #[arg(long, value_name = "DEGREES", default_value_t = 0.0)]
    pose_noise: f32,
    /// Seed of the pose noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

#[derive(clap::Args)]
pub struct TrainArgs {
    /// The avatar dataset folder (avatar.json, cameras.json, images/, poses/).
    dataset: PathBuf,
    /// The output folder (created; refused if it holds an avatar.json).
    #[arg(short, long)]
    output: PathBuf,
    #[arg(long, default_value_t = 2000)]
    iters: u32,
    /// Canonical Gaussians sampled on the template.
    #[arg(long, default_value_t = 10_000)]
    gaussians: usize,
    #[arg(long, default_value_t = 1)]
    sh_degree: u32,
    /// Weight of 1 - SSIM in the photometric loss.
    #[arg(long, value_name = "λ", default_value_t = 0.2)]
    lambda_dssim: f32,
    /// The deterministic backward: the same avatar run to run.
    #[arg(long)]
    deterministic: bool,
    /// Refine each training frame's pose (a rotation per joint and the root's translation) with
    /// the image loss, from a tenth of the iterations on.
    #[arg(long)]
    refine_poses: bool,
    /// Adam's rate for the pose corrections (radians; the root translation: times the figure's
    /// height).
    #[arg(long, default_value_t = 5e-3)]
    pose_lr: f32,
    /// The structure-aware decoder's feature planes: none, triplane (xy, xz, yz, summed) or
    /// hexplane (also xt, yt, zt over the frame's time, multiplied).
    #[arg(long, value_enum, default_value = "none")]
    planes: PlanesArg,
    /// Channels per plane texel.
    #[arg(long, default_value_t = 16)]
    plane_channels: u32,
    /// The planes' spatial resolution per level.
    #[arg(long, value_delimiter = ',', default_value = "32,64")]
    plane_res: Vec<u32>,
    /// A hexplane's texels along time.
    #[arg(long, default_value_t = 25)]
    time_res: u32,
    /// The decoder MLP's hidden widths.
    #[arg(long, value_delimiter = ',', default_value = "32,32")]
    mlp_hidden: Vec<u32>,
    /// Write OUT/avatar-ckpt.npz every N iterations (0: only when stopped and at the end).
    #[arg(long, value_name = "N", default_value_t = 500)]
    checkpoint_every: u32,
    /// Continue an interrupted run from its checkpoint (OUT/avatar-ckpt.npz) up to --iters;
    /// the dataset and the shape options must be the run's.
    #[arg(long, value_name = "CKPT")]
    resume: Option<PathBuf>,
    /// A body part trained with its own Gaussians, decoder and loss weight: `hands` (the rig's
    /// joints named hand, wrist or a finger, and those below them) or NAME=JOINT,JOINT (those
    /// joints and everything below them).
    #[arg(long, value_name = "PART")]
    part: Option<vksplat::avatar::PartSpec>,
    /// The part's own Gaussians, sampled on its surface on top of --gaussians.
    #[arg(long, value_name = "N", default_value_t = 2000, requires = "part")]
    part_gaussians: usize,
    /// The image loss's L1 weight inside the part's box in each frame (1: as elsewhere).
    #[arg(long, value_name = "W", default_value_t = 4.0, requires = "part")]
    part_weight: f32,
    /// The part's decoder planes' resolutions (with --planes; default twice --plane-res).
    #[arg(long, value_delimiter = ',', requires = "part")]
    part_plane_res: Option<Vec<u32>>,
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum PlanesArg {
    None,
    Triplane,
    Hexplane,
}

#[derive(clap::Args)]
pub struct ExportArgs {
    /// A folder written by `avatar train`.
    avatar: PathBuf,
    /// Seconds into the animation.
    #[arg(long)]
    time: f32,
    #[arg(long, default_value_t = 0)]
    animation: usize,
    /// The PLY to write.
    #[arg(short, long)]
    output: PathBuf,
}

type CliResult = Result<(), Box<dyn std::error::Error>>;

pub fn run(ctx: Option<&Arc<Context>>, command: &AvatarCommand) -> CliResult {
    match (command, ctx) {
        (AvatarCommand::MakeDataset(args), _) => make_dataset(args),
        (AvatarCommand::Train(args), Some(ctx)) => train(ctx, args),
        (AvatarCommand::Export(args), Some(ctx)) => export(ctx, args),
        (AvatarCommand::Render(args), Some(ctx)) => render(ctx, args),
        _ => Err("avatar: this command needs a device".into()),
    }
}

fn make_dataset(args: &MakeDatasetArgs) -> CliResult {
    let [width, height] = args.size[..] else {
        return Err(format!("--size {:?}: give width,height", args.size).into());
    };
    let [a, b] = args.novel_poses[..] else {
        return Err(format!("--novel-poses {:?}: give start,end (fractions of the clip)", args.novel_poses).into());
    };
    if !(a.is_finite() && b.is_finite()) {
        return Err(format!("--novel-poses {a},{b}: not finite").into());
    }
    let opts = SynthOptions {
        frames: args.frames,
        width,
        height,
        animation: args.animation,
        sweep_degrees: args.sweep,
        eval_every: args.eval_every,
        novel_poses: (a, b),
        attribution: args.attribution.clone(),
        pose_noise_degrees: args.pose_noise,
        seed: args.seed,
        ..SynthOptions::default()
    };
    let s = make_avatar_dataset(&args.rig, &args.output, &opts)?;
    say!(
        "wrote {}: {} frames over {:.2} s of animation {} ({} train, {} held-out views, {} novel poses)",
        args.output.display(),
        args.frames,
        s.clip_seconds,
        args.animation,
        s.train,
        s.eval_views,
        s.novel_poses
    );
    Ok(())
}

fn copy_file(from: &Path, to: &Path) -> CliResult {
    let bytes = std::fs::read(from).map_err(|e| format!("{}: {e}", from.display()))?;
    let tmp = to.with_extension("tmp-copy");
    std::fs::write(&tmp, bytes).map_err(|e| format!("{}: {e}", tmp.display()))?;
    std::fs::rename(&tmp, to).map_err(|e| format!("{}: {e}", to.display()))?;
    Ok(())
}

fn train(ctx: &Arc<Context>, args: &TrainArgs) -> CliResult {
    let desc = args.output.join(AVATAR_JSON);
    if desc.exists() {
        return Err(format!("{}: exists; choose another -o folder (nothing was overwritten)", desc.display()).into());
    }
    if args.output.exists() && !args.output.is_dir() {
        return Err(format!("-o {}: not a folder", args.output.display()).into());
    }
    let ckpt = args.output.join(AVATAR_CHECKPOINT);
    if ckpt.exists() && args.resume.is_none() {
        return Err(format!(
            "{}: an interrupted run's checkpoint; continue it with --resume {} or choose another -o (nothing was \
             overwritten)",
            ckpt.display(),
            ckpt.display()
        )
        .into());
    }
    let data = AvatarDataset::load(&args.dataset)?;
    let rig_name = data.rig_path.file_name().ok_or("the rig path has no file name")?.to_os_string();
    if args.output.canonicalize().ok() == args.dataset.canonicalize().ok() {
        return Err("-o is the dataset folder; choose another".into());
    }
    let decoder = match args.planes {
        PlanesArg::None => None,
        kind => Some(DecoderConfig {
            planes: if kind == PlanesArg::Hexplane {
                PlaneKind::Hexplane { time_resolution: args.time_res }
            } else {
                PlaneKind::Triplane
            },
            channels: args.plane_channels,
            resolutions: args.plane_res.clone(),
            hidden: args.mlp_hidden.clone(),
            ..DecoderConfig::default()
        }),
    };
    let part = args.part.as_ref().map(|spec| PartConfig {
        spec: spec.clone(),
        gaussians: args.part_gaussians,
        loss_weight: args.part_weight,
        decoder: decoder.as_ref().map(|d| DecoderConfig {
            resolutions: args.part_plane_res.clone().unwrap_or_else(|| d.resolutions.iter().map(|r| 2 * r).collect()),
            ..d.clone()
        }),
    });
    let config = AvatarConfig {
        gaussians: args.gaussians,
        iterations: args.iters,
        sh_degree: args.sh_degree,
        lambda_dssim: args.lambda_dssim,
        seed: args.seed,
        deterministic: args.deterministic,
        refine_poses: args.refine_poses,
        pose_lr: args.pose_lr,
        eval_image_dir: Some(args.output.join("eval")),
        decoder,
        part,
        checkpoint: Some(ckpt.clone()),
        checkpoint_every: args.checkpoint_every,
        resume: args.resume.clone(),
        ..AvatarConfig::default()
    };
    say!(
        "avatar: {} frames ({} train) of {}, {} joints, {} Gaussians, {} iterations",
        data.frames.len(),
        data.split(vksplat::avatar::FrameSplit::Train).count(),
        data.root.display(),
        data.rig.joints.len(),
        args.gaussians,
        args.iters
    );
    std::fs::create_dir_all(&args.output).map_err(|e| format!("{}: {e}", args.output.display()))?;
    let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    super::stop_on_signals(stop.clone())?;
    let result = train_avatar_until(ctx, &data, &config, &stop, &mut CliObserver)?;
    vksplat::io::save_ply(args.output.join("canonical.ply"), &result.model.canonical, None)?;
    result.model.save_skin(&args.output.join(SKIN_NPZ))?;
    if let Some(d) = &result.decoder {
        let part = result.part_decoder.as_ref().zip(result.part_first);
        vksplat::avatar::save_decoders(&args.output.join(DECODER_NPZ), d, part)?;
    }
    // A glTF rig is copied beside the avatar; an SMPL-family model (not redistributable) is
    // referred to by its absolute path, with the dataset's betas.
    let smpl = data.rig_path.extension().and_then(|e| e.to_str()).is_some_and(|e| e.eq_ignore_ascii_case("npz"));
    let rig_ref = if smpl {
        let abs = data.rig_path.canonicalize().map_err(|e| format!("{}: {e}", data.rig_path.display()))?;
        abs.to_string_lossy().into_owned()
    } else {
        copy_file(&data.rig_path, &args.output.join(&rig_name))?;
        rig_name.to_string_lossy().into_owned()
    };
    let betas = std::fs::read(data.root.join(AVATAR_JSON))
        .ok()
        .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
        .and_then(|d| d.get("betas").cloned());
    let attribution = data.root.join("ATTRIBUTION.txt");
    if attribution.is_file() {
        copy_file(&attribution, &args.output.join("ATTRIBUTION.txt"))?;
    }
    if result.interrupted {
        // No avatar.json: the folder is an interrupted run's, which --resume continues.
        say!(
            "interrupted at iteration {} of {}: wrote the avatar so far ({}) and {}; continue with --resume {}",
            result.iterations,
            args.iters,
            args.output.join("canonical.ply").display(),
            ckpt.display(),
            ckpt.display()
        );
        return Ok(());
    }
    let scores = |r: &vksplat::train::EvalReport| serde_json::json!({ "frames": r.views.len(), "psnr": finite(r.mean_psnr()), "ssim": finite(r.mean_ssim()) });
    let json = serde_json::json!({
        "version": 1,
        "rig": rig_ref,
        "betas": betas,
        "gaussians": result.model.canonical.len(),
        "iterations": args.iters,
        "eval_views": scores(&result.eval_views),
        "novel_poses": scores(&result.novel_poses),
        "refine_poses": args.refine_poses,
        "decoder": result.decoder.as_ref().map(|_| DECODER_NPZ),
        "pose_vertex_error": [result.pose_vertex_error.0, result.pose_vertex_error.1],
        "part": args.part.as_ref().map(|p| serde_json::json!({
            "name": p.name,
            "first_gaussian": result.part_first,
            "box_psnr": result.part_psnr.map(|(a, b)| [finite(a), finite(b)]),
        })),
    });
    let text = serde_json::to_string_pretty(&json)?;
    let tmp = desc.with_extension("json.tmp");
    std::fs::write(&tmp, text).map_err(|e| format!("{}: {e}", tmp.display()))?;
    std::fs::rename(&tmp, &desc).map_err(|e| format!("{}: {e}", desc.display()))?;
    for (what, r) in [("held-out views", &result.eval_views), ("novel poses", &result.novel_poses)] {
        if r.views.is_empty() {
            say!("{what}: none");
        } else {
            say!("{what}: PSNR {:.2} dB, SSIM {:.4} over {} frames", r.mean_psnr(), r.mean_ssim(), r.views.len());
        }
    }
    if let (Some(p), Some((a, b))) = (&args.part, result.part_psnr) {
        say!(
            "part {}: PSNR inside its box {a:.2} dB (held-out views), {b:.2} dB (novel poses); its Gaussians from {}",
            p.name,
            result.part_first.unwrap_or(0)
        );
    }
    let (before, after) = result.pose_vertex_error;
    if before > 0.0 {
        let n = result.corrections.len().max(1) as f64;
        let moved = result.corrections.iter().map(|c| c.mean_angle()).sum::<f64>() / n;
        say!(
            "training poses: the surface {:.2}% of the figure's height off the animation's pose before refinement, \
             {:.2}% after (corrections of {:.2}° per joint on average)",
            100.0 * before,
            100.0 * after,
            moved.to_degrees()
        );
    }
    say!("trained in {:.1} s; wrote {}", result.seconds, args.output.display());
    Ok(())
}

/// JSON has no NaN: a mean over no frames is null.
fn finite(v: f64) -> serde_json::Value {
    if v.is_finite() {
        serde_json::json!(v)
    } else {
        serde_json::Value::Null
    }
}

/// A trained avatar folder: its rig, model, decoder and a body part's decoder with the first
/// of its Gaussians (when it has them).
type LoadedAvatar = (Rig, AvatarModel, Option<DecoderModel>, Option<(DecoderModel, u32)>);

/// A trained avatar folder's rig, model and decoders (when it has them).
fn load_avatar(dir: &Path) -> Result<LoadedAvatar, Box<dyn std::error::Error>> {
    let desc_path = dir.join(AVATAR_JSON);
    let desc: serde_json::Value = serde_json::from_slice(
        &std::fs::read(&desc_path).map_err(|e| format!("{}: {e} (not an avatar folder?)", desc_path.display()))?,
    )
    .map_err(|e| format!("{}: malformed JSON: {e}", desc_path.display()))?;
    let rig_name =
        desc.get("rig").and_then(|v| v.as_str()).ok_or_else(|| format!("{}: no \"rig\"", desc_path.display()))?;
    let betas = desc.get("betas").filter(|b| !b.is_null());
    let rig = vksplat::avatar::dataset::load_rig(&dir.join(rig_name), betas)?;
    let canonical = vksplat::io::load_ply(dir.join("canonical.ply"))?.scene;
    let model = AvatarModel::load(canonical, &dir.join(SKIN_NPZ), rig.joints.len())?;
    let decoder_path = dir.join(DECODER_NPZ);
    let (decoder, part) = if decoder_path.exists() {
        (Some(DecoderModel::load(&decoder_path)?), vksplat::avatar::load_part_decoder(&decoder_path)?)
    } else {
        (None, None)
    };
    Ok((rig, model, decoder, part))
}

fn export(ctx: &Arc<Context>, args: &ExportArgs) -> CliResult {
    let canonical_path = args.avatar.join("canonical.ply");
    let (skin_path, decoder_path) = (args.avatar.join(SKIN_NPZ), args.avatar.join(DECODER_NPZ));
    check_output(
        &args.output,
        &[("canonical", canonical_path.as_path()), ("skin", skin_path.as_path()), ("decoder", decoder_path.as_path())],
    )?;
    let (rig, model, decoder, part) = load_avatar(&args.avatar)?;
    let local = rig.local_pose(args.animation, args.time)?;
    let skin = rig.skin_matrices_world(&rig.world_matrices(&local));
    let part = part.as_ref().map(|(d, first)| (d, *first));
    let avatar = GpuAvatar::with_decoders(ctx, &model, &rig, decoder.as_ref(), part, false)?;
    let pose = PoseSpec::Animation { animation: args.animation, time: args.time };
    avatar.pose(ctx, &skin, clip_time(&rig, &pose).unwrap_or(0.0))?;
    let posed = avatar.posed.download()?;
    vksplat::io::save_ply(&args.output, &posed, None)?;
    say!(
        "wrote {} ({} Gaussians at {:.3} s of animation {})",
        args.output.display(),
        posed.len(),
        args.time,
        args.animation
    );
    Ok(())
}

fn render(ctx: &Arc<Context>, args: &RenderArgs) -> CliResult {
    use vksplat::avatar::dataset::{posed_locals, read_pose};
    if args.poses.is_none() && args.time.is_none() {
        return Err("avatar render: give --poses DIR or --time T".into());
    }
    let cameras = vksplat::io::load_cameras_json(&args.camera)?;
    if cameras.is_empty() {
        return Err(format!("{}: no cameras", args.camera.display()).into());
    }
    let (rig, model, decoder, part) = load_avatar(&args.avatar)?;
    // Every pose first: a bad pose file is an error before anything is written.
    let mut frames = Vec::with_capacity(cameras.len());
    for c in &cameras {
        if c.name.is_empty() || c.name.contains(['/', '\\']) || c.name.starts_with('.') {
            return Err(format!("{}: img_name {:?} is not a plain file name", args.camera.display(), c.name).into());
        }
        let pose = match (&args.poses, args.time) {
            (Some(dir), _) => read_pose(&dir.join(format!("{}.json", c.name)), &c.name, &rig)?,
            (None, Some(t)) => (PoseSpec::Animation { animation: args.animation, time: t }, Vec::new()),
            (None, None) => unreachable!("checked above"),
        };
        let local = posed_locals(&rig, &pose.0, &pose.1)?;
        // A time-aware decoder's time: the clip's, else the camera's place in the list.
        let time = clip_time(&rig, &pose.0).unwrap_or(frames.len() as f32 / (cameras.len().max(2) - 1) as f32);
        frames.push((c, rig.skin_matrices_world(&rig.world_matrices(&local)), time));
    }
    std::fs::create_dir_all(&args.output).map_err(|e| format!("{}: {e}", args.output.display()))?;
    let part = part.as_ref().map(|(d, first)| (d, *first));
    let avatar = GpuAvatar::with_decoders(ctx, &model, &rig, decoder.as_ref(), part, false)?;
    let mut renderer = vksplat::render::Renderer::new(ctx)?;
    let ext = if args.exr { "exr" } else { "png" };
    for (c, skin, time) in &frames {
        avatar.pose(ctx, skin, *time)?;
        let out = renderer.render(&avatar.posed, &c.camera, &vksplat::render::RenderOptions::default())?;
        vksplat::io::save_render(args.output.join(format!("{}.{ext}", c.name)), &out)?;
    }
    say!("wrote {} frames to {}", frames.len(), args.output.display());
    Ok(())
}
