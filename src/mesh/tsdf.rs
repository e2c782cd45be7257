//! `TsdfVolume`: a dense TSDF volume on the GPU, fused one [`DepthFrame`] at a time by
//! glsl/mesh/tsdf_integrate.comp and downloaded as a [`TsdfGrid`] for marching cubes.
//!
//! Layout: per voxel a `vec2` (normalised TSDF, weight) and 3 floats of colour, 20 bytes. The
//! volume is split into chunks of whole z slices so that every buffer stays within the device's
//! maxStorageBufferRange (128 MiB on lavapipe: 11.1M voxels per colour buffer); each frame is
//! one dispatch per chunk. The total is bounded by the caller (`mesh::MeshOptions::max_voxels`).

use std::sync::Arc;

use super::{DepthFrame, TsdfGrid, TsdfParams, VoxelGrid};
use crate::error::{Error, Result};
use crate::kernels::groups_1d;
use crate::shaders::{self, spec};
use crate::vk::{Buffer, Context, Memory, Pass, Recorder};

const WANTED_WG: u32 = 64;
/// Bytes per voxel on the GPU: tsdf + weight (8) and colour (12).
pub const BYTES_PER_VOXEL: u64 = 20;
/// The largest per-voxel array is the colour (12 bytes).
const LARGEST_ELEMENT: u64 = 12;

crate::gpu_struct! {
    /// `glsl/mesh/tsdf_integrate.comp`'s `View` block, std430 (the unit test below holds it
    /// against the SPIR-V).
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    struct ViewParams as "View" {
        rows: [[f32; 4]; 3],
        intrinsics: [f32; 4],
        size: [u32; 2],
        depth_trunc: f32,
        sdf_trunc: f32,
        min_alpha: f32,
        pad0: f32,
        pad1: f32,
        pad2: f32,
    }
}

crate::bindings! {
    /// glsl/mesh/tsdf_integrate.comp.
    struct TsdfBindings {
        view: "View",
        depth: "Depth",
        rgb: "Rgb",
        alpha: "Alpha",
        tsdf_weight: "TsdfWeight",
        color: "Color",
    }
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Push {
    nx: u32,
    ny: u32,
    z0: u32,
    n: u32,
    per_invocation: u32,
}

struct Chunk {
    z0: u32,
    voxels: u32,
    tsdf_weight: Buffer,
    color: Buffer,
}

/// The frame images: one host-visible staging buffer (depth, rgb, alpha back to back) copied
/// into device buffers at the start of each integration; regrown when a larger frame comes.
struct FrameBuffers {
    pixels: usize,
    staging: Buffer,
    depth: Buffer,
    rgb: Buffer,
    alpha: Buffer,
}

impl FrameBuffers {
    fn new(ctx: &Arc<Context>, pixels: usize) -> Result<Self> {
        let bytes = |values: usize| (values * 4) as u64;
        Ok(Self {
            pixels,
            staging: Buffer::new(ctx, "tsdf frame staging", bytes(5 * pixels), Memory::Upload)?,
            depth: Buffer::new(ctx, "tsdf depth", bytes(pixels), Memory::Device)?,
            rgb: Buffer::new(ctx, "tsdf rgb", bytes(3 * pixels), Memory::Device)?,
            alpha: Buffer::new(ctx, "tsdf alpha", bytes(pixels), Memory::Device)?,
        })
    }
}

pub struct TsdfVolume {
    ctx: Arc<Context>,
    pipeline: Pass<TsdfBindings<'static>>,
    wg: u32,
    per_invocation: u32,
    grid: VoxelGrid,
    params: TsdfParams,
    chunks: Vec<Chunk>,
    view: Buffer,
    frame: Option<FrameBuffers>,
    frames_fused: u32,
}

impl TsdfVolume {
    /// An empty volume (weights 0) on `grid`, chunked by the device's storage-buffer range.
    pub fn new(ctx: &Arc<Context>, grid: VoxelGrid, params: TsdfParams) -> Result<Self> {
        let max = u64::from(ctx.info().max_storage_buffer_range) / LARGEST_ELEMENT;
        Self::with_max_chunk_voxels(ctx, grid, params, max)
    }

    /// As [`new`](Self::new) with at most `max_chunk_voxels` voxels per chunk (tests use small
    /// chunks to exercise the splitting).
    pub fn with_max_chunk_voxels(
        ctx: &Arc<Context>,
        grid: VoxelGrid,
        params: TsdfParams,
        max_chunk_voxels: u64,
    ) -> Result<Self> {
        params.validate()?;
        let [nx, ny, nz] = grid.dims;
        if grid.voxel_count() == 0 || !(grid.voxel_size.is_finite() && grid.voxel_size > 0.0) {
            return Err(Error::InvalidArgument(format!(
                "TSDF grid {nx}x{ny}x{nz} at voxel size {} is empty",
                grid.voxel_size
            )));
        }
        let storage_max = u64::from(ctx.info().max_storage_buffer_range) / LARGEST_ELEMENT;
        let per_chunk = max_chunk_voxels.min(storage_max).min(u64::from(u32::MAX));
        let slice = u64::from(nx) * u64::from(ny);
        let slices = per_chunk / slice;
        if slices == 0 {
            return Err(Error::InvalidArgument(format!(
                "TSDF grid slice of {nx}x{ny} voxels does not fit one chunk of {per_chunk} voxels \
                 (the device's storage-buffer range); use a coarser voxel size"
            )));
        }
        let wg = ctx.info().workgroup_size(WANTED_WG);
        // Voxels per invocation: the profile's `tsdf_voxels` (see glsl/mesh/tsdf_integrate.comp).
        let per_invocation = ctx.profile().tsdf_voxels.max(1);
        let pipeline = Pass::new(ctx, shaders::TSDF_INTEGRATE, &[(spec::WORKGROUP, wg)])?;
        let mut chunks = Vec::new();
        let mut z0 = 0u32;
        while z0 < nz {
            let count = (slices as u32).min(nz - z0);
            let voxels = (slice * u64::from(count)) as u32;
            let tsdf_weight = Buffer::with_len::<[f32; 2]>(ctx, "tsdf_weight", voxels as usize)?;
            let color = Buffer::with_len::<[f32; 3]>(ctx, "tsdf_color", voxels as usize)?;
            chunks.push(Chunk { z0, voxels, tsdf_weight, color });
            z0 += count;
        }
        let view = Buffer::new(ctx, "tsdf view", std::mem::size_of::<ViewParams>() as u64, Memory::Upload)?;
        let mut volume = Self {
            ctx: ctx.clone(),
            pipeline,
            wg,
            per_invocation,
            grid,
            params,
            chunks,
            view,
            frame: None,
            frames_fused: 0,
        };
        volume.reset()?;
        Ok(volume)
    }

    pub fn grid(&self) -> &VoxelGrid {
        &self.grid
    }
    pub fn params(&self) -> &TsdfParams {
        &self.params
    }
    pub fn chunk_count(&self) -> usize {
        self.chunks.len()
    }
    /// Frames fused since the last reset.
    pub fn frames_fused(&self) -> u32 {
        self.frames_fused
    }

    /// Empties the volume (every TSDF, weight and colour 0).
    pub fn reset(&mut self) -> Result<()> {
        self.fill(0)?;
        self.frames_fused = 0;
        Ok(())
    }

    /// Testing aid: fills every voxel with NaN bits, so a reset or integration that misses
    /// voxels shows.
    pub fn poison(&mut self) -> Result<()> {
        self.fill(0x7FC0_0000)
    }

    fn fill(&self, value: u32) -> Result<()> {
        let mut rec = Recorder::new(&self.ctx)?;
        for c in &self.chunks {
            rec.fill(&c.tsdf_weight, value, None)?;
            rec.fill(&c.color, value, None)?;
        }
        rec.submit_and_wait()?;
        Ok(())
    }

    /// Fuses `frame` into the volume (one dispatch per chunk, one submission).
    pub fn integrate(&mut self, frame: &DepthFrame) -> Result<()> {
        frame.validate()?;
        let cam = &frame.camera;
        let n = frame.pixels();
        if self.frame.as_ref().is_none_or(|f| f.pixels < n) {
            self.frame = Some(FrameBuffers::new(&self.ctx, n)?);
        }
        let fb = self.frame.as_mut().expect("frame buffers allocated above");
        let staging = fb.staging.mapped_mut()?;
        staging[..4 * n].copy_from_slice(bytemuck::cast_slice(&frame.depth));
        staging[4 * n..16 * n].copy_from_slice(bytemuck::cast_slice(&frame.rgb));
        staging[16 * n..20 * n].copy_from_slice(bytemuck::cast_slice(&frame.alpha));
        let params = view_params(&self.grid, &self.params, cam);
        self.view.mapped_mut()?.copy_from_slice(bytemuck::bytes_of(&params));
        let fb = self.frame.as_ref().expect("frame buffers allocated above");
        let mut rec = Recorder::new(&self.ctx)?;
        let n = n as u64;
        rec.copy_region(&fb.staging, 0, &fb.depth, 0, 4 * n)?;
        rec.no_barrier_next();
        rec.copy_region(&fb.staging, 4 * n, &fb.rgb, 0, 12 * n)?;
        rec.no_barrier_next();
        rec.copy_region(&fb.staging, 16 * n, &fb.alpha, 0, 4 * n)?;
        for (i, c) in self.chunks.iter().enumerate() {
            let (nx, ny, per_invocation) = (self.grid.dims[0], self.grid.dims[1], self.per_invocation);
            let push = Push { nx, ny, z0: c.z0, n: c.voxels, per_invocation };
            let block = u64::from(self.wg) * u64::from(per_invocation);
            let groups = groups_1d(self.ctx.info(), u64::from(c.voxels).div_ceil(block))?;
            // After the copies one barrier; the chunks are disjoint and need none between them.
            if i > 0 {
                rec.no_barrier_next();
            }
            let bindings = TsdfBindings {
                view: &self.view,
                depth: &fb.depth,
                rgb: &fb.rgb,
                alpha: &fb.alpha,
                tsdf_weight: &c.tsdf_weight,
                color: &c.color,
            };
            rec.dispatch(&self.pipeline, &bindings, bytemuck::bytes_of(&push), groups)?;
        }
        rec.submit_and_wait()?;
        self.frames_fused += 1;
        Ok(())
    }

    /// Brings the volume back to the host.
    pub fn download(&self) -> Result<TsdfGrid> {
        let n = self.grid.voxel_count() as usize;
        let mut tsdf = Vec::with_capacity(n);
        let mut weight = Vec::with_capacity(n);
        let mut color = Vec::with_capacity(n);
        for c in &self.chunks {
            let tw: Vec<[f32; 2]> = c.tsdf_weight.download(c.voxels as usize)?;
            tsdf.extend(tw.iter().map(|v| v[0]));
            weight.extend(tw.iter().map(|v| v[1]));
            color.extend(c.color.download::<[f32; 3]>(c.voxels as usize)?);
        }
        if tsdf.len() != n {
            return Err(Error::InvalidArgument(format!("TSDF chunks hold {} voxels, the grid {n}", tsdf.len())));
        }
        Ok(TsdfGrid { grid: self.grid, tsdf, weight, color })
    }
}

/// The voxel-index → camera affine map (rows of `[voxel_size·R | R·origin + t]`, computed in
/// f64), intrinsics and thresholds of one view.
fn view_params(grid: &VoxelGrid, params: &TsdfParams, cam: &crate::camera::Camera) -> ViewParams {
    let m = cam.world_to_camera.to_cols_array().map(f64::from); // column-major
    let rows = std::array::from_fn(|r| {
        let rot = [m[r], m[4 + r], m[8 + r]];
        let offset = rot[0] * grid.origin[0] + rot[1] * grid.origin[1] + rot[2] * grid.origin[2] + m[12 + r];
        [
            (rot[0] * grid.voxel_size) as f32,
            (rot[1] * grid.voxel_size) as f32,
            (rot[2] * grid.voxel_size) as f32,
            offset as f32,
        ]
    });
    ViewParams {
        rows,
        intrinsics: [cam.fx, cam.fy, cam.cx, cam.cy],
        size: [cam.width, cam.height],
        depth_trunc: params.depth_trunc,
        sdf_trunc: params.sdf_trunc,
        min_alpha: params.min_alpha,
        pad0: 0.0,
        pad1: 0.0,
        pad2: 0.0,
    }
}

#[cfg(test)]
mod tests {
    /// The Rust `ViewParams` has the SPIR-V `View` block's members at the same offsets.
    #[test]
    fn view_params_match_the_spirv() {
        let spv = crate::shaders::TSDF_INTEGRATE;
        let checked = crate::vk::check_gpu_struct::<super::ViewParams>(spv.name, spv.spirv).unwrap();
        assert_eq!(checked, 1, "tsdf_integrate declares View once");
    }
}
