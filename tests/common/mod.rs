//! Shared test harness: one validation-enabled context per test binary, seeded randomness
//! (fresh seed per run, printed so a failure can be replayed with VKSPLAT_TEST_SEED).
#![allow(dead_code)]

pub mod fd;
pub mod mlp;
pub mod train;

use std::sync::{Arc, Mutex, MutexGuard, OnceLock};

use vksplat::reference::render2dgs::{evaluate, surfel_tile_lists, ProjectedSurfel};
use vksplat::reference::{self, ProjectedGaussian};
use vksplat::render::Renderer;
use vksplat::vk::{Context, ContextOptions};

/// The contexts of this binary's tests: one per test thread running at once (libtest runs
/// `RUST_TEST_THREADS`, by default the core count). Each context has its own queue, and
/// lavapipe compiles a pipeline (LLVM, most of a short test's time) at its first dispatch,
/// on the queue's thread: one shared context would compile every test's shaders one after
/// another on one core.
const CONTEXT_SLOTS: usize = 4;

struct Slots {
    contexts: [OnceLock<Arc<Context>>; CONTEXT_SLOTS],
    renderers: [OnceLock<Mutex<Renderer>>; CONTEXT_SLOTS],
    /// Test threads using each slot now.
    users: Mutex<[usize; CONTEXT_SLOTS]>,
}

fn slots() -> &'static Slots {
    static SLOTS: OnceLock<Slots> = OnceLock::new();
    SLOTS.get_or_init(|| Slots {
        contexts: Default::default(),
        renderers: Default::default(),
        users: Mutex::new([0; CONTEXT_SLOTS]),
    })
}

/// This thread's slot: taken at its first call (the least used of the first `threads`), given
/// back when the thread (a test) ends.
struct SlotGuard(usize);

impl Drop for SlotGuard {
    fn drop(&mut self) {
        let mut users = slots().users.lock().unwrap_or_else(|p| p.into_inner());
        users[self.0] -= 1;
    }
}

fn slot() -> usize {
    thread_local! {
        static SLOT: SlotGuard = {
            let threads = std::env::var("RUST_TEST_THREADS")
                .ok()
                .and_then(|v| v.parse::<usize>().ok())
                .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
                .clamp(1, CONTEXT_SLOTS);
            let mut users = slots().users.lock().unwrap_or_else(|p| p.into_inner());
            let i = (0..threads).min_by_key(|&i| (users[i], i)).unwrap_or(0);
            users[i] += 1;
            SlotGuard(i)
        };
    }
    SLOT.with(|s| s.0)
}

/// A value built once per test context: kernels (their pipelines belong to one context) that
/// a binary's tests share. A plain `static OnceLock` would hand one context's pipelines to
/// tests running on another (a crash in the validation layer, or worse).
pub struct PerContext<T>([OnceLock<T>; CONTEXT_SLOTS]);

impl<T> PerContext<T> {
    pub const fn new() -> Self {
        Self([const { OnceLock::new() }; CONTEXT_SLOTS])
    }

    /// The calling test's value, made with its context on first use.
    pub fn get(&self, make: impl FnOnce(&Arc<Context>) -> T) -> &T {
        self.0[slot()].get_or_init(|| make(&ctx()))
    }
}

impl<T> Default for PerContext<T> {
    fn default() -> Self {
        Self::new()
    }
}

/// The test's context (one per concurrently running test thread, see [`CONTEXT_SLOTS`]; a
/// test sees the same one throughout). Validation is always on in tests (VKSPLAT_VALIDATION
/// is forced).
pub fn ctx() -> Arc<Context> {
    slots().contexts[slot()]
        .get_or_init(|| {
            let mut opts = ContextOptions::from_env();
            opts.validation = true;
            // VKSPLAT_TEST_TUNE="key=value,key=value": profile overrides for this binary's
            // contexts (tools/test.sh runs some binaries with wide_always=on). Tests only: the
            // library never reads kernel shapes from the environment.
            if let Ok(tune) = std::env::var("VKSPLAT_TEST_TUNE") {
                opts.tune = vksplat::vk::ProfileOverride::parse_list(&tune).expect("VKSPLAT_TEST_TUNE: key=value,...");
            }
            let ctx = Context::with_options(&opts).expect("create Vulkan context (is mesa-vulkan-drivers installed?)");
            eprintln!(
                "test device: {} subgroup {} profile {}",
                ctx.info().name,
                ctx.info().subgroup_size,
                ctx.profile().summary()
            );
            ctx
        })
        .clone()
}

/// One renderer per context (pipelines are built once), locked for the caller: tests of a
/// binary run in parallel threads and a frame's buffers live in the renderer.
pub fn renderer() -> MutexGuard<'static, Renderer> {
    slots().renderers[slot()]
        .get_or_init(|| Mutex::new(Renderer::new(&ctx()).expect("renderer pipelines")))
        .lock()
        .unwrap_or_else(|p| p.into_inner())
}

/// Uniform f32 draws from an [`Rng`] (scene and camera generators).
pub struct Gen<'a>(pub &'a mut Rng);

impl Gen<'_> {
    /// In [0, 1), 24 random bits.
    pub fn unit(&mut self) -> f32 {
        (self.0.next_u32() >> 8) as f32 / (1u32 << 24) as f32
    }
    pub fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.unit()
    }
    pub fn below(&mut self, n: u32) -> u32 {
        self.0.below(n)
    }
}

/// `n` small Gaussians at depths 2.5..5 inside the view of a camera at the origin looking down
/// +z (about ±24° by ±19°), SH degree `degree`: DC coefficients in ±0.5, higher ones in ±0.1.
pub fn front_scene(rng: &mut Rng, n: usize, degree: u32) -> vksplat::scene::GaussianScene {
    let mut g = Gen(rng);
    let coeffs = 3 * vksplat::scene::sh_coeffs(degree) as usize;
    let mut s = vksplat::scene::GaussianScene { sh_degree: degree, ..Default::default() };
    for _ in 0..n {
        let z = g.range(2.5, 5.0);
        s.means.push([z * g.range(-0.45, 0.45), z * g.range(-0.35, 0.35), z]);
        let ls = g.range(-3.5, -2.0);
        s.log_scales.push([ls, ls + g.range(-0.3, 0.3), ls + g.range(-0.3, 0.3)]);
        s.quats.push([g.range(0.5, 1.0), g.range(-0.5, 0.5), g.range(-0.5, 0.5), g.range(-0.5, 0.5)]);
        s.opacity_logits.push(g.range(-1.0, 2.0));
        s.sh.extend((0..coeffs).map(|k| if k < 3 { g.range(-0.5, 0.5) } else { g.range(-0.1, 0.1) }));
    }
    s
}

/// A random camera on a sphere of radius 3.5..5 around the origin, looking at it (world +y
/// up), horizontal field of view 0.7..1.1 rad, fy within 5% of fx: the backward and feature
/// tests' camera.
pub fn orbit_camera(g: &mut Gen, width: u32, height: u32) -> vksplat::camera::Camera {
    use glam::Vec3;
    use vksplat::camera::Camera;
    let theta = g.range(0.0, std::f32::consts::TAU);
    let phi = g.range(-0.8, 0.8);
    let dist = g.range(3.5, 5.0);
    let eye = Vec3::new(phi.cos() * theta.cos(), phi.sin(), phi.cos() * theta.sin()) * dist;
    let fx = Camera::focal_from_fov(g.range(0.7, 1.1), width);
    Camera::look_at(width, height, fx, fx * g.range(0.95, 1.05), eye, Vec3::ZERO, Vec3::Y)
}

/// `cam` as an orthographic camera that shows the plane through the world origin (at its depth
/// in `cam`) at `cam`'s scale: fx, fy divided by that depth.
pub fn orthographic(cam: &vksplat::camera::Camera) -> vksplat::camera::Camera {
    let d = cam.world_to_camera.transform_point3(glam::Vec3::ZERO).z;
    vksplat::camera::Camera {
        fx: cam.fx / d,
        fy: cam.fy / d,
        ..cam.with_model(vksplat::camera::CameraModel::Orthographic)
    }
}

/// Fails the test if validation reported anything on this thread.
pub fn assert_validation_clean(ctx: &Context) {
    let msgs = ctx.take_validation_messages();
    assert!(msgs.is_empty(), "validation messages:\n{}", msgs.join("\n"));
}

/// splitmix64: small, fast, good enough for test data.
pub struct Rng(u64);

impl Rng {
    /// A generator for `test_name`: VKSPLAT_TEST_SEED if set, else a fresh seed (printed).
    pub fn for_test(test_name: &str) -> Self {
        let seed = std::env::var("VKSPLAT_TEST_SEED").ok().and_then(|s| s.parse().ok()).unwrap_or_else(|| {
            let t =
                std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_nanos()).unwrap_or(0);
            (t as u64) ^ (std::process::id() as u64).rotate_left(32)
        });
        eprintln!("{test_name}: VKSPLAT_TEST_SEED={seed}");
        Rng(seed)
    }
    /// A generator of its own from `seed` (a draw of the test's generator, to repeat inputs).
    pub fn from_seed(seed: u64) -> Self {
        Rng(seed)
    }
    pub fn next_u64(&mut self) -> u64 {
        let mut g = vksplat::rng::SplitMix64(self.0);
        let v = g.next_u64();
        self.0 = g.0;
        v
    }
    pub fn next_u32(&mut self) -> u32 {
        (self.next_u64() >> 32) as u32
    }
    /// Uniform in 0..n (n > 0).
    pub fn below(&mut self, n: u32) -> u32 {
        ((self.next_u32() as u64 * n as u64) >> 32) as u32
    }
    pub fn vec_u32(&mut self, n: usize) -> Vec<u32> {
        (0..n).map(|_| self.next_u32()).collect()
    }
}

/// Per pixel: whether blending it (as the reference does) passes within `rel` (relative) of
/// one of the blend's thresholds: power = 0, alpha = 1/255, alpha = 0.99, T·(1 − alpha) = 1e-4
/// or 0.5. There f32 and f64 may take different branches.
///
/// The margin grows with the conditioning of the power: f32 evaluates
/// −½(a dx² + c dy²) − b dx dy with an absolute error of a few ε times the magnitudes of its
/// terms, which for a thin splat seen across its axis is far above ε·|power| (seed
/// 1797504582476049889 of tests/render.rs: terms of 470 cancelling to −5.52, the f32 power off
/// by 2e-5, an alpha 7e-8 above 1/255 skipped). That error widens the margin on alpha and, through
/// 1 − alpha, the margin on T for the rest of the walk.
pub fn knife_edges(projected: &[ProjectedGaussian], width: u32, height: u32, rel: f64) -> Vec<bool> {
    let grid = reference::tile_grid(width, height, 16);
    let lists = reference::tile_lists(projected, grid);
    let near_log = |v: f64, t: f64, margin: f64| v > 0.0 && (v.ln() - t.ln()).abs() <= margin;
    // Four unit roundoffs of f32 per unit of the terms' magnitude.
    let power_error = |terms: f64| 2.0 * f64::from(f32::EPSILON) * terms;
    let mut out = vec![false; (width * height) as usize];
    for y in 0..height {
        for x in 0..width {
            let list = &lists[((y / 16) * grid[0] + x / 16) as usize];
            let (cx, cy) = (f64::from(x) + 0.5, f64::from(y) + 0.5);
            let mut t = 1.0f64;
            // Relative error that the f32 walk's T may carry so far.
            let mut t_error = 0.0f64;
            let mut edge = false;
            for &gi in list {
                let g = &projected[gi];
                let (dx, dy) = (g.mean2d[0] - cx, g.mean2d[1] - cy);
                let [a, b, c] = g.conic;
                let power = -0.5 * (a * dx * dx + c * dy * dy) - b * dx * dy;
                let p_err = power_error(0.5 * (a * dx * dx).abs() + 0.5 * (c * dy * dy).abs() + (b * dx * dy).abs());
                edge |= power.abs() <= rel + p_err;
                if power > 0.0 {
                    continue;
                }
                let raw = g.opacity * power.exp();
                edge |= near_log(raw, 1.0 / 255.0, rel + p_err) || near_log(raw, 0.99, rel + p_err);
                let alpha = raw.min(0.99);
                if alpha < 1.0 / 255.0 {
                    continue;
                }
                let test_t = t * (1.0 - alpha);
                let test_error = t_error + p_err * alpha / (1.0 - alpha);
                edge |= near_log(test_t, 1e-4, rel + test_error) || near_log(test_t, 0.5, rel + test_error);
                if test_t < 1e-4 {
                    break;
                }
                t = test_t;
                t_error = test_error;
            }
            out[(y * width + x) as usize] = edge;
        }
    }
    out
}

/// Per pixel: whether the reference walk passes within `rel` of a threshold where f32 and f64
/// may branch differently: α = 1/255 or 0.99, T(1 − α) = 1e-4, T = 0.5 (median), ρ₃ = ρ₂
/// (intersection vs centre depth), depth = near. The margin grows with the conditioning of the
/// ray-splat intersection: f32 computes k = x·Tw − Tu and l = y·Tw − Tv with an error of ε
/// times the terms they are made of, so (u, v) = (k × l).xy / (k × l).z is off by a bound
/// computed from those (4ε is used); it widens the margin on ρ and hence on α. A surfel the
/// reference skips as parallel counts when that error is large and its low-pass alpha alone
/// would pass 1/255, and so does a contributing surfel whose α error alone, from that bound,
/// may exceed 2e-5 (a grazing ray: large but continuous f32 error).
pub fn surfel_knife_edges(projected: &[ProjectedSurfel], width: u32, height: u32, near: f64, rel: f64) -> Vec<bool> {
    let grid = reference::tile_grid(width, height, 16);
    let lists = surfel_tile_lists(projected, grid);
    let close = |v: f64, t: f64, r: f64| (v - t).abs() <= r * t.abs().max(1e-300);
    // Within a factor e^δ (α and T carry the error of ρ through exp).
    let close_log = |v: f64, t: f64, delta: f64| v > 0.0 && (v.ln() - t.ln()).abs() <= delta;
    let mut out = vec![false; (width * height) as usize];
    for y in 0..height {
        for x in 0..width {
            let list = &lists[((y / 16) * grid[0] + x / 16) as usize];
            let px = [f64::from(x) + 0.5, f64::from(y) + 0.5];
            let mut t = 1.0f64;
            let mut edge = false;
            for &gi in list {
                let s = &projected[gi];
                let [tu, tv, _] = s.transform;
                // The ray's homogeneous row (Tw, or (0, 0, 1) for an orthographic camera).
                let tw = s.homogeneous();
                let k = [0, 1, 2].map(|a| px[0] * tw[a] - tu[a]);
                let l = [0, 1, 2].map(|a| px[1] * tw[a] - tv[a]);
                let q = [k[1] * l[2] - k[2] * l[1], k[2] * l[0] - k[0] * l[2], k[0] * l[1] - k[1] * l[0]];
                // f32 rounding: each component of k and l carries ~ε of the terms it is made
                // of (x·Tw and Tu cancel near the surfel's projection); q = k × l inherits it, and
                // (u, v) = q.xy / q.z is off by about (δq.xy + |uv|·δq.z) / |q.z| (4ε is used).
                let h = |a: f64, b: f64| a.hypot(b);
                let k_xy = px[0].abs() * h(tw[0], tw[1]) + h(tu[0], tu[1]);
                let l_xy = px[1].abs() * h(tw[0], tw[1]) + h(tv[0], tv[1]);
                let k_z = px[0].abs() * tw[2].abs() + tu[2].abs();
                let l_z = px[1].abs() * tw[2].abs() + tv[2].abs();
                let (kn, ln) = (h(k[0], k[1]), h(l[0], l[1]));
                let eps = 4.0 * f64::from(f32::EPSILON);
                let dqz = eps * (k_xy * ln + kn * l_xy);
                let dqxy = eps * (kn * l_z + k_z * ln + k_xy * l[2].abs() + k[2].abs() * l_xy);
                let uv = q[0].hypot(q[1]) / q[2].abs();
                let duv = (dqxy + uv * dqz) / q[2].abs();
                let drho = 2.0 * uv * duv + duv * duv;
                let d = [s.mean2d[0] - px[0], s.mean2d[1] - px[1]];
                let low_pass_alpha = s.opacity * (-(d[0] * d[0] + d[1] * d[1])).exp();
                let Some(hit) = evaluate(s, px, near) else {
                    edge |= (duv.is_nan() || duv >= 0.1) && low_pass_alpha >= (1.0 - rel) / 255.0;
                    continue;
                };
                // ρ₃ = ρ₂ and depth = near matter only for a surfel that may contribute.
                let matters = hit.raw_alpha >= 0.5 / 255.0;
                let switch = (hit.rho3d - hit.rho2d).abs() <= rel * hit.rho2d + drho;
                edge |= matters && (switch || close(hit.depth, near, rel + duv));
                let rho = hit.rho3d.min(hit.rho2d);
                let delta = rel * (1.0 + 0.5 * rho) + if hit.rho3d <= hit.rho2d + drho { 0.5 * drho } else { 0.0 };
                edge |= close_log(hit.raw_alpha, 1.0 / 255.0, delta) || close_log(hit.raw_alpha, 0.99, delta);
                let alpha = hit.raw_alpha.min(0.99);
                if alpha < 1.0 / 255.0 {
                    continue;
                }
                // Ill-conditioned but not branching: an intersection so close to parallel that
                // f32's α error (≈ α·Δρ/2, here with ε rather than the 4ε margin) may pass 2e-5.
                edge |= hit.rho3d <= hit.rho2d + drho && 0.125 * alpha * drho > 2e-5;
                let test_t = t * (1.0 - alpha);
                edge |= close_log(test_t, 1e-4, delta) || close_log(t, 0.5, delta);
                if test_t < 1e-4 {
                    break;
                }
                t = test_t;
            }
            out[(y * width + x) as usize] = edge;
        }
    }
    out
}

/// [`surfel_knife_edges`] of the reference projection `want` (margin `rel`), plus every pixel
/// where a surfel that only one of the two projections (`want`, the GPU's `got`) lists for the
/// pixel's tile (a radius, tile rectangle or cull decided on a knife edge) would contribute
/// (alpha >= 1/255 there): the pixels an end-to-end comparison may find different.
pub fn surfel_end_to_end_edges(
    want: &[ProjectedSurfel],
    got: &[ProjectedSurfel],
    width: u32,
    height: u32,
    near: f64,
    rel: f64,
) -> Vec<bool> {
    let mut edges = surfel_knife_edges(want, width, height, near, rel);
    let grid = reference::tile_grid(width, height, 16);
    let (lists_ref, lists_gpu) = (surfel_tile_lists(want, grid), surfel_tile_lists(got, grid));
    for (t, (a, b)) in lists_ref.iter().zip(&lists_gpu).enumerate() {
        if a == b {
            continue;
        }
        let only: Vec<&ProjectedSurfel> = a
            .iter()
            .filter(|g| !b.contains(g))
            .map(|&g| &want[g])
            .chain(b.iter().filter(|g| !a.contains(g)).map(|&g| &got[g]))
            .collect();
        let (tx, ty) = (t as u32 % grid[0], t as u32 / grid[0]);
        for y in ty * 16..((ty + 1) * 16).min(height) {
            for x in tx * 16..((tx + 1) * 16).min(width) {
                let px = [f64::from(x) + 0.5, f64::from(y) + 0.5];
                let i = (y * width + x) as usize;
                // A list that differs only in order (depth ties) counts for every pixel.

                edges[i] |= only.is_empty()
                    || only.iter().any(|s| evaluate(s, px, near).is_some_and(|h| h.raw_alpha >= 1.0 / 255.0));
            }
        }
    }
    edges
}
