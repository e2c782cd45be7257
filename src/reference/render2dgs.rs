//! Forward 2DGS (surfel) rendering on the CPU in f64: the oracle the GPU surfel passes are
//! tested against, and (being a pure function of the parameters) the function finite-difference
//! gradient checks of a later backward will differentiate.
//!
//! The semantics are those of the 2DGS paper (Huang et al., SIGGRAPH 2024) as implemented in
//! hbb1/diff-surfel-rasterization (`compute_transmat`, `compute_aabb`, `preprocessCUDA`,
//! `renderCUDA` with `RENDER_AXUTILITY` and `DUAL_VISIABLE`), written out plainly:
//!
//! ## Surfel parameters
//! A surfel is the 3DGS record with only two scales: centre `p`, rotation `R` (quaternion,
//! normalised), tangent scales `s_u = exp(log_scales[0])`, `s_v = exp(log_scales[1])`;
//! `log_scales[2]` is **ignored** (the slot is kept so a surfel scene has the same SoA layout,
//! Adam and densification as a 3DGS one). The tangents are `s_u·R[:,0]`, `s_v·R[:,1]`; the
//! normal is `R[:,2]`. A point of the surfel at local `(u, v)` is `p + u s_u R₀ + v s_v R₁`
//! and its Gaussian weight is `exp(−(u² + v²)/2)`.
//!
//! ## Project ([`project_surfels`])
//! 1. Camera space `p_view = W·p`; culled if `p_view.z <= near` ([`CullReason::NearPlane`]).
//! 2. The **ray-splat transform** `M = K · [t_u | t_v | p_view]` (3×3, columns), with `t_u`,
//!    `t_v` the camera-space tangents and `K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`, so the
//!    homogeneous pixel of local `(u, v)` is `M·(u, v, 1)`. It is stored as its three **rows**
//!    `Tu, Tv, Tw` (the reference's `T[0], T[1], T[2]`): `Tw = (t_u.z, t_v.z, p_view.z)`, so
//!    `Tw·(u, v, 1)` is the camera-space depth of the point.
//!    **Orthographic** cameras: a point (X, Y, Z) lands at (fx·X + cx, fy·Y + cy), so
//!    `Tu = (fx t_u.x, fx t_v.x, fx p.x + cx)`, `Tv` likewise, `M`'s homogeneous row is
//!    `(0, 0, 1)` instead of `Tw` ([`ProjectedSurfel::homogeneous`]) and `Tw` remains the depth
//!    row; the box (step 4) and the ray (below) use the homogeneous row, the facing test the
//!    view axis `(0, 0, 1)` instead of `p_view`. Fisheye cameras are refused.
//! 3. The normal `n = W₃ₓ₃·R[:,2]` in the **camera frame**, flipped to face the camera
//!    (`dot(n, p_view) < 0`); a surfel exactly edge-on (`dot(n, p_view) == 0`) is culled
//!    ([`CullReason::DegenerateCovariance`]).
//! 4. The screen-space bounding box of the 3σ ellipse (`u² + v² = 9`), exactly as
//!    `compute_aabb`: with `t = (9, 9, −1)`, `d = Σ t·Tw²` (culled as degenerate if 0),
//!    centre `c = (Σ t·Tu·Tw, Σ t·Tv·Tw) / d` and half extent
//!    `h = sqrt(max(1e-4, c² − (Σ t·Tu², Σ t·Tv²) / d))`. `mean2d` is that **box centre**
//!    (the reference's `points_xy_image`; for a surfel facing the camera it is the projected
//!    centre, otherwise it differs slightly), and the low-pass filter below is centred on it,
//!    as in the reference.
//! 5. `radius = ceil(max(h.x, h.y, 3·√½))`: the box, and never less than the footprint of the
//!    low-pass filter (3σ of `2·|d|²`, ≈ 2.12 px), so a tiny surfel's filter disc is never cut
//!    by its tile rectangle. (diff-surfel-rasterization's latest version takes
//!    `max(extent, cutoff·FilterSize)` for the same reason.) Tile rectangle and
//!    `tiles_touched` as 3DGS ([`super::tile_rect`]).
//! 6. Colour from SH and sigmoid opacity as 3DGS. The sort key is the centre depth
//!    `p_view.z`, as the reference.
//!
//! ## Blend ([`rasterize_surfels`])
//! Per pixel centre `x = (i + 0.5, j + 0.5)`, front to back over the tile list (centre-depth
//! order, ties by index):
//! - the ray through `x` is the intersection of the planes `k = x.x·Tw − Tu` and
//!   `l = x.y·Tw − Tv` (homogeneous in `(u, v, 1)`; orthographic: `(0, 0, 1)` for `Tw`), so `(u, v, 1) ∝ q = k × l`; skipped if
//!   `|q.z|` is below the smallest normal f32 (parallel ray; f32 hardware flushes such values
//!   to zero, so the reference does too);
//! - `ρ₃ = u² + v²` with `(u, v) = (q.x, q.y)/q.z`, `ρ₂ = 2·|mean2d − x|²` (low-pass,
//!   `FilterInvSquare = 2`), `ρ = min(ρ₃, ρ₂)`;
//! - depth `z = Tw·(u, v, 1)` (the ray-splat intersection) when `ρ₃ <= ρ₂`, else the centre
//!   depth `Tw.z` (the low-pass fallback has no meaningful intersection: the reference does the
//!   same); skipped if `z < near`;
//! - `α = min(0.99, o·exp(−ρ/2))`, skipped if `α < 1/255`; blending stops before the surfel that
//!   would take `T` below 1e-4; `w = α·T`.
//!
//! Outputs per pixel ([`SurfelImage`]): colour `Σ w c + T·bg`, alpha `1 − T`, expected depth
//! `Σ w z / Σ w` (normalised, as the 3DGS outputs; 0 where nothing contributed), the **median
//! depth** (the reference's rule: the depth of the last contributor that met `T > 0.5` *before*
//! its own contribution, i.e. the one at which T crosses 0.5, or the last contributor if T never
//! gets to 0.5; 0 if none), the rendered **normal `Σ w n`** in the camera frame, not normalised
//! (its length is ≤ alpha; as the reference), and the **depth distortion**
//! `Σ_{i} Σ_{j<i} w_i w_j (m_i − m_j)²` over the contributors, with the NDC-like depth
//! `m = far/(far − near)·(1 − near/z)` (`near` = 0.2, `far` = 100: the reference's fixed
//! `near_n`/`far_n`, [`DISTORTION_NEAR`], [`DISTORTION_FAR`]; `z` the intersection depth above).
//! It is accumulated front to back with prefix sums, as in the 2DGS appendix:
//! `distortion += w_i (m_i² A + M₂ − 2 m_i M₁)` with `A = Σ_{j<i} w_j`, `M₁ = Σ_{j<i} w_j m_j`,
//! `M₂ = Σ_{j<i} w_j m_j²` (this reference uses the accumulated weight for `A`, which equals the
//! reference's `1 − T` in exact arithmetic). The squared difference is what the reference
//! computes (the paper writes `|m_i − m_j|`; the absolute value has no one-pass prefix form when
//! intersection depths are out of order). Each unordered pair counts once.
//! For a backward pass the final per-pixel state is kept: `final_t`, `n_contrib`,
//! `median_contrib` (list position + 1 of the median contributor, 0 if none) and the final sums
//! `(Σw, M₁, M₂, Σwz)` ([`SurfelImage::sums`]).
//!
//! Non-finite inputs or intermediates beyond f32 range cull the surfel, as in
//! [`super::render3dgs`] ([`CullReason::NonFinite`]).

use super::projection::{
    camera_point, check, check_all, project_scene, rotation_from_quat, sigmoid, tile_footprint, view_colour, Inputs,
    View,
};
use super::raster::{self, Binning, Composite, Splat, Step};
use super::{CullReason, ReferenceOptions};
use crate::camera::{Camera, CameraModel};
use crate::error::Result;
use crate::scene::GaussianScene;

/// The blend's thresholds, its walk's end and its tile binning, shared with 3DGS
/// ([`super::raster`]); surfels take the median depth from the last contributor that still saw
/// `T >` [`MEDIAN_TRANSMITTANCE`].
pub use super::raster::{
    depth_order as surfel_depth_order, tile_lists as surfel_tile_lists, WalkEnd, ALPHA_MAX, ALPHA_MIN,
    MEDIAN_TRANSMITTANCE, TRANSMITTANCE_MIN,
};

/// The bounding box covers the ellipse `u² + v² = CUTOFF²` (3σ).
pub const CUTOFF: f64 = 3.0;
/// Screen-space low-pass filter: `ρ₂ = FILTER_INV_SQUARE · |d|²` (the reference's
/// `FilterInvSquare`, 1 / 0.7071²).
pub const FILTER_INV_SQUARE: f64 = 2.0;
/// Floor of the squared half extent of the bounding box (the reference's `max(1e-4, ...)`).
pub const EXTENT_SQ_MIN: f64 = 1e-4;
/// Near and far of the NDC-like depth the distortion is measured in (the reference's
/// `near_n`, `far_n`).
pub const DISTORTION_NEAR: f64 = 0.2;
pub const DISTORTION_FAR: f64 = 100.0;

/// One surfel after projection. A culled surfel has every other field zero.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ProjectedSurfel {
    pub visible: bool,
    pub cull: Option<CullReason>,
    /// Camera-space z of the centre, the sort key.
    pub depth: f64,
    /// Centre of the 3σ bounding box in pixels (centres at `i + 0.5`): the low-pass centre.
    pub mean2d: [f64; 2],
    /// Rows `Tu, Tv, Tw` of the ray-splat transform `M = K·[t_u | t_v | p_view]`; `Tw·(u, v, 1)`
    /// is the camera depth. For an orthographic camera `Tw` is that depth row
    /// `(t_u.z, t_v.z, p_view.z)` alone and M's homogeneous row is `(0, 0, 1)`
    /// ([`ProjectedSurfel::homogeneous`]).
    pub transform: [[f64; 3]; 3],
    /// Seen through an orthographic camera (module docs).
    pub orthographic: bool,
    /// Camera-frame unit normal, facing the camera.
    pub normal: [f64; 3],
    /// Half extent of the 3σ bounding box (pixels).
    pub extent: [f64; 2],
    /// `ceil(max(extent.x, extent.y, 3·√½))` (saturating).
    pub radius: u32,
    pub tile_rect: ([u32; 2], [u32; 2]),
    pub tiles_touched: u32,
    pub color: [f64; 3],
    pub clamped: [bool; 3],
    pub opacity: f64,
}

impl ProjectedSurfel {
    pub fn culled(reason: CullReason) -> Self {
        Self {
            visible: false,
            cull: Some(reason),
            depth: 0.0,
            mean2d: [0.0; 2],
            transform: [[0.0; 3]; 3],
            orthographic: false,
            normal: [0.0; 3],
            extent: [0.0; 2],
            radius: 0,
            tile_rect: ([0; 2], [0; 2]),
            tiles_touched: 0,
            color: [0.0; 3],
            clamped: [false; 3],
            opacity: 0.0,
        }
    }
}

impl ProjectedSurfel {
    /// The homogeneous row of `M`: `Tw` for a pinhole (w = z), `(0, 0, 1)` for an orthographic
    /// camera (w = 1).
    pub fn homogeneous(&self) -> [f64; 3] {
        if self.orthographic {
            [0.0, 0.0, 1.0]
        } else {
            self.transform[2]
        }
    }
}

impl Splat for ProjectedSurfel {
    /// The ray-splat evaluation at the pixel.
    type Hit = SurfelHit;

    fn binning(&self) -> Binning {
        Binning { visible: self.visible, depth: self.depth, tile_rect: self.tile_rect }
    }

    /// [`evaluate`], with its `raw_alpha` as the alpha.
    fn hit(&self, centre: [f64; 2], near: f64) -> Option<(f64, SurfelHit)> {
        evaluate(self, centre, near).map(|hit| (hit.raw_alpha, hit))
    }
}

/// What one surfel does at one pixel ([`evaluate`]); `None` from `evaluate` means skipped
/// before alpha (parallel ray or intersection in front of the near plane).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SurfelHit {
    /// `u² + v²` at the ray-splat intersection.
    pub rho3d: f64,
    /// `2·|mean2d − x|²`.
    pub rho2d: f64,
    /// Depth used for this pixel (intersection or, under the low-pass fallback, centre).
    pub depth: f64,
    /// `o·exp(−min(ρ₃, ρ₂)/2)` before the 0.99 cap.
    pub raw_alpha: f64,
}

/// The ray through pixel centre `x` against surfel `s` (see the module docs).
pub fn evaluate(s: &ProjectedSurfel, x: [f64; 2], near: f64) -> Option<SurfelHit> {
    let [tu, tv, tw] = s.transform;
    let h = s.homogeneous();
    let k = [0, 1, 2].map(|a| x[0] * h[a] - tu[a]);
    let l = [0, 1, 2].map(|a| x[1] * h[a] - tv[a]);
    let q = [k[1] * l[2] - k[2] * l[1], k[2] * l[0] - k[0] * l[2], k[0] * l[1] - k[1] * l[0]];
    if q[2].is_nan() || q[2].abs() < f64::from(f32::MIN_POSITIVE) {
        return None;
    }
    let (u, v) = (q[0] / q[2], q[1] / q[2]);
    let rho3d = u * u + v * v;
    let d = [s.mean2d[0] - x[0], s.mean2d[1] - x[1]];
    let rho2d = FILTER_INV_SQUARE * (d[0] * d[0] + d[1] * d[1]);
    let rho = rho3d.min(rho2d);
    let depth = if rho3d <= rho2d { u * tw[0] + v * tw[1] + tw[2] } else { tw[2] };
    if depth.is_nan() || depth < near {
        return None;
    }
    Some(SurfelHit { rho3d, rho2d, depth, raw_alpha: s.opacity * (-0.5 * rho).exp() })
}

/// The NDC-like depth the distortion is measured in.
pub fn distortion_depth(z: f64) -> f64 {
    DISTORTION_FAR / (DISTORTION_FAR - DISTORTION_NEAR) * (1.0 - DISTORTION_NEAR / z)
}

/// A rendered surfel frame, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct SurfelImage {
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<[f64; 3]>,
    pub alpha: Vec<f64>,
    /// `Σ w z / Σ w` (0 where nothing contributed).
    pub depth: Vec<f64>,
    pub median_depth: Vec<f64>,
    /// `Σ w n`, camera frame.
    pub normal: Vec<[f64; 3]>,
    pub distortion: Vec<f64>,
    pub n_contrib: Vec<u32>,
    pub median_contrib: Vec<u32>,
    pub final_t: Vec<f64>,
    /// Final `(Σ w, Σ w m, Σ w m², Σ w z)`.
    pub sums: Vec<[f64; 4]>,
}

impl SurfelImage {
    pub fn index(&self, x: u32, y: u32) -> usize {
        y as usize * self.width as usize + x as usize
    }
}

/// Projects every surfel of `scene` (default options: tile 16).
pub fn project_surfels(scene: &GaussianScene, camera: &Camera, active_sh_degree: u32) -> Result<Vec<ProjectedSurfel>> {
    project_surfels_with(scene, camera, active_sh_degree, &ReferenceOptions::default())
}

/// [`project_surfels`] with explicit options (only `tile_size` matters for surfels; the
/// antialiased mode is for 3D Gaussians and an error here, as is a fisheye camera).
pub fn project_surfels_with(
    scene: &GaussianScene,
    camera: &Camera,
    active_sh_degree: u32,
    options: &ReferenceOptions,
) -> Result<Vec<ProjectedSurfel>> {
    if options.antialiased {
        return Err(crate::error::Error::InvalidArgument("reference: antialiased mode is for 3D Gaussians".into()));
    }
    if matches!(camera.model, CameraModel::Fisheye { .. }) {
        return Err(crate::error::Error::InvalidArgument(format!(
            "reference: surfels are rendered with pinhole and orthographic cameras only, not {}",
            camera.model.name()
        )));
    }
    project_scene(scene, camera, active_sh_degree, options, ProjectedSurfel::culled, |i, view, degree| {
        project_one(scene, i, view, degree, options.tile_size)
    })
}

/// Renders `scene` as surfels over `background`.
pub fn render_surfels(
    scene: &GaussianScene,
    camera: &Camera,
    background: [f64; 3],
    active_sh_degree: u32,
) -> Result<SurfelImage> {
    let projected = project_surfels(scene, camera, active_sh_degree)?;
    Ok(rasterize_surfels(&projected, camera.width, camera.height, background, f64::from(camera.near), 16))
}

/// Blends projected surfels into a `width × height` frame (usable on a GPU projection too).
pub fn rasterize_surfels(
    projected: &[ProjectedSurfel],
    width: u32,
    height: u32,
    background: [f64; 3],
    near: f64,
    tile_size: u32,
) -> SurfelImage {
    let pixels = width as usize * height as usize;
    let mut image = SurfelImage {
        width,
        height,
        rgb: vec![[0.0; 3]; pixels],
        alpha: vec![0.0; pixels],
        depth: vec![0.0; pixels],
        median_depth: vec![0.0; pixels],
        normal: vec![[0.0; 3]; pixels],
        distortion: vec![0.0; pixels],
        n_contrib: vec![0; pixels],
        median_contrib: vec![0; pixels],
        final_t: vec![1.0; pixels],
        sums: vec![[0.0; 4]; pixels],
    };
    raster::for_each_pixel(projected, width, height, tile_size, |x, y, list| {
        let px = blend_pixel(projected, list, raster::pixel_centre(x, y), near);
        let i = image.index(x, y);
        image.rgb[i] = px.colour.rgb(px.end.transmittance, background);
        image.alpha[i] = 1.0 - px.end.transmittance;
        image.depth[i] = px.colour.depth();
        image.median_depth[i] = px.median_depth;
        image.normal[i] = px.normal;
        image.distortion[i] = px.distortion;
        image.n_contrib[i] = px.end.n_contrib;
        image.median_contrib[i] = px.median_contrib;
        image.final_t[i] = px.end.transmittance;
        image.sums[i] = [px.colour.weight, px.m1, px.m2, px.colour.weighted_depth];
    });
    image
}

/// What a surfel pixel accumulates beyond the walk's end.
struct PixelState {
    /// `Σ w c`, `Σ w` and `Σ w z`.
    colour: Composite,
    /// `Σ w m` and `Σ w m²` of the distortion depth `m`.
    m1: f64,
    m2: f64,
    normal: [f64; 3],
    distortion: f64,
    median_depth: f64,
    median_contrib: u32,
    end: WalkEnd,
}

/// One surfel's contribution to one pixel in the front-to-back blend ([`walk_surfel_pixel`]):
/// `splat` is the surfel's index in the projection, `hit` its ray-splat evaluation there.
pub type SurfelStep = Step<SurfelHit>;

/// The per-pixel weight walk of the surfel blend ([`raster::walk`]), shared by every quantity
/// the reference renders (colour, depths, normal, distortion, feature channels): front to back
/// over `list` at pixel centre `x`, skipping what [`evaluate`] skips and α < 1/255, stopping
/// before the surfel that would take T below 1e-4, calling `visit` once per contributor in
/// blend order.
pub fn walk_surfel_pixel(
    projected: &[ProjectedSurfel],
    list: &[usize],
    x: [f64; 2],
    near: f64,
    visit: impl FnMut(&SurfelStep),
) -> WalkEnd {
    raster::walk(projected, list, x, near, visit)
}

fn blend_pixel(projected: &[ProjectedSurfel], list: &[usize], x: [f64; 2], near: f64) -> PixelState {
    let mut colour = Composite::default();
    let (mut m1, mut m2, mut normal, mut distortion) = (0.0, 0.0, [0.0; 3], 0.0);
    let (mut median_depth, mut median_contrib) = (0.0, 0);
    let end = walk_surfel_pixel(projected, list, x, near, |step| {
        let s = &projected[step.splat];
        let w = step.weight;
        let depth = step.hit.depth;
        let m = distortion_depth(depth);
        distortion += w * (m * m * colour.weight + m2 - 2.0 * m * m1);
        m1 += w * m;
        m2 += w * m * m;
        colour.add(&s.color, depth, w);
        for (value, n) in normal.iter_mut().zip(s.normal) {
            *value += n * w;
        }
        if step.transmittance > MEDIAN_TRANSMITTANCE {
            median_depth = depth;
            median_contrib = u32::try_from(step.position + 1).unwrap_or(u32::MAX);
        }
    });
    PixelState { colour, m1, m2, normal, distortion, median_depth, median_contrib, end }
}

/// The screen-space box of the 3σ ellipse from the transform rows Tu, Tv and M's homogeneous
/// row (module docs, step 4; `Tw` for a pinhole): `(centre, half extent)`, or `None` when
/// `d == 0`.
pub fn surfel_aabb(transform: &[[f64; 3]; 3], homogeneous: &[f64; 3]) -> Option<([f64; 2], [f64; 2])> {
    let [tu, tv, _] = transform;
    let tw = homogeneous;
    let c2 = CUTOFF * CUTOFF;
    let t = [c2, c2, -1.0];
    let dot3 = |a: &[f64; 3], b: &[f64; 3]| (0..3).map(|i| t[i] * a[i] * b[i]).sum::<f64>();
    let d = dot3(tw, tw);
    if d == 0.0 {
        return None;
    }
    let centre = [dot3(tu, tw) / d, dot3(tv, tw) / d];
    let extent = [
        (centre[0] * centre[0] - dot3(tu, tu) / d).max(EXTENT_SQ_MIN).sqrt(),
        (centre[1] * centre[1] - dot3(tv, tv) / d).max(EXTENT_SQ_MIN).sqrt(),
    ];
    Some((centre, extent))
}

fn project_one(
    scene: &GaussianScene,
    i: usize,
    view: &View,
    degree: u32,
    tile_size: u32,
) -> std::result::Result<ProjectedSurfel, CullReason> {
    let input = Inputs::of(scene, i, degree)?;
    // `log_scales[2]` is not a surfel's (module docs).
    let log_scale = check_all([f64::from(scene.log_scales[i][0]), f64::from(scene.log_scales[i][1])])?;

    let p_view = camera_point(view, input.mean)?;
    let r = rotation_from_quat(input.quat).ok_or(CullReason::NonFinite)?;
    let scale = check_all(log_scale.map(f64::exp))?;
    // Camera-space tangents and normal: W₃ₓ₃ · R[:, k].
    let to_cam = |k: usize| [0, 1, 2].map(|row| (0..3).map(|c| view.rotation[row][c] * r[c][k]).sum::<f64>());
    let t_u = check_all(to_cam(0).map(|v| v * scale[0]))?;
    let t_v = check_all(to_cam(1).map(|v| v * scale[1]))?;
    let n = to_cam(2);
    // M = K · [t_u | t_v | p_view]; rows Tu, Tv, Tw. Orthographic: pixel = (fx·X + cx,
    // fy·Y + cy) of the point (X, Y, Z), so Tu = (fx t_u.x, fx t_v.x, fx p.x + cx), likewise Tv,
    // and Tw the depth row (t_u.z, t_v.z, p.z); M's homogeneous row is (0, 0, 1).
    let orthographic = view.model == CameraModel::Orthographic;
    let k_row = |col: [f64; 3], point: bool| {
        if orthographic {
            let w = if point { 1.0 } else { 0.0 };
            [view.fx * col[0] + view.cx * w, view.fy * col[1] + view.cy * w, col[2]]
        } else {
            [view.fx * col[0] + view.cx * col[2], view.fy * col[1] + view.cy * col[2], col[2]]
        }
    };
    let cols = [k_row(t_u, false), k_row(t_v, false), k_row(p_view, true)];
    let transform = [0, 1, 2].map(|row| [cols[0][row], cols[1][row], cols[2][row]]);
    for row in transform {
        check_all(row)?;
    }

    // Facing the camera (the view ray: from the centre through p, or the axis (0, 0, 1)).
    let ray = if orthographic { [0.0, 0.0, 1.0] } else { p_view };
    let cos = -(0..3).map(|a| ray[a] * n[a]).sum::<f64>();
    if cos == 0.0 {
        return Err(CullReason::DegenerateCovariance);
    }
    let normal = if cos > 0.0 { n } else { n.map(|v| -v) };

    let homogeneous = if orthographic { [0.0, 0.0, 1.0] } else { transform[2] };
    let (mean2d, extent) = surfel_aabb(&transform, &homogeneous).ok_or(CullReason::DegenerateCovariance)?;
    let mean2d = check_all(mean2d)?;
    let extent = check_all(extent)?;
    let filter_radius = CUTOFF * (1.0 / FILTER_INV_SQUARE).sqrt();
    let radius = check(extent[0].max(extent[1]).max(filter_radius).ceil())?;
    let (tile_rect, tiles_touched) = tile_footprint(mean2d, radius, view, tile_size)?;
    let (color, clamped) = view_colour(input.mean, view, degree, input.sh)?;

    Ok(ProjectedSurfel {
        visible: true,
        cull: None,
        depth: p_view[2],
        mean2d,
        transform,
        orthographic,
        normal,
        extent,
        radius: radius as u32,
        tile_rect,
        tiles_touched,
        color,
        clamped,
        opacity: sigmoid(input.opacity_logit),
    })
}

/// A 3DGS scene as surfels: per Gaussian the smallest of the three scales is dropped and the
/// rotation's columns are permuted cyclically so that the dropped axis becomes the third
/// column (the surfel normal) while the frame stays right-handed (a cyclic permutation has
/// determinant +1): dropping axis 0 gives tangents (1, 2), axis 1 gives (2, 0), axis 2 gives
/// (0, 1). The new quaternion is `q ⊗ q_P` with `q_P` the 120° turn about (1, 1, 1) that
/// realises the permutation, so it stays unnormalised exactly when `q` was. `log_scales[2]` of
/// the result holds the dropped log-scale (ignored by surfel rendering; kept so converting
/// back is possible). Ties pick the lowest axis; a NaN scale compares as the largest (the
/// Gaussian stays non-finite and is culled either way).
pub fn surfels_from_3dgs(scene: &GaussianScene) -> GaussianScene {
    let mut out = scene.clone();
    for (ls, q) in out.log_scales.iter_mut().zip(out.quats.iter_mut()) {
        let key = |a: usize| if ls[a].is_nan() { f32::INFINITY } else { ls[a] };
        let drop = (0..3).fold(0, |best, a| if key(a) < key(best) { a } else { best });
        let (a, b) = ((drop + 1) % 3, (drop + 2) % 3);
        *ls = [ls[a], ls[b], ls[drop]];
        // q_P: columns (R_a, R_b, R_drop) = R·P with P e0 = e_a, P e1 = e_b, P e2 = e_drop.
        let qp: [f32; 4] = match drop {
            0 => [0.5, 0.5, 0.5, 0.5],    // x→y→z→x: +120° about (1,1,1)
            1 => [0.5, -0.5, -0.5, -0.5], // x→z→y→x: −120°
            _ => [1.0, 0.0, 0.0, 0.0],
        };
        *q = quat_mul(*q, qp);
    }
    out
}

/// Hamilton product `a ⊗ b` of (w, x, y, z) quaternions (`R(a ⊗ b) = R(a)·R(b)`).
pub fn quat_mul(a: [f32; 4], b: [f32; 4]) -> [f32; 4] {
    let [aw, ax, ay, az] = a;
    let [bw, bx, by, bz] = b;
    [
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ]
}
