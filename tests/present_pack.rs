//! The viewer's present pass (glsl/view/present_pack.comp) against the PNG writer's
//! quantisation (`kernels::quantise_u8`, what `io::save_png_rgb` applies), on random colours and
//! on every edge a rounding can fall on: k/255 and (k + ½)/255 and their f32 neighbours, 0, 1,
//! −0, negatives, values above 1, NaN and ±∞; sizes 0, 1, around the workgroup, odd; both byte
//! orders; texels poisoned first so unwritten ones show.

mod common;

use vksplat::kernels::{quantise_u8, PresentPack, TexelOrder};
use vksplat::vk::{Buffer, Recorder};

const POISON: u32 = 0xDEAD_BEEF;

fn host_pack(rgb: &[f32], order: TexelOrder) -> Vec<u32> {
    rgb.chunks_exact(3)
        .map(|c| {
            let [r, g, b] = [c[0], c[1], c[2]].map(|v| u32::from(quantise_u8(v)));
            let (first, third) = if order == TexelOrder::Bgra { (b, r) } else { (r, b) };
            first | (g << 8) | (third << 16) | (255 << 24)
        })
        .collect()
}

/// Values on and beside every rounding boundary of an 8-bit channel.
fn edge_values() -> Vec<f32> {
    let mut v = vec![0.0, -0.0, 1.0, -1e-30, -5.0, 1.0 + f32::EPSILON, 7.5, f32::NAN, f32::INFINITY, f32::NEG_INFINITY];
    for k in 0..=255u32 {
        for x in [k as f32 / 255.0, (k as f32 + 0.5) / 255.0] {
            v.extend([x, f32::from_bits(x.to_bits().saturating_sub(1)), f32::from_bits(x.to_bits() + 1)]);
        }
    }
    v
}

fn check(pack: &PresentPack, rgb: &[f32], order: TexelOrder, what: &str) {
    let ctx = common::ctx();
    let pixels = rgb.len() / 3;
    let rgb_buf = Buffer::from_slice(&ctx, "rgb", if rgb.is_empty() { &[0.0f32] } else { rgb }).unwrap();
    let texels = Buffer::from_slice(&ctx, "texels", &vec![POISON; pixels + 1]).unwrap();
    let mut rec = Recorder::new(&ctx).unwrap();
    pack.record(&mut rec, &rgb_buf, &texels, pixels as u32, order).unwrap();
    rec.submit_and_wait().unwrap();
    let got: Vec<u32> = texels.download(pixels + 1).unwrap();
    let want = host_pack(rgb, order);
    for i in 0..pixels {
        assert_eq!(
            got[i],
            want[i],
            "{what} {order:?}, {pixels} pixels: texel {i} of rgb {:?}: got {:#010x}, want {:#010x}",
            &rgb[3 * i..3 * i + 3],
            got[i],
            want[i]
        );
    }
    assert_eq!(got[pixels], POISON, "{what}: the texel past the end was written");
    common::assert_validation_clean(&ctx);
}

#[test]
fn packs_like_the_png_writer() {
    let ctx = common::ctx();
    let pack = PresentPack::new(&ctx).unwrap();
    let mut rng = common::Rng::for_test("present_pack");
    let mut g = common::Gen(&mut rng);
    let mut edges = edge_values();
    while !edges.len().is_multiple_of(3) {
        edges.push(0.5);
    }
    for order in [TexelOrder::Rgba, TexelOrder::Bgra] {
        check(&pack, &edges, order, "edge values");
        for pixels in [0usize, 1, 63, 64, 65, 1001, 100_003] {
            let rgb: Vec<f32> = (0..3 * pixels).map(|_| g.range(-0.25, 1.25)).collect();
            check(&pack, &rgb, order, "random");
        }
    }
}

#[test]
fn short_buffers_are_errors() {
    let ctx = common::ctx();
    let pack = PresentPack::new(&ctx).unwrap();
    let rgb = Buffer::with_len::<f32>(&ctx, "rgb", 3 * 10).unwrap();
    let texels = Buffer::with_len::<u32>(&ctx, "texels", 9).unwrap();
    let mut rec = Recorder::new(&ctx).unwrap();
    let e = pack.record(&mut rec, &rgb, &texels, 10, TexelOrder::Rgba).unwrap_err().to_string();
    assert!(e.contains("texels"), "{e}");
    let e = pack.record(&mut rec, &rgb, &texels, 11, TexelOrder::Rgba).unwrap_err().to_string();
    assert!(e.contains("colour"), "{e}");
    common::assert_validation_clean(&ctx);
}
