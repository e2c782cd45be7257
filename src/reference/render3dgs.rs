//! Forward 3DGS rendering on the CPU in f64: the oracle the GPU renderer is tested against.
//!
//! The semantics are those of Inria's `diff-gaussian-rasterization` (`preprocessCUDA`,
//! `computeCov2D`, `getRect`, `renderCUDA`), written out plainly and never optimised:
//!
//! 1. [`project`]: per Gaussian, camera-space position `p_view = W·p`, near cull
//!    (`p_view.z <= camera.near`), 3D covariance `Σ = R S Sᵀ Rᵀ`, EWA projection
//!    `cov2d = T Σ Tᵀ + 0.3·I` with `T = J·W₃ₓ₃` and the 1.3× frustum-guard clamp inside `J`,
//!    conic, 3σ radius, 16×16 tile rectangle, SH colour and sigmoid opacity.
//! 2. [`render`]: visible Gaussians sorted by depth (ties by index), one list per tile, and
//!    front-to-back alpha blending per pixel with Inria's thresholds and early stop (the
//!    machinery shared with surfels, [`super::raster`]; this module gives it the Gaussian's
//!    alpha at a pixel and keeps colour, depth and median depth).
//!
//! ## Coordinates
//! Pixel `(i, j)` has its centre at `(i + 0.5, j + 0.5)` (see [`crate::camera`]); a Gaussian's
//! `mean2d` is `(fx·x/z + cx, fy·y/z + cy)` in the same continuous coordinates. Inria's
//! pixel centres are integers, so `mean2d_inria = mean2d − 0.5`; the per-pixel offset
//! `d = mean2d − (i + 0.5, j + 0.5)` is identical in both conventions. The tile rectangle is
//! computed on Inria's coordinates, exactly as `getRect` does.
//!
//! ## What counts as non-finite
//! Inria does not guard against NaN or Inf; this reference culls such a Gaussian instead
//! ([`CullReason::NonFinite`]) so nothing non-finite reaches the blend. The inputs checked are
//! the Gaussian's mean, log-scales, quaternion, opacity logit and the SH coefficients the
//! active degree reads (unused higher coefficients may hold anything). Every intermediate
//! (camera-space position, scales, Σ, 2D covariance, determinant, conic, mean2d, eigenvalue,
//! radius, view direction, colour) must also be finite **and within f32 range**
//! (`|x| <= f32::MAX`), because the GPU computes them in f32, where such a value would be Inf.
//! A zero quaternion is non-finite (it cannot be normalised).

use super::raster::{self, pixel_centre, Composite, Splat, Step};
use super::sh::{color_from_sh, eval_sh, num_coeffs, MAX_SH_DEGREE};
use crate::camera::Camera;
use crate::error::{Error, Result};
pub use crate::scene::CullReason;
use crate::scene::GaussianScene;

/// The blend's thresholds and its tile binning, shared with surfels. The median depth is the
/// depth of the Gaussian after which transmittance drops below [`MEDIAN_TRANSMITTANCE`].
pub use super::raster::{
    depth_order, tile_grid, tile_lists, WalkEnd, ALPHA_MAX, ALPHA_MIN, MEDIAN_TRANSMITTANCE, TRANSMITTANCE_MIN,
};
/// Floor of the eigenvalue discriminant `mid² − det` (Inria: `max(0.1, ...)`).
pub const EIGEN_DISCRIMINANT_MIN: f64 = 0.1;
/// The radius covers this many standard deviations along the major axis.
pub const RADIUS_SIGMAS: f64 = 3.0;

/// Settings of the renderer that other variants may change. `Default` is Inria's 3DGS.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReferenceOptions {
    /// Added to both diagonal entries of the 2D covariance (low-pass filter), 0.3.
    pub low_pass: f64,
    /// The EWA Jacobian is evaluated at `x/z` clamped to `± frustum_guard · tan(fov_x / 2)`
    /// (likewise y), 1.3.
    pub frustum_guard: f64,
    /// Tile edge in pixels, 16.
    pub tile_size: u32,
}

impl Default for ReferenceOptions {
    fn default() -> Self {
        Self { low_pass: 0.3, frustum_guard: 1.3, tile_size: 16 }
    }
}

/// One Gaussian after projection. For a culled Gaussian (`visible == false`) every other
/// field is zero / `false` and `cull` says why.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ProjectedGaussian {
    pub visible: bool,
    pub cull: Option<CullReason>,
    /// Camera-space z (`p_view.z`), the sort key.
    pub depth: f64,
    /// Centre in pixels, our convention (pixel centres at `i + 0.5`).
    pub mean2d: [f64; 2],
    /// 2D covariance after the low-pass filter, `(a, b, c)` = `[[a, b], [b, c]]`.
    pub cov2d: [f64; 3],
    /// Inverse of `cov2d`, `(c/det, −b/det, a/det)`.
    pub conic: [f64; 3],
    /// `ceil(3·sqrt(λ_max))` in pixels (saturates at `u32::MAX`; the tile rectangle uses the
    /// unsaturated value).
    pub radius: u32,
    /// Tiles `[min, max)` per axis (x, y), clamped to the tile grid.
    pub tile_rect: ([u32; 2], [u32; 2]),
    /// `(max.x − min.x)·(max.y − min.y)`, > 0 for a visible Gaussian (saturates at `u32::MAX`).
    pub tiles_touched: u32,
    /// `max(SH + 0.5, 0)`.
    pub color: [f64; 3],
    /// Which colour channels were clamped at 0.
    pub clamped: [bool; 3],
    /// `sigmoid(opacity_logit)`.
    pub opacity: f64,
}

impl ProjectedGaussian {
    /// The record of a culled Gaussian.
    pub fn culled(reason: CullReason) -> Self {
        Self {
            visible: false,
            cull: Some(reason),
            depth: 0.0,
            mean2d: [0.0; 2],
            cov2d: [0.0; 3],
            conic: [0.0; 3],
            radius: 0,
            tile_rect: ([0; 2], [0; 2]),
            tiles_touched: 0,
            color: [0.0; 3],
            clamped: [false; 3],
            opacity: 0.0,
        }
    }
}

impl Splat for ProjectedGaussian {
    /// A Gaussian's alpha is all it has at a pixel.
    type Hit = ();

    fn visible(&self) -> bool {
        self.visible
    }

    fn depth(&self) -> f64 {
        self.depth
    }

    fn tile_rect(&self) -> ([u32; 2], [u32; 2]) {
        self.tile_rect
    }

    /// `o·exp(power)` with `power = −½ dᵀ conic d`, `d = mean2d − centre`; skipped where
    /// `power > 0` (Inria's guard). The near plane only culls at projection.
    fn hit(&self, centre: [f64; 2], _near: f64) -> Option<(f64, ())> {
        let dx = self.mean2d[0] - centre[0];
        let dy = self.mean2d[1] - centre[1];
        let [ca, cb, cc] = self.conic;
        let power = -0.5 * (ca * dx * dx + cc * dy * dy) - cb * dx * dy;
        if power > 0.0 {
            return None;
        }
        Some((self.opacity * power.exp(), ()))
    }
}

/// The rendered image and the per-pixel auxiliaries, row-major (`index = y·width + x`).
#[derive(Clone, Debug, PartialEq)]
pub struct ReferenceImage {
    pub width: u32,
    pub height: u32,
    /// `C + T_final · background`.
    pub rgb: Vec<[f64; 3]>,
    /// `1 − T_final`.
    pub alpha: Vec<f64>,
    /// Expected depth **normalised by the accumulated weight**: `Σ wᵢ zᵢ / Σ wᵢ` with
    /// `wᵢ = αᵢ Tᵢ` over the Gaussians that contributed, 0 where none did. (`Σ wᵢ = 1 − T_final`
    /// in exact arithmetic.)
    pub depth: Vec<f64>,
    /// Depth of the first Gaussian after whose contribution `T < 0.5`; 0 if `T` never drops
    /// below 0.5.
    pub median_depth: Vec<f64>,
    /// Inria's `n_contrib`: the number of tile-list entries processed up to and including the
    /// last one that contributed (skipped entries in between count; 0 if none contributed).
    pub n_contrib: Vec<u32>,
    /// Transmittance after the last contribution.
    pub final_t: Vec<f64>,
}

impl ReferenceImage {
    /// Row-major index of pixel `(x, y)`.
    pub fn index(&self, x: u32, y: u32) -> usize {
        y as usize * self.width as usize + x as usize
    }
}

/// Projects every Gaussian of `scene` with the default [`ReferenceOptions`]. `active_sh_degree`
/// above the scene's degree is lowered to it.
pub fn project(scene: &GaussianScene, camera: &Camera, active_sh_degree: u32) -> Result<Vec<ProjectedGaussian>> {
    project_with(scene, camera, active_sh_degree, &ReferenceOptions::default())
}

/// [`project`] with explicit options. Fails only on a malformed scene (array lengths, SH
/// degree), camera (non-finite or non-positive focal lengths, non-finite principal point,
/// near plane or matrix) or options (tile size 0); bad Gaussians are culled, not errors.
pub fn project_with(
    scene: &GaussianScene,
    camera: &Camera,
    active_sh_degree: u32,
    options: &ReferenceOptions,
) -> Result<Vec<ProjectedGaussian>> {
    scene.validate()?;
    validate_options(options)?;
    let view = View::new(camera)?;
    let degree = active_sh_degree.min(scene.sh_degree).min(MAX_SH_DEGREE);
    Ok((0..scene.len())
        .map(|i| project_one(scene, i, &view, degree, options).unwrap_or_else(ProjectedGaussian::culled))
        .collect())
}

/// Renders `scene` with the default [`ReferenceOptions`] over `background`.
pub fn render(
    scene: &GaussianScene,
    camera: &Camera,
    background: [f64; 3],
    active_sh_degree: u32,
) -> Result<ReferenceImage> {
    render_with(scene, camera, background, active_sh_degree, &ReferenceOptions::default())
}

/// [`render`] with explicit options.
pub fn render_with(
    scene: &GaussianScene,
    camera: &Camera,
    background: [f64; 3],
    active_sh_degree: u32,
    options: &ReferenceOptions,
) -> Result<ReferenceImage> {
    let projected = project_with(scene, camera, active_sh_degree, options)?;
    Ok(rasterize(&projected, camera.width, camera.height, background, options.tile_size))
}

/// Blends already projected Gaussians into a `width × height` image (the second half of
/// [`render`], usable on a GPU projection's output too). `tile_size` must be the one the
/// projection used.
pub fn rasterize(
    projected: &[ProjectedGaussian],
    width: u32,
    height: u32,
    background: [f64; 3],
    tile_size: u32,
) -> ReferenceImage {
    let pixels = width as usize * height as usize;
    let mut image = ReferenceImage {
        width,
        height,
        rgb: vec![[0.0; 3]; pixels],
        alpha: vec![0.0; pixels],
        depth: vec![0.0; pixels],
        median_depth: vec![0.0; pixels],
        n_contrib: vec![0; pixels],
        final_t: vec![1.0; pixels],
    };
    raster::for_each_pixel(projected, width, height, tile_size, |x, y, list| {
        let mut sums = Composite::default();
        let mut median_depth = 0.0;
        let end = walk_pixel(projected, list, x, y, |step| {
            let gaussian = &projected[step.splat];
            sums.add(&gaussian.color, gaussian.depth, step.weight);
            if step.transmittance >= MEDIAN_TRANSMITTANCE && step.next_transmittance < MEDIAN_TRANSMITTANCE {
                median_depth = gaussian.depth;
            }
        });
        let i = image.index(x, y);
        image.rgb[i] = sums.rgb(end.transmittance, background);
        image.alpha[i] = 1.0 - end.transmittance;
        image.depth[i] = sums.depth();
        image.median_depth[i] = median_depth;
        image.n_contrib[i] = end.n_contrib;
        image.final_t[i] = end.transmittance;
    });
    image
}

/// One Gaussian's contribution to one pixel in the front-to-back blend ([`walk_pixel`]);
/// `splat` is the Gaussian's index in the projection.
pub type BlendStep = Step<()>;

/// The per-pixel weight walk of the blend ([`raster::walk`]) at pixel `(x, y)`, shared by every
/// quantity the reference renders (colour, depth, median depth, feature channels): front to
/// back over `list` (Gaussian indices in depth order) with Inria's skip rules (power > 0,
/// α < 1/255) and early stop (before the Gaussian that would take T below 1e-4), calling
/// `visit` once per contributing Gaussian in blend order.
pub fn walk_pixel(
    projected: &[ProjectedGaussian],
    list: &[usize],
    x: u32,
    y: u32,
    visit: impl FnMut(&BlendStep),
) -> WalkEnd {
    // Gaussians were culled at the near plane when projected; a pixel has no near test.
    raster::walk(projected, list, pixel_centre(x, y), 0.0, visit)
}

/// The camera in f64, with what the projection needs precomputed.
pub(super) struct View {
    /// Upper-left 3×3 of world→camera, row-major.
    pub(super) rotation: [[f64; 3]; 3],
    pub(super) translation: [f64; 3],
    /// Camera centre in world space (from the inverse of the full matrix, like
    /// `Camera::position`).
    pub(super) centre: [f64; 3],
    pub(super) fx: f64,
    pub(super) fy: f64,
    pub(super) cx: f64,
    pub(super) cy: f64,
    pub(super) near: f64,
    /// `(width / (2 fx), height / (2 fy))`, as `Camera::tan_half_fov` but in f64.
    pub(super) tan_half_fov: [f64; 2],
    /// Image size in pixels.
    pub(super) image: [u32; 2],
}

impl View {
    pub(super) fn new(camera: &Camera) -> Result<Self> {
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
        })
    }

    /// `W·p` for a world point (the affine part only, as Inria's `transformPoint4x3`).
    pub(super) fn to_camera(&self, p: [f64; 3]) -> [f64; 3] {
        let mut out = self.translation;
        for (r, value) in out.iter_mut().enumerate() {
            for (c, coord) in p.iter().enumerate() {
                *value += self.rotation[r][c] * coord;
            }
        }
        out
    }
}

pub(super) fn validate_options(options: &ReferenceOptions) -> Result<()> {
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

/// Finite and representable in f32 (see the module docs).
fn representable(x: f64) -> bool {
    x.is_finite() && x.abs() <= f64::from(f32::MAX)
}

/// `Ok(x)` if `x` is [`representable`], else the Gaussian is culled as non-finite.
pub(super) fn check(x: f64) -> std::result::Result<f64, CullReason> {
    if representable(x) {
        Ok(x)
    } else {
        Err(CullReason::NonFinite)
    }
}

pub(super) fn check_all<const N: usize>(xs: [f64; N]) -> std::result::Result<[f64; N], CullReason> {
    for x in xs {
        check(x)?;
    }
    Ok(xs)
}

/// Projection of Gaussian `i`, or why it is culled.
fn project_one(
    scene: &GaussianScene,
    i: usize,
    view: &View,
    degree: u32,
    options: &ReferenceOptions,
) -> std::result::Result<ProjectedGaussian, CullReason> {
    // Inputs.
    let mean = scene.means[i].map(f64::from);
    let log_scale = scene.log_scales[i].map(f64::from);
    let quat = scene.quats[i].map(f64::from);
    let opacity_logit = f64::from(scene.opacity_logits[i]);
    let sh = &scene.sh_of(i)[..3 * num_coeffs(degree)];
    check_all(mean)?;
    check_all(log_scale)?;
    check_all(quat)?;
    check(opacity_logit)?;
    for &coeff in sh {
        check(f64::from(coeff))?;
    }

    // Camera space and near cull.
    let p_view = check_all(view.to_camera(mean))?;
    let [x, y, z] = p_view;
    if z <= view.near {
        return Err(CullReason::NearPlane);
    }

    // 3D and 2D covariance.
    let sigma = covariance_3d(log_scale, quat)?;
    let cov2d = project_covariance(&sigma, p_view, view, options)?;
    let [a, b, c] = cov2d;
    let det = check(a * c - b * b)?;
    if det <= 0.0 {
        return Err(CullReason::DegenerateCovariance);
    }
    let conic = check_all([c / det, -b / det, a / det])?;

    // Centre in pixels (unclamped x/z, y/z).
    let mean2d = check_all([view.fx * x / z + view.cx, view.fy * y / z + view.cy])?;

    // Radius from the larger eigenvalue, then the tile rectangle.
    let mid = check(0.5 * (a + c))?;
    let discriminant = check(mid * mid - det)?;
    let lambda_max = check(mid + discriminant.max(EIGEN_DISCRIMINANT_MIN).sqrt())?;
    let radius = check((RADIUS_SIGMAS * lambda_max.sqrt()).ceil())?;
    let grid = tile_grid(view.image[0], view.image[1], options.tile_size);
    let tile_rect = tile_rect(mean2d, radius, grid, options.tile_size);
    let (rect_min, rect_max) = tile_rect;
    let tiles_touched = u64::from(rect_max[0] - rect_min[0]) * u64::from(rect_max[1] - rect_min[1]);
    if tiles_touched == 0 {
        return Err(CullReason::OutsideImage);
    }

    // Colour from SH in the world-space view direction.
    let to_gaussian = [0, 1, 2].map(|k| mean[k] - view.centre[k]);
    let length = check(to_gaussian.iter().map(|v| v * v).sum::<f64>().sqrt())?;
    if length <= 0.0 {
        return Err(CullReason::NonFinite);
    }
    let dir = check_all(to_gaussian.map(|v| v / length))?;
    let raw = check_all(eval_sh(degree, sh, dir))?;
    let (color, clamped) = color_from_sh(raw);

    Ok(ProjectedGaussian {
        visible: true,
        cull: None,
        depth: z,
        mean2d,
        cov2d,
        conic,
        // `as` saturates, which is the documented behaviour for absurd radii.
        radius: radius as u32,
        tile_rect,
        tiles_touched: u32::try_from(tiles_touched).unwrap_or(u32::MAX),
        color,
        clamped,
        opacity: sigmoid(opacity_logit),
    })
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

/// World-space covariance `Σ = R S Sᵀ Rᵀ`, `S = diag(exp(log_scale))`.
fn covariance_3d(log_scale: [f64; 3], quat: [f64; 4]) -> std::result::Result<[[f64; 3]; 3], CullReason> {
    let r = rotation_from_quat(quat).ok_or(CullReason::NonFinite)?;
    let scale = check_all(log_scale.map(f64::exp))?;
    let mut sigma = [[0.0; 3]; 3];
    for (row, sigma_row) in sigma.iter_mut().enumerate() {
        for (col, entry) in sigma_row.iter_mut().enumerate() {
            // (R S)(R S)ᵀ entry = Σ_k R[row][k] s_k² R[col][k].
            *entry = (0..3).map(|k| r[row][k] * scale[k] * scale[k] * r[col][k]).sum();
        }
    }
    for sigma_row in sigma {
        check_all(sigma_row)?;
    }
    Ok(sigma)
}

/// EWA projection of `sigma` at camera-space `p_view`: `T Σ Tᵀ + low_pass·I` with
/// `T = J·W₃ₓ₃`, returned as `(a, b, c)`.
fn project_covariance(
    sigma: &[[f64; 3]; 3],
    p_view: [f64; 3],
    view: &View,
    options: &ReferenceOptions,
) -> std::result::Result<[f64; 3], CullReason> {
    let [x, y, z] = p_view;
    let lim_x = options.frustum_guard * view.tan_half_fov[0];
    let lim_y = options.frustum_guard * view.tan_half_fov[1];
    // Written as Inria's min(lim, max(−lim, v)); `f64::clamp` would panic on a bad limit.
    let tx = lim_x.min((-lim_x).max(x / z)) * z;
    let ty = lim_y.min((-lim_y).max(y / z)) * z;
    let jacobian = [[view.fx / z, 0.0, -view.fx * tx / (z * z)], [0.0, view.fy / z, -view.fy * ty / (z * z)]];
    // T = J · W (2×3).
    let mut t = [[0.0; 3]; 2];
    for (r, t_row) in t.iter_mut().enumerate() {
        for (c, entry) in t_row.iter_mut().enumerate() {
            *entry = (0..3).map(|k| jacobian[r][k] * view.rotation[k][c]).sum();
        }
    }
    // cov = T Σ Tᵀ (2×2).
    let mut cov = [[0.0; 2]; 2];
    for (r, cov_row) in cov.iter_mut().enumerate() {
        for (c, entry) in cov_row.iter_mut().enumerate() {
            let mut sum = 0.0;
            for k in 0..3 {
                for l in 0..3 {
                    sum += t[r][k] * sigma[k][l] * t[c][l];
                }
            }
            *entry = sum;
        }
    }
    check_all([cov[0][0] + options.low_pass, cov[0][1], cov[1][1] + options.low_pass])
}

/// Inria's `getRect` on its integer-centred coordinates (`mean2d − 0.5`): per axis
/// `min = clamp(trunc((m − r) / tile), 0, grid)`, `max = clamp(trunc((m + r + tile − 1) / tile),
/// 0, grid)`, truncating toward zero like a C `int` cast.
pub fn tile_rect(mean2d: [f64; 2], radius: f64, grid: [u32; 2], tile_size: u32) -> ([u32; 2], [u32; 2]) {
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
