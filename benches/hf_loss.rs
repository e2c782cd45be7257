//! `cargo bench --bench hf_loss`: the high-frequency loss (`kernels::HighFrequencyLoss`, forward
//! and backward in one recording, 1 and 3 levels) at 648×420 and 1296×840 on the default device,
//! GPU-timestamp medians of >= 10 runs after 2 warm-ups. Baselines measured in the same run: the
//! photometric loss (`PhotometricLoss`, L1 + SSIM, forward + backward) at the same size, which a
//! training step always runs beside it, and the f64 CPU reference (`reference::hf_loss`), which
//! the GPU result is checked against once. `VKSPLAT_BENCH_RUNS=R` sets the runs,
//! `VKSPLAT_BENCH_QUICK=1` runs 648×420 only. Writes target/bench/hf_loss.json.

use std::time::Instant;

use vksplat::kernels::{HighFrequencyLoss, PhotometricLoss};
use vksplat::reference::hf_loss::hf_loss;
use vksplat::rng::SplitMix64;
use vksplat::vk::Buffer;

mod common;

fn main() {
    common::main_with(run);
}

fn run() -> vksplat::Result<()> {
    let ctx = common::context()?;
    let quick = common::quick();
    let runs = common::runs(10);
    common::print_device(&ctx, runs);
    let hf = HighFrequencyLoss::new(&ctx)?;
    let photometric = PhotometricLoss::new(&ctx)?;
    let sizes: &[(u32, u32)] = if quick { &[(648, 420)] } else { &[(648, 420), (1296, 840)] };
    println!("{:<10} {:>7} {:>9} {:>9} {:>9} {:>9}", "size", "levels", "gpu ms", "photo ms", "/ photo", "cpu ms");
    let mut json = Vec::new();
    for &(w, h) in sizes {
        let n = 3 * (w * h) as usize;
        let mut rng = SplitMix64(0x4F ^ n as u64);
        let img: Vec<f32> = (0..n).map(|_| (rng.next_u32() >> 8) as f32 / (1u32 << 24) as f32).collect();
        let target: Vec<f32> = img.iter().map(|v| (v * 0.8 + 0.1).min(1.0)).collect();
        let (img_buf, target_buf) =
            (Buffer::from_slice(&ctx, "bench image", &img)?, Buffer::from_slice(&ctx, "bench target", &target)?);
        let grad = Buffer::with_len::<f32>(&ctx, "bench grad", n)?;
        let out = Buffer::with_len::<f32>(&ctx, "bench loss", 4)?;
        let loss_scratch = photometric.scratch(&ctx, w, h)?;
        let photo_ms = common::time_recording(&ctx, runs, |rec| {
            photometric.record(rec, &img_buf, &target_buf, w, h, 0.2, &grad, &out, &loss_scratch, None)
        })?;
        for levels in [1, 3] {
            let scratch = hf.scratch(&ctx, w, h, levels)?;
            let gpu_ms = common::time_recording(&ctx, runs, |rec| {
                hf.record(rec, &img_buf, &target_buf, None, 1.0, &scratch, &grad, &out)
            })?;
            let got = out.download::<f32>(2)?[1];
            let t = Instant::now();
            let want = hf_loss(&img, &target, None, w as usize, h as usize, levels);
            let cpu_ms = t.elapsed().as_secs_f64() * 1e3;
            if (f64::from(got) - want.loss).abs() > 1e-5 * want.loss.max(1e-3) {
                return Err(vksplat::Error::InvalidArgument(format!(
                    "{w}x{h} L{levels}: GPU loss {got} differs from the reference {}",
                    want.loss
                )));
            }
            println!(
                "{:<10} {levels:>7} {gpu_ms:>9.3} {photo_ms:>9.3} {:>9.3} {cpu_ms:>9.1}",
                format!("{w}x{h}"),
                gpu_ms / photo_ms
            );
            json.push(serde_json::json!({
                "bench": "hf_loss", "width": w, "height": h, "levels": levels, "gpu_median_ms": gpu_ms,
                "photometric_median_ms": photo_ms, "ratio_to_photometric": gpu_ms / photo_ms, "cpu_reference_ms": cpu_ms,
            }));
        }
    }
    common::write_report("hf_loss", &json)
}
