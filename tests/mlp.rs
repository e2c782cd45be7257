//! The per-row MLP (`kernels::Mlp`) against the f64 reference (`reference::adapter`'s network):
//! - networks of 1 to 4 layers (1 to 128 inputs, up to 64 wide; one too large for shared
//!   memory), 0, 1, 33 and 9,000 rows (two backward dispatches), inputs and outputs inside
//!   wider strided rows, outputs poisoned (the rows' other floats must stay);
//! - every variant: row tiles with the activations in shared memory, one invocation per row
//!   with the parameters from the buffer and from shared memory (those two the same bits);
//! - the backward of both shapes: the parameter gradient and the input gradients into poisoned
//!   buffers, bit-identical run to run, without input gradients too;
//! - the reference's input gradient against central differences;
//! - misuse is an error.

mod common;

use common::mlp::{away_from_kinks, random_params};
use common::Gen;

use vksplat::kernels::{FeatureRows, GpuMlp, Mlp, MlpParams, MlpVariant};
use vksplat::reference::adapter as reference;
use vksplat::vk::{Buffer, Recorder};

const SENTINEL: f32 = -4321.25;
const IN_PAD: (u32, u32) = (2, 3);
const OUT_PAD: (u32, u32) = (1, 4);

fn f64s(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| f64::from(x)).collect()
}

fn shapes() -> Vec<Vec<u32>> {
    vec![vec![1, 1], vec![7, 16, 3], vec![48, 64, 64, 13], vec![128, 64, 64, 64, 64]]
}

/// Rows of `width` floats inside rows of `pad.0 + width + pad.1`, the padding `SENTINEL`.
fn padded_rows(packed: &[f32], width: usize, pad: (u32, u32)) -> Vec<f32> {
    let stride = width + (pad.0 + pad.1) as usize;
    let n = packed.len() / width.max(1);
    let mut out = vec![SENTINEL; (n * stride).max(1)];
    for r in 0..n {
        out[r * stride + pad.0 as usize..][..width].copy_from_slice(&packed[r * width..(r + 1) * width]);
    }
    out
}

fn rows(buffer: &Buffer, width: u32, pad: (u32, u32)) -> FeatureRows<'_> {
    FeatureRows { buffer, stride: pad.0 + width + pad.1, offset: pad.0 }
}

/// Packed rows out of padded ones, checking the padding kept its sentinel.
fn unpad(all: &[f32], n: usize, width: usize, pad: (u32, u32), what: &str) -> Vec<f32> {
    let stride = width + (pad.0 + pad.1) as usize;
    let mut out = Vec::with_capacity(n * width);
    for r in 0..n {
        let row = &all[r * stride..(r + 1) * stride];
        assert!(
            row[..pad.0 as usize].iter().chain(&row[pad.0 as usize + width..]).all(|&v| v == SENTINEL),
            "{what}: row {r}'s padding was written"
        );
        out.extend(&row[pad.0 as usize..pad.0 as usize + width]);
    }
    out
}

fn forward(mlp_passes: &Mlp, mlp: &GpuMlp, inputs: &[f32], n: usize) -> Vec<f32> {
    let ctx = common::ctx();
    let dims = mlp_passes.dims();
    let (din, dout) = (dims[0] as usize, *dims.last().expect("dims") as usize);
    let input_buf = Buffer::from_slice(&ctx, "inputs", &padded_rows(inputs, din, IN_PAD)).expect("inputs");
    let out_len = (n * (dout + (OUT_PAD.0 + OUT_PAD.1) as usize)).max(1);
    let out = Buffer::from_slice(&ctx, "outputs", &vec![SENTINEL; out_len]).expect("outputs");
    let mut rec = Recorder::new(&ctx).expect("recorder");
    mlp_passes
        .record_forward(&mut rec, mlp, n as u32, rows(&input_buf, din as u32, IN_PAD), rows(&out, dout as u32, OUT_PAD))
        .expect("forward");
    rec.submit_and_wait().expect("submit");
    common::assert_validation_clean(&ctx);
    let all: Vec<f32> = out.download(out_len).expect("download");
    unpad(&all, n, dout, OUT_PAD, "outputs")
}

/// (parameter gradient, input gradients if asked).
fn backward(
    mlp_passes: &Mlp,
    mlp: &GpuMlp,
    inputs: &[f32],
    grad_out: &[f32],
    n: usize,
    input_grads: bool,
) -> (Vec<f32>, Vec<f32>) {
    let ctx = common::ctx();
    let dims = mlp_passes.dims();
    let (din, dout) = (dims[0] as usize, *dims.last().expect("dims") as usize);
    let input_buf = Buffer::from_slice(&ctx, "inputs", &padded_rows(inputs, din, IN_PAD)).expect("inputs");
    let gout = Buffer::from_slice(&ctx, "grad outputs", &padded_rows(grad_out, dout, OUT_PAD)).expect("grad outputs");
    let gin_len = (n * (din + (IN_PAD.0 + IN_PAD.1) as usize)).max(1);
    let gin = Buffer::from_slice(&ctx, "grad inputs", &vec![SENTINEL; gin_len]).expect("grad inputs");
    mlp.grads.upload(&vec![f32::NAN; mlp.param_count() as usize]).expect("poison");
    let scratch = mlp_passes.scratch(&ctx, n as u32).expect("scratch");
    let mut rec = Recorder::new(&ctx).expect("recorder");
    let gin_rows = input_grads.then(|| rows(&gin, din as u32, IN_PAD));
    mlp_passes
        .record_backward(
            &mut rec,
            mlp,
            n as u32,
            rows(&input_buf, din as u32, IN_PAD),
            rows(&gout, dout as u32, OUT_PAD),
            gin_rows,
            &scratch,
        )
        .expect("backward");
    rec.submit_and_wait().expect("submit");
    common::assert_validation_clean(&ctx);
    let all: Vec<f32> = gin.download(gin_len).expect("download");
    let grads = if input_grads {
        unpad(&all, n, din, IN_PAD, "input gradients")
    } else {
        assert!(all.iter().all(|&v| v == SENTINEL), "input gradients written though not asked for");
        Vec::new()
    };
    (mlp.download_grads().expect("grads"), grads)
}

#[test]
fn forward_matches_the_reference_in_every_variant() {
    let ctx = common::ctx();
    let mut rng = common::Rng::for_test("mlp_forward");
    let mut g = Gen(&mut rng);
    for dims in shapes() {
        let mut passes = Mlp::new(&ctx, &dims).expect("passes");
        let params = random_params(&mut g, &dims);
        let mlp = GpuMlp::upload(&ctx, &params).expect("mlp");
        let flat = f64s(&params.flat);
        let fits = MlpParams::count(&dims) * 4 <= ctx.info().max_shared_memory as usize;
        for n in [0usize, 1, 33, 9000] {
            let inputs = away_from_kinks(&mut g, &dims, &params, n);
            let din = dims[0] as usize;
            let dout = *dims.last().expect("dims") as usize;
            let mut per_row = None;
            for variant in [MlpVariant::Tiled, MlpVariant::PerRow, MlpVariant::PerRowSharedWeights] {
                if variant == MlpVariant::PerRowSharedWeights && !fits {
                    assert!(
                        passes.set_variant(variant).is_err(),
                        "{dims:?}: {} parameters in shared memory",
                        flat.len()
                    );
                    continue;
                }
                passes.set_variant(variant).expect("variant");
                let got = forward(&passes, &mlp, &inputs, n);
                for r in 0..n {
                    let want = reference::forward(&dims, &flat, &f64s(&inputs[r * din..(r + 1) * din]));
                    let want = want.last().expect("layers");
                    for k in 0..dout {
                        let v = got[r * dout + k];
                        assert!(
                            v.is_finite() && (f64::from(v) - want[k]).abs() <= 1e-5 * (1.0 + want[k].abs()),
                            "{dims:?} n={n} {variant:?}: row {r} output {k}: gpu {v} want {}",
                            want[k]
                        );
                    }
                }
                let bits: Vec<u32> = got.iter().map(|x| x.to_bits()).collect();
                match variant {
                    MlpVariant::PerRow => per_row = Some(bits),
                    MlpVariant::PerRowSharedWeights => {
                        assert_eq!(
                            per_row.as_ref(),
                            Some(&bits),
                            "{dims:?} n={n}: shared-memory weights give other bits"
                        )
                    }
                    MlpVariant::Tiled | MlpVariant::Auto => {}
                }
            }
        }
    }
}

#[test]
fn backward_matches_the_reference_in_both_shapes() {
    let ctx = common::ctx();
    let mut rng = common::Rng::for_test("mlp_backward");
    let mut g = Gen(&mut rng);
    for dims in shapes() {
        let mut passes = Mlp::new(&ctx, &dims).expect("passes");
        let params = random_params(&mut g, &dims);
        let mlp = GpuMlp::upload(&ctx, &params).expect("mlp");
        let flat = f64s(&params.flat);
        let (din, dout) = (dims[0] as usize, *dims.last().expect("dims") as usize);
        // 9,000 rows: 282 chunks of 32 (two per-row dispatches of 256), 563 tiles of 16.
        for n in [0usize, 1, 33, 9000] {
            let inputs = away_from_kinks(&mut g, &dims, &params, n);
            let grad_out: Vec<f32> = (0..n * dout).map(|_| g.range(-1.0, 1.0)).collect();
            let mut want = vec![0.0f64; flat.len()];
            let mut want_inputs = Vec::with_capacity(n * din);
            for r in 0..n {
                let x = f64s(&inputs[r * din..(r + 1) * din]);
                let up = f64s(&grad_out[r * dout..(r + 1) * dout]);
                want_inputs.extend(reference::backward(&dims, &flat, &x, &up, &mut want));
            }
            let scale = want.iter().fold(1e-3f64, |m, v| m.max(v.abs()));
            for variant in [MlpVariant::Tiled, MlpVariant::PerRow] {
                passes.set_variant(variant).expect("variant");
                let (got, got_inputs) = backward(&passes, &mlp, &inputs, &grad_out, n, true);
                for (p, (&a, &b)) in got.iter().zip(&want).enumerate() {
                    assert!(
                        a.is_finite() && (f64::from(a) - b).abs() <= 2e-5 * scale,
                        "{dims:?} n={n} {variant:?}: parameter {p}: gpu {a} want {b}"
                    );
                }
                assert_eq!(got_inputs.len(), want_inputs.len());
                for (i, (&a, &b)) in got_inputs.iter().zip(&want_inputs).enumerate() {
                    assert!(
                        a.is_finite() && (f64::from(a) - b).abs() <= 1e-5 * (1.0 + b.abs()),
                        "{dims:?} n={n} {variant:?}: input gradient {i}: gpu {a} want {b}"
                    );
                }
                let (again, _) = backward(&passes, &mlp, &inputs, &grad_out, n, false);
                let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(
                    bits(&got),
                    bits(&again),
                    "{dims:?} n={n} {variant:?}: the parameter gradient differs run to run (or with input gradients)"
                );
            }
        }
    }
}

/// dL/dx of `L = Σ_k u_k out_k(x)` against central differences.
#[test]
fn reference_input_gradient_matches_finite_differences() {
    let mut rng = common::Rng::for_test("mlp_input_fd");
    let mut g = Gen(&mut rng);
    for dims in [vec![3u32, 2], vec![7, 9, 5], vec![6, 5, 8, 4]] {
        let params: Vec<f64> = (0..MlpParams::count(&dims)).map(|_| f64::from(g.range(-0.8, 0.8))).collect();
        let x: Vec<f64> = (0..dims[0]).map(|_| f64::from(g.range(-1.0, 1.0))).collect();
        let u: Vec<f64> = (0..*dims.last().expect("dims")).map(|_| f64::from(g.range(-1.0, 1.0))).collect();
        let loss = |x: &[f64]| -> f64 {
            reference::forward(&dims, &params, x).last().expect("layers").iter().zip(&u).map(|(a, b)| a * b).sum()
        };
        let mut unused = vec![0.0; params.len()];
        let want = reference::backward(&dims, &params, &x, &u, &mut unused);
        let h = 1e-6;
        let mut checked = 0;
        for j in 0..x.len() {
            let (mut a, mut b) = (x.clone(), x.clone());
            a[j] += h;
            b[j] -= h;
            let kink = (0..dims.len() - 2).any(|l| {
                let (fa, fb) = (reference::forward(&dims, &params, &a), reference::forward(&dims, &params, &b));
                fa[l].iter().zip(&fb[l]).any(|(p, q)| (*p > 0.0) != (*q > 0.0))
            });
            if kink {
                continue;
            }
            let fd = (loss(&a) - loss(&b)) / (2.0 * h);
            assert!(
                (fd - want[j]).abs() <= 1e-6 * (1.0 + fd.abs()),
                "{dims:?}: input {j}: backward {} fd {fd}",
                want[j]
            );
            checked += 1;
        }
        assert!(checked > 0, "{dims:?}: every input at a kink");
    }
}

#[test]
fn misuse_is_an_error() {
    let ctx = common::ctx();
    let mut rng = common::Rng::for_test("mlp_misuse");
    let mut g = Gen(&mut rng);
    assert!(Mlp::new(&ctx, &[4]).is_err(), "no layers");
    assert!(Mlp::new(&ctx, &[129, 4]).is_err(), "129 inputs");
    assert!(Mlp::new(&ctx, &[4, 65]).is_err(), "65 outputs");
    let passes = Mlp::new(&ctx, &[4, 8, 3]).expect("passes");
    let other = GpuMlp::upload(&ctx, &random_params(&mut g, &[4, 8, 2])).expect("mlp");
    let mlp = GpuMlp::upload(&ctx, &random_params(&mut g, &[4, 8, 3])).expect("mlp");
    let buf = Buffer::with_len::<f32>(&ctx, "rows", 40).expect("buffer");
    let scratch = passes.scratch(&ctx, 4).expect("scratch");
    let mut tiled = Mlp::new(&ctx, &[4, 8, 3]).expect("passes");
    tiled.set_variant(MlpVariant::Tiled).expect("variant");
    let tiled_scratch = tiled.scratch(&ctx, 5).expect("scratch");
    let mut per_row = Mlp::new(&ctx, &[4, 8, 3]).expect("passes");
    per_row.set_variant(MlpVariant::PerRow).expect("variant");
    let mut rec = Recorder::new(&ctx).expect("recorder");
    let (inputs, outputs) = (FeatureRows::packed(&buf, 4), FeatureRows::packed(&buf, 3));
    assert!(passes.record_forward(&mut rec, &other, 5, inputs, outputs).is_err(), "another network's widths");
    assert!(passes.record_forward(&mut rec, &mlp, 11, inputs, outputs).is_err(), "rows past the inputs");
    let narrow = FeatureRows { buffer: &buf, stride: 3, offset: 0 };
    assert!(passes.record_forward(&mut rec, &mlp, 5, narrow, outputs).is_err(), "inputs wider than their rows");
    assert!(
        passes.record_backward(&mut rec, &mlp, 5, inputs, outputs, None, &scratch).is_err(),
        "rows past the scratch"
    );
    assert!(
        per_row.record_backward(&mut rec, &mlp, 5, inputs, outputs, None, &tiled_scratch).is_err(),
        "a tiled scratch for the per-row backward"
    );
    drop(rec);
    common::assert_validation_clean(&ctx);
}
