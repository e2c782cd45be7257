//! Default meshing parameters from the cameras and the rendered depth, as 2DGS's `render.py`
//! (bounded TSDF fusion): the scene centre is the point nearest to every camera's optical axis,
//! its radius the smallest camera distance from it; `depth_trunc = 2 × radius`,
//! `voxel_size = depth_trunc / 1024`, `sdf_trunc = 5 × voxel_size`. The volume is the box of the
//! fused surface points (see [`surface_bounds`]) padded by the truncation, and the voxel size is
//! coarsened until the grid fits `max_voxels`.

use glam::Vec3;

use super::{DepthFrame, TsdfParams, VoxelGrid};
use crate::camera::Camera;
use crate::error::{Error, Result};

/// The least-squares point nearest to every camera's optical axis (2DGS's `focus_point_fn`),
/// or `None` when the axes do not pin one down (fewer than two cameras, parallel axes).
pub fn focus_point(cameras: &[Camera]) -> Option<[f64; 3]> {
    let mut a = [[0f64; 3]; 3];
    let mut b = [0f64; 3];
    for cam in cameras {
        let c2w = cam.world_to_camera.inverse();
        let (d, o) = (c2w.z_axis.truncate().to_array().map(f64::from), c2w.w_axis.truncate().to_array().map(f64::from));
        let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        if len.is_nan() || len <= 0.0 {
            continue;
        }
        let d = d.map(|v| v / len);
        for r in 0..3 {
            for c in 0..3 {
                let m = f64::from(u8::from(r == c)) - d[r] * d[c];
                a[r][c] += m;
                b[r] += m * o[c];
            }
        }
    }
    solve3(a, b).filter(|p| p.iter().all(|v| v.is_finite()))
}

/// Cramer's rule; `None` for a (nearly) singular matrix.
fn solve3(a: [[f64; 3]; 3], b: [f64; 3]) -> Option<[f64; 3]> {
    let det = |m: [[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(a);
    let scale = a.iter().flatten().map(|v| v.abs()).fold(0.0, f64::max).powi(3);
    if d.is_nan() || d.abs() <= 1e-6 * scale {
        return None;
    }
    Some(std::array::from_fn(|col| {
        let mut m = a;
        for r in 0..3 {
            m[r][col] = b[r];
        }
        det(m) / d
    }))
}

/// 2DGS's default depth truncation: twice the smallest distance of a camera from the
/// [`focus_point`]. `None` if there is no focus point or the distance is 0.
pub fn default_depth_trunc(cameras: &[Camera]) -> Option<f64> {
    let f = focus_point(cameras)?;
    let radius = cameras
        .iter()
        .map(|c| {
            let p = c.position().to_array().map(f64::from);
            ((p[0] - f[0]).powi(2) + (p[1] - f[1]).powi(2) + (p[2] - f[2]).powi(2)).sqrt()
        })
        .fold(f64::INFINITY, f64::min);
    (radius.is_finite() && radius > 0.0).then_some(2.0 * radius)
}

/// Whether pixel `p` of `frame` would be fused (the integration's own test).
pub fn pixel_is_fused(frame: &DepthFrame, params: &TsdfParams, p: usize) -> bool {
    let d = frame.depth[p];
    d > 0.0
        && d <= params.depth_trunc
        && frame.alpha[p] >= params.min_alpha
        && frame.rgb[3 * p..3 * p + 3].iter().all(|c| c.is_finite())
}

/// Collects world points of fused pixels of `frame` (every `stride`-th pixel in x and y).
pub fn surface_points(frame: &DepthFrame, params: &TsdfParams, stride: usize, out: &mut Vec<[f64; 3]>) {
    let cam = &frame.camera;
    let c2w = cam.world_to_camera.inverse();
    let stride = stride.max(1);
    for y in (0..cam.height as usize).step_by(stride) {
        for x in (0..cam.width as usize).step_by(stride) {
            let p = y * cam.width as usize + x;
            if !pixel_is_fused(frame, params, p) {
                continue;
            }
            let d = frame.depth[p];
            let pc = Vec3::new((x as f32 + 0.5 - cam.cx) / cam.fx * d, (y as f32 + 0.5 - cam.cy) / cam.fy * d, d);
            let w = c2w.transform_point3(pc);
            if w.is_finite() {
                out.push(w.to_array().map(f64::from));
            }
        }
    }
}

/// A robust box of surface points: per axis the 0.1% and 99.9% quantiles (the full range
/// below 1000 points), so a few floaters do not blow up the volume. `None` without points.
pub fn surface_bounds(points: &[[f64; 3]]) -> Option<([f64; 3], [f64; 3])> {
    if points.is_empty() {
        return None;
    }
    let mut lo = [0f64; 3];
    let mut hi = [0f64; 3];
    for a in 0..3 {
        let mut v: Vec<f64> = points.iter().map(|p| p[a]).collect();
        v.sort_by(f64::total_cmp);
        let q = if v.len() < 1000 { 0 } else { v.len() / 1000 };
        lo[a] = v[q];
        hi[a] = v[v.len() - 1 - q];
    }
    Some((lo, hi))
}

/// What the caller fixed (None = default).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GridRequest {
    pub voxel_size: Option<f64>,
    pub sdf_trunc: Option<f64>,
    pub max_voxels: u64,
}

/// The grid over the surface box `[lo, hi]`: voxel size as requested or `depth_trunc / 1024`,
/// sdf_trunc as requested or 5 voxels, the box padded by sdf_trunc + 1 voxel. A default voxel
/// size is coarsened (noted in the returned strings) until the grid has at most `max_voxels`;
/// a requested one that does not fit is an error.
pub fn plan_grid(
    lo: [f64; 3],
    hi: [f64; 3],
    depth_trunc: f64,
    request: &GridRequest,
) -> Result<(VoxelGrid, f64, Vec<String>)> {
    let mut notes = Vec::new();
    let mut voxel = request.voxel_size.unwrap_or(depth_trunc / 1024.0);
    if !(voxel.is_finite() && voxel > 0.0) {
        return Err(Error::InvalidArgument(format!("voxel size {voxel} must be positive")));
    }
    for _ in 0..64 {
        let sdf_trunc = request.sdf_trunc.unwrap_or(5.0 * voxel);
        let pad = sdf_trunc + voxel;
        let grid = VoxelGrid::covering(lo.map(|v| v - pad), hi.map(|v| v + pad), voxel);
        let count = match &grid {
            Ok(g) => g.voxel_count(),
            Err(_) => u64::MAX,
        };
        if count <= request.max_voxels {
            if count > super::DEFAULT_MAX_VOXELS {
                notes.push(format!(
                    "warning: the volume has {count} voxels, over the default bound of {} (--max-voxels): {} MiB of \
                     GPU memory, and about as much host memory again for the download",
                    super::DEFAULT_MAX_VOXELS,
                    (count * super::tsdf::BYTES_PER_VOXEL) >> 20
                ));
            }
            return Ok((grid?, sdf_trunc, notes));
        }
        if request.voxel_size.is_some() {
            let dims = grid.map(|g| format!("{:?}", g.dims)).unwrap_or_else(|_| "too many".into());
            return Err(Error::InvalidArgument(format!(
                "voxel size {voxel} over the surface box {lo:.3?}..{hi:.3?} needs a {dims} grid, over the \
                 limit of {} voxels ({} MiB of GPU memory); use a larger --voxel-size or raise --max-voxels",
                request.max_voxels,
                (request.max_voxels * super::tsdf::BYTES_PER_VOXEL) >> 20
            )));
        }
        let coarser = voxel * ((count as f64 / request.max_voxels as f64).cbrt() * 1.01).max(1.01);
        if notes.is_empty() {
            notes.push(format!(
                "the default voxel size {voxel:.5} (depth_trunc / 1024) needs {count} voxels, over the limit of {}; \
                 coarsening",
                request.max_voxels
            ));
        }
        voxel = coarser;
    }
    Err(Error::InvalidArgument(format!("could not fit the volume into {} voxels", request.max_voxels)))
}
