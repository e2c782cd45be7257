//! Shared by the benches (a module, not a bench target): the context and the kernel profiles
//! of same-run comparisons. The library reads no tuning variables; these bench-only ones are
//! read here:
//! - `VKSPLAT_BENCH_TUNE="key=value,..."`: overrides of the device profile for the whole run
//!   (what `vksplat --tune` does for the CLI; e.g. `profile_dispatches=on` for per-pass times);
//! - a bench's variant list (`VKSPLAT_BENCH_VARIANTS`, `VKSPLAT_BENCH_BASELINE`): profiles
//!   `key=value,...` separated by `;`, each applied on top of the run's (`default`: none).
#![allow(dead_code)]

use std::sync::Arc;

use glam::Mat4;
use vksplat::camera::Camera;
use vksplat::rng::SplitMix64;
use vksplat::scene::{sh_coeffs, GaussianScene};
use vksplat::vk::{Context, ContextOptions, DeviceProfile, ProfileOverride};

/// A bench's `main`: runs `run`, and on an error prints it and exits with status 1.
pub fn main_with(run: fn() -> vksplat::Result<()>) {
    if let Err(e) = run() {
        eprintln!("benchmark failed: {e}");
        std::process::exit(1);
    }
}

/// `VKSPLAT_BENCH_QUICK` is set (the bench's short configuration).
pub fn quick() -> bool {
    std::env::var_os("VKSPLAT_BENCH_QUICK").is_some()
}

/// `VKSPLAT_BENCH_RUNS` (at least 1), `default` when unset or not a number.
pub fn runs(default: usize) -> usize {
    std::env::var("VKSPLAT_BENCH_RUNS").ok().and_then(|s| s.parse().ok()).unwrap_or(default).max(1)
}

/// Prints the device line most benches start with: name, subgroup size, the medians' runs.
pub fn print_device(ctx: &Context, runs: usize) {
    println!(
        "device: {} (subgroup {}), median of {runs} runs after 2 warm-ups",
        ctx.info().name,
        ctx.info().subgroup_size
    );
}

/// Writes a bench's JSON rows to target/bench/`name`.json (or `$VKSPLAT_BENCH_REPORT_DIR`) and says where.
pub fn write_report(name: &str, json: &[serde_json::Value]) -> vksplat::Result<()> {
    // `VKSPLAT_BENCH_REPORT_DIR`: elsewhere than target/bench (tools/gpu-check.sh, where the
    // binary runs away from this checkout).
    let dir = std::env::var_os("VKSPLAT_BENCH_REPORT_DIR")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("target/bench"));
    let path = dir.join(format!("{name}.json"));
    vksplat::bench::write_json(&path, json)
        .map_err(|e| vksplat::Error::InvalidArgument(format!("{}: {e}", path.display())))?;
    println!("wrote {}", path.display());
    Ok(())
}

/// The bench's context: `ContextOptions::from_env()` plus `VKSPLAT_BENCH_TUNE`. Prints the
/// device and the profile in use.
pub fn context() -> vksplat::Result<Arc<Context>> {
    let mut opts = ContextOptions::from_env();
    let tune = std::env::var("VKSPLAT_BENCH_TUNE").unwrap_or_default();
    opts.tune = ProfileOverride::parse_list(&tune)
        .map_err(|e| vksplat::Error::InvalidArgument(format!("VKSPLAT_BENCH_TUNE: {e}")))?;
    let ctx = Context::with_options(&opts)?;
    println!("kernel profile: {}", ctx.profile().summary());
    Ok(ctx)
}

/// One same-run variant: its label (the overrides as given, `default` for none), the
/// overrides, and the profile they give on `ctx`.
pub struct Variant {
    pub label: String,
    pub overrides: Vec<ProfileOverride>,
    pub profile: DeviceProfile,
}

/// The variants of `list` (`;`-separated, each `default` or `key=value,...`) read from the
/// variable `name`, `default_list` when unset.
pub fn variants(ctx: &Context, name: &str, default_list: &str) -> vksplat::Result<Vec<Variant>> {
    let list = std::env::var(name).unwrap_or_else(|_| default_list.to_string());
    let mut out = Vec::new();
    for label in list.split(';').map(str::trim).filter(|s| !s.is_empty()) {
        let overrides = if label == "default" {
            Vec::new()
        } else {
            ProfileOverride::parse_list(label).map_err(|e| vksplat::Error::InvalidArgument(format!("{name}: {e}")))?
        };
        let profile = ctx.profile_with(&overrides)?;
        out.push(Variant { label: label.to_string(), overrides, profile });
    }
    Ok(out)
}

/// `n` seeded random Gaussians inside the frustum of [`frustum_camera`] (camera at the origin
/// looking down +z, OpenCV axes): depths 2..8, kNN-like scales about 0.13 jittered per axis,
/// random rotations, opacity 0.1..0.6, SH degree 3 (the backward and feature benches' scene).
pub fn random_frustum_scene(n: usize, seed: u64) -> GaussianScene {
    let mut rng = SplitMix64(seed);
    let mut u = |lo: f64, hi: f64| (lo + (hi - lo) * rng.next_f64()) as f32;
    let degree = 3;
    let k = sh_coeffs(degree);
    let (tan_x, tan_y) = (30f64.to_radians().tan(), 30f64.to_radians().tan() * 0.75);
    let mut s = GaussianScene { sh_degree: degree, ..GaussianScene::default() };
    for _ in 0..n {
        let z = u(2.0, 8.0);
        let x = u(-tan_x, tan_x) * z;
        let y = u(-tan_y, tan_y) * z;
        s.means.push([x, y, z]);
        s.log_scales.push([0; 3].map(|_| 0.13f32.ln() + u(-0.5, 0.5)));
        s.quats.push([0; 4].map(|_| u(-1.0, 1.0)));
        let o = u(0.1, 0.6);
        s.opacity_logits.push((o / (1.0 - o)).ln());
        s.sh.extend((0..3 * k).map(|j| if j < 3 { u(-1.0, 1.0) } else { u(-0.2, 0.2) }));
    }
    s
}

/// The 60° camera at the origin looking down +z of [`random_frustum_scene`].
pub fn frustum_camera(width: u32, height: u32) -> Camera {
    let f = Camera::focal_from_fov(60f32.to_radians(), width);
    // World axes are the camera's (OpenCV: x right, y down, z forward).
    Camera::new(width, height, f, f, Mat4::IDENTITY)
}

/// Median GPU milliseconds of what `record` records (once, between two timestamps) over `runs`
/// submissions of that recording, after 2 warm-up submissions.
pub fn time_recording<'a>(
    ctx: &Arc<Context>,
    runs: usize,
    record: impl FnOnce(&mut vksplat::vk::Recorder<'a>) -> vksplat::Result<()>,
) -> vksplat::Result<f64> {
    let mut rec = vksplat::vk::Recorder::new(ctx)?;
    // `VKSPLAT_BENCH_TUNE=profile_dispatches=on`: the last run's per-pass times too (timestamps
    // between passes make the total a little slower).
    let profile = ctx.profile().profile_dispatches;
    rec.timestamp("start")?;
    record(&mut rec)?;
    rec.timestamp("end")?;
    let mut ms = Vec::new();
    for i in 0..runs + 2 {
        let t = rec.submit_and_wait()?;
        if i >= 2 {
            ms.push(t.between("start", "end").unwrap_or(f64::NAN) / 1e6);
        }
        if i == runs + 1 && profile {
            let passes: Vec<String> = t.intervals().iter().map(|(l, ns)| format!("{l} {:.3}", ns / 1e6)).collect();
            eprintln!("  passes (ms): {}", passes.join(", "));
        }
    }
    Ok(vksplat::bench::median(&mut ms))
}
