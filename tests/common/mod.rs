//! Shared test harness: one validation-enabled context per test binary, seeded randomness
//! (fresh seed per run, printed so a failure can be replayed with VKSPLAT_TEST_SEED).
#![allow(dead_code)]

use std::sync::{Arc, OnceLock};

use vksplat::reference::{self, ProjectedGaussian};
use vksplat::vk::{Context, ContextOptions};

/// The shared context. Validation is always on in tests (VKSPLAT_VALIDATION is forced).
pub fn ctx() -> Arc<Context> {
    static CTX: OnceLock<Arc<Context>> = OnceLock::new();
    CTX.get_or_init(|| {
        let mut opts = ContextOptions::from_env();
        opts.validation = true;
        let ctx = Context::with_options(&opts).expect("create Vulkan context (is mesa-vulkan-drivers installed?)");
        eprintln!("test device: {} subgroup {}", ctx.info().name, ctx.info().subgroup_size);
        ctx
    })
    .clone()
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
pub fn knife_edges(projected: &[ProjectedGaussian], width: u32, height: u32, rel: f64) -> Vec<bool> {
    let grid = reference::tile_grid(width, height, 16);
    let lists = reference::tile_lists(projected, grid);
    let near = |v: f64, t: f64| (v - t).abs() <= rel * t.abs().max(1e-300);
    let mut out = vec![false; (width * height) as usize];
    for y in 0..height {
        for x in 0..width {
            let list = &lists[((y / 16) * grid[0] + x / 16) as usize];
            let (cx, cy) = (f64::from(x) + 0.5, f64::from(y) + 0.5);
            let mut t = 1.0f64;
            let mut edge = false;
            for &gi in list {
                let g = &projected[gi];
                let (dx, dy) = (g.mean2d[0] - cx, g.mean2d[1] - cy);
                let [a, b, c] = g.conic;
                let power = -0.5 * (a * dx * dx + c * dy * dy) - b * dx * dy;
                edge |= power.abs() <= rel;
                if power > 0.0 {
                    continue;
                }
                let raw = g.opacity * power.exp();
                edge |= near(raw, 1.0 / 255.0) || near(raw, 0.99);
                let alpha = raw.min(0.99);
                if alpha < 1.0 / 255.0 {
                    continue;
                }
                let test_t = t * (1.0 - alpha);
                edge |= near(test_t, 1e-4) || near(test_t, 0.5);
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
