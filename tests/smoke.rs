mod common;
use vksplat::kernels::{RadixSort, Scan, ScanKind};

#[test]
fn smoke() {
    let ctx = common::ctx();
    let scan = Scan::new(&ctx).unwrap();
    let v: Vec<u32> = (0..10000).map(|i| i % 7).collect();
    let (out, total) = scan.run(&ctx, &v, ScanKind::Exclusive).unwrap();
    let mut acc = 0; let mut bad = 0;
    for i in 0..v.len() { if out[i] != acc { bad += 1; } acc += v[i]; }
    println!("scan bad {bad} total {total} vs {acc}");
    let sort = RadixSort::new(&ctx).unwrap();
    let mut rng = common::Rng::for_test("smoke");
    let keys = rng.vec_u32(100000);
    let vals: Vec<u32> = (0..keys.len() as u32).collect();
    let (k, v) = sort.sort_pairs(&ctx, &keys, Some(&vals), 0, 32).unwrap();
    let mut exp: Vec<(u32,u32)> = keys.iter().copied().zip(vals.iter().copied()).collect();
    exp.sort_by_key(|p| p.0);
    let v = v.unwrap();
    let bad = (0..keys.len()).filter(|&i| (k[i], v[i]) != exp[i]).count();
    println!("sort bad {bad}");
    common::assert_validation_clean(&ctx);
}
