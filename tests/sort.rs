//! GPU radix sort against the CPU's stable `sort_by_key`: random keys with fresh seeds, the
//! awkward sizes, degenerate key patterns, partial bit ranges, stability, and the two-pass
//! scheme for wider keys.

mod common;

use std::sync::Arc;

use vksplat::kernels::{Gather, RadixSort, SortVariant};
use vksplat::vk::{Buffer, Context, Recorder};

const SIZES: &[usize] = &[0, 1, 7, 255, 256, 257, 4095, 65537, (1 << 20) + 3];

/// Both kernel shapes, so each is tested on every device (the default picks one by type).
fn sorters() -> &'static [RadixSort] {
    static SORTS: common::PerContext<Vec<RadixSort>> = common::PerContext::new();
    SORTS.get(|ctx| {
        [SortVariant::Ballot, SortVariant::SerialRuns]
            .into_iter()
            .map(|v| RadixSort::with_variant(ctx, v).expect("radix sort pipelines"))
            .collect()
    })
}

fn sorter() -> &'static RadixSort {
    &sorters()[0]
}

/// Stable CPU reference: pairs ordered by the key bits `lo..lo+count`, ties in input order.
fn cpu_sort(keys: &[u32], values: &[u32], lo: u32, count: u32) -> (Vec<u32>, Vec<u32>) {
    let mask = if count >= 32 { u32::MAX } else { (1u32 << count) - 1 };
    let mut pairs: Vec<(u32, u32)> = keys.iter().copied().zip(values.iter().copied()).collect();
    pairs.sort_by_key(|&(k, _)| (k.checked_shr(lo).unwrap_or(0)) & mask);
    pairs.into_iter().unzip()
}

fn check(ctx: &Arc<Context>, keys: &[u32], lo: u32, count: u32, what: &str) {
    // Values are the original positions, so equality of values proves stability.
    let values: Vec<u32> = (0..keys.len() as u32).collect();
    let (wk, wv) = cpu_sort(keys, &values, lo, count);
    for sort in sorters() {
        let (gk, gv) = sort.sort_pairs(ctx, keys, Some(&values), lo, count).expect("GPU sort");
        let gv = gv.expect("values requested");
        if let Some(i) = (0..keys.len()).find(|&i| gk[i] != wk[i] || gv[i] != wv[i]) {
            panic!(
                "{what} ({:?}): n={} bits {lo}..{}: first mismatch at {i}: got ({:#x}, {}) want ({:#x}, {})",
                sort.variant(),
                keys.len(),
                lo + count,
                gk[i],
                gv[i],
                wk[i],
                wv[i]
            );
        }
    }
    common::assert_validation_clean(ctx);
}

#[test]
fn sort_random_full_32_bits_all_sizes() {
    let ctx = common::ctx();
    let mut rng = common::Rng::for_test("sort_random_full");
    for &n in SIZES {
        let keys = rng.vec_u32(n);
        check(&ctx, &keys, 0, 32, "random");
    }
}

#[test]
fn sort_with_many_duplicates_is_stable() {
    let ctx = common::ctx();
    let mut rng = common::Rng::for_test("sort_duplicates");
    for &n in &[257usize, 4095, 65537, 300_001] {
        let keys: Vec<u32> = (0..n).map(|_| rng.below(5) * 0x0101_0101).collect();
        check(&ctx, &keys, 0, 32, "five distinct keys");
    }
}

#[test]
fn sort_degenerate_patterns() {
    let ctx = common::ctx();
    let mut rng = common::Rng::for_test("sort_patterns");
    for &n in &[7usize, 256, 4095, 65537] {
        let equal = vec![0xABCD_1234u32; n];
        check(&ctx, &equal, 0, 32, "all equal");
        let mut sorted = rng.vec_u32(n);
        sorted.sort_unstable();
        check(&ctx, &sorted, 0, 32, "already sorted");
        let reversed: Vec<u32> = sorted.iter().rev().copied().collect();
        check(&ctx, &reversed, 0, 32, "reversed");
        let high: Vec<u32> = (0..n).map(|_| rng.next_u32() & 0xFF00_0000).collect();
        check(&ctx, &high, 0, 32, "high bits only");
        let low: Vec<u32> = (0..n).map(|_| rng.below(16)).collect();
        check(&ctx, &low, 0, 32, "low bits only");
    }
}

#[test]
fn sort_partial_bit_ranges() {
    let ctx = common::ctx();
    let mut rng = common::Rng::for_test("sort_bit_ranges");
    // Tile-id-like ranges (12, 13 bits), single bits, odd offsets, and the top bits.
    let ranges = [(0, 1), (0, 4), (0, 8), (0, 12), (0, 13), (3, 9), (7, 17), (16, 16), (20, 12), (31, 1), (5, 0)];
    for &n in &[1usize, 257, 65537] {
        let keys = rng.vec_u32(n);
        for &(lo, count) in &ranges {
            check(&ctx, &keys, lo, count, "partial range");
        }
    }
}

#[test]
fn sort_keys_only() {
    let ctx = common::ctx();
    let mut rng = common::Rng::for_test("sort_keys_only");
    let keys = rng.vec_u32(123_457);
    let mut want = keys.clone();
    want.sort_unstable();
    for sort in sorters() {
        let (got, none) = sort.sort_pairs(&ctx, &keys, None, 0, 32).unwrap();
        assert!(none.is_none());
        assert_eq!(got, want, "{:?}", sort.variant());
    }
    common::assert_validation_clean(&ctx);
}

#[test]
fn sort_reuses_one_recording() {
    // Record once, submit twice on fresh data: the recorder and scratch are reusable.
    let ctx = common::ctx();
    let mut rng = common::Rng::for_test("sort_reuse");
    let n = 70_001usize;
    let keys = Buffer::with_len::<u32>(&ctx, "keys", n).unwrap();
    let sort = &sorters()[1];
    let scratch = sort.scratch(&ctx, n).unwrap();
    let mut rec = Recorder::new(&ctx).unwrap();
    sort.record(&mut rec, &keys, None, n as u32, 0, 32, &scratch).unwrap();
    for _ in 0..2 {
        let data = rng.vec_u32(n);
        keys.upload(&data).unwrap();
        rec.submit_and_wait().unwrap();
        let mut want = data;
        want.sort_unstable();
        assert_eq!(keys.download::<u32>(n).unwrap(), want);
    }
    common::assert_validation_clean(&ctx);
}

/// The documented scheme for keys wider than 32 bits: stable sort by the low key, gather the
/// high key into that order, stable sort by the high key. Equals a sort by (high, low).
#[test]
fn two_pass_sort_equals_64_bit_sort() {
    let ctx = common::ctx();
    let mut rng = common::Rng::for_test("two_pass_sort");
    let n = 50_003usize;
    let high: Vec<u32> = (0..n).map(|_| rng.below(300)).collect(); // like tile ids
    let low: Vec<u32> = (0..n).map(|_| rng.next_u32() >> 1).collect(); // like depth bits
    let sort = sorter();
    let gather = Gather::new(&ctx).unwrap();

    let low_buf = Buffer::from_slice(&ctx, "low keys", &low).unwrap();
    let ids: Vec<u32> = (0..n as u32).collect();
    let ids_buf = Buffer::from_slice(&ctx, "ids", &ids).unwrap();
    let high_buf = Buffer::from_slice(&ctx, "high keys", &high).unwrap();
    let high_in_low_order = Buffer::with_len::<u32>(&ctx, "high keys in low order", n).unwrap();
    let scratch = sort.scratch(&ctx, n).unwrap();
    let mut rec = Recorder::new(&ctx).unwrap();
    rec.fill(&high_in_low_order, 0xDEAD_BEEF, None).unwrap();
    sort.record(&mut rec, &low_buf, Some(&ids_buf), n as u32, 0, 32, &scratch).unwrap();
    gather.record(&mut rec, &high_buf, &ids_buf, &high_in_low_order, n as u32).unwrap();
    sort.record(&mut rec, &high_in_low_order, Some(&ids_buf), n as u32, 0, 9, &scratch).unwrap();
    rec.submit_and_wait().unwrap();
    let got = ids_buf.download::<u32>(n).unwrap();

    let mut want: Vec<u32> = (0..n as u32).collect();
    want.sort_by_key(|&i| ((high[i as usize] as u64) << 32) | low[i as usize] as u64);
    // Ties on (high, low) are broken by index in both.
    assert_eq!(got, want);
    common::assert_validation_clean(&ctx);
}

#[test]
fn gather_rows_matches_cpu() {
    let ctx = common::ctx();
    let gather = Gather::new(&ctx).unwrap();
    let mut rng = common::Rng::for_test("gather_rows");
    for &(src_rows, row_len, n) in &[(1usize, 1u32, 1usize), (10, 3, 25), (1000, 48, 777), (5, 4, 0)] {
        let rows = rng.vec_u32(src_rows * row_len as usize);
        // Duplicates, reordering and one index past the end (reads zeros).
        let mut idx: Vec<u32> = (0..n).map(|_| rng.below(src_rows as u32)).collect();
        if n > 2 {
            idx[1] = src_rows as u32 + 3;
        }
        let rows_buf = Buffer::from_slice(&ctx, "rows", &rows).unwrap();
        let idx_buf = Buffer::from_slice(&ctx, "idx", &idx).unwrap();
        let out = Buffer::with_len::<u32>(&ctx, "out", (n * row_len as usize).max(1)).unwrap();
        let mut rec = Recorder::new(&ctx).unwrap();
        rec.fill(&out, 0xDEAD_BEEF, None).unwrap();
        gather.record_rows(&mut rec, &rows_buf, row_len, &idx_buf, &out, n as u32).unwrap();
        rec.submit_and_wait().unwrap();
        let got = out.download::<u32>(n * row_len as usize).unwrap();
        let rl = row_len as usize;
        let want: Vec<u32> = idx
            .iter()
            .flat_map(|&j| (0..rl).map(move |c| (j as usize, c)))
            .map(|(j, c)| if j < src_rows { rows[j * rl + c] } else { 0 })
            .collect();
        assert_eq!(got, want, "rows={src_rows} len={row_len} n={n}");
    }
    common::assert_validation_clean(&ctx);
}
