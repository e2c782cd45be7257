//! `SurfelMaps` (glsl/train/surfel_maps.comp): the 2DGS training step's glue between a surfel frame
//! and [`super::SurfaceLoss`], all on the GPU. `record_split` turns the renderer's per-pixel
//! vec4 (rendered normal Σwn, distortion) into the interleaved normal map and the distortion
//! map, and mixes the surface depth `(1 − r)·expected + r·median` (2DGS `depth_ratio` r);
//! `record_split_depth_gradient` splits d L / d surface depth into d L / d expected depth
//! (× (1 − r)) and d L / d median depth (× r), the renderer's backward's `depth` and
//! `median_depth` pixel gradients.

use std::sync::Arc;

use super::{check_capacity, groups_1d};
use crate::error::{Error, Result};
use crate::shaders::{self, spec};
use crate::vk::{Buffer, Context, Pass, Recorder};

const WANTED_WG: u32 = 128;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Push {
    n: u32,
    mode: u32,
    ratio: f32,
}

crate::bindings! {
    /// glsl/train/surfel_maps.comp: mode 0 uses the first six, mode 1 the last two.
    struct SurfelMapsBindings {
        normal_distortion: "NormalDistortion",
        depth: "Depth",
        median: "Median",
        normal: "Normal",
        distortion: "Distortion",
        surf_depth: "SurfDepth",
        grad_surf_depth: "GradSurfDepth",
        grad_median_depth: "GradMedianDepth",
    }
}

pub struct SurfelMaps {
    pipeline: Pass<SurfelMapsBindings<'static>>,
    wg: u32,
}

/// The renderer's surfel-frame inputs of [`SurfelMaps::record_split`] (`P` pixels).
#[derive(Clone, Copy)]
pub struct SurfelFrameMaps<'a> {
    /// `[P×4]`: Σwn (camera frame) and the distortion per pixel.
    pub normal_distortion: &'a Buffer,
    /// `[P]`: expected depth Σwz/Σw.
    pub depth: &'a Buffer,
    /// `[P]`: median depth.
    pub median_depth: &'a Buffer,
}

/// Host results of [`SurfelMaps::run_split`].
#[derive(Clone, Debug, PartialEq)]
pub struct SplitMaps {
    pub normal: Vec<f32>,
    pub distortion: Vec<f32>,
    pub surf_depth: Vec<f32>,
}

fn check_ratio(ratio: f32) -> Result<()> {
    if !(0.0..=1.0).contains(&ratio) {
        return Err(Error::InvalidArgument(format!("depth ratio {ratio}: must be in [0, 1]")));
    }
    Ok(())
}

impl SurfelMaps {
    pub fn new(ctx: &Arc<Context>) -> Result<Self> {
        let wg = ctx.info().workgroup_size(WANTED_WG);
        Ok(Self { pipeline: Pass::new(ctx, shaders::SURFEL_MAPS, &[(spec::WORKGROUP, wg)])?, wg })
    }

    fn groups(&self, n: u32) -> Result<[u32; 3]> {
        groups_1d(self.pipeline.context().info(), n.div_ceil(self.wg).max(1) as u64)
    }

    /// Records, for `pixels` pixels: `normal[3P]`, `distortion[P]` and `surf_depth[P]` from
    /// `maps` with depth ratio `ratio` ∈ [0, 1].
    #[allow(clippy::too_many_arguments)]
    pub fn record_split<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        maps: &SurfelFrameMaps<'a>,
        pixels: u32,
        ratio: f32,
        normal: &'a Buffer,
        distortion: &'a Buffer,
        surf_depth: &'a Buffer,
    ) -> Result<()> {
        check_ratio(ratio)?;
        if pixels == 0 {
            return Ok(());
        }
        check_capacity("surfel_maps normal_distortion", maps.normal_distortion, 4 * pixels)?;
        check_capacity("surfel_maps depth", maps.depth, pixels)?;
        check_capacity("surfel_maps median depth", maps.median_depth, pixels)?;
        check_capacity("surfel_maps normal", normal, 3 * pixels)?;
        check_capacity("surfel_maps distortion", distortion, pixels)?;
        check_capacity("surfel_maps surface depth", surf_depth, pixels)?;
        let push = Push { n: pixels, mode: 0, ratio };
        let bindings = SurfelMapsBindings {
            normal_distortion: maps.normal_distortion,
            depth: maps.depth,
            median: maps.median_depth,
            normal,
            distortion,
            surf_depth,
            // Not touched in mode 0.
            grad_surf_depth: surf_depth,
            grad_median_depth: distortion,
        };
        rec.dispatch(&self.pipeline, &bindings, bytemuck::bytes_of(&push), self.groups(pixels)?)
    }

    /// Records, for `i < n`, `median_grad[i] = ratio · grad[i]` and `grad[i] *= 1 − ratio` in
    /// place (`scratch`: any buffer, bound to mode 0's bindings, which this mode does not touch).
    pub fn record_split_depth_gradient<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        grad: &'a Buffer,
        median_grad: &'a Buffer,
        n: u32,
        ratio: f32,
        scratch: &'a Buffer,
    ) -> Result<()> {
        check_ratio(ratio)?;
        if n == 0 {
            return Ok(());
        }
        check_capacity("surfel_maps depth gradient", grad, n)?;
        check_capacity("surfel_maps median depth gradient", median_grad, n)?;
        let push = Push { n, mode: 1, ratio };
        let bindings = SurfelMapsBindings {
            normal_distortion: scratch,
            depth: scratch,
            median: scratch,
            normal: scratch,
            distortion: scratch,
            surf_depth: scratch,
            grad_surf_depth: grad,
            grad_median_depth: median_grad,
        };
        rec.dispatch(&self.pipeline, &bindings, bytemuck::bytes_of(&push), self.groups(n)?)
    }

    /// Uploads the maps, records [`record_split`](Self::record_split) over NaN-poisoned outputs
    /// and downloads them (tests).
    pub fn run_split(
        &self,
        ctx: &Arc<Context>,
        normal_distortion: &[f32],
        depth: &[f32],
        median_depth: &[f32],
        ratio: f32,
    ) -> Result<SplitMaps> {
        let p = depth.len();
        if normal_distortion.len() != 4 * p || median_depth.len() != p {
            return Err(Error::InvalidArgument(format!(
                "surfel_maps: {} normal/distortion values and {} median depths for {p} pixels",
                normal_distortion.len(),
                median_depth.len()
            )));
        }
        super::check_len("surfel_maps pixels", 4 * p)?;
        let pixels = p as u32;
        let up = |name: &str, d: &[f32]| -> Result<Buffer> {
            if d.is_empty() {
                Buffer::with_len::<f32>(ctx, name, 1)
            } else {
                Buffer::from_slice(ctx, name, d)
            }
        };
        let nd = up("surfel_maps in nd", normal_distortion)?;
        let dep = up("surfel_maps in depth", depth)?;
        let med = up("surfel_maps in median", median_depth)?;
        let normal = Buffer::with_len::<f32>(ctx, "surfel_maps normal", (3 * p).max(1))?;
        let distortion = Buffer::with_len::<f32>(ctx, "surfel_maps distortion", p.max(1))?;
        let surf = Buffer::with_len::<f32>(ctx, "surfel_maps surf depth", p.max(1))?;
        let mut rec = Recorder::new(ctx)?;
        for b in [&normal, &distortion, &surf] {
            rec.fill(b, 0x7FC0_0000, None)?;
            rec.no_barrier_next();
        }
        let maps = SurfelFrameMaps { normal_distortion: &nd, depth: &dep, median_depth: &med };
        self.record_split(&mut rec, &maps, pixels, ratio, &normal, &distortion, &surf)?;
        rec.submit_and_wait()?;
        Ok(SplitMaps {
            normal: normal.download(3 * p)?,
            distortion: distortion.download(p)?,
            surf_depth: surf.download(p)?,
        })
    }

    /// Uploads `grad`, splits it on the GPU ([`record_split_depth_gradient`](Self::record_split_depth_gradient),
    /// over a NaN-poisoned median output) and downloads `(expected, median)` (tests).
    pub fn run_split_gradient(&self, ctx: &Arc<Context>, grad: &[f32], ratio: f32) -> Result<(Vec<f32>, Vec<f32>)> {
        let n = super::check_len("surfel_maps gradient", grad.len())?;
        if n == 0 {
            check_ratio(ratio)?;
            return Ok((Vec::new(), Vec::new()));
        }
        let g = Buffer::from_slice(ctx, "surfel_maps grad", grad)?;
        let median = Buffer::with_len::<f32>(ctx, "surfel_maps median grad", grad.len())?;
        let scratch = Buffer::with_len::<f32>(ctx, "surfel_maps scratch", 4)?;
        let mut rec = Recorder::new(ctx)?;
        rec.fill(&median, 0x7FC0_0000, None)?;
        self.record_split_depth_gradient(&mut rec, &g, &median, n, ratio, &scratch)?;
        rec.submit_and_wait()?;
        Ok((g.download(grad.len())?, median.download(grad.len())?))
    }
}
