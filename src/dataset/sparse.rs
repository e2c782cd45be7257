//! Sparse-view training (`--train-views K`): the LLFF protocol of FSGS and DNGaussian.
//!
//! After the evaluation split (every 8th view by sorted name held out, or the dataset's own
//! test split), `K` of the remaining training views are kept, picked evenly over the sorted
//! list as FSGS's `dataset_readers.py` does: indices `round(i·(n−1)/(K−1))` for `i = 0..K`
//! (NumPy's `linspace(0, n−1, K)` rounded half-to-even, Python's `round`); `K = 1` keeps the
//! first view. The others leave the dataset (neither trained on nor evaluated), and the scene
//! normalisation (`getNerfppNorm`) is recomputed over the kept views, as FSGS computes it over
//! its sub-sampled training cameras.

use super::{nerfpp_normalization, Dataset};
use crate::error::{Error, Result};

/// The indices into a sorted list of `n` training views that `--train-views k` keeps
/// (module docs), ascending and distinct. `k` must be in `1..=n`.
pub fn sparse_view_indices(n: usize, k: usize) -> Result<Vec<usize>> {
    if k == 0 || k > n {
        return Err(Error::InvalidArgument(format!(
            "--train-views {k}: must be between 1 and the {n} training views of the dataset"
        )));
    }
    if k == 1 {
        return Ok(vec![0]);
    }
    let step = (n - 1) as f64 / (k - 1) as f64;
    let mut picked: Vec<usize> = (0..k).map(|i| (i as f64 * step).round_ties_even() as usize).collect();
    // linspace's last sample is exactly n − 1; keep it so even when i·step rounds below.
    picked[k - 1] = n - 1;
    debug_assert!(picked.windows(2).all(|w| w[0] < w[1]), "{picked:?}");
    Ok(picked)
}

/// Keeps `k` of `dataset`'s training views ([`sparse_view_indices`] over them in name order),
/// dropping the rest, and recomputes the normalisation over the kept ones. Evaluation views
/// stay.
pub fn keep_sparse_train_views(dataset: &mut Dataset, k: usize) -> Result<()> {
    let train: Vec<usize> = (0..dataset.cameras.len()).filter(|&i| !dataset.cameras[i].is_eval).collect();
    let keep = sparse_view_indices(train.len(), k)?;
    let mut drop = vec![false; dataset.cameras.len()];
    for &i in &train {
        drop[i] = true;
    }
    for &j in &keep {
        drop[train[j]] = false;
    }
    let mut i = 0;
    dataset.cameras.retain(|_| {
        i += 1;
        !drop[i - 1]
    });
    let centres: Vec<_> = dataset.train_views().map(|v| v.camera.position()).collect();
    dataset.normalization = nerfpp_normalization(&centres);
    Ok(())
}
