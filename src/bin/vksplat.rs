//! `vksplat`: the command-line front end. Thin: parses arguments, calls the library, prints.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use vksplat::vk::{Context, ContextOptions};

#[derive(Parser)]
#[command(name = "vksplat", version, about = "Gaussian splatting on raw Vulkan compute")]
struct Cli {
    /// Vulkan device: index or name substring (default: discrete > integrated > CPU; env VKSPLAT_DEVICE).
    #[arg(long, global = true)]
    device: Option<String>,
    /// Enable the Khronos validation layer (env VKSPLAT_VALIDATION=1).
    #[arg(long, global = true)]
    validation: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print the chosen device's name, driver, subgroup size and operations, limits, float atomics.
    Info,
    /// Benchmark one pass with GPU timestamps.
    Bench {
        #[command(subcommand)]
        what: BenchWhat,
    },
}

#[derive(Subcommand)]
enum BenchWhat {
    /// Radix sort of random u32 key / u32 value pairs against a single-threaded CPU sort.
    Sort {
        /// Number of pairs.
        #[arg(long, default_value_t = 1 << 20)]
        n: usize,
        /// Key bits to sort (1..=32).
        #[arg(long, default_value_t = 32)]
        bits: u32,
        /// Timed runs after two warm-up runs.
        #[arg(long, default_value_t = 10)]
        runs: usize,
        /// Also write the result as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Exclusive prefix scan of random u32 against a CPU loop.
    Scan {
        #[arg(long, default_value_t = 1 << 20)]
        n: usize,
        #[arg(long, default_value_t = 10)]
        runs: usize,
        #[arg(long)]
        json: Option<PathBuf>,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

fn context(cli: &Cli) -> vksplat::Result<std::sync::Arc<Context>> {
    let mut opts = ContextOptions::from_env();
    if cli.device.is_some() {
        opts.device = cli.device.clone();
    }
    opts.validation |= cli.validation;
    Context::with_options(&opts)
}

fn run(cli: Cli) -> Result<(), Box<dyn std::error::Error>> {
    let ctx = context(&cli)?;
    match &cli.command {
        Command::Info => {
            println!("{}", ctx.info());
        }
        Command::Bench { what: BenchWhat::Sort { n, bits, runs, json } } => {
            if !(1..=32).contains(bits) {
                return Err(format!("--bits {bits}: must be 1..=32").into());
            }
            if *n == 0 {
                return Err("--n must be at least 1".into());
            }
            println!("device: {} (subgroup {})", ctx.info().name, ctx.info().subgroup_size);
            let bw = vksplat::bench::memcpy_bandwidth(5);
            let r = vksplat::bench::bench_sort(&ctx, *n, *bits, *runs, bw)?;
            println!(
                "gpu median {:.3} ms (min {:.3}, wall {:.3}), cpu sort_unstable_by_key {:.3} ms, {} dispatches",
                r.gpu_median_ms, r.gpu_min_ms, r.wall_median_ms, r.cpu_median_ms, r.dispatches
            );
            println!(
                "moved {:.1} MB at {:.2} GB/s; memcpy {:.2} GB/s -> {:.2}x the bandwidth floor",
                r.bytes_moved / 1e6,
                r.effective_gb_s,
                r.memcpy_gb_s,
                r.floor_ratio
            );
            if let Some(path) = json {
                vksplat::bench::write_json(path, &[r.to_json()])?;
            }
            println!("{}", r.summary_line());
        }
        Command::Bench { what: BenchWhat::Scan { n, runs, json } } => {
            if *n == 0 {
                return Err("--n must be at least 1".into());
            }
            let bw = vksplat::bench::memcpy_bandwidth(5);
            let r = vksplat::bench::bench_scan(&ctx, *n, *runs, bw)?;
            if let Some(path) = json {
                vksplat::bench::write_json(path, &[r.to_json()])?;
            }
            println!("{}", r.summary_line());
        }
    }
    Ok(())
}
