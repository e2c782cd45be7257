//! GPU prefix scan and stream compaction against plain CPU loops, on random data with fresh
//! seeds, at the sizes that break tiled scans (0, 1, tile borders, multi-level).

mod common;

use vksplat::kernels::{Compact, Scan, ScanKind, ScanVariant};

const SIZES: &[usize] = &[0, 1, 7, 255, 256, 257, 2047, 2048, 2049, 4095, 65537, (1 << 20) + 3];

fn cpu_scan(values: &[u32], kind: ScanKind) -> (Vec<u32>, u32) {
    let mut out = Vec::with_capacity(values.len());
    let mut acc = 0u32;
    for &v in values {
        let v = if kind == ScanKind::ExclusiveFlags { u32::from(v != 0) } else { v };
        if kind == ScanKind::Inclusive {
            acc = acc.wrapping_add(v);
            out.push(acc);
        } else {
            out.push(acc);
            acc = acc.wrapping_add(v);
        }
    }
    (out, acc)
}

/// Both kernel shapes (the default picks one by device type), so each is tested everywhere.
fn scans() -> Vec<Scan> {
    let ctx = common::ctx();
    [ScanVariant::Tiled, ScanVariant::SerialRuns].into_iter().map(|v| Scan::with_variant(&ctx, v).unwrap()).collect()
}

fn check(scans: &[Scan], values: &[u32], kind: ScanKind, what: &str) {
    let ctx = common::ctx();
    let (want, want_total) = cpu_scan(values, kind);
    for scan in scans {
        let (got, total) = scan.run(&ctx, values, kind).expect("GPU scan");
        let v = scan.variant();
        assert_eq!(got.len(), want.len());
        if let Some(i) = (0..want.len()).find(|&i| got[i] != want[i]) {
            panic!(
                "{what} {v:?} n={} {kind:?}: first mismatch at {i}: got {:#x} want {:#x}",
                values.len(),
                got[i],
                want[i]
            );
        }
        assert_eq!(total, want_total, "{what} {v:?} n={} {kind:?}: total", values.len());
    }
    common::assert_validation_clean(&ctx);
}

#[test]
fn scan_random_small_values_all_sizes_and_kinds() {
    let scan = scans();
    let mut rng = common::Rng::for_test("scan_random_small_values");
    for &n in SIZES {
        let values: Vec<u32> = (0..n).map(|_| rng.below(100)).collect();
        for kind in [ScanKind::Exclusive, ScanKind::Inclusive, ScanKind::ExclusiveFlags] {
            check(&scan, &values, kind, "random<100");
        }
    }
}

#[test]
fn scan_wraps_like_u32_arithmetic() {
    let scan = scans();
    let mut rng = common::Rng::for_test("scan_wraps");
    let values = rng.vec_u32(100_003);
    check(&scan, &values, ScanKind::Exclusive, "random u32");
    check(&scan, &values, ScanKind::Inclusive, "random u32");
}

#[test]
fn scan_three_levels() {
    let scan = scans();
    // More than tile² elements needs a third level of block sums (the larger tile decides).
    let tile = scan.iter().map(|s| s.tile() as usize).max().unwrap();
    let n = tile * tile + 17;
    let mut rng = common::Rng::for_test("scan_three_levels");
    let values: Vec<u32> = (0..n).map(|_| rng.below(3)).collect();
    check(&scan, &values, ScanKind::Exclusive, "three levels");
    check(&scan, &values, ScanKind::ExclusiveFlags, "three levels");
}

#[test]
fn scan_all_ones_and_all_zeros() {
    let scan = scans();
    for n in [1usize, 2048, 5000] {
        check(&scan, &vec![1; n], ScanKind::Exclusive, "ones");
        check(&scan, &vec![0; n], ScanKind::Inclusive, "zeros");
    }
}

#[test]
fn compact_matches_cpu_filter() {
    let ctx = common::ctx();
    let compact = Compact::new(&ctx).unwrap();
    let mut rng = common::Rng::for_test("compact");
    for &n in SIZES {
        for density in [0u32, 1, 50, 99, 100] {
            // Nonzero flags of any value count as "keep".
            let flags: Vec<u32> = (0..n).map(|_| if rng.below(100) < density { 1 + rng.below(7) } else { 0 }).collect();
            let got = compact.run(&ctx, &flags).expect("GPU compaction");
            let want: Vec<u32> = (0..n as u32).filter(|&i| flags[i as usize] != 0).collect();
            assert_eq!(got, want, "compaction n={n} density={density}%");
        }
    }
    common::assert_validation_clean(&ctx);
}
