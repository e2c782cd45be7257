//! Depth-prior losses (`train --depth`) and their gradients, in f64: the definitions the
//! trainer's depth loss follows.
//!
//! **Rendered quantity.** The renderer gives per pixel the normalised expected depth
//! `D = Σ w·z / Σ w` and the alpha `A = Σ w`. The unnormalised expected depth is
//! `Σ w·z = A·D` ([`unnormalised_depth`]), exact. For a disparity (inverse-depth) prior the
//! loss compares `A / D` ([`inverse_depth`]; 0 where `D ≤ 0`, i.e. nothing was rendered), the
//! inverse depth of the blended surface weighted by its coverage: equal to the expected inverse
//! depth `Σ w / z` when one depth dominates a pixel (the common case after training), and
//! cheaper (no extra renderer channel). It is not `Σ w / z` where Gaussians at different depths
//! share a pixel. For a depth prior the loss compares `D`.
//!
//! **Valid pixels**: where the prior is > 0 (and the dataset mask keeps the pixel).
//!
//! - [`pearson`] (FSGS): `1 − r(R, P)` over the valid pixels, with
//!   `r = Σ r̃ p̃ / sqrt((Σ r̃² + n·ε) · Σ p̃²)` (centred values, `ε = PEARSON_EPS`). Where
//!   `r` is undefined it is defined so: fewer than 2 valid pixels or a constant prior (no
//!   information): loss 0, gradient 0; a constant render: `r = 0` (loss 1) and a finite
//!   gradient towards the prior's shape, from the `ε` floor. Never NaN.
//! - [`patch_pearson`] (DNGaussian / SparseGS): the global term plus the mean of `1 − r` over
//!   the square patches of a non-overlapping grid (side 5..=17 px and grid offset drawn from the
//!   seed and iteration, [`patch_layout`]); each patch is normalised by its own mean and
//!   spread, which Pearson's correlation does. Patches with no defined `r` (as above) count 0.
//! - [`aligned`] (Inria 2024): mean over all pixels of `mask · |R − (scale·P + offset)|` with
//!   `R` the inverse depth and the prior mapped to inverse depth by a per-image scale and
//!   offset ([`fit_scale_offset`], or `depth_params.json`).

use crate::rng::SplitMix64;

/// The render-variance floor of [`pearson`] (depth units squared per pixel).
pub const PEARSON_EPS: f64 = 1e-12;
/// Patch sides of [`patch_pearson`] (DNGaussian's range).
pub const PATCH_SIDES: std::ops::RangeInclusive<u32> = 5..=17;

/// Which quantity the prior holds (`--depth-kind`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PriorKind {
    /// Relative inverse depth (monocular estimators: Depth Anything, DPT, MiDaS).
    Disparity,
    /// Depth along the optical axis (any scale for the Pearson losses).
    Depth,
}

/// `Σ w·z = A·D` per pixel.
pub fn unnormalised_depth(depth: &[f64], alpha: &[f64]) -> Vec<f64> {
    depth.iter().zip(alpha).map(|(d, a)| d * a).collect()
}

/// `A / D` per pixel (module docs), 0 where `D ≤ 0`.
pub fn inverse_depth(depth: &[f64], alpha: &[f64]) -> Vec<f64> {
    depth.iter().zip(alpha).map(|(&d, &a)| if d > 0.0 { a / d } else { 0.0 }).collect()
}

/// The rendered quantity compared with a prior of `kind`.
pub fn rendered(kind: PriorKind, depth: &[f64], alpha: &[f64]) -> Vec<f64> {
    match kind {
        PriorKind::Disparity => inverse_depth(depth, alpha),
        PriorKind::Depth => depth.to_vec(),
    }
}

/// A gradient `dL/dR` taken back to `(dL/dD, dL/dA)` for [`rendered`].
pub fn rendered_backward(kind: PriorKind, depth: &[f64], alpha: &[f64], grad: &[f64]) -> (Vec<f64>, Vec<f64>) {
    match kind {
        PriorKind::Depth => (grad.to_vec(), vec![0.0; grad.len()]),
        PriorKind::Disparity => depth
            .iter()
            .zip(alpha)
            .zip(grad)
            .map(|((&d, &a), &g)| if d > 0.0 { (-g * a / (d * d), g / d) } else { (0.0, 0.0) })
            .unzip(),
    }
}

/// `1 − r` over the pixels where `valid` holds, and `dL/dR` (0 elsewhere); see the module docs.
pub fn pearson(r: &[f64], prior: &[f64], valid: &[bool]) -> (f64, Vec<f64>) {
    let mut grad = vec![0.0; r.len()];
    let loss = pearson_into(r, prior, &(0..r.len()).filter(|&i| valid[i]).collect::<Vec<_>>(), 1.0, &mut grad);
    (loss, grad)
}

/// `1 − r` over the pixels `idx`, adding `scale · dL/dR` into `grad`.
fn pearson_into(r: &[f64], prior: &[f64], idx: &[usize], scale: f64, grad: &mut [f64]) -> f64 {
    let n = idx.len() as f64;
    if idx.len() < 2 {
        return 0.0;
    }
    let mr = idx.iter().map(|&i| r[i]).sum::<f64>() / n;
    let mp = idx.iter().map(|&i| prior[i]).sum::<f64>() / n;
    let (mut srr, mut spp, mut srp) = (0.0, 0.0, 0.0);
    for &i in idx {
        let (a, b) = (r[i] - mr, prior[i] - mp);
        srr += a * a;
        spp += b * b;
        srp += a * b;
    }
    if spp <= 0.0 {
        return 0.0;
    }
    let srr = srr + n * PEARSON_EPS;
    let q = (srr * spp).sqrt();
    let corr = srp / q;
    for &i in idx {
        let dr = (prior[i] - mp) / q - corr * (r[i] - mr) / srr;
        grad[i] -= scale * dr;
    }
    1.0 - corr
}

/// The patch grid of one iteration: `(side, offset x, offset y)`, side in [`PATCH_SIDES`],
/// offsets in `0..side`.
pub fn patch_layout(seed: u64, iteration: u32) -> (u32, u32, u32) {
    let mut rng = SplitMix64(seed ^ 0xD3E7_0000_0000_0000 ^ u64::from(iteration).wrapping_mul(0x9E37_79B9));
    let sides = PATCH_SIDES.end() - PATCH_SIDES.start() + 1;
    let side = PATCH_SIDES.start() + rng.next_u32() % sides;
    (side, rng.next_u32() % side, rng.next_u32() % side)
}

/// The pixel indices of each whole patch of the grid `(side, ox, oy)` over `width × height`
/// that holds any valid pixel, valid pixels only, patches in row-major order.
pub fn patches(width: u32, height: u32, layout: (u32, u32, u32), valid: &[bool]) -> Vec<Vec<usize>> {
    let (s, ox, oy) = layout;
    let mut out = Vec::new();
    let mut y0 = oy;
    while y0 + s <= height {
        let mut x0 = ox;
        while x0 + s <= width {
            let idx: Vec<usize> = (y0..y0 + s)
                .flat_map(|y| (x0..x0 + s).map(move |x| (y * width + x) as usize))
                .filter(|&i| valid[i])
                .collect();
            if !idx.is_empty() {
                out.push(idx);
            }
            x0 += s;
        }
        y0 += s;
    }
    out
}

/// `global · (1 − r) + local · mean over patches (1 − r_patch)` and its gradient (module
/// docs); no patch: the local term is 0.
#[allow(clippy::too_many_arguments)]
pub fn patch_pearson(
    r: &[f64],
    prior: &[f64],
    valid: &[bool],
    width: u32,
    height: u32,
    layout: (u32, u32, u32),
    global: f64,
    local: f64,
) -> (f64, Vec<f64>) {
    let mut grad = vec![0.0; r.len()];
    let all: Vec<usize> = (0..r.len()).filter(|&i| valid[i]).collect();
    let mut loss = global * pearson_into(r, prior, &all, global, &mut grad);
    let list = patches(width, height, layout, valid);
    if !list.is_empty() {
        let w = local / list.len() as f64;
        for idx in &list {
            loss += w * pearson_into(r, prior, idx, w, &mut grad);
        }
    }
    (loss, grad)
}

/// Mean over all pixels of `valid · |R − (scale·P + offset)|` and its gradient (sign, 0 at 0).
pub fn aligned(r: &[f64], prior: &[f64], valid: &[bool], scale: f64, offset: f64) -> (f64, Vec<f64>) {
    let n = r.len().max(1) as f64;
    let mut loss = 0.0;
    let grad = (0..r.len())
        .map(|i| {
            if !valid[i] {
                return 0.0;
            }
            let e = r[i] - (scale * prior[i] + offset);
            loss += e.abs();
            if e > 0.0 {
                1.0 / n
            } else if e < 0.0 {
                -1.0 / n
            } else {
                0.0
            }
        })
        .collect();
    (loss / n, grad)
}

/// Inria's `depth_l1_weight` schedule: `exp` of the linear interpolation of `ln 1.0` and
/// `ln 0.01` over `iteration / total` (clamped to [0, 1]).
pub fn aligned_weight(iteration: u32, total: u32) -> f64 {
    let t = if total == 0 { 1.0 } else { (f64::from(iteration) / f64::from(total)).clamp(0.0, 1.0) };
    (0.01f64.ln() * t).exp()
}

/// Inria's `make_depth_scale.py` fit: `scale = s_t / s_p`, `offset = m_t − m_p·scale` with `m`
/// the median and `s` the mean absolute deviation from it, of the prior samples `p` and the
/// target inverse depths `t` (pairs at the same pixels). `None` when fewer than 2 pairs or
/// either spread is 0.
pub fn fit_scale_offset(p: &[f64], t: &[f64]) -> Option<(f64, f64)> {
    if p.len() < 2 || p.len() != t.len() {
        return None;
    }
    let median = |v: &[f64]| {
        let mut s = v.to_vec();
        s.sort_by(f64::total_cmp);
        let k = s.len();
        if k % 2 == 1 {
            s[k / 2]
        } else {
            0.5 * (s[k / 2 - 1] + s[k / 2])
        }
    };
    let (mp, mt) = (median(p), median(t));
    let sp = p.iter().map(|x| (x - mp).abs()).sum::<f64>() / p.len() as f64;
    let st = t.iter().map(|x| (x - mt).abs()).sum::<f64>() / t.len() as f64;
    if !(sp > 0.0 && st > 0.0) {
        return None;
    }
    let scale = st / sp;
    Some((scale, mt - mp * scale))
}
