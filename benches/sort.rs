//! `cargo bench --bench sort`: radix sort (1M/4M/16M pairs, 32 and 16 key bits) and scan
//! (1M/16M) on the default device, GPU-timestamp medians of >= 10 runs after warm-up, with a
//! single-threaded CPU sort and memcpy bandwidth measured in the same run.
//! Set VKSPLAT_BENCH_QUICK=1 for 1M only. `VKSPLAT_BENCH_VARIANTS="default;sort_variant=ballot,
//! scan_variant=tiled"` times each kernel profile in the same run (`RadixSort::with_profile`,
//! `Scan::with_profile`; the rows name each shape). Writes target/bench/sort.json.

use vksplat::bench;

mod common;

fn main() {
    common::main_with(run);
}

/// `row` with the variant's label added.
fn with_variant(mut row: serde_json::Value, label: &str) -> serde_json::Value {
    row["variant"] = serde_json::json!(label);
    row
}

fn run() -> vksplat::Result<()> {
    let ctx = common::context()?;
    let quick = common::quick();
    let runs = std::env::var("VKSPLAT_BENCH_RUNS").ok().and_then(|s| s.parse().ok()).unwrap_or(10);
    println!("device: {} (subgroup {})", ctx.info().name, ctx.info().subgroup_size);
    let bw = bench::memcpy_bandwidth(5);
    println!("host memcpy: {:.2} GB/s (read + write)", bw / 1e9);
    let sizes: &[usize] = if quick { &[1 << 20] } else { &[1 << 20, 4 << 20, 16 << 20] };
    let mut json = Vec::new();
    println!(
        "{:>10} {:>4} {:>10} {:>10} {:>12} {:>9} {:>9} {:>8} {:>10}",
        "pairs", "bits", "gpu ms", "cpu ms", "pairs/s", "cpu x", "floor x", "GB/s", "dispatches"
    );
    let variants = common::variants(&ctx, "VKSPLAT_BENCH_VARIANTS", "default")?;
    for v in &variants {
        println!("variant {}: {}", v.label, v.profile.summary());
        for &n in sizes {
            for bits in [32, 16] {
                let r = bench::bench_sort_with(&ctx, &v.profile, n, bits, runs, bw)?;
                println!(
                    "{:>10} {:>4} {:>10.2} {:>10.2} {:>12.3e} {:>9.2} {:>9.2} {:>8.2} {:>10}",
                    r.n,
                    r.bits,
                    r.gpu_median_ms,
                    r.cpu_median_ms,
                    r.pairs_per_s,
                    r.cpu_ratio,
                    r.floor_ratio,
                    r.effective_gb_s,
                    r.dispatches
                );
                json.push(with_variant(r.to_json(), &v.label));
            }
        }
        let scan_sizes: &[usize] = if quick { &[1 << 20] } else { &[1 << 20, 16 << 20] };
        for &n in scan_sizes {
            let r = bench::bench_scan_with(&ctx, &v.profile, n, runs, bw)?;
            println!("{}", r.summary_line());
            json.push(with_variant(r.to_json(), &v.label));
        }
    }
    common::write_report("sort", &json)
}
