//! Finite-difference scaffolding shared by the 3DGS and 2DGS backward tests: the parameter
//! kinds compared (SH split into the DC term and the rest), access to one parameter value,
//! the GPU gradients flattened per kind, and central differences of a loss over every
//! parameter, skipped where a step changes a discrete decision.

use vksplat::camera::Camera;
use vksplat::reference;
use vksplat::scene::{sh_coeffs, GaussianScene};

/// The parameter kinds compared.
pub const KINDS: [&str; 6] = ["means", "log_scales", "quats", "opacity_logits", "sh_dc", "sh_rest"];

/// Values of kind `kind` per Gaussian at SH degree `degree`.
pub fn slots(kind: usize, degree: u32) -> usize {
    match kind {
        0 | 1 => 3,
        2 => 4,
        3 => 1,
        4 => 3,
        _ => 3 * (sh_coeffs(degree) - 1),
    }
}

/// Value `j` of kind `kind` of Gaussian `i`.
pub fn param(s: &mut GaussianScene, kind: usize, i: usize, j: usize) -> &mut f32 {
    let k = s.coeffs();
    match kind {
        0 => &mut s.means[i][j],
        1 => &mut s.log_scales[i][j],
        2 => &mut s.quats[i][j],
        3 => &mut s.opacity_logits[i],
        4 => &mut s.sh[i * 3 * k + j],
        _ => &mut s.sh[i * 3 * k + 3 + j],
    }
}

/// The gradients (in a scene's layout) of kind `kind`, Gaussian-major, as f64.
pub fn gpu_values(grads: &GaussianScene, kind: usize) -> Vec<f64> {
    let k = grads.coeffs();
    let mut out = Vec::new();
    for i in 0..grads.len() {
        match kind {
            0 => out.extend(grads.means[i].map(f64::from)),
            1 => out.extend(grads.log_scales[i].map(f64::from)),
            2 => out.extend(grads.quats[i].map(f64::from)),
            3 => out.push(f64::from(grads.opacity_logits[i])),
            4 => out.extend(grads.sh[i * 3 * k..i * 3 * k + 3].iter().map(|&v| f64::from(v))),
            _ => out.extend(grads.sh[i * 3 * k + 3..(i + 1) * 3 * k].iter().map(|&v| f64::from(v))),
        }
    }
    out
}

/// How [`finite_differences`] differentiates.
#[derive(Clone, Copy, PartialEq, Eq)]
pub enum Difference {
    /// `(L(v + h) − L(v − h)) / 2h`, h = 1e-4·max(|v|, 1).
    Central,
    /// Central differences at h and h/2, Richardson-extrapolated (`(4 d(h/2) − d(h)) / 3`,
    /// error O(h⁴)): for strongly curved losses (nearly edge-on surfels).
    Richardson,
}

/// Per kind, per (Gaussian, slot): dL/dparameter by finite differences of `loss`, `None` where
/// a step makes `same_decisions(stepped scene)` false; and how many were skipped.
pub fn finite_differences(
    scene: &GaussianScene,
    how: Difference,
    loss: impl Fn(&GaussianScene) -> f64,
    same_decisions: impl Fn(&GaussianScene) -> bool,
) -> (Vec<Vec<Option<f64>>>, usize) {
    let mut skipped = 0;
    let fd = (0..KINDS.len())
        .map(|kind| {
            let mut out = Vec::new();
            for i in 0..scene.len() {
                for j in 0..slots(kind, scene.sh_degree) {
                    let v = *param(&mut scene.clone(), kind, i, j);
                    let central = |h: f32| -> Option<f64> {
                        let mut plus = scene.clone();
                        let mut minus = scene.clone();
                        *param(&mut plus, kind, i, j) = v + h;
                        *param(&mut minus, kind, i, j) = v - h;
                        if !same_decisions(&plus) || !same_decisions(&minus) {
                            return None;
                        }
                        let step = f64::from(v + h) - f64::from(v - h);
                        Some((loss(&plus) - loss(&minus)) / step)
                    };
                    let h = 1e-4 * v.abs().max(1.0);
                    let d = match how {
                        Difference::Central => central(h),
                        Difference::Richardson => {
                            central(h).and_then(|d1| central(0.5 * h).map(|d2| (4.0 * d2 - d1) / 3.0))
                        }
                    };
                    skipped += usize::from(d.is_none());
                    out.push(d);
                }
            }
            out
        })
        .collect();
    (fd, skipped)
}

/// Every parameter (or gradient) of a scene as raw f32 bits, in buffer order: for bit-identity
/// checks (deterministic mode, shape and alpha-box on/off comparisons).
pub fn scene_bits(s: &GaussianScene) -> Vec<u32> {
    let mut v: Vec<u32> = s.means.iter().flatten().map(|x| x.to_bits()).collect();
    v.extend(s.log_scales.iter().flatten().map(|x| x.to_bits()));
    v.extend(s.quats.iter().flatten().map(|x| x.to_bits()));
    v.extend(s.opacity_logits.iter().map(|x| x.to_bits()));
    v.extend(s.sh.iter().map(|x| x.to_bits()));
    v
}

/// Every discrete decision of the reference forward (tests/backward.rs's module docs): per Gaussian visibility, tile
/// rectangle and clamp mask, the depth order, per pixel each Gaussian's skip / blend / stop.
pub fn signature(scene: &GaussianScene, cam: &Camera) -> Vec<u64> {
    signature_of(&reference::project(scene, cam, 3).expect("project"), cam)
}

pub fn signature_of(projected: &[reference::ProjectedGaussian], cam: &Camera) -> Vec<u64> {
    let mut sig = Vec::new();
    for p in projected {
        let (lo, hi) = p.tile_rect;
        sig.push(u64::from(p.visible) | (u64::from(p.clamped[0]) << 1) | (u64::from(p.clamped[1]) << 2));
        sig.push(
            u64::from(p.clamped[2]) | (u64::from(lo[0]) << 8) | (u64::from(lo[1]) << 24) | (u64::from(hi[0]) << 40),
        );
        sig.push(u64::from(hi[1]));
    }
    sig.extend(reference::depth_order(projected).into_iter().map(|i| i as u64));
    let grid = reference::tile_grid(cam.width, cam.height, 16);
    let lists = reference::tile_lists(projected, grid);
    for y in 0..cam.height {
        for x in 0..cam.width {
            let list = &lists[((y / 16) * grid[0] + x / 16) as usize];
            let (cx, cy) = (f64::from(x) + 0.5, f64::from(y) + 0.5);
            let mut t = 1.0f64;
            for &gi in list {
                let g = &projected[gi];
                let (dx, dy) = (g.mean2d[0] - cx, g.mean2d[1] - cy);
                let [a, b, c] = g.conic;
                let power = -0.5 * (a * dx * dx + c * dy * dy) - b * dx * dy;
                let alpha = (g.opacity * power.exp()).min(0.99);
                let code = if power > 0.0 || alpha < 1.0 / 255.0 {
                    1
                } else if t * (1.0 - alpha) < 1e-4 {
                    2
                } else {
                    3
                };
                sig.push((gi as u64) << 2 | code);
                if code == 2 {
                    break;
                }
                if code == 3 {
                    t *= 1.0 - alpha;
                }
            }
            sig.push(u64::MAX);
        }
    }
    sig
}

/// Random per-pixel loss weights on the colour, depth and alpha of a frame, over a random
/// background: `L = Σ w·rgb + Σ v·depth + Σ u·alpha` (the antialiased and camera-model tests'
/// loss; the weights are the pixel gradients handed to the backward).
pub struct PixelWeights {
    pub rgb: Vec<f32>,
    pub depth: Vec<f32>,
    pub alpha: Vec<f32>,
    pub background: [f32; 3],
}

impl PixelWeights {
    /// rgb and alpha weights in ±1, depth in ±0.2, background in [0, 1).
    pub fn random(g: &mut super::Gen, pixels: usize) -> Self {
        Self {
            rgb: (0..3 * pixels).map(|_| g.range(-1.0, 1.0)).collect(),
            depth: (0..pixels).map(|_| g.range(-0.2, 0.2)).collect(),
            alpha: (0..pixels).map(|_| g.range(-1.0, 1.0)).collect(),
            background: [g.unit(), g.unit(), g.unit()],
        }
    }

    /// `L` of the f64 reference render of `s` (SH degree 3) with `options`.
    pub fn loss(&self, s: &GaussianScene, cam: &Camera, options: &reference::ReferenceOptions) -> f64 {
        let img = reference::render_with(s, cam, self.background.map(f64::from), 3, options).expect("render");
        let mut l = 0.0;
        for (i, px) in img.rgb.iter().enumerate() {
            for (c, v) in px.iter().enumerate() {
                l += f64::from(self.rgb[3 * i + c]) * v;
            }
            l += f64::from(self.depth[i]) * img.depth[i] + f64::from(self.alpha[i]) * img.alpha[i];
        }
        l
    }
}

/// Holds the GPU gradients `got` to the finite differences `fd` (per kind, from
/// [`finite_differences`]): every compared slot finite and within relative error 1e-3, the error
/// `|gpu − fd| / max(|fd|, 1e-2 · largest |fd| of the kind)`; `worst` keeps the largest per
/// kind. `what` labels a failure. Returns how many slots were compared.
pub fn assert_gradients_match(got: &GaussianScene, fd: &[Vec<Option<f64>>], worst: &mut [f64; 6], what: &str) -> usize {
    let mut compared = 0;
    for kind in 0..KINDS.len() {
        let values = gpu_values(got, kind);
        let want = &fd[kind];
        assert_eq!(values.len(), want.len(), "{what}: {} count", KINDS[kind]);
        let largest = want.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
        for (slot, (g, f)) in values.iter().zip(want).enumerate() {
            let Some(f) = f else { continue };
            compared += 1;
            let at = || {
                let k = slots(kind, got.sh_degree);
                format!("{what} {} splat {} slot {}: gpu {g:e} fd {f:e}", KINDS[kind], slot / k, slot % k)
            };
            assert!(g.is_finite(), "{}", at());
            let err = (g - f).abs() / f.abs().max(1e-2 * largest).max(1e-30);
            worst[kind] = worst[kind].max(err);
            assert!(err <= 1e-3, "relative error {err:e}: {}", at());
        }
    }
    compared
}
