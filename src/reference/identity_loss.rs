//! Gaussian Grouping's identity loss in f64: a 1×1 linear classifier `D → K` on the rendered
//! identity image, softmax cross-entropy against the per-pixel object id, averaged over the
//! pixels and divided by `ln K`, times λ:
//!
//! `L = λ / (P ln K) · Σ_p −log softmax(W·E_p + b)[y_p]`
//!
//! (Gaussian Grouping's `train.py`: `CrossEntropyLoss(reduction='none')(logits, gt_obj).mean() /
//! log(num_classes)`; every pixel counts, background id 0 included.) The gradients:
//! `dL/dlogit[k][p] = λ / (P ln K) · (softmax[k] − [k = y_p])`, then the classifier's backward
//! ([`super::feature_loss::decode_backward`]) to `dL/dE`, `dL/dW`, `dL/db`.

use super::feature_loss::{decode, decode_backward};

/// The loss and every gradient.
#[derive(Clone, Debug)]
pub struct IdentityLossReference {
    /// `λ · raw`.
    pub loss: f64,
    /// The unweighted loss (mean cross-entropy over `ln K`).
    pub raw: f64,
    /// `dL/d(rendered identity)`, `[D × P]`.
    pub grad_identity: Vec<f64>,
    /// `dL/dW` `[K × D]`, `dL/db` `[K]`.
    pub grad_weight: Vec<f64>,
    pub grad_bias: Vec<f64>,
}

/// `−log softmax(logits)[label]` and `softmax(logits) − onehot(label)` for one pixel's logits.
pub fn cross_entropy_and_gradient(logits: &[f64], label: usize) -> (f64, Vec<f64>) {
    let max = logits.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let sum: f64 = logits.iter().map(|z| (z - max).exp()).sum();
    let lse = max + sum.ln();
    let grad = logits.iter().enumerate().map(|(k, z)| (z - lse).exp() - if k == label { 1.0 } else { 0.0 }).collect();
    (lse - logits[label], grad)
}

/// The loss of `identity` `[D × P]` (channel-major) against `labels` `[P]` (each `< K`) with
/// classifier `weight` `[K × D]`, `bias` `[K]` (`K = bias.len() ≥ 2`).
pub fn identity_loss(
    identity: &[f64],
    dim: usize,
    labels: &[u32],
    weight: &[f64],
    bias: &[f64],
    lambda: f64,
) -> IdentityLossReference {
    let classes = bias.len();
    let pixels = labels.len();
    assert!(classes >= 2, "identity loss needs K ≥ 2 classes");
    assert!(labels.iter().all(|&y| (y as usize) < classes), "label out of range");
    let logits = decode(weight, bias, identity, dim, pixels);
    let scale = 1.0 / (pixels as f64 * (classes as f64).ln());
    let mut total = 0.0;
    let mut grad_logits = vec![0.0; classes * pixels];
    for (p, &y) in labels.iter().enumerate() {
        let z: Vec<f64> = (0..classes).map(|k| logits[k * pixels + p]).collect();
        let (ce, g) = cross_entropy_and_gradient(&z, y as usize);
        total += ce;
        for (k, gk) in g.into_iter().enumerate() {
            grad_logits[k * pixels + p] = lambda * scale * gk;
        }
    }
    let raw = total * scale;
    let back = decode_backward(weight, identity, &grad_logits, dim, classes, pixels);
    IdentityLossReference {
        loss: lambda * raw,
        raw,
        grad_identity: back.features,
        grad_weight: back.weight,
        grad_bias: back.bias,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uniform_logits_give_one() {
        // Equal logits: −log(1/K) / ln K = 1 whatever the label.
        let r = identity_loss(&[0.3, -0.2, 0.5], 1, &[0, 2, 1], &[0.0; 3], &[0.7; 3], 2.0);
        assert!((r.raw - 1.0).abs() < 1e-12, "{}", r.raw);
        assert!((r.loss - 2.0).abs() < 1e-12);
        // Bias gradient: λ/(P ln K) Σ_p (1/K − onehot) = 0 per class (each label once).
        assert!(r.grad_bias.iter().all(|g| g.abs() < 1e-12), "{:?}", r.grad_bias);
    }

    #[test]
    fn finite_differences() {
        let (d, k, p) = (3usize, 4usize, 5usize);
        let e: Vec<f64> = (0..d * p).map(|i| ((i * 37 % 11) as f64 - 5.0) * 0.2).collect();
        let w: Vec<f64> = (0..k * d).map(|i| ((i * 13 % 7) as f64 - 3.0) * 0.3).collect();
        let b: Vec<f64> = (0..k).map(|i| i as f64 * 0.1 - 0.2).collect();
        let y = [0u32, 3, 1, 1, 2];
        let r = identity_loss(&e, d, &y, &w, &b, 0.7);
        let h = 1e-6;
        let fd = |f: &dyn Fn(f64) -> f64| (f(h) - f(-h)) / (2.0 * h);
        for i in 0..e.len() {
            let g = fd(&|t| {
                let mut e2 = e.clone();
                e2[i] += t;
                identity_loss(&e2, d, &y, &w, &b, 0.7).loss
            });
            assert!((g - r.grad_identity[i]).abs() < 1e-7, "dE[{i}] {g} vs {}", r.grad_identity[i]);
        }
        for i in 0..w.len() {
            let g = fd(&|t| {
                let mut w2 = w.clone();
                w2[i] += t;
                identity_loss(&e, d, &y, &w2, &b, 0.7).loss
            });
            assert!((g - r.grad_weight[i]).abs() < 1e-7, "dW[{i}] {g} vs {}", r.grad_weight[i]);
        }
        for i in 0..b.len() {
            let g = fd(&|t| {
                let mut b2 = b.clone();
                b2[i] += t;
                identity_loss(&e, d, &y, &w, &b2, 0.7).loss
            });
            assert!((g - r.grad_bias[i]).abs() < 1e-7, "db[{i}] {g} vs {}", r.grad_bias[i]);
        }
    }
}
