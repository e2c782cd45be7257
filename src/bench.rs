//! Pass benchmarks shared by `cargo bench` and `vksplat bench`: GPU time from timestamps
//! (median of repeated runs after warm-up) against baselines measured in the same run
//! (single-threaded CPU sort of the same pairs; CPU memcpy bandwidth for the floor).

use std::sync::Arc;
use std::time::Instant;

use crate::error::Result;
use crate::kernels::{RadixSort, Scan, ScanKind};
use crate::vk::{Buffer, Context, DeviceProfile, Recorder};

/// Median of a list of samples (NaN-free).
pub fn median(samples: &mut [f64]) -> f64 {
    if samples.is_empty() {
        return f64::NAN;
    }
    samples.sort_by(|a, b| a.total_cmp(b));
    let m = samples.len() / 2;
    if samples.len() % 2 == 1 {
        samples[m]
    } else {
        0.5 * (samples[m - 1] + samples[m])
    }
}

/// Deterministic pseudo-random keys (splitmix64), limited to `bits` low bits.
pub fn random_keys(n: usize, bits: u32, seed: u64) -> Vec<u32> {
    let mut rng = crate::rng::SplitMix64(seed);
    let mask = if bits >= 32 { u32::MAX } else { (1u32 << bits) - 1 };
    (0..n).map(|_| rng.next_u32() & mask).collect()
}

/// Host memcpy bandwidth in bytes/s, read + write counted (median of `runs` copies of 256 MiB).
pub fn memcpy_bandwidth(runs: usize) -> f64 {
    let bytes = 256usize << 20;
    let src = vec![1u8; bytes];
    let mut dst = vec![0u8; bytes];
    let mut times: Vec<f64> = (0..runs.max(1) + 1)
        .map(|_| {
            let t = Instant::now();
            dst.copy_from_slice(std::hint::black_box(&src));
            std::hint::black_box(&mut dst);
            t.elapsed().as_secs_f64()
        })
        .skip(1)
        .collect();
    2.0 * bytes as f64 / median(&mut times)
}

#[derive(Clone, Debug)]
pub struct SortBench {
    pub n: usize,
    pub bits: u32,
    pub with_values: bool,
    pub runs: usize,
    pub gpu_median_ms: f64,
    pub gpu_min_ms: f64,
    pub wall_median_ms: f64,
    pub cpu_median_ms: f64,
    pub pairs_per_s: f64,
    /// cpu time / gpu time: > 1 means the GPU sort is faster.
    pub cpu_ratio: f64,
    /// Bytes the passes must read and write at least.
    pub bytes_moved: f64,
    pub effective_gb_s: f64,
    pub memcpy_gb_s: f64,
    /// gpu time / (bytes_moved / memcpy bandwidth): 1 is the bandwidth floor.
    pub floor_ratio: f64,
    pub dispatches: u32,
    pub device: String,
    /// The sort's kernel shape: variant and keys per workgroup tile (`serial tile=8192`).
    pub shape: String,
}

impl SortBench {
    pub fn summary_line(&self) -> String {
        format!(
            "sort n={} bits={} median_ms={:.3} pairs_per_s={:.4e} cpu_ratio={:.2} floor_ratio={:.2} gb_s={:.2} \
             shape={:?}",
            self.n,
            self.bits,
            self.gpu_median_ms,
            self.pairs_per_s,
            self.cpu_ratio,
            self.floor_ratio,
            self.effective_gb_s,
            self.shape
        )
    }

    pub fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "bench": "sort", "shape": self.shape, "n": self.n, "bits": self.bits, "with_values": self.with_values,
            "runs": self.runs, "gpu_median_ms": self.gpu_median_ms, "gpu_min_ms": self.gpu_min_ms,
            "wall_median_ms": self.wall_median_ms, "cpu_median_ms": self.cpu_median_ms,
            "pairs_per_s": self.pairs_per_s, "cpu_ratio": self.cpu_ratio, "bytes_moved": self.bytes_moved,
            "effective_gb_s": self.effective_gb_s, "memcpy_gb_s": self.memcpy_gb_s,
            "floor_ratio": self.floor_ratio, "dispatches": self.dispatches, "device": self.device,
        })
    }
}

/// Times the GPU radix sort of `n` random pairs over `bits` key bits. Each run restores the
/// unsorted input with a copy outside the timed region.
pub fn bench_sort(ctx: &Arc<Context>, n: usize, bits: u32, runs: usize, memcpy_bw: f64) -> Result<SortBench> {
    bench_sort_with(ctx, ctx.profile(), n, bits, runs, memcpy_bw)
}

/// [`bench_sort`] of the sort `profile` shapes (same-run variant comparisons); with
/// `profile_dispatches` on, one more run prints the GPU time per pass.
pub fn bench_sort_with(
    ctx: &Arc<Context>,
    profile: &DeviceProfile,
    n: usize,
    bits: u32,
    runs: usize,
    memcpy_bw: f64,
) -> Result<SortBench> {
    let sort = RadixSort::with_profile(ctx, profile)?;
    let keys = random_keys(n, bits, 0x5EED ^ n as u64);
    let values: Vec<u32> = (0..n as u32).collect();
    let pristine_keys = Buffer::from_slice(ctx, "bench pristine keys", &keys)?;
    let pristine_values = Buffer::from_slice(ctx, "bench pristine values", &values)?;
    let key_buf = Buffer::with_len::<u32>(ctx, "bench keys", n)?;
    let val_buf = Buffer::with_len::<u32>(ctx, "bench values", n)?;
    let scratch = sort.scratch(ctx, n)?;
    let mut rec = Recorder::new(ctx)?;
    rec.copy(&pristine_keys, &key_buf, n as u64 * 4)?;
    rec.no_barrier_next();
    rec.copy(&pristine_values, &val_buf, n as u64 * 4)?;
    rec.timestamp("start")?;
    let before = rec.dispatch_count();
    sort.record(&mut rec, &key_buf, Some(&val_buf), crate::kernels::check_len("bench", n)?, 0, bits, &scratch)?;
    let dispatches = rec.dispatch_count() - before;
    rec.timestamp("end")?;

    let warmup = 2;
    let mut gpu = Vec::new();
    let mut wall = Vec::new();
    for i in 0..warmup + runs.max(1) {
        let t = Instant::now();
        let timings = rec.submit_and_wait()?;
        let w = t.elapsed().as_secs_f64() * 1e3;
        if i >= warmup {
            gpu.push(timings.between("start", "end").unwrap_or(f64::NAN) / 1e6);
            wall.push(w);
        }
    }
    if profile.profile_dispatches {
        let timings = rec.submit_and_wait()?;
        let mut per_pass: Vec<(String, f64)> = Vec::new();
        for (label, ns) in timings.intervals() {
            match per_pass.iter_mut().find(|(l, _)| *l == label) {
                Some(e) => e.1 += ns,
                None => per_pass.push((label, ns)),
            }
        }
        for (label, ns) in per_pass {
            eprintln!("  {label:>16}: {:.3} ms", ns / 1e6);
        }
    }
    // Check the result once, so a fast wrong sort cannot pass as a benchmark.
    let got = key_buf.download::<u32>(n)?;
    if got.windows(2).any(|w| w[0] > w[1]) {
        return Err(crate::Error::InvalidArgument("benchmark sort produced unsorted keys".into()));
    }

    let mut cpu_times = Vec::new();
    let cpu_runs = if n >= 8 << 20 { 3 } else { 5 };
    for _ in 0..cpu_runs {
        let mut pairs: Vec<(u32, u32)> = keys.iter().copied().zip(values.iter().copied()).collect();
        let t = Instant::now();
        pairs.sort_unstable_by_key(|p| p.0);
        cpu_times.push(t.elapsed().as_secs_f64() * 1e3);
        std::hint::black_box(&pairs);
    }
    let gpu_min_ms = gpu.iter().copied().fold(f64::INFINITY, f64::min);
    let gpu_median_ms = median(&mut gpu);
    let wall_median_ms = median(&mut wall);
    let cpu_median_ms = median(&mut cpu_times);
    let passes = bits.div_ceil(crate::kernels::DIGIT_BITS) as f64;
    // Per pass: the upsweep reads the keys (4 B), the scatter reads keys + values and writes
    // them (16 B); an odd pass count adds a copy back (16 B).
    let odd_copy = if passes as u32 % 2 == 1 { 16.0 } else { 0.0 };
    let bytes_moved = n as f64 * (20.0 * passes + odd_copy);
    let secs = gpu_median_ms / 1e3;
    Ok(SortBench {
        n,
        bits,
        with_values: true,
        runs: runs.max(1),
        gpu_median_ms,
        gpu_min_ms,
        wall_median_ms,
        cpu_median_ms,
        pairs_per_s: n as f64 / secs,
        cpu_ratio: cpu_median_ms / gpu_median_ms,
        bytes_moved,
        effective_gb_s: bytes_moved / secs / 1e9,
        memcpy_gb_s: memcpy_bw / 1e9,
        floor_ratio: secs / (bytes_moved / memcpy_bw),
        dispatches,
        device: ctx.info().name.clone(),
        shape: format!("{} tile={}", sort.variant().name(), sort.tile()),
    })
}

#[derive(Clone, Debug)]
pub struct ScanBench {
    pub n: usize,
    pub runs: usize,
    pub gpu_median_ms: f64,
    pub elements_per_s: f64,
    pub effective_gb_s: f64,
    pub cpu_median_ms: f64,
    pub cpu_ratio: f64,
    pub floor_ratio: f64,
    pub device: String,
    /// The scan's kernel shape: variant and values per workgroup tile (`serial tile=2048`).
    pub shape: String,
}

impl ScanBench {
    pub fn summary_line(&self) -> String {
        format!(
            "scan n={} median_ms={:.3} elems_per_s={:.4e} cpu_ratio={:.2} floor_ratio={:.2} gb_s={:.2} shape={:?}",
            self.n,
            self.gpu_median_ms,
            self.elements_per_s,
            self.cpu_ratio,
            self.floor_ratio,
            self.effective_gb_s,
            self.shape
        )
    }
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "bench": "scan", "shape": self.shape, "n": self.n, "runs": self.runs, "gpu_median_ms": self.gpu_median_ms,
            "elements_per_s": self.elements_per_s, "effective_gb_s": self.effective_gb_s,
            "cpu_median_ms": self.cpu_median_ms, "cpu_ratio": self.cpu_ratio,
            "floor_ratio": self.floor_ratio, "device": self.device,
        })
    }
}

/// Times an exclusive scan of `n` u32 against a single-threaded CPU loop.
pub fn bench_scan(ctx: &Arc<Context>, n: usize, runs: usize, memcpy_bw: f64) -> Result<ScanBench> {
    bench_scan_with(ctx, ctx.profile(), n, runs, memcpy_bw)
}

/// [`bench_scan`] of the scan `profile` shapes (same-run variant comparisons).
pub fn bench_scan_with(
    ctx: &Arc<Context>,
    profile: &DeviceProfile,
    n: usize,
    runs: usize,
    memcpy_bw: f64,
) -> Result<ScanBench> {
    let scan = Scan::with_profile(ctx, profile)?;
    let values = random_keys(n, 8, 0xC0FFEE);
    let input = Buffer::from_slice(ctx, "bench scan input", &values)?;
    let output = Buffer::with_len::<u32>(ctx, "bench scan output", n)?;
    let total = Buffer::with_len::<u32>(ctx, "bench scan total", 1)?;
    let scratch = scan.scratch(ctx, n)?;
    let mut rec = Recorder::new(ctx)?;
    rec.timestamp("start")?;
    scan.record(
        &mut rec,
        &input,
        &output,
        crate::kernels::check_len("bench", n)?,
        ScanKind::Exclusive,
        Some(&total),
        &scratch,
    )?;
    rec.timestamp("end")?;
    let warmup = 2;
    let mut gpu = Vec::new();
    for i in 0..warmup + runs.max(1) {
        let t = rec.submit_and_wait()?;
        if i >= warmup {
            gpu.push(t.between("start", "end").unwrap_or(f64::NAN) / 1e6);
        }
    }
    let mut cpu_times = Vec::new();
    let mut out = vec![0u32; n];
    for _ in 0..5 {
        let t = Instant::now();
        let mut acc = 0u32;
        for (o, v) in out.iter_mut().zip(std::hint::black_box(&values)) {
            *o = acc;
            acc = acc.wrapping_add(*v);
        }
        std::hint::black_box(&out);
        cpu_times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let gpu_median_ms = median(&mut gpu);
    let cpu_median_ms = median(&mut cpu_times);
    // The reduce reads the input, the downsweep reads it again and writes the output.
    let bytes = n as f64 * 12.0;
    let secs = gpu_median_ms / 1e3;
    Ok(ScanBench {
        n,
        runs: runs.max(1),
        gpu_median_ms,
        elements_per_s: n as f64 / secs,
        effective_gb_s: bytes / secs / 1e9,
        cpu_median_ms,
        cpu_ratio: cpu_median_ms / gpu_median_ms,
        floor_ratio: secs / (bytes / memcpy_bw),
        device: ctx.info().name.clone(),
        shape: format!("{} tile={}", scan.variant().name(), scan.tile()),
    })
}

/// Writes `values` as a pretty JSON array to `path` atomically (temp file + rename).
pub fn write_json(path: &std::path::Path, values: &[serde_json::Value]) -> std::io::Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)?;
    }
    let text = serde_json::to_string_pretty(&serde_json::Value::Array(values.to_vec()))
        .map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidData, e))?;
    let tmp = path.with_extension(format!("tmp-{}", std::process::id()));
    std::fs::write(&tmp, text)?;
    std::fs::rename(&tmp, path)
}
