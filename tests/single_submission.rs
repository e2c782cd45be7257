//! One submission per training step (`TrainStep::run`): the step gate kernel against its
//! definition; the single-submission step against the separate submissions, bit for bit with
//! the deterministic backward (3DGS and 2DGS with the surface losses), through an overflowed
//! capacity (rerun, nothing applied twice), with depth priors and with the float-atomic
//! backward (close, one submission per step); a non-finite loss refused with the parameters
//! untouched.

mod common;

use glam::Vec3;
use std::sync::Arc;
use vksplat::attributes::LearningRates;
use vksplat::camera::Camera;
use vksplat::kernels::{StepGate, GATE_NOT_FINITE, GATE_OVERFLOW};
use vksplat::reference::depth_loss::PriorKind;
use vksplat::render::{GpuScene, RenderOptions};
use vksplat::scene::{GaussianScene, SplatKind};
use vksplat::train::depth::{DepthLossKind, DepthPrior, DepthStep, DepthTraining};
use vksplat::train::{StepResult, StepView, SurfaceStep, TrainStep};
use vksplat::vk::{Buffer, Memory, Recorder};

const POISON: u32 = 0x7FC0_0000;

/// A context of the test's own: the submission counters are per context, and the tests of a
/// binary run in parallel threads.
fn own_ctx() -> std::sync::Arc<vksplat::vk::Context> {
    let mut opts = vksplat::vk::ContextOptions::from_env();
    opts.validation = true;
    vksplat::vk::Context::with_options(&opts).unwrap()
}

fn gate_of(ctx: &std::sync::Arc<vksplat::vk::Context>, count: u32, capacity: u32, values: &[&[f32]]) -> u32 {
    let gate = StepGate::new(ctx).unwrap();
    let mut count_buf = Buffer::new(ctx, "count", 4, Memory::Download).unwrap();
    count_buf.mapped_mut().unwrap().copy_from_slice(&count.to_ne_bytes());
    let bufs: Vec<Buffer> = values.iter().map(|v| Buffer::from_slice(ctx, "values", v).unwrap()).collect();
    let out = Buffer::from_slice(ctx, "gate", &[POISON]).unwrap();
    let list: Vec<(&Buffer, u32)> = bufs.iter().zip(values).map(|(b, v)| (b, v.len() as u32)).collect();
    let mut rec = Recorder::new(ctx).unwrap();
    gate.record(&mut rec, &count_buf, capacity, &list, &out).unwrap();
    rec.submit_and_wait().unwrap();
    out.download::<u32>(1).unwrap()[0]
}

#[test]
fn step_gate_flags_overflow_and_non_finite_values() {
    let ctx = common::ctx();
    let (nan, inf) = (f32::NAN, f32::INFINITY);
    assert_eq!(gate_of(&ctx, 10, 10, &[&[1.0, 2.0, 3.0, 4.0]]), 0, "count == capacity fits");
    assert_eq!(gate_of(&ctx, 11, 10, &[&[1.0, 2.0, 3.0, 4.0]]), GATE_OVERFLOW);
    assert_eq!(gate_of(&ctx, 0, 10, &[&[1.0, nan, 3.0, 4.0]]), GATE_NOT_FINITE);
    // A later buffer ORs into the first's verdict; the count is checked once.
    assert_eq!(gate_of(&ctx, 0, 0, &[&[1.0; 4], &[0.5, -inf, 0.0]]), GATE_NOT_FINITE);
    assert_eq!(gate_of(&ctx, 99, 1, &[&[1.0; 4], &[0.0; 3], &[inf, 1.0]]), GATE_OVERFLOW | GATE_NOT_FINITE);
    assert_eq!(gate_of(&ctx, u32::MAX, u32::MAX - 1, &[&[0.0; 1]]), GATE_OVERFLOW);
    let gate = StepGate::new(&ctx).unwrap();
    let b = Buffer::from_slice(&ctx, "gate", &[0u32]).unwrap();
    let short = Buffer::from_slice(&ctx, "short", &[1.0f32]).unwrap();
    let mut rec = Recorder::new(&ctx).unwrap();
    assert!(gate.record(&mut rec, &b, 1, &[(&short, 4)], &b).is_err(), "a values buffer shorter than its count");
    assert!(gate.record(&mut rec, &b, 1, &[], &b).is_err(), "nothing to check");
    drop(rec);
    common::assert_validation_clean(&ctx);
}

/// `n` Gaussians in front of a camera at the origin looking down +z, SH degree 1.
fn scene(rng: &mut common::Rng, n: usize) -> GaussianScene {
    common::front_scene(rng, n, 1)
}

struct Views {
    cameras: Vec<Camera>,
    targets: Vec<Buffer>,
}

fn views(ctx: &std::sync::Arc<vksplat::vk::Context>, rng: &mut common::Rng, w: u32, h: u32) -> Views {
    let mut g = common::Gen(rng);
    let mut cameras = Vec::new();
    let mut targets = Vec::new();
    for k in 0..3 {
        let eye = Vec3::new(0.15 * k as f32 - 0.15, 0.05 * k as f32, 0.0);
        cameras.push(Camera::look_at(w, h, w as f32, w as f32, eye, Vec3::new(0.0, 0.0, 4.0), Vec3::NEG_Y));
        let img: Vec<f32> = (0..3 * w * h).map(|_| g.range(0.2, 0.8)).collect();
        targets.push(Buffer::from_slice(ctx, "target", &img).unwrap());
    }
    Views { cameras, targets }
}

struct Run {
    scene: GaussianScene,
    results: Vec<StepResult>,
    submissions: Vec<u64>,
    accumulators: (Vec<f32>, Vec<f32>, Vec<u32>),
}

/// Depth priors for [`run`]: the term's options and one prior per view.
struct Priors {
    opts: DepthTraining,
    priors: Vec<Arc<DepthPrior>>,
}

fn priors(rng: &mut common::Rng, views: &Views, loss: DepthLossKind) -> Priors {
    let mut g = common::Gen(rng);
    let (w, h) = (views.cameras[0].width, views.cameras[0].height);
    let opts = DepthTraining { dir: std::path::PathBuf::new(), kind: PriorKind::Disparity, loss, lambda: 0.5 };
    let priors = (0..views.cameras.len())
        .map(|_| {
            let values: Vec<f64> = (0..w * h).map(|_| f64::from(g.range(0.1, 1.0))).collect();
            let valid = values.iter().map(|_| g.unit() > 0.2).collect();
            Arc::new(DepthPrior { values, valid, scale_offset: (0.8, 0.05) })
        })
        .collect();
    Priors { opts, priors }
}

/// `steps` steps over the views in turn; `capacity` is set before the step of that index; with
/// depth priors when `depth` is given.
#[allow(clippy::too_many_arguments)]
fn run(
    ctx: &std::sync::Arc<vksplat::vk::Context>,
    host: &GaussianScene,
    kind: SplatKind,
    views: &Views,
    single: bool,
    deterministic: bool,
    steps: u32,
    capacity: Option<(u32, u32)>,
    surface: SurfaceStep,
    depth: Option<&Priors>,
) -> Run {
    let (w, h) = (views.cameras[0].width, views.cameras[0].height);
    let scene = GpuScene::upload_as(ctx, host, kind).unwrap();
    let m = GpuScene::zeros_like(ctx, &scene).unwrap();
    let v = GpuScene::zeros_like(ctx, &scene).unwrap();
    let mut step = TrainStep::new(ctx, &scene, (w * h) as usize, deterministic).unwrap();
    step.set_single_submission(single);
    step.surface_step = surface;
    if let Some(d) = depth {
        step.depth = Some(DepthStep::new(ctx, d.opts.clone(), steps, 7, (w * h) as usize).unwrap());
    }
    let lrs = LearningRates::new();
    let options = RenderOptions { background: [0.1, 0.2, 0.3], ..RenderOptions::default() };
    let (mut results, mut submissions) = (Vec::new(), Vec::new());
    for i in 0..steps {
        if let Some((at, c)) = capacity.filter(|(at, _)| *at == i) {
            let _ = at;
            step.renderer.set_next_capacity(Some(c));
        }
        let k = i as usize % views.cameras.len();
        let view = StepView {
            camera: &views.cameras[k],
            target: &views.targets[k],
            mask: None,
            features: None,
            objects: None,
        };
        if let (Some(ds), Some(d)) = (step.depth.as_mut(), depth) {
            ds.prior = Some(d.priors[k].clone());
        }
        let before = ctx.submission_counters();
        results.push(step.run(&scene, &m, &v, &view, &options, 0.2, &lrs, i + 1).unwrap());
        submissions.push((ctx.submission_counters() - before).submissions);
    }
    let accumulators = step.grads.download_accumulators().unwrap();
    common::assert_validation_clean(ctx);
    Run { scene: scene.download().unwrap(), results, submissions, accumulators }
}

fn assert_same_losses(a: &Run, b: &Run) {
    for (i, (x, y)) in a.results.iter().zip(&b.results).enumerate() {
        assert_eq!(
            (x.l1, x.ssim, x.total, x.mse, x.normal_loss, x.dist_loss),
            (y.l1, y.ssim, y.total, y.mse, y.normal_loss, y.dist_loss),
            "losses of step {i}"
        );
    }
}

#[test]
fn single_submission_steps_equal_the_separate_submissions_bit_for_bit() {
    let ctx = own_ctx();
    let mut rng = common::Rng::for_test("single_submission_bit_identical");
    let host = scene(&mut rng, 300);
    let vs = views(&ctx, &mut rng, 67, 45);
    for (kind, surface) in [
        (SplatKind::Gaussian3d, SurfaceStep::default()),
        (SplatKind::Surfel2d, SurfaceStep { lambda_normal: 0.05, lambda_dist: 100.0, depth_ratio: 0.5 }),
    ] {
        let separate = run(&ctx, &host, kind, &vs, false, true, 5, None, surface, None);
        let single = run(&ctx, &host, kind, &vs, true, true, 5, None, surface, None);
        assert_eq!(separate.scene, single.scene, "{kind:?}: parameters after 5 steps");
        assert_eq!(separate.accumulators, single.accumulators, "{kind:?}: densification statistics");
        assert_same_losses(&separate, &single);
        // The first step counts its intersections (separate submissions), the others are one.
        assert!(separate.submissions.iter().all(|s| *s >= 4), "{kind:?} separate: {:?}", separate.submissions);
        assert_eq!(single.submissions[1..], [1; 4], "{kind:?} single: {:?}", single.submissions);
        for r in &single.results[1..] {
            for pass in ["forward: blend", "loss", "backward", "adam", "step gate"] {
                assert!(r.passes.iter().any(|(k, ms)| k == pass && ms.is_finite() && *ms >= 0.0), "{pass} timed");
            }
        }
    }
}

/// Depth priors' term (on the GPU since 2026-12-18) joins the single submission: the same
/// steps bit for bit, one submission each, and the term is in the loss.
#[test]
fn depth_prior_steps_are_one_submission_and_equal_the_separate_ones() {
    let ctx = own_ctx();
    let mut rng = common::Rng::for_test("single_submission_depth");
    let host = scene(&mut rng, 250);
    let vs = views(&ctx, &mut rng, 53, 41);
    let plain = run(&ctx, &host, SplatKind::Gaussian3d, &vs, true, true, 4, None, SurfaceStep::default(), None);
    for loss in [DepthLossKind::Pearson, DepthLossKind::PatchPearson, DepthLossKind::Aligned] {
        let d = priors(&mut rng, &vs, loss);
        let args = (SplatKind::Gaussian3d, SurfaceStep::default());
        let separate = run(&ctx, &host, args.0, &vs, false, true, 4, None, args.1, Some(&d));
        let single = run(&ctx, &host, args.0, &vs, true, true, 4, None, args.1, Some(&d));
        assert_eq!(separate.scene, single.scene, "{loss:?}: parameters after 4 steps");
        assert_same_losses(&separate, &single);
        assert_eq!(single.submissions[1..], [1; 3], "{loss:?} single: {:?}", single.submissions);
        for (a, b) in plain.results.iter().zip(&single.results) {
            assert!(b.total > a.total, "{loss:?}: the depth term is not in the loss ({} vs {})", b.total, a.total);
        }
        assert_ne!(plain.scene, single.scene, "{loss:?}: the depth term moved nothing");
    }
    // Surfels with the surface losses on (depth_ratio 0.5: the prior's depth gradient is added
    // to the surface losses'), since 2026-12-18.
    let surface = SurfaceStep { lambda_normal: 0.05, lambda_dist: 100.0, depth_ratio: 0.5 };
    let plain = run(&ctx, &host, SplatKind::Surfel2d, &vs, true, true, 4, None, surface, None);
    let d = priors(&mut rng, &vs, DepthLossKind::Pearson);
    let separate = run(&ctx, &host, SplatKind::Surfel2d, &vs, false, true, 4, None, surface, Some(&d));
    let single = run(&ctx, &host, SplatKind::Surfel2d, &vs, true, true, 4, None, surface, Some(&d));
    assert_eq!(separate.scene, single.scene, "surfels: parameters after 4 steps");
    assert_same_losses(&separate, &single);
    assert_eq!(single.submissions[1..], [1; 3], "surfels single: {:?}", single.submissions);
    for (a, b) in plain.results.iter().zip(&single.results) {
        assert!(b.total > a.total, "surfels: the depth term is not in the loss ({} vs {})", b.total, a.total);
    }
    assert_ne!(plain.scene, single.scene, "surfels: the depth term moved nothing");
}

#[test]
fn an_overflowed_step_is_rerun_and_applied_once() {
    let ctx = own_ctx();
    let mut rng = common::Rng::for_test("single_submission_overflow");
    let host = scene(&mut rng, 200);
    let vs = views(&ctx, &mut rng, 48, 33);
    let separate = run(&ctx, &host, SplatKind::Gaussian3d, &vs, false, true, 4, None, SurfaceStep::default(), None);
    // Step 2 (index) gets room for 7 intersections: it overflows, is run again separately.
    let overflowed =
        run(&ctx, &host, SplatKind::Gaussian3d, &vs, true, true, 4, Some((2, 7)), SurfaceStep::default(), None);
    assert_eq!(separate.scene, overflowed.scene, "parameters: the overflowed attempt changed nothing");
    assert_eq!(separate.accumulators, overflowed.accumulators, "statistics counted once");
    assert_same_losses(&separate, &overflowed);
    assert_eq!(overflowed.submissions[1], 1);
    assert!(overflowed.submissions[2] >= 5, "the attempt and the separate submissions: {:?}", overflowed.submissions);
    assert_eq!(overflowed.submissions[3], 1, "the capacity was grown from the count");
    // Right from the first step with a capacity set ahead (its submissions also build the
    // step's buffers and pipelines, so only the pass list shows which path it took).
    let ahead =
        run(&ctx, &host, SplatKind::Gaussian3d, &vs, true, true, 2, Some((0, 1 << 16)), SurfaceStep::default(), None);
    assert!(ahead.results[0].passes.iter().any(|(k, _)| k == "step gate"), "{:?}", ahead.results[0].passes);
    assert_eq!(ahead.submissions[1], 1);
    assert_same_losses(&separate, &ahead);
}

#[test]
fn float_atomic_single_submission_steps_agree_with_the_separate_ones() {
    let ctx = own_ctx();
    let mut rng = common::Rng::for_test("single_submission_atomic");
    let host = scene(&mut rng, 250);
    let vs = views(&ctx, &mut rng, 64, 48);
    let separate = run(&ctx, &host, SplatKind::Gaussian3d, &vs, false, false, 3, None, SurfaceStep::default(), None);
    let single = run(&ctx, &host, SplatKind::Gaussian3d, &vs, true, false, 3, None, SurfaceStep::default(), None);
    assert_eq!(single.submissions[1..], [1, 1]);
    for (i, (x, y)) in separate.results.iter().zip(&single.results).enumerate() {
        // The float atomics sum in another order: the losses of later steps differ by rounding.
        let rel = ((x.total - y.total) / x.total).abs();
        assert!(rel < 1e-4, "step {i}: total {} vs {}", x.total, y.total);
    }
    let (a, b) = (&separate.scene.means, &single.scene.means);
    let max = a.iter().flatten().zip(b.iter().flatten()).map(|(p, q)| (p - q).abs()).fold(0.0f32, f32::max);
    assert!(max < 1e-3, "means differ by {max} after 3 steps");
}

#[test]
fn a_non_finite_loss_is_refused_with_nothing_applied() {
    let ctx = own_ctx();
    let mut rng = common::Rng::for_test("single_submission_nan");
    let host = scene(&mut rng, 120);
    let vs = views(&ctx, &mut rng, 40, 30);
    let (w, h) = (40u32, 30u32);
    let scene_gpu = GpuScene::upload(&ctx, &host).unwrap();
    let m = GpuScene::zeros_like(&ctx, &scene_gpu).unwrap();
    let v = GpuScene::zeros_like(&ctx, &scene_gpu).unwrap();
    let mut step = TrainStep::new(&ctx, &scene_gpu, (w * h) as usize, false).unwrap();
    step.renderer.set_next_capacity(Some(1 << 16));
    let lrs = LearningRates::new();
    let options = RenderOptions::default();
    let view = StepView { camera: &vs.cameras[0], target: &vs.targets[0], mask: None, features: None, objects: None };
    step.run(&scene_gpu, &m, &v, &view, &options, 0.2, &lrs, 1).unwrap();
    // A NaN in the target: the loss and the gradient of that pixel go NaN.
    let mut img: Vec<f32> = vs.targets[0].download(3 * (w * h) as usize).unwrap();
    let clean = img.clone();
    img[3 * (w as usize * 15 + 20)] = f32::NAN;
    vs.targets[0].upload(&img).unwrap();
    let before = (scene_gpu.download().unwrap(), m.download().unwrap(), step.grads.download_accumulators().unwrap());
    let c0 = ctx.submission_counters();
    let err = step.run(&scene_gpu, &m, &v, &view, &options, 0.2, &lrs, 2).unwrap_err();
    let used = ctx.submission_counters() - c0;
    assert_eq!(used.submissions, 1, "refused after its one submission: {used:?}");
    assert!(err.to_string().contains("loss became"), "{err}");
    let after = (scene_gpu.download().unwrap(), m.download().unwrap(), step.grads.download_accumulators().unwrap());
    assert!(before.0.means == after.0.means && before.0.opacity_logits == after.0.opacity_logits, "parameters kept");
    assert_eq!(before.1.means, after.1.means, "moments kept");
    assert_eq!(before.2, after.2, "statistics kept");
    // The gate was opened again: with the target repaired, steps train as before.
    vs.targets[0].upload(&clean).unwrap();
    step.run(&scene_gpu, &m, &v, &view, &options, 0.2, &lrs, 2).unwrap();
    assert_ne!(scene_gpu.download().unwrap().means, after.0.means, "a step after the refusal trains");
    assert_eq!(step.grads.step_gate.download::<u32>(1).unwrap(), [0]);
    common::assert_validation_clean(&ctx);
}

/// Every output of a frame, bitwise (f32 as bits, so NaN poison compares too).
fn output_bits(o: &vksplat::render::RenderOutputs) -> Vec<Vec<u32>> {
    let f = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<u32>>();
    vec![
        f(&o.rgb),
        f(&o.alpha),
        f(&o.depth),
        f(&o.median_depth),
        o.n_contrib.clone(),
        f(&o.final_t),
        f(&o.normal),
        f(&o.distortion),
        o.median_contrib.clone(),
        f(&o.surfel_state),
    ]
}

#[test]
fn frames_in_one_submission_equal_the_two_submission_frames() {
    let ctx = own_ctx();
    let mut rng = common::Rng::for_test("single_submission_render");
    let mut host = scene(&mut rng, 800);
    for s in &mut host.log_scales {
        s.iter_mut().for_each(|v| *v += 1.0); // splats of several tiles in the near view
    }
    let (w, h) = (71u32, 53u32);
    let far = Camera::look_at(w, h, 20.0, 20.0, Vec3::new(0.0, 0.0, -30.0), Vec3::new(0.0, 0.0, 4.0), Vec3::NEG_Y);
    let near = Camera::look_at(w, h, 71.0, 71.0, Vec3::new(0.1, 0.0, 0.0), Vec3::new(0.0, 0.0, 4.0), Vec3::NEG_Y);
    for kind in [SplatKind::Gaussian3d, SplatKind::Surfel2d] {
        let scene = GpuScene::upload_as(&ctx, &host, kind).unwrap();
        let options = RenderOptions { poison: true, background: [0.2, 0.1, 0.3], ..RenderOptions::default() };
        let mut two = vksplat::render::Renderer::new(&ctx).unwrap();
        two.set_single_submission(false);
        let mut one = vksplat::render::Renderer::new(&ctx).unwrap();
        // far (counted), far (one submission), near (overflows the far capacity: rendered
        // again), near (one submission at the grown capacity).
        let mut counts = Vec::new();
        for (i, cam) in [&far, &far, &near, &near].into_iter().enumerate() {
            let want = two.render(&scene, cam, &options).unwrap();
            let c0 = ctx.submission_counters();
            let got = one.render(&scene, cam, &options).unwrap();
            let used = (ctx.submission_counters() - c0).submissions;
            counts.push((want.num_intersections, used));
            assert_eq!(got.num_intersections, want.num_intersections, "{kind:?} frame {i}");
            assert_eq!(output_bits(&got), output_bits(&want), "{kind:?} frame {i}: outputs");
            assert!(got.rgb.iter().all(|v| v.is_finite()), "{kind:?} frame {i}: every pixel written");
        }
        assert!(counts[2].0 > counts[0].0 + counts[0].0 / 4 + 1024, "the near view overflows: {counts:?}");
        assert_eq!([counts[1].1, counts[3].1], [1, 1], "{kind:?}: one submission per counted frame: {counts:?}");
        assert!(counts[2].1 >= 3, "{kind:?}: the overflowed attempt, then two submissions: {counts:?}");
    }
    common::assert_validation_clean(&ctx);
}

/// Embedding, a batch: B views, each with its own renderer, recorded into ONE submission as
/// frame → the caller's loss pass → backward into the caller's gradient buffers, equal bit
/// for bit (deterministic backward) to rendering, losing and differentiating each view alone.
#[test]
fn a_batch_of_views_records_frames_losses_and_backwards_in_one_submission() {
    use vksplat::kernels::PhotometricLoss;
    use vksplat::render::{BackwardMode, BackwardOptions, GpuGradients, PixelGradients, Renderer};
    let ctx = own_ctx();
    let mut rng = common::Rng::for_test("single_submission_batch");
    let host = scene(&mut rng, 300);
    let (w, h) = (53u32, 41u32);
    let vs = views(&ctx, &mut rng, w, h);
    let scene = GpuScene::upload(&ctx, &host).unwrap();
    let options = RenderOptions { background: [0.1, 0.2, 0.3], ..RenderOptions::default() };
    let det = BackwardOptions { mode: BackwardMode::Deterministic };
    let loss = PhotometricLoss::new(&ctx).unwrap();
    let px = (w * h) as usize;
    let b = vs.cameras.len();
    let f32s = |name: &str, n: usize| Buffer::with_len::<f32>(&ctx, name, n).unwrap();
    let scratch: Vec<_> = (0..b).map(|_| loss.scratch(&ctx, w, h).unwrap()).collect();
    let (pixel_grads, loss_out): (Vec<Buffer>, Vec<Buffer>) =
        (0..b).map(|_| (f32s("dL/drgb", 3 * px), f32s("loss", 4))).unzip();

    // Each view alone: render, loss, backward, one after the other.
    let mut want = Vec::new();
    let mut alone = Renderer::new(&ctx).unwrap();
    let grads = GpuGradients::new(&ctx, &scene).unwrap();
    for k in 0..b {
        alone.render_on_gpu(&scene, &vs.cameras[k], &options).unwrap();
        let mut rec = Recorder::new(&ctx).unwrap();
        let color = alone.color_buffer().unwrap();
        loss.record(&mut rec, color, &vs.targets[k], w, h, 0.2, &pixel_grads[k], &loss_out[k], &scratch[k], None)
            .unwrap();
        rec.submit_and_wait().unwrap();
        drop(rec);
        alone.backward(&scene, &PixelGradients::rgb(&pixel_grads[k]), &grads, &det).unwrap();
        want.push((grads.download().unwrap(), loss_out[k].download::<f32>(4).unwrap()));
    }

    // The batch: B renderers, the caller's colour and gradient buffers, one submission.
    let mut renderers: Vec<Renderer> = (0..b).map(|_| Renderer::new(&ctx).unwrap()).collect();
    let colors: Vec<Buffer> = (0..b).map(|_| f32s("my colour", 3 * px)).collect();
    let batch_grads: Vec<GpuGradients> = (0..b).map(|_| GpuGradients::new(&ctx, &scene).unwrap()).collect();
    let mut plans = Vec::new();
    for (k, r) in renderers.iter_mut().enumerate() {
        let frame = r.prepare_frame(&scene, &vs.cameras[k], &options, 1 << 15).unwrap();
        let backward =
            r.prepare_backward(&scene, &PixelGradients::rgb(&pixel_grads[k]), &batch_grads[k], &det).unwrap();
        plans.push((frame, backward));
    }
    let c0 = ctx.submission_counters();
    let mut rec = Recorder::new(&ctx).unwrap();
    for (k, r) in renderers.iter().enumerate() {
        let (frame, backward) = &plans[k];
        r.record_frame(&mut rec, &scene, frame, &colors[k], None).unwrap();
        loss.record(&mut rec, &colors[k], &vs.targets[k], w, h, 0.2, &pixel_grads[k], &loss_out[k], &scratch[k], None)
            .unwrap();
        r.record_backward(&mut rec, backward, &scene, &PixelGradients::rgb(&pixel_grads[k]), None, &batch_grads[k])
            .unwrap();
    }
    rec.submit_and_wait().unwrap();
    drop(rec);
    assert_eq!((ctx.submission_counters() - c0).submissions, 1);
    for (k, r) in renderers.iter().enumerate() {
        assert!(!r.frame_status(&plans[k].0).unwrap().overflowed);
        assert_eq!(batch_grads[k].download().unwrap(), want[k].0, "view {k}: gradients");
        assert_eq!(loss_out[k].download::<f32>(4).unwrap(), want[k].1, "view {k}: loss");
    }
    common::assert_validation_clean(&ctx);
}

/// Recorders and staging buffers come from the context's caches, and every buffer's memory goes
/// back: after a warm-up, creating, filling, reading and dropping buffers creates no recorder
/// objects or staging buffers and leaves the allocator where it was.
#[test]
fn recorder_objects_and_staging_are_reused_and_nothing_leaks() {
    let ctx = own_ctx();
    let round = |i: u32| {
        let data: Vec<u32> = (0..3000).map(|k| k ^ i).collect();
        let b = Buffer::from_slice(&ctx, "round trip", &data).unwrap();
        assert_eq!(b.download::<u32>(3000).unwrap(), data);
        let big = Buffer::with_len::<f32>(&ctx, "big", 1 << 20).unwrap(); // 4 MiB, dedicated above 32
        let huge = Buffer::with_len::<f32>(&ctx, "huge", 9 << 20).unwrap(); // 36 MiB: its own memory
        let mut rec = Recorder::new(&ctx).unwrap();
        rec.fill(&big, i, None).unwrap();
        rec.fill(&huge, i, None).unwrap();
        rec.submit_and_wait().unwrap();
    };
    round(0);
    let (bytes, counters) = (ctx.allocated_bytes(), ctx.submission_counters());
    for i in 1..40 {
        round(i);
    }
    let used = ctx.submission_counters() - counters;
    assert_eq!((used.recorder_objects_created, used.staging_buffers_created), (0, 0), "{used:?}");
    assert_eq!(used.submissions, 39 * 3, "upload, download, fills");
    assert_eq!(ctx.allocated_bytes(), bytes, "every dropped buffer's memory was freed");
    common::assert_validation_clean(&ctx);
}
