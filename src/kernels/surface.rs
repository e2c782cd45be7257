//! `SurfaceLoss`: the 2DGS surface regularizers on the GPU, forward and backward, in one call:
//! normal consistency between the rendered normal map and the normal from the depth map, and
//! the mean of the depth-distortion map, `total = λ_normal·L_normal + λ_dist·L_dist`.
//! Semantics (and why): [`crate::reference::surface`], which the tests compare against.
//!
//! Passes (glsl/): `depth_to_normal` (5-tap stencil per pixel), `surface_loss` (per-pixel error,
//! gradients and per-workgroup partial sums), `depth_to_normal_backward` (each pixel's stencil
//! gradients d L / d a, d L / d b) and `depth_to_normal_gather` (d L / d depth as a per-pixel
//! gather over the four neighbours: no atomics), `surface_reduce` (fixed-order compensated sum
//! of the partials). Everything is deterministic: two runs give
//! bit-identical outputs. A term whose weight is 0 records none of its passes; its gradient
//! outputs are filled with zeros and its loss reads 0.
//!
//! Layouts (row-major, pixel `(x, y)` at `y·width + x`, f32): `depth`, `alpha`, `distortion`
//! and their gradients 1 value per pixel; `normal` (rendered, camera frame), the normal from
//! depth and `grad_normal` 3 interleaved values per pixel (like the RGB image); `loss_out`
//! `[L_normal, L_dist, total]`.

use std::sync::Arc;

use super::{check_capacity, check_len, groups_1d, max_subgroups};
use crate::camera::Camera;
use crate::error::{Error, Result};
use crate::shaders::{self, spec};
use crate::vk::{Buffer, Context, DeviceProfile, Pass, Recorder};

const WANTED_WG: u32 = 128;
const FLAG_NORMAL: u32 = 1;
const FLAG_DISTORTION: u32 = 2;
const FLAG_DEPTH_GRADIENT: u32 = 4;
const NAN_BITS: u32 = 0x7FC0_0000;

/// Pinhole intrinsics in pixels (pixel centres at +0.5, as the renderer's).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SurfaceIntrinsics {
    pub fx: f32,
    pub fy: f32,
    pub cx: f32,
    pub cy: f32,
}

impl SurfaceIntrinsics {
    /// The camera's intrinsics, unprojected as a pinhole's whatever its model (the 2DGS trainer
    /// refuses other models).
    pub fn from_camera(camera: &Camera) -> Self {
        Self { fx: camera.fx, fy: camera.fy, cx: camera.cx, cy: camera.cy }
    }

    fn check(&self) -> Result<()> {
        let ok = self.fx.is_finite()
            && self.fy.is_finite()
            && self.fx > 0.0
            && self.fy > 0.0
            && self.cx.is_finite()
            && self.cy.is_finite();
        if !ok {
            return Err(Error::InvalidArgument(format!("surface loss: bad intrinsics {self:?}")));
        }
        Ok(())
    }
}

/// λ weights (each ≥ 0; 0 skips that term) and whether the normal term reaches the depth map.
/// 2DGS trains with λ_normal = 0.05 (from iteration 7000), λ_dist = 0 to 1000 depending on the
/// scene (from 3000), and the depth gradient on.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SurfaceWeights {
    pub normal: f32,
    pub distortion: f32,
    /// true: 2DGS semantics, d L_normal / d depth through the normal from depth. false: the
    /// normal from depth is a constant target (`grad_depth` is all zeros).
    pub depth_gradient: bool,
}

/// The rendered maps the losses read (see the module doc for layouts). `distortion` may be
/// `None` when `weights.distortion` is 0.
#[derive(Clone, Copy)]
pub struct SurfaceMaps<'a> {
    pub depth: &'a Buffer,
    pub normal: &'a Buffer,
    pub alpha: &'a Buffer,
    pub distortion: Option<&'a Buffer>,
}

/// Where the gradients go (each overwritten in full). `distortion` may be `None` when
/// `weights.distortion` is 0.
#[derive(Clone, Copy)]
pub struct SurfaceGrads<'a> {
    pub depth: &'a Buffer,
    pub normal: &'a Buffer,
    pub distortion: Option<&'a Buffer>,
}

#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    width: u32,
    height: u32,
    fx: f32,
    fy: f32,
    cx: f32,
    cy: f32,
    lambda_normal: f32,
    lambda_dist: f32,
    inv_count: f32,
    flags: u32,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct ReducePush {
    params: Params,
    num_partials: u32,
}

crate::bindings! {
    /// glsl/train/depth_to_normal.comp.
    struct ToNormalBindings {
        depth: "Depth",
        depth_normal: "DepthNormal",
    }
}

crate::bindings! {
    /// glsl/train/depth_to_normal_backward.comp.
    struct ToNormalBackwardBindings {
        depth: "Depth",
        grad_depth_normal: "GradDepthNormal",
        grad_ab: "GradAb",
    }
}

crate::bindings! {
    /// glsl/train/depth_to_normal_gather.comp.
    struct ToNormalGatherBindings {
        grad_ab: "GradAb",
        grad_depth: "GradDepth",
    }
}

crate::bindings! {
    /// glsl/train/surface_loss.comp.
    struct SurfaceLossBindings {
        normal: "Normal",
        depth_normal: "DepthNormal",
        alpha: "Alpha",
        distortion: "Distortion",
        grad_normal: "GradNormal",
        grad_depth_normal: "GradDepthNormal",
        grad_distortion: "GradDistortion",
        partials: "Partials",
    }
}

crate::bindings! {
    /// glsl/train/surface_reduce.comp.
    struct SurfaceReduceBindings {
        partials: "Partials",
        loss_out: "LossOut",
    }
}

pub struct SurfaceLoss {
    to_normal: Pass<ToNormalBindings<'static>>,
    to_normal_backward: Pass<ToNormalBackwardBindings<'static>>,
    to_normal_gather: Pass<ToNormalGatherBindings<'static>>,
    loss: Pass<SurfaceLossBindings<'static>>,
    reduce: Pass<SurfaceReduceBindings<'static>>,
    wg: u32,
    /// Pixels one loss-pass workgroup covers.
    loss_block: u32,
}

/// Intermediate maps for images of up to `capacity` pixels.
pub struct SurfaceScratch {
    capacity: usize,
    depth_normal: Buffer,
    grad_depth_normal: Buffer,
    grad_ab: Buffer,
    partials: Buffer,
}

impl SurfaceScratch {
    /// The normal from depth of the last recorded loss with λ_normal > 0 (3 per pixel).
    pub fn depth_normal(&self) -> &Buffer {
        &self.depth_normal
    }

    /// Device bytes held.
    pub fn bytes(&self) -> u64 {
        [&self.depth_normal, &self.grad_depth_normal, &self.grad_ab, &self.partials].iter().map(|b| b.size()).sum()
    }

    /// Records filling every scratch buffer with NaN (tests: whatever a pass fails to write
    /// shows downstream).
    pub fn poison<'a>(&'a self, rec: &mut Recorder<'a>) -> Result<()> {
        for b in [&self.depth_normal, &self.grad_depth_normal, &self.grad_ab] {
            rec.fill(b, NAN_BITS, None)?;
            rec.no_barrier_next();
        }
        rec.fill(&self.partials, NAN_BITS, None)
    }
}

/// Host-side result of [`SurfaceLoss::run`].
#[derive(Clone, Debug)]
pub struct SurfaceLossOutput {
    /// `[L_normal, L_dist, total]`.
    pub loss: [f32; 3],
    /// Normal from depth, 3 per pixel (NaN where λ_normal = 0: not computed).
    pub depth_normal: Vec<f32>,
    pub grad_depth: Vec<f32>,
    pub grad_normal: Vec<f32>,
    pub grad_distortion: Vec<f32>,
}

/// Host-side inputs of [`SurfaceLoss::run`] (layouts as in the module doc).
#[derive(Clone, Copy, Debug)]
pub struct SurfaceHostMaps<'a> {
    pub depth: &'a [f32],
    pub normal: &'a [f32],
    pub alpha: &'a [f32],
    pub distortion: &'a [f32],
}

impl SurfaceLoss {
    /// The loss pass with the context profile's `surface_pixels` per invocation.
    pub fn new(ctx: &Arc<Context>) -> Result<Self> {
        Self::with_profile(ctx, ctx.profile())
    }

    /// The loss pass with `profile.surface_pixels` pixels per invocation.
    pub fn with_profile(ctx: &Arc<Context>, profile: &DeviceProfile) -> Result<Self> {
        let wg = ctx.info().workgroup_size(WANTED_WG);
        let per_item = [(spec::WORKGROUP, wg)];
        let per = profile.surface_pixels.max(1);
        let loss_spec =
            [(spec::WORKGROUP, wg), (spec::MAX_SUBGROUPS, max_subgroups(ctx.info(), wg)), (spec::PIXELS, per)];
        Ok(Self {
            to_normal: Pass::new(ctx, shaders::DEPTH_TO_NORMAL, &per_item)?,
            to_normal_backward: Pass::new(ctx, shaders::DEPTH_TO_NORMAL_BACKWARD, &per_item)?,
            to_normal_gather: Pass::new(ctx, shaders::DEPTH_TO_NORMAL_GATHER, &per_item)?,
            loss: Pass::new(ctx, shaders::SURFACE_LOSS, &loss_spec)?,
            reduce: Pass::new(ctx, shaders::SURFACE_REDUCE, &[(spec::WORKGROUP, ctx.info().workgroup_size(1))])?,
            wg,
            loss_block: wg * per,
        })
    }

    pub fn scratch(&self, ctx: &Arc<Context>, width: u32, height: u32) -> Result<SurfaceScratch> {
        let pixels = width as usize * height as usize;
        check_len("surface scratch", 6 * pixels)?;
        let groups = pixels.div_ceil(self.loss_block as usize).max(1);
        Ok(SurfaceScratch {
            capacity: pixels,
            depth_normal: Buffer::with_len::<f32>(ctx, "surface depth_normal", 3 * pixels.max(1))?,
            grad_depth_normal: Buffer::with_len::<f32>(ctx, "surface grad_depth_normal", 3 * pixels.max(1))?,
            grad_ab: Buffer::with_len::<f32>(ctx, "surface grad_ab", 6 * pixels.max(1))?,
            partials: Buffer::with_len::<f32>(ctx, "surface partials", 2 * groups)?,
        })
    }

    fn params(width: u32, height: u32, k: &SurfaceIntrinsics, w: &SurfaceWeights) -> Result<(Params, u32)> {
        if width == 0 || height == 0 {
            return Err(Error::InvalidArgument(format!("surface loss of an empty {width}×{height} image")));
        }
        let pixels = width as u64 * height as u64;
        let pixels_u32 = check_len("surface loss pixels", (6 * pixels) as usize).map(|_| pixels as u32)?;
        k.check()?;
        for (what, v) in [("lambda_normal", w.normal), ("lambda_dist", w.distortion)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Error::InvalidArgument(format!("surface loss: {what} {v} is not finite and ≥ 0")));
            }
        }
        let mut flags = 0;
        if w.normal > 0.0 {
            flags |= FLAG_NORMAL;
            if w.depth_gradient {
                flags |= FLAG_DEPTH_GRADIENT;
            }
        }
        if w.distortion > 0.0 {
            flags |= FLAG_DISTORTION;
        }
        let params = Params {
            width,
            height,
            fx: k.fx,
            fy: k.fy,
            cx: k.cx,
            cy: k.cy,
            lambda_normal: w.normal,
            lambda_dist: w.distortion,
            inv_count: (1.0 / pixels as f64) as f32,
            flags,
        };
        Ok((params, pixels_u32))
    }

    /// (workgroup count, grid) for `pixels` pixels in blocks of `block`.
    fn groups(&self, pixels: u32, block: u32) -> Result<(u32, [u32; 3])> {
        let n = pixels.div_ceil(block);
        Ok((n, groups_1d(self.loss.context().info(), n as u64)?))
    }

    /// Records the normal from `depth` (1 per pixel) into `depth_normal` (3 per pixel).
    pub fn record_depth_to_normal<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        depth: &'a Buffer,
        width: u32,
        height: u32,
        intrinsics: &SurfaceIntrinsics,
        depth_normal: &'a Buffer,
    ) -> Result<()> {
        let (params, pixels) = Self::params(width, height, intrinsics, &SurfaceWeights::zero())?;
        check_capacity("depth_to_normal depth", depth, pixels)?;
        check_capacity("depth_to_normal output", depth_normal, 3 * pixels)?;
        let (_, groups) = self.groups(pixels, self.wg)?;
        rec.dispatch(&self.to_normal, &ToNormalBindings { depth, depth_normal }, bytemuck::bytes_of(&params), groups)
    }

    /// Records `grad_depth` (1 per pixel, overwritten) = d L / d depth from `grad_depth_normal`
    /// = d L / d (normal from depth), 3 per pixel (two passes: per-pixel stencil gradients into
    /// `scratch`, then a gather over each pixel's four neighbours).
    #[allow(clippy::too_many_arguments)]
    pub fn record_depth_to_normal_backward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        depth: &'a Buffer,
        width: u32,
        height: u32,
        intrinsics: &SurfaceIntrinsics,
        grad_depth_normal: &'a Buffer,
        grad_depth: &'a Buffer,
        scratch: &'a SurfaceScratch,
    ) -> Result<()> {
        let (params, pixels) = Self::params(width, height, intrinsics, &SurfaceWeights::zero())?;
        self.check_scratch(width, height, scratch)?;
        check_capacity("depth_to_normal_backward depth", depth, pixels)?;
        check_capacity("depth_to_normal_backward grad_depth_normal", grad_depth_normal, 3 * pixels)?;
        check_capacity("depth_to_normal_backward grad_depth", grad_depth, pixels)?;
        self.dispatch_backward(rec, &params, depth, grad_depth_normal, grad_depth, scratch)
    }

    fn dispatch_backward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        params: &Params,
        depth: &'a Buffer,
        grad_depth_normal: &'a Buffer,
        grad_depth: &'a Buffer,
        scratch: &'a SurfaceScratch,
    ) -> Result<()> {
        let (_, groups) = self.groups(params.width * params.height, self.wg)?;
        let push = bytemuck::bytes_of(params);
        let grad_ab = &scratch.grad_ab;
        let bindings = ToNormalBackwardBindings { depth, grad_depth_normal, grad_ab };
        rec.dispatch(&self.to_normal_backward, &bindings, push, groups)?;
        rec.dispatch(&self.to_normal_gather, &ToNormalGatherBindings { grad_ab, grad_depth }, push, groups)
    }

    fn check_scratch(&self, width: u32, height: u32, scratch: &SurfaceScratch) -> Result<()> {
        if width as usize * height as usize > scratch.capacity {
            return Err(Error::InvalidArgument(format!(
                "surface loss of {width}×{height} with scratch for {} pixels",
                scratch.capacity
            )));
        }
        Ok(())
    }

    /// Records the surface losses of `width × height` maps: `loss_out` = `[L_normal, L_dist,
    /// total]` and every gradient in `grads` overwritten (see the module doc).
    #[allow(clippy::too_many_arguments)]
    pub fn record<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        maps: &SurfaceMaps<'a>,
        width: u32,
        height: u32,
        intrinsics: &SurfaceIntrinsics,
        weights: &SurfaceWeights,
        grads: &SurfaceGrads<'a>,
        loss_out: &'a Buffer,
        scratch: &'a SurfaceScratch,
    ) -> Result<()> {
        let (params, pixels) = Self::params(width, height, intrinsics, weights)?;
        self.check_scratch(width, height, scratch)?;
        let normal_on = params.flags & FLAG_NORMAL != 0;
        let dist_on = params.flags & FLAG_DISTORTION != 0;
        let depth_grad_on = params.flags & FLAG_DEPTH_GRADIENT != 0;
        check_capacity("surface loss depth", maps.depth, pixels)?;
        check_capacity("surface loss normal", maps.normal, 3 * pixels)?;
        check_capacity("surface loss alpha", maps.alpha, pixels)?;
        check_capacity("surface loss grad_depth", grads.depth, pixels)?;
        check_capacity("surface loss grad_normal", grads.normal, 3 * pixels)?;
        check_capacity("surface loss output", loss_out, 3)?;
        if dist_on {
            let (Some(d), Some(g)) = (maps.distortion, grads.distortion) else {
                return Err(Error::InvalidArgument(
                    "surface loss: lambda_dist > 0 needs the distortion map and its gradient buffer".into(),
                ));
            };
            check_capacity("surface loss distortion", d, pixels)?;
            check_capacity("surface loss grad_distortion", g, pixels)?;
        }
        // Outputs of the terms that are off: zeros.
        if !normal_on {
            rec.fill(grads.normal, 0, Some(3 * pixels as u64 * 4))?;
            rec.no_barrier_next();
        }
        if !depth_grad_on {
            rec.fill(grads.depth, 0, Some(pixels as u64 * 4))?;
            rec.no_barrier_next();
        }
        if let (false, Some(g)) = (dist_on, grads.distortion) {
            rec.fill(g, 0, Some(pixels as u64 * 4))?;
            rec.no_barrier_next();
        }
        if !normal_on && !dist_on {
            return rec.fill(loss_out, 0, Some(12));
        }
        let push = bytemuck::bytes_of(&params);
        let (_, groups) = self.groups(pixels, self.wg)?;
        let (loss_groups_n, loss_groups) = self.groups(pixels, self.loss_block)?;
        if normal_on {
            let bindings = ToNormalBindings { depth: maps.depth, depth_normal: &scratch.depth_normal };
            rec.dispatch(&self.to_normal, &bindings, push, groups)?;
        }
        // Unused bindings (a term that is off) get a buffer of the right kind that is not read
        // or written by that pass.
        let distortion = maps.distortion.unwrap_or(maps.alpha);
        let grad_distortion = grads.distortion.unwrap_or(&scratch.grad_depth_normal);
        let bindings = SurfaceLossBindings {
            normal: maps.normal,
            depth_normal: &scratch.depth_normal,
            alpha: maps.alpha,
            distortion,
            grad_normal: grads.normal,
            grad_depth_normal: &scratch.grad_depth_normal,
            grad_distortion,
            partials: &scratch.partials,
        };
        rec.dispatch(&self.loss, &bindings, push, loss_groups)?;
        if depth_grad_on {
            self.dispatch_backward(rec, &params, maps.depth, &scratch.grad_depth_normal, grads.depth, scratch)?;
            rec.no_barrier_next(); // the reduction reads only the partials, from passes before
        }
        // The grid may round up past the group count; extra groups wrote nothing: not reduced.
        let reduce = ReducePush { params, num_partials: loss_groups_n };
        let bindings = SurfaceReduceBindings { partials: &scratch.partials, loss_out };
        rec.dispatch(&self.reduce, &bindings, bytemuck::bytes_of(&reduce), [1, 1, 1])
    }

    /// Uploads the maps, computes on the GPU with every output and scratch buffer poisoned
    /// (NaN) first, returns the losses, the normal from depth and the gradients.
    pub fn run(
        &self,
        ctx: &Arc<Context>,
        maps: &SurfaceHostMaps,
        width: u32,
        height: u32,
        intrinsics: &SurfaceIntrinsics,
        weights: &SurfaceWeights,
    ) -> Result<SurfaceLossOutput> {
        let n = width as usize * height as usize;
        let sizes = [maps.depth.len(), maps.normal.len(), maps.alpha.len(), maps.distortion.len()];
        if sizes != [n, 3 * n, n, n] {
            return Err(Error::InvalidArgument(format!(
                "surface loss of {width}×{height} needs depth, normal, alpha, distortion of {:?} values; got {sizes:?}",
                [n, 3 * n, n, n]
            )));
        }
        let upload = |name: &str, data: &[f32]| -> Result<Buffer> {
            if data.is_empty() {
                Buffer::with_len::<f32>(ctx, name, 1)
            } else {
                Buffer::from_slice(ctx, name, data)
            }
        };
        let depth = upload("surface depth", maps.depth)?;
        let normal = upload("surface normal", maps.normal)?;
        let alpha = upload("surface alpha", maps.alpha)?;
        let distortion = upload("surface distortion", maps.distortion)?;
        let grad_depth = Buffer::with_len::<f32>(ctx, "surface grad_depth", n.max(1))?;
        let grad_normal = Buffer::with_len::<f32>(ctx, "surface grad_normal", 3 * n.max(1))?;
        let grad_distortion = Buffer::with_len::<f32>(ctx, "surface grad_distortion", n.max(1))?;
        let out = Buffer::with_len::<f32>(ctx, "surface loss out", 3)?;
        let scratch = self.scratch(ctx, width, height)?;
        let mut rec = Recorder::new(ctx)?;
        for b in [&grad_depth, &grad_normal, &grad_distortion, &out] {
            rec.fill(b, NAN_BITS, None)?;
            rec.no_barrier_next();
        }
        scratch.poison(&mut rec)?;
        let surface_maps = SurfaceMaps { depth: &depth, normal: &normal, alpha: &alpha, distortion: Some(&distortion) };
        let grads = SurfaceGrads { depth: &grad_depth, normal: &grad_normal, distortion: Some(&grad_distortion) };
        self.record(&mut rec, &surface_maps, width, height, intrinsics, weights, &grads, &out, &scratch)?;
        rec.submit_and_wait()?;
        let o = out.download::<f32>(3)?;
        Ok(SurfaceLossOutput {
            loss: [o[0], o[1], o[2]],
            depth_normal: scratch.depth_normal.download(3 * n)?,
            grad_depth: grad_depth.download(n)?,
            grad_normal: grad_normal.download(3 * n)?,
            grad_distortion: grad_distortion.download(n)?,
        })
    }
}

impl SurfaceWeights {
    /// Both terms off.
    pub fn zero() -> Self {
        Self { normal: 0.0, distortion: 0.0, depth_gradient: false }
    }
}
