//! `cargo bench --bench avatar`: the avatar's per-frame passes beside the training step they
//! wrap, same run, on the Khronos rigged figure (© 2017 Cesium, CC BY 4.0, unmodified;
//! ../shared/data/gltf-rigged-figure) with Gaussians on its template
//! (`rig::gaussians_on_surface`, SH 1) at 10,000 and 100,000 Gaussians, filmed at 256×256
//! (`VKSPLAT_BENCH_QUICK=1`: 128×128) from its first dataset camera. Printed per count: the
//! median GPU ms of the skinning forward (deformation) and of the skinning backward with Adam on
//! the canonical means and rotations, and the median wall ms of a plain training step (render,
//! loss, backward, Adam) and of a whole avatar step (pose upload, skinning forward, the step,
//! skinning backward and canonical Adam), alternating per repetition so both share the machine's
//! load, and their ratio. Planes and MLPs (issue 12 items 4–5) are not built yet. Writes
//! target/bench/avatar.json.

use std::time::Instant;

use vksplat::attributes::{groups, LearningRates};
use vksplat::avatar::synth::{frame_camera, render_skinned_mesh};
use vksplat::avatar::{AvatarModel, CanonicalAdam, GpuAvatar, SynthOptions};
use vksplat::bench::median;
use vksplat::kernels::AdamStep;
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
        let avatar = GpuAvatar::new(&ctx, &model, &rig)?;
        avatar.pose(&ctx, &skin)?;
        let canonical_adam = CanonicalAdam::new(&ctx, &avatar)?;
        let mut step = TrainStep::new(&ctx, &avatar.posed, size as usize * size as usize, false)?;
        let (m, v) = (GpuScene::zeros_like(&ctx, &avatar.posed)?, GpuScene::zeros_like(&ctx, &avatar.posed)?);
        let plain_scene = GpuScene::upload(&ctx, &avatar.posed.download()?)?;
        let (pm, pv) = (GpuScene::zeros_like(&ctx, &plain_scene)?, GpuScene::zeros_like(&ctx, &plain_scene)?);
        let mut plain = TrainStep::new(&ctx, &plain_scene, size as usize * size as usize, false)?;
        let plain_lrs = LearningRates::new();
        let forward = common::time_recording(&ctx, runs, |rec| avatar.record_forward(rec))?;
        let step_lr = AdamStep::new(1e-4, 1);
        let backward = common::time_recording(&ctx, runs, |rec| {
            canonical_adam.record(rec, &avatar, &step.grads.params, step_lr, step_lr, &step.grads.step_gate)
        })?;
        let (mut plain_ms, mut avatar_ms) = (Vec::new(), Vec::new());
        for i in 0..runs + 2 {
            let it = i as u32 + 1;
            let t = Instant::now();
            plain.run(&plain_scene, &pm, &pv, &view, &options, 0.2, &plain_lrs, it)?;
            let p = t.elapsed().as_secs_f64() * 1e3;
            let t = Instant::now();
            avatar.pose(&ctx, &skin)?;
            step.run(&avatar.posed, &m, &v, &view, &options, 0.2, &lrs, it)?;
            let mut rec = Recorder::new(&ctx)?;
            let lr = AdamStep::new(1e-4, it);
            canonical_adam.record(&mut rec, &avatar, &step.grads.params, lr, lr, &step.grads.step_gate)?;
            rec.submit_and_wait()?;
            let a = t.elapsed().as_secs_f64() * 1e3;
            if i >= 2 {
                plain_ms.push(p);
                avatar_ms.push(a);
            }
        }
        let (p, a) = (median(&mut plain_ms), median(&mut avatar_ms));
        println!(
            "{n:>7} Gaussians, {size}x{size}: skinning forward {forward:.3} ms GPU, backward + Adam {backward:.3} ms GPU; \
             plain step {p:.2} ms, avatar step {a:.2} ms (ratio {:.3})",
            a / p
        );
        json.push(serde_json::json!({
            "bench": "avatar_step", "device": info.name, "gaussians": n, "width": size, "height": size,
            "runs": runs, "skin_forward_gpu_median_ms": forward, "skin_backward_adam_gpu_median_ms": backward,
            "plain_step_wall_median_ms": p, "avatar_step_wall_median_ms": a, "ratio": a / p,
            "profile": ctx.profile().summary(),
        }));
    }
    common::write_report("avatar", &json)
}
