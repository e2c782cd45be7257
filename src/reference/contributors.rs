//! Top-K contributor maps in f64 (`render::Renderer::contributors`' oracle): per pixel the
//! splats of the first `k` blend steps of the walk every reference render takes
//! ([`raster::walk`]: Inria's skips and early stop), with their weights `w = α·T`.

use super::raster::{self, pixel_centre, Splat};

/// Per pixel (row-major), the first `k` contributors: `[height × width × k]` splat indices
/// (`u32::MAX` past the last) and weights (0 there).
#[derive(Clone, Debug, PartialEq)]
pub struct ReferenceContributors {
    pub width: u32,
    pub height: u32,
    pub k: u32,
    pub ids: Vec<u32>,
    pub weights: Vec<f64>,
}

/// The first `k` contributors of every pixel of `projected` (3DGS: `near` 0, surfels: the
/// camera's near plane, as their renders walk).
pub fn contributors<S: Splat>(
    projected: &[S],
    width: u32,
    height: u32,
    near: f64,
    tile_size: u32,
    k: u32,
) -> ReferenceContributors {
    let slots = width as usize * height as usize * k as usize;
    let mut out = ReferenceContributors { width, height, k, ids: vec![u32::MAX; slots], weights: vec![0.0; slots] };
    raster::for_each_pixel(projected, width, height, tile_size, |x, y, list| {
        let base = (y as usize * width as usize + x as usize) * k as usize;
        let mut count = 0usize;
        raster::walk(projected, list, pixel_centre(x, y), near, |step| {
            if count < k as usize {
                out.ids[base + count] = u32::try_from(step.splat).unwrap_or(u32::MAX);
                out.weights[base + count] = step.weight;
                count += 1;
            }
        });
    });
    out
}
