//! `PresentPack`: interleaved RGB floats → one 8-bit RGBA/BGRA texel per pixel
//! (glsl/view/present_pack.comp), quantised as the PNG writer does ([`quantise_u8`]), so a
//! window that shows these texels shows `vksplat render`'s PNG byte for byte. The viewer's last
//! pass before the copy into its swapchain image.

use std::sync::Arc;

use super::{check_capacity, groups_1d};
use crate::error::{Error, Result};
use crate::shaders::{self, spec};
use crate::vk::{Buffer, Context, Pass, Recorder};

const WANTED_WG: u32 = 64;

crate::bindings! {
    /// glsl/view/present_pack.comp.
    struct PresentPackBindings {
        rgb: "Rgb",
        texels: "Texels",
    }
}

/// Byte order of the packed texels (the swapchain format's).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TexelOrder {
    /// R8G8B8A8 formats: bytes r, g, b, 255.
    Rgba,
    /// B8G8R8A8 formats: bytes b, g, r, 255.
    Bgra,
}

/// The 8-bit value of a colour channel, as [`crate::io::save_png_rgb`] writes it:
/// round(clamp(c, 0, 1)·255), halves away from zero; NaN is 0.
pub fn quantise_u8(c: f32) -> u8 {
    (c.clamp(0.0, 1.0) * 255.0).round() as u8
}

pub struct PresentPack {
    pipeline: Pass<PresentPackBindings<'static>>,
    wg: u32,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Push {
    pixels: u32,
    bgra: u32,
}

impl PresentPack {
    pub fn new(ctx: &Arc<Context>) -> Result<Self> {
        let wg = ctx.info().workgroup_size(WANTED_WG);
        Ok(Self { pipeline: Pass::new(ctx, shaders::PRESENT_PACK, &[(spec::WORKGROUP, wg)])?, wg })
    }

    /// Records `texels[i] = pack(rgb[3i..3i+3])` for `i < pixels`.
    pub fn record<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        rgb: &'a Buffer,
        texels: &'a Buffer,
        pixels: u32,
        order: TexelOrder,
    ) -> Result<()> {
        let floats = pixels.checked_mul(3).ok_or_else(|| {
            Error::InvalidArgument(format!("present_pack: {pixels} pixels overflow the colour buffer's index"))
        })?;
        check_capacity("present_pack colour", rgb, floats)?;
        check_capacity("present_pack texels", texels, pixels)?;
        if pixels == 0 {
            return Ok(());
        }
        let groups = groups_1d(self.pipeline.context().info(), pixels.div_ceil(self.wg) as u64)?;
        let push = Push { pixels, bgra: u32::from(order == TexelOrder::Bgra) };
        rec.dispatch(&self.pipeline, &PresentPackBindings { rgb, texels }, bytemuck::bytes_of(&push), groups)
    }
}
