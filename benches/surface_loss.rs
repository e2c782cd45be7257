//! `cargo bench --bench surface_loss`: the 2DGS surface regularizers (`kernels::SurfaceLoss`,
//! forward + backward in one recording) at 648×420 and 1296×840 on the default device, in three
//! configurations (both terms with the depth gradient, normal term with the depth map detached,
//! distortion only), GPU-timestamp medians of >= 10 runs after 2 warm-ups. Baselines measured
//! in the same run: the photometric loss (`PhotometricLoss`, L1 + SSIM, forward + backward) at
//! the same size, the host memcpy floor for the bytes the passes must move, and the f64 CPU
//! reference. `VKSPLAT_BENCH_RUNS=R` sets the runs, `VKSPLAT_BENCH_QUICK=1` runs 648×420 only.
//! Writes target/bench/surface_loss.json.

use std::time::Instant;

use vksplat::bench::memcpy_bandwidth;
use vksplat::kernels::{PhotometricLoss, SurfaceGrads, SurfaceIntrinsics, SurfaceLoss, SurfaceMaps, SurfaceWeights};
use vksplat::reference::surface::{surface_loss, SurfaceInputs};
use vksplat::rng::SplitMix64;
use vksplat::vk::Buffer;

mod common;

fn main() {
    common::main_with(run);
}

fn uniform(rng: &mut SplitMix64, lo: f32, hi: f32) -> f32 {
    lo + (hi - lo) * (rng.next_u32() >> 8) as f32 / (1u32 << 24) as f32
}

fn run() -> vksplat::Result<()> {
    let ctx = common::context()?;
    let quick = common::quick();
    let runs = common::runs(10);
    common::print_device(&ctx, runs);
    let bw = memcpy_bandwidth(5);
    println!("host memcpy: {:.2} GB/s (read + write)", bw / 1e9);
    let surface = SurfaceLoss::new(&ctx)?;
    let photometric = PhotometricLoss::new(&ctx)?;
    let sizes: &[(u32, u32)] = if quick { &[(648, 420)] } else { &[(648, 420), (1296, 840)] };
    // (name, weights, bytes per pixel the passes must read + write at least: depth 4 per
    // stencil pass, rendered normal 12, normal from depth 12 + 12, alpha 4, distortion 4,
    // grad_normal 12, grad of the normal from depth 12 + 12, stencil gradients 24 + 24,
    // grad_distortion 4, grad_depth 4).
    let configs = [
        ("normal+dist", SurfaceWeights { normal: 0.05, distortion: 100.0, depth_gradient: true }, 144.0),
        ("normal, depth detached", SurfaceWeights { normal: 0.05, distortion: 0.0, depth_gradient: false }, 64.0),
        ("dist only", SurfaceWeights { normal: 0.0, distortion: 100.0, depth_gradient: true }, 24.0),
    ];
    println!(
        "{:<24} {:>9} {:>9} {:>12} {:>9} {:>9} {:>9} {:>9}",
        "config", "size", "gpu ms", "Mpixel/s", "floor x", "photo ms", "/ photo", "cpu ms"
    );
    let mut json = Vec::new();
    for &(w, h) in sizes {
        let n = (w * h) as usize;
        let mut rng = SplitMix64(0x5EED ^ n as u64);
        let f = 0.9 * w as f32;
        let k = SurfaceIntrinsics { fx: f, fy: f, cx: w as f32 / 2.0, cy: h as f32 / 2.0 };
        let depth: Vec<f32> = (0..n)
            .map(|i| {
                let (x, y) = ((i % w as usize) as f32, (i / w as usize) as f32);
                3.0 + 0.002 * x - 0.001 * y + 0.05 * (0.05 * x).sin() + uniform(&mut rng, -0.01, 0.01)
            })
            .collect();
        let normal: Vec<f32> = (0..3 * n).map(|_| uniform(&mut rng, -0.6, 0.6)).collect();
        let alpha: Vec<f32> = (0..n).map(|_| uniform(&mut rng, 0.0, 1.0)).collect();
        let dist: Vec<f32> = (0..n).map(|_| uniform(&mut rng, 0.0, 0.1)).collect();
        let bufs = [
            Buffer::from_slice(&ctx, "bench depth", &depth)?,
            Buffer::from_slice(&ctx, "bench normal", &normal)?,
            Buffer::from_slice(&ctx, "bench alpha", &alpha)?,
            Buffer::from_slice(&ctx, "bench distortion", &dist)?,
        ];
        let grads = [
            Buffer::with_len::<f32>(&ctx, "bench grad depth", n)?,
            Buffer::with_len::<f32>(&ctx, "bench grad normal", 3 * n)?,
            Buffer::with_len::<f32>(&ctx, "bench grad distortion", n)?,
        ];
        let out = Buffer::with_len::<f32>(&ctx, "bench loss", 4)?;
        let scratch = surface.scratch(&ctx, w, h)?;

        // Baseline: the photometric loss of an RGB image of the same size.
        let img: Vec<f32> = (0..3 * n).map(|_| uniform(&mut rng, 0.0, 1.0)).collect();
        let target: Vec<f32> = img.iter().map(|v| (v * 0.8 + 0.1).min(1.0)).collect();
        let (img_buf, target_buf) =
            (Buffer::from_slice(&ctx, "bench image", &img)?, Buffer::from_slice(&ctx, "bench target", &target)?);
        let img_grad = Buffer::with_len::<f32>(&ctx, "bench image grad", 3 * n)?;
        let loss_scratch = photometric.scratch(&ctx, w, h)?;
        let photo_ms = common::time_recording(&ctx, runs, |rec| {
            photometric.record(rec, &img_buf, &target_buf, w, h, 0.2, &img_grad, &out, &loss_scratch, None)
        })?;

        let d64: Vec<f64> = depth.iter().map(|&v| f64::from(v)).collect();
        let n64: Vec<f64> = normal.iter().map(|&v| f64::from(v)).collect();
        let a64: Vec<f64> = alpha.iter().map(|&v| f64::from(v)).collect();
        let s64: Vec<f64> = dist.iter().map(|&v| f64::from(v)).collect();
        for (name, weights, bytes_per_pixel) in configs {
            let maps = SurfaceMaps { depth: &bufs[0], normal: &bufs[1], alpha: &bufs[2], distortion: Some(&bufs[3]) };
            let g = SurfaceGrads { depth: &grads[0], normal: &grads[1], distortion: Some(&grads[2]) };
            let gpu_ms = common::time_recording(&ctx, runs, |rec| {
                surface.record(rec, &maps, w, h, &k, &weights, &g, &out, &scratch)
            })?;
            // The result is checked against the f64 reference once, so a fast wrong pass cannot
            // pass as a benchmark; its time is the CPU baseline.
            let got = out.download::<f32>(3)?;
            let inputs = SurfaceInputs {
                depth: &d64,
                normal: &n64,
                alpha: &a64,
                distortion: &s64,
                width: w as usize,
                height: h as usize,
                intrinsics: [k.fx, k.fy, k.cx, k.cy].map(f64::from),
            };
            let rw = vksplat::reference::surface::SurfaceWeights {
                normal: f64::from(weights.normal),
                distortion: f64::from(weights.distortion),
                depth_gradient: weights.depth_gradient,
            };
            let t = Instant::now();
            let want = surface_loss(&inputs, &rw);
            let cpu_ms = t.elapsed().as_secs_f64() * 1e3;
            if (f64::from(got[2]) - want.total).abs() > 1e-4 * want.total.abs().max(1e-6) {
                return Err(vksplat::Error::InvalidArgument(format!(
                    "benchmark surface loss {} disagrees with the reference {}",
                    got[2], want.total
                )));
            }
            let floor_ms = bytes_per_pixel * n as f64 / bw * 1e3;
            let mpix = n as f64 / (gpu_ms / 1e3) / 1e6;
            println!(
                "{:<24} {:>9} {:>9.3} {:>12.1} {:>9.2} {:>9.3} {:>9.2} {:>9.1}",
                name,
                format!("{w}x{h}"),
                gpu_ms,
                mpix,
                gpu_ms / floor_ms,
                photo_ms,
                gpu_ms / photo_ms,
                cpu_ms
            );
            json.push(serde_json::json!({
                "bench": "surface_loss", "device": ctx.info().name, "config": name,
                "width": w, "height": h, "runs": runs, "gpu_median_ms": gpu_ms,
                "megapixels_per_s": mpix, "bytes_per_pixel": bytes_per_pixel,
                "memcpy_gb_s": bw / 1e9, "floor_ratio": gpu_ms / floor_ms,
                "photometric_median_ms": photo_ms, "photometric_ratio": gpu_ms / photo_ms,
                "cpu_reference_ms": cpu_ms,
            }));
        }
    }
    common::write_report("surface_loss", &json)
}
