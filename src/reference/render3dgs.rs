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

use super::projection::{camera_point, check, check_all, project_scene, tile_footprint, view_colour, Inputs, View};
use super::raster::{self, pixel_centre, Binning, Composite, Splat, Step};
use crate::camera::{Camera, CameraModel};
use crate::error::Result;
pub use crate::scene::CullReason;
use crate::scene::GaussianScene;

/// The projection helpers shared with surfels ([`super::projection`]).
pub use super::projection::{rotation_from_quat, sigmoid, tile_rect};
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
    /// Antialiased mode (Mip-Splatting's 2D filter, gsplat's `rasterize_mode="antialiased"`):
    /// the opacity is `sigmoid(logit)·sqrt(max(0, det(cov) / det(cov + low_pass·I)))`, the
    /// filter's energy compensation. Off (Inria) by default.
    pub antialiased: bool,
}

impl Default for ReferenceOptions {
    fn default() -> Self {
        Self { low_pass: 0.3, frustum_guard: 1.3, tile_size: 16, antialiased: false }
    }
}

impl ReferenceOptions {
    /// Inria's settings in antialiased mode.
    pub fn antialiased() -> Self {
        Self { antialiased: true, ..Self::default() }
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
    /// `sigmoid(opacity_logit)`, times the 3D filter's factor (where the scene has a
    /// `filter_3d` attribute) and the 2D compensation (in antialiased mode).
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

    fn binning(&self) -> Binning {
        Binning { visible: self.visible, depth: self.depth, tile_rect: self.tile_rect }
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
    project_scene(scene, camera, active_sh_degree, options, ProjectedGaussian::culled, |i, view, degree| {
        project_one(scene, i, view, degree, options)
    })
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

/// Projection of Gaussian `i`, or why it is culled.
fn project_one(
    scene: &GaussianScene,
    i: usize,
    view: &View,
    degree: u32,
    options: &ReferenceOptions,
) -> std::result::Result<ProjectedGaussian, CullReason> {
    let input = Inputs::of(scene, i, degree)?;
    let log_scale = check_all(scene.log_scales[i].map(f64::from))?;
    let filter = scene.attribute(crate::attributes::FILTER_3D).map(|f| check(f64::from(f[i]))).transpose()?;

    // Camera space and near cull.
    let p_view = camera_point(view, input.mean)?;
    let [x, y, z] = p_view;

    // Mip-Splatting's 3D filter, where the scene has one: the scales convolved with an
    // isotropic Gaussian of standard deviation f, the opacity times Π s / sqrt(s² + f²).
    let mut scale = check_all(log_scale.map(f64::exp))?;
    let mut filter_factor = 1.0;
    if let Some(f) = filter {
        for s in &mut scale {
            let smoothed = (*s * *s + f * f).sqrt();
            filter_factor *= *s / smoothed;
            *s = smoothed;
        }
    }

    // 3D and 2D covariance.
    let sigma = covariance_3d(scale, input.quat)?;
    let (mean2d, jacobian) = match view.model {
        // Inria's EWA Jacobian with the frustum clamp; the centre at the unclamped x/z, y/z.
        CameraModel::Pinhole => (
            check_all([view.fx * x / z + view.cx, view.fy * y / z + view.cy])?,
            pinhole_jacobian(p_view, view, options),
        ),
        _ => view.model_jacobian(p_view)?,
    };
    let cov2d = project_covariance(&sigma, &jacobian, view, options)?;
    let [a, b, c] = cov2d;
    let det = check(a * c - b * b)?;
    if det <= 0.0 {
        return Err(CullReason::DegenerateCovariance);
    }
    let conic = check_all([c / det, -b / det, a / det])?;

    // Radius from the larger eigenvalue, then the tile rectangle.
    let mid = check(0.5 * (a + c))?;
    let discriminant = check(mid * mid - det)?;
    let lambda_max = check(mid + discriminant.max(EIGEN_DISCRIMINANT_MIN).sqrt())?;
    let radius = check((RADIUS_SIGMAS * lambda_max.sqrt()).ceil())?;
    let (tile_rect, tiles_touched) = tile_footprint(mean2d, radius, view, options.tile_size)?;

    // Colour from SH in the world-space view direction.
    let (color, clamped) = view_colour(input.mean, view, degree, input.sh)?;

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
        tiles_touched,
        color,
        clamped,
        opacity: sigmoid(input.opacity_logit) * filter_factor * compensation(cov2d, options),
    })
}

/// The antialiased mode's opacity factor for the dilated covariance `cov2d`:
/// `sqrt(max(0, det(cov2d − h·I) / det(cov2d)))`, 1 outside that mode.
fn compensation(cov2d: [f64; 3], options: &ReferenceOptions) -> f64 {
    if !options.antialiased {
        return 1.0;
    }
    let [a, b, c] = cov2d;
    let h = options.low_pass;
    let det0 = (a - h) * (c - h) - b * b;
    (det0 / (a * c - b * b)).max(0.0).sqrt()
}

/// World-space covariance `Σ = R S Sᵀ Rᵀ`, `S = diag(scale)`.
fn covariance_3d(scale: [f64; 3], quat: [f64; 4]) -> std::result::Result<[[f64; 3]; 3], CullReason> {
    let r = rotation_from_quat(quat).ok_or(CullReason::NonFinite)?;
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

/// Inria's pinhole EWA Jacobian at camera-space `p_view`, evaluated at x/z, y/z clamped to the
/// frustum guard.
fn pinhole_jacobian(p_view: [f64; 3], view: &View, options: &ReferenceOptions) -> [[f64; 3]; 2] {
    let [x, y, z] = p_view;
    let lim_x = options.frustum_guard * view.tan_half_fov[0];
    let lim_y = options.frustum_guard * view.tan_half_fov[1];
    // Written as Inria's min(lim, max(−lim, v)); `f64::clamp` would panic on a bad limit.
    let tx = lim_x.min((-lim_x).max(x / z)) * z;
    let ty = lim_y.min((-lim_y).max(y / z)) * z;
    [[view.fx / z, 0.0, -view.fx * tx / (z * z)], [0.0, view.fy / z, -view.fy * ty / (z * z)]]
}

/// EWA projection of `sigma` with the projection's Jacobian `jacobian` (2×3, camera space):
/// `T Σ Tᵀ + low_pass·I` with `T = J·W₃ₓ₃`, returned as `(a, b, c)`.
fn project_covariance(
    sigma: &[[f64; 3]; 3],
    jacobian: &[[f64; 3]; 2],
    view: &View,
    options: &ReferenceOptions,
) -> std::result::Result<[f64; 3], CullReason> {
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
