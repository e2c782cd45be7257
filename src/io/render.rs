//! Rendered frames as files: [`render_channels`] (the EXR channels of a
//! [`RenderOutputs`]), [`save_render`] (`.exr` with every channel, `.png` as 8-bit RGB) and
//! [`save_render_png`] (8-bit RGB or RGBA), all written atomically.

use std::path::Path;

use super::image::{save_exr, save_png_rgb, save_png_rgba, ChannelImage};
use crate::error::{Error, Result};
use crate::render::RenderOutputs;
use crate::scene::SplatKind;

/// The EXR channels of a frame: R, G, B, A (= 1 − T_final), Z (expected depth), Zmed (median
/// depth); for a 2DGS frame also N.x, N.y, N.z (rendered camera-frame normal) and distortion;
/// for a frame rendered with features `feat.0` … `feat.{C−1}`.
pub fn render_channels(out: &RenderOutputs) -> ChannelImage {
    let rgb = |c: usize| out.rgb.iter().skip(c).step_by(3).copied().collect::<Vec<f32>>();
    let mut image = ChannelImage {
        width: out.width,
        height: out.height,
        channels: vec![
            ("R".into(), rgb(0)),
            ("G".into(), rgb(1)),
            ("B".into(), rgb(2)),
            ("A".into(), out.alpha.clone()),
            ("Z".into(), out.depth.clone()),
            ("Zmed".into(), out.median_depth.clone()),
        ],
    };
    if out.kind == SplatKind::Surfel2d {
        for (c, name) in ["N.x", "N.y", "N.z"].into_iter().enumerate() {
            image.channels.push((name.into(), out.normal.iter().skip(c).step_by(3).copied().collect()));
        }
        image.channels.push(("distortion".into(), out.distortion.clone()));
    }
    let p = out.width as usize * out.height as usize;
    if out.feature_channels > 0 && out.features.len() == out.feature_channels as usize * p {
        for (c, plane) in out.features.chunks_exact(p).enumerate() {
            image.channels.push((format!("feat.{c}"), plane.to_vec()));
        }
    }
    image
}

/// Writes the frame atomically: `.exr` with every channel of [`render_channels`], `.png` as
/// 8-bit RGB (background composited).
pub fn save_render(path: impl AsRef<Path>, out: &RenderOutputs) -> Result<()> {
    let path = path.as_ref();
    let ext = path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    match ext.as_deref() {
        Some("exr") => save_exr(path, &render_channels(out)),
        Some("png") => save_png_rgb(path, out.width, out.height, &out.rgb),
        _ => Err(Error::InvalidArgument(format!(
            "{}: unknown image format (use .exr for all channels or .png for RGB)",
            path.display()
        ))),
    }
}

/// Writes the frame as an 8-bit PNG (atomically): RGB, or with `alpha` RGBA with A =
/// 1 − T_final. The colour is the rendered one (background composited, clamped to [0, 1],
/// no gamma); over the default black background that is premultiplied colour.
pub fn save_render_png(path: impl AsRef<Path>, out: &RenderOutputs, alpha: bool) -> Result<()> {
    if !alpha {
        return save_png_rgb(path, out.width, out.height, &out.rgb);
    }
    let rgba: Vec<f32> = out.rgb.chunks_exact(3).zip(&out.alpha).flat_map(|(c, &a)| [c[0], c[1], c[2], a]).collect();
    save_png_rgba(path, out.width, out.height, &rgba)
}
