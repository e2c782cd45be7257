//! Kernel shapes of the blends: which workgroup size the forward blends run at, their
//! specialisation constants, and the alpha-box slot walks (forward and backward), from the
//! renderer's [`DeviceProfile`] and its `set_*` overrides.

use super::frame::{BATCH, CHANNELS, TILE_SIZE};
use crate::shaders::spec;
use crate::vk::{DeviceInfo, DeviceProfile, MIN_BLEND_WORKGROUP};

/// The shapes a renderer runs its blends in: the profile it was built with and what
/// [`Renderer::set_blend_workgroup`](super::Renderer::set_blend_workgroup) and
/// [`Renderer::set_alpha_bounds`](super::Renderer::set_alpha_bounds) changed.
#[derive(Clone, Debug)]
pub(super) struct Shapes {
    /// The kernel shapes the renderer was built with ([`super::Renderer::with_profile`]).
    pub(super) profile: DeviceProfile,
    /// The forward blends' workgroup size when set by `set_blend_workgroup`.
    pub(super) blend_wg_override: Option<u32>,
    /// The alpha boxes (slot walks) of the kinds that have them (`set_alpha_bounds`).
    pub(super) alpha_bounds: bool,
}

impl Shapes {
    pub(super) fn new(profile: &DeviceProfile) -> Self {
        Self { profile: profile.clone(), blend_wg_override: None, alpha_bounds: profile.alpha_bounds }
    }

    /// The forward blends' workgroup size ([`blend_workgroup`]).
    pub(super) fn blend_workgroup(&self, info: &DeviceInfo) -> u32 {
        blend_workgroup(info, &self.profile, self.blend_wg_override)
    }
}

/// Workgroup size of the forward blends (one workgroup per 16×16 tile, each invocation blending
/// 256 / size pixels): `wanted`, else the profile's `blend_wg`, at least [`MIN_BLEND_WORKGROUP`]. On a GPU the whole tile (256
/// invocations, one pixel each). On a CPU device (lavapipe) one workgroup's subgroups run one
/// after another as coroutines, so the per-batch barriers and the shared-memory staging are paid
/// per subgroup: a small workgroup with many pixels per invocation is faster there (measured in
/// docs/benchmarks.md). The result per pixel does not depend on it (each pixel is blended by one
/// invocation in list order), which `tests/render.rs` checks.
pub(super) fn blend_workgroup(info: &DeviceInfo, profile: &DeviceProfile, wanted: Option<u32>) -> u32 {
    let wanted = wanted.unwrap_or(profile.blend_wg);
    info.workgroup_size(wanted.clamp(MIN_BLEND_WORKGROUP, TILE_SIZE * TILE_SIZE))
}

/// Specialisation constants of a forward blend with workgroup size `wg`: workgroup, pixels per
/// invocation, channels, batch, and the slot walks of `glsl/render/blend_skeleton.glsl` (on where the
/// pass has a bound (`bounds`: 3DGS, unless [`Renderer::set_alpha_bounds`](super::Renderer::set_alpha_bounds)
/// turned them off) and an invocation blends several pixels, the CPU shape): BOUNDS and the slots
/// per tile row. Any number of subgroups per workgroup: the walks were kept to one until
/// 2026-12-17, when lavapipe's wrong results with several (NaN in the second subgroup) turned out
/// to come from stepping a dynamic index through the per-pixel arrays (`slot_in_walk` in
/// `glsl/lib/alpha_bound.glsl` now tests every slot in a constant-bound loop).
pub(super) fn blend_specialisation(wg: u32, bounds: bool) -> [(u32, u32); 6] {
    let pixels = (TILE_SIZE * TILE_SIZE).div_ceil(wg);
    let bounds = bounds && pixels > 1;
    [
        (spec::WORKGROUP, wg),
        (spec::PIXELS, pixels),
        (spec::CHANNELS, CHANNELS),
        (spec::BATCH, BATCH),
        (spec::BOUNDS, u32::from(bounds)),
        (spec::SPR, slots_per_row(wg, bounds)),
    ]
}

/// Pixel slots per tile row of a blend (forward or backward) with workgroup size `wg` and
/// alpha-box slot walks on (`bounds`): 16 / `wg` where a slot is a row segment, else 1.
pub(super) fn slots_per_row(wg: u32, bounds: bool) -> u32 {
    if bounds && wg < TILE_SIZE && TILE_SIZE.is_multiple_of(wg) {
        TILE_SIZE / wg
    } else {
        1
    }
}

/// Shared-memory bytes of the slot walks of a blend specialised with `constants`
/// ([`blend_specialisation`]): one word per staged splat.
pub(super) fn blend_list_bytes(constants: &[(u32, u32); 6]) -> u32 {
    if constants.iter().any(|&(id, v)| id == spec::BOUNDS && v != 0) {
        4 * BATCH
    } else {
        0
    }
}
