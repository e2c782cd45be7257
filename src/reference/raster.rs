//! The blend machinery both reference splat kinds share, between projection and outputs: the
//! thresholds of Inria's front-to-back compositing, depth order, tile binning, the weight walk
//! of one pixel and the loop over a frame's pixels.
//!
//! What differs per kind is behind [`Splat`] (implemented by
//! [`ProjectedGaussian`](super::ProjectedGaussian) and [`ProjectedSurfel`](super::ProjectedSurfel)):
//! the sort depth, the tile rectangle and what the splat does at a pixel centre. What each kind
//! accumulates from the walk's [`Step`]s stays with the kind ([`super::render3dgs`],
//! [`super::render2dgs`], [`super::features`]), except the sums every colour blend keeps
//! ([`Composite`]).

/// Per-pixel alpha is capped at this value (Inria: `min(0.99, ...)`).
pub const ALPHA_MAX: f64 = 0.99;
/// A splat whose alpha at a pixel is below this is skipped there.
pub const ALPHA_MIN: f64 = 1.0 / 255.0;
/// Blending stops before a splat that would bring the transmittance below this.
pub const TRANSMITTANCE_MIN: f64 = 1e-4;
/// The median depth is taken where the transmittance crosses this (each kind states its rule).
pub const MEDIAN_TRANSMITTANCE: f64 = 0.5;

/// Tiles `[min, max)` per axis (x, y).
pub type TileRect = ([u32; 2], [u32; 2]);

/// What tile binning reads of a projected splat.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Binning {
    /// Whether the projection kept it (culled splats are in no tile list).
    pub visible: bool,
    /// The sort key (camera-space depth of the centre).
    pub depth: f64,
    /// Tiles `[min, max)` per axis (x, y), clamped to the tile grid.
    pub tile_rect: TileRect,
}

/// A projected splat, as the shared blend sees it.
pub trait Splat {
    /// What [`Splat::hit`] finds at a pixel besides the alpha (and hands to each [`Step`]).
    type Hit: Copy;

    /// Visibility, depth and tile rectangle.
    fn binning(&self) -> Binning;

    /// At pixel centre `centre`: the alpha before the [`ALPHA_MAX`] cap and what else the kind
    /// found, or `None` where the kind skips the splat before alpha. `near` is the camera's near
    /// plane, for kinds that test the depth of what they hit.
    fn hit(&self, centre: [f64; 2], near: f64) -> Option<(f64, Self::Hit)>;

    /// Whether tile `(tx, ty)` lies in the tile rectangle of a visible splat.
    fn touches_tile(&self, tx: u32, ty: u32) -> bool {
        let Binning { visible, tile_rect: (min, max), .. } = self.binning();
        visible && min[0] <= tx && tx < max[0] && min[1] <= ty && ty < max[1]
    }
}

/// Number of tiles per axis: `(ceil(width / tile_size), ceil(height / tile_size))`.
pub fn tile_grid(width: u32, height: u32, tile_size: u32) -> [u32; 2] {
    if tile_size == 0 {
        return [0, 0];
    }
    [width.div_ceil(tile_size), height.div_ceil(tile_size)]
}

/// Indices of the visible splats, sorted by depth ascending; equal depths keep index order.
pub fn depth_order<S: Splat>(projected: &[S]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..projected.len()).filter(|&i| projected[i].binning().visible).collect();
    // `sort_by` is stable, so ties stay in ascending index order.
    order.sort_by(|&a, &b| projected[a].binning().depth.total_cmp(&projected[b].binning().depth));
    order
}

/// Per tile (row-major over `grid`), the splats whose tile rectangle contains it, in
/// [`depth_order`]. This is what the GPU's sorted intersection list holds per tile range.
pub fn tile_lists<S: Splat>(projected: &[S], grid: [u32; 2]) -> Vec<Vec<usize>> {
    let order = depth_order(projected);
    let mut lists = Vec::with_capacity(grid[0] as usize * grid[1] as usize);
    for ty in 0..grid[1] {
        for tx in 0..grid[0] {
            lists.push(order.iter().copied().filter(|&g| projected[g].touches_tile(tx, ty)).collect());
        }
    }
    lists
}

/// The centre of pixel `(x, y)`: `(x + 0.5, y + 0.5)` (see [`crate::camera`]).
pub fn pixel_centre(x: u32, y: u32) -> [f64; 2] {
    [f64::from(x) + 0.5, f64::from(y) + 0.5]
}

/// Calls `pixel(x, y, list)` for every pixel of a `width × height` frame, row by row, with the
/// tile list (of `tile_size` tiles) the pixel lies in. Nothing is called for an empty frame or
/// `tile_size` 0.
pub fn for_each_pixel<S: Splat>(
    projected: &[S],
    width: u32,
    height: u32,
    tile_size: u32,
    mut pixel: impl FnMut(u32, u32, &[usize]),
) {
    if width == 0 || height == 0 || tile_size == 0 {
        return;
    }
    let grid = tile_grid(width, height, tile_size);
    let lists = tile_lists(projected, grid);
    for y in 0..height {
        for x in 0..width {
            let tile = (y / tile_size) as usize * grid[0] as usize + (x / tile_size) as usize;
            pixel(x, y, &lists[tile]);
        }
    }
}

/// One splat's contribution to one pixel in the front-to-back blend ([`walk`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Step<H> {
    /// Position in the tile list (0-based; skipped entries count).
    pub position: usize,
    /// Index of the splat in the projection.
    pub splat: usize,
    /// What the splat's [`Splat::hit`] found at this pixel.
    pub hit: H,
    /// `min(0.99, raw alpha)`, at least 1/255.
    pub alpha: f64,
    /// Transmittance before this splat, `Tᵢ`.
    pub transmittance: f64,
    /// Transmittance after it, `Tᵢ·(1 − αᵢ)`.
    pub next_transmittance: f64,
    /// The blend weight `wᵢ = αᵢ·Tᵢ`.
    pub weight: f64,
}

/// What [`walk`] leaves behind: the final transmittance and Inria's `n_contrib` (the number of
/// list entries processed up to and including the last contributor; 0 if none contributed).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WalkEnd {
    pub transmittance: f64,
    pub n_contrib: u32,
}

/// The per-pixel weight walk of the blend, shared by every quantity the reference renders
/// (colour, depths, normals, distortion, feature channels): front to back over `list` (splat
/// indices in depth order) at pixel centre `centre`, skipping what [`Splat::hit`] skips and
/// α < 1/255, stopping before the splat that would take T below 1e-4, calling `visit` once per
/// contributing splat in blend order.
pub fn walk<S: Splat>(
    projected: &[S],
    list: &[usize],
    centre: [f64; 2],
    near: f64,
    mut visit: impl FnMut(&Step<S::Hit>),
) -> WalkEnd {
    let mut end = WalkEnd { transmittance: 1.0, n_contrib: 0 };
    for (position, &g) in list.iter().enumerate() {
        let Some((raw_alpha, hit)) = projected[g].hit(centre, near) else { continue };
        let alpha = ALPHA_MAX.min(raw_alpha);
        if alpha < ALPHA_MIN {
            continue;
        }
        let test_t = end.transmittance * (1.0 - alpha);
        if test_t < TRANSMITTANCE_MIN {
            // Stop *before* this splat: it is not added and n_contrib does not move.
            break;
        }
        visit(&Step {
            position,
            splat: g,
            hit,
            alpha,
            transmittance: end.transmittance,
            next_transmittance: test_t,
            weight: alpha * end.transmittance,
        });
        end.transmittance = test_t;
        end.n_contrib = u32::try_from(position + 1).unwrap_or(u32::MAX);
    }
    end
}

/// The sums every colour blend keeps per pixel: `Σ w c`, `Σ w` and `Σ w z`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Composite {
    pub color: [f64; 3],
    pub weight: f64,
    pub weighted_depth: f64,
}

impl Composite {
    /// Adds a contributor of colour `color` at depth `depth` with blend weight `weight`.
    pub fn add(&mut self, color: &[f64; 3], depth: f64, weight: f64) {
        for (value, c) in self.color.iter_mut().zip(color) {
            *value += c * weight;
        }
        self.weighted_depth += depth * weight;
        self.weight += weight;
    }

    /// `C + T·background`.
    pub fn rgb(&self, transmittance: f64, background: [f64; 3]) -> [f64; 3] {
        [0, 1, 2].map(|c| self.color[c] + transmittance * background[c])
    }

    /// `Σ w z / Σ w`, 0 where nothing contributed.
    pub fn depth(&self) -> f64 {
        if self.weight > 0.0 {
            self.weighted_depth / self.weight
        } else {
            0.0
        }
    }
}
