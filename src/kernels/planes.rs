//! Feature planes (the avatar issue's structure-aware features): a triplane (xy, xz, yz) or a
//! time-aware hexplane (also xt, yt, zt; K-Planes / 4DGaussians) of C channels at one or more
//! spatial resolutions, sampled bilinearly at each row's position (and the frame's time) into
//! `levels × C` features, with the gradient to the plane texels (float atomics, a CAS loop, or
//! a deterministic gather) and K-Planes' regularisers. Passes: glsl/train/plane_*.comp;
//! semantics: [`crate::reference::planes`].
//!
//! Recording order: [`FeaturePlanes::record_forward`] (locate + sample) for n rows, then, with
//! the same scratch and rows, [`FeaturePlanes::record_backward`] and
//! [`FeaturePlanes::record_regularizer`]; the backward reads where the forward found each
//! row's samples. The positions get no gradient from the planes.

use std::sync::Arc;

use super::{check_capacity, check_len, groups_1d, FeatureRows, RadixSort, SortScratch};
use crate::error::{Error, Result};
use crate::render::BackwardMode;
use crate::rng::SplitMix64;
use crate::shaders::{self, spec};
use crate::vk::{Buffer, Context, Pass, Recorder};

const WANTED_WG: u32 = 256;
/// Floats per workgroup of glsl/train/plane_regularize.comp (64 invocations × 16).
const REGULARIZE_CHUNK: u32 = 64 * 16;
/// Channels per invocation of the row passes (glsl/train/plane_common.glsl's PLANE_GROUP).
const GROUP: u32 = 4;
/// u32 per plane in the plane table (glsl/train/plane_common.glsl's PLANE_TABLE_WIDTH).
const TABLE_WIDTH: usize = 8;
/// Most resolution levels of a plane set.
pub const MAX_PLANE_LEVELS: usize = 4;
/// Most channels per plane.
pub const MAX_PLANE_CHANNELS: u32 = 64;
/// Largest resolution along any plane axis.
pub const MAX_PLANE_RESOLUTION: u32 = 4096;
/// The axes (u, v) of a triplane's planes: xy, xz, yz (0..2 = x, y, z).
pub const TRIPLANE_AXES: [(u32, u32); 3] = [(0, 1), (0, 2), (1, 2)];
/// A hexplane's: the triplane's, then xt, yt, zt (3 = time, always along v).
pub const HEXPLANE_AXES: [(u32, u32); 6] = [(0, 1), (0, 2), (1, 2), (0, 3), (1, 3), (2, 3)];

/// How a level's plane samples combine into its features.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PlaneCombine {
    /// Σ of the samples (EG3D-style triplanes).
    Sum,
    /// Π of the samples (K-Planes, HexPlane, 4DGaussians).
    Product,
}

/// The shape of a plane set: `channels` per texel, one spatial resolution per level, a time
/// resolution for a hexplane, the combination, and the box `lo..hi` that the positions are
/// normalised by (time is read as given, in [0, 1]).
#[derive(Clone, Debug, PartialEq)]
pub struct PlaneLayout {
    pub channels: u32,
    pub resolutions: Vec<u32>,
    pub time_resolution: Option<u32>,
    pub combine: PlaneCombine,
    pub lo: [f32; 3],
    pub hi: [f32; 3],
}

/// One plane of a [`PlaneLayout`]: its first float, size, axes, first cell (the
/// `(ru − 1) × (rv − 1)` squares between texels) and level.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PlaneInfo {
    pub offset: u32,
    pub ru: u32,
    pub rv: u32,
    pub axis_u: u32,
    pub axis_v: u32,
    pub cell_offset: u32,
    pub has_time: bool,
    pub level: u32,
}

/// Weights of K-Planes' plane regularisers ([`FeaturePlanes::record_regularizer`]).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PlaneRegularizer {
    /// Total variation of the space planes.
    pub tv: f32,
    /// Second-difference smoothness along time of the time planes.
    pub time_smoothness: f32,
    /// Mean |1 − x| of the time planes.
    pub time_l1: f32,
}

impl PlaneLayout {
    /// A triplane (xy, xz, yz), summed.
    pub fn triplane(channels: u32, resolutions: &[u32], lo: [f32; 3], hi: [f32; 3]) -> Result<Self> {
        let l = Self {
            channels,
            resolutions: resolutions.to_vec(),
            time_resolution: None,
            combine: PlaneCombine::Sum,
            lo,
            hi,
        };
        l.validate()?;
        Ok(l)
    }

    /// A hexplane (xy, xz, yz, xt, yt, zt), multiplied (K-Planes).
    pub fn hexplane(
        channels: u32,
        resolutions: &[u32],
        time_resolution: u32,
        lo: [f32; 3],
        hi: [f32; 3],
    ) -> Result<Self> {
        let l = Self {
            channels,
            resolutions: resolutions.to_vec(),
            time_resolution: Some(time_resolution),
            combine: PlaneCombine::Product,
            lo,
            hi,
        };
        l.validate()?;
        Ok(l)
    }

    /// The same planes combined another way.
    pub fn with_combine(mut self, combine: PlaneCombine) -> Self {
        self.combine = combine;
        self
    }

    /// Refuses a layout the passes cannot take (channel, level and resolution bounds, an
    /// empty or non-finite box, more floats than one storage buffer holds).
    pub fn validate(&self) -> Result<()> {
        let bad = |why: String| Err(Error::InvalidArgument(format!("feature planes: {why}")));
        if self.channels == 0 || self.channels > MAX_PLANE_CHANNELS {
            return bad(format!("{} channels (1 to {MAX_PLANE_CHANNELS})", self.channels));
        }
        if self.resolutions.is_empty() || self.resolutions.len() > MAX_PLANE_LEVELS {
            return bad(format!("{} levels (1 to {MAX_PLANE_LEVELS})", self.resolutions.len()));
        }
        let in_range = |r: u32| (2..=MAX_PLANE_RESOLUTION).contains(&r);
        if let Some(r) = self.resolutions.iter().chain(&self.time_resolution).find(|&&r| !in_range(r)) {
            return bad(format!("resolution {r} (2 to {MAX_PLANE_RESOLUTION} texels)"));
        }
        for a in 0..3 {
            let (lo, hi) = (self.lo[a], self.hi[a]);
            if !(lo.is_finite() && hi.is_finite() && hi > lo && (1.0 / (hi - lo)).is_finite()) {
                return bad(format!("box axis {a} from {lo} to {hi} (finite, hi > lo)"));
            }
        }
        let floats: u64 =
            self.plane_sizes().map(|(ru, rv)| u64::from(ru) * u64::from(rv)).sum::<u64>() * u64::from(self.channels);
        if floats * 4 > 128 << 20 {
            return bad(format!("{floats} floats (a storage buffer of 128 MiB at most)"));
        }
        Ok(())
    }

    fn plane_sizes(&self) -> impl Iterator<Item = (u32, u32)> + '_ {
        let axes = self.axes();
        self.resolutions.iter().flat_map(move |&r| {
            axes.iter().map(move |&(_, v)| (r, if v == 3 { self.time_resolution.unwrap_or(2) } else { r }))
        })
    }

    fn axes(&self) -> &'static [(u32, u32)] {
        if self.time_resolution.is_some() {
            &HEXPLANE_AXES
        } else {
            &TRIPLANE_AXES
        }
    }

    /// Planes per level: 3 or 6.
    pub fn per_level(&self) -> u32 {
        self.axes().len() as u32
    }

    pub fn levels(&self) -> u32 {
        self.resolutions.len() as u32
    }

    /// Every plane.
    pub fn planes_total(&self) -> u32 {
        self.levels() * self.per_level()
    }

    /// Features per row: `levels × channels`.
    pub fn features(&self) -> u32 {
        self.levels() * self.channels
    }

    /// The planes, level by level, in the axes' order.
    pub fn planes(&self) -> Vec<PlaneInfo> {
        let mut offset = 0u32;
        let mut cells = 0u32;
        let per = self.axes().len();
        self.plane_sizes()
            .zip(self.axes().iter().cycle())
            .enumerate()
            .map(|(k, ((ru, rv), &(axis_u, axis_v)))| {
                let p = PlaneInfo {
                    offset,
                    ru,
                    rv,
                    axis_u,
                    axis_v,
                    cell_offset: cells,
                    has_time: axis_v == 3,
                    level: (k / per) as u32,
                };
                offset += ru * rv * self.channels;
                cells += (ru - 1) * (rv - 1);
                p
            })
            .collect()
    }

    /// Floats of all planes.
    pub fn params(&self) -> u32 {
        self.planes().last().map_or(0, |p| p.offset + p.ru * p.rv * self.channels)
    }

    /// Cells of all planes.
    pub fn cells(&self) -> u32 {
        self.planes().last().map_or(0, |p| p.cell_offset + (p.ru - 1) * (p.rv - 1))
    }

    /// The plane table the passes read (glsl/train/plane_common.glsl).
    pub fn table(&self) -> Vec<u32> {
        self.planes()
            .iter()
            .flat_map(|p| -> [u32; TABLE_WIDTH] {
                [p.offset, p.ru, p.rv, p.axis_u, p.axis_v, p.cell_offset, u32::from(p.has_time), 0]
            })
            .collect()
    }

    /// Starting values: a product's space planes U(0.1, 0.5) and time planes 1 (K-Planes'
    /// initialisation: the time planes start neutral); a sum's U(−0.1, 0.1).
    pub fn initial_values(&self, seed: u64) -> Vec<f32> {
        let mut rng = SplitMix64(seed);
        let mut out = Vec::with_capacity(self.params() as usize);
        for p in self.planes() {
            for _ in 0..p.ru * p.rv * self.channels {
                out.push(match (self.combine, p.has_time) {
                    (PlaneCombine::Product, true) => 1.0,
                    (PlaneCombine::Product, false) => 0.1 + 0.4 * rng.next_f64() as f32,
                    (PlaneCombine::Sum, _) => 0.2 * rng.next_f64() as f32 - 0.1,
                });
            }
        }
        out
    }
}

/// A plane set's values on the GPU, with its table.
pub struct GpuPlanes {
    layout: PlaneLayout,
    pub values: Buffer,
    table: Buffer,
}

impl GpuPlanes {
    /// Uploads `values` ([`PlaneLayout::params`] floats); refuses non-finite ones.
    pub fn upload(ctx: &Arc<Context>, layout: &PlaneLayout, values: &[f32]) -> Result<Self> {
        layout.validate()?;
        if values.len() != layout.params() as usize {
            return Err(Error::InvalidArgument(format!(
                "feature planes: {} values for a layout of {}",
                values.len(),
                layout.params()
            )));
        }
        if let Some(i) = values.iter().position(|v| !v.is_finite()) {
            return Err(Error::InvalidArgument(format!("feature planes: value {i} is {}", values[i])));
        }
        Ok(Self {
            layout: layout.clone(),
            values: Buffer::from_slice(ctx, "feature planes", values)?,
            table: Buffer::from_slice(ctx, "feature plane table", &layout.table())?,
        })
    }

    pub fn layout(&self) -> &PlaneLayout {
        &self.layout
    }
}

/// plane_regularize's grid: (chunks of the largest plane, planes); chunks past a smaller
/// plane's end write 0.
fn regularize_groups(layout: &PlaneLayout) -> [u32; 3] {
    let largest = layout.planes().iter().map(|p| p.ru * p.rv * layout.channels).max().unwrap_or(0);
    [largest.div_ceil(REGULARIZE_CHUNK).max(1), layout.planes_total(), 1]
}

/// Per-row places of the samples and the backward's and regularisers' scratch, for up to
/// `rows` rows of one layout.
pub struct PlaneScratch {
    rows: u32,
    planes_total: u32,
    cells: u32,
    params: u32,
    entry_texels: Buffer,
    entry_fracs: Buffer,
    deterministic: Option<DeterministicScratch>,
    partials: Buffer,
}

struct DeterministicScratch {
    cell_keys: Buffer,
    cell_entries: Buffer,
    cell_ranges: Buffer,
    sort: SortScratch,
}

impl PlaneScratch {
    /// The regularisers' value as last recorded ([`FeaturePlanes::record_regularizer`]), summed
    /// in f64 from the per-workgroup sums. Download: call after the submission completes.
    pub fn regularizer_loss(&self) -> Result<f64> {
        let parts: Vec<f32> = self.partials.download_all()?;
        Ok(parts.iter().map(|&v| f64::from(v)).sum())
    }

    /// Bytes of GPU memory this scratch holds.
    pub fn bytes(&self) -> u64 {
        let det = self
            .deterministic
            .as_ref()
            .map_or(0, |d| d.cell_keys.size() + d.cell_entries.size() + d.cell_ranges.size() + d.sort.bytes());
        self.entry_texels.size() + self.entry_fracs.size() + self.partials.size() + det
    }
}

crate::bindings! {
    /// glsl/train/plane_locate.comp.
    struct LocateBindings {
        positions: "Positions",
        plane_table: "PlaneTable",
        entry_texels: "EntryTexels",
        entry_fracs: "EntryFracs",
    }
}

crate::bindings! {
    /// glsl/train/plane_sample.comp.
    struct SampleBindings {
        planes: "Planes",
        plane_table: "PlaneTable",
        entry_texels: "EntryTexels",
        entry_fracs: "EntryFracs",
        features: "Features",
    }
}

crate::bindings! {
    /// glsl/train/plane_backward.comp and plane_backward_cas.comp.
    struct BackwardBindings {
        planes: "Planes",
        plane_table: "PlaneTable",
        entry_texels: "EntryTexels",
        entry_fracs: "EntryFracs",
        grad_features: "GradFeatures",
        grad_planes: "GradPlanes",
    }
}

crate::bindings! {
    /// glsl/train/plane_keys.comp.
    struct KeysBindings {
        plane_table: "PlaneTable",
        entry_texels: "EntryTexels",
        cell_keys: "CellKeys",
        cell_entries: "CellEntries",
    }
}

crate::bindings! {
    /// glsl/train/plane_cell_ranges.comp.
    struct RangesBindings {
        cell_keys: "CellKeys",
        cell_ranges: "CellRanges",
    }
}

crate::bindings! {
    /// glsl/train/plane_gather.comp.
    struct GatherBindings {
        planes: "Planes",
        plane_table: "PlaneTable",
        entry_texels: "EntryTexels",
        entry_fracs: "EntryFracs",
        cell_ranges: "CellRanges",
        cell_entries: "CellEntries",
        grad_features: "GradFeatures",
        grad_planes: "GradPlanes",
    }
}

crate::bindings! {
    /// glsl/train/plane_regularize.comp.
    struct RegularizeBindings {
        planes: "Planes",
        plane_table: "PlaneTable",
        grad_planes: "GradPlanes",
        partials: "Partials",
    }
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct LocatePush {
    n: u32,
    planes: u32,
    lo: [f32; 3],
    inv: [f32; 3],
    time: f32,
}

/// plane_sample's, plane_backward's and plane_gather's push (`n` is the gather's texel count).
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct RowsPush {
    n: u32,
    per_level: u32,
    levels: u32,
    channels: u32,
    product: u32,
    stride: u32,
    offset: u32,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct KeysPush {
    entries: u32,
    planes: u32,
    nowhere: u32,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct RangesPush {
    entries: u32,
    nowhere: u32,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct RegularizePush {
    channels: u32,
    tv: f32,
    smooth: f32,
    l1: f32,
}

/// The feature planes' passes.
pub struct FeaturePlanes {
    locate: Pass<LocateBindings<'static>>,
    sample: Pass<SampleBindings<'static>>,
    backward_atomic: Option<Pass<BackwardBindings<'static>>>,
    backward_cas: Pass<BackwardBindings<'static>>,
    keys: Pass<KeysBindings<'static>>,
    ranges: Pass<RangesBindings<'static>>,
    gather: Pass<GatherBindings<'static>>,
    regularize: Pass<RegularizeBindings<'static>>,
    sort: RadixSort,
    wg: u32,
}

impl FeaturePlanes {
    pub fn new(ctx: &Arc<Context>) -> Result<Self> {
        let wg = ctx.info().workgroup_size(WANTED_WG);
        let spec = [(spec::WORKGROUP, wg)];
        Ok(Self {
            locate: Pass::new(ctx, shaders::PLANE_LOCATE, &spec)?,
            sample: Pass::new(ctx, shaders::PLANE_SAMPLE, &spec)?,
            backward_atomic: if ctx.info().float32_atomic_add {
                Some(Pass::new(ctx, shaders::PLANE_BACKWARD, &spec)?)
            } else {
                None
            },
            backward_cas: Pass::new(ctx, shaders::PLANE_BACKWARD_CAS, &spec)?,
            keys: Pass::new(ctx, shaders::PLANE_KEYS, &spec)?,
            ranges: Pass::new(ctx, shaders::PLANE_CELL_RANGES, &spec)?,
            gather: Pass::new(ctx, shaders::PLANE_GATHER, &spec)?,
            regularize: Pass::new(ctx, shaders::PLANE_REGULARIZE, &[])?,
            sort: RadixSort::new(ctx)?,
            wg,
        })
    }

    /// Scratch for up to `rows` rows of `layout`; `deterministic` adds what
    /// [`BackwardMode::Deterministic`] needs (sort keys, entries and cell ranges).
    pub fn scratch(
        &self,
        ctx: &Arc<Context>,
        layout: &PlaneLayout,
        rows: usize,
        deterministic: bool,
    ) -> Result<PlaneScratch> {
        layout.validate()?;
        let rows = check_len("feature plane rows", rows)?;
        let planes_total = layout.planes_total();
        let entries = check_len("feature plane entries", rows as usize * planes_total as usize)?;
        let cells = layout.cells();
        let params = layout.params();
        let groups = regularize_groups(layout);
        let info = ctx.info();
        if groups[0] > info.max_workgroup_count[0] || groups[1] > info.max_workgroup_count[1] {
            return Err(Error::InvalidArgument(format!(
                "feature planes: a plane too large for the device's dispatch ({groups:?} workgroups)"
            )));
        }
        let len = |n: u32| (n as usize).max(1);
        let deterministic = if deterministic {
            Some(DeterministicScratch {
                cell_keys: Buffer::with_len::<u32>(ctx, "plane cell keys", len(entries))?,
                cell_entries: Buffer::with_len::<u32>(ctx, "plane cell entries", len(entries))?,
                cell_ranges: Buffer::with_len::<u32>(ctx, "plane cell ranges", 2 * cells as usize)?,
                sort: self.sort.scratch(ctx, len(entries))?,
            })
        } else {
            None
        };
        Ok(PlaneScratch {
            rows,
            planes_total,
            cells,
            params,
            entry_texels: Buffer::with_len::<u32>(ctx, "plane entry texels", len(entries))?,
            entry_fracs: Buffer::with_len::<f32>(ctx, "plane entry fractions", 2 * len(entries))?,
            deterministic,
            partials: Buffer::with_len::<f32>(ctx, "plane regularizer partials", (groups[0] * groups[1]) as usize)?,
        })
    }

    fn check_scratch(planes: &GpuPlanes, scratch: &PlaneScratch, n: u32) -> Result<()> {
        let l = planes.layout();
        if scratch.planes_total != l.planes_total() || scratch.cells != l.cells() || scratch.params != l.params() {
            return Err(Error::InvalidArgument("feature planes: a scratch made for another layout".into()));
        }
        if n > scratch.rows {
            return Err(Error::InvalidArgument(format!("feature planes: {n} rows with scratch for {}", scratch.rows)));
        }
        Ok(())
    }

    fn groups(&self, n: u64) -> Result<[u32; 3]> {
        groups_1d(self.sample.context().info(), n.div_ceil(u64::from(self.wg)))
    }

    /// Invocations of the row passes: one per row, level and group of channels.
    fn row_invocations(l: &PlaneLayout, n: u32) -> u64 {
        u64::from(n) * u64::from(l.levels()) * u64::from(l.channels.div_ceil(GROUP))
    }

    fn rows_push(planes: &GpuPlanes, n: u32, rows: &FeatureRows) -> RowsPush {
        let l = planes.layout();
        RowsPush {
            n,
            per_level: l.per_level(),
            levels: l.levels(),
            channels: l.channels,
            product: u32::from(l.combine == PlaneCombine::Product),
            stride: rows.stride,
            offset: rows.offset,
        }
    }

    /// Records the features of `n` rows at `positions` [3n] (x, y, z) and frame time `time`
    /// (clamped to [0, 1]; a triplane ignores it) into `out`'s rows ([`PlaneLayout::features`]
    /// floats each; the rows' other floats are left as they are). A row with a non-finite
    /// position gets NaN features (and no gradient).
    #[allow(clippy::too_many_arguments)]
    pub fn record_forward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        planes: &'a GpuPlanes,
        positions: &'a Buffer,
        n: u32,
        time: f32,
        out: FeatureRows<'a>,
        scratch: &'a PlaneScratch,
    ) -> Result<()> {
        Self::check_scratch(planes, scratch, n)?;
        let l = planes.layout();
        if !time.is_finite() {
            return Err(Error::InvalidArgument(format!("feature planes: frame time {time}")));
        }
        check_capacity("plane positions", positions, check_len("plane positions", 3 * n as usize)?)?;
        out.check("plane features", n, l.features())?;
        if n == 0 {
            return Ok(());
        }
        let entries = n * scratch.planes_total;
        let inv = [0, 1, 2].map(|a| 1.0 / (l.hi[a] - l.lo[a]));
        let push = LocatePush { n, planes: scratch.planes_total, lo: l.lo, inv, time };
        let bindings = LocateBindings {
            positions,
            plane_table: &planes.table,
            entry_texels: &scratch.entry_texels,
            entry_fracs: &scratch.entry_fracs,
        };
        rec.dispatch(&self.locate, &bindings, bytemuck::bytes_of(&push), self.groups(u64::from(entries))?)?;
        let bindings = SampleBindings {
            planes: &planes.values,
            plane_table: &planes.table,
            entry_texels: &scratch.entry_texels,
            entry_fracs: &scratch.entry_fracs,
            features: out.buffer,
        };
        let push = Self::rows_push(planes, n, &out);
        rec.dispatch(&self.sample, &bindings, bytemuck::bytes_of(&push), self.groups(Self::row_invocations(l, n))?)
    }

    /// Records dL/d(plane values) into `grad_planes` ([`PlaneLayout::params`] floats,
    /// overwritten) from `grad`, dL/d(features) of the `n` rows of the last
    /// [`record_forward`](Self::record_forward) with this scratch. `mode`: float atomics, the
    /// CAS loop, or a deterministic gather (the same bits run to run; needs a deterministic
    /// scratch); `Auto` picks float atomics where the device has them.
    #[allow(clippy::too_many_arguments)]
    pub fn record_backward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        planes: &'a GpuPlanes,
        n: u32,
        grad: FeatureRows<'a>,
        grad_planes: &'a Buffer,
        mode: BackwardMode,
        scratch: &'a PlaneScratch,
    ) -> Result<()> {
        Self::check_scratch(planes, scratch, n)?;
        let l = planes.layout();
        grad.check("plane feature gradients", n, l.features())?;
        check_capacity("plane gradients", grad_planes, l.params())?;
        let push = Self::rows_push(planes, n, &grad);
        let atomic = match mode {
            BackwardMode::Auto => Some(self.backward_atomic.as_ref().unwrap_or(&self.backward_cas)),
            BackwardMode::FloatAtomic => Some(self.backward_atomic.as_ref().ok_or_else(|| {
                Error::InvalidArgument("feature planes: float atomic adds requested; the device has none".into())
            })?),
            BackwardMode::CasLoop => Some(&self.backward_cas),
            BackwardMode::Deterministic => None,
        };
        if let Some(pass) = atomic {
            rec.fill(grad_planes, 0, Some(u64::from(l.params()) * 4))?;
            if n == 0 {
                return Ok(());
            }
            let bindings = BackwardBindings {
                planes: &planes.values,
                plane_table: &planes.table,
                entry_texels: &scratch.entry_texels,
                entry_fracs: &scratch.entry_fracs,
                grad_features: grad.buffer,
                grad_planes,
            };
            return rec.dispatch(pass, &bindings, bytemuck::bytes_of(&push), self.groups(Self::row_invocations(l, n))?);
        }
        let det = scratch.deterministic.as_ref().ok_or_else(|| {
            Error::InvalidArgument("feature planes: the deterministic backward needs a deterministic scratch".into())
        })?;
        let entries = n * scratch.planes_total;
        let nowhere = scratch.cells;
        rec.fill(&det.cell_ranges, 0, None)?;
        if entries > 0 {
            rec.no_barrier_next();
            let bindings = KeysBindings {
                plane_table: &planes.table,
                entry_texels: &scratch.entry_texels,
                cell_keys: &det.cell_keys,
                cell_entries: &det.cell_entries,
            };
            let push = KeysPush { entries, planes: scratch.planes_total, nowhere };
            rec.dispatch(&self.keys, &bindings, bytemuck::bytes_of(&push), self.groups(u64::from(entries))?)?;
            let bits = 32 - nowhere.leading_zeros();
            self.sort.record(rec, &det.cell_keys, Some(&det.cell_entries), entries, 0, bits, &det.sort)?;
            let bindings = RangesBindings { cell_keys: &det.cell_keys, cell_ranges: &det.cell_ranges };
            let push = RangesPush { entries, nowhere };
            rec.dispatch(&self.ranges, &bindings, bytemuck::bytes_of(&push), self.groups(u64::from(entries))?)?;
        }
        let bindings = GatherBindings {
            planes: &planes.values,
            plane_table: &planes.table,
            entry_texels: &scratch.entry_texels,
            entry_fracs: &scratch.entry_fracs,
            cell_ranges: &det.cell_ranges,
            cell_entries: &det.cell_entries,
            grad_features: grad.buffer,
            grad_planes,
        };
        let texels = l.params() / l.channels;
        let push = RowsPush { n: texels, ..push };
        let invocations = u64::from(texels) * u64::from(l.channels.div_ceil(GROUP));
        rec.dispatch(&self.gather, &bindings, bytemuck::bytes_of(&push), self.groups(invocations)?)
    }

    /// Records K-Planes' regularisers: their gradient added into `grad_planes` (after
    /// [`record_backward`](Self::record_backward) wrote it) and their value into the scratch
    /// ([`PlaneScratch::regularizer_loss`]). Deterministic.
    pub fn record_regularizer<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        planes: &'a GpuPlanes,
        grad_planes: &'a Buffer,
        weights: &PlaneRegularizer,
        scratch: &'a PlaneScratch,
    ) -> Result<()> {
        Self::check_scratch(planes, scratch, 0)?;
        let l = planes.layout();
        check_capacity("plane gradients", grad_planes, l.params())?;
        if ![weights.tv, weights.time_smoothness, weights.time_l1].iter().all(|w| w.is_finite() && *w >= 0.0) {
            return Err(Error::InvalidArgument(format!(
                "feature planes: regularizer weights {weights:?} (finite, ≥ 0)"
            )));
        }
        let push = RegularizePush {
            channels: l.channels,
            tv: weights.tv,
            smooth: weights.time_smoothness,
            l1: weights.time_l1,
        };
        let bindings = RegularizeBindings {
            planes: &planes.values,
            plane_table: &planes.table,
            grad_planes,
            partials: &scratch.partials,
        };
        rec.dispatch(&self.regularize, &bindings, bytemuck::bytes_of(&push), regularize_groups(l))
    }
}
