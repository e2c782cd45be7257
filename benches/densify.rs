//! `cargo bench --bench densify`: one MCMC refinement (`train::Mcmc::refine`: relocation of the
//! dead, 5 % growth) beside one default densification (`train::Densifier::run`: clone, split,
//! prune) of the same scene, and MCMC's per-step terms (regularisers + position noise) beside
//! the Adam step over the same scene, measured back to back in each repetition so their
//! medians (over `VKSPLAT_BENCH_RUNS`, default 5, after 1 warm-up) share the machine's load.
//! Scene: 100,000 and 400,000 Gaussians at SH degree 3 (`VKSPLAT_BENCH_QUICK=1`: 20,000), 10 %
//! of them dead (opacity 0.002), gradient statistics set so that about 10 % clone and 10 %
//! split. Printed: median GPU ms of each, the ratios to the baselines, and median wall ms
//! (allocation and the small readbacks included). Writes target/bench/densify.json.

use std::time::Instant;

use vksplat::bench::median;
use vksplat::kernels::{Adam, AdamStep};
use vksplat::render::GpuScene;
use vksplat::train::{Densifier, DensifyParams, DensifyStats, Mcmc, McmcParams};
use vksplat::vk::{Buffer, Recorder};

mod common;

fn main() {
    common::main_with(run);
}

fn run() -> vksplat::Result<()> {
    let ctx = common::context()?;
    let info = ctx.info();
    let quick = common::quick();
    let runs = common::runs(5);
    let sizes: &[usize] = if quick { &[20_000] } else { &[100_000, 400_000] };
    println!("device: {} (subgroup {}), median of {runs} runs after 1 warm-up", info.name, info.subgroup_size);
    let mcmc = Mcmc::new(&ctx)?;
    let densifier = Densifier::new(&ctx)?;
    let adam = Adam::new(&ctx)?;
    let mut json = Vec::new();
    for &n in sizes {
        let mut host = common::random_frustum_scene(n, 0x0DE4_51F7 ^ n as u64);
        for (i, l) in host.opacity_logits.iter_mut().enumerate() {
            if i % 10 == 3 {
                *l = (0.002f32 / 0.998).ln();
            }
        }
        let scene = GpuScene::upload(&ctx, &host)?;
        let zeros = GpuScene::zeros_like(&ctx, &scene)?;
        let (adam_m, adam_v) = (GpuScene::zeros_like(&ctx, &scene)?, GpuScene::zeros_like(&ctx, &scene)?);
        // Every 5th Gaussian over the gradient threshold: about half of those clone, half split.
        let grad_accum: Vec<f32> = (0..n).map(|i| if i % 5 == 1 { 1.0 } else { 0.0 }).collect();
        let grad_accum = Buffer::from_slice(&ctx, "grad accum", &grad_accum)?;
        let grad_count = Buffer::from_slice(&ctx, "grad count", &vec![1u32; n])?;
        let stats = DensifyStats { grad_accum: &grad_accum, grad_count: &grad_count, max_radii: None };
        let mut log_scales: Vec<f32> = host.log_scales.iter().flatten().copied().collect();
        log_scales.sort_by(f32::total_cmp);
        let median_scale = log_scales[log_scales.len() / 2].exp();
        let dparams = DensifyParams { dense_scale_limit: median_scale, ..DensifyParams::paper_defaults(1.0) };
        let mparams = McmcParams::new(u32::MAX, 7);
        let (mut refine, mut densify, mut terms, mut adam_ms) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let (mut refine_wall, mut densify_wall) = (Vec::new(), Vec::new());
        let mut after = (0, 0);
        for i in 0..runs + 1 {
            let t = Instant::now();
            let (s, _, _, r) = mcmc.refine(&ctx, &scene, &zeros, &zeros, &mparams)?;
            let mw = t.elapsed().as_secs_f64() * 1e3;
            drop(s);
            let t = Instant::now();
            let (s, _, _, d) = densifier.run(&ctx, &scene, &zeros, &zeros, &stats, &dparams)?;
            let dw = t.elapsed().as_secs_f64() * 1e3;
            drop(s);
            after = (r.after, d.after);
            // Per-step terms vs Adam over every attribute, each in its own timed submission.
            let mut rec = Recorder::new(&ctx)?;
            rec.timestamp("start")?;
            mcmc.record_regularize(&mut rec, &scene, &zeros, 0.01, 0.01)?;
            mcmc.record_noise(&mut rec, &scene, 1e-3, i as u32)?;
            rec.timestamp("end")?;
            let tm = rec.submit_and_wait()?.between("start", "end").unwrap_or(0.0) / 1e6;
            let mut rec = Recorder::new(&ctx)?;
            rec.timestamp("start")?;
            let moments = adam_m.attributes().zip(adam_v.attributes());
            for (((spec, p), (_, g)), ((_, m), (_, v))) in scene.attributes().zip(zeros.attributes()).zip(moments) {
                rec.no_barrier_next();
                adam.record(&mut rec, p, g, m, v, spec.width * n as u32, AdamStep::new(1e-9, 1))?;
            }
            rec.timestamp("end")?;
            let ta = rec.submit_and_wait()?.between("start", "end").unwrap_or(0.0) / 1e6;
            if i >= 1 {
                refine.push(mcmc.last_gpu_ms());
                densify.push(densifier.last_gpu_ms());
                refine_wall.push(mw);
                densify_wall.push(dw);
                terms.push(tm);
                adam_ms.push(ta);
            }
        }
        let (r, d, t, a) = (median(&mut refine), median(&mut densify), median(&mut terms), median(&mut adam_ms));
        let (rw, dw) = (median(&mut refine_wall), median(&mut densify_wall));
        println!("  {n} Gaussians (MCMC -> {}, default -> {}):", after.0, after.1);
        println!(
            "    mcmc refine {r:>9.2} ms GPU ({rw:.1} ms wall)   default densify {d:>9.2} ms GPU ({dw:.1} ms wall)   ratio {:.2}",
            r / d.max(1e-9)
        );
        println!("    mcmc per-step terms {t:>7.3} ms GPU   adam {a:>7.3} ms GPU   ratio {:.3}", t / a.max(1e-9));
        json.push(serde_json::json!({
            "bench": "densify", "device": info.name, "gaussians": n, "runs": runs,
            "mcmc_refine_gpu_median_ms": r, "mcmc_refine_wall_median_ms": rw, "mcmc_after": after.0,
            "default_densify_gpu_median_ms": d, "default_densify_wall_median_ms": dw, "default_after": after.1,
            "refine_over_densify": r / d.max(1e-9),
            "mcmc_step_terms_gpu_median_ms": t, "adam_gpu_median_ms": a, "terms_over_adam": t / a.max(1e-9),
            "profile": ctx.profile().summary(),
        }));
    }
    common::write_report("densify", &json)
}
