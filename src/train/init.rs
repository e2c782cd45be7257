//! Initial Gaussians from a point cloud, as the 3DGS trainer makes them: one Gaussian per
//! point, isotropic with σ = sqrt(mean squared distance to its 3 nearest neighbours)
//! (simple-knn's `distCUDA2`, floored at 1e-7), identity rotation, opacity 0.1, SH DC from the
//! point colour and higher coefficients zero.

use std::collections::HashMap;

use crate::dataset::PointCloud;
use crate::error::{Error, Result};
use crate::reference::sh::SH_C0;
use crate::scene::{sh_coeffs, GaussianScene};

/// The scene for `points` with room for SH up to `sh_degree`.
pub fn scene_from_points(points: &PointCloud, sh_degree: u32) -> Result<GaussianScene> {
    if points.is_empty() {
        return Err(Error::InvalidArgument("cannot initialise a scene from zero points".into()));
    }
    if sh_degree > 3 {
        return Err(Error::InvalidArgument(format!("SH degree {sh_degree} (0..=3 supported)")));
    }
    if let Some(i) = points.positions.iter().position(|p| p.iter().any(|v| !v.is_finite())) {
        return Err(Error::InvalidArgument(format!("point {i} has a non-finite position")));
    }
    let dist2 = mean_sq_dist_to_3_nearest(&points.positions);
    let k = sh_coeffs(sh_degree);
    let n = points.len();
    let mut sh = vec![0.0f32; n * k * 3];
    for (i, rgb) in points.colors.iter().enumerate().take(n) {
        for c in 0..3 {
            sh[i * k * 3 + c] = ((f64::from(rgb[c]) / 255.0 - 0.5) / SH_C0) as f32;
        }
    }
    let opacity_logit = (0.1f64 / 0.9).ln() as f32;
    Ok(GaussianScene {
        means: points.positions.clone(),
        log_scales: dist2.iter().map(|d| [(d.max(1e-7).sqrt().ln()) as f32; 3]).collect(),
        quats: vec![[1.0, 0.0, 0.0, 0.0]; n],
        opacity_logits: vec![opacity_logit; n],
        sh_degree,
        sh,
        extra: Vec::new(),
    })
}

/// 2DGS initial surfels from points (2DGS `create_from_pcd`): as [`scene_from_points`] but
/// the kNN scale on the two tangent axes only (`log_scales[i][2]` = 0, ignored, as
/// `io::load_ply_as` sets it) and a random rotation: a quaternion with components uniform in
/// [0, 1) (normalised where it is used), from `seed`.
pub fn surfels_from_points(points: &PointCloud, sh_degree: u32, seed: u64) -> Result<GaussianScene> {
    let mut scene = scene_from_points(points, sh_degree)?;
    let mut rng = crate::rng::SplitMix64(seed ^ 0x2D65_u64);
    for (s, q) in scene.log_scales.iter_mut().zip(scene.quats.iter_mut()) {
        s[2] = 0.0;
        *q = [0; 4].map(|_| rng.next_f64() as f32);
        // A degenerate (all-zero) draw would have no rotation: fall back to the identity.
        if q.iter().all(|&v| v < 1e-6) {
            *q = [1.0, 0.0, 0.0, 0.0];
        }
    }
    Ok(scene)
}

/// For each point, the mean squared distance to its 3 nearest other points (fewer when the
/// cloud has fewer than 4 points; 0 for a single point), by a uniform grid search.
pub fn mean_sq_dist_to_3_nearest(points: &[[f32; 3]]) -> Vec<f64> {
    let n = points.len();
    if n < 2 {
        return vec![0.0; n];
    }
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in points {
        for a in 0..3 {
            lo[a] = lo[a].min(f64::from(p[a]));
            hi[a] = hi[a].max(f64::from(p[a]));
        }
    }
    // About 2 points per cell for a cloud filling its box; at least a tiny positive size.
    let volume: f64 = (0..3).map(|a| (hi[a] - lo[a]).max(1e-9)).product();
    let cell = (2.0 * volume / n as f64).cbrt().max(1e-9);
    let key = |p: &[f32; 3]| -> [i64; 3] { [0, 1, 2].map(|a| ((f64::from(p[a]) - lo[a]) / cell).floor() as i64) };
    let mut grid: HashMap<[i64; 3], Vec<u32>> = HashMap::new();
    for (i, p) in points.iter().enumerate() {
        grid.entry(key(p)).or_default().push(i as u32);
    }
    let want = 3.min(n - 1);
    points
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let c = key(p);
            let mut best: Vec<f64> = Vec::with_capacity(want + 1);
            let mut ring = 0i64;
            loop {
                // Visit the shell of cells at Chebyshev distance `ring`.
                for dx in -ring..=ring {
                    for dy in -ring..=ring {
                        for dz in -ring..=ring {
                            if dx.abs().max(dy.abs()).max(dz.abs()) != ring {
                                continue;
                            }
                            let Some(list) = grid.get(&[c[0] + dx, c[1] + dy, c[2] + dz]) else { continue };
                            for &j in list {
                                if j as usize == i {
                                    continue;
                                }
                                let q = &points[j as usize];
                                let d: f64 = (0..3).map(|a| (f64::from(p[a]) - f64::from(q[a])).powi(2)).sum();
                                if best.len() < want || d < best[want - 1] {
                                    let at = best.partition_point(|&b| b <= d);
                                    best.insert(at, d);
                                    best.truncate(want);
                                }
                            }
                        }
                    }
                }
                // Points beyond this ring are at least `ring * cell` away.
                let reach = ring as f64 * cell;
                if best.len() == want && best[want - 1] <= reach * reach {
                    break;
                }
                ring += 1;
                if ring > 1 << 20 {
                    break;
                }
            }
            best.iter().sum::<f64>() / best.len().max(1) as f64
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn knn_matches_brute_force() {
        let mut s = 12345u64;
        let mut next = || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((s >> 33) as f64 / (1u64 << 31) as f64) as f32
        };
        let pts: Vec<[f32; 3]> = (0..500).map(|_| [next() * 10.0, next(), next() * 0.1]).collect();
        let fast = mean_sq_dist_to_3_nearest(&pts);
        for (i, p) in pts.iter().enumerate() {
            let mut d: Vec<f64> = pts
                .iter()
                .enumerate()
                .filter(|(j, _)| *j != i)
                .map(|(_, q)| (0..3).map(|a| (f64::from(p[a]) - f64::from(q[a])).powi(2)).sum())
                .collect();
            d.sort_by(f64::total_cmp);
            let want = (d[0] + d[1] + d[2]) / 3.0;
            assert!((fast[i] - want).abs() <= 1e-12 * want.max(1e-30), "point {i}: {} vs {want}", fast[i]);
        }
    }

    #[test]
    fn init_scene_follows_3dgs() {
        let cloud = PointCloud {
            positions: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            colors: vec![[255, 128, 0]; 4],
        };
        let scene = scene_from_points(&cloud, 3).unwrap();
        scene.validate().unwrap();
        // Point 0's 3 nearest are all at distance 1: sigma = 1, log 0.
        assert!(scene.log_scales[0].iter().all(|v| v.abs() < 1e-6));
        assert!((1.0 / (1.0 + (-f64::from(scene.opacity_logits[0])).exp()) - 0.1).abs() < 1e-6);
        let dc = scene.sh_of(0);
        assert!((0.5 + SH_C0 * f64::from(dc[0]) - 1.0).abs() < 1e-6);
        assert!(dc[3..].iter().all(|v| *v == 0.0));
        assert!(scene_from_points(&PointCloud { positions: vec![], colors: vec![] }, 3).is_err());
    }
}
