//! Random MLPs and inputs for the tests of the per-row networks (tests/adapter.rs, tests/mlp.rs).

use vksplat::kernels::MlpParams;
use vksplat::reference::adapter as reference;

use super::Gen;

fn f64s(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| f64::from(x)).collect()
}

/// Parameters drawn uniformly in ±0.4.
pub fn random_params(g: &mut Gen, dims: &[u32]) -> MlpParams {
    let n = MlpParams::count(dims);
    MlpParams { dims: dims.to_vec(), flat: (0..n).map(|_| g.range(-0.4, 0.4)).collect() }
}

/// `n` random input rows whose hidden pre-activations are all at least 1e-3 from the ReLU's
/// kink, where f32 and f64 could gate differently (a row is drawn again until so).
pub fn away_from_kinks(g: &mut Gen, dims: &[u32], params: &MlpParams, n: usize) -> Vec<f32> {
    let flat = f64s(&params.flat);
    let d0 = dims[0] as usize;
    let mut inputs = Vec::with_capacity(n * d0);
    for _ in 0..n {
        loop {
            let row: Vec<f32> = (0..d0).map(|_| g.range(-1.0, 1.0)).collect();
            let pre = reference::preactivations(dims, &flat, &f64s(&row));
            if pre[..pre.len() - 1].iter().flatten().all(|z| z.abs() >= 1e-3) {
                inputs.extend(row);
                break;
            }
        }
    }
    inputs
}
