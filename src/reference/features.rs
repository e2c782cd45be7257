//! Feature rendering on the CPU in f64 (Feature 3DGS; gsplat `rasterization` with arbitrary
//! channels): per-Gaussian feature vectors blended with exactly the weights of colour, for
//! both splat kinds.
//!
//! A feature image of `C` channels is **channel-major** `[C × H × W]` (element
//! `c·W·H + y·W + x`, the layout of a NumPy `(C, H, W)` array) and per pixel
//! `F_c(p) = Σᵢ f_{i,c}·wᵢ + T_final(p)·bg_c` with the blend weights `wᵢ = αᵢ Tᵢ` and the order,
//! tile lists, skip and stop rules of [`super::raster::walk`] (run by
//! [`super::render3dgs::walk_pixel`] for 3DGS and [`super::render2dgs::walk_surfel_pixel`] for
//! 2DGS), the very walk the colour reference runs, so a feature matrix holding the Gaussians'
//! colours renders the RGB reference image bit for bit. One blend serves both kinds
//! ([`rasterize_splat_features`]).
//!
//! The per-Gaussian features are the scene's `features` attribute
//! ([`crate::attributes::AttributeSpec::features`]): `[N × C]` row-major ([`scene_features`]).
//! Culled Gaussians contribute nothing, whatever their features hold; a non-finite feature of a
//! contributing Gaussian makes the pixels it covers non-finite (nothing is guarded).

use super::raster::{self, pixel_centre, Splat};
use super::render2dgs::project_surfels;
use super::render3dgs::{project, ProjectedGaussian};
use crate::attributes::FEATURES;
use crate::camera::Camera;
use crate::error::{Error, Result};
use crate::scene::GaussianScene;

/// A rendered feature image, channel-major `[channels × height × width]`.
#[derive(Clone, Debug, PartialEq)]
pub struct FeatureImage {
    pub channels: u32,
    pub width: u32,
    pub height: u32,
    /// `channels · height · width` values, element `(c, y, x)` at [`index`](Self::index).
    pub data: Vec<f64>,
    /// Per pixel (row-major `y·W + x`), the transmittance after the last contribution.
    pub final_t: Vec<f64>,
}

impl FeatureImage {
    /// Index of channel `c` at pixel `(x, y)`: `c·W·H + y·W + x`.
    pub fn index(&self, c: u32, x: u32, y: u32) -> usize {
        (c as usize * self.height as usize + y as usize) * self.width as usize + x as usize
    }

    /// The `width · height` values of channel `c`.
    pub fn channel(&self, c: u32) -> &[f64] {
        let plane = self.width as usize * self.height as usize;
        &self.data[c as usize * plane..(c as usize + 1) * plane]
    }

    /// The `channels` values of pixel `(x, y)`.
    pub fn pixel(&self, x: u32, y: u32) -> Vec<f64> {
        (0..self.channels).map(|c| self.data[self.index(c, x, y)]).collect()
    }
}

/// The scene's `features` attribute as f64, `[N × C]` row-major, and `C`.
pub fn scene_features(scene: &GaussianScene) -> Result<(Vec<f64>, u32)> {
    let spec = scene
        .extra
        .iter()
        .find(|a| a.spec.name == FEATURES)
        .ok_or_else(|| Error::InvalidArgument("scene has no 'features' attribute".into()))?;
    Ok((spec.values.iter().map(|&v| f64::from(v)).collect(), spec.spec.width))
}

/// Checks the feature matrix and background against `n` Gaussians of `channels`; an empty
/// background means zeros.
fn checked_background(n: usize, features: &[f64], channels: u32, background: &[f64]) -> Result<Vec<f64>> {
    if channels == 0 {
        return Err(Error::InvalidArgument("feature rendering needs at least one channel".into()));
    }
    let c = channels as usize;
    if n.checked_mul(c) != Some(features.len()) {
        return Err(Error::InvalidArgument(format!(
            "feature matrix of {} values for {n} Gaussians × {channels} channels",
            features.len()
        )));
    }
    match background.len() {
        0 => Ok(vec![0.0; c]),
        len if len == c => Ok(background.to_vec()),
        len => Err(Error::InvalidArgument(format!("feature background of {len} values for {channels} channels"))),
    }
}

/// Renders the `[N × channels]` feature matrix `features` of `scene` (3D Gaussians) over the
/// per-channel `background` (empty = zeros). `active_sh_degree` only matters through the
/// projection (Gaussians with non-finite SH are culled, as for colour).
pub fn render_features(
    scene: &GaussianScene,
    camera: &Camera,
    features: &[f64],
    channels: u32,
    background: &[f64],
    active_sh_degree: u32,
) -> Result<FeatureImage> {
    let projected = project(scene, camera, active_sh_degree)?;
    rasterize_features(&projected, camera.width, camera.height, features, channels, background, 16)
}

/// Blends already projected Gaussians' features into a `width × height` feature image (the
/// feature twin of [`super::rasterize`]). `tile_size` must be the one the projection used.
pub fn rasterize_features(
    projected: &[ProjectedGaussian],
    width: u32,
    height: u32,
    features: &[f64],
    channels: u32,
    background: &[f64],
    tile_size: u32,
) -> Result<FeatureImage> {
    // Gaussians were culled at the near plane when projected; a pixel has no near test.
    rasterize_splat_features(projected, width, height, features, channels, background, 0.0, tile_size)
}

/// [`render_features`] for surfels (2DGS).
pub fn render_surfel_features(
    scene: &GaussianScene,
    camera: &Camera,
    features: &[f64],
    channels: u32,
    background: &[f64],
    active_sh_degree: u32,
) -> Result<FeatureImage> {
    let projected = project_surfels(scene, camera, active_sh_degree)?;
    let near = f64::from(camera.near);
    rasterize_surfel_features(&projected, camera.width, camera.height, features, channels, background, near, 16)
}

/// [`rasterize_features`] for surfels, the feature twin of [`super::rasterize_surfels`]: the
/// shared feature blend, which on a surfel projection takes the camera's near plane.
pub use self::rasterize_splat_features as rasterize_surfel_features;

/// The feature blend of either splat kind: per pixel the walk of [`raster::walk`] with the
/// colour's weights, `F_c = Σ f_c w + T·bg_c`; every pixel is its background where nothing is
/// blended (an empty frame or `tile_size` 0).
#[allow(clippy::too_many_arguments)]
pub fn rasterize_splat_features<S: Splat>(
    projected: &[S],
    width: u32,
    height: u32,
    features: &[f64],
    channels: u32,
    background: &[f64],
    near: f64,
    tile_size: u32,
) -> Result<FeatureImage> {
    let bg = checked_background(projected.len(), features, channels, background)?;
    let mut image = empty_image(channels, width, height)?;
    fill_background(&mut image, &bg);
    let c = channels as usize;
    let mut acc = vec![0.0; c];
    raster::for_each_pixel(projected, width, height, tile_size, |x, y, list| {
        acc.fill(0.0);
        let end = raster::walk(projected, list, pixel_centre(x, y), near, |step| {
            let f = &features[step.splat * c..(step.splat + 1) * c];
            for (a, v) in acc.iter_mut().zip(f) {
                *a += v * step.weight;
            }
        });
        store_pixel(&mut image, x, y, &acc, end.transmittance, &bg);
    });
    Ok(image)
}

fn empty_image(channels: u32, width: u32, height: u32) -> Result<FeatureImage> {
    let pixels = width as usize * height as usize;
    let len = pixels
        .checked_mul(channels as usize)
        .ok_or_else(|| Error::InvalidArgument(format!("{channels} × {width} × {height} feature image overflows")))?;
    Ok(FeatureImage { channels, width, height, data: vec![0.0; len], final_t: vec![1.0; pixels] })
}

/// Every pixel its background (what a pixel nothing is blended into keeps).
fn fill_background(image: &mut FeatureImage, bg: &[f64]) {
    let plane = image.final_t.len();
    for (c, b) in bg.iter().enumerate() {
        image.data[c * plane..(c + 1) * plane].fill(*b);
    }
}

/// `F_c = acc_c + T·bg_c` at `(x, y)`, as the colour reference composes `C + T·bg`.
fn store_pixel(image: &mut FeatureImage, x: u32, y: u32, acc: &[f64], t: f64, bg: &[f64]) {
    image.final_t[y as usize * image.width as usize + x as usize] = t;
    for (c, (a, b)) in acc.iter().zip(bg).enumerate() {
        let i = image.index(c as u32, x, y);
        image.data[i] = a + t * b;
    }
}
