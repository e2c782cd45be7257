//! A monocular avatar dataset made from a rigged glTF (issue 12, verification): the skinned mesh
//! rasterised on the CPU at frames of its animation from a slowly moving camera, shaded, with a
//! procedural pattern fixed to the surface (so there is detail to learn) and a foreground mask.
//! Written in the layout [`super::dataset`] reads.
//!
//! The pattern is a 3D checker of the bind-pose position (it moves with the skin) times a colour
//! per dominant joint; shading is Lambert from a light fixed in the world plus ambient, so a
//! pose changes the shading as a real capture's would. Each pixel averages `supersample²`
//! samples (z-buffered, perspective-correct interpolation).

use std::path::Path;

use glam::{DVec3, Mat4, Vec3};

use super::dataset::{FrameSplit, AVATAR_JSON, AVATAR_VERSION};
use crate::camera::Camera;
use crate::error::{Error, Result};
use crate::io::{save_cameras_json, save_png_rgb, write_atomic, NamedCamera};

/// `bytes` written to `path` atomically.
pub(crate) fn write_bytes(path: &Path, bytes: &[u8]) -> Result<()> {
    use std::io::Write;
    write_atomic(path, |w| w.write_all(bytes))
}
use crate::rig::{skin_positions_f64, Rig, SkinnedMesh};

/// How [`make_avatar_dataset`] films the rig.
#[derive(Clone, Debug, PartialEq)]
pub struct SynthOptions {
    pub frames: u32,
    pub width: u32,
    pub height: u32,
    /// The animation to play (its whole clip, start to end, over the frames).
    pub animation: usize,
    /// The camera's total turn about the vertical axis over the frames, in degrees.
    pub sweep_degrees: f32,
    /// Samples per pixel along each axis.
    pub supersample: u32,
    /// Every N-th frame is held out (a view never trained on; its pose lies between trained ones).
    pub eval_every: u32,
    /// Frames whose clip time lies in this fraction of the clip (start, end in 0..1) are held out
    /// as novel poses: no training frame has a pose from that stretch.
    pub novel_poses: (f32, f32),
    /// Text written to `ATTRIBUTION.txt` beside the copied rig (a CC-BY model needs it).
    pub attribution: Option<String>,
    /// The training frames' pose files get `rotation_offsets` on every joint: a random axis and
    /// an angle of this many degrees times |N(0, 1)| (an estimated pose's error; the images show
    /// the true pose). Held-out frames keep exact poses. 0: none.
    pub pose_noise_degrees: f32,
    /// Seed of the pose noise.
    pub seed: u64,
}

impl Default for SynthOptions {
    fn default() -> Self {
        Self {
            frames: 60,
            width: 128,
            height: 128,
            animation: 0,
            sweep_degrees: 90.0,
            supersample: 3,
            eval_every: 8,
            novel_poses: (0.55, 0.7),
            attribution: None,
            pose_noise_degrees: 0.0,
            seed: 1,
        }
    }
}

/// What [`make_avatar_dataset`] wrote.
#[derive(Clone, Debug, PartialEq)]
pub struct SynthSummary {
    pub train: usize,
    pub eval_views: usize,
    pub novel_poses: usize,
    /// The clip's length in seconds (0 for a rig without that animation's keys).
    pub clip_seconds: f32,
}

/// The figure's frame in world space (glTF: +Y up, the model faces +Z): the bind pose's box.
struct Framing {
    centre: Vec3,
    height: f32,
}

fn framing(rig: &Rig, mesh: &SkinnedMesh) -> Result<Framing> {
    let world = rig.skin_matrices_world(&rig.world_matrices(&rig.bind_pose()));
    let posed = skin_positions_f64(mesh, &world);
    let (mut lo, mut hi) = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
    for p in &posed {
        let p = DVec3::from_array(*p);
        lo = lo.min(p);
        hi = hi.max(p);
    }
    let size = hi - lo;
    if !size.is_finite() || size.max_element() <= 0.0 {
        return Err(Error::InvalidArgument("the rig's mesh has no extent in its bind pose".into()));
    }
    Ok(Framing { centre: ((lo + hi) * 0.5).as_vec3(), height: size.max_element() as f32 })
}

/// The camera of frame `k` of `n`: at 2.3 figure heights from the centre, slightly above it,
/// turned `sweep` degrees in all about +Y from the figure's front (+Z), field of view ~30°.
pub fn frame_camera(rig: &Rig, mesh: &SkinnedMesh, k: u32, opts: &SynthOptions) -> Result<Camera> {
    let f = framing(rig, mesh)?;
    let s = if opts.frames > 1 { k as f32 / (opts.frames - 1) as f32 } else { 0.0 };
    let azimuth = (s - 0.5) * opts.sweep_degrees.to_radians() + 0.35;
    let elevation = 0.15f32;
    let distance = 2.3 * f.height;
    let dir = Vec3::new(azimuth.sin() * elevation.cos(), elevation.sin(), azimuth.cos() * elevation.cos());
    let focal = Camera::focal_from_fov(30f32.to_radians(), opts.width.min(opts.height));
    Ok(Camera::look_at(opts.width, opts.height, focal, focal, f.centre + dir * distance, f.centre, Vec3::Y))
}

/// A colour per joint (a fixed palette, cycled).
fn joint_colour(j: u32) -> DVec3 {
    const PALETTE: [[f64; 3]; 8] = [
        [0.85, 0.35, 0.25],
        [0.25, 0.55, 0.85],
        [0.35, 0.75, 0.35],
        [0.90, 0.75, 0.25],
        [0.65, 0.35, 0.80],
        [0.25, 0.75, 0.75],
        [0.90, 0.55, 0.65],
        [0.60, 0.60, 0.55],
    ];
    DVec3::from_array(PALETTE[j as usize % PALETTE.len()])
}

/// The surface pattern at bind-pose position `p`: a checker of cell `cell`, 0.55 or 1.
fn checker(p: DVec3, cell: f64) -> f64 {
    let c = (p / cell).floor();
    if (c.x + c.y + c.z).rem_euclid(2.0) < 0.5 {
        1.0
    } else {
        0.55
    }
}

/// Renders `mesh` skinned by `skin` (world-space joint matrices, [`Rig::skin_matrices_world`])
/// from `camera`: RGB (over black) and coverage per pixel, row-major.
pub fn render_skinned_mesh(
    mesh: &SkinnedMesh,
    skin: &[Mat4],
    camera: &Camera,
    supersample: u32,
) -> (Vec<f32>, Vec<f32>) {
    let (w, h) = (camera.width as usize, camera.height as usize);
    let ss = supersample.max(1) as usize;
    let (sw, sh) = (w * ss, h * ss);
    let posed = skin_positions_f64(mesh, skin);
    let skin64: Vec<glam::DMat4> = skin.iter().map(Mat4::as_dmat4).collect();
    // Per vertex: camera-space position, world normal (blended linear parts), albedo.
    let w2c = camera.world_to_camera.as_dmat4();
    let cam_pos: Vec<DVec3> = posed.iter().map(|p| w2c.transform_point3(DVec3::from_array(*p))).collect();
    let bind: Vec<DVec3> = mesh.positions.iter().map(|p| Vec3::from_array(*p).as_dvec3()).collect();
    let (mut lo, mut hi) = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
    for p in &bind {
        lo = lo.min(*p);
        hi = hi.max(*p);
    }
    let cell = ((hi - lo).max_element() / 16.0).max(1e-6);
    let mut normals = vec![DVec3::ZERO; posed.len()];
    if let Some(ns) = &mesh.normals {
        for (v, n) in ns.iter().enumerate() {
            let mut acc = DVec3::ZERO;
            for (&j, &wt) in mesh.joints[v].iter().zip(&mesh.weights[v]) {
                if let Some(m) = skin64.get(j as usize) {
                    acc += f64::from(wt) * m.transform_vector3(Vec3::from_array(*n).as_dvec3());
                }
            }
            normals[v] = acc.normalize_or_zero();
        }
    } else {
        for t in mesh.indices.chunks_exact(3) {
            let [a, b, c] = [t[0], t[1], t[2]].map(|i| DVec3::from_array(posed[i as usize]));
            let n = (b - a).cross(c - a);
            for &i in t {
                normals[i as usize] += n;
            }
        }
        for n in &mut normals {
            *n = n.normalize_or_zero();
        }
    }
    let albedo: Vec<DVec3> = (0..posed.len())
        .map(|v| {
            let (k, _) =
                mesh.weights[v].iter().enumerate().fold((0, -1.0f32), |b, (k, &x)| if x > b.1 { (k, x) } else { b });
            joint_colour(mesh.joints[v][k])
        })
        .collect();
    let light = DVec3::new(0.4, 0.8, 0.45).normalize();
    let eye = camera.position().as_dvec3();
    let (fx, fy, cx, cy) = (camera.fx as f64, camera.fy as f64, camera.cx as f64, camera.cy as f64);
    let near = f64::from(camera.near);
    let mut depth = vec![f64::INFINITY; sw * sh];
    let mut colour = vec![DVec3::ZERO; sw * sh];
    for t in mesh.indices.chunks_exact(3) {
        let ids = [t[0] as usize, t[1] as usize, t[2] as usize];
        let q = ids.map(|i| cam_pos[i]);
        if q.iter().any(|p| p.z <= near) {
            continue;
        }
        // Sample-grid coordinates of the corners.
        let s = ss as f64;
        let uv = q.map(|p| [(fx * p.x / p.z + cx) * s, (fy * p.y / p.z + cy) * s]);
        let area = (uv[1][0] - uv[0][0]) * (uv[2][1] - uv[0][1]) - (uv[2][0] - uv[0][0]) * (uv[1][1] - uv[0][1]);
        if area.abs() < 1e-12 {
            continue;
        }
        let x0 = uv.iter().map(|p| p[0]).fold(f64::INFINITY, f64::min).floor().max(0.0) as usize;
        let x1 = (uv.iter().map(|p| p[0]).fold(f64::NEG_INFINITY, f64::max).ceil() as i64).clamp(0, sw as i64) as usize;
        let y0 = uv.iter().map(|p| p[1]).fold(f64::INFINITY, f64::min).floor().max(0.0) as usize;
        let y1 = (uv.iter().map(|p| p[1]).fold(f64::NEG_INFINITY, f64::max).ceil() as i64).clamp(0, sh as i64) as usize;
        for y in y0..y1 {
            for x in x0..x1 {
                let (px, py) = (x as f64 + 0.5, y as f64 + 0.5);
                let edge = |a: [f64; 2], b: [f64; 2]| (b[0] - a[0]) * (py - a[1]) - (px - a[0]) * (b[1] - a[1]);
                let l = [edge(uv[1], uv[2]) / area, edge(uv[2], uv[0]) / area, edge(uv[0], uv[1]) / area];
                if l.iter().any(|&v| v < 0.0) {
                    continue;
                }
                // Perspective-correct weights.
                let pw = [l[0] / q[0].z, l[1] / q[1].z, l[2] / q[2].z];
                let inv_z = pw[0] + pw[1] + pw[2];
                let z = 1.0 / inv_z;
                let e = y * sw + x;
                if z >= depth[e] {
                    continue;
                }
                depth[e] = z;
                let wgt = pw.map(|v| v * z);
                let mix = |a: &[DVec3]| a[ids[0]] * wgt[0] + a[ids[1]] * wgt[1] + a[ids[2]] * wgt[2];
                let p_bind = mix(&bind);
                let mut n = mix(&normals).normalize_or_zero();
                let p_world = DVec3::from_array(posed[ids[0]]) * wgt[0]
                    + DVec3::from_array(posed[ids[1]]) * wgt[1]
                    + DVec3::from_array(posed[ids[2]]) * wgt[2];
                if n.dot(eye - p_world) < 0.0 {
                    n = -n;
                }
                let shade = 0.35 + 0.65 * n.dot(light).max(0.0);
                colour[e] = mix(&albedo) * checker(p_bind, cell) * shade;
            }
        }
    }
    let mut rgb = vec![0.0f32; 3 * w * h];
    let mut coverage = vec![0.0f32; w * h];
    let inv = 1.0 / (ss * ss) as f64;
    for y in 0..h {
        for x in 0..w {
            let (mut c, mut n) = (DVec3::ZERO, 0usize);
            for sy in 0..ss {
                for sx in 0..ss {
                    let e = (y * ss + sy) * sw + x * ss + sx;
                    if depth[e].is_finite() {
                        c += colour[e];
                        n += 1;
                    }
                }
            }
            let p = y * w + x;
            let c = c * inv;
            rgb[3 * p..3 * p + 3].copy_from_slice(&[c.x as f32, c.y as f32, c.z as f32]);
            coverage[p] = (n as f64 * inv) as f32;
        }
    }
    (rgb, coverage)
}

/// Which split frame `k` (clip fraction `s`) belongs to.
fn split_of(k: u32, s: f32, opts: &SynthOptions) -> FrameSplit {
    if s >= opts.novel_poses.0 && s <= opts.novel_poses.1 {
        FrameSplit::NovelPose
    } else if opts.eval_every > 0 && k % opts.eval_every == opts.eval_every / 2 {
        FrameSplit::EvalView
    } else {
        FrameSplit::Train
    }
}

/// Films the rig at `rig_path` into a dataset folder `out` (created; refused if it holds an
/// `avatar.json` already): `images/`, `masks/`, `poses/<frame>.json` (`{"animation", "time"}`),
/// `cameras.json` (the 3DGS layout), `avatar.json` (the rig, a copy of it beside, and each
/// frame's split) and, given one, `ATTRIBUTION.txt`.
pub fn make_avatar_dataset(rig_path: &Path, out: &Path, opts: &SynthOptions) -> Result<SynthSummary> {
    if opts.frames == 0 || opts.width == 0 || opts.height == 0 || opts.supersample == 0 || opts.supersample > 8 {
        return Err(Error::InvalidArgument(format!(
            "avatar dataset: {} frames of {}×{} with {}× supersampling (frames and sizes ≥ 1, supersampling 1..=8)",
            opts.frames, opts.width, opts.height, opts.supersample
        )));
    }
    if !(opts.pose_noise_degrees.is_finite() && opts.pose_noise_degrees >= 0.0) {
        return Err(Error::InvalidArgument(format!("avatar dataset: pose noise {}°", opts.pose_noise_degrees)));
    }
    let rig = Rig::load_gltf(rig_path)?;
    let mesh = rig.mesh.as_ref().ok_or_else(|| Error::Format {
        path: rig_path.to_path_buf(),
        reason: "the skin's node has no mesh to film".into(),
    })?;
    let times = rig.keyframe_times(opts.animation);
    if rig.animations.get(opts.animation).is_none() {
        return Err(Error::InvalidArgument(format!(
            "{}: no animation {} (it has {})",
            rig_path.display(),
            opts.animation,
            rig.animations.len()
        )));
    }
    let (t0, t1) = (times.first().copied().unwrap_or(0.0), times.last().copied().unwrap_or(0.0));
    if out.join(AVATAR_JSON).exists() {
        return Err(Error::InvalidArgument(format!(
            "{} exists: not overwriting a dataset",
            out.join(AVATAR_JSON).display()
        )));
    }
    for d in ["images", "masks", "poses"] {
        std::fs::create_dir_all(out.join(d)).map_err(|e| crate::io::io_err(&out.join(d), e))?;
    }
    let rig_name = rig_path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "rig.gltf".into());
    let rig_bytes = std::fs::read(rig_path).map_err(|e| crate::io::io_err(rig_path, e))?;
    write_bytes(&out.join(&rig_name), &rig_bytes)?;
    if let Some(text) = &opts.attribution {
        write_bytes(&out.join("ATTRIBUTION.txt"), format!("{text}\n").as_bytes())?;
    }
    let mut rng = crate::rng::SplitMix64(opts.seed);
    let mut cameras = Vec::new();
    let mut frames = Vec::new();
    let mut summary = SynthSummary { train: 0, eval_views: 0, novel_poses: 0, clip_seconds: t1 - t0 };
    for k in 0..opts.frames {
        let s = if opts.frames > 1 { k as f32 / (opts.frames - 1) as f32 } else { 0.0 };
        let time = t0 + s * (t1 - t0);
        let name = format!("{k:04}");
        let camera = frame_camera(&rig, mesh, k, opts)?;
        let local = rig.local_pose(opts.animation, time)?;
        let skin = rig.skin_matrices_world(&rig.world_matrices(&local));
        let (rgb, coverage) = render_skinned_mesh(mesh, &skin, &camera, opts.supersample);
        save_png_rgb(out.join("images").join(format!("{name}.png")), opts.width, opts.height, &rgb)?;
        let mask: Vec<f32> = coverage.iter().flat_map(|&c| [if c > 0.0 { 1.0 } else { 0.0 }; 3]).collect();
        save_png_rgb(out.join("masks").join(format!("{name}.png")), opts.width, opts.height, &mask)?;
        let split = split_of(k, s, opts);
        let mut pose = serde_json::json!({ "animation": opts.animation, "time": time });
        if split == FrameSplit::Train && opts.pose_noise_degrees > 0.0 {
            let offsets: serde_json::Map<String, serde_json::Value> = rig
                .joints
                .iter()
                .map(|joint| {
                    let axis =
                        DVec3::new(rng.next_normal(), rng.next_normal(), rng.next_normal()).normalize_or(DVec3::Y);
                    let angle = f64::from(opts.pose_noise_degrees).to_radians() * rng.next_normal().abs();
                    let v = axis * angle;
                    (joint.name.clone(), serde_json::json!([v.x, v.y, v.z]))
                })
                .collect();
            pose["rotation_offsets"] = serde_json::Value::Object(offsets);
        }
        write_bytes(&out.join("poses").join(format!("{name}.json")), pose.to_string().as_bytes())?;
        match split {
            FrameSplit::Train => summary.train += 1,
            FrameSplit::EvalView => summary.eval_views += 1,
            FrameSplit::NovelPose => summary.novel_poses += 1,
        }
        frames.push(serde_json::json!({ "name": name, "split": split.name() }));
        cameras.push(NamedCamera { id: u64::from(k), name, camera });
    }
    save_cameras_json(out.join("cameras.json"), &cameras)?;
    let avatar = serde_json::json!({ "version": AVATAR_VERSION, "rig": rig_name, "frames": frames });
    let text = serde_json::to_string_pretty(&avatar).map_err(|e| Error::InvalidArgument(e.to_string()))?;
    write_bytes(&out.join(AVATAR_JSON), text.as_bytes())?;
    Ok(summary)
}
