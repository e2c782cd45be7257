//! f64 reference of the feature-map loss (Feature 3DGS) and of its 1×1 decoder: what
//! `kernels::FeatureLoss` and `kernels::FeatureDecoder` (glsl/feature_*.comp) are tested
//! against. Written for clarity, never for speed.
//!
//! ## Pipeline
//! 1. Optional **decoder** (Feature 3DGS's speed-up mode, a 1×1 convolution): per pixel
//!    `D_k = b_k + Σ_c W[k][c]·F_c`, `W` of `K × C` (`weight[k·C + c]`), `b` of `K`.
//! 2. **Resize** the `K × H × W` image to the target's `h × w`, bilinearly with
//!    `align_corners=True` (PyTorch's `F.interpolate(x, (h, w), mode='bilinear',
//!    align_corners=True)`): per axis, output index `i` samples the input at
//!    `s = i·(in − 1)/(out − 1)` (`s = 0` when `out = 1`), between `i0 = ⌊s⌋` and
//!    `i1 = min(i0 + 1, in − 1)` with weights `1 − λ`, `λ = s − i0`;
//!    `r = λy0·(λx0·a[i0,j0] + λx1·a[i0,j1]) + λy1·(λx0·a[i1,j0] + λx1·a[i1,j1])`.
//!    `h = H`, `w = W` is the identity.
//! 3. **Loss**, times `λ` (`lambda`):
//!    - `L1`: `mean |r − t|` over the `K·h·w` elements (`sign(0) = 0` in the gradient);
//!    - `Cosine`: `mean over the h·w pixels of 1 − cos(r_p, t_p)` along the channels, with
//!      `cos = r·t / (max(|r|, ε)·max(|t|, ε))`, `ε = 1e-8`: the formula of current PyTorch's
//!      `F.cosine_similarity(r, t, dim=0, eps=1e-8)`. Its gradient here is the derivative of
//!      that formula (the `|r|` term vanishes where `|r| < ε`); PyTorch's autograd keeps the
//!      `|r|` term there (it clamps under `no_grad`), which differs only for `|r| < 1e-8`.
//!
//! Images are channel-major `[K × H × W]` (`k·H·W + y·W + x`); so are the gradients.
//! Nothing is guarded: a NaN anywhere makes the loss NaN.

use crate::error::{Error, Result};

/// `ε` of the cosine similarity (PyTorch's default).
pub const COSINE_EPS: f64 = 1e-8;

/// Which feature loss.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum FeatureLossKind {
    /// Mean absolute difference over every element.
    #[default]
    L1,
    /// Mean over pixels of `1 − cosine similarity` along the channels.
    Cosine,
}

impl FeatureLossKind {
    /// "l1" or "cosine".
    pub fn name(self) -> &'static str {
        match self {
            FeatureLossKind::L1 => "l1",
            FeatureLossKind::Cosine => "cosine",
        }
    }

    /// Parses "l1" or "cosine" (also "cos").
    pub fn parse(s: &str) -> Result<Self> {
        match s {
            "l1" => Ok(FeatureLossKind::L1),
            "cosine" | "cos" => Ok(FeatureLossKind::Cosine),
            other => Err(Error::InvalidArgument(format!("feature loss {other:?} (l1 or cosine)"))),
        }
    }
}

/// One output index along an axis: it samples `i0` with weight `w0` and `i1` with `w1`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tap {
    pub i0: usize,
    pub i1: usize,
    pub w0: f64,
    pub w1: f64,
}

/// The taps of an `align_corners=True` linear resize from `input` to `output` samples (both
/// at least 1).
pub fn resize_taps(input: usize, output: usize) -> Vec<Tap> {
    let scale = if output > 1 { (input as f64 - 1.0) / (output as f64 - 1.0) } else { 0.0 };
    (0..output)
        .map(|i| {
            let s = scale * i as f64;
            let i0 = (s.floor() as usize).min(input.saturating_sub(1));
            let i1 = if i0 + 1 < input { i0 + 1 } else { i0 };
            let w1 = (s - i0 as f64).clamp(0.0, 1.0);
            Tap { i0, i1, w0: 1.0 - w1, w1 }
        })
        .collect()
}

/// Bilinear `align_corners=True` resize of a `[channels × h_in × w_in]` image to
/// `[channels × h_out × w_out]`.
pub fn resize_bilinear(
    image: &[f64],
    channels: usize,
    h_in: usize,
    w_in: usize,
    h_out: usize,
    w_out: usize,
) -> Vec<f64> {
    assert_eq!(image.len(), channels * h_in * w_in, "resize input size");
    let (ty, tx) = (resize_taps(h_in, h_out), resize_taps(w_in, w_out));
    let mut out = vec![0.0; channels * h_out * w_out];
    for c in 0..channels {
        let plane = &image[c * h_in * w_in..(c + 1) * h_in * w_in];
        for (i, a) in ty.iter().enumerate() {
            for (j, b) in tx.iter().enumerate() {
                let at = |y: usize, x: usize| plane[y * w_in + x];
                out[(c * h_out + i) * w_out + j] = a.w0 * (b.w0 * at(a.i0, b.i0) + b.w1 * at(a.i0, b.i1))
                    + a.w1 * (b.w0 * at(a.i1, b.i0) + b.w1 * at(a.i1, b.i1));
            }
        }
    }
    out
}

/// The adjoint of [`resize_bilinear`]: the gradient with respect to its input, given the
/// gradient `grad` with respect to its output.
pub fn resize_bilinear_adjoint(
    grad: &[f64],
    channels: usize,
    h_in: usize,
    w_in: usize,
    h_out: usize,
    w_out: usize,
) -> Vec<f64> {
    assert_eq!(grad.len(), channels * h_out * w_out, "resize gradient size");
    let (ty, tx) = (resize_taps(h_in, h_out), resize_taps(w_in, w_out));
    let mut out = vec![0.0; channels * h_in * w_in];
    for c in 0..channels {
        for (i, a) in ty.iter().enumerate() {
            for (j, b) in tx.iter().enumerate() {
                let g = grad[(c * h_out + i) * w_out + j];
                for (y, wy) in [(a.i0, a.w0), (a.i1, a.w1)] {
                    for (x, wx) in [(b.i0, b.w0), (b.i1, b.w1)] {
                        out[(c * h_in + y) * w_in + x] += wy * wx * g;
                    }
                }
            }
        }
    }
    out
}

/// Sizes of a feature loss: the render (`channels × height × width`, after the decoder if
/// there is one) and the target (`channels × target_height × target_width`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FeatureLossSizes {
    pub channels: usize,
    pub height: usize,
    pub width: usize,
    pub target_height: usize,
    pub target_width: usize,
}

/// Result of [`feature_loss`].
#[derive(Clone, Debug)]
pub struct FeatureLossReference {
    /// `λ · raw`.
    pub loss: f64,
    /// The mean (L1) or mean `1 − cos` (cosine), unweighted.
    pub raw: f64,
    /// `d loss / d render`, `[channels × height × width]`.
    pub grad: Vec<f64>,
}

/// The loss of `render` against `target` (see the module docs) and its gradient.
pub fn feature_loss(
    render: &[f64],
    target: &[f64],
    sizes: FeatureLossSizes,
    kind: FeatureLossKind,
    lambda: f64,
) -> FeatureLossReference {
    let FeatureLossSizes { channels: k, height, width, target_height: h, target_width: w } = sizes;
    assert_eq!(target.len(), k * h * w, "target size");
    let r = resize_bilinear(render, k, height, width, h, w);
    let plane = h * w;
    let mut g = vec![0.0; k * plane];
    let raw = match kind {
        FeatureLossKind::L1 => {
            let count = (k * plane) as f64;
            let mut sum = 0.0;
            for (e, (rv, tv)) in r.iter().zip(target).enumerate() {
                let d = rv - tv;
                sum += d.abs();
                g[e] = lambda * sign(d) / count;
            }
            sum / count
        }
        FeatureLossKind::Cosine => {
            let count = plane as f64;
            let mut sum = 0.0;
            for p in 0..plane {
                let rp: Vec<f64> = (0..k).map(|c| r[c * plane + p]).collect();
                let tp: Vec<f64> = (0..k).map(|c| target[c * plane + p]).collect();
                let (cos, grad) = cosine_and_gradient(&rp, &tp, COSINE_EPS);
                sum += 1.0 - cos;
                for c in 0..k {
                    g[c * plane + p] = -lambda * grad[c] / count;
                }
            }
            sum / count
        }
    };
    let grad = resize_bilinear_adjoint(&g, k, height, width, h, w);
    FeatureLossReference { loss: lambda * raw, raw, grad }
}

/// `sign(d)` with `sign(0) = 0`.
fn sign(d: f64) -> f64 {
    if d > 0.0 {
        1.0
    } else if d < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// `cos(r, t) = r·t / (max(|r|, ε) max(|t|, ε))` and `d cos / d r`.
pub fn cosine_and_gradient(r: &[f64], t: &[f64], eps: f64) -> (f64, Vec<f64>) {
    let dot: f64 = r.iter().zip(t).map(|(a, b)| a * b).sum();
    let nr = r.iter().map(|v| v * v).sum::<f64>().sqrt();
    let nt = t.iter().map(|v| v * v).sum::<f64>().sqrt();
    let (a, b) = (nr.max(eps), nt.max(eps));
    let cos = dot / (a * b);
    // d/dr [r·t / (a b)] = t / (a b) − (r·t)/(a² b) · da/dr, da/dr = r/|r| where |r| ≥ ε.
    let grad =
        r.iter().zip(t).map(|(rv, tv)| tv / (a * b) - if nr >= eps { cos * rv / (a * nr) } else { 0.0 }).collect();
    (cos, grad)
}

/// `D = W·F + b` per pixel: `features` `[in_channels × pixels]`, `weight` `[out × in]`,
/// `bias` `[out]`; the result `[out_channels × pixels]`.
pub fn decode(weight: &[f64], bias: &[f64], features: &[f64], in_channels: usize, pixels: usize) -> Vec<f64> {
    let out_channels = bias.len();
    assert_eq!(weight.len(), out_channels * in_channels, "decoder weight size");
    assert_eq!(features.len(), in_channels * pixels, "decoder input size");
    let mut out = vec![0.0; out_channels * pixels];
    for k in 0..out_channels {
        for p in 0..pixels {
            let s: f64 = (0..in_channels).map(|c| weight[k * in_channels + c] * features[c * pixels + p]).sum();
            out[k * pixels + p] = s + bias[k];
        }
    }
    out
}

/// Gradients of the decoder given `grad_out = dL/dD` `[out × pixels]`.
#[derive(Clone, Debug)]
pub struct DecoderGradients {
    /// `dL/dW[k][c] = Σ_p dD[k][p]·F[c][p]`, `[out × in]`.
    pub weight: Vec<f64>,
    /// `dL/db[k] = Σ_p dD[k][p]`.
    pub bias: Vec<f64>,
    /// `dL/dF[c][p] = Σ_k W[k][c]·dD[k][p]`, `[in × pixels]`.
    pub features: Vec<f64>,
}

/// The backward of [`decode`].
pub fn decode_backward(
    weight: &[f64],
    features: &[f64],
    grad_out: &[f64],
    in_channels: usize,
    out_channels: usize,
    pixels: usize,
) -> DecoderGradients {
    assert_eq!(weight.len(), out_channels * in_channels, "decoder weight size");
    assert_eq!(features.len(), in_channels * pixels, "decoder input size");
    assert_eq!(grad_out.len(), out_channels * pixels, "decoder output gradient size");
    let mut gw = vec![0.0; out_channels * in_channels];
    let mut gb = vec![0.0; out_channels];
    let mut gf = vec![0.0; in_channels * pixels];
    for k in 0..out_channels {
        let g = &grad_out[k * pixels..(k + 1) * pixels];
        gb[k] = g.iter().sum();
        for c in 0..in_channels {
            let f = &features[c * pixels..(c + 1) * pixels];
            gw[k * in_channels + c] = g.iter().zip(f).map(|(a, b)| a * b).sum();
            let wkc = weight[k * in_channels + c];
            for (d, gv) in gf[c * pixels..(c + 1) * pixels].iter_mut().zip(g) {
                *d += wkc * gv;
            }
        }
    }
    DecoderGradients { weight: gw, bias: gb, features: gf }
}

/// Result of [`decoded_feature_loss`].
#[derive(Clone, Debug)]
pub struct DecodedLossReference {
    pub loss: f64,
    pub raw: f64,
    /// `dL/d(rendered features)`, `[in_channels × H × W]`.
    pub grad_render: Vec<f64>,
    /// `dL/dW` and `dL/db` (empty without a decoder).
    pub grad_weight: Vec<f64>,
    pub grad_bias: Vec<f64>,
}

/// The whole chain: optional decoder `(weight, bias)` on the `[in_channels × H × W]` render,
/// resize, loss; `sizes.channels` is the target's (= the decoder's output) channel count.
pub fn decoded_feature_loss(
    render: &[f64],
    in_channels: usize,
    decoder: Option<(&[f64], &[f64])>,
    target: &[f64],
    sizes: FeatureLossSizes,
    kind: FeatureLossKind,
    lambda: f64,
) -> DecodedLossReference {
    let pixels = sizes.height * sizes.width;
    match decoder {
        None => {
            assert_eq!(in_channels, sizes.channels, "without a decoder the render has the target's channels");
            let r = feature_loss(render, target, sizes, kind, lambda);
            DecodedLossReference {
                loss: r.loss,
                raw: r.raw,
                grad_render: r.grad,
                grad_weight: Vec::new(),
                grad_bias: Vec::new(),
            }
        }
        Some((weight, bias)) => {
            assert_eq!(bias.len(), sizes.channels, "decoder output channels");
            let decoded = decode(weight, bias, render, in_channels, pixels);
            let r = feature_loss(&decoded, target, sizes, kind, lambda);
            let g = decode_backward(weight, render, &r.grad, in_channels, sizes.channels, pixels);
            DecodedLossReference {
                loss: r.loss,
                raw: r.raw,
                grad_render: g.features,
                grad_weight: g.weight,
                grad_bias: g.bias,
            }
        }
    }
}
