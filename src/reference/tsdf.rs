//! f64 TSDF integration, the reference `mesh::TsdfVolume` (glsl/mesh/tsdf_integrate.comp) is tested
//! against. One voxel and one view at a time:
//!
//! ```text
//! p = W2C · centre(i, j, k)                       camera space, z forward
//! skip if p.z ≤ 0; (u, v) = (fx·x/z + cx, fy·y/z + cy); pixel (⌊u⌋, ⌊v⌋), skip outside the image
//! skip unless 0 < depth ≤ depth_trunc, alpha ≥ min_alpha, colour finite
//! sdf = depth − p.z                               projective distance along the camera z (Open3D)
//! skip if sdf < −sdf_trunc; tsdf = min(sdf / sdf_trunc, 1)
//! W' = W + 1; tsdf ← (tsdf·W + tsdf_new) / W'; colour likewise; W ← W'
//! ```
//!
//! `knife_edge` marks the voxels where some view's decision sits within `margin` of its
//! threshold (a pixel border in u or v, z = 0, sdf = −sdf_trunc): there the f32 GPU pass may
//! take the other branch, so tests compare the others exactly and count these. The pixel margin
//! grows as 1/z below z = 1: f32 rounding of the camera-space point (~1e-7 of the coordinates)
//! moves u and v by about f·δ/z, a thousandth of a pixel a centimetre in front of the camera.

use crate::mesh::{DepthFrame, TsdfParams, VoxelGrid};

/// A fused volume in f64, in the grid's linear voxel order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ReferenceTsdf {
    pub tsdf: Vec<f64>,
    pub weight: Vec<f64>,
    pub color: Vec<[f64; 3]>,
    pub knife_edge: Vec<bool>,
}

/// Fuses `frames` in order into an empty volume on `grid`. `margin` is in pixels for u, v (at
/// z ≥ 1; `margin / z` nearer) and in world units for z and the signed distance.
pub fn integrate_tsdf(grid: &VoxelGrid, params: &TsdfParams, frames: &[DepthFrame], margin: f64) -> ReferenceTsdf {
    let n = grid.voxel_count() as usize;
    let mut out = ReferenceTsdf {
        tsdf: vec![0.0; n],
        weight: vec![0.0; n],
        color: vec![[0.0; 3]; n],
        knife_edge: vec![false; n],
    };
    let [nx, ny, nz] = grid.dims;
    let (sdf_trunc, depth_trunc, min_alpha) =
        (f64::from(params.sdf_trunc), f64::from(params.depth_trunc), f64::from(params.min_alpha));
    for frame in frames {
        let cam = &frame.camera;
        let m = cam.world_to_camera.to_cols_array().map(f64::from); // column-major
        let (w, h) = (f64::from(cam.width), f64::from(cam.height));
        let (fx, fy, cx, cy) = (f64::from(cam.fx), f64::from(cam.fy), f64::from(cam.cx), f64::from(cam.cy));
        for k in 0..nz {
            for j in 0..ny {
                for i in 0..nx {
                    let idx = ((k as usize * ny as usize) + j as usize) * nx as usize + i as usize;
                    let c = grid.centre(i, j, k);
                    let p: [f64; 3] =
                        std::array::from_fn(|r| m[r] * c[0] + m[4 + r] * c[1] + m[8 + r] * c[2] + m[12 + r]);
                    let edge = &mut out.knife_edge[idx];
                    *edge |= p[2].abs() <= margin;
                    if p[2] <= 0.0 {
                        continue;
                    }
                    let u = fx * p[0] / p[2] + cx;
                    let v = fy * p[1] / p[2] + cy;
                    if !(u >= 0.0 - margin && v >= 0.0 - margin && u < w + margin && v < h + margin) {
                        continue;
                    }
                    let pixel_margin = margin / p[2].min(1.0);
                    *edge |= (u - u.round()).abs() <= pixel_margin || (v - v.round()).abs() <= pixel_margin;
                    if !(u >= 0.0 && v >= 0.0 && u < w && v < h) {
                        continue;
                    }
                    let px = (u.floor() as usize).min(cam.width as usize - 1);
                    let py = (v.floor() as usize).min(cam.height as usize - 1);
                    let pix = py * cam.width as usize + px;
                    let d = f64::from(frame.depth[pix]);
                    let a = f64::from(frame.alpha[pix]);
                    let rgb = [0, 1, 2].map(|q| f64::from(frame.rgb[3 * pix + q]));
                    if !(d > 0.0 && d <= depth_trunc && a >= min_alpha && rgb.iter().all(|x| x.is_finite())) {
                        continue;
                    }
                    let sdf = d - p[2];
                    *edge |= (sdf + sdf_trunc).abs() <= margin;
                    if sdf < -sdf_trunc {
                        continue;
                    }
                    let t = (sdf / sdf_trunc).min(1.0);
                    let w0 = out.weight[idx];
                    let w1 = w0 + 1.0;
                    out.tsdf[idx] = (out.tsdf[idx] * w0 + t) / w1;
                    for (c, x) in out.color[idx].iter_mut().zip(rgb) {
                        *c = (*c * w0 + x) / w1;
                    }
                    out.weight[idx] = w1;
                }
            }
        }
    }
    out
}
