//! `cargo bench --bench avatar`: the avatar's per-frame passes beside the training step they
//! wrap, same run, on the Khronos rigged figure (© 2017 Cesium, CC BY 4.0, unmodified;
//! ../shared/data/gltf-rigged-figure) with Gaussians on its template
//! (`rig::gaussians_on_surface`, SH 1) at 10,000 and 100,000 Gaussians, filmed at 256×256
//! (`VKSPLAT_BENCH_QUICK=1`: 128×128) from its first dataset camera. Printed per count: the
//! median GPU ms of the skinning forward (deformation) and of the skinning backward with Adam on
//! the canonical means and rotations, and the median wall ms of a plain training step (render,
//! loss, backward, Adam) and of a whole avatar step (pose upload, skinning forward, the step,
//! skinning backward and canonical Adam), alternating per repetition so both share the machine's
//! load, and their ratio; the same with the default structure-aware decoder (a triplane of 16
//! channels at 32 and 64 texels and an MLP 36-32-32-13: its forward and backward + Adam GPU
//! times and its whole step); then the feature planes at the canonical means: a hexplane of
//! 4DGaussians' default shape (32 channels, spatial 64 and 128, time 25, multiplied) over the
//! template's box, the median GPU ms of its forward (locate + sample), its backward in the
//! device's atomic mode and in the deterministic mode, and its regularisers; and the per-row MLP
//! (36-32-32-13 and 36-64-64-13) in each variant, forward and backward. Writes
//! target/bench/avatar.json.

use std::time::Instant;

use vksplat::attributes::{groups, LearningRates};
use vksplat::avatar::synth::{frame_camera, render_skinned_mesh};
use vksplat::avatar::{AvatarModel, AvatarSteps, CanonicalAdam, DecoderConfig, DecoderModel, GpuAvatar, SynthOptions};
use vksplat::bench::median;
use vksplat::kernels::{
    FeaturePlanes, FeatureRows, GpuMlp, GpuPlanes, Mlp, MlpParams, MlpVariant, PlaneLayout, PlaneRegularizer,
};
use vksplat::render::BackwardMode;
use vksplat::render::{GpuScene, RenderOptions};
use vksplat::rig::{gaussians_on_surface, Rig};
use vksplat::train::{StepView, TrainStep};
use vksplat::vk::{Buffer, Recorder};

mod common;

const FIGURE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data/gltf-rigged-figure/RiggedFigure.gltf");
const COUNTS: [usize; 2] = [10_000, 100_000];

fn main() {
    common::main_with(run);
}

fn run() -> vksplat::Result<()> {
    let ctx = common::context()?;
    let info = ctx.info();
    let runs = common::runs(10);
    let size = if common::quick() { 128 } else { 256 };
    common::print_device(&ctx, runs);
    let rig = Rig::load_gltf(FIGURE)?;
    let mesh = rig.mesh.as_ref().ok_or_else(|| vksplat::Error::InvalidArgument("the figure has no mesh".into()))?;
    let opts = SynthOptions { width: size, height: size, ..SynthOptions::default() };
    let camera = frame_camera(&rig, mesh, 10, &opts)?;
    let skin = rig.skin_matrices_world(&rig.world_matrices(&rig.local_pose(0, 0.4)?));
    let (rgb, _) = render_skinned_mesh(mesh, &skin, &camera, 2);
    let target = Buffer::from_slice(&ctx, "target", &rgb)?;
    let view = StepView { camera: &camera, target: &target, mask: None, features: None, objects: None };
    let options = RenderOptions::default();
    let mut lrs = LearningRates::new();
    lrs.set(groups::POSITION, 0.0).set(groups::ROTATION, 0.0);
    let mut json = Vec::new();
    for n in COUNTS {
        let init = gaussians_on_surface(mesh, n, 1, 7)?;
        let model = AvatarModel { canonical: init.scene, joints: init.joints, weights: init.weights };
        let decoder = default_decoder(&model)?;
        let plain_scene = GpuScene::upload(&ctx, &model.canonical)?;
        let (pm, pv) = (GpuScene::zeros_like(&ctx, &plain_scene)?, GpuScene::zeros_like(&ctx, &plain_scene)?);
        let mut plain = TrainStep::new(&ctx, &plain_scene, size as usize * size as usize, false)?;
        let plain_lrs = LearningRates::new();
        // The skinned avatar, then the same with the default decoder (a triplane and an MLP).
        let mut variants = Vec::new();
        for d in [None, Some(&decoder)] {
            let avatar = GpuAvatar::with_decoder(&ctx, &model, &rig, d, false)?;
            avatar.pose(&ctx, &skin, 0.4)?;
            let canonical_adam = CanonicalAdam::new(&ctx, &avatar)?;
            let step = TrainStep::new(&ctx, &avatar.posed, size as usize * size as usize, false)?;
            let (m, v) = (GpuScene::zeros_like(&ctx, &avatar.posed)?, GpuScene::zeros_like(&ctx, &avatar.posed)?);
            let mut lrs = lrs.clone();
            if d.is_some() {
                lrs.set(groups::SCALE, 0.0).set(groups::SH_DC, 0.0);
            }
            variants.push((avatar, canonical_adam, step, m, v, lrs, Vec::new()));
        }
        let mut gpu = Vec::new();
        for (avatar, canonical_adam, step, ..) in &variants {
            let forward = common::time_recording(&ctx, runs, |rec| avatar.record_forward(rec, 0.4))?;
            let steps = AvatarSteps::uniform(1e-4, 1e-4, 1);
            let backward = common::time_recording(&ctx, runs, |rec| {
                canonical_adam.record(rec, avatar, &step.grads.params, &steps, &step.grads.step_gate)
            })?;
            gpu.push((forward, backward));
        }
        let mut plain_ms = Vec::new();
        for i in 0..runs + 2 {
            let it = i as u32 + 1;
            let t = Instant::now();
            plain.run(&plain_scene, &pm, &pv, &view, &options, 0.2, &plain_lrs, it)?;
            if i >= 2 {
                plain_ms.push(t.elapsed().as_secs_f64() * 1e3);
            }
            for (avatar, canonical_adam, step, m, v, lrs, ms) in &mut variants {
                let t = Instant::now();
                avatar.pose(&ctx, &skin, 0.4)?;
                step.run(&avatar.posed, m, v, &view, &options, 0.2, lrs, it)?;
                let mut rec = Recorder::new(&ctx)?;
                let steps = AvatarSteps::uniform(1e-4, 1e-4, it);
                canonical_adam.record(&mut rec, avatar, &step.grads.params, &steps, &step.grads.step_gate)?;
                rec.submit_and_wait()?;
                if i >= 2 {
                    ms.push(t.elapsed().as_secs_f64() * 1e3);
                }
            }
        }
        let p = median(&mut plain_ms);
        let a = median(&mut variants[0].6);
        let d = median(&mut variants[1].6);
        let planes = plane_timings(&ctx, &model.canonical.means, runs)?;
        for dims in [[36u32, 32, 32, 13], [36, 64, 64, 13]] {
            for (variant, forward, backward) in mlp_timings(&ctx, &dims, n as u32, runs)? {
                println!("        MLP {dims:?} {variant:?}: forward {forward:.3} ms GPU, backward (with input gradients) {backward:.3} ms GPU");
                json.push(serde_json::json!({
                    "bench": "avatar_mlp", "device": info.name, "rows": n, "dims": dims, "variant": format!("{variant:?}"),
                    "runs": runs, "forward_gpu_median_ms": forward, "backward_gpu_median_ms": backward,
                }));
            }
        }
        let ((forward, backward), (dec_forward, dec_backward)) = (gpu[0], gpu[1]);
        println!(
            "{n:>7} Gaussians, {size}x{size}: skinning forward {forward:.3} ms GPU, backward + Adam {backward:.3} ms GPU; \
             plain step {p:.2} ms, avatar step {a:.2} ms (ratio {:.3})",
            a / p
        );
        println!(
            "        with the default decoder (triplane C16 [32, 64], MLP 36-32-32-13): forward {dec_forward:.3} ms GPU, \
             backward + Adam {dec_backward:.3} ms GPU; avatar step {d:.2} ms (ratio to plain {:.3})",
            d / p
        );
        println!(
            "        hexplane C32 [64, 128] T25: forward {:.3} ms GPU, backward {:.3} ms GPU ({:?}), deterministic {:.3} ms GPU, \
             regularizers {:.3} ms GPU",
            planes.forward, planes.backward, planes.mode, planes.deterministic, planes.regularizer
        );
        json.push(serde_json::json!({
            "bench": "avatar_planes", "device": info.name, "gaussians": n, "runs": runs,
            "layout": "hexplane C32 [64, 128] T25 product", "forward_gpu_median_ms": planes.forward,
            "backward_gpu_median_ms": planes.backward, "backward_mode": format!("{:?}", planes.mode),
            "deterministic_backward_gpu_median_ms": planes.deterministic,
            "regularizer_gpu_median_ms": planes.regularizer,
        }));
        json.push(serde_json::json!({
            "bench": "avatar_step", "device": info.name, "gaussians": n, "width": size, "height": size,
            "runs": runs, "skin_forward_gpu_median_ms": forward, "skin_backward_adam_gpu_median_ms": backward,
            "plain_step_wall_median_ms": p, "avatar_step_wall_median_ms": a, "ratio": a / p,
            "decoder_forward_gpu_median_ms": dec_forward, "decoder_backward_adam_gpu_median_ms": dec_backward,
            "decoder_step_wall_median_ms": d, "decoder_ratio": d / p,
            "profile": ctx.profile().summary(),
        }));
    }
    common::write_report("avatar", &json)
}

/// The default decoder over the model's box (as `avatar train --planes triplane`).
fn default_decoder(model: &AvatarModel) -> vksplat::Result<DecoderModel> {
    let (lo, hi) = bounds(&model.canonical.means);
    let height = (0..3).map(|a| hi[a] - lo[a]).fold(0.0f32, f32::max);
    DecoderModel::new(&DecoderConfig::default(), lo, hi, height, 1)
}

fn bounds(means: &[[f32; 3]]) -> ([f32; 3], [f32; 3]) {
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for m in means {
        for a in 0..3 {
            lo[a] = lo[a].min(m[a]);
            hi[a] = hi[a].max(m[a]);
        }
    }
    (lo, hi)
}

/// Each MLP variant's forward and backward (parameter and input gradients) over `n` rows.
fn mlp_timings(
    ctx: &std::sync::Arc<vksplat::vk::Context>,
    dims: &[u32],
    n: u32,
    runs: usize,
) -> vksplat::Result<Vec<(MlpVariant, f64, f64)>> {
    let mut passes = Mlp::new(ctx, dims)?;
    let count = MlpParams::count(dims);
    let params = MlpParams { dims: dims.to_vec(), flat: (0..count).map(|i| ((i % 13) as f32 - 6.0) * 0.02).collect() };
    let mlp = GpuMlp::upload(ctx, &params)?;
    let (din, dout) = (dims[0], dims[dims.len() - 1]);
    let inputs: Vec<f32> = (0..n * din).map(|i| ((i % 11) as f32 - 5.0) * 0.1).collect();
    let inputs = Buffer::from_slice(ctx, "mlp inputs", &inputs)?;
    let outputs = Buffer::with_len::<f32>(ctx, "mlp outputs", (n * dout) as usize)?;
    let grad_in = Buffer::with_len::<f32>(ctx, "mlp input gradients", (n * din) as usize)?;
    let mut out = Vec::new();
    for variant in [MlpVariant::PerRow, MlpVariant::PerRowSharedWeights, MlpVariant::Tiled] {
        if passes.set_variant(variant).is_err() {
            continue;
        }
        let scratch = passes.scratch(ctx, n)?;
        let (i, o, gi) = (
            FeatureRows::packed(&inputs, din),
            FeatureRows::packed(&outputs, dout),
            FeatureRows::packed(&grad_in, din),
        );
        let forward = common::time_recording(ctx, runs, |rec| passes.record_forward(rec, &mlp, n, i, o))?;
        let backward =
            common::time_recording(ctx, runs, |rec| passes.record_backward(rec, &mlp, n, i, o, Some(gi), &scratch))?;
        out.push((variant, forward, backward));
    }
    Ok(out)
}

struct PlaneTimings {
    forward: f64,
    backward: f64,
    mode: BackwardMode,
    deterministic: f64,
    regularizer: f64,
}

/// The hexplane's passes at `means` (the canonical Gaussians), GPU medians.
fn plane_timings(
    ctx: &std::sync::Arc<vksplat::vk::Context>,
    means: &[[f32; 3]],
    runs: usize,
) -> vksplat::Result<PlaneTimings> {
    let (lo, hi) = bounds(means);
    let layout = PlaneLayout::hexplane(32, &[64, 128], 25, lo, hi)?;
    let kernels = FeaturePlanes::new(ctx)?;
    let planes = GpuPlanes::upload(ctx, &layout, &layout.initial_values(3))?;
    let n = means.len() as u32;
    let flat: Vec<f32> = means.iter().flatten().copied().collect();
    let positions = Buffer::from_slice(ctx, "plane positions", &flat)?;
    let width = layout.features();
    let features = Buffer::with_len::<f32>(ctx, "plane features", (n * width) as usize)?;
    let grad: Vec<f32> = (0..n * width).map(|i| ((i % 7) as f32 - 3.0) * 1e-3).collect();
    let grad = Buffer::from_slice(ctx, "plane feature gradients", &grad)?;
    let grad_planes = Buffer::with_len::<f32>(ctx, "plane gradients", layout.params() as usize)?;
    let scratch = kernels.scratch(ctx, &layout, n as usize, true)?;
    let time = 0.4;
    let forward = common::time_recording(ctx, runs, |rec| {
        kernels.record_forward(rec, &planes, &positions, n, time, FeatureRows::packed(&features, width), &scratch)
    })?;
    let mode = if ctx.info().float32_atomic_add { BackwardMode::FloatAtomic } else { BackwardMode::CasLoop };
    let rows = FeatureRows::packed(&grad, width);
    let backward = common::time_recording(ctx, runs, |rec| {
        kernels.record_backward(rec, &planes, n, rows, &grad_planes, mode, &scratch)
    })?;
    let deterministic = common::time_recording(ctx, runs, |rec| {
        kernels.record_backward(rec, &planes, n, rows, &grad_planes, BackwardMode::Deterministic, &scratch)
    })?;
    let weights = PlaneRegularizer { tv: 1e-4, time_smoothness: 1e-3, time_l1: 1e-4 };
    let regularizer = common::time_recording(ctx, runs, |rec| {
        kernels.record_regularizer(rec, &planes, &grad_planes, &weights, &scratch)
    })?;
    Ok(PlaneTimings { forward, backward, mode, deterministic, regularizer })
}
