//! `cargo bench --bench loss`: the photometric training loss (`kernels::PhotometricLoss`,
//! (1 − λ) L1 + λ (1 − SSIM), forward and backward in one recording) at 252×189 (the size of the
//! issue's COLMAP capture), 648×420 and 1296×840, once per SSIM shape of
//! `VKSPLAT_BENCH_VARIANTS` (default `ssim_fused=off;ssim_fused=on`: the separable passes, the
//! old shape, as the baseline, then the fused passes), GPU-timestamp medians of >= 10 runs after 2 warm-ups. Also in the same run: a
//! copy of the bytes the fused passes must touch at least (both images read, the gradient and
//! the three derivative maps written and read once: a bandwidth floor). The first variant is the
//! ratio's baseline; every variant's loss is checked against the first. `VKSPLAT_BENCH_RUNS=R`
//! sets the runs, `VKSPLAT_BENCH_QUICK=1` runs 252×189 only. Writes target/bench/loss.json.

use vksplat::kernels::PhotometricLoss;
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
    let variants = common::variants(&ctx, "VKSPLAT_BENCH_VARIANTS", "ssim_fused=off;ssim_fused=on")?;
    common::print_device(&ctx, runs);
    let losses = variants
        .iter()
        .map(|v| PhotometricLoss::with_profile(&ctx, &v.profile))
        .collect::<vksplat::Result<Vec<_>>>()?;
    let sizes: &[(u32, u32)] = if quick { &[(252, 189)] } else { &[(252, 189), (648, 420), (1296, 840)] };
    println!("{:<10} {:<16} {:>9} {:>10} {:>9}", "size", "variant", "gpu ms", "/ first", "/ copy");
    let mut json = Vec::new();
    for &(w, h) in sizes {
        let n = 3 * (w * h) as usize;
        let mut rng = SplitMix64(0x1055 ^ n as u64);
        let img: Vec<f32> = (0..n).map(|_| (rng.next_u32() >> 8) as f32 / (1u32 << 24) as f32).collect();
        let target: Vec<f32> = img.iter().map(|v| (v * 0.8 + 0.1).min(1.0)).collect();
        let (img_buf, target_buf) =
            (Buffer::from_slice(&ctx, "bench image", &img)?, Buffer::from_slice(&ctx, "bench target", &target)?);
        let grad = Buffer::with_len::<f32>(&ctx, "bench grad", n)?;
        let out = Buffer::with_len::<f32>(&ctx, "bench loss", 4)?;
        // The floor: 2 images + 3 maps read, 3 maps + the gradient written = 9 image-sized moves.
        let (src, dst) =
            (Buffer::with_len::<f32>(&ctx, "bench src", 9 * n)?, Buffer::with_len::<f32>(&ctx, "bench dst", 9 * n)?);
        let copy_ms = common::time_recording(&ctx, runs, |rec| rec.copy(&src, &dst, (9 * n * 4) as u64))?;
        let mut first: Option<(f64, [f32; 4])> = None;
        for (v, loss) in variants.iter().zip(&losses) {
            let scratch = loss.scratch(&ctx, w, h)?;
            let ms = common::time_recording(&ctx, runs, |rec| {
                loss.record(rec, &img_buf, &target_buf, w, h, 0.2, &grad, &out, &scratch, None)
            })?;
            let o = out.download::<f32>(4)?;
            let o = [o[0], o[1], o[2], o[3]];
            let (base_ms, base_out) = *first.get_or_insert((ms, o));
            if o.iter().zip(&base_out).any(|(a, b)| (a - b).abs() > 1e-4 * b.abs().max(1.0)) {
                return Err(vksplat::Error::InvalidArgument(format!(
                    "{w}x{h} {}: loss {o:?} differs from the first variant's {base_out:?}",
                    v.label
                )));
            }
            println!(
                "{:<10} {:<16} {ms:>9.3} {:>10.3} {:>9.2}",
                format!("{w}x{h}"),
                v.label,
                ms / base_ms,
                ms / copy_ms
            );
            json.push(serde_json::json!({
                "bench": "loss", "width": w, "height": h, "variant": v.label, "gpu_median_ms": ms,
                "ratio_to_first": ms / base_ms, "copy_floor_ms": copy_ms, "ratio_to_copy": ms / copy_ms,
            }));
        }
    }
    common::write_report("loss", &json)
}
