//! Shared by the benches (a module, not a bench target): the context and the kernel profiles
//! of same-run comparisons. The library reads no tuning variables; these bench-only ones are
//! read here:
//! - `VKSPLAT_BENCH_TUNE="key=value,..."`: overrides of the device profile for the whole run
//!   (what `vksplat --tune` does for the CLI; e.g. `profile_dispatches=on` for per-pass times);
//! - a bench's variant list (`VKSPLAT_BENCH_VARIANTS`, `VKSPLAT_BENCH_BASELINE`): profiles
//!   `key=value,...` separated by `;`, each applied on top of the run's (`default`: none).
#![allow(dead_code)]

use std::sync::Arc;

use vksplat::vk::{Context, ContextOptions, DeviceProfile, ProfileOverride};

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
