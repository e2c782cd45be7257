//! Random initial points for datasets without a point cloud (NeRF-synthetic, instant-ngp).
//!
//! 3DGS draws 100 000 points uniformly in the cube [−1.3, 1.3]³ for NeRF-synthetic, which
//! only suits that dataset's scale. Here points are drawn uniformly in the ball of
//! `Dataset::normalization` (centre = mean camera centre, radius = 1.1 × the largest
//! distance of a camera from it), keeping only points that at least one training camera sees
//! (in front of it beyond `near` and inside its image): the part of the camera-centre ball
//! that lies in the union of the frusta. After 64·n tries the rest is filled with points of
//! the ball unfiltered (possible only when the cameras see little of it, e.g. all facing
//! outwards), so exactly `n` points come back. Colours are mid-grey (128), which is what
//! 3DGS's random SH DC of at most 1/255 amounts to.

use glam::Vec3;

use super::{Dataset, PointCloud};
use crate::camera::Camera;

/// Initial positions come from the engine's SplitMix64.
struct Rng(crate::rng::SplitMix64);

impl Rng {
    fn next_u64(&mut self) -> u64 {
        self.0.next_u64()
    }

    /// Uniform in [-1, 1).
    fn signed(&mut self) -> f32 {
        ((self.next_u64() >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
    }

    /// A point uniform in the unit ball.
    fn in_ball(&mut self) -> Vec3 {
        loop {
            let p = Vec3::new(self.signed(), self.signed(), self.signed());
            if p.length_squared() <= 1.0 {
                return p;
            }
        }
    }
}

fn sees(cam: &Camera, p: Vec3) -> bool {
    let q = cam.world_to_camera.transform_point3(p);
    if !(q.z > cam.near && q.z < cam.far) {
        return false;
    }
    cam.pixel_of(q).is_some_and(|p| p.x >= 0.0 && p.y >= 0.0 && p.x < cam.width as f32 && p.y < cam.height as f32)
}

/// `n` random points inside the training cameras' frusta (see the module doc), the same for
/// the same dataset and `seed`.
pub fn random_points_in_frusta(dataset: &Dataset, n: usize, seed: u64) -> PointCloud {
    let mut cams: Vec<&Camera> = dataset.train_views().map(|v| &v.camera).collect();
    if cams.is_empty() {
        cams = dataset.cameras.iter().map(|v| &v.camera).collect();
    }
    let Dataset { normalization: norm, .. } = dataset;
    let mut rng = Rng(crate::rng::SplitMix64(seed ^ 0x5EED_F1A1_u64));
    let mut positions = Vec::with_capacity(n);
    let max_tries = n.saturating_mul(64);
    let mut tries = 0usize;
    // Start each visibility search at the camera that saw the last point: neighbouring
    // samples are often seen by the same camera.
    let mut last = 0usize;
    while positions.len() < n && tries < max_tries {
        tries += 1;
        let p = norm.center + rng.in_ball() * norm.radius;
        if let Some(k) = (0..cams.len()).map(|k| (last + k) % cams.len()).find(|&k| sees(cams[k], p)) {
            last = k;
            positions.push(p.to_array());
        }
    }
    while positions.len() < n {
        positions.push((norm.center + rng.in_ball() * norm.radius).to_array());
    }
    PointCloud { colors: vec![[128; 3]; n], positions }
}
