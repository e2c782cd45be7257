//! Degrades a trained scene as a feed-forward model's prediction might be, for trying the
//! residual adapter (`vksplat adapt`) on real data (docs/adapter.md): Gaussian noise on the
//! positions (σ = `--position` × the scene's radius, `train::adapt::SceneFrame`), opacity logits
//! lowered by 1 with noise (σ 0.3), scales 1.3× too large, and 30% of the Gaussians' SH DC colour
//! set to 0, from a seed.
//!
//! `cargo run --release --example degrade_scene -- IN.ply OUT.ply SEED [POSITION_SIGMA]`

use vksplat::io::{load_scene, save_scene};
use vksplat::rng::SplitMix64;
use vksplat::train::adapt::SceneFrame;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [input, output, seed, rest @ ..] = args.as_slice() else {
        return Err("usage: degrade_scene IN.ply OUT.ply SEED [POSITION_SIGMA (fraction of the radius, 0.005)]".into());
    };
    let seed: u64 = seed.parse().map_err(|e| format!("seed {seed:?}: {e}"))?;
    let sigma: f64 = match rest.first() {
        Some(s) => s.parse().map_err(|e| format!("position sigma {s:?}: {e}"))?,
        None => 0.005,
    };
    let mut loaded = load_scene(input)?;
    let s = &mut loaded.scene;
    let radius = SceneFrame::of(s).radius;
    let mut rng = SplitMix64(seed);
    let k3 = 3 * vksplat::scene::sh_coeffs(s.sh_degree);
    for i in 0..s.len() {
        for a in 0..3 {
            s.means[i][a] += (sigma * radius * rng.next_normal()) as f32;
            s.log_scales[i][a] += 1.3f32.ln();
        }
        s.opacity_logits[i] += (-1.0 + 0.3 * rng.next_normal()) as f32;
        if rng.next_f64() < 0.3 {
            for c in 0..3 {
                s.sh[i * k3 + c] = 0.0;
            }
        }
    }
    save_scene(output, s, loaded.kind)?;
    println!("{output}: {} splats degraded (position σ {:.4} world units, seed {seed})", s.len(), sigma * radius);
    Ok(())
}
