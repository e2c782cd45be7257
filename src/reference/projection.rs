//! What both reference splat kinds' projections share: the camera in f64 ([`View`]), the
//! finite-and-in-f32-range checks that cull a splat as non-finite, the input checks, the near
//! cull, the tile footprint (Inria's `getRect`), the SH colour in the view direction, and the
//! loop that projects a whole scene. Each kind's own projection is in [`super::render3dgs`]
//! (EWA covariance) and [`super::render2dgs`] (ray-splat transform).

use super::raster::{tile_grid, TileRect};
use super::render3dgs::ReferenceOptions;
use super::sh::{color_from_sh, eval_sh, num_coeffs, MAX_SH_DEGREE};
use crate::camera::{fisheye_angles, Camera, CameraModel};
use crate::error::{Error, Result};
use crate::scene::{CullReason, GaussianScene};

/// Validates `scene`, `camera` and `options`, then projects every splat with `one(i, view,
/// degree)` (`degree`: `active_sh_degree` lowered to the scene's), a culled splat becoming
/// `culled(reason)`.
pub fn project_scene<P>(
    scene: &GaussianScene,
    camera: &Camera,
    active_sh_degree: u32,
    options: &ReferenceOptions,
    culled: fn(CullReason) -> P,
    one: impl Fn(usize, &View, u32) -> std::result::Result<P, CullReason>,
) -> Result<Vec<P>> {
    scene.validate()?;
    validate_options(options)?;
    let view = View::new(camera)?;
    let degree = active_sh_degree.min(scene.sh_degree).min(MAX_SH_DEGREE);
    Ok((0..scene.len()).map(|i| one(i, &view, degree).unwrap_or_else(culled)).collect())
}

/// The inputs of splat `i` both kinds read, as f64, each checked (log-scales are each kind's:
/// a surfel ignores the third).
pub struct Inputs<'a> {
    pub mean: [f64; 3],
    pub quat: [f64; 4],
    pub opacity_logit: f64,
    /// The SH coefficients the active degree reads.
    pub sh: &'a [f32],
}

impl<'a> Inputs<'a> {
    /// Splat `i` of `scene` at SH degree `degree`, or [`CullReason::NonFinite`].
    pub fn of(scene: &'a GaussianScene, i: usize, degree: u32) -> std::result::Result<Self, CullReason> {
        let mean = check_all(scene.means[i].map(f64::from))?;
        let quat = check_all(scene.quats[i].map(f64::from))?;
        let opacity_logit = check(f64::from(scene.opacity_logits[i]))?;
        let sh = &scene.sh_of(i)[..3 * num_coeffs(degree)];
        for &coeff in sh {
            check(f64::from(coeff))?;
        }
        Ok(Self { mean, quat, opacity_logit, sh })
    }
}

/// The camera-space position `W·p` of a world point, culled at the near plane
/// (`z <= near`, [`CullReason::NearPlane`]).
pub fn camera_point(view: &View, mean: [f64; 3]) -> std::result::Result<[f64; 3], CullReason> {
    let p_view = check_all(view.to_camera(mean))?;
    if p_view[2] <= view.near {
        return Err(CullReason::NearPlane);
    }
    Ok(p_view)
}

/// The tile rectangle of a footprint of `radius` pixels around `mean2d` ([`tile_rect`]) and how
/// many tiles it touches (saturating at `u32::MAX`); culled as [`CullReason::OutsideImage`]
/// when none.
pub fn tile_footprint(
    mean2d: [f64; 2],
    radius: f64,
    view: &View,
    tile_size: u32,
) -> std::result::Result<(TileRect, u32), CullReason> {
    let grid = tile_grid(view.image[0], view.image[1], tile_size);
    let rect = tile_rect(mean2d, radius, grid, tile_size);
    let (lo, hi) = rect;
    let tiles_touched = u64::from(hi[0] - lo[0]) * u64::from(hi[1] - lo[1]);
    if tiles_touched == 0 {
        return Err(CullReason::OutsideImage);
    }
    Ok((rect, u32::try_from(tiles_touched).unwrap_or(u32::MAX)))
}

/// Colour from SH (degree `degree`) in the world-space direction from the camera centre to
/// `mean`, and which channels were clamped at 0.
pub fn view_colour(
    mean: [f64; 3],
    view: &View,
    degree: u32,
    sh: &[f32],
) -> std::result::Result<([f64; 3], [bool; 3]), CullReason> {
    let to_splat = [0, 1, 2].map(|k| mean[k] - view.centre[k]);
    let length = check(to_splat.iter().map(|v| v * v).sum::<f64>().sqrt())?;
    if length <= 0.0 {
        return Err(CullReason::NonFinite);
    }
    let dir = check_all(to_splat.map(|v| v / length))?;
    let raw = check_all(eval_sh(degree, sh, dir))?;
    Ok(color_from_sh(raw))
}

/// The camera in f64, with what the projection needs precomputed.
pub struct View {
    /// Upper-left 3×3 of world→camera, row-major.
    pub rotation: [[f64; 3]; 3],
    pub translation: [f64; 3],
    /// Camera centre in world space (from the inverse of the full matrix, like
    /// `Camera::position`).
    pub centre: [f64; 3],
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub near: f64,
    /// `(width / (2 fx), height / (2 fy))`, as `Camera::tan_half_fov` but in f64.
    pub tan_half_fov: [f64; 2],
    /// Image size in pixels.
    pub image: [u32; 2],
    /// The camera's projection.
    pub model: CameraModel,
}

impl View {
    pub fn new(camera: &Camera) -> Result<Self> {
        let w = camera.world_to_camera.as_dmat4();
        let scalars = [camera.fx, camera.fy, camera.cx, camera.cy, camera.near];
        if !scalars.iter().all(|v| v.is_finite()) || camera.fx <= 0.0 || camera.fy <= 0.0 {
            return Err(Error::InvalidArgument(format!(
                "camera: fx {} fy {} cx {} cy {} near {} (finite, positive focal lengths expected)",
                camera.fx, camera.fy, camera.cx, camera.cy, camera.near
            )));
        }
        if !w.is_finite() {
            return Err(Error::InvalidArgument("camera: world_to_camera is not finite".into()));
        }
        if !camera.model.distortion().iter().all(|k| k.is_finite()) {
            return Err(Error::InvalidArgument(format!(
                "camera: fisheye coefficients {:?} are not finite",
                camera.model.distortion()
            )));
        }
        let rotation = [0, 1, 2].map(|r| [0, 1, 2].map(|c| w.col(c)[r]));
        let translation = [w.w_axis.x, w.w_axis.y, w.w_axis.z];
        let c = w.inverse().w_axis;
        let fx = f64::from(camera.fx);
        let fy = f64::from(camera.fy);
        Ok(Self {
            rotation,
            translation,
            centre: [c.x, c.y, c.z],
            fx,
            fy,
            cx: f64::from(camera.cx),
            cy: f64::from(camera.cy),
            near: f64::from(camera.near),
            tan_half_fov: [f64::from(camera.width) / (2.0 * fx), f64::from(camera.height) / (2.0 * fy)],
            image: [camera.width, camera.height],
            model: camera.model,
        })
    }

    /// The pixel position of camera-space point `p` (z > near) and the Jacobian of that map,
    /// ∂(u, v)/∂(x, y, z), for the orthographic and fisheye models (the pinhole's EWA Jacobian is
    /// [`super::render3dgs`]'s, with Inria's frustum clamp). A fisheye point where the
    /// distortion folds back (dθ_d/dθ ≤ 0) is [`CullReason::OutsideImage`].
    ///
    /// Fisheye, with r = |(x, y)|, ρ = |p|, θ = atan2(r, z), g = θ_d / r, D = θ_d'(θ) / ρ² and
    /// H = h(θ) / ρ³, h = (θ_d' sin θ cos θ − θ_d) / sin³ θ:
    /// `J = [[fx (g + x² H), fx x y H, −fx x D], [fy x y H, fy (g + y² H), −fy y D]]`.
    /// Below θ = 1e-4, h is its series 2k1 − 2/3 + (4k2 − k1 − 1/5) θ².
    pub fn model_jacobian(&self, p: [f64; 3]) -> std::result::Result<([f64; 2], [[f64; 3]; 2]), CullReason> {
        let [x, y, z] = p;
        let (fx, fy) = (self.fx, self.fy);
        let (uv, j) = match self.model {
            CameraModel::Pinhole => {
                let j = [[fx / z, 0.0, -fx * x / (z * z)], [0.0, fy / z, -fy * y / (z * z)]];
                ([fx * x / z + self.cx, fy * y / z + self.cy], j)
            }
            CameraModel::Orthographic => ([fx * x + self.cx, fy * y + self.cy], [[fx, 0.0, 0.0], [0.0, fy, 0.0]]),
            CameraModel::Fisheye { k } => {
                let rho2 = x * x + y * y + z * z;
                let rho = rho2.sqrt();
                let (theta, distorted, slope, g) = fisheye_angles(x, y, z, k).ok_or(CullReason::OutsideImage)?;
                let h = fisheye_h(theta, distorted, slope, k);
                let hh = h / (rho2 * rho);
                let dd = slope / rho2;
                let j = [
                    [fx * (g + x * x * hh), fx * x * y * hh, -fx * x * dd],
                    [fy * x * y * hh, fy * (g + y * y * hh), -fy * y * dd],
                ];
                ([fx * g * x + self.cx, fy * g * y + self.cy], j)
            }
        };
        Ok((check_all(uv)?, [check_all(j[0])?, check_all(j[1])?]))
    }

    /// `W·p` for a world point (the affine part only, as Inria's `transformPoint4x3`).
    pub fn to_camera(&self, p: [f64; 3]) -> [f64; 3] {
        let mut out = self.translation;
        for (r, value) in out.iter_mut().enumerate() {
            for (c, coord) in p.iter().enumerate() {
                *value += self.rotation[r][c] * coord;
            }
        }
        out
    }
}

/// h(θ) = (θ_d' sin θ cos θ − θ_d) / sin³ θ of [`View::model_jacobian`], by its series near 0.
fn fisheye_h(theta: f64, distorted: f64, slope: f64, k: [f32; 4]) -> f64 {
    let [k1, k2, ..] = k.map(f64::from);
    if theta < 1e-4 {
        return 2.0 * k1 - 2.0 / 3.0 + (4.0 * k2 - k1 - 0.2) * theta * theta;
    }
    let (s, c) = theta.sin_cos();
    (slope * s * c - distorted) / (s * s * s)
}

/// Tile size positive, low-pass and frustum guard finite.
pub fn validate_options(options: &ReferenceOptions) -> Result<()> {
    if options.tile_size == 0 {
        return Err(Error::InvalidArgument("reference: tile_size 0".into()));
    }
    if !options.low_pass.is_finite() || !options.frustum_guard.is_finite() {
        return Err(Error::InvalidArgument(format!(
            "reference: low_pass {} / frustum_guard {} must be finite",
            options.low_pass, options.frustum_guard
        )));
    }
    Ok(())
}

/// Finite and representable in f32 (see "What counts as non-finite" in [`super::render3dgs`]).
fn representable(x: f64) -> bool {
    x.is_finite() && x.abs() <= f64::from(f32::MAX)
}

/// `Ok(x)` if `x` is [`representable`], else the splat is culled as non-finite.
pub fn check(x: f64) -> std::result::Result<f64, CullReason> {
    if representable(x) {
        Ok(x)
    } else {
        Err(CullReason::NonFinite)
    }
}

/// [`check`] of every element.
pub fn check_all<const N: usize>(xs: [f64; N]) -> std::result::Result<[f64; N], CullReason> {
    for x in xs {
        check(x)?;
    }
    Ok(xs)
}

/// `1 / (1 + e^−x)`.
pub fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

/// Rotation matrix (row-major) of the quaternion `(w, x, y, z)` after normalisation.
pub fn rotation_from_quat(quat: [f64; 4]) -> Option<[[f64; 3]; 3]> {
    let norm = quat.iter().map(|v| v * v).sum::<f64>().sqrt();
    if !(norm > 0.0 && norm.is_finite()) {
        return None;
    }
    let [w, x, y, z] = quat.map(|v| v / norm);
    Some([
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
        [2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
        [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)],
    ])
}

/// Inria's `getRect` on its integer-centred coordinates (`mean2d − 0.5`): per axis
/// `min = clamp(trunc((m − r) / tile), 0, grid)`, `max = clamp(trunc((m + r + tile − 1) / tile),
/// 0, grid)`, truncating toward zero like a C `int` cast.
pub fn tile_rect(mean2d: [f64; 2], radius: f64, grid: [u32; 2], tile_size: u32) -> TileRect {
    let tile = f64::from(tile_size);
    let mut rect_min = [0u32; 2];
    let mut rect_max = [0u32; 2];
    for axis in 0..2 {
        let m = mean2d[axis] - 0.5;
        let limit = f64::from(grid[axis]);
        let lo = ((m - radius) / tile).trunc();
        let hi = ((m + radius + tile - 1.0) / tile).trunc();
        // Clamped in f64 first, so the cast is exact (a NaN would become 0).
        rect_min[axis] = lo.max(0.0).min(limit) as u32;
        rect_max[axis] = hi.max(0.0).min(limit) as u32;
    }
    (rect_min, rect_max)
}
