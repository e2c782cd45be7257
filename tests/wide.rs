//! Wide bindings (`vk::wide`): buffers over the device's storage-buffer range (128 MiB on
//! lavapipe) through buffer device addresses. The wide variants against the narrow ones bit for
//! bit on small inputs (`wide_always`), the over-range kernels against the narrow kernel or the
//! CPU, and a training step of a 720k-Gaussian SH-degree-3 scene (138 MB of SH coefficients,
//! with gradients and moments as large) against the same step of its visible part alone.

mod common;

use std::sync::Arc;

use glam::Vec3;
use vksplat::attributes::LearningRates;
use vksplat::attributes::{AttributeSpec, FEATURES};
use vksplat::camera::Camera;
use vksplat::kernels::{Adam, AdamStep, Gather};
use vksplat::render::{
    BackwardMode, BackwardOptions, FeatureGradients, FeatureInput, GpuGradients, GpuScene, PixelGradients,
    RenderOptions, Renderer,
};
use vksplat::scene::{GaussianScene, SplatKind};
use vksplat::train::{StepView, TrainStep};
use vksplat::vk::{Buffer, Context, ContextOptions, Recorder};

const POISON: u32 = 0x7FC0_DEAD;

fn ctx_with(tune: &[&str]) -> Arc<Context> {
    let mut opts = ContextOptions::from_env();
    opts.validation = true;
    opts.tune = tune.iter().map(|t| t.parse().unwrap()).collect();
    Context::with_options(&opts).unwrap()
}

fn has_addresses(ctx: &Context) -> bool {
    if !ctx.info().buffer_device_address {
        eprintln!("skipped: {} has no buffer device addresses", ctx.info().name);
        return false;
    }
    true
}

/// The passes that bind per-Gaussian rows of more than 8 bytes or intersection lists have wide
/// variants.
#[test]
fn the_large_row_passes_have_wide_variants() {
    use vksplat::shaders::*;
    for s in [
        PROJECT,
        PROJECT_2DGS,
        SH_COLOR,
        EMIT_INTERSECTIONS,
        RADIX_SCATTER,
        RADIX_SCATTER_SERIAL,
        TILE_RANGES,
        BLEND,
        BLEND_2DGS,
        BLEND_BACKWARD,
        BLEND_2DGS_BACKWARD_CAS,
        SH_BACKWARD,
        PROJECT_BACKWARD,
        BACKWARD_REDUCE,
        ADAM,
        GATHER_ROWS,
        DENSIFY_SPLIT,
        MCMC_NOISE,
    ] {
        assert!(s.wide.is_some(), "{} has no wide variant", s.name);
    }
    // Per-pixel passes need none.
    assert!(LOSS_SSIM.wide.is_none() && PRESENT_PACK.wide.is_none());
}

/// `n` Gaussians at SH degree 3 in front of a camera at the origin looking down +z.
fn visible_scene(rng: &mut common::Rng, n: usize) -> GaussianScene {
    common::front_scene(rng, n, 3)
}

struct Views {
    cameras: Vec<Camera>,
    targets: Vec<Vec<f32>>,
}

fn views(rng: &mut common::Rng, w: u32, h: u32) -> Views {
    let mut g = common::Gen(rng);
    let mut cameras = Vec::new();
    let mut targets = Vec::new();
    for k in 0..2 {
        let eye = Vec3::new(0.15 * k as f32 - 0.1, 0.05 * k as f32, 0.0);
        cameras.push(Camera::look_at(w, h, w as f32, w as f32, eye, Vec3::new(0.0, 0.0, 4.0), Vec3::NEG_Y));
        targets.push((0..3 * w * h).map(|_| g.range(0.2, 0.8)).collect());
    }
    Views { cameras, targets }
}

/// `steps` deterministic training steps over the views in turn: the scene after them, the total
/// losses, and the wide dispatches recorded.
fn train(ctx: &Arc<Context>, host: &GaussianScene, views: &Views, steps: u32) -> (GaussianScene, Vec<f32>, u64) {
    let (w, h) = (views.cameras[0].width, views.cameras[0].height);
    let scene = GpuScene::upload(ctx, host).unwrap();
    let m = GpuScene::zeros_like(ctx, &scene).unwrap();
    let v = GpuScene::zeros_like(ctx, &scene).unwrap();
    let targets: Vec<Buffer> = views.targets.iter().map(|t| Buffer::from_slice(ctx, "target", t).unwrap()).collect();
    let mut step = TrainStep::new(ctx, &scene, (w * h) as usize, true).unwrap();
    let lrs = LearningRates::new();
    let options = RenderOptions { background: [0.1, 0.2, 0.3], ..RenderOptions::default() };
    let before = ctx.submission_counters();
    let mut losses = Vec::new();
    for i in 0..steps {
        let k = i as usize % views.cameras.len();
        let view =
            StepView { camera: &views.cameras[k], target: &targets[k], mask: None, features: None, objects: None };
        losses.push(step.run(&scene, &m, &v, &view, &options, 0.2, &lrs, i + 1).unwrap().total);
    }
    let wide = (ctx.submission_counters() - before).wide_dispatches;
    common::assert_validation_clean(ctx);
    (scene.download().unwrap(), losses, wide)
}

#[test]
fn wide_variants_train_like_the_narrow_ones_bit_for_bit() {
    let narrow_ctx = ctx_with(&[]);
    let wide_ctx = ctx_with(&["wide_always=on"]);
    if !has_addresses(&wide_ctx) {
        return;
    }
    let mut rng = common::Rng::for_test("wide_bit_identical");
    let host = visible_scene(&mut rng, 257);
    let vs = views(&mut rng, 61, 43);
    let (narrow, narrow_losses, narrow_wide) = train(&narrow_ctx, &host, &vs, 4);
    let (wide, wide_losses, wide_dispatches) = train(&wide_ctx, &host, &vs, 4);
    assert_eq!(narrow_wide, 0, "nothing is over the range: no wide dispatch by default");
    // Per step: SH colour, SH backward, and Adam for each of the 5 attributes.
    assert!(wide_dispatches >= 4 * 7, "{wide_dispatches} wide dispatches in 4 steps");
    assert_eq!(narrow_losses, wide_losses);
    assert_eq!(narrow, wide, "parameters after 4 steps");
    assert_ne!(narrow, host, "the steps changed the scene");
}

/// Deterministic test data: `n` f32 in [-1, 1) from an index hash.
fn floats(n: usize, salt: u32) -> Vec<f32> {
    (0..n as u32)
        .map(|i| {
            let mut x = i.wrapping_mul(0x9E37_79B9) ^ salt.wrapping_mul(0x85EB_CA6B);
            x ^= x >> 15;
            x = x.wrapping_mul(0x2C1B_3C6D);
            x ^= x >> 12;
            (x >> 8) as f32 / (1u32 << 23) as f32 - 1.0
        })
        .collect()
}

/// Adam over 34M floats (136 MB per buffer, four buffers): its first and last million values
/// equal a narrow Adam over just those values (same row phase), bit for bit.
#[test]
fn adam_over_the_storage_range_matches_the_narrow_pass() {
    let ctx = common::ctx();
    if !has_addresses(&ctx) {
        return;
    }
    let range = u64::from(ctx.info().max_storage_buffer_range);
    let row = 48usize;
    let n = ((range / 4) as usize / row + 12_345) * row; // whole rows, past the range
    assert!(4 * n as u64 > range);
    let (p, g, m, v) =
        (floats(n, 1), floats(n, 2), floats(n, 3), floats(n, 4).iter().map(|x| x.abs()).collect::<Vec<f32>>());
    let step = AdamStep { head: Some((row as u32, 3, 0.0025)), ..AdamStep::new(0.001, 7) };
    let adam = Adam::new(&ctx).unwrap();
    let run = |p: &[f32], g: &[f32], m: &[f32], v: &[f32]| {
        let bufs: Vec<Buffer> = [p, g, m, v].iter().map(|d| Buffer::from_slice(&ctx, "adam", d).unwrap()).collect();
        let mut rec = Recorder::new(&ctx).unwrap();
        adam.record(&mut rec, &bufs[0], &bufs[1], &bufs[2], &bufs[3], p.len() as u32, step).unwrap();
        rec.submit_and_wait().unwrap();
        [0, 2, 3].map(|k| bufs[k].download::<f32>(p.len()).unwrap())
    };
    let before = ctx.submission_counters();
    let big = run(&p, &g, &m, &v);
    assert!((ctx.submission_counters() - before).wide_dispatches >= 1);
    let k = 1 << 20; // each window starts on a row, so the head rule sees the same row phase
    for start in [0usize, (n - k) / row * row] {
        let end = (start + k).min(n);
        let small = run(&p[start..end], &g[start..end], &m[start..end], &v[start..end]);
        for (which, (b, s)) in big.iter().zip(&small).enumerate() {
            assert!(b[start..end].iter().all(|x| x.is_finite()), "buffer {which} finite");
            assert_eq!(&b[start..end], &s[..], "buffer {which} at [{start}, {end})");
        }
    }
    common::assert_validation_clean(&ctx);
}

/// Row gathers from a 138 MB source into a 138 MB output: every word against the CPU, indices
/// past the source reading as zeros, the output poisoned first.
#[test]
fn row_gathers_over_the_storage_range_match_the_cpu() {
    let ctx = common::ctx();
    if !has_addresses(&ctx) {
        return;
    }
    let range = u64::from(ctx.info().max_storage_buffer_range);
    let row = 48u32;
    let src_rows = (range / 4 / u64::from(row)) as u32 + 20_001;
    let n = src_rows + 333;
    let words: Vec<u32> = floats((src_rows * row) as usize, 9).iter().map(|f| f.to_bits()).collect();
    let mut rng = common::Rng::for_test("wide_gather_rows");
    let indices: Vec<u32> =
        (0..n).map(|i| if i % 97 == 0 { src_rows + rng.below(50) } else { rng.below(src_rows) }).collect();
    let src = Buffer::from_slice(&ctx, "rows", &words).unwrap();
    let idx = Buffer::from_slice(&ctx, "indices", &indices).unwrap();
    let out = Buffer::with_len::<u32>(&ctx, "out rows", (n * row) as usize).unwrap();
    let gather = Gather::new(&ctx).unwrap();
    let mut rec = Recorder::new(&ctx).unwrap();
    rec.fill(&out, POISON, None).unwrap();
    gather.record_rows(&mut rec, &src, row, &idx, &out, n).unwrap();
    rec.submit_and_wait().unwrap();
    let got = out.download::<u32>((n * row) as usize).unwrap();
    for (i, &j) in indices.iter().enumerate() {
        let at = i * row as usize;
        if j < src_rows {
            let from = (j * row) as usize;
            assert_eq!(&got[at..at + row as usize], &words[from..from + row as usize], "row {i} (source {j})");
        } else {
            assert!(got[at..at + row as usize].iter().all(|w| *w == 0), "row {i}: index {j} past the source");
        }
    }
    common::assert_validation_clean(&ctx);
}

/// A scene whose SH coefficients are over the storage range trains: 720k Gaussians at SH degree
/// 3, all but the last 200 behind the camera. Two steps give the visible ones exactly what two
/// steps of those 200 alone give, and leave the hidden ones as they were.
#[test]
fn a_scene_over_the_storage_range_trains() {
    let ctx = common::ctx();
    if !has_addresses(&ctx) {
        return;
    }
    let mut rng = common::Rng::for_test("wide_scene_over_range");
    let visible = visible_scene(&mut rng, 200);
    let vs = views(&mut rng, 48, 36);
    let range = u64::from(ctx.info().max_storage_buffer_range);
    let hidden_n = (range / (48 * 4)) as usize + 20_000;
    let mut big = GaussianScene { sh_degree: 3, ..GaussianScene::default() };
    let mut g = common::Gen(&mut rng);
    for _ in 0..hidden_n {
        big.means.push([g.range(-2.0, 2.0), g.range(-2.0, 2.0), g.range(-6.0, -1.0)]);
        big.log_scales.push([-2.5; 3]);
        big.quats.push([1.0, 0.0, 0.0, 0.0]);
        big.opacity_logits.push(0.5);
    }
    big.sh = floats(hidden_n * 48, 5).iter().map(|x| 0.3 * x).collect();
    big.means.extend(&visible.means);
    big.log_scales.extend(&visible.log_scales);
    big.quats.extend(&visible.quats);
    big.opacity_logits.extend(&visible.opacity_logits);
    big.sh.extend(&visible.sh);
    assert!(4 * big.sh.len() as u64 > range, "the SH buffer is over the range");

    let (alone, alone_losses, _) = train(&ctx, &visible, &vs, 2);
    let (after, losses, wide) = train(&ctx, &big, &vs, 2);
    assert!(wide >= 2 * 3, "SH colour, SH backward and Adam of the SH went wide: {wide}");
    assert_eq!(losses, alone_losses, "the hidden Gaussians change nothing on screen");
    let tail = |s: &GaussianScene| {
        let h = s.len() - 200;
        (
            s.means[h..].to_vec(),
            s.log_scales[h..].to_vec(),
            s.quats[h..].to_vec(),
            s.opacity_logits[h..].to_vec(),
            s.sh[48 * h..].to_vec(),
        )
    };
    assert_eq!(tail(&after), tail(&alone), "the visible Gaussians after 2 steps");
    assert_ne!(tail(&after), tail(&visible), "and they moved");
    assert!(after.means[..hidden_n] == big.means[..hidden_n], "hidden means unchanged");
    assert!(after.sh[..48 * hidden_n] == big.sh[..48 * hidden_n], "hidden SH unchanged");
}

/// One frame and its backward with `r` (a renderer on `ctx`): the colour, alpha and depth
/// images, the parameter gradients and, with `channels` > 0, the feature gradients.
#[allow(clippy::too_many_arguments)]
fn frame_and_backward(
    ctx: &Arc<Context>,
    r: &mut Renderer,
    host: &GaussianScene,
    kind: SplatKind,
    cam: &Camera,
    mode: BackwardMode,
    channels: u32,
    seed: u64,
) -> (Vec<Vec<f32>>, GaussianScene, Vec<f32>) {
    let mut rng = common::Rng::from_seed(seed);
    let mut g = common::Gen(&mut rng);
    let pixels = (cam.width * cam.height) as usize;
    let gpu = GpuScene::upload_as(ctx, host, kind).unwrap();
    let options = RenderOptions { background: [0.2, 0.1, 0.3], poison: true, ..RenderOptions::default() };
    let rgb: Vec<f32> = (0..3 * pixels).map(|_| g.range(-1.0, 1.0)).collect();
    let rgb = Buffer::from_slice(ctx, "dL/drgb", &rgb).unwrap();
    let grads = GpuGradients::new(ctx, &gpu).unwrap();
    let opts = BackwardOptions { mode };
    let (images, features) = if channels == 0 {
        let out = r.render(&gpu, cam, &options).unwrap();
        r.backward(&gpu, &PixelGradients::rgb(&rgb), &grads, &opts).unwrap();
        (vec![out.rgb, out.alpha, out.depth], Vec::new())
    } else {
        let background: Vec<f32> = (0..channels).map(|_| g.range(-1.0, 1.0)).collect();
        let input = FeatureInput { background: &background, ..FeatureInput::of_scene(&gpu).unwrap() };
        let out = r.render_features(&gpu, cam, &options, &input).unwrap();
        let du: Vec<f32> = (0..channels as usize * pixels).map(|_| g.range(-1.0, 1.0)).collect();
        let du = Buffer::from_slice(ctx, "dL/dF", &du).unwrap();
        let out_grads = grads.attribute(FEATURES).unwrap();
        let fg = FeatureGradients { features: input.features, pixels: &du, out: out_grads };
        r.backward_with_features(&gpu, &PixelGradients::rgb(&rgb), &fg, &grads, &opts).unwrap();
        let host_grads = grads.download().unwrap();
        let f = host_grads.attribute(FEATURES).unwrap().to_vec();
        (vec![out.rgb, out.alpha, out.depth, out.features], f)
    };
    common::assert_validation_clean(ctx);
    (images, grads.download().unwrap(), features)
}

/// Bit-equal scenes, or a failure naming the first attribute and index that differ.
fn same_scene(a: &GaussianScene, b: &GaussianScene, what: &str) {
    let attrs = |s: &GaussianScene| {
        let mut v = vec![
            ("means", s.means.as_flattened().to_vec()),
            ("log_scales", s.log_scales.as_flattened().to_vec()),
            ("quats", s.quats.as_flattened().to_vec()),
            ("opacity_logits", s.opacity_logits.clone()),
            ("sh", s.sh.clone()),
        ];
        v.extend(s.extra.iter().map(|e| ("extra", e.values.clone())));
        v
    };
    for ((name, x), (_, y)) in attrs(a).iter().zip(attrs(b)) {
        assert_eq!(x.len(), y.len(), "{what}: {name} lengths");
        let diff: Vec<usize> = (0..x.len()).filter(|&i| x[i].to_bits() != y[i].to_bits()).collect();
        if let Some(&i) = diff.first() {
            panic!("{what}: {name} differs at {} of {} values, first [{i}]: {} vs {}", diff.len(), x.len(), x[i], y[i]);
        }
    }
    assert!(a == b, "{what}: scenes differ elsewhere");
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// The wide variants of the blends' backward against the narrow ones: deterministic (2DGS
/// colour, 3DGS and 2DGS feature passes, the reduce) bit for bit, the 3DGS colour pass with float
/// atomics to rounding (the 3DGS colour deterministic path is in the training test above). Not
/// run here: the CAS loop of devices without float atomics (the same body; only its record
/// writes differ) and the atomic feature and 2DGS passes, to keep the suite's time.
#[test]
fn wide_backward_variants_match_the_narrow_ones() {
    let narrow_ctx = ctx_with(&[]);
    let wide_ctx = ctx_with(&["wide_always=on"]);
    if !has_addresses(&wide_ctx) {
        return;
    }
    let mut rng = common::Rng::for_test("wide_backward");
    let mut host = visible_scene(&mut rng, 150);
    let features: Vec<f32> = (0..150 * 5).map(|_| common::Gen(&mut rng).range(-1.0, 1.0)).collect();
    host.add_attribute(AttributeSpec::features(5), features).unwrap();
    let cam = Camera::look_at(53, 41, 50.0, 50.0, Vec3::ZERO, Vec3::new(0.0, 0.0, 4.0), Vec3::NEG_Y);
    let mut narrow_r = Renderer::new(&narrow_ctx).unwrap();
    let mut wide_r = Renderer::new(&wide_ctx).unwrap();
    for (kind, channels) in [(SplatKind::Surfel2d, 0), (SplatKind::Gaussian3d, 5), (SplatKind::Surfel2d, 5)] {
        let seed = rng.next_u64();
        let mut run = |wide: bool| {
            let (ctx, r) = if wide { (&wide_ctx, &mut wide_r) } else { (&narrow_ctx, &mut narrow_r) };
            frame_and_backward(ctx, r, &host, kind, &cam, BackwardMode::Deterministic, channels, seed)
        };
        let before = wide_ctx.submission_counters();
        let (img_w, grads_w, feat_w) = run(true);
        assert!((wide_ctx.submission_counters() - before).wide_dispatches > 0);
        let (img_n, grads_n, feat_n) = run(false);
        for (k, (a, b)) in img_w.iter().zip(&img_n).enumerate() {
            assert_eq!(bits(a), bits(b), "{kind:?} C={channels}: image {k}");
        }
        same_scene(&grads_w, &grads_n, &format!("{kind:?} C={channels}: deterministic gradients"));
        assert_eq!(bits(&feat_w), bits(&feat_n), "{kind:?} C={channels}: feature gradients");
        assert!(grads_n.means.iter().flatten().any(|x| *x != 0.0), "some gradient");
    }
    if narrow_ctx.info().float32_atomic_add {
        // Float atomics add in any order: the same sums to rounding.
        let kind = SplatKind::Gaussian3d;
        let seed = rng.next_u64();
        let (_, a, _) =
            frame_and_backward(&wide_ctx, &mut wide_r, &host, kind, &cam, BackwardMode::FloatAtomic, 0, seed);
        let (_, b, _) =
            frame_and_backward(&narrow_ctx, &mut narrow_r, &host, kind, &cam, BackwardMode::FloatAtomic, 0, seed);
        let close = |x: &[f32], y: &[f32], what: &str| {
            let scale = y.iter().fold(1e-6f32, |m, v| m.max(v.abs()));
            for (i, (p, q)) in x.iter().zip(y).enumerate() {
                assert!((p - q).abs() <= 1e-4 * scale, "float atomics {what}[{i}]: {p} vs {q}");
            }
        };
        close(a.means.as_flattened(), b.means.as_flattened(), "means");
        close(&a.opacity_logits, &b.opacity_logits, "opacity");
        close(&a.sh, &b.sh, "sh");
    }
}

/// A frame whose intersection lists are over the storage range: 8,300 opaque Gaussians that
/// each cover all 4,096 tiles of a 1024×1024 image (34 M intersections, 136 MB per list). Each
/// pixel is saturated by the front few, so the image equals that of the front 64 alone.
#[test]
fn a_frame_with_intersection_lists_over_the_storage_range_renders() {
    let ctx = common::ctx();
    if !has_addresses(&ctx) {
        return;
    }
    let (w, h) = (1024u32, 1024u32);
    let range = u64::from(ctx.info().max_storage_buffer_range);
    let tiles = u64::from(w.div_ceil(16) * h.div_ceil(16));
    let n = (range / 4 / tiles) as usize + 100;
    let mut rng = common::Rng::for_test("wide_isect_over_range");
    let mut g = common::Gen(&mut rng);
    let mut s = GaussianScene { sh_degree: 0, ..GaussianScene::default() };
    for i in 0..n {
        // Distinct depths, front to back in index order.
        s.means.push([g.range(-0.05, 0.05), g.range(-0.05, 0.05), 2.0 + 0.001 * i as f32]);
        s.log_scales.push([3.0, 3.0, 3.0]);
        s.quats.push([1.0, 0.0, 0.0, 0.0]);
        s.opacity_logits.push(8.0);
        s.sh.extend([0; 3].map(|_| g.range(-1.0, 1.0)));
    }
    let front: GaussianScene = GaussianScene {
        means: s.means[..64].to_vec(),
        log_scales: s.log_scales[..64].to_vec(),
        quats: s.quats[..64].to_vec(),
        opacity_logits: s.opacity_logits[..64].to_vec(),
        sh: s.sh[..3 * 64].to_vec(),
        ..GaussianScene::default()
    };
    let cam = Camera::look_at(w, h, 400.0, 400.0, Vec3::ZERO, Vec3::new(0.0, 0.0, 4.0), Vec3::NEG_Y);
    let options = RenderOptions { background: [0.3, 0.2, 0.1], poison: true, ..RenderOptions::default() };
    let mut r = Renderer::new(&ctx).unwrap();
    let before = ctx.submission_counters();
    let all = r.render(&GpuScene::upload(&ctx, &s).unwrap(), &cam, &options).unwrap();
    assert!((ctx.submission_counters() - before).wide_dispatches > 0, "the lists went through addresses");
    let alone = r.render(&GpuScene::upload(&ctx, &front).unwrap(), &cam, &options).unwrap();
    assert!(all.n_contrib.iter().all(|c| (1..64).contains(c)), "every pixel saturated by the front Gaussians");
    assert!(all.rgb.iter().all(|x| x.is_finite()));
    assert_eq!(bits(&all.rgb), bits(&alone.rgb), "colour");
    assert_eq!(bits(&all.alpha), bits(&alone.alpha), "alpha");
    assert_eq!(bits(&all.depth), bits(&alone.depth), "depth");
    assert_eq!(all.n_contrib, alone.n_contrib, "contributors");
    common::assert_validation_clean(&ctx);
}

/// 2^32 or more intersections (132,600 Gaussians covering all 32,400 tiles of a 4K frame) do
/// not fit the u32 count: an error, both when the frame is counted first and when it is
/// rendered in one submission with a capacity (which overflows, then counts).
#[test]
fn a_frame_of_2_32_intersections_is_an_error() {
    let ctx = common::ctx();
    let (w, h) = (3840u32, 2160u32);
    let tiles = w.div_ceil(16) * h.div_ceil(16);
    let n = ((1u64 << 32) / u64::from(tiles) + 40) as usize;
    let mut s = GaussianScene { sh_degree: 0, ..GaussianScene::default() };
    for i in 0..n {
        s.means.push([0.0, 0.0, 2.0 + 1e-5 * i as f32]);
        s.log_scales.push([3.0; 3]);
        s.quats.push([1.0, 0.0, 0.0, 0.0]);
        s.opacity_logits.push(5.0);
        s.sh.extend([0.3, -0.2, 0.1]);
    }
    let cam = Camera::look_at(w, h, 900.0, 900.0, Vec3::ZERO, Vec3::new(0.0, 0.0, 4.0), Vec3::NEG_Y);
    let gpu = GpuScene::upload(&ctx, &s).unwrap();
    let mut r = Renderer::new(&ctx).unwrap();
    for capacity in [None, Some(1 << 20)] {
        r.set_next_capacity(capacity);
        let err = r.render(&gpu, &cam, &RenderOptions::default()).unwrap_err().to_string();
        assert!(err.contains("2^32 or more"), "capacity {capacity:?}: {err}");
    }
    // The same renderer still renders a frame that fits.
    let small = Camera { width: 64, height: 48, ..cam };
    let out = r.render(&gpu, &small, &RenderOptions::default()).unwrap();
    assert!(out.rgb.iter().all(|x| x.is_finite()) && out.num_intersections == 12 * n as u32);
    common::assert_validation_clean(&ctx);
}

/// With buffer device addresses left off (`ContextOptions::buffer_device_address = false`, as on
/// a device without them), a scene whose SH rows are over the storage range is refused at upload
/// with an error that names the buffer, and nothing is created wide.
#[test]
fn without_addresses_a_scene_over_the_range_is_refused() {
    let mut opts = ContextOptions::from_env();
    opts.validation = true;
    opts.buffer_device_address = false;
    let ctx = Context::with_options(&opts).unwrap();
    assert!(!ctx.info().buffer_device_address);
    let range = u64::from(ctx.info().max_storage_buffer_range);
    let n = (range / (48 * 4)) as usize + 1;
    let scene = GaussianScene {
        sh_degree: 3,
        means: vec![[0.0, 0.0, -3.0]; n],
        log_scales: vec![[-2.5; 3]; n],
        quats: vec![[1.0, 0.0, 0.0, 0.0]; n],
        opacity_logits: vec![0.5; n],
        sh: vec![0.0; 48 * n],
        ..GaussianScene::default()
    };
    let err = match GpuScene::upload(&ctx, &scene) {
        Ok(_) => panic!("a {n}-Gaussian SH 3 scene uploaded without buffer device addresses"),
        Err(e) => e.to_string(),
    };
    assert!(err.contains("storage-buffer range"), "{err}");
    common::assert_validation_clean(&ctx);
}
