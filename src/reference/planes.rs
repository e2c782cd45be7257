//! Feature planes in f64 (what glsl/train/plane_*.comp compute; the layout is
//! [`crate::kernels::PlaneLayout`]'s): a row's coordinate along x, y, z is
//! `clamp((p − lo) / (hi − lo), 0, 1)`, along t the frame time clamped the same way; on a plane
//! of `r_u × r_v` texels it is `s = coordinate · (r − 1)` texels (corner-aligned), read
//! bilinearly from the lower-left texel `min(floor(s), r − 2)`. Per level, channel c of the
//! feature is the sum or the product over the level's planes of their samples; a row with a
//! non-finite coordinate gets NaN and no gradient. The regularisers are K-Planes':
//! total variation on the space planes, second-difference smoothness along time and L1 toward
//! 1 on the time planes.

use crate::kernels::{PlaneCombine, PlaneInfo, PlaneLayout, PlaneRegularizer};

/// One plane's place for one row: its lower-left texel (i0, j0) and the fractions, or None
/// for a non-finite coordinate.
fn locate(layout: &PlaneLayout, plane: &PlaneInfo, position: [f64; 3], time: f64) -> Option<(u32, u32, f64, f64)> {
    let coordinate = |axis: u32| -> f64 {
        if axis == 3 {
            time
        } else {
            let a = axis as usize;
            (position[a] - f64::from(layout.lo[a])) / (f64::from(layout.hi[a]) - f64::from(layout.lo[a]))
        }
    };
    let along = |x: f64, r: u32| -> Option<(u32, f64)> {
        if !x.is_finite() {
            return None;
        }
        let s = x.clamp(0.0, 1.0) * f64::from(r - 1);
        let i0 = (s.floor() as u32).min(r - 2);
        Some((i0, s - f64::from(i0)))
    };
    let (i0, fx) = along(coordinate(plane.axis_u), plane.ru)?;
    let (j0, fy) = along(coordinate(plane.axis_v), plane.rv)?;
    Some((i0, j0, fx, fy))
}

/// The four texel indices (floats' first index, channel 0) and bilinear weights of a place.
fn corners(layout: &PlaneLayout, plane: &PlaneInfo, place: (u32, u32, f64, f64)) -> [(usize, f64); 4] {
    let (i0, j0, fx, fy) = place;
    let c = layout.channels as usize;
    let at = |i: u32, j: u32| plane.offset as usize + (j as usize * plane.ru as usize + i as usize) * c;
    [
        (at(i0, j0), (1.0 - fx) * (1.0 - fy)),
        (at(i0 + 1, j0), fx * (1.0 - fy)),
        (at(i0, j0 + 1), (1.0 - fx) * fy),
        (at(i0 + 1, j0 + 1), fx * fy),
    ]
}

/// Per row, per plane, its place (None: a non-finite coordinate).
type Places = Vec<Vec<Option<(u32, u32, f64, f64)>>>;

fn places(layout: &PlaneLayout, planes: &[PlaneInfo], positions: &[[f64; 3]], time: f64) -> Places {
    positions.iter().map(|&p| planes.iter().map(|pl| locate(layout, pl, p, time)).collect()).collect()
}

/// The features of every row, `levels × channels` each (row-major).
pub fn sample(layout: &PlaneLayout, values: &[f64], positions: &[[f64; 3]], time: f64) -> Vec<f64> {
    let planes = layout.planes();
    let per = layout.per_level() as usize;
    let channels = layout.channels as usize;
    let width = layout.features() as usize;
    let at = places(layout, &planes, positions, time);
    let mut out = vec![0.0; positions.len() * width];
    for (row, row_places) in at.iter().enumerate() {
        for level in 0..layout.levels() as usize {
            for c in 0..channels {
                let mut acc = if layout.combine == PlaneCombine::Product { 1.0 } else { 0.0 };
                for p in 0..per {
                    let gp = level * per + p;
                    let Some(place) = row_places[gp] else {
                        acc = f64::NAN;
                        break;
                    };
                    let s: f64 = corners(layout, &planes[gp], place).iter().map(|&(t, w)| w * values[t + c]).sum();
                    acc = if layout.combine == PlaneCombine::Product { acc * s } else { acc + s };
                }
                out[row * width + level * channels + c] = acc;
            }
        }
    }
    out
}

/// dL/d(plane values) from dL/d(features) (`grad`, the layout of [`sample`]'s output).
pub fn backward(layout: &PlaneLayout, values: &[f64], positions: &[[f64; 3]], time: f64, grad: &[f64]) -> Vec<f64> {
    let planes = layout.planes();
    let per = layout.per_level() as usize;
    let channels = layout.channels as usize;
    let width = layout.features() as usize;
    let at = places(layout, &planes, positions, time);
    let mut out = vec![0.0; layout.params() as usize];
    for (row, row_places) in at.iter().enumerate() {
        for level in 0..layout.levels() as usize {
            let level_places: Option<Vec<_>> = (0..per).map(|p| row_places[level * per + p]).collect();
            let Some(level_places) = level_places else { continue };
            for c in 0..channels {
                let g = grad[row * width + level * channels + c];
                let samples: Vec<f64> = (0..per)
                    .map(|p| {
                        let gp = level * per + p;
                        corners(layout, &planes[gp], level_places[p]).iter().map(|&(t, w)| w * values[t + c]).sum()
                    })
                    .collect();
                for (p, &place) in level_places.iter().enumerate() {
                    let gs = match layout.combine {
                        PlaneCombine::Sum => g,
                        PlaneCombine::Product => g * (0..per).filter(|&q| q != p).map(|q| samples[q]).product::<f64>(),
                    };
                    let gp = level * per + p;
                    for (t, w) in corners(layout, &planes[gp], place) {
                        out[t + c] += w * gs;
                    }
                }
            }
        }
    }
    out
}

/// The regularisers' value and gradient (see the module doc; weights as [`PlaneRegularizer`]).
pub fn regularizer(layout: &PlaneLayout, values: &[f64], weights: &PlaneRegularizer) -> (f64, Vec<f64>) {
    let c = layout.channels as usize;
    let mut loss = 0.0;
    let mut grad = vec![0.0; values.len()];
    for plane in layout.planes() {
        let (ru, rv) = (plane.ru as usize, plane.rv as usize);
        let at = |i: usize, j: usize, k: usize| plane.offset as usize + (j * ru + i) * c + k;
        if !plane.has_time {
            let w = f64::from(weights.tv);
            let nu = ((ru - 1) * rv * c) as f64;
            let nv = (ru * (rv - 1) * c) as f64;
            for j in 0..rv {
                for i in 0..ru {
                    for k in 0..c {
                        if i + 1 < ru {
                            let d = values[at(i + 1, j, k)] - values[at(i, j, k)];
                            loss += w * 2.0 * d * d / nu;
                            grad[at(i + 1, j, k)] += w * 4.0 * d / nu;
                            grad[at(i, j, k)] -= w * 4.0 * d / nu;
                        }
                        if j + 1 < rv {
                            let d = values[at(i, j + 1, k)] - values[at(i, j, k)];
                            loss += w * 2.0 * d * d / nv;
                            grad[at(i, j + 1, k)] += w * 4.0 * d / nv;
                            grad[at(i, j, k)] -= w * 4.0 * d / nv;
                        }
                    }
                }
            }
        } else {
            let ws = f64::from(weights.time_smoothness);
            if rv >= 3 {
                let ns = (ru * (rv - 2) * c) as f64;
                for j in 1..rv - 1 {
                    for i in 0..ru {
                        for k in 0..c {
                            let s = values[at(i, j - 1, k)] - 2.0 * values[at(i, j, k)] + values[at(i, j + 1, k)];
                            loss += ws * s * s / ns;
                            grad[at(i, j - 1, k)] += ws * 2.0 * s / ns;
                            grad[at(i, j, k)] -= ws * 4.0 * s / ns;
                            grad[at(i, j + 1, k)] += ws * 2.0 * s / ns;
                        }
                    }
                }
            }
            let wl = f64::from(weights.time_l1);
            let nl = (ru * rv * c) as f64;
            for j in 0..rv {
                for i in 0..ru {
                    for k in 0..c {
                        let x = values[at(i, j, k)];
                        loss += wl * (1.0 - x).abs() / nl;
                        grad[at(i, j, k)] +=
                            wl * if x > 1.0 {
                                1.0
                            } else if x < 1.0 {
                                -1.0
                            } else {
                                0.0
                            } / nl;
                    }
                }
            }
        }
    }
    (loss, grad)
}
