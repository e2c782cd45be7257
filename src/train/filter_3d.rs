//! Mip-Splatting's 3D smoothing filter (Yu et al. 2024, `compute_3D_filter` in
//! autonomousvision/mip-splatting): per Gaussian the finest sampling interval any training
//! camera gives it, as the standard deviation of an isotropic Gaussian the Gaussian is convolved
//! with (`AttributeSpec::filter_3d`, PLY `filter_3D`), so no Gaussian can shrink below what the
//! training views resolve. The renderer applies it (`glsl/render/project.comp`): scales
//! `sqrt(s² + f²)`, opacity times `Π s / sqrt(s² + f²)`.
//!
//! Semantics (the reference's): for every training camera, a centre counts when it is in front
//! (camera z > 0.2) and projects within 15% of the image beyond its borders; its distance is the
//! smallest such z over the cameras; a centre no camera sees gets the largest distance of those
//! seen; `f = distance / focal · sqrt(0.2)` with `focal` the largest `fx` of the cameras. Where
//! the reference projects about the image centre, this uses the camera's principal point (the
//! same for centred cameras). If no centre is seen at all every filter is 0 (the reference would
//! fail); a non-finite centre gets 0. Other camera models: a centre counts where the camera's
//! own projection puts it (`Camera::project_f64`); a fisheye's distance is z, as a pinhole's
//! (its sampling interval at the image centre); an orthographic camera samples every 1/fx
//! whatever the depth, so its distance is `focal / fx`.

use crate::camera::{Camera, CameraModel};

/// The filter's variance in pixels² (Mip-Splatting's `0.2`: `f = d / focal · sqrt(0.2)`).
pub const FILTER_VARIANCE_PX: f64 = 0.2;
/// Mip-Splatting's near bound for a camera to count (`z > 0.2`).
pub const FILTER_NEAR: f64 = 0.2;
/// How far beyond the image a projected centre may fall and still count (15% per side).
pub const FILTER_SCREEN_MARGIN: f64 = 0.15;

/// A camera in f64: world-to-camera rows, the camera, (width, height).
type View<'a> = ([[f64; 4]; 3], &'a Camera, [f64; 2]);

/// The 3D filter of every centre in `means` from `cameras` (see the module docs), in f64,
/// rounded to f32.
pub fn compute_filter_3d(means: &[[f32; 3]], cameras: &[Camera]) -> Vec<f32> {
    let focal = cameras.iter().map(|c| f64::from(c.fx)).fold(0.0f64, f64::max);
    let views: Vec<View> = cameras
        .iter()
        .map(|c| {
            let m = c.world_to_camera.as_dmat4();
            let rows = [0, 1, 2].map(|r| [0, 1, 2, 3].map(|k| m.col(k)[r]));
            (rows, c, [f64::from(c.width), f64::from(c.height)])
        })
        .collect();
    let distance: Vec<Option<f64>> = means
        .iter()
        .map(|m| {
            let p = m.map(f64::from);
            if !p.iter().all(|v| v.is_finite()) {
                return None;
            }
            let mut best: Option<f64> = None;
            for (rows, camera, [w, h]) in &views {
                let cam = rows.map(|r| r[0] * p[0] + r[1] * p[1] + r[2] * p[2] + r[3]);
                let z = cam[2];
                if z.is_nan() || z <= FILTER_NEAR {
                    continue;
                }
                let Some([x, y]) = Camera { near: FILTER_NEAR as f32, ..**camera }.project_f64(cam) else { continue };
                let z = match camera.model {
                    CameraModel::Orthographic => focal / f64::from(camera.fx),
                    _ => z,
                };
                let inside =
                    |v: f64, size: f64| v >= -FILTER_SCREEN_MARGIN * size && v <= (1.0 + FILTER_SCREEN_MARGIN) * size;
                if inside(x, *w) && inside(y, *h) {
                    best = Some(best.map_or(z, |b: f64| b.min(z)));
                }
            }
            best
        })
        .collect();
    let Some(farthest) = distance.iter().flatten().copied().reduce(f64::max) else {
        return vec![0.0; means.len()];
    };
    if focal.is_nan() || focal <= 0.0 {
        return vec![0.0; means.len()];
    }
    let scale = FILTER_VARIANCE_PX.sqrt() / focal;
    means
        .iter()
        .zip(&distance)
        .map(|(m, d)| {
            if !m.iter().all(|v| v.is_finite()) {
                return 0.0;
            }
            (d.unwrap_or(farthest) * scale) as f32
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::{Mat4, Vec3};

    #[test]
    fn nearest_seeing_camera_decides() {
        // Two cameras on the z axis looking at the origin, 2 and 5 units away, fx 100 and 200.
        let near = Camera::look_at(64, 48, 100.0, 100.0, Vec3::new(0.0, 0.0, -2.0), Vec3::ZERO, Vec3::NEG_Y);
        let far = Camera::look_at(64, 48, 200.0, 200.0, Vec3::new(0.0, 0.0, -5.0), Vec3::ZERO, Vec3::NEG_Y);
        let means = [
            [0.0, 0.0, 0.0],  // seen by both: distance 2
            [0.0, 0.0, -3.0], // behind the near camera, 2 in front of the far one
            [50.0, 0.0, 0.0], // seen by neither: the largest distance seen (2 here)
            [f32::NAN, 0.0, 0.0],
        ];
        let f = compute_filter_3d(&means, &[near, far]);
        let unit = FILTER_VARIANCE_PX.sqrt() / 200.0;
        assert!((f64::from(f[0]) - 2.0 * unit).abs() < 1e-7, "{f:?}");
        assert!((f64::from(f[1]) - 2.0 * unit).abs() < 1e-7, "{f:?}");
        assert!((f64::from(f[2]) - 2.0 * unit).abs() < 1e-7, "{f:?}");
        assert_eq!(f[3], 0.0);
        // Off screen by more than 15% of the width is not seen.
        let edge = compute_filter_3d(&[[0.0, 0.0, 0.0], [1.3, 0.0, 0.0]], &[near]);
        assert_eq!(edge[0], edge[1], "unseen centres take the largest seen distance");
        assert!(compute_filter_3d(&[[0.0, 0.0, 0.0]], &[]).iter().all(|&v| v == 0.0));
        let behind = Camera::new(8, 8, 10.0, 10.0, Mat4::from_translation(Vec3::new(0.0, 0.0, -10.0)));
        assert_eq!(compute_filter_3d(&[[0.0, 0.0, 0.0]], &[behind]), vec![0.0]);
    }
}
