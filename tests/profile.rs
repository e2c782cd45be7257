//! The device profile (`vk::DeviceProfile`): the context's default is the shapes the kernels
//! picked before the profile existed; an override (API or `vksplat --tune`) reaches the kernels;
//! bad overrides are refused with the valid keys; the former `VKSPLAT_*` tuning variables
//! change nothing. (That the library reads no other variable is a unit test in
//! src/vk/profile.rs.)

mod common;

use std::process::Command;

use vksplat::kernels::{RadixSort, Scan, ScanVariant, SortVariant};
use vksplat::render::Renderer;
use vksplat::scene::SplatKind;
use vksplat::vk::{Context, ContextOptions, DeviceProfile, ProfileOverride};

fn overrides(text: &str) -> Vec<ProfileOverride> {
    ProfileOverride::parse_list(text).expect("valid overrides")
}

/// The shapes `Renderer`, `RadixSort`, `Scan` picked before the profile (the code they had),
/// written out again here: the default profile must build exactly these.
#[test]
fn default_profile_is_the_old_shapes() {
    let ctx = common::ctx();
    let info = ctx.info();
    let p = ctx.profile();
    assert_eq!(*p, DeviceProfile::for_device(info));
    eprintln!("profile on {}:\n{p}", info.name);
    let cpu = info.device_type == "CPU";
    let s = info.subgroup_size;
    let blend = info.workgroup_size(if cpu { 8.max(s) } else { 256 });
    assert_eq!((p.blend_wg, p.blend_backward_wg, p.alpha_bounds, p.profile_dispatches), (blend, blend, true, false));
    assert_eq!((p.surface_pixels, p.tsdf_voxels), (4, 8));
    let (sort, scan) = (RadixSort::new(&ctx).expect("sort"), Scan::new(&ctx).expect("scan"));
    if cpu {
        assert_eq!((sort.variant(), scan.variant()), (SortVariant::SerialRuns, ScanVariant::SerialRuns));
        let wg = info.workgroup_size(s).min(16);
        assert_eq!(sort.tile(), wg * ((8192 / wg).max(16)).div_ceil(4) * 4);
        assert_eq!(scan.tile(), info.workgroup_size(s) * 256);
    } else {
        assert_eq!((sort.variant(), scan.variant()), (SortVariant::Ballot, ScanVariant::Tiled));
        assert_eq!(scan.tile(), info.workgroup_size(256) * 8);
    }
    let ballot = RadixSort::with_variant(&ctx, SortVariant::Ballot).expect("ballot sort");
    let smallest = if info.subgroup_size_pinned { s } else { info.min_subgroup_size };
    assert_eq!(ballot.tile(), info.workgroup_size((16 * smallest).min(256)) * 16);
    let tiled = Scan::with_variant(&ctx, ScanVariant::Tiled).expect("tiled scan");
    assert_eq!(tiled.tile(), info.workgroup_size(256) * 8);
    // The blend backward's shape as the renderer builds it by default.
    let mut r = Renderer::new(&ctx).expect("renderer");
    assert_eq!(r.device_profile(), p);
    r.set_blend_backward_workgroup(None).expect("backward pipelines");
    let shape = r.blend_backward_shape(SplatKind::Gaussian3d).expect("3DGS shape");
    assert_eq!((shape.workgroup, shape.pixels_per_invocation), (blend, 256u32.div_ceil(blend)));
    common::assert_validation_clean(&ctx);
}

/// `Renderer::with_profile` / `RadixSort::with_profile` / `Scan::with_profile` build the shapes
/// of the profile they are given, on the same context; `set_blend_backward_workgroup(None)`
/// restores the profile's, not the device's.
#[test]
fn api_overrides_reach_the_kernels() {
    let ctx = common::ctx();
    let info = ctx.info();
    let s = info.subgroup_size;
    let p = ctx
        .profile_with(&overrides("blend_backward_wg=16,sort_variant=ballot,scan_variant=tiled,scan_tiled_items=4"))
        .expect("profile");
    assert_eq!(p.blend_backward_wg, info.workgroup_size(16));
    let sort = RadixSort::with_profile(&ctx, &p).expect("sort");
    assert_eq!(sort.variant(), SortVariant::Ballot);
    let scan = Scan::with_profile(&ctx, &p).expect("scan");
    assert_eq!((scan.variant(), scan.tile()), (ScanVariant::Tiled, info.workgroup_size(256) * 4));
    let mut r = Renderer::with_profile(&ctx, &p).expect("renderer");
    assert_eq!(r.device_profile(), &p);
    for asked in [None, Some(4 * s), None] {
        r.set_blend_backward_workgroup(asked).expect("backward pipelines");
        let shape = r.blend_backward_shape(SplatKind::Gaussian3d).expect("shape");
        assert_eq!(shape.workgroup, info.workgroup_size(asked.unwrap_or(16)), "{asked:?}");
    }
    // The sort of the other profile still sorts.
    let keys: Vec<u32> = (0..5000u32).map(|i| i.wrapping_mul(2_654_435_761) >> 7).collect();
    let (sorted, _) = sort.sort_pairs(&ctx, &keys, None, 0, 25).expect("sort");
    let mut want = keys.clone();
    want.sort_unstable();
    assert_eq!(sorted, want);
    common::assert_validation_clean(&ctx);
}

/// `ContextOptions::tune`: a second context on the same device with overrides; its kernels
/// built with `new` follow them. An impossible profile fails the context's creation.
#[test]
fn context_overrides_reach_the_kernels() {
    let base = common::ctx();
    let info = base.info();
    let mut opts = ContextOptions::from_env();
    opts.validation = true;
    opts.device = Some(info.index.to_string());
    opts.tune = overrides("blend_wg=16,blend_backward_wg=32,sort_variant=ballot,alpha_bounds=off");
    let ctx = Context::with_options(&opts).expect("tuned context");
    let p = ctx.profile();
    assert_eq!((p.blend_wg, p.blend_backward_wg), (info.workgroup_size(16), info.workgroup_size(32)));
    assert!(!p.alpha_bounds);
    assert_eq!(RadixSort::new(&ctx).expect("sort").variant(), SortVariant::Ballot);
    let mut r = Renderer::new(&ctx).expect("renderer");
    r.set_blend_backward_workgroup(None).expect("backward pipelines");
    assert_eq!(r.blend_backward_shape(SplatKind::Gaussian3d).expect("shape").workgroup, info.workgroup_size(32));
    // Overrides on top of the context's: the later one wins, the others stay.
    let q = ctx.profile_with(&overrides("blend_wg=256")).expect("profile");
    assert_eq!(
        (q.blend_wg, q.blend_backward_wg, q.alpha_bounds),
        (info.workgroup_size(256), p.blend_backward_wg, false)
    );
    common::assert_validation_clean(&ctx);
    drop((r, ctx));

    // A tiled scan tile beyond the device's shared memory (the same check as `Scan` makes:
    // the staged tile plus a slot per subgroup).
    opts.tune = overrides("scan_tiled_wg=1024,scan_tiled_items=64");
    let wg = info.workgroup_size(1024);
    let smallest = if info.subgroup_size_pinned { info.subgroup_size } else { info.min_subgroup_size };
    let bytes = (wg * 64 + wg.div_ceil(smallest)) * 4;
    match Context::with_options(&opts) {
        Err(e) => {
            let e = e.to_string();
            assert!(bytes > info.max_shared_memory, "{bytes} bytes fit, yet: {e}");
            assert!(e.contains("scan_tiled_items") && e.contains("shared memory"), "{e}");
        }
        Ok(ctx) => {
            assert!(bytes <= info.max_shared_memory, "{bytes} bytes accepted");
            Scan::with_variant(&ctx, ScanVariant::Tiled).expect("the scan the profile accepted builds");
        }
    }
}

fn vksplat(args: &[&str], env: &[(&str, &str)]) -> (i32, String, String) {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_vksplat"));
    cmd.arg("--validation").args(args);
    for (k, v) in env {
        cmd.env(k, v);
    }
    let out = cmd.output().expect("run vksplat");
    let text = |b: &[u8]| String::from_utf8_lossy(b).into_owned();
    (out.status.code().unwrap_or(-1), text(&out.stdout), text(&out.stderr))
}

/// The profile table of `vksplat info`'s output: `key -> value`.
fn table(stdout: &str) -> Vec<(String, String)> {
    let start = stdout.find("kernel profile").expect("info prints the profile");
    stdout[start..]
        .lines()
        .skip(1)
        .filter_map(|l| {
            let mut w = l.split_whitespace();
            Some((w.next()?.to_string(), w.next()?.to_string()))
        })
        .collect()
}

/// `vksplat info` prints every knob; `--tune` (global, repeatable) changes it; bad overrides are
/// `error:` with exit status 1 and the valid keys; the old variables change nothing.
#[test]
fn cli_tune_and_info() {
    let ctx = common::ctx();
    let (code, out, err) = vksplat(&["info"], &[]);
    assert_eq!(code, 0, "{err}");
    let plain = table(&out);
    let keys: Vec<&str> = ProfileOverride::keys().collect();
    assert_eq!(plain.iter().map(|(k, _)| k.as_str()).collect::<Vec<_>>(), keys, "{out}");
    let want = ctx.profile().overrides();
    assert_eq!(plain, want.iter().map(|o| (o.key.to_string(), o.value.to_string())).collect::<Vec<_>>());

    let (code, out, err) = vksplat(&["--tune", "blend_wg=16", "--tune=SORT_VARIANT=ballot", "info"], &[]);
    assert_eq!(code, 0, "{err}");
    let tuned = table(&out);
    let (code, out, err) = vksplat(&["info", "--tune", "blend_wg=16", "--tune", "sort_variant=ballot"], &[]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(table(&out), tuned, "--tune after the subcommand");
    // clap would keep only the subcommand's: refused instead of dropped.
    let (code, _, err) = vksplat(&["--tune", "blend_wg=16", "info", "--tune", "sort_variant=ballot"], &[]);
    assert!(code == 1 && err.contains("not both"), "{err}");
    let get = |t: &[(String, String)], k: &str| t.iter().find(|(key, _)| key == k).map(|(_, v)| v.clone());
    assert_eq!(get(&tuned, "blend_wg"), Some(ctx.info().workgroup_size(16).to_string()));
    assert_eq!(get(&tuned, "sort_variant").as_deref(), Some("ballot"));
    assert_eq!(get(&tuned, "blend_backward_wg"), get(&plain, "blend_backward_wg"));

    for (tune, needle) in [
        ("blend_wgg=16", "unknown key \"blend_wgg\"; keys: blend_wg, blend_backward_wg, alpha_bounds"),
        ("blend_wg=0", "8..=256"),
        ("blend_wg", "expected key=value"),
        ("sort_variant=fast", "ballot or serial"),
        ("alpha_bounds=2", "on/off"),
    ] {
        let (code, _, err) = vksplat(&["--tune", tune, "info"], &[]);
        assert_eq!(code, 1, "{tune}: {err}");
        assert!(err.contains("error:") && err.contains(needle) && !err.contains("panicked"), "{tune}: {err}");
    }
    let (code, _, err) = vksplat(&["--fence-timeout", "0", "info"], &[]);
    assert!(code == 1 && err.contains("--fence-timeout"), "{err}");

    // The variables the library used to read: no effect on the shapes.
    let old = [
        ("VKSPLAT_BLEND_WG", "16"),
        ("VKSPLAT_BLEND_BACKWARD_WG", "64"),
        ("VKSPLAT_ALPHA_BOUNDS", "0"),
        ("VKSPLAT_SORT_VARIANT", "ballot"),
        ("VKSPLAT_SCAN_VARIANT", "tiled"),
        ("VKSPLAT_SORT_ITEMS", "32"),
        ("VKSPLAT_SORT_SUBGROUPS", "2"),
        ("VKSPLAT_SCAN_WG", "64"),
        ("VKSPLAT_SCAN_ITEMS", "16"),
        ("VKSPLAT_SURFACE_PIXELS", "2"),
        ("VKSPLAT_TSDF_VOXELS", "2"),
        ("VKSPLAT_PROFILE_DISPATCHES", "1"),
    ];
    let (code, out, err) = vksplat(&["info"], &old);
    assert_eq!(code, 0, "{err}");
    assert_eq!(table(&out), plain, "former VKSPLAT_* variables changed the profile");
}
