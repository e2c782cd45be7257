//! Real spherical harmonics up to degree 3, exactly as 3DGS evaluates them
//! (`computeColorFromSH` in Inria's `diff-gaussian-rasterization`), in f64.
//!
//! The basis follows Inria's sign convention (see `shared/data/SPECS.md` §1), with the unit
//! direction `(x, y, z)` in world space:
//!
//! | k | basis value `Y_k` | k | basis value `Y_k` |
//! |---|---|---|---|
//! | 0 | `C0` | 8 | `C2[4]·(xx − yy)` |
//! | 1 | `−C1·y` | 9 | `C3[0]·y·(3xx − yy)` |
//! | 2 | `C1·z` | 10 | `C3[1]·xy·z` |
//! | 3 | `−C1·x` | 11 | `C3[2]·y·(4zz − xx − yy)` |
//! | 4 | `C2[0]·xy` | 12 | `C3[3]·z·(2zz − 3xx − 3yy)` |
//! | 5 | `C2[1]·yz` | 13 | `C3[4]·x·(4zz − xx − yy)` |
//! | 6 | `C2[2]·(2zz − xx − yy)` | 14 | `C3[5]·z·(xx − yy)` |
//! | 7 | `C2[3]·xz` | 15 | `C3[6]·x·(xx − 3yy)` |
//!
//! A Gaussian's colour is `max(Σ_k Y_k·sh[k] + 0.5, 0)` per channel ([`color_from_sh`]).

/// Degree-0 constant, 1 / (2·sqrt(π)).
pub const SH_C0: f64 = 0.28209479177387814;
/// Degree-1 constant, sqrt(3) / (2·sqrt(π)).
pub const SH_C1: f64 = 0.4886025119029199;
/// Degree-2 constants, in Inria's order.
pub const SH_C2: [f64; 5] =
    [1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396];
/// Degree-3 constants, in Inria's order.
pub const SH_C3: [f64; 7] = [
    -0.5900435899266435,
    2.890611442640554,
    -0.4570457994644658,
    0.3731763325901154,
    -0.4570457994644658,
    1.445305721320277,
    -0.5900435899266435,
];

/// Highest SH degree supported (16 coefficients per channel).
pub const MAX_SH_DEGREE: u32 = 3;

/// Number of SH coefficients per channel for `degree`: (degree + 1)².
pub fn num_coeffs(degree: u32) -> usize {
    ((degree + 1) * (degree + 1)) as usize
}

/// The basis values `Y_0 .. Y_15` for the unit direction `dir` (world space, pointing from the
/// camera centre to the Gaussian). Entries above `(degree + 1)² − 1` are zero.
///
/// `dir` is used as given; callers normalise it.
///
/// # Panics
/// If `degree > 3`.
pub fn sh_basis(degree: u32, dir: [f64; 3]) -> [f64; 16] {
    assert!(degree <= MAX_SH_DEGREE, "SH degree {degree} (0..=3 supported)");
    let [x, y, z] = dir;
    let mut basis = [0.0; 16];
    basis[0] = SH_C0;
    if degree >= 1 {
        basis[1] = -SH_C1 * y;
        basis[2] = SH_C1 * z;
        basis[3] = -SH_C1 * x;
    }
    if degree >= 2 {
        let (xx, yy, zz) = (x * x, y * y, z * z);
        let (xy, yz, xz) = (x * y, y * z, x * z);
        basis[4] = SH_C2[0] * xy;
        basis[5] = SH_C2[1] * yz;
        basis[6] = SH_C2[2] * (2.0 * zz - xx - yy);
        basis[7] = SH_C2[3] * xz;
        basis[8] = SH_C2[4] * (xx - yy);
    }
    if degree >= 3 {
        let (xx, yy, zz) = (x * x, y * y, z * z);
        basis[9] = SH_C3[0] * y * (3.0 * xx - yy);
        basis[10] = SH_C3[1] * x * y * z;
        basis[11] = SH_C3[2] * y * (4.0 * zz - xx - yy);
        basis[12] = SH_C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy);
        basis[13] = SH_C3[4] * x * (4.0 * zz - xx - yy);
        basis[14] = SH_C3[5] * z * (xx - yy);
        basis[15] = SH_C3[6] * x * (xx - 3.0 * yy);
    }
    basis
}

/// The raw SH expansion `Σ_k Y_k(dir)·sh[k]` per channel, **without** the +0.5 offset and the
/// clamp (see [`color_from_sh`] for the colour a Gaussian gets).
///
/// `sh` is one Gaussian's block laid out `[coefficient][rgb]` (as `GaussianScene::sh_of`);
/// it may hold more coefficients than `degree` uses (only the first `(degree + 1)²` are read).
/// `dir` is a unit direction in world space.
///
/// # Panics
/// If `degree > 3` or `sh` has fewer than `3·(degree + 1)²` values.
pub fn eval_sh(degree: u32, sh: &[f32], dir: [f64; 3]) -> [f64; 3] {
    let basis = sh_basis(degree, dir);
    let n = num_coeffs(degree);
    assert!(sh.len() >= 3 * n, "SH block has {} values, degree {degree} needs {}", sh.len(), 3 * n);
    let mut result = [0.0; 3];
    for (k, coeff) in sh.chunks_exact(3).take(n).enumerate() {
        for (channel, value) in result.iter_mut().enumerate() {
            *value += basis[k] * f64::from(coeff[channel]);
        }
    }
    result
}

/// The colour 3DGS gives a raw SH value: `rgb = max(raw + 0.5, 0)` per channel, together with
/// which channels were clamped (`raw + 0.5 < 0`; the backward pass zeroes their gradient).
/// A NaN stays NaN (the projection culls non-finite colours).
pub fn color_from_sh(raw: [f64; 3]) -> ([f64; 3], [bool; 3]) {
    let mut rgb = [0.0; 3];
    let mut clamped = [false; 3];
    for c in 0..3 {
        let shifted = raw[c] + 0.5;
        // Written out rather than `f64::max`, which would turn a NaN into 0.
        clamped[c] = shifted < 0.0;
        rgb[c] = if clamped[c] { 0.0 } else { shifted };
    }
    (rgb, clamped)
}
