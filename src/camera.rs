//! `Camera`: a pinhole camera in the OpenCV convention (x right, y down, z forward).
//! Pixel (i, j) has its centre at (i + 0.5, j + 0.5); a camera-space point (x, y, z) lands at
//! (fx·x/z + cx, fy·y/z + cy).

use glam::{Mat3, Mat4, Vec3};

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

    /// Half-FoV tangents (x, y), used by the EWA clamp.
    pub fn tan_half_fov(&self) -> (f32, f32) {
        (self.width as f32 / (2.0 * self.fx), self.height as f32 / (2.0 * self.fy))
    }
}
