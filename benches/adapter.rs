//! `cargo bench --bench adapter`: a residual-adapter step (`train::adapt`: the adapter's forward,
//! the training step's render/loss/backward without Adam on the scene, the adapter's backward
//! and Adam) beside a plain training step (render/loss/backward/Adam of the scene), same run,
//! on the backward bench's random scene (11,452 seeded Gaussians in a 60° frustum,
//! [`common::random_frustum_scene`], SH 3) at 256×192 (`VKSPLAT_BENCH_QUICK=1`: 128×96), the
//! default network (38 → 64 → 64 → 14, 7,566 parameters). The two steps alternate per
//! repetition so their medians (over `VKSPLAT_BENCH_RUNS`, default 10, after 2 warm-ups) share
//! the machine's load. Printed: median wall ms of each step and their ratio, and the median GPU
//! ms of the adapter's forward and of its backward (with the reduce and Adam) alone, also at
//! 100,000 Gaussians. Writes target/bench/adapter.json.

use std::time::Instant;

use vksplat::attributes::LearningRates;
use vksplat::bench::median;
use vksplat::kernels::{Adam, AdamStep, Adapter, GpuMlp};
use vksplat::render::{GpuScene, RenderOptions, Renderer};
use vksplat::train::adapt::{adapter_inputs, AdaptConfig, AdapterModel, SceneFrame};
use vksplat::train::{StepView, TrainStep};
use vksplat::vk::{Buffer, Recorder};

mod common;

const GAUSSIANS: usize = 11_452;
const PASS_COUNTS: [usize; 2] = [11_452, 100_000];

fn main() {
    common::main_with(run);
}

fn run() -> vksplat::Result<()> {
    let ctx = common::context()?;
    let info = ctx.info();
    let quick = common::quick();
    let runs = common::runs(10);
    let (w, h) = if quick { (128, 96) } else { (256, 192) };
    common::print_device(&ctx, runs);
    let config = AdaptConfig::default();
    let model = AdapterModel::new(&config, 0)?;
    let host = common::random_frustum_scene(GAUSSIANS, 0x0B5E_55ED);
    let camera = common::frustum_camera(w, h);
    let options = RenderOptions::default();
    let target = {
        let mut shifted = host.clone();
        shifted.opacity_logits.iter_mut().for_each(|o| *o += 0.5);
        let mut r = Renderer::new(&ctx)?;
        Buffer::from_slice(&ctx, "target", &r.render(&GpuScene::upload(&ctx, &shifted)?, &camera, &options)?.rgb)?
    };
    let view = StepView { camera: &camera, target: &target, mask: None, features: None, objects: None };
    let lrs = LearningRates::new();
    let adam = Adam::new(&ctx)?;
    let adapter = Adapter::new(&ctx, &model.params.dims)?;

    // The plain step.
    let plain_scene = GpuScene::upload(&ctx, &host)?;
    let (m, v) = (GpuScene::zeros_like(&ctx, &plain_scene)?, GpuScene::zeros_like(&ctx, &plain_scene)?);
    let mut plain = TrainStep::new(&ctx, &plain_scene, (w * h) as usize, false)?;
    // The adapter step.
    let (inputs, rows) = adapter_inputs(&host, model.frequencies, 0)?;
    let inputs = Buffer::from_slice(&ctx, "inputs", &inputs)?;
    let rows = Buffer::from_slice(&ctx, "base", &rows)?;
    let scene = GpuScene::upload(&ctx, &host)?;
    let mlp = GpuMlp::upload(&ctx, &model.params)?;
    let scales = vksplat::kernels::ResidualScales {
        position: model.scales.position * SceneFrame::of(&host).radius as f32,
        ..model.scales
    };
    let scratch = adapter.scratch(&ctx, &mlp, scene.len())?;
    let mut step = TrainStep::new(&ctx, &scene, (w * h) as usize, false)?;
    let (mut plain_ms, mut adapter_ms) = (Vec::new(), Vec::new());
    for i in 0..runs + 2 {
        let it = i as u32 + 1;
        let t = Instant::now();
        plain.run(&plain_scene, &m, &v, &view, &options, 0.2, &lrs, it)?;
        let p = t.elapsed().as_secs_f64() * 1e3;
        let t = Instant::now();
        let mut rec = Recorder::new(&ctx)?;
        adapter.record_forward(&mut rec, &mlp, &inputs, &rows, &scene, &scales)?;
        rec.submit_and_wait()?;
        step.run_gradients(&scene, &view, &options, 0.2, &lrs, it)?;
        let mut rec = Recorder::new(&ctx)?;
        adapter.record_backward(&mut rec, &mlp, &inputs, &step.grads.params, &scales, &scratch)?;
        mlp.record_adam(&mut rec, &adam, AdamStep::new(1e-3, it))?;
        rec.submit_and_wait()?;
        let a = t.elapsed().as_secs_f64() * 1e3;
        if i >= 2 {
            plain_ms.push(p);
            adapter_ms.push(a);
        }
    }
    let (p, a) = (median(&mut plain_ms), median(&mut adapter_ms));
    println!("{GAUSSIANS} Gaussians, {w}x{h}: plain step {p:.2} ms, adapter step {a:.2} ms (ratio {:.2})", a / p);
    let mut json = vec![serde_json::json!({
        "bench": "adapter_step", "device": info.name, "gaussians": GAUSSIANS, "width": w, "height": h,
        "runs": runs, "params": mlp.param_count(), "plain_step_wall_median_ms": p,
        "adapter_step_wall_median_ms": a, "ratio": a / p, "profile": ctx.profile().summary(),
    })];

    // The adapter's passes alone (GPU time), over the default network.
    for n in PASS_COUNTS {
        let host = common::random_frustum_scene(n, 0x0ADA_97E5);
        let (inputs, rows) = adapter_inputs(&host, model.frequencies, 0)?;
        let inputs = Buffer::from_slice(&ctx, "inputs", &inputs)?;
        let rows = Buffer::from_slice(&ctx, "base", &rows)?;
        let scene = GpuScene::upload(&ctx, &host)?;
        let grads = GpuScene::upload(&ctx, &host)?;
        let scratch = adapter.scratch(&ctx, &mlp, scene.len())?;
        let fwd = common::time_recording(&ctx, runs, |rec| {
            adapter.record_forward(rec, &mlp, &inputs, &rows, &scene, &scales)
        })?;
        let bwd = common::time_recording(&ctx, runs, |rec| {
            adapter.record_backward(rec, &mlp, &inputs, &grads, &scales, &scratch)?;
            mlp.record_adam(rec, &adam, AdamStep::new(1e-3, 1))
        })?;
        println!("  {n:>7} Gaussians: adapter forward {fwd:.3} ms GPU, backward + reduce + Adam {bwd:.3} ms GPU");
        json.push(serde_json::json!({
            "bench": "adapter_passes", "device": info.name, "gaussians": n, "runs": runs,
            "params": mlp.param_count(), "forward_gpu_median_ms": fwd, "backward_gpu_median_ms": bwd,
        }));
    }
    common::write_report("adapter", &json)
}
