//! Images on disk: OpenEXR with any number of named f32 channels (renders with their depth
//! channels, goldens) and 8-bit sRGB-as-is PNG for quick looks. Both are written atomically
//! (encoded in memory, then `<path>.tmp-<pid>` + fsync + rename).

use std::io::{Cursor, Write};
use std::path::Path;

use exr::prelude::*;

use super::{format_err, io_err, write_atomic};
use crate::error::{Error, Result};

/// An image of named f32 channels, row-major (`index = y · width + x`).
#[derive(Clone, Debug, PartialEq)]
pub struct ChannelImage {
    pub width: u32,
    pub height: u32,
    /// `(name, width · height values)`, in the order given when saving; alphabetical (the
    /// EXR order) after loading.
    pub channels: Vec<(String, Vec<f32>)>,
}

impl ChannelImage {
    /// The values of channel `name`.
    pub fn channel(&self, name: &str) -> Option<&[f32]> {
        self.channels.iter().find(|(n, _)| n == name).map(|(_, v)| v.as_slice())
    }
}

/// Writes `image` as a single-layer OpenEXR file of f32 channels (lossless ZIP compression).
pub fn save_exr(path: impl AsRef<Path>, image: &ChannelImage) -> Result<()> {
    let path = path.as_ref();
    let pixels = image.width as usize * image.height as usize;
    if pixels == 0 || image.channels.is_empty() {
        return Err(Error::InvalidArgument(format!(
            "save_exr {}: an EXR needs at least one pixel and one channel ({}x{}, {} channels)",
            path.display(),
            image.width,
            image.height,
            image.channels.len()
        )));
    }
    let mut list = SmallVec::<[AnyChannel<FlatSamples>; 4]>::new();
    for (name, values) in &image.channels {
        if values.len() != pixels {
            return Err(Error::InvalidArgument(format!(
                "save_exr {}: channel {name:?} has {} values for {pixels} pixels",
                path.display(),
                values.len()
            )));
        }
        list.push(AnyChannel::new(name.as_str(), FlatSamples::F32(values.clone())));
    }
    let layer = Layer::new(
        (image.width as usize, image.height as usize),
        LayerAttributes::named("vksplat"),
        Encoding::SMALL_LOSSLESS,
        AnyChannels::sort(list),
    );
    let mut bytes = Cursor::new(Vec::new());
    Image::from_layer(layer)
        .write()
        .to_buffered(&mut bytes)
        .map_err(|e| Error::InvalidArgument(format!("save_exr {}: encoding failed: {e}", path.display())))?;
    let bytes = bytes.into_inner();
    write_atomic(path, |w| w.write_all(&bytes))
}

/// Reads the first layer of an OpenEXR file, every channel converted to f32.
pub fn load_exr(path: impl AsRef<Path>) -> Result<ChannelImage> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|e| io_err(path, e))?;
    let image = read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .first_valid_layer()
        .all_attributes()
        .from_buffered(Cursor::new(bytes))
        .map_err(|e| format_err(path, format!("not a readable EXR: {e}")))?;
    let layer = image.layer_data;
    let (width, height) = (layer.size.width(), layer.size.height());
    let channels =
        layer.channel_data.list.iter().map(|c| (c.name.to_string(), c.sample_data.values_as_f32().collect())).collect();
    Ok(ChannelImage { width: width as u32, height: height as u32, channels })
}

/// Writes interleaved RGB floats as an 8-bit RGB PNG: each value clamped to [0, 1], scaled by
/// 255 and rounded (no transfer curve: 3DGS colours are already display values).
pub fn save_png_rgb(path: impl AsRef<Path>, width: u32, height: u32, rgb: &[f32]) -> Result<()> {
    save_png(path.as_ref(), width, height, rgb, 3)
}

/// Writes interleaved RGBA floats as an 8-bit RGBA PNG, quantised like [`save_png_rgb`]
/// (the colour is stored as given: no (un)premultiplication).
pub fn save_png_rgba(path: impl AsRef<Path>, width: u32, height: u32, rgba: &[f32]) -> Result<()> {
    save_png(path.as_ref(), width, height, rgba, 4)
}

fn save_png(path: &Path, width: u32, height: u32, values: &[f32], channels: usize) -> Result<()> {
    let n = channels * width as usize * height as usize;
    if values.len() != n || n == 0 {
        return Err(Error::InvalidArgument(format!(
            "save_png {}: {} values for a {width}x{height} image of {channels} channels",
            path.display(),
            values.len()
        )));
    }
    let bytes: Vec<u8> = values.iter().map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8).collect();
    let color = if channels == 4 { image::ExtendedColorType::Rgba8 } else { image::ExtendedColorType::Rgb8 };
    let mut png = Vec::new();
    image::ImageEncoder::write_image(image::codecs::png::PngEncoder::new(&mut png), &bytes, width, height, color)
        .map_err(|e| Error::InvalidArgument(format!("save_png {}: encoding failed: {e}", path.display())))?;
    write_atomic(path, |w| w.write_all(&png))
}
