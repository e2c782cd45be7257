//! The driver's loop-iteration bound, measured by glsl/probe/loop_count.comp: the standalone
//! reproducer of the lavapipe behaviour behind the alpha-box slot-walk errors and the kNN
//! dispatch split (docs/slot-walks.md). On lavapipe (llvmpipe) every loop of an invocation
//! ends once all of them together have run 65,535 iterations; other drivers run them out.
mod common;

use vksplat::kernels::{LoopProbe, LOOP_PROBE_ITERATIONS};

const LAVAPIPE_LOOP_LIMIT: u32 = 65_535;

fn is_lavapipe() -> bool {
    let info = common::ctx().info().clone();
    info.driver_name.to_lowercase().contains("llvmpipe") || info.name.to_lowercase().contains("llvmpipe")
}

#[test]
fn short_loops_complete_everywhere() {
    let ctx = common::ctx();
    let probe = LoopProbe::new(&ctx).expect("probe pipeline");
    for (a, b) in [(0, 0), (1, 0), (0, 1), (17, 29_000), (30_000, 30_000), (65_000, 0)] {
        assert_eq!(probe.run(a, b).expect("probe"), [a, b], "loops of {a} and {b} iterations");
    }
    ctx.check_validation().expect("validation");
}

#[test]
fn lavapipe_ends_all_loops_of_an_invocation_after_65535_iterations() {
    let ctx = common::ctx();
    let probe = LoopProbe::new(&ctx).expect("probe pipeline");
    let limit = probe.iteration_limit().expect("probe");
    if !is_lavapipe() {
        // Nothing is known of other drivers beyond the probe's own count.
        eprintln!("{}: loop limit {limit:?} (none below {LOOP_PROBE_ITERATIONS})", ctx.info().name);
        return;
    }
    assert_eq!(limit, Some(LAVAPIPE_LOOP_LIMIT));
    // One budget of 65,535 passes for the whole invocation, spent at each loop's back edge:
    // a loop that ends by its own condition spends one more pass (the one that leaves), so
    // what the first loop spent the second lacks; a loop entered with the budget spent still
    // runs its first pass (the test is at the back edge).
    for (first, second, want) in [
        (60_000, 10_000, [60_000, LAVAPIPE_LOOP_LIMIT - 60_001]),
        (0, 100_000, [0, LAVAPIPE_LOOP_LIMIT - 1]),
        (1, 100_000, [1, LAVAPIPE_LOOP_LIMIT - 2]),
        (65_534, 5, [65_534, 1]),
        (LAVAPIPE_LOOP_LIMIT, 1, [LAVAPIPE_LOOP_LIMIT, 1]),
        (100_000, 100_000, [LAVAPIPE_LOOP_LIMIT, 1]),
    ] {
        assert_eq!(probe.run(first, second).expect("probe"), want, "loops of {first} and {second} iterations");
    }
    ctx.check_validation().expect("validation");
}
