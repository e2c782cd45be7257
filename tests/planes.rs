//! Feature planes (`kernels::FeaturePlanes`) against the f64 reference (`reference::planes`),
//! and the reference's backward and regularisers against f64 central differences:
//! - triplanes and hexplanes, summed and multiplied, 1 to 64 channels, 1 to 3 levels, 2-texel
//!   planes; 0, 1, 37 and 3,001 rows at random positions, some outside the box (clamped) and
//!   on its faces, times inside and outside [0, 1]; features into the middle of wider poisoned
//!   rows (the rows' other floats must stay as they were);
//! - the backward in every accumulation mode into poisoned gradients, the deterministic one
//!   bit-identical run to run;
//! - the regularisers added onto a gradient already there, their value;
//! - non-finite positions give NaN features and no gradient; bad layouts, values, times,
//!   weights, row shapes and scratches are errors.

mod common;

use common::Gen;

use vksplat::kernels::{
    FeaturePlanes, FeatureRows, GpuPlanes, PlaneCombine, PlaneLayout, PlaneRegularizer, PlaneScratch,
};
use vksplat::reference::planes as reference;
use vksplat::render::BackwardMode;
use vksplat::vk::{Buffer, Recorder};

const LO: [f32; 3] = [-1.0, -0.5, 0.25];
const HI: [f32; 3] = [1.0, 1.5, 0.75];

/// The layouts every test runs: (name, layout).
fn layouts() -> Vec<(&'static str, PlaneLayout)> {
    vec![
        ("triplane sum C1 [2]", PlaneLayout::triplane(1, &[2], LO, HI).expect("layout")),
        (
            "triplane product C5 [3, 7]",
            PlaneLayout::triplane(5, &[3, 7], LO, HI).expect("layout").with_combine(PlaneCombine::Product),
        ),
        ("hexplane product C16 [4, 9] T5", PlaneLayout::hexplane(16, &[4, 9], 5, LO, HI).expect("layout")),
        (
            "hexplane sum C64 [2, 5, 3] T2",
            PlaneLayout::hexplane(64, &[2, 5, 3], 2, LO, HI).expect("layout").with_combine(PlaneCombine::Sum),
        ),
    ]
}

/// Positions: mostly inside the box, some outside it (clamped) and some on its faces.
fn positions(g: &mut Gen, n: usize) -> Vec<[f32; 3]> {
    (0..n)
        .map(|_| {
            [0, 1, 2].map(|a| {
                let (lo, hi) = (LO[a], HI[a]);
                match g.below(10) {
                    0 => lo - g.range(0.0, 1.0),
                    1 => hi + g.range(0.0, 1.0),
                    2 => {
                        if g.below(2) == 0 {
                            lo
                        } else {
                            hi
                        }
                    }
                    _ => g.range(lo, hi),
                }
            })
        })
        .collect()
}

/// Plane values around the layout's start (a product's factors near 1 keep every term of
/// its gradient of one size).
fn values(g: &mut Gen, layout: &PlaneLayout) -> Vec<f32> {
    let base = layout.initial_values(g.0.next_u64());
    base.iter().map(|v| v + g.range(-0.3, 0.3)).collect()
}

fn f64s(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| f64::from(x)).collect()
}

fn rows64(p: &[[f32; 3]]) -> Vec<[f64; 3]> {
    p.iter().map(|r| r.map(f64::from)).collect()
}

struct Case {
    layout: PlaneLayout,
    values: Vec<f32>,
    positions: Vec<[f32; 3]>,
    time: f32,
}

fn case(g: &mut Gen, layout: &PlaneLayout, n: usize) -> Case {
    let time = match g.below(6) {
        0 => 0.0,
        1 => 1.0,
        2 => g.range(-0.5, 0.0),
        3 => g.range(1.0, 1.5),
        _ => g.unit(),
    };
    Case { layout: layout.clone(), values: values(g, layout), positions: positions(g, n), time }
}

/// Stride and offset of the feature rows inside wider ones.
const PAD_BEFORE: u32 = 3;
const PAD_AFTER: u32 = 2;
const SENTINEL: f32 = -12345.5;

struct Gpu {
    planes: GpuPlanes,
    positions: Buffer,
    scratch: PlaneScratch,
}

fn upload(kernels: &FeaturePlanes, c: &Case, deterministic: bool) -> Gpu {
    let ctx = common::ctx();
    let flat: Vec<f32> = c.positions.iter().flatten().copied().collect();
    Gpu {
        planes: GpuPlanes::upload(&ctx, &c.layout, &c.values).expect("planes"),
        positions: Buffer::from_slice(&ctx, "positions", &padded(&flat)).expect("positions"),
        scratch: kernels.scratch(&ctx, &c.layout, c.positions.len(), deterministic).expect("scratch"),
    }
}

fn padded(v: &[f32]) -> Vec<f32> {
    if v.is_empty() {
        vec![0.0]
    } else {
        v.to_vec()
    }
}

/// The GPU features (rows of `features` floats) and the whole padded buffer.
fn forward(kernels: &FeaturePlanes, c: &Case, gpu: &Gpu) -> (Vec<f32>, Vec<f32>) {
    let ctx = common::ctx();
    let n = c.positions.len() as u32;
    let width = c.layout.features();
    let stride = PAD_BEFORE + width + PAD_AFTER;
    let out = Buffer::from_slice(&ctx, "features", &vec![SENTINEL; (n * stride).max(1) as usize]).expect("out");
    let mut rec = Recorder::new(&ctx).expect("recorder");
    let rows = FeatureRows { buffer: &out, stride, offset: PAD_BEFORE };
    kernels.record_forward(&mut rec, &gpu.planes, &gpu.positions, n, c.time, rows, &gpu.scratch).expect("forward");
    rec.submit_and_wait().expect("submit");
    common::assert_validation_clean(&ctx);
    let all: Vec<f32> = out.download((n * stride).max(1) as usize).expect("download");
    let features = (0..n as usize)
        .flat_map(|r| all[r * stride as usize + PAD_BEFORE as usize..][..width as usize].to_vec())
        .collect();
    (features, all)
}

/// dL/d(planes) on the GPU from dL/d(features) `grad` (packed rows).
fn backward(kernels: &FeaturePlanes, c: &Case, gpu: &Gpu, grad: &[f32], mode: BackwardMode) -> Vec<f32> {
    let ctx = common::ctx();
    let n = c.positions.len() as u32;
    let grad_buf = Buffer::from_slice(&ctx, "grad features", &padded(grad)).expect("grad");
    let params = c.layout.params() as usize;
    let out = Buffer::from_slice(&ctx, "grad planes", &vec![f32::NAN; params]).expect("out");
    let mut rec = Recorder::new(&ctx).expect("recorder");
    let rows = FeatureRows::packed(&grad_buf, c.layout.features());
    kernels.record_backward(&mut rec, &gpu.planes, n, rows, &out, mode, &gpu.scratch).expect("backward");
    rec.submit_and_wait().expect("submit");
    common::assert_validation_clean(&ctx);
    out.download(params).expect("download")
}

fn modes() -> Vec<BackwardMode> {
    let mut m = vec![BackwardMode::CasLoop, BackwardMode::Deterministic, BackwardMode::Auto];
    if common::ctx().info().float32_atomic_add {
        m.push(BackwardMode::FloatAtomic);
    }
    m
}

#[test]
fn features_match_the_reference() {
    let mut rng = common::Rng::for_test("planes_forward");
    let mut g = Gen(&mut rng);
    let kernels = FeaturePlanes::new(&common::ctx()).expect("passes");
    for (name, layout) in layouts() {
        for n in [0usize, 1, 37, 3001] {
            let c = case(&mut g, &layout, n);
            let gpu = upload(&kernels, &c, false);
            let (got, all) = forward(&kernels, &c, &gpu);
            let want = reference::sample(&c.layout, &f64s(&c.values), &rows64(&c.positions), f64::from(c.time));
            let mut worst = 0.0f64;
            for (i, (&gv, &w)) in got.iter().zip(&want).enumerate() {
                let err = (f64::from(gv) - w).abs() / (1.0 + w.abs());
                worst = worst.max(err);
                assert!(
                    gv.is_finite() && err <= 2e-6,
                    "{name} n={n}: feature {i}: gpu {gv} want {w} (time {})",
                    c.time
                );
            }
            let width = layout.features() as usize;
            let stride = width + (PAD_BEFORE + PAD_AFTER) as usize;
            for r in 0..n {
                for k in (0..PAD_BEFORE as usize).chain(PAD_BEFORE as usize + width..stride) {
                    assert_eq!(
                        all[r * stride + k],
                        SENTINEL,
                        "{name} n={n}: row {r}'s float {k} outside the features was written"
                    );
                }
            }
            if n > 0 {
                eprintln!("{name} n={n}: worst relative error {worst:.1e}");
            }
        }
    }
}

/// Per plane float, Σ |terms| of its gradient (the reference backward of |values| and |grad|):
/// the scale its f32 rounding is measured against.
fn gradient_scale(c: &Case, grad: &[f64]) -> Vec<f64> {
    let abs_values: Vec<f64> = c.values.iter().map(|v| f64::from(v.abs())).collect();
    let abs_grad: Vec<f64> = grad.iter().map(|v| v.abs()).collect();
    reference::backward(&c.layout, &abs_values, &rows64(&c.positions), f64::from(c.time), &abs_grad)
}

#[test]
fn plane_gradients_match_the_reference_in_every_mode() {
    let mut rng = common::Rng::for_test("planes_backward");
    let mut g = Gen(&mut rng);
    let kernels = FeaturePlanes::new(&common::ctx()).expect("passes");
    for (name, layout) in layouts() {
        for n in [0usize, 1, 37, 3001] {
            let c = case(&mut g, &layout, n);
            let gpu = upload(&kernels, &c, true);
            forward(&kernels, &c, &gpu);
            let grad: Vec<f32> = (0..n * layout.features() as usize)
                .map(|_| if g.below(8) == 0 { 0.0 } else { g.range(-1.0, 1.0) })
                .collect();
            let grad64 = f64s(&grad);
            let want =
                reference::backward(&c.layout, &f64s(&c.values), &rows64(&c.positions), f64::from(c.time), &grad64);
            let scale = gradient_scale(&c, &grad64);
            for mode in modes() {
                let got = backward(&kernels, &c, &gpu, &grad, mode);
                for (i, (&gv, &w)) in got.iter().zip(&want).enumerate() {
                    let err = (f64::from(gv) - w).abs();
                    assert!(
                        gv.is_finite() && err <= 1e-5 * scale[i] + 1e-7,
                        "{name} n={n} {mode:?}: plane float {i}: gpu {gv} want {w} (scale {})",
                        scale[i]
                    );
                }
                if mode == BackwardMode::Deterministic {
                    let again = backward(&kernels, &c, &gpu, &grad, mode);
                    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                    assert_eq!(bits(&got), bits(&again), "{name} n={n}: the deterministic backward differs run to run");
                }
            }
        }
    }
}

/// L = Σ w · features (fixed random w) has dL/d(values) = the reference backward of w.
#[test]
fn reference_backward_matches_finite_differences() {
    let mut rng = common::Rng::for_test("planes_reference_fd");
    let mut g = Gen(&mut rng);
    for (name, layout) in layouts() {
        let c = case(&mut g, &layout, 23);
        let values = f64s(&c.values);
        let pos = rows64(&c.positions);
        let t = f64::from(c.time);
        let w: Vec<f64> = (0..23 * layout.features() as usize).map(|_| f64::from(g.range(-1.0, 1.0))).collect();
        let loss =
            |v: &[f64]| -> f64 { reference::sample(&c.layout, v, &pos, t).iter().zip(&w).map(|(f, w)| f * w).sum() };
        let want = reference::backward(&c.layout, &values, &pos, t, &w);
        let largest = want.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        assert!(largest > 0.0, "{name}: no gradient at all");
        // Every float of small layouts, a spread of the large one's.
        let step = (values.len() / 400).max(1);
        for i in (0..values.len()).step_by(step) {
            let h = 1e-4;
            let mut v = values.clone();
            v[i] += h;
            let up = loss(&v);
            v[i] -= 2.0 * h;
            let down = loss(&v);
            let fd = (up - down) / (2.0 * h);
            assert!((fd - want[i]).abs() <= 1e-7 * (1.0 + largest), "{name}: float {i}: backward {} fd {fd}", want[i]);
        }
    }
}

#[test]
fn regularizers_match_the_reference_and_finite_differences() {
    let mut rng = common::Rng::for_test("planes_regularizer");
    let mut g = Gen(&mut rng);
    let ctx = common::ctx();
    let kernels = FeaturePlanes::new(&ctx).expect("passes");
    let weights = PlaneRegularizer { tv: 0.7, time_smoothness: 1.3, time_l1: 0.4 };
    for (name, layout) in layouts() {
        let c = case(&mut g, &layout, 1);
        let values = f64s(&c.values);
        let (want_loss, want_grad) = reference::regularizer(&c.layout, &values, &weights);
        // Central differences of the reference (L1's kink at 1 is away from every value: they
        // are 1 ± 0.3 drawn in f32, never exactly 1 but by chance).
        let largest = want_grad.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let step = (values.len() / 300).max(1);
        for i in (0..values.len()).step_by(step) {
            if (values[i] - 1.0).abs() < 1e-3 {
                continue;
            }
            let h = 1e-5;
            let mut v = values.clone();
            v[i] += h;
            let up = reference::regularizer(&c.layout, &v, &weights).0;
            v[i] -= 2.0 * h;
            let down = reference::regularizer(&c.layout, &v, &weights).0;
            let fd = (up - down) / (2.0 * h);
            assert!(
                (fd - want_grad[i]).abs() <= 1e-6 * (1.0 + largest),
                "{name}: float {i}: gradient {} fd {fd}",
                want_grad[i]
            );
        }
        // The GPU adds onto what the gradient holds.
        let gpu = upload(&kernels, &c, false);
        let before: Vec<f32> = (0..layout.params()).map(|_| g.range(-1.0, 1.0)).collect();
        let grad = Buffer::from_slice(&ctx, "grad planes", &before).expect("grad");
        let mut rec = Recorder::new(&ctx).expect("recorder");
        kernels.record_regularizer(&mut rec, &gpu.planes, &grad, &weights, &gpu.scratch).expect("regularizer");
        rec.submit_and_wait().expect("submit");
        common::assert_validation_clean(&ctx);
        let got: Vec<f32> = grad.download(layout.params() as usize).expect("download");
        for (i, ((&gv, &b), &w)) in got.iter().zip(&before).zip(&want_grad).enumerate() {
            let want = f64::from(b) + w;
            assert!(
                gv.is_finite() && (f64::from(gv) - want).abs() <= 1e-5 * (1.0 + largest),
                "{name}: gradient float {i}: gpu {gv} want {want}"
            );
        }
        let got_loss = gpu.scratch.regularizer_loss().expect("loss");
        assert!(
            (got_loss - want_loss).abs() <= 1e-5 * want_loss.max(1e-3),
            "{name}: loss gpu {got_loss} want {want_loss}"
        );
        eprintln!("{name}: regularizer {want_loss:.6e}");
    }
}

#[test]
fn non_finite_positions_give_nan_features_and_no_gradient() {
    let mut rng = common::Rng::for_test("planes_non_finite");
    let mut g = Gen(&mut rng);
    let kernels = FeaturePlanes::new(&common::ctx()).expect("passes");
    for (name, layout) in layouts() {
        let mut c = case(&mut g, &layout, 9);
        c.positions[2][0] = f32::NAN;
        c.positions[5][1] = f32::INFINITY;
        c.positions[7] = [f32::NEG_INFINITY; 3];
        let gpu = upload(&kernels, &c, true);
        let (got, _) = forward(&kernels, &c, &gpu);
        let width = layout.features() as usize;
        for r in 0..9 {
            let bad = [2, 5, 7].contains(&r);
            for k in 0..width {
                let v = got[r * width + k];
                assert_eq!(v.is_nan(), bad, "{name}: row {r} feature {k} is {v}");
            }
        }
        // Gradient only from the finite rows: equal to the backward without the others.
        let mut grad: Vec<f32> = (0..9 * width).map(|_| g.range(-1.0, 1.0)).collect();
        let mut want_grad = grad.clone();
        for r in [2, 5, 7] {
            want_grad[r * width..(r + 1) * width].iter_mut().for_each(|v| *v = 0.0);
        }
        let want = reference::backward(
            &c.layout,
            &f64s(&c.values),
            &rows64(&c.positions),
            f64::from(c.time),
            &f64s(&want_grad),
        );
        let scale = gradient_scale(&c, &f64s(&grad));
        for mode in modes() {
            let got = backward(&kernels, &c, &gpu, &grad, mode);
            for (i, (&gv, &w)) in got.iter().zip(&want).enumerate() {
                assert!(
                    gv.is_finite() && (f64::from(gv) - w).abs() <= 1e-5 * scale[i] + 1e-7,
                    "{name} {mode:?}: float {i}: gpu {gv} want {w}"
                );
            }
        }
        grad.clear();
    }
}

#[test]
fn misuse_is_an_error() {
    let ctx = common::ctx();
    let kernels = FeaturePlanes::new(&ctx).expect("passes");
    // Layouts.
    assert!(PlaneLayout::triplane(0, &[4], LO, HI).is_err(), "0 channels");
    assert!(PlaneLayout::triplane(65, &[4], LO, HI).is_err(), "65 channels");
    assert!(PlaneLayout::triplane(4, &[], LO, HI).is_err(), "no levels");
    assert!(PlaneLayout::triplane(4, &[2, 2, 2, 2, 2], LO, HI).is_err(), "5 levels");
    assert!(PlaneLayout::triplane(4, &[1], LO, HI).is_err(), "a 1-texel plane");
    assert!(PlaneLayout::hexplane(4, &[4], 1, LO, HI).is_err(), "a 1-texel time axis");
    assert!(PlaneLayout::triplane(4, &[4097], LO, HI).is_err(), "too fine");
    assert!(PlaneLayout::triplane(64, &[4096], LO, HI).is_err(), "more than a storage buffer");
    assert!(PlaneLayout::triplane(4, &[4], [0.0; 3], [1.0, 0.0, 1.0]).is_err(), "an empty box");
    assert!(PlaneLayout::triplane(4, &[4], [f32::NAN, 0.0, 0.0], [1.0; 3]).is_err(), "a NaN box");
    let layout = PlaneLayout::hexplane(3, &[4, 6], 3, LO, HI).expect("layout");
    let values = layout.initial_values(7);
    assert!(GpuPlanes::upload(&ctx, &layout, &values[1..]).is_err(), "too few values");
    let mut nan = values.clone();
    nan[5] = f32::NAN;
    assert!(GpuPlanes::upload(&ctx, &layout, &nan).is_err(), "a NaN value");
    let planes = GpuPlanes::upload(&ctx, &layout, &values).expect("planes");
    let positions = Buffer::from_slice(&ctx, "positions", &[0.0f32; 30]).expect("positions");
    let out = Buffer::from_slice(&ctx, "out", &vec![0.0f32; 10 * 6]).expect("out");
    let grad_planes = Buffer::with_len::<f32>(&ctx, "grad", layout.params() as usize).expect("grad");
    let scratch = kernels.scratch(&ctx, &layout, 10, false).expect("scratch");
    let short = Buffer::from_slice(&ctx, "short", &vec![0.0f32; 59]).expect("short");
    let other = PlaneLayout::triplane(3, &[4, 6], LO, HI).expect("layout");
    let other_scratch = kernels.scratch(&ctx, &other, 10, false).expect("scratch");
    let mut rec = Recorder::new(&ctx).expect("recorder");
    let rows = FeatureRows::packed(&out, 6);
    assert!(kernels.record_forward(&mut rec, &planes, &positions, 10, f32::NAN, rows, &scratch).is_err(), "NaN time");
    assert!(
        kernels.record_forward(&mut rec, &planes, &positions, 11, 0.5, rows, &scratch).is_err(),
        "rows past the scratch"
    );
    assert!(
        kernels
            .record_forward(&mut rec, &planes, &positions, 10, 0.5, FeatureRows::packed(&short, 6), &scratch)
            .is_err(),
        "short output"
    );
    let overlapping = FeatureRows { buffer: &out, stride: 6, offset: 1 };
    assert!(
        kernels.record_forward(&mut rec, &planes, &positions, 10, 0.5, overlapping, &scratch).is_err(),
        "features past the row"
    );
    assert!(
        kernels
            .record_backward(&mut rec, &planes, 10, rows, &grad_planes, BackwardMode::Deterministic, &scratch)
            .is_err(),
        "the deterministic backward without its scratch"
    );
    assert!(
        kernels.record_forward(&mut rec, &planes, &positions, 10, 0.5, rows, &other_scratch).is_err(),
        "another layout's scratch"
    );
    let bad = PlaneRegularizer { tv: -1.0, ..Default::default() };
    assert!(kernels.record_regularizer(&mut rec, &planes, &grad_planes, &bad, &scratch).is_err(), "a negative weight");
    if !ctx.info().float32_atomic_add {
        assert!(
            kernels
                .record_backward(&mut rec, &planes, 10, rows, &grad_planes, BackwardMode::FloatAtomic, &scratch)
                .is_err(),
            "float atomics on a device without them"
        );
    }
    drop(rec);
    common::assert_validation_clean(&ctx);
}
