//! Feature lifting (GeoNVS's lifting of 2D features into Gaussians; issue 13, item 1): every
//! Gaussian gets `f_g = Σ w·f_pix / (Σ w + ε)` over the pixels of every given view it
//! contributes to (`w` its blend weight `α·T` there, `f_pix` the view's feature map at the
//! pixel), then L2-normalised. No optimisation: one forward and one backward per view.
//!
//! How: the blend weight is the derivative of a rendered feature channel with respect to the
//! Gaussian's value of that channel (`F_pix = Σ_g f_g w_g + T·bg`), so the feature backward
//! ([`Renderer::backward_with_features`]) of a frame rendered with `C + 1` zero channels, given
//! the view's features plus a channel of ones as the pixel gradient, returns exactly
//! `Σ_pix w·f_pix` per Gaussian in the first `C` channels and `Σ_pix w` in the last, for any
//! splat kind and on any device. Each view is rendered at its feature map's resolution (the
//! camera's focal lengths and principal point scaled per axis, as `render --width/--height`),
//! so no feature is resampled. The per-view sums are added on the host in f64.

use std::sync::Arc;

use crate::camera::Camera;
use crate::error::{Error, Result};
use crate::io::{resized_camera, FeatureMap};
use crate::render::{
    BackwardOptions, FeatureGradients, FeatureInput, GpuGradients, GpuScene, PixelGradients, RenderOptions, Renderer,
};
use crate::vk::{Buffer, Context};

/// The ε of `Σ w·f / (Σ w + ε)`.
pub const LIFT_EPSILON: f64 = 1e-8;

/// Lifted features and what they were lifted from.
#[derive(Clone, Debug, PartialEq)]
pub struct LiftedFeatures {
    pub channels: u32,
    /// `[N × C]`, row-major per Gaussian, each row L2-normalised (zero rows stay zero).
    pub features: Vec<f32>,
    /// `Σ w` per Gaussian over every view.
    pub weights: Vec<f64>,
    /// Gaussians that contributed to no pixel of any view (their features are 0).
    pub untouched: usize,
}

/// Lifts `views` (each a camera and its `(C, h, w)` feature map, any resolution; every map the
/// same `C`) into the Gaussians of `scene`, rendered with `options`.
pub fn lift_features(
    ctx: &Arc<Context>,
    renderer: &mut Renderer,
    scene: &GpuScene,
    views: &[(Camera, &FeatureMap)],
    options: &RenderOptions,
) -> Result<LiftedFeatures> {
    let Some((_, first)) = views.first() else {
        return Err(Error::InvalidArgument("feature lifting: no views".into()));
    };
    let c = first.channels;
    if c == 0 {
        return Err(Error::InvalidArgument("feature lifting: feature maps of 0 channels".into()));
    }
    let n = scene.len() as usize;
    let channels = c + 1;
    let mut sums = vec![0.0f64; n * channels as usize];
    if n > 0 {
        let zeros = Buffer::from_slice(ctx, "lift features", &vec![0.0f32; n * channels as usize])?;
        let out = Buffer::with_len::<f32>(ctx, "lift feature gradients", n * channels as usize)?;
        let grads = GpuGradients::new(ctx, scene)?;
        for (camera, map) in views {
            if map.channels != c {
                return Err(Error::InvalidArgument(format!(
                    "feature lifting: a feature map of {} channels beside maps of {c}",
                    map.channels
                )));
            }
            if map.data.iter().any(|v| !v.is_finite()) {
                return Err(Error::InvalidArgument("feature lifting: a feature map holds NaN or Inf".into()));
            }
            let cam = resized_camera(camera, map.width, map.height);
            let pixels = map.width as usize * map.height as usize;
            let input = FeatureInput { features: &zeros, channels, background: &[] };
            renderer.render_features_on_gpu(scene, &cam, options, &input)?;
            let mut target = map.data.clone();
            target.extend(std::iter::repeat_n(1.0f32, pixels));
            let pixel_grads = Buffer::from_slice(ctx, "lift pixel features", &target)?;
            let rgb = Buffer::from_slice(ctx, "lift zero rgb gradient", &vec![0.0f32; 3 * pixels])?;
            let features = FeatureGradients { features: &zeros, pixels: &pixel_grads, out: &out };
            renderer.backward_with_features(
                scene,
                &PixelGradients::rgb(&rgb),
                &features,
                &grads,
                &BackwardOptions::default(),
            )?;
            for (s, v) in sums.iter_mut().zip(out.download::<f32>(n * channels as usize)?) {
                *s += f64::from(v);
            }
        }
    }
    Ok(normalise(&sums, c))
}

/// `Σ w·f / (Σ w + ε)` per row of `sums` (`C` feature sums then `Σ w`), L2-normalised.
pub fn normalise(sums: &[f64], c: u32) -> LiftedFeatures {
    let width = c as usize + 1;
    let n = sums.len() / width;
    let mut features = Vec::with_capacity(n * c as usize);
    let mut weights = Vec::with_capacity(n);
    let mut untouched = 0;
    for row in sums.chunks_exact(width) {
        let w = row[c as usize];
        weights.push(w);
        let f: Vec<f64> = row[..c as usize].iter().map(|v| v / (w + LIFT_EPSILON)).collect();
        let norm = f.iter().map(|v| v * v).sum::<f64>().sqrt();
        if w <= 0.0 || norm == 0.0 || !norm.is_finite() {
            untouched += usize::from(w <= 0.0);
            features.extend(std::iter::repeat_n(0.0f32, c as usize));
        } else {
            features.extend(f.iter().map(|v| (v / norm) as f32));
        }
    }
    LiftedFeatures { channels: c, features, weights, untouched }
}
