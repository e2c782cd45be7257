//! Image pixels: `image_size` reads a PNG's or JPEG's size from its header (without decoding),
//! `load_image` decodes a view's image, composites RGBA over a background and downscales it to
//! the view's camera size with an exact area (box) filter.
//!
//! Values are the stored ones scaled to 0..1 (8-bit / 255, 16-bit / 65535): sRGB-encoded, not
//! linearised, as the 3DGS trainer uses them. Compositing happens at full resolution and
//! before the resize (as 3DGS does), with straight (non-premultiplied) alpha:
//! rgb = c·a + background·(1 − a). EXIF orientation is not applied (COLMAP does not either).

use std::io::{Cursor, Read, Seek, SeekFrom};
use std::path::Path;

use super::DatasetView;
use crate::error::Result;
use crate::io::{format_err, io_err};

/// A decoded image at its view's camera size.
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    pub width: u32,
    pub height: u32,
    /// `width * height * 3` values in 0..1, row-major from the top-left, RGB interleaved.
    pub rgb: Vec<f32>,
    /// `width * height` coverage values in 0..1 (resized like `rgb`) if the file has alpha.
    pub alpha: Option<Vec<f32>>,
}

fn png_size(head: &[u8]) -> Option<(u32, u32)> {
    if head.len() < 24 || &head[..8] != b"\x89PNG\r\n\x1a\n" || &head[12..16] != b"IHDR" {
        return None;
    }
    let be = |o: usize| u32::from_be_bytes([head[o], head[o + 1], head[o + 2], head[o + 3]]);
    Some((be(16), be(20)))
}

/// Walks the JPEG marker segments up to the first SOFn. None if the stream looks different.
fn jpeg_size(r: &mut (impl Read + Seek)) -> std::io::Result<Option<(u32, u32)>> {
    let mut b2 = [0u8; 2];
    r.read_exact(&mut b2)?;
    if b2 != [0xFF, 0xD8] {
        return Ok(None);
    }
    let mut byte = [0u8; 1];
    for _ in 0..10_000 {
        r.read_exact(&mut byte)?;
        if byte[0] != 0xFF {
            return Ok(None);
        }
        let mut marker = 0xFF;
        while marker == 0xFF {
            r.read_exact(&mut byte)?;
            marker = byte[0];
        }
        match marker {
            0x01 | 0xD0..=0xD8 => continue,
            0xD9 | 0xDA => return Ok(None),
            _ => {}
        }
        r.read_exact(&mut b2)?;
        let len = u16::from_be_bytes(b2) as i64;
        if len < 2 {
            return Ok(None);
        }
        let sof = matches!(marker, 0xC0..=0xCF) && !matches!(marker, 0xC4 | 0xC8 | 0xCC);
        if sof {
            let mut s = [0u8; 5];
            r.read_exact(&mut s)?;
            let h = u16::from_be_bytes([s[1], s[2]]) as u32;
            let w = u16::from_be_bytes([s[3], s[4]]) as u32;
            return Ok(Some((w, h)));
        }
        r.seek(SeekFrom::Current(len - 2))?;
    }
    Ok(None)
}

/// Width and height of an image file, from its header. PNG and JPEG headers are read
/// directly; anything else goes through the `image` crate (which names the problem).
pub fn image_size(path: impl AsRef<Path>) -> Result<(u32, u32)> {
    let path = path.as_ref();
    let bytes = read_complete(path)?;
    let quick = if let Some(s) = png_size(&bytes) {
        Some(s)
    } else if bytes.starts_with(&[0xFF, 0xD8]) {
        jpeg_size(&mut Cursor::new(&bytes)).ok().flatten()
    } else {
        None
    };
    let (w, h) = match quick {
        Some(s) => s,
        None => image::ImageReader::new(Cursor::new(&bytes))
            .with_guessed_format()
            .map_err(|e| io_err(path, e))?
            .into_dimensions()
            .map_err(|e| format_err(path, format!("cannot read the image header: {e}")))?,
    };
    if w == 0 || h == 0 {
        return Err(format_err(path, format!("image header says {w}x{h} pixels")));
    }
    Ok((w, h))
}

/// The bytes of the image file at `path`, checked to be complete ([`check_complete`]). Read
/// whole (no seeking), so pipes and FIFOs work too.
fn read_complete(path: &Path) -> Result<Vec<u8>> {
    let bytes = std::fs::read(path).map_err(|e| io_err(path, e))?;
    check_complete(&bytes).map_err(|reason| format_err(path, reason))?;
    Ok(bytes)
}

/// Whether a PNG or JPEG file's bytes are complete: a PNG's chunks up to `IEND`, a JPEG's
/// segments and entropy-coded scans up to the end-of-image marker (decoders fill a truncated
/// JPEG with grey without an error, so a cut-off download would train as ground truth). Other
/// formats are left to their decoder.
pub fn check_complete(bytes: &[u8]) -> std::result::Result<(), String> {
    let len = bytes.len();
    if bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
        let mut i = 8usize;
        loop {
            if i + 8 > len {
                return Err(format!("truncated PNG: the file ends at byte {len}, before its IEND chunk"));
            }
            let n = u32::from_be_bytes([bytes[i], bytes[i + 1], bytes[i + 2], bytes[i + 3]]) as usize;
            let kind = String::from_utf8_lossy(&bytes[i + 4..i + 8]).into_owned();
            let end = i.saturating_add(12).saturating_add(n);
            if end > len {
                return Err(format!(
                    "truncated PNG: the file ends at byte {len}, inside its {kind} chunk (bytes {i}..{end})"
                ));
            }
            if kind == "IEND" {
                return Ok(());
            }
            i = end;
        }
    }
    if !bytes.starts_with(&[0xFF, 0xD8]) {
        return Ok(());
    }
    let cut = |where_: &str| {
        format!("truncated JPEG: the file ends at byte {len}, {where_}, without its end-of-image marker")
    };
    let mut i = 2usize;
    loop {
        if i >= len {
            return Err(cut("between segments"));
        }
        if bytes[i] != 0xFF {
            return Err(format!("corrupt JPEG: no segment marker at byte {i}"));
        }
        while i < len && bytes[i] == 0xFF {
            i += 1;
        }
        if i >= len {
            return Err(cut("in a marker"));
        }
        let marker = bytes[i];
        i += 1;
        match marker {
            0xD9 => return Ok(()),
            0x01 | 0xD0..=0xD7 => continue,
            _ => {}
        }
        if i + 2 > len {
            return Err(cut("in a segment header"));
        }
        let seg = u16::from_be_bytes([bytes[i], bytes[i + 1]]) as usize;
        if seg < 2 {
            return Err(format!("corrupt JPEG: segment of length {seg} at byte {i}"));
        }
        i += seg;
        if i > len {
            return Err(cut(&format!("inside a segment (marker {marker:02X}) that needs {i} bytes")));
        }
        if marker == 0xDA {
            // Entropy-coded data up to the next marker that is neither stuffing (FF 00), a
            // restart marker (FF D0..D7) nor fill (FF FF).
            loop {
                let Some(k) = bytes[i..].iter().position(|&b| b == 0xFF) else {
                    return Err(cut("inside the image data"));
                };
                i += k;
                match bytes.get(i + 1) {
                    None => return Err(cut("inside the image data")),
                    Some(0x00) | Some(0xD0..=0xD7) => i += 2,
                    Some(0xFF) => i += 1,
                    Some(_) => break,
                }
            }
        }
    }
}

/// Decodes `view`'s image, composites alpha over `background` and resizes it to the view's
/// camera size (area filter). Errors name the file: unreadable, undecodable, or not the size
/// it had when the dataset was loaded.
pub fn load_image(view: &DatasetView, background: [f32; 3]) -> Result<Image> {
    let path = &view.image_path;
    let img = image::ImageReader::new(Cursor::new(read_complete(path)?))
        .with_guessed_format()
        .map_err(|e| io_err(path, e))?
        .decode()
        .map_err(|e| format_err(path, format!("cannot decode the image: {e}")))?;
    let (w, h) = (img.width(), img.height());
    if [w, h] != view.image_size {
        return Err(format_err(
            path,
            format!(
                "image is {w}x{h} now, but was {}x{} when the dataset was loaded",
                view.image_size[0], view.image_size[1]
            ),
        ));
    }
    // 8-bit images are expanded from 8-bit buffers (a full-size f32 RGBA copy of a large
    // photo would be 16 bytes a pixel); deeper ones through f32.
    let color = img.color();
    let eight_bit = color.bytes_per_pixel() == color.channel_count();
    let (rgb, alpha) = match (color.has_alpha(), eight_bit) {
        (true, true) => composite(img.into_rgba8().as_raw(), 255.0, background),
        (true, false) => composite(img.into_rgba32f().as_raw(), 1.0, background),
        (false, true) => (img.into_rgb8().as_raw().iter().map(|&v| v as f32 / 255.0).collect(), None),
        (false, false) => (img.into_rgb32f().into_raw(), None),
    };
    let (tw, th) = (view.camera.width, view.camera.height);
    if (tw, th) == (w, h) {
        return Ok(Image { width: w, height: h, rgb, alpha });
    }
    let rgb = resize_area(&rgb, w, h, 3, tw, th);
    let alpha = alpha.map(|a| resize_area(&a, w, h, 1, tw, th));
    Ok(Image { width: tw, height: th, rgb, alpha })
}

/// Straight-alpha RGBA (values / `max`) over `background`: (rgb, alpha).
fn composite<T: Copy + Into<f32>>(rgba: &[T], max: f32, background: [f32; 3]) -> (Vec<f32>, Option<Vec<f32>>) {
    let mut rgb = Vec::with_capacity(rgba.len() / 4 * 3);
    let mut alpha = Vec::with_capacity(rgba.len() / 4);
    for px in rgba.chunks_exact(4) {
        let a = (px[3].into() / max).clamp(0.0, 1.0);
        for c in 0..3 {
            rgb.push(px[c].into() / max * a + background[c] * (1.0 - a));
        }
        alpha.push(a);
    }
    (rgb, Some(alpha))
}

/// For each of `dst` output samples: the first source index and the weights of the source
/// samples its interval [i·s, (i+1)·s), s = src/dst, overlaps (summing to 1).
fn area_weights(src: u32, dst: u32) -> Vec<(usize, Vec<f32>)> {
    let scale = src as f64 / dst as f64;
    (0..dst)
        .map(|i| {
            let x0 = i as f64 * scale;
            let x1 = (i + 1) as f64 * scale;
            let k0 = x0.floor() as usize;
            let k1 = (x1.ceil() as usize).min(src as usize).max(k0 + 1);
            let ws = (k0..k1)
                .map(|k| {
                    let lo = x0.max(k as f64);
                    let hi = x1.min(k as f64 + 1.0);
                    ((hi - lo).max(0.0) / scale) as f32
                })
                .collect();
            (k0, ws)
        })
        .collect()
}

/// Area-averaging resize of a `w`×`h` image with `c` interleaved channels to `tw`×`th`
/// (separable: rows, then columns). Exact box averaging for integer factors.
pub(crate) fn resize_area(src: &[f32], w: u32, h: u32, c: usize, tw: u32, th: u32) -> Vec<f32> {
    let (w, h, tw, th) = (w as usize, h as usize, tw as usize, th as usize);
    let wx = area_weights(w as u32, tw as u32);
    let mut tmp = vec![0.0f32; h * tw * c];
    for y in 0..h {
        let row = &src[y * w * c..(y + 1) * w * c];
        let out = &mut tmp[y * tw * c..(y + 1) * tw * c];
        for (i, (k0, ws)) in wx.iter().enumerate() {
            for ch in 0..c {
                out[i * c + ch] = ws.iter().enumerate().map(|(j, wt)| wt * row[(k0 + j) * c + ch]).sum();
            }
        }
    }
    let wy = area_weights(h as u32, th as u32);
    let mut out = vec![0.0f32; th * tw * c];
    let stride = tw * c;
    for (i, (k0, ws)) in wy.iter().enumerate() {
        let orow = &mut out[i * stride..(i + 1) * stride];
        for (j, wt) in ws.iter().enumerate() {
            let irow = &tmp[(k0 + j) * stride..(k0 + j + 1) * stride];
            for (o, v) in orow.iter_mut().zip(irow) {
                *o += wt * v;
            }
        }
    }
    out
}

/// The training mask of `view` at its camera size (`true` = the pixel counts in the loss), or
/// `None` when neither a mask file (`DatasetView::mask_path`) nor `alpha_mask` applies.
/// `image` is the view's [`load_image`] result (its alpha, when `alpha_mask`). A mask file's
/// pixel is kept where any colour channel is nonzero, an alpha mask's where alpha is nonzero;
/// when downscaled, a pixel is kept where the area average of its source pixels' keep values
/// (1 / 0) or alphas is nonzero. With both, kept where both keep. Errors: an unreadable mask,
/// one whose size changed, `alpha_mask` on an image without alpha, a mask keeping no pixel.
pub fn load_mask(view: &DatasetView, image: &Image, alpha_mask: bool) -> Result<Option<Vec<bool>>> {
    let (tw, th) = (view.camera.width, view.camera.height);
    let mut keep: Option<Vec<bool>> = None;
    if let Some(path) = &view.mask_path {
        let img = image::ImageReader::new(Cursor::new(read_complete(path)?))
            .with_guessed_format()
            .map_err(|e| io_err(path, e))?
            .decode()
            .map_err(|e| format_err(path, format!("cannot decode the mask: {e}")))?;
        let (w, h) = (img.width(), img.height());
        if [w, h] != view.image_size {
            return Err(format_err(
                path,
                format!("mask is {w}x{h} but its image is {}x{}", view.image_size[0], view.image_size[1]),
            ));
        }
        let values: Vec<f32> = img
            .into_rgb32f()
            .as_raw()
            .chunks_exact(3)
            .map(|p| if p.iter().any(|&v| v != 0.0) { 1.0 } else { 0.0 })
            .collect();
        let values = if (tw, th) == (w, h) { values } else { resize_area(&values, w, h, 1, tw, th) };
        keep = Some(values.iter().map(|&v| v != 0.0).collect());
    }
    if alpha_mask {
        let Some(alpha) = &image.alpha else {
            return Err(format_err(&view.image_path, "--alpha-mask: the image has no alpha channel"));
        };
        let from_alpha = alpha.iter().map(|&a| a != 0.0);
        keep = Some(match keep {
            Some(k) => k.iter().zip(from_alpha).map(|(&a, b)| a && b).collect(),
            None => from_alpha.collect(),
        });
    }
    if let Some(k) = &keep {
        if !k.iter().any(|&v| v) {
            let path = view.mask_path.as_ref().filter(|_| !alpha_mask).unwrap_or(&view.image_path);
            return Err(format_err(
                path,
                format!("the mask keeps no pixel of {} at {tw}x{th}: nothing would be trained on", view.name),
            ));
        }
    }
    Ok(keep)
}
