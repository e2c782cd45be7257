//! One training step of a host-side model through the embedding API: B views of a scene
//! rendered, their photometric losses and the backward of each, recorded into ONE submission,
//! the per-view gradients left in the caller's buffers (`GpuGradients`, which an application
//! builds over its own `VkBuffer`s with `Buffer::from_external` + `GpuScene::from_buffers`).
//! A host network (an adapter predicting the Gaussians, a feed-forward model) would read them
//! next; here they are averaged on the host and reported.
//!
//! Run: `cargo run --release --example batched_step` (any Vulkan device; lavapipe works).

use glam::Vec3;
use vksplat::camera::Camera;
use vksplat::kernels::PhotometricLoss;
use vksplat::render::{BackwardMode, BackwardOptions, GpuGradients, GpuScene, PixelGradients, RenderOptions, Renderer};
use vksplat::rng::SplitMix64;
use vksplat::scene::GaussianScene;
use vksplat::vk::{Buffer, Context, Recorder};

const VIEWS: usize = 4;
const WIDTH: u32 = 96;
const HEIGHT: u32 = 72;

/// `n` seeded Gaussians around (0, 0, 4), SH degree 0.
fn seeded_scene(n: usize, seed: u64, tint: f32) -> GaussianScene {
    let mut rng = SplitMix64(seed);
    let mut u = |lo: f32, hi: f32| lo + (hi - lo) * rng.next_f64() as f32;
    let mut s = GaussianScene { sh_degree: 0, ..GaussianScene::default() };
    for _ in 0..n {
        s.means.push([u(-1.0, 1.0), u(-0.8, 0.8), 4.0 + u(-1.0, 1.0)]);
        let ls = u(-3.5, -2.5);
        s.log_scales.push([ls, ls + u(-0.3, 0.3), ls + u(-0.3, 0.3)]);
        s.quats.push([1.0, u(-0.3, 0.3), u(-0.3, 0.3), u(-0.3, 0.3)]);
        s.opacity_logits.push(u(-0.5, 2.0));
        s.sh.extend([u(-1.0, 1.0) + tint, u(-1.0, 1.0), u(-1.0, 1.0) - tint]);
    }
    s
}

fn main() -> vksplat::error::Result<()> {
    let ctx = Context::new()?;
    // The model's prediction (trained) and the scene the views were taken of (targets).
    let predicted = GpuScene::upload(&ctx, &seeded_scene(2000, 7, 0.0))?;
    let truth = GpuScene::upload(&ctx, &seeded_scene(2000, 7, 0.3))?;
    let cameras: Vec<Camera> = (0..VIEWS)
        .map(|k| {
            let a = (k as f32 / VIEWS as f32 - 0.5) * 0.6;
            let eye = Vec3::new(4.0 * a.sin(), 0.2, 4.0 - 4.0 * a.cos());
            Camera::look_at(WIDTH, HEIGHT, WIDTH as f32, WIDTH as f32, eye, Vec3::new(0.0, 0.0, 4.0), Vec3::NEG_Y)
        })
        .collect();
    let options = RenderOptions::default();
    let pixels = (WIDTH * HEIGHT) as usize;

    // Targets: the true scene rendered at each view.
    let mut reference = Renderer::new(&ctx)?;
    let mut targets = Vec::new();
    let mut capacities = Vec::new();
    for cam in &cameras {
        let out = reference.render(&truth, cam, &options)?;
        targets.push(Buffer::from_slice(&ctx, "target", &out.rgb)?);
        // The predicted scene's own count sizes its frames' intersection lists (with headroom).
        capacities.push(reference.render(&predicted, cam, &options)?.num_intersections * 5 / 4 + 1024);
    }

    // Per view: a renderer (its frame buffers), the caller's colour, dL/dcolour, loss values,
    // loss scratch and gradient buffers.
    let loss = PhotometricLoss::new(&ctx)?;
    let mut renderers = Vec::new();
    let (mut colors, mut pixel_grads, mut loss_out, mut scratch, mut grads) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for _ in 0..VIEWS {
        renderers.push(Renderer::new(&ctx)?);
        colors.push(Buffer::with_len::<f32>(&ctx, "my colour", 3 * pixels)?);
        pixel_grads.push(Buffer::with_len::<f32>(&ctx, "dL/dcolour", 3 * pixels)?);
        loss_out.push(Buffer::with_len::<f32>(&ctx, "loss", 4)?);
        scratch.push(loss.scratch(&ctx, WIDTH, HEIGHT)?);
        grads.push(GpuGradients::new(&ctx, &predicted)?);
    }
    let backward = BackwardOptions { mode: BackwardMode::Auto };
    let mut plans = Vec::new();
    for (k, r) in renderers.iter_mut().enumerate() {
        let frame = r.prepare_frame(&predicted, &cameras[k], &options, capacities[k])?;
        let back = r.prepare_backward(&predicted, &PixelGradients::rgb(&pixel_grads[k]), &grads[k], &backward)?;
        plans.push((frame, back));
    }

    // One submission: every view's frame, loss and backward.
    let before = ctx.submission_counters();
    let t = std::time::Instant::now();
    {
        let mut rec = Recorder::new(&ctx)?;
        for (k, r) in renderers.iter().enumerate() {
            let (frame, back) = &plans[k];
            r.record_frame(&mut rec, &predicted, frame, &colors[k], None)?;
            let lo = &loss_out[k];
            loss.record(&mut rec, &colors[k], &targets[k], WIDTH, HEIGHT, 0.2, &pixel_grads[k], lo, &scratch[k], None)?;
            r.record_backward(&mut rec, back, &predicted, &PixelGradients::rgb(&pixel_grads[k]), None, &grads[k])?;
        }
        rec.submit_and_wait()?;
    }
    let wall_ms = t.elapsed().as_secs_f64() * 1e3;
    let submissions = (ctx.submission_counters() - before).submissions;

    // The host side: each view's status and loss, the mean gradient of the colours.
    let mut mean_dc = vec![0.0f64; 3 * predicted.len() as usize];
    for k in 0..VIEWS {
        let status = renderers[k].frame_status(&plans[k].0)?;
        if status.overflowed {
            eprintln!("view {k}: {} intersections overflowed the capacity; prepare again", status.num_intersections);
        }
        let l = loss_out[k].download::<f32>(4)?;
        println!(
            "view {k}: loss {:.5} (L1 {:.5}, SSIM {:.4}), {} intersections",
            l[2], l[0], l[1], status.num_intersections
        );
        for (m, g) in mean_dc.iter_mut().zip(grads[k].sh().download::<f32>(3 * predicted.len() as usize)?) {
            *m += f64::from(g) / VIEWS as f64;
        }
    }
    let norm = mean_dc.iter().map(|g| g * g).sum::<f64>().sqrt();
    println!("{VIEWS} views in {submissions} submission(s), {wall_ms:.1} ms; |mean dL/d colour SH| = {norm:.4e}");
    Ok(())
}
