//! `Camera`: a camera in the OpenCV convention (x right, y down, z forward) with one of three
//! projections ([`CameraModel`]). Pixel (i, j) has its centre at (i + 0.5, j + 0.5); a
//! camera-space point (x, y, z) lands at
//! - pinhole: (fx·x/z + cx, fy·y/z + cy);
//! - orthographic: (fx·x + cx, fy·y + cy) (fx, fy in pixels per world unit; z only orders);
//! - fisheye (Kannala–Brandt, COLMAP's `OPENCV_FISHEYE`): θ = atan2(r, z) with r = |(x, y)|,
//!   θ_d = θ·(1 + k1·θ² + k2·θ⁴ + k3·θ⁶ + k4·θ⁸), (fx·θ_d·x/r + cx, fy·θ_d·y/r + cy).
//!
//! Every model culls points with z at or below `near`.

use glam::{Mat3, Mat4, Vec2, Vec3};

/// How a camera maps camera-space points to pixels (the module docs give the formulas).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub enum CameraModel {
    /// The perspective camera of 3DGS.
    #[default]
    Pinhole,
    /// Parallel projection along the camera's z axis; `fx`, `fy` are pixels per world unit.
    Orthographic,
    /// Kannala–Brandt fisheye with radial coefficients `k = [k1, k2, k3, k4]` (all zero: the
    /// equidistant fisheye, θ_d = θ).
    Fisheye { k: [f32; 4] },
}

impl CameraModel {
    /// The name used in `cameras.json` and on the command line.
    pub fn name(&self) -> &'static str {
        match self {
            Self::Pinhole => "pinhole",
            Self::Orthographic => "orthographic",
            Self::Fisheye { .. } => "fisheye",
        }
    }

    /// The shaders' code for the model (`FrameParams::modes.z`).
    pub fn code(&self) -> u32 {
        match self {
            Self::Pinhole => 0,
            Self::Orthographic => 1,
            Self::Fisheye { .. } => 2,
        }
    }

    /// The fisheye's radial coefficients (zero for the other models).
    pub fn distortion(&self) -> [f32; 4] {
        match self {
            Self::Fisheye { k } => *k,
            _ => [0.0; 4],
        }
    }
}

/// What a Kannala–Brandt fisheye makes of camera-space (x, y, z): `(θ, θ_d, dθ_d/dθ, g)` with
/// θ = atan2(|(x, y)|, z) and g = θ_d / |(x, y)| (its limit 1/z on the axis), so the pixel is
/// `(fx·g·x + cx, fy·g·y + cy)`; `None` where the distortion folds back (dθ_d/dθ ≤ 0), in f64.
pub fn fisheye_angles(x: f64, y: f64, z: f64, k: [f32; 4]) -> Option<(f64, f64, f64, f64)> {
    let r = x.hypot(y);
    let theta = r.atan2(z);
    let (distorted, slope) = fisheye_distort(theta, k);
    if slope.is_nan() || slope <= 0.0 {
        return None;
    }
    let g = if r > 0.0 { distorted / r } else { 1.0 / z };
    Some((theta, distorted, slope, g))
}

/// Kannala–Brandt's distorted angle θ_d = θ·(1 + k1·θ² + k2·θ⁴ + k3·θ⁶ + k4·θ⁸) and its
/// derivative dθ_d/dθ, in f64.
pub fn fisheye_distort(theta: f64, k: [f32; 4]) -> (f64, f64) {
    let [k1, k2, k3, k4] = k.map(f64::from);
    let t2 = theta * theta;
    let poly = 1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)));
    let slope = 1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4)));
    (theta * poly, slope)
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    pub width: u32,
    pub height: u32,
    pub fx: f32,
    pub fy: f32,
    pub cx: f32,
    pub cy: f32,
    /// World → camera (OpenCV axes), a rigid transform.
    pub world_to_camera: Mat4,
    /// Gaussians with camera-space z below `near` are culled (0.2 as in 3DGS).
    pub near: f32,
    pub far: f32,
    /// The projection (pinhole unless set).
    pub model: CameraModel,
}

impl Camera {
    /// A camera with principal point at the image centre and near/far 0.2/1000.
    pub fn new(width: u32, height: u32, fx: f32, fy: f32, world_to_camera: Mat4) -> Self {
        Self {
            width,
            height,
            fx,
            fy,
            cx: width as f32 / 2.0,
            cy: height as f32 / 2.0,
            world_to_camera,
            near: 0.2,
            far: 1000.0,
            model: CameraModel::Pinhole,
        }
    }

    /// The same camera with projection `model`.
    pub fn with_model(self, model: CameraModel) -> Self {
        Self { model, ..self }
    }

    /// The pixel position (centres at +0.5) of camera-space point `q`, or `None` at or behind
    /// the near plane, or where a fisheye's distortion folds back (dθ_d/dθ ≤ 0). Computed in
    /// f64 ([`Camera::project_f64`]), rounded to f32.
    pub fn pixel_of(&self, q: Vec3) -> Option<Vec2> {
        let [u, v] = self.project_f64(q.to_array().map(f64::from))?;
        let pixel = Vec2::new(u as f32, v as f32);
        pixel.is_finite().then_some(pixel)
    }

    /// [`Camera::pixel_of`] in f64, for camera-space `q` in f64.
    pub fn project_f64(&self, q: [f64; 3]) -> Option<[f64; 2]> {
        let [x, y, z] = q;
        if z.is_nan() || z <= f64::from(self.near) {
            return None;
        }
        let (fx, fy, cx, cy) = (f64::from(self.fx), f64::from(self.fy), f64::from(self.cx), f64::from(self.cy));
        match self.model {
            CameraModel::Pinhole => Some([fx * x / z + cx, fy * y / z + cy]),
            CameraModel::Orthographic => Some([fx * x + cx, fy * y + cy]),
            CameraModel::Fisheye { k } => {
                let (_, _, _, g) = fisheye_angles(x, y, z, k)?;
                Some([fx * g * x + cx, fy * g * y + cy])
            }
        }
    }

    /// Focal length in pixels for a horizontal field of view (radians) over `width` pixels.
    pub fn focal_from_fov(fov: f32, width: u32) -> f32 {
        width as f32 / (2.0 * (fov / 2.0).tan())
    }

    /// Camera at `eye` looking at `target`, with `up` pointing roughly up in the image
    /// (OpenCV: image y goes down, so camera y = -up projected).
    pub fn look_at(width: u32, height: u32, fx: f32, fy: f32, eye: Vec3, target: Vec3, up: Vec3) -> Self {
        let z = (target - eye).normalize_or(Vec3::Z);
        let mut x = z.cross(up);
        if x.length_squared() < 1e-12 {
            x = z.any_orthonormal_vector();
        }
        let x = x.normalize();
        let y = z.cross(x);
        // Rows of the world->camera rotation are the camera axes in world space.
        let r = Mat3::from_cols(x, y, z).transpose();
        let t = -(r * eye);
        let w2c = Mat4::from_cols(r.x_axis.extend(0.0), r.y_axis.extend(0.0), r.z_axis.extend(0.0), t.extend(1.0));
        Self::new(width, height, fx, fy, w2c)
    }

    /// Camera on an orbit around `target`: at `distance`, `azimuth` radians around the up axis
    /// (0 = on the target's +z side), `elevation` radians above the horizon, looking at the
    /// target, horizontal field of view `fov_x` radians. "Up" is world −y, the COLMAP / 3DGS
    /// convention (OpenCV camera axes with y pointing down in the image).
    #[allow(clippy::too_many_arguments)]
    pub fn orbit(
        width: u32,
        height: u32,
        fov_x: f32,
        target: Vec3,
        distance: f32,
        azimuth: f32,
        elevation: f32,
    ) -> Self {
        let up = Vec3::NEG_Y;
        let dir =
            Vec3::new(azimuth.sin() * elevation.cos(), 0.0, azimuth.cos() * elevation.cos()) + up * elevation.sin();
        let f = Self::focal_from_fov(fov_x, width);
        Self::look_at(width, height, f, f, target + dir * distance, target, up)
    }

    /// Camera centre in world space.
    pub fn position(&self) -> Vec3 {
        self.world_to_camera.inverse().w_axis.truncate()
    }

    /// Half-FoV tangents (x, y), used by the pinhole EWA clamp.
    pub fn tan_half_fov(&self) -> (f32, f32) {
        (self.width as f32 / (2.0 * self.fx), self.height as f32 / (2.0 * self.fy))
    }
}
