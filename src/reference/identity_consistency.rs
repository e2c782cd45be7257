//! Gaussian Grouping's 3D identity consistency term (`loss_cls_3d` in its `train.py`) in f64.
//!
//! Given the sampled candidates (at most 200,000 Gaussians) and queries (1,000 of the
//! candidates), each query's `k` nearest candidates by centre ([`knn`]; the query itself is one
//! of them, at distance 0, as in the reference's `cdist` + `topk`), and
//! `p = softmax(W·e + b)` of every Gaussian's identity code `e`:
//!
//! `L = λ / (K·Q·k) · Σ_q Σ_j Σ_c p_q,c (log(p_q,c + ε) − log(p_n(q,j),c + ε))`, `ε = 1e-10`
//!
//! (the reference's `kl.sum(-1).mean() / num_classes · λ`). The centres are detached there
//! (`_xyz.detach()`), the probabilities are not, on either side: the gradient reaches the
//! query's and the neighbour's codes and the classifier through both.
//!
//! **Ties** in the kNN: by squared distance, then by the candidate's position in the candidate
//! list (the earlier one is nearer). A non-finite centre or distance never counts as near.

/// Missing neighbour (fewer than `k` finite candidates).
pub const NO_NEIGHBOUR: u32 = u32::MAX;
/// The reference's `1e-10` inside the logarithms.
pub const KL_EPS: f64 = 1e-10;

/// The `k` nearest candidates (Gaussian ids) of each query, nearest first, `[Q × k]`, by the
/// squared distance of `means` `[N × 3]` in f64; [`NO_NEIGHBOUR`] past the finite candidates.
pub fn knn(means: &[f64], candidates: &[u32], queries: &[u32], k: usize) -> Vec<u32> {
    let at = |g: u32| [means[3 * g as usize], means[3 * g as usize + 1], means[3 * g as usize + 2]];
    let mut out = Vec::with_capacity(queries.len() * k);
    for &q in queries {
        let c = at(q);
        let mut d: Vec<(f64, usize)> = candidates
            .iter()
            .enumerate()
            .map(|(m, &g)| {
                let p = at(g);
                ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2), m)
            })
            .filter(|(d2, _)| d2.is_finite())
            .collect();
        d.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        out.extend((0..k).map(|j| d.get(j).map_or(NO_NEIGHBOUR, |&(_, m)| candidates[m])));
    }
    out
}

/// `softmax(W·e + b)` of code `e` (`weight` `[K × D]`).
pub fn classify(weight: &[f64], bias: &[f64], e: &[f64]) -> Vec<f64> {
    let dim = e.len();
    let z: Vec<f64> =
        bias.iter().enumerate().map(|(c, b)| b + (0..dim).map(|d| weight[c * dim + d] * e[d]).sum::<f64>()).collect();
    let m = z.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let s: f64 = z.iter().map(|v| (v - m).exp()).sum();
    z.iter().map(|v| (v - m - s.ln()).exp()).collect()
}

/// The term's value and gradients.
#[derive(Clone, Debug)]
pub struct ConsistencyReference {
    /// `λ · raw`.
    pub loss: f64,
    /// The mean KL over the pairs divided by `K`.
    pub raw: f64,
    /// `dL/d(identity)`, `[N × D]` (zero for Gaussians in no pair).
    pub grad_identity: Vec<f64>,
    /// `dL/dW` `[K × D]`, `dL/db` `[K]`.
    pub grad_weight: Vec<f64>,
    pub grad_bias: Vec<f64>,
}

/// The term over the pairs `(queries[q], neighbours[q·k + j])` (`k = neighbours.len() / Q`,
/// every neighbour valid) of `identity` `[N × D]` through the classifier `weight` `[K × D]`,
/// `bias` `[K]`.
pub fn consistency_loss(
    identity: &[f64],
    dim: usize,
    weight: &[f64],
    bias: &[f64],
    queries: &[u32],
    neighbours: &[u32],
    lambda: f64,
) -> ConsistencyReference {
    let classes = bias.len();
    let n = identity.len() / dim;
    let k = neighbours.len() / queries.len().max(1);
    let code = |g: u32| &identity[g as usize * dim..(g as usize + 1) * dim];
    let probs: Vec<Vec<f64>> = (0..n as u32).map(|g| classify(weight, bias, code(g))).collect();
    let scale = lambda / (classes as f64 * (queries.len() * k).max(1) as f64);
    let mut total = 0.0;
    let mut grad_p = vec![vec![0.0; classes]; n];
    for (qi, &q) in queries.iter().enumerate() {
        for &nb in &neighbours[qi * k..(qi + 1) * k] {
            let (pq, pn) = (&probs[q as usize], &probs[nb as usize]);
            for c in 0..classes {
                let diff = (pq[c] + KL_EPS).ln() - (pn[c] + KL_EPS).ln();
                total += pq[c] * diff;
                grad_p[q as usize][c] += scale * (diff + pq[c] / (pq[c] + KL_EPS));
                grad_p[nb as usize][c] -= scale * pq[c] / (pn[c] + KL_EPS);
            }
        }
    }
    let mut grad_identity = vec![0.0; n * dim];
    let mut grad_weight = vec![0.0; classes * dim];
    let mut grad_bias = vec![0.0; classes];
    for g in 0..n {
        let (p, gp) = (&probs[g], &grad_p[g]);
        let dot: f64 = p.iter().zip(gp).map(|(a, b)| a * b).sum();
        for c in 0..classes {
            let dz = p[c] * (gp[c] - dot);
            grad_bias[c] += dz;
            for d in 0..dim {
                grad_weight[c * dim + d] += dz * identity[g * dim + d];
                grad_identity[g * dim + d] += dz * weight[c * dim + d];
            }
        }
    }
    let raw = total / (classes as f64 * (queries.len() * k).max(1) as f64);
    ConsistencyReference { loss: lambda * raw, raw, grad_identity, grad_weight, grad_bias }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn knn_ties_go_to_the_earlier_candidate() {
        // Points 0..5 on a line at x = 0, 1, -1, 1, 2; query 0: itself, then 1 and 3 tie at 1
        // with 2 (-1): positions 1, 2, 3 in candidate order [0, 1, 2, 3, 4].
        let means = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, -1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 2.0, 0.0, 0.0];
        assert_eq!(knn(&means, &[0, 1, 2, 3, 4], &[0], 3), vec![0, 1, 2]);
        assert_eq!(knn(&means, &[0, 3, 2, 1, 4], &[0], 3), vec![0, 3, 2]);
        assert_eq!(knn(&means, &[4, 1], &[4], 3), vec![4, 1, NO_NEIGHBOUR]);
    }

    #[test]
    fn equal_codes_give_zero_and_finite_differences_match() {
        let (dim, n) = (3usize, 6usize);
        let w: Vec<f64> = (0..4 * dim).map(|i| ((i * 13 % 7) as f64 - 3.0) * 0.3).collect();
        let b = [0.1, -0.2, 0.05, 0.3];
        let same = vec![0.4; n * dim];
        let r = consistency_loss(&same, dim, &w, &b, &[0, 2], &[0, 1, 2, 5], 2.0);
        assert!(r.loss.abs() < 1e-12 && r.grad_identity.iter().all(|g| g.abs() < 1e-9), "{r:?}");
        let e: Vec<f64> = (0..n * dim).map(|i| ((i * 37 % 11) as f64 - 5.0) * 0.2).collect();
        let (q, nb) = ([0u32, 2], [0u32, 1, 2, 1]);
        let r = consistency_loss(&e, dim, &w, &b, &q, &nb, 2.0);
        let h = 1e-6;
        for i in 0..e.len() {
            let f = |t: f64| {
                let mut e2 = e.clone();
                e2[i] += t;
                consistency_loss(&e2, dim, &w, &b, &q, &nb, 2.0).loss
            };
            let g = (f(h) - f(-h)) / (2.0 * h);
            assert!((g - r.grad_identity[i]).abs() < 1e-7, "dE[{i}] {g} vs {}", r.grad_identity[i]);
        }
    }
}
