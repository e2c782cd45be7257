//! The viewer's camera: orbit (around a target) and fly (free look and movement), plus the
//! fixed views of a cameras.json to jump to. Pure state and arithmetic, no window code, so
//! the unit tests below check it without a display. World up is −y (COLMAP / 3DGS), the
//! convention of [`Camera::orbit`].

use glam::Vec3;

use crate::camera::Camera;
use crate::io::resized_camera;

/// How mouse and keys move the camera.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// Drag rotates around the target, the wheel zooms, right-drag pans.
    Orbit,
    /// Drag looks around, W/A/S/D/Q/E move, the wheel changes the speed.
    Fly,
}

const UP: Vec3 = Vec3::NEG_Y;
/// Elevation stays this far from ±90° (the look-at frame degenerates at the poles).
const MAX_ELEVATION: f32 = 89.0 * std::f32::consts::PI / 180.0;
/// Radians per pixel of drag.
const TURN_PER_PIXEL: f32 = 0.005;

/// The free camera: its eye, where it looks (azimuth/elevation of the direction from the target
/// to the eye, as [`Camera::orbit`] takes them), the orbit distance in front of it, its focal
/// length per pixel of image height, and, while a cameras.json view is shown unmoved, that view.
#[derive(Clone, Debug)]
pub struct CameraRig {
    pub mode: Mode,
    pub eye: Vec3,
    pub azimuth: f32,
    pub elevation: f32,
    pub distance: f32,
    /// fy / height (square pixels: fx = fy).
    pub focal_per_height: f32,
    /// Units per second in fly mode.
    pub speed: f32,
    /// A view shown exactly (cameras.json), until the first move.
    pub fixed: Option<Camera>,
}

/// Unit vector from the target towards the eye for azimuth/elevation (as [`Camera::orbit`]).
fn back_dir(azimuth: f32, elevation: f32) -> Vec3 {
    Vec3::new(azimuth.sin() * elevation.cos(), 0.0, azimuth.cos() * elevation.cos()) + UP * elevation.sin()
}

impl CameraRig {
    /// An orbit around `target` like [`Camera::orbit`] (`fov_x` radians over `width` pixels of a
    /// `width` x `height` image).
    pub fn orbit(
        target: Vec3,
        distance: f32,
        azimuth: f32,
        elevation: f32,
        fov_x: f32,
        width: u32,
        height: u32,
    ) -> Self {
        let elevation = elevation.clamp(-MAX_ELEVATION, MAX_ELEVATION);
        let f = Camera::focal_from_fov(fov_x, width);
        Self {
            mode: Mode::Orbit,
            eye: target + back_dir(azimuth, elevation) * distance,
            azimuth,
            elevation,
            distance,
            focal_per_height: f / height.max(1) as f32,
            speed: distance.max(1e-6),
            fixed: None,
        }
    }

    /// The rig that shows `view` (a cameras.json camera) exactly until it is moved; then it
    /// continues from the view's eye and viewing direction (its roll is dropped), orbiting a
    /// point `distance` ahead.
    pub fn from_view(view: &Camera, distance: f32) -> Self {
        let c2w = view.world_to_camera.inverse();
        let eye = c2w.w_axis.truncate();
        let forward = c2w.z_axis.truncate().normalize_or(Vec3::Z);
        let back = -forward;
        let elevation = (-back.y).clamp(-1.0, 1.0).asin().clamp(-MAX_ELEVATION, MAX_ELEVATION);
        let azimuth = back.x.atan2(back.z);
        Self {
            mode: Mode::Orbit,
            eye,
            azimuth,
            elevation,
            distance,
            focal_per_height: view.fy / view.height.max(1) as f32,
            speed: distance.max(1e-6),
            fixed: Some(*view),
        }
    }

    pub fn forward(&self) -> Vec3 {
        -back_dir(self.azimuth, self.elevation)
    }

    pub fn target(&self) -> Vec3 {
        self.eye + self.forward() * self.distance
    }

    /// The camera for a `width` x `height` image: the fixed view rescaled to that size (as
    /// `vksplat render --camera --width --height` does), else the rig's look-at camera.
    pub fn camera(&self, width: u32, height: u32) -> Camera {
        if let Some(view) = &self.fixed {
            return resized_camera(view, width, height);
        }
        let f = self.focal_per_height * height as f32;
        let near_far = (self.fixed_near(), 1000.0f32.max(self.distance * 100.0));
        let mut cam = Camera::look_at(width, height, f, f, self.eye, self.eye + self.forward(), UP);
        (cam.near, cam.far) = near_far;
        cam
    }

    /// The near plane: 3DGS's 0.2, smaller for scenes viewed from closer than 2 units.
    fn fixed_near(&self) -> f32 {
        0.2f32.min(self.distance * 0.1).max(1e-4)
    }

    fn unfix(&mut self) {
        self.fixed = None;
    }

    /// A mouse drag by (dx, dy) pixels with the primary button: orbit around the target, or
    /// look around (fly).
    pub fn rotate(&mut self, dx: f32, dy: f32) {
        let target = self.target();
        self.unfix();
        self.azimuth -= dx * TURN_PER_PIXEL;
        self.elevation = (self.elevation + dy * TURN_PER_PIXEL).clamp(-MAX_ELEVATION, MAX_ELEVATION);
        if self.mode == Mode::Orbit {
            self.eye = target - self.forward() * self.distance;
        }
    }

    /// A drag by (dx, dy) pixels with the secondary button: moves eye and target in the image
    /// plane, the target following the cursor.
    pub fn pan(&mut self, dx: f32, dy: f32, height: u32) {
        self.unfix();
        let forward = self.forward();
        let right = forward.cross(UP).normalize_or(Vec3::X);
        let down = forward.cross(right);
        // At the target's distance one pixel spans distance / f world units.
        let per_pixel = self.distance / (self.focal_per_height * height.max(1) as f32);
        self.eye += (-right * dx - down * dy) * per_pixel;
    }

    /// Wheel by `steps` (positive: towards the scene): orbit zooms (distance × 0.9^steps,
    /// keeping the target), fly changes the speed.
    pub fn scroll(&mut self, steps: f32) {
        match self.mode {
            Mode::Orbit => {
                let target = self.target();
                self.unfix();
                self.distance = (self.distance * 0.9f32.powf(steps)).clamp(1e-4, 1e7);
                self.eye = target - self.forward() * self.distance;
            }
            Mode::Fly => self.speed = (self.speed * 1.2f32.powf(steps)).clamp(1e-5, 1e7),
        }
    }

    /// Fly movement for `dt` seconds: `along` (+forward), `side` (+right), `lift` (+up).
    pub fn fly(&mut self, along: f32, side: f32, lift: f32, dt: f32) {
        if along == 0.0 && side == 0.0 && lift == 0.0 {
            return;
        }
        self.unfix();
        let forward = self.forward();
        let right = forward.cross(UP).normalize_or(Vec3::X);
        let step = (forward * along + right * side + UP * lift) * self.speed * dt;
        self.eye += step;
    }

    pub fn toggle_mode(&mut self) {
        self.mode = match self.mode {
            Mode::Orbit => Mode::Fly,
            Mode::Fly => Mode::Orbit,
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn max_diff(a: glam::Mat4, b: glam::Mat4) -> f32 {
        a.to_cols_array().iter().zip(b.to_cols_array()).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
    }

    fn close(a: Vec3, b: Vec3, tol: f32) -> bool {
        (a - b).abs().max_element() <= tol * (1.0 + a.abs().max_element())
    }

    #[test]
    fn orbit_rig_is_camera_orbit() {
        let (t, d, az, el, fov) = (Vec3::new(0.3, -0.2, 1.5), 4.0, 0.7, 0.3, 1.0);
        let want = Camera::orbit(320, 200, fov, t, d, az, el);
        let got = CameraRig::orbit(t, d, az, el, fov, 320, 200).camera(320, 200);
        assert!(max_diff(got.world_to_camera, want.world_to_camera) < 1e-5);
        assert!((got.fx - want.fx).abs() < 1e-3 && (got.fy - want.fy).abs() < 1e-3);
    }

    #[test]
    fn fixed_view_is_shown_exactly_then_continues_from_its_eye_and_direction() {
        let view = Camera::orbit(200, 100, 1.2, Vec3::new(1.0, 2.0, 3.0), 5.0, -0.4, 0.2);
        let rig = CameraRig::from_view(&view, 5.0);
        let shown = rig.camera(200, 100);
        assert_eq!(shown.world_to_camera, view.world_to_camera);
        assert_eq!((shown.fx, shown.fy, shown.cx, shown.cy), (view.fx, view.fy, view.cx, view.cy));
        // Resizing rescales the intrinsics as `vksplat render --width --height` does.
        let big = rig.camera(400, 300);
        assert_eq!((big.fx, big.fy), (view.fx * 2.0, view.fy * 3.0));
        // The first (zero) move keeps eye and direction: the free camera equals the view here
        // (a view without roll).
        let mut moved = rig.clone();
        moved.rotate(0.0, 0.0);
        let free = moved.camera(200, 100);
        assert!(max_diff(free.world_to_camera, view.world_to_camera) < 1e-4);
        assert!(close(moved.target(), Vec3::new(1.0, 2.0, 3.0), 1e-4));
    }

    #[test]
    fn orbit_rotation_and_zoom_keep_the_target() {
        let mut rig = CameraRig::orbit(Vec3::new(1.0, 0.0, -2.0), 3.0, 0.1, 0.2, 1.0, 640, 480);
        let t = rig.target();
        rig.rotate(120.0, -40.0);
        assert!(close(rig.target(), t, 1e-5));
        assert!(((rig.eye - t).length() - 3.0).abs() < 1e-4);
        rig.scroll(2.0);
        assert!(close(rig.target(), t, 1e-5));
        assert!(((rig.eye - t).length() - 3.0 * 0.81).abs() < 1e-4);
        // Elevation stops short of the pole.
        rig.rotate(0.0, 1e6);
        assert!(rig.elevation <= MAX_ELEVATION && rig.camera(64, 64).world_to_camera.is_finite());
    }

    #[test]
    fn fly_moves_along_the_view_and_mode_switches_keep_the_camera() {
        let mut rig = CameraRig::orbit(Vec3::ZERO, 2.0, 0.0, 0.0, 1.0, 100, 100);
        rig.toggle_mode();
        assert_eq!(rig.mode, Mode::Fly);
        let before = rig.camera(100, 100);
        rig.toggle_mode();
        rig.toggle_mode();
        assert_eq!(rig.camera(100, 100).world_to_camera, before.world_to_camera);
        let eye = rig.eye;
        rig.fly(1.0, 0.0, 0.0, 0.5);
        assert!(close(rig.eye, eye + rig.forward() * rig.speed * 0.5, 1e-5));
        // Looking around in fly mode turns in place.
        let eye = rig.eye;
        rig.rotate(50.0, 10.0);
        assert_eq!(rig.eye, eye);
        // Panning moves the eye across the view, never along it.
        let f = rig.forward();
        let eye = rig.eye;
        rig.pan(10.0, -7.0, 100);
        assert!((rig.eye - eye).dot(f).abs() < 1e-5 && (rig.eye - eye).length() > 0.0);
    }
}
