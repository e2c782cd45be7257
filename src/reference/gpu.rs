//! The GPU renderer's outputs as the reference's records, so the reference can blend exactly
//! what the GPU blends ([`gaussians_from_gpu`] for `rasterize`, [`surfels_from_gpu`] for
//! `rasterize_surfels`), and the check that the reference's default constants are the
//! renderer's.

use super::render2dgs::ProjectedSurfel;
use super::render3dgs::ProjectedGaussian;
use crate::render::GpuProjection;
use crate::scene::CullReason;

/// The record of GPU Gaussian `i` that is not visible.
fn culled<T>(p: &GpuProjection, i: usize, culled: impl Fn(CullReason) -> T) -> T {
    culled(p.cull_reason(i).unwrap_or(CullReason::NonFinite))
}

/// A 3DGS GPU projection as the reference's f64 records, in the GPU's depth order (`depth` is
/// [`GpuProjection::sort_depth`]). `cov2d` is recomputed as the inverse of the conic.
pub fn gaussians_from_gpu(p: &GpuProjection) -> Vec<ProjectedGaussian> {
    (0..p.len())
        .map(|i| {
            if !p.visible(i) {
                return culled(p, i, ProjectedGaussian::culled);
            }
            let [a, b, c] = p.conics[i].map(f64::from);
            let det = a * c - b * b;
            let r = p.tile_rects[i];
            ProjectedGaussian {
                visible: true,
                cull: None,
                depth: p.sort_depth(i),
                mean2d: p.means2d[i].map(f64::from),
                cov2d: [c / det, -b / det, a / det],
                conic: [a, b, c],
                radius: p.radii[i],
                tile_rect: ([r[0], r[1]], [r[2], r[3]]),
                tiles_touched: p.tiles_touched[i],
                color: p.colors[i].map(f64::from),
                clamped: [0, 1, 2].map(|ch| p.clamped[i] & (1 << ch) != 0),
                opacity: f64::from(p.opacities[i]),
            }
        })
        .collect()
}

/// A 2DGS GPU projection as the reference's f64 records (depth as [`gaussians_from_gpu`]). The
/// extent is not downloaded (0).
pub fn surfels_from_gpu(p: &GpuProjection) -> Vec<ProjectedSurfel> {
    (0..p.len())
        .map(|i| {
            if !p.visible(i) || p.transforms.len() <= i {
                return culled(p, i, ProjectedSurfel::culled);
            }
            let t = p.transforms[i].map(f64::from);
            let r = p.tile_rects[i];
            ProjectedSurfel {
                visible: true,
                cull: None,
                depth: p.sort_depth(i),
                mean2d: p.means2d[i].map(f64::from),
                transform: [[t[0], t[1], t[2]], [t[3], t[4], t[5]], [t[6], t[7], t[8]]],
                orthographic: p.camera_model == crate::camera::CameraModel::Orthographic,
                normal: p.normals[i].map(f64::from),
                extent: [0.0; 2],
                radius: p.radii[i],
                tile_rect: ([r[0], r[1]], [r[2], r[3]]),
                tiles_touched: p.tiles_touched[i],
                color: p.colors[i].map(f64::from),
                clamped: [0, 1, 2].map(|ch| p.clamped[i] & (1 << ch) != 0),
                opacity: f64::from(p.opacities[i]),
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use crate::reference::ReferenceOptions;

    /// The reference's defaults are the constants the GPU frame parameters carry.
    #[test]
    fn reference_defaults_are_the_renderers_constants() {
        let options = ReferenceOptions::default();
        assert_eq!(options.low_pass, crate::render::LOW_PASS);
        assert_eq!(options.frustum_guard, crate::render::FRUSTUM_GUARD);
        assert_eq!(options.tile_size, crate::render::TILE_SIZE);
    }
}
