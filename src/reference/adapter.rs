//! The residual Gaussian adapter's network in f64 (what glsl/train/adapter_forward.comp and
//! adapter_backward.comp compute; the general per-row MLP, glsl/train/mlp_forward.comp and
//! mlp_backward.comp, is the same network): a fully connected MLP, ReLU after every layer but the last,
//! parameters flat layer by layer (`W_l` of `dims[l+1] × dims[l]`, row-major, then `b_l`), and
//! the residuals' application to base Gaussians.

/// Outputs of the adapter's network: position 3, log-scale 3, rotation 4, opacity 1, colour 3.
pub const ADAPTER_OUT: usize = 14;

/// Offset of layer `l`'s weights in the flat parameters.
pub fn layer_offset(dims: &[u32], l: usize) -> usize {
    (0..l).map(|k| dims[k + 1] as usize * (dims[k] as usize + 1)).sum()
}

/// Every layer's pre-activation at input `x` (before the ReLU of the hidden layers).
pub fn preactivations(dims: &[u32], params: &[f64], x: &[f64]) -> Vec<Vec<f64>> {
    let layers = dims.len() - 1;
    let mut pre: Vec<Vec<f64>> = Vec::with_capacity(layers);
    let mut input = x.to_vec();
    for l in 0..layers {
        let (din, dout) = (dims[l] as usize, dims[l + 1] as usize);
        let off = layer_offset(dims, l);
        let z: Vec<f64> = (0..dout)
            .map(|o| params[off + dout * din + o] + (0..din).map(|j| params[off + o * din + j] * input[j]).sum::<f64>())
            .collect();
        input = z.iter().map(|v| v.max(0.0)).collect();
        pre.push(z);
    }
    pre
}

/// Every layer's output at input `x` (the last is the network's output).
pub fn forward(dims: &[u32], params: &[f64], x: &[f64]) -> Vec<Vec<f64>> {
    let layers = dims.len() - 1;
    preactivations(dims, params, x)
        .into_iter()
        .enumerate()
        .map(|(l, z)| if l + 1 < layers { z.into_iter().map(|v| v.max(0.0)).collect() } else { z })
        .collect()
}

/// `dL/dparams` (added to `grad`) given `dL/d output` at input `x`; returns `dL/dx`.
pub fn backward(dims: &[u32], params: &[f64], x: &[f64], grad_out: &[f64], grad: &mut [f64]) -> Vec<f64> {
    let layers = dims.len() - 1;
    let acts = forward(dims, params, x);
    let mut delta = grad_out.to_vec();
    for l in (0..layers).rev() {
        let (din, dout) = (dims[l] as usize, dims[l + 1] as usize);
        let off = layer_offset(dims, l);
        let input: &[f64] = if l == 0 { x } else { &acts[l - 1] };
        for o in 0..dout {
            for j in 0..din {
                grad[off + o * din + j] += delta[o] * input[j];
            }
            grad[off + dout * din + o] += delta[o];
        }
        delta = (0..din)
            .map(|j| {
                let back: f64 = (0..dout).map(|o| params[off + o * din + j] * delta[o]).sum();
                if l == 0 || acts[l - 1][j] > 0.0 {
                    back
                } else {
                    0.0
                }
            })
            .collect();
    }
    delta
}

/// The residual's scale of output `k` from the five group scales (position, log-scale,
/// rotation, opacity, colour).
pub fn output_scale(scales: &[f64; 5], k: usize) -> f64 {
    match k {
        0..=2 => scales[0],
        3..=5 => scales[1],
        6..=9 => scales[2],
        10 => scales[3],
        _ => scales[4],
    }
}
