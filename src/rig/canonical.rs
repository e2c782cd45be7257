//! Canonical Gaussians on a skinned template (issue 12 item 3): Gaussians sampled on the mesh's
//! surface in its bind pose, flat along the surface, each with the skinning influences of the
//! template vertex nearest to it among its triangle's corners (a point on a triangle is closest
//! to one of them unless a far thinner triangle lies over it).

use glam::{Quat, Vec3};

use super::SkinnedMesh;
use crate::error::{Error, Result};
use crate::rng::SplitMix64;
use crate::scene::GaussianScene;

/// Canonical Gaussians and their skinning influences.
#[derive(Clone, Debug)]
pub struct CanonicalGaussians {
    pub scene: GaussianScene,
    /// Per Gaussian, the influences of its nearest template vertex.
    pub joints: Vec<[u32; 4]>,
    pub weights: Vec<[f32; 4]>,
}

/// `count` Gaussians on `mesh`'s triangles, area-weighted, from `seed` (splitmix64): centres
/// uniform on the triangle, rotation taking +z to the triangle's normal, in-plane standard
/// deviations of half the spacing of `count` points over the surface and a tenth of that along
/// the normal, opacity 0.5 (logit 0), SH degree `sh_degree` with DC 0 (grey 0.5).
pub fn gaussians_on_surface(mesh: &SkinnedMesh, count: usize, sh_degree: u32, seed: u64) -> Result<CanonicalGaussians> {
    if sh_degree > 3 {
        return Err(Error::InvalidArgument(format!("SH degree {sh_degree} (0..=3)")));
    }
    let p = |i: u32| mesh.positions.get(i as usize).map(|v| Vec3::from_array(*v));
    let mut triangles = Vec::with_capacity(mesh.indices.len() / 3);
    let mut cumulative = Vec::with_capacity(mesh.indices.len() / 3);
    let mut total = 0.0f64;
    for t in mesh.indices.chunks_exact(3) {
        let (Some(a), Some(b), Some(c)) = (p(t[0]), p(t[1]), p(t[2])) else {
            return Err(Error::InvalidArgument(format!("template triangle {t:?} names a missing vertex")));
        };
        let area = 0.5 * f64::from((b - a).cross(c - a).length());
        if area.is_finite() && area > 0.0 {
            total += area;
            triangles.push(([t[0], t[1], t[2]], [a, b, c]));
            cumulative.push(total);
        }
    }
    if triangles.is_empty() {
        return Err(Error::InvalidArgument("the template has no triangle of nonzero area".into()));
    }
    let sigma = (0.5 * (total / count.max(1) as f64).sqrt()) as f32;
    let k3 = 3 * crate::scene::sh_coeffs(sh_degree);
    let mut scene = GaussianScene { sh_degree, ..GaussianScene::default() };
    let (mut joints, mut weights) = (Vec::with_capacity(count), Vec::with_capacity(count));
    let mut rng = SplitMix64(seed);
    for _ in 0..count {
        let r = rng.next_f64() * total;
        let k = cumulative.partition_point(|&c| c < r).min(triangles.len() - 1);
        let (ids, [a, b, c]) = triangles[k];
        let (mut u, mut v) = (rng.next_f64() as f32, rng.next_f64() as f32);
        if u + v > 1.0 {
            (u, v) = (1.0 - u, 1.0 - v);
        }
        let bary = [1.0 - u - v, u, v];
        scene.means.push((a + u * (b - a) + v * (c - a)).to_array());
        let normal = (b - a).cross(c - a).normalize();
        let q = Quat::from_rotation_arc(Vec3::Z, normal);
        scene.quats.push([q.w, q.x, q.y, q.z]);
        scene.log_scales.push([sigma.ln(), sigma.ln(), (0.1 * sigma).ln()]);
        scene.opacity_logits.push(0.0);
        scene.sh.extend(std::iter::repeat_n(0.0, k3));
        let corner = (0..3).max_by(|&x, &y| bary[x].total_cmp(&bary[y])).unwrap_or(0);
        let vertex = ids[corner] as usize;
        joints.push(mesh.joints[vertex]);
        weights.push(mesh.weights[vertex]);
    }
    Ok(CanonicalGaussians { scene, joints, weights })
}
