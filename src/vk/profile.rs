//! [`DeviceProfile`]: every kernel-shape knob of the engine as data — workgroup sizes, items per
//! invocation, kernel variants, the blends' alpha boxes, dispatch profiling — chosen from the
//! device's properties ([`DeviceProfile::for_device`]) and overridable with `key=value`
//! ([`ProfileOverride`]): from the API (`ContextOptions::tune`, [`Context::profile_with`],
//! `Renderer::with_profile`, `TrainStep::with_profile`, `RadixSort::with_profile`,
//! `Scan::with_profile`, `SurfaceLoss::with_profile`) and the CLI (`vksplat --tune key=value`,
//! repeatable; `vksplat info` prints the table).
//!
//! The [`Context`] holds the profile chosen when it was made; kernels read `ctx.profile()` when
//! they are built (or the profile they are given), never the environment. No knob changes a
//! result beyond summation order: they change how the work is cut, not what is computed.
//!
//! [`Context`]: super::Context
//! [`Context::profile_with`]: super::Context::profile_with

use std::fmt;
use std::str::FromStr;

use super::DeviceInfo;
use crate::error::{Error, Result};

/// Pixels of one blend tile (16×16): the most invocations a blend workgroup may have.
const TILE_PIXELS: u32 = 256;
/// The smallest blend workgroup (forward and backward): at most 32 pixels per invocation. With
/// 64 or more (workgroups of 4, 2 or 1) lavapipe (Mesa 22.3, measured 2026-12-17) left
/// thousands of pixels of a real scene unwritten, alpha boxes on or off; 8 and up are right at
/// every subgroup size.
pub const MIN_BLEND_WORKGROUP: u32 = 8;
/// Forward and backward blend workgroup on a CPU device (or one subgroup, if larger).
const CPU_BLEND_WG: u32 = 8;
/// Keys per workgroup tile of the serial-runs sort (items = this / workgroup, at least 16).
const SERIAL_SORT_TILE: u32 = 8192;
/// Accumulators (pixels × channels) one invocation of a feature blend keeps at most.
const FEATURE_ACCUMULATORS: u32 = 256;
/// Most channels of one feature blend pass.
pub const MAX_FEATURE_CHUNK: u32 = 32;

/// Which shape the radix sort's per-pass kernels take. Both are stable and give identical results.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SortVariant {
    /// GPU shape: coalesced loads, subgroup-ballot ranking (glsl/primitives/radix_scatter.comp).
    Ballot,
    /// CPU shape: each invocation owns a contiguous run, atomics- and ballot-free counting,
    /// 16-byte loads (glsl/primitives/radix_scatter_serial.comp). Default on CPU devices (lavapipe).
    SerialRuns,
}

impl SortVariant {
    /// The device's default: serial runs on a CPU device, ballots elsewhere.
    pub fn for_device(info: &DeviceInfo) -> Self {
        if info.device_type == "CPU" {
            SortVariant::SerialRuns
        } else {
            SortVariant::Ballot
        }
    }

    /// The override value (`sort_variant=ballot|serial`).
    pub fn name(self) -> &'static str {
        match self {
            SortVariant::Ballot => "ballot",
            SortVariant::SerialRuns => "serial",
        }
    }
}

/// Kernel shape of the scan; both compute the same sums (see glsl/primitives/scan_*_serial.comp).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ScanVariant {
    /// GPU shape: coalesced loads, tile staged in shared memory.
    Tiled,
    /// CPU shape: each invocation scans a contiguous run with 16-byte loads and stores.
    SerialRuns,
}

impl ScanVariant {
    /// The device's default: serial runs on a CPU device, tiles elsewhere.
    pub fn for_device(info: &DeviceInfo) -> Self {
        if info.device_type == "CPU" {
            ScanVariant::SerialRuns
        } else {
            ScanVariant::Tiled
        }
    }

    /// The override value (`scan_variant=tiled|serial`).
    pub fn name(self) -> &'static str {
        match self {
            ScanVariant::Tiled => "tiled",
            ScanVariant::SerialRuns => "serial",
        }
    }
}

/// The kernel shapes of one device. [`DeviceProfile::for_device`] gives the defaults (the
/// shapes measured best on each device type, see docs/architecture.md, "Devices, environment"); every field
/// may be changed (directly, or by `key=value` with [`DeviceProfile::for_device_with`]).
/// Kernels built from a profile round workgroup sizes to the device's limits and whole
/// subgroups; [`for_device_with`](Self::for_device_with) stores them already rounded, so the
/// table shows what runs.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct DeviceProfile {
    /// `blend_wg`: invocations of a forward blend workgroup (one per 16×16 tile; each blends
    /// 256 / `blend_wg` pixels). GPU 256 (one pixel each); CPU 8 or one subgroup, if larger
    /// (lavapipe runs a workgroup's subgroups one after another, so few invocations with many
    /// pixels pay the per-batch barriers and staging once).
    pub blend_wg: u32,
    /// `blend_backward_wg`: invocations of a blend backward workgroup; defaults as `blend_wg`.
    pub blend_backward_wg: u32,
    /// `alpha_bounds`: the 3DGS blends' alpha boxes (slot walks on the CPU shape; a no-op with
    /// one pixel per invocation). On by default; same images and gradients either way.
    pub alpha_bounds: bool,
    /// `feature_chunk`: channels per feature blend pass (N-channel feature maps run in chunks
    /// of this many over the same sorted intersections). Default: at most 256 accumulators
    /// per invocation, at most 32 channels: 32 with one pixel per invocation (GPU), 8 with 32
    /// (lavapipe at subgroup 4 or 8), 16 with 16 (subgroup 16); follows `blend_wg` unless set.
    pub feature_chunk: u32,
    /// `sort_variant`: `ballot` (GPU default) or `serial` (CPU default).
    pub sort_variant: SortVariant,
    /// `sort_ballot_items`: keys per invocation per tile of the ballot sort (1..=64; 16).
    pub sort_ballot_items: u32,
    /// `sort_ballot_subgroups`: subgroups per workgroup of the ballot sort (1..=16; 16; the
    /// workgroup is at most 256 invocations).
    pub sort_ballot_subgroups: u32,
    /// `sort_serial_subgroups`: subgroups per workgroup of the serial-runs sort (1..=16; 1;
    /// the workgroup is at most 16 invocations: a 256-bin histogram row each).
    pub sort_serial_subgroups: u32,
    /// `sort_serial_items`: keys per invocation of the serial-runs sort (a multiple of 4;
    /// default 8192 / workgroup, at least 16; follows `sort_serial_subgroups` unless set).
    pub sort_serial_items: u32,
    /// `scan_variant`: `tiled` (GPU default) or `serial` (CPU default).
    pub scan_variant: ScanVariant,
    /// `scan_tiled_wg`: workgroup of the tiled scan (256).
    pub scan_tiled_wg: u32,
    /// `scan_tiled_items`: values per invocation of the tiled scan (8).
    pub scan_tiled_items: u32,
    /// `scan_serial_wg`: workgroup of the serial-runs scan (one subgroup).
    pub scan_serial_wg: u32,
    /// `scan_serial_items`: values per invocation of the serial-runs scan (a multiple of 4; 256).
    pub scan_serial_items: u32,
    /// `surface_pixels`: pixels per invocation of the 2DGS surface loss (4).
    pub surface_pixels: u32,
    /// `tsdf_voxels`: voxels per invocation of the TSDF integration (8).
    pub tsdf_voxels: u32,
    /// `ssim_fused`: the photometric loss's SSIM window in one pass each way (an element
    /// column of a band of 8 rows per invocation, no intermediate maps). On by default; off =
    /// the separable shape (horizontal and vertical passes each way), same loss to a few ulp.
    pub ssim_fused: bool,
    /// `profile_dispatches`: every `Recorder` made on the context stamps a timestamp after
    /// every dispatch (per-pass GPU times; `Recorder::set_profile` overrides per recorder). Off.
    pub profile_dispatches: bool,
    /// `wide_always`: passes with a wide variant take it even when every buffer fits the
    /// storage-buffer range (tests run the wide variants on small scenes with it; `vk::wide`).
    /// Off: the wide variant runs only for buffers over the range. Needs buffer device addresses.
    pub wide_always: bool,
}

/// What values a knob takes.
#[derive(Clone, Copy, Debug)]
enum Kind {
    Count { min: u32, max: u32 },
    Flag,
    Sort,
    Scan,
}

/// One knob: its key, what it takes, one line of help (the table's last column).
struct Knob {
    key: &'static str,
    kind: Kind,
    help: &'static str,
}

const fn count(key: &'static str, min: u32, max: u32, help: &'static str) -> Knob {
    Knob { key, kind: Kind::Count { min, max }, help }
}

/// Every knob, in table order.
const KNOBS: &[Knob] = &[
    count("blend_wg", MIN_BLEND_WORKGROUP, TILE_PIXELS, "forward blend invocations per 16x16 tile"),
    count("blend_backward_wg", MIN_BLEND_WORKGROUP, TILE_PIXELS, "blend backward invocations per 16x16 tile"),
    Knob { key: "alpha_bounds", kind: Kind::Flag, help: "3DGS blends visit only each Gaussian's alpha box" },
    count("feature_chunk", 1, MAX_FEATURE_CHUNK, "channels per feature blend pass"),
    Knob { key: "sort_variant", kind: Kind::Sort, help: "radix sort shape: ballot (GPU) or serial (CPU)" },
    count("sort_ballot_items", 1, 64, "ballot sort: keys per invocation per tile"),
    count("sort_ballot_subgroups", 1, 16, "ballot sort: subgroups per workgroup"),
    count("sort_serial_subgroups", 1, 16, "serial sort: subgroups per workgroup (at most 16 invocations)"),
    count("sort_serial_items", 1, 1 << 16, "serial sort: keys per invocation (rounded up to 4)"),
    Knob { key: "scan_variant", kind: Kind::Scan, help: "scan shape: tiled (GPU) or serial (CPU)" },
    count("scan_tiled_wg", 1, 1024, "tiled scan: workgroup size"),
    count("scan_tiled_items", 1, 64, "tiled scan: values per invocation"),
    count("scan_serial_wg", 1, 1024, "serial scan: workgroup size"),
    count("scan_serial_items", 1, 1 << 16, "serial scan: values per invocation (rounded up to 4)"),
    count("surface_pixels", 1, 64, "2DGS surface loss: pixels per invocation"),
    count("tsdf_voxels", 1, 1024, "TSDF integration: voxels per invocation"),
    Knob { key: "ssim_fused", kind: Kind::Flag, help: "SSIM loss in one pass each way (off: separable passes)" },
    Knob { key: "profile_dispatches", kind: Kind::Flag, help: "timestamp after every dispatch (per-pass times)" },
    Knob { key: "wide_always", kind: Kind::Flag, help: "wide variants (device addresses) even for buffers that fit" },
];

/// A parsed knob value.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ProfileValue {
    Count(u32),
    Flag(bool),
    Sort(SortVariant),
    Scan(ScanVariant),
}

impl fmt::Display for ProfileValue {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ProfileValue::Count(v) => write!(f, "{v}"),
            ProfileValue::Flag(v) => write!(f, "{}", if *v { "on" } else { "off" }),
            ProfileValue::Sort(v) => f.write_str(v.name()),
            ProfileValue::Scan(v) => f.write_str(v.name()),
        }
    }
}

/// One checked `key=value` override: the key is a knob of [`DeviceProfile`] and the value one
/// it takes (counts within the knob's range; flags `on/off`, `1/0`, `true/false`; variants by
/// name). Keys are case-insensitive (`BLEND_WG=16` = `blend_wg=16`). Parse one with
/// `"blend_wg=16".parse::<ProfileOverride>()`, a comma-separated list with
/// [`ProfileOverride::parse_list`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ProfileOverride {
    pub key: &'static str,
    pub value: ProfileValue,
}

impl ProfileOverride {
    /// `key=value[,key=value...]` (blank entries ignored; `""` is the empty list).
    pub fn parse_list(text: &str) -> Result<Vec<Self>> {
        text.split(',').map(str::trim).filter(|s| !s.is_empty()).map(str::parse).collect()
    }

    /// The valid keys, for error messages and help.
    pub fn keys() -> impl Iterator<Item = &'static str> {
        KNOBS.iter().map(|k| k.key)
    }
}

impl fmt::Display for ProfileOverride {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}={}", self.key, self.value)
    }
}

fn valid_keys() -> String {
    ProfileOverride::keys().collect::<Vec<_>>().join(", ")
}

impl FromStr for ProfileOverride {
    type Err = Error;

    fn from_str(text: &str) -> Result<Self> {
        let bad = |why: String| Error::InvalidArgument(format!("tuning override {text:?}: {why}"));
        let Some((key, value)) = text.split_once('=') else {
            return Err(bad(format!("expected key=value; keys: {}", valid_keys())));
        };
        let (key, value) = (key.trim().to_ascii_lowercase(), value.trim());
        let Some(knob) = KNOBS.iter().find(|k| k.key == key) else {
            return Err(bad(format!("unknown key {key:?}; keys: {}", valid_keys())));
        };
        let lower = value.to_ascii_lowercase();
        let value = match knob.kind {
            Kind::Count { min, max } => match value.parse::<u32>() {
                Ok(v) if (min..=max).contains(&v) => ProfileValue::Count(v),
                _ => return Err(bad(format!("{} takes a whole number in {min}..={max}", knob.key))),
            },
            Kind::Flag => match lower.as_str() {
                "1" | "on" | "true" | "yes" => ProfileValue::Flag(true),
                "0" | "off" | "false" | "no" => ProfileValue::Flag(false),
                _ => return Err(bad(format!("{} takes on/off (1/0, true/false)", knob.key))),
            },
            Kind::Sort => match lower.as_str() {
                "ballot" => ProfileValue::Sort(SortVariant::Ballot),
                "serial" => ProfileValue::Sort(SortVariant::SerialRuns),
                _ => return Err(bad(format!("{} takes ballot or serial", knob.key))),
            },
            Kind::Scan => match lower.as_str() {
                "tiled" => ProfileValue::Scan(ScanVariant::Tiled),
                "serial" => ProfileValue::Scan(ScanVariant::SerialRuns),
                _ => return Err(bad(format!("{} takes tiled or serial", knob.key))),
            },
        };
        Ok(Self { key: knob.key, value })
    }
}

/// Workgroup of the serial-runs sort with `subgroups` subgroups: whole subgroups, at most 16.
pub(crate) fn serial_sort_workgroup(info: &DeviceInfo, subgroups: u32) -> u32 {
    info.workgroup_size(info.subgroup_size.saturating_mul(subgroups)).min(16)
}

/// Shared memory of the tiled scan's downsweep with `wg` invocations of `items` values: the
/// staged tile and one slot per subgroup (the smallest subgroup size the device may pick).
pub(crate) fn tiled_scan_shared_bytes(info: &DeviceInfo, wg: u32, items: u32) -> u64 {
    let smallest = if info.subgroup_size_pinned { info.subgroup_size } else { info.min_subgroup_size };
    (u64::from(wg) * u64::from(items) + u64::from(wg.div_ceil(smallest.max(1)))) * 4
}

/// Default feature chunk for a blend workgroup of `wg` invocations (see `feature_chunk`).
fn feature_chunk_for(wg: u32) -> u32 {
    let pixels = TILE_PIXELS.div_ceil(wg.max(1));
    (FEATURE_ACCUMULATORS / pixels).clamp(1, MAX_FEATURE_CHUNK)
}

impl DeviceProfile {
    /// The default shapes for `info`'s device: the GPU shape (one pixel per blend invocation,
    /// ballot sort, tiled scan) on GPUs, the CPU shape on CPU devices (lavapipe).
    pub fn for_device(info: &DeviceInfo) -> Self {
        Self::for_device_with(info, &[]).expect("no overrides cannot fail")
    }

    /// [`for_device`](Self::for_device) with `overrides` applied in order (a later one wins).
    /// The derived defaults (`sort_serial_items`, `feature_chunk`) follow the overridden
    /// knobs unless set themselves; workgroup sizes are rounded to the device
    /// (`DeviceInfo::workgroup_size`), item counts of the serial shapes up to multiples of 4.
    pub fn for_device_with(info: &DeviceInfo, overrides: &[ProfileOverride]) -> Result<Self> {
        let cpu = info.device_type == "CPU";
        let blend = if cpu { CPU_BLEND_WG.max(info.subgroup_size) } else { TILE_PIXELS };
        let mut p = Self {
            blend_wg: blend,
            blend_backward_wg: blend,
            alpha_bounds: true,
            feature_chunk: 0,
            sort_variant: SortVariant::for_device(info),
            sort_ballot_items: 16,
            sort_ballot_subgroups: 16,
            sort_serial_subgroups: 1,
            sort_serial_items: 0,
            scan_variant: ScanVariant::for_device(info),
            scan_tiled_wg: 256,
            scan_tiled_items: 8,
            scan_serial_wg: info.subgroup_size,
            scan_serial_items: 256,
            surface_pixels: 4,
            tsdf_voxels: 8,
            ssim_fused: true,
            profile_dispatches: false,
            wide_always: false,
        };
        for o in overrides {
            p.set(o)?;
        }
        let given = |key: &str| overrides.iter().any(|o| o.key == key);
        p.blend_wg = info.workgroup_size(p.blend_wg.clamp(MIN_BLEND_WORKGROUP, TILE_PIXELS));
        p.blend_backward_wg = info.workgroup_size(p.blend_backward_wg.clamp(MIN_BLEND_WORKGROUP, TILE_PIXELS));
        p.scan_tiled_wg = info.workgroup_size(p.scan_tiled_wg);
        p.scan_serial_wg = info.workgroup_size(p.scan_serial_wg);
        p.scan_serial_items = p.scan_serial_items.div_ceil(4) * 4;
        if !given("sort_serial_items") {
            let wg = serial_sort_workgroup(info, p.sort_serial_subgroups);
            p.sort_serial_items = (SERIAL_SORT_TILE / wg.max(1)).max(16);
        }
        p.sort_serial_items = p.sort_serial_items.div_ceil(4) * 4;
        if !given("feature_chunk") {
            p.feature_chunk = feature_chunk_for(p.blend_wg);
        }
        // The tiled scan stages its whole tile in shared memory (checked again when built).
        let tile_bytes = tiled_scan_shared_bytes(info, p.scan_tiled_wg, p.scan_tiled_items);
        if tile_bytes > u64::from(info.max_shared_memory) {
            return Err(Error::InvalidArgument(format!(
                "tuning: scan_tiled_wg={} x scan_tiled_items={} needs {tile_bytes} bytes of shared memory, {} has \
                 {}",
                p.scan_tiled_wg, p.scan_tiled_items, info.name, info.max_shared_memory
            )));
        }
        Ok(p)
    }

    /// Sets one knob (already checked by [`ProfileOverride`]'s parser; a value of the wrong
    /// type for the key, possible only by building the struct by hand, is refused).
    pub fn set(&mut self, o: &ProfileOverride) -> Result<()> {
        use ProfileValue::{Count, Flag, Scan, Sort};
        let wrong = || Error::InvalidArgument(format!("tuning override {o}: wrong value type for {}", o.key));
        match (o.key, o.value) {
            ("blend_wg", Count(v)) => self.blend_wg = v,
            ("blend_backward_wg", Count(v)) => self.blend_backward_wg = v,
            ("alpha_bounds", Flag(v)) => self.alpha_bounds = v,
            ("feature_chunk", Count(v)) => self.feature_chunk = v,
            ("sort_variant", Sort(v)) => self.sort_variant = v,
            ("sort_ballot_items", Count(v)) => self.sort_ballot_items = v,
            ("sort_ballot_subgroups", Count(v)) => self.sort_ballot_subgroups = v,
            ("sort_serial_subgroups", Count(v)) => self.sort_serial_subgroups = v,
            ("sort_serial_items", Count(v)) => self.sort_serial_items = v,
            ("scan_variant", Scan(v)) => self.scan_variant = v,
            ("scan_tiled_wg", Count(v)) => self.scan_tiled_wg = v,
            ("scan_tiled_items", Count(v)) => self.scan_tiled_items = v,
            ("scan_serial_wg", Count(v)) => self.scan_serial_wg = v,
            ("scan_serial_items", Count(v)) => self.scan_serial_items = v,
            ("surface_pixels", Count(v)) => self.surface_pixels = v,
            ("tsdf_voxels", Count(v)) => self.tsdf_voxels = v,
            ("ssim_fused", Flag(v)) => self.ssim_fused = v,
            ("profile_dispatches", Flag(v)) => self.profile_dispatches = v,
            ("wide_always", Flag(v)) => self.wide_always = v,
            (key, _) if KNOBS.iter().any(|k| k.key == key) => return Err(wrong()),
            (key, _) => {
                return Err(Error::InvalidArgument(format!("unknown tuning key {key:?}; keys: {}", valid_keys())))
            }
        }
        Ok(())
    }

    /// The value of knob `key` (`None` for an unknown key).
    pub fn get(&self, key: &str) -> Option<ProfileValue> {
        use ProfileValue::{Count, Flag, Scan, Sort};
        Some(match key {
            "blend_wg" => Count(self.blend_wg),
            "blend_backward_wg" => Count(self.blend_backward_wg),
            "alpha_bounds" => Flag(self.alpha_bounds),
            "feature_chunk" => Count(self.feature_chunk),
            "sort_variant" => Sort(self.sort_variant),
            "sort_ballot_items" => Count(self.sort_ballot_items),
            "sort_ballot_subgroups" => Count(self.sort_ballot_subgroups),
            "sort_serial_subgroups" => Count(self.sort_serial_subgroups),
            "sort_serial_items" => Count(self.sort_serial_items),
            "scan_variant" => Scan(self.scan_variant),
            "scan_tiled_wg" => Count(self.scan_tiled_wg),
            "scan_tiled_items" => Count(self.scan_tiled_items),
            "scan_serial_wg" => Count(self.scan_serial_wg),
            "scan_serial_items" => Count(self.scan_serial_items),
            "surface_pixels" => Count(self.surface_pixels),
            "tsdf_voxels" => Count(self.tsdf_voxels),
            "ssim_fused" => Flag(self.ssim_fused),
            "profile_dispatches" => Flag(self.profile_dispatches),
            "wide_always" => Flag(self.wide_always),
            _ => return None,
        })
    }

    /// Every knob as an override, in table order (`for_device_with(info, &p.overrides())`
    /// rebuilds `p` on the same device).
    pub fn overrides(&self) -> Vec<ProfileOverride> {
        KNOBS
            .iter()
            .map(|k| ProfileOverride { key: k.key, value: self.get(k.key).expect("every knob has a getter") })
            .collect()
    }

    /// One line, `key=value` separated by spaces (benches print it and put it in their JSON).
    pub fn summary(&self) -> String {
        self.overrides().iter().map(ToString::to_string).collect::<Vec<_>>().join(" ")
    }
}

/// The table `vksplat info` prints: key, value, meaning.
impl fmt::Display for DeviceProfile {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let width = KNOBS.iter().map(|k| k.key.len()).max().unwrap_or(0);
        for (i, k) in KNOBS.iter().enumerate() {
            let value = self.get(k.key).map(|v| v.to_string()).unwrap_or_default();
            write!(f, "{:<width$}  {value:<7}  {}", k.key, k.help)?;
            if i + 1 < KNOBS.len() {
                writeln!(f)?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn info(device_type: &'static str, subgroup: u32) -> DeviceInfo {
        DeviceInfo {
            index: 0,
            name: "test".into(),
            device_type,
            vendor_id: 0,
            device_id: 0,
            api_version: "1.3.0".into(),
            driver_name: String::new(),
            driver_info: String::new(),
            subgroup_size: subgroup,
            min_subgroup_size: subgroup,
            max_subgroup_size: subgroup,
            subgroup_size_pinned: true,
            subgroup_ops: vec!["basic", "vote", "arithmetic", "ballot"],
            max_shared_memory: 48 << 10,
            max_storage_buffer_range: u32::MAX,
            max_workgroup_invocations: 1024,
            max_workgroup_subgroups: 1024 / subgroup,
            max_workgroup_count: [65535; 3],
            max_push_constants: 128,
            max_storage_buffers_per_stage: 32,
            float32_atomic_add: false,
            buffer_device_address: false,
            min_storage_buffer_offset_alignment: 16,
            max_buffer_bytes: 1 << 32,
            timestamp_period_ns: 1.0,
            timestamp_valid_bits: 64,
            queue_family: 0,
        }
    }

    /// The defaults are the shapes the kernels picked before the profile existed.
    #[test]
    fn defaults_per_device_type() {
        for sg in [4, 8, 16] {
            let p = DeviceProfile::for_device(&info("CPU", sg));
            assert_eq!((p.blend_wg, p.blend_backward_wg), (8.max(sg), 8.max(sg)));
            assert_eq!((p.sort_variant, p.scan_variant), (SortVariant::SerialRuns, ScanVariant::SerialRuns));
            assert_eq!((p.sort_serial_subgroups, p.sort_serial_items), (1, 8192 / sg));
            assert_eq!((p.scan_serial_wg, p.scan_serial_items), (sg, 256));
            assert_eq!(p.feature_chunk, if sg == 16 { 16 } else { 8 });
        }
        for sg in [32, 64] {
            let p = DeviceProfile::for_device(&info("discrete GPU", sg));
            assert_eq!((p.blend_wg, p.blend_backward_wg, p.feature_chunk), (256, 256, 32));
            assert_eq!((p.sort_variant, p.scan_variant), (SortVariant::Ballot, ScanVariant::Tiled));
            assert_eq!((p.sort_ballot_items, p.sort_ballot_subgroups), (16, 16));
            assert_eq!((p.scan_tiled_wg, p.scan_tiled_items), (256, 8));
        }
        let p = DeviceProfile::for_device(&info("CPU", 8));
        assert!(p.alpha_bounds && !p.profile_dispatches);
        assert_eq!((p.surface_pixels, p.tsdf_voxels, p.sort_ballot_items, p.sort_ballot_subgroups), (4, 8, 16, 16));
        assert_eq!((p.scan_tiled_wg, p.scan_tiled_items), (256, 8));
    }

    #[test]
    fn overrides_apply_in_order_and_derived_defaults_follow() {
        let cpu = info("CPU", 8);
        let o =
            ProfileOverride::parse_list("blend_wg=16, BLEND_WG=32,sort_serial_subgroups=2,alpha_bounds=off").unwrap();
        let p = DeviceProfile::for_device_with(&cpu, &o).unwrap();
        assert_eq!((p.blend_wg, p.feature_chunk, p.alpha_bounds), (32, 32, false));
        assert_eq!(p.sort_serial_items, 8192 / 16);
        let o = ProfileOverride::parse_list("feature_chunk=4,sort_serial_items=30,blend_wg=12").unwrap();
        let p = DeviceProfile::for_device_with(&cpu, &o).unwrap();
        assert_eq!((p.feature_chunk, p.sort_serial_items, p.blend_wg), (4, 32, 8), "set, rounded up to 4, subgroups");
        // Every knob round-trips through its override.
        let p = DeviceProfile::for_device(&cpu);
        assert_eq!(DeviceProfile::for_device_with(&cpu, &p.overrides()).unwrap(), p);
        for o in p.overrides() {
            assert_eq!(o.to_string().parse::<ProfileOverride>().unwrap(), o);
        }
        assert_eq!(p.to_string().lines().count(), KNOBS.len());
    }

    #[test]
    fn bad_overrides_are_refused() {
        for (text, needle) in [
            ("blend_wgg=8", "unknown key \"blend_wgg\"; keys: blend_wg, blend_backward_wg"),
            ("blend_wg", "expected key=value"),
            ("blend_wg=0", "8..=256"),
            ("blend_wg=300", "8..=256"),
            ("blend_wg=x", "whole number"),
            ("alpha_bounds=maybe", "on/off"),
            ("sort_variant=fast", "ballot or serial"),
            ("scan_variant=ballot", "tiled or serial"),
            ("feature_chunk=33", "1..=32"),
        ] {
            let e = text.parse::<ProfileOverride>().expect_err(text).to_string();
            assert!(e.contains(needle), "{text}: {e}");
        }
        let cpu = info("CPU", 8);
        let o = ProfileOverride::parse_list("scan_tiled_items=64").unwrap();
        let e = DeviceProfile::for_device_with(&cpu, &o).unwrap_err().to_string();
        assert!(e.contains("shared memory"), "{e}");
        let mut p = DeviceProfile::for_device(&cpu);
        let e = p.set(&ProfileOverride { key: "blend_wg", value: ProfileValue::Flag(true) }).unwrap_err();
        assert!(e.to_string().contains("wrong value type"), "{e}");
    }

    /// The library reads no environment variable but the documented validation, device and
    /// pipeline-log ones, and only in `ContextOptions::from_env` and the debug messenger: every
    /// `env::var` / `env::var_os` in `src/` (the CLI in `src/bin/` aside) names one of them
    /// with a string literal. Kernel shapes come from the profile alone.
    #[test]
    fn library_reads_only_documented_variables() {
        const ALLOWED: [(&str, &str); 4] = [
            ("vk/context.rs", "(\"VKSPLAT_VALIDATION\")"),
            ("vk/context.rs", "(\"VKSPLAT_DEVICE\")"),
            ("vk/context.rs", "(\"VKSPLAT_LOG_PIPELINES\")"),
            ("vk/debug.rs", "(\"VKSPLAT_VALIDATION_PRINT\")"),
        ];
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
        let mut files = Vec::new();
        let mut dirs = vec![root.clone()];
        while let Some(dir) = dirs.pop() {
            for entry in std::fs::read_dir(&dir).unwrap() {
                let path = entry.unwrap().path();
                if path.is_dir() {
                    if path != root.join("bin") {
                        dirs.push(path);
                    }
                } else if path.extension().is_some_and(|e| e == "rs") {
                    files.push(path);
                }
            }
        }
        assert!(files.len() > 20, "found the sources");
        let mut found = Vec::new();
        for path in files {
            let rel = path.strip_prefix(&root).unwrap().to_string_lossy().replace('\\', "/");
            let text = std::fs::read_to_string(&path).unwrap();
            for (i, line) in text.lines().enumerate() {
                let code = line.split("//").next().unwrap_or("");
                // Spelled in pieces so this line does not match itself.
                let (var, os, vars) = (concat!("env::", "var("), concat!("env::", "var_os("), concat!("env::", "vars"));
                for pat in [var, os, vars, concat!("option_", "env!(")] {
                    for (at, _) in code.match_indices(pat) {
                        let rest = &code[at + pat.len() - 1..];
                        let ok = ALLOWED.iter().any(|(file, arg)| rel == *file && rest.starts_with(arg));
                        if !ok {
                            found.push(format!("src/{rel}:{}: {}", i + 1, line.trim()));
                        }
                    }
                }
            }
        }
        assert!(found.is_empty(), "the library reads undocumented environment variables:\n{}", found.join("\n"));
    }
}
