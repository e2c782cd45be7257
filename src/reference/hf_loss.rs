//! The high-frequency loss (`train --lambda-hf`): an L1 between the detail bands of an
//! orthonormal Haar wavelet pyramid of the render and of the target, so training is pulled
//! towards the target's edges and texture and not only its mean colour (AdaptSplat's
//! frequency-preserving aim, as a loss).
//!
//! Definition (what the GPU pass, glsl/train/hf_*.comp, computes): D = render − target
//! (interleaved RGB). Level 0 works on D, level l + 1 on the LL band of level l. At each level
//! the image is cut into 2×2 blocks (a b / c d; an odd last row or column is left out at that
//! level) with bands
//!   LL = (a + b + c + d)/2, LH = (a + b − c − d)/2, HL = (a − b + c − d)/2, HH = (a − b − c + d)/2
//! per channel. A block is valid when all four of its values are: at level 0 every pixel kept by
//! the mask, above when all four child blocks are valid (so masked-out pixels never make
//! edges). With B_l valid blocks at level l,
//!   L_hf = (1/L) · Σ_l [B_l > 0] · (1 / (9 B_l)) · Σ_{valid blocks, channels} |LH| + |HL| + |HH|,
//! the mean absolute detail coefficient per level, averaged over the L levels. Its gradient is
//! the adjoint of the pyramid applied to sign(coefficient) / (9 B_l L), with sign(0) = 0.

/// A loss and its gradient with respect to the render (interleaved RGB, like the images).
pub struct HfReference {
    pub loss: f64,
    pub grad: Vec<f64>,
    /// Valid blocks per level.
    pub blocks: Vec<usize>,
}

/// [`hf_loss_f64`] on f32 images.
pub fn hf_loss(
    rendered: &[f32],
    target: &[f32],
    mask: Option<&[bool]>,
    width: usize,
    height: usize,
    levels: u32,
) -> HfReference {
    let r: Vec<f64> = rendered.iter().map(|&v| f64::from(v)).collect();
    let t: Vec<f64> = target.iter().map(|&v| f64::from(v)).collect();
    hf_loss_f64(&r, &t, mask, width, height, levels)
}

/// The loss of the module docs over `levels` levels (≥ 1); `mask` (`true` = keep) has one entry
/// per pixel.
pub fn hf_loss_f64(
    rendered: &[f64],
    target: &[f64],
    mask: Option<&[bool]>,
    width: usize,
    height: usize,
    levels: u32,
) -> HfReference {
    let n = width * height;
    assert_eq!(rendered.len(), 3 * n);
    assert_eq!(target.len(), 3 * n);
    assert!(levels >= 1);
    // Level inputs: values (3 per texel), validity, size.
    let mut values: Vec<Vec<f64>> = vec![rendered.iter().zip(target).map(|(r, t)| r - t).collect()];
    let mut valid: Vec<Vec<bool>> = vec![(0..n).map(|i| mask.is_none_or(|m| m[i])).collect()];
    let mut sizes = vec![(width, height)];
    let mut coefficient_sums = Vec::new();
    let mut blocks = Vec::new();
    for l in 0..levels as usize {
        let (w, h) = sizes[l];
        let (bw, bh) = (w / 2, h / 2);
        let mut ll = vec![0.0; 3 * bw * bh];
        let mut ok = vec![false; bw * bh];
        let mut sum = 0.0;
        let mut count = 0;
        for by in 0..bh {
            for bx in 0..bw {
                let at = |dx: usize, dy: usize| (2 * by + dy) * w + 2 * bx + dx;
                let kids = [at(0, 0), at(1, 0), at(0, 1), at(1, 1)];
                let b = by * bw + bx;
                ok[b] = kids.iter().all(|&k| valid[l][k]);
                for c in 0..3 {
                    let [a, bb, cc, d] = kids.map(|k| values[l][3 * k + c]);
                    ll[3 * b + c] = if ok[b] { (a + bb + cc + d) / 2.0 } else { 0.0 };
                    if ok[b] {
                        sum += ((a + bb - cc - d) / 2.0).abs()
                            + ((a - bb + cc - d) / 2.0).abs()
                            + ((a - bb - cc + d) / 2.0).abs();
                    }
                }
                count += usize::from(ok[b]);
            }
        }
        coefficient_sums.push(sum);
        blocks.push(count);
        values.push(ll);
        valid.push(ok);
        sizes.push((bw, bh));
    }
    let scale = |l: usize| if blocks[l] == 0 { 0.0 } else { 1.0 / (9.0 * blocks[l] as f64 * f64::from(levels)) };
    let loss = (0..levels as usize).map(|l| coefficient_sums[l] * scale(l)).sum();
    // Backward, top level first: the gradient with respect to each level's input.
    let mut grad_ll: Vec<f64> = vec![0.0; values[levels as usize].len()];
    for l in (0..levels as usize).rev() {
        let (w, h) = sizes[l];
        let (bw, bh) = (w / 2, h / 2);
        let mut g_in = vec![0.0; 3 * w * h];
        let s = scale(l);
        let sign = |v: f64| {
            if v > 0.0 {
                1.0
            } else if v < 0.0 {
                -1.0
            } else {
                0.0
            }
        };
        for by in 0..bh {
            for bx in 0..bw {
                let b = by * bw + bx;
                if !valid[l + 1][b] {
                    continue;
                }
                let at = |dx: usize, dy: usize| (2 * by + dy) * w + 2 * bx + dx;
                let kids = [at(0, 0), at(1, 0), at(0, 1), at(1, 1)];
                for c in 0..3 {
                    let [a, bb, cc, d] = kids.map(|k| values[l][3 * k + c]);
                    let g_ll = grad_ll[3 * b + c];
                    let g_lh = s * sign((a + bb - cc - d) / 2.0);
                    let g_hl = s * sign((a - bb + cc - d) / 2.0);
                    let g_hh = s * sign((a - bb - cc + d) / 2.0);
                    let g = [
                        (g_ll + g_lh + g_hl + g_hh) / 2.0,
                        (g_ll + g_lh - g_hl - g_hh) / 2.0,
                        (g_ll - g_lh + g_hl - g_hh) / 2.0,
                        (g_ll - g_lh - g_hl + g_hh) / 2.0,
                    ];
                    for (k, gk) in kids.iter().zip(g) {
                        g_in[3 * k + c] = gk;
                    }
                }
            }
        }
        grad_ll = g_in;
    }
    HfReference { loss, grad: grad_ll, blocks }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image(seed: u64, n: usize) -> Vec<f64> {
        let mut s = seed;
        (0..n)
            .map(|_| {
                s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                (s >> 11) as f64 / (1u64 << 53) as f64
            })
            .collect()
    }

    #[test]
    fn gradient_matches_finite_differences() {
        for (w, h, levels, masked) in [(8, 6, 3, false), (9, 7, 2, true), (5, 4, 1, false), (17, 12, 4, true)] {
            let r = image(1 + w as u64, 3 * w * h);
            let t = image(99 + h as u64, 3 * w * h);
            let mask: Vec<bool> = (0..w * h).map(|i| i % 7 != 3).collect();
            let m = masked.then_some(mask.as_slice());
            let base = hf_loss_f64(&r, &t, m, w, h, levels);
            assert!(base.loss > 0.0);
            for i in (0..3 * w * h).step_by(5) {
                let eps = 1e-7;
                let mut rp = r.clone();
                rp[i] += eps;
                let mut rm = r.clone();
                rm[i] -= eps;
                let fd = (hf_loss_f64(&rp, &t, m, w, h, levels).loss - hf_loss_f64(&rm, &t, m, w, h, levels).loss)
                    / (2.0 * eps);
                assert!((fd - base.grad[i]).abs() < 1e-6, "{w}x{h} L{levels} [{i}]: fd {fd} vs {}", base.grad[i]);
            }
        }
    }

    #[test]
    fn flat_and_identical_images_have_no_detail() {
        let (w, h) = (6, 4);
        let r = vec![0.3; 3 * w * h];
        let t = vec![0.7; 3 * w * h];
        // A constant difference is all LL: no high frequency.
        let flat = hf_loss_f64(&r, &t, None, w, h, 2);
        assert_eq!(flat.loss, 0.0);
        assert_eq!(flat.blocks, vec![6, 1]);
        // One bright pixel: |LH| = |HL| = |HH| = 1/2 at level 0 in one block of 6.
        let mut spot = t.clone();
        spot[0] += 1.0;
        let one = hf_loss_f64(&spot, &t, None, w, h, 1);
        assert!((one.loss - 1.5 / (9.0 * 6.0)).abs() < 1e-15);
        // 1×1 and 1-wide images have no block: zero loss, zero gradient.
        let tiny = hf_loss_f64(&[0.1, 0.2, 0.3], &[0.0; 3], None, 1, 1, 3);
        assert_eq!((tiny.loss, tiny.grad, tiny.blocks), (0.0, vec![0.0; 3], vec![0, 0, 0]));
    }
}
