//! Builds the multi-object test dataset of `vksplat::dataset::composite` (real splats placed at
//! known spots, filmed by the f64 reference renderer: images, exact and noised object ids,
//! depth priors, ground truth). `tools/make-composite-dataset.sh OUT` runs it.
//!
//! `cargo run --release --example make_composite -- -o OUT [--data ../shared/data] [--size 128]
//! [--views 32] [--per-object N] [--label-noise 0.3] [--depth-noise 0.02] [--seed 1]`

use std::path::PathBuf;

use clap::Parser;
use vksplat::dataset::composite::{make_composite, CompositeOptions};

#[derive(Parser)]
struct Args {
    /// Output folder.
    #[arg(short, long)]
    out: PathBuf,
    /// The folder holding the sources.
    #[arg(long, default_value = "../shared/data")]
    data: PathBuf,
    /// Image side in pixels.
    #[arg(long, default_value_t = 128)]
    size: u32,
    #[arg(long, default_value_t = 32)]
    views: u32,
    /// At most this many Gaussians per object (a seeded subset).
    #[arg(long)]
    per_object: Option<usize>,
    /// Fraction of the id-boundary pixels relabelled in the masks.
    #[arg(long, default_value_t = 0.3)]
    label_noise: f64,
    /// Noise of the depth prior (fraction of its range).
    #[arg(long, default_value_t = 0.02)]
    depth_noise: f64,
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a = Args::parse();
    let options = CompositeOptions {
        data: a.data,
        size: a.size,
        views: a.views,
        per_object: a.per_object,
        label_noise: a.label_noise,
        depth_noise: a.depth_noise,
        seed: a.seed,
    };
    let t = std::time::Instant::now();
    let summary = make_composite(&options, &a.out)?;
    for o in &summary.objects {
        println!(
            "object {}: {} ({} Gaussians, from {}), centre {:?}, scale {:.4}",
            o.id, o.name, o.gaussians, o.source, o.centre, o.scale
        );
    }
    println!(
        "{} views of {}x{} in {}: {:.1} % of the pixels on an object, {:.2} % relabelled by the mask noise ({:.1} s)",
        summary.views.len(),
        options.size,
        options.size,
        a.out.display(),
        100.0 * summary.covered,
        100.0 * summary.relabelled,
        t.elapsed().as_secs_f64()
    );
    Ok(())
}
