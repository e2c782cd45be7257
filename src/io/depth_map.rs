//! Per-view depth priors on disk (`train --depth DIR`): `DIR/<image stem>.{png,npy,exr}`, the
//! first of those that exists.
//!
//! - `.png`: 16-bit grey (what Depth Anything / DPT scripts and Inria's `make_depth_scale.py`
//!   use), value `v / 65536` as Inria's loader reads it (an 8-bit or colour PNG is refused: it
//!   would quantise relative disparity to 256 levels);
//! - `.npy`: float32 or float64, shape `(H, W)` or `(1, H, W)`, C order;
//! - `.exr`: the channel `Z`, else `Y` (first layer).
//!
//! Every value must be finite (else an error naming the file and the pixel); a value ≤ 0 marks
//! a pixel without a prior (left out of the depth loss). [`DepthMap::resized`] brings a map to
//! the training resolution: bilinear with half-pixel centres (OpenCV's / PyTorch's
//! `align_corners=False`), a pixel whose four taps are not all valid becomes invalid (0). The
//! map's aspect ratio must match the view's within a pixel.

use std::path::{Path, PathBuf};

use super::npz::parse_npy;
use super::{format_err, io_err, load_exr, NpyData};
use crate::error::Result;

/// The extensions looked for, in order.
pub const DEPTH_EXTENSIONS: [&str; 3] = ["png", "npy", "exr"];

/// A row-major `height × width` map (`y·width + x`).
#[derive(Clone, Debug, PartialEq)]
pub struct DepthMap {
    pub width: u32,
    pub height: u32,
    pub data: Vec<f32>,
}

/// `dir/<stem of image>.{png,npy,exr}`: the first that exists, else `None`.
pub fn depth_map_path(dir: &Path, image: &Path) -> Option<PathBuf> {
    let stem = image.file_stem().unwrap_or(image.as_os_str());
    DEPTH_EXTENSIONS
        .iter()
        .map(|e| {
            let mut name = stem.to_os_string();
            name.push(".");
            name.push(e);
            dir.join(name)
        })
        .find(|p| p.is_file())
}

/// Reads a depth map (module docs), checking that every value is finite.
pub fn load_depth_map(path: &Path) -> Result<DepthMap> {
    let ext = path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    let map = match ext.as_deref() {
        Some("png") => load_png16(path)?,
        Some("npy") => load_npy(path)?,
        Some("exr") => {
            let img = load_exr(path)?;
            let data = img
                .channel("Z")
                .or_else(|| img.channel("Y"))
                .ok_or_else(|| format_err(path, "EXR depth map has neither a Z nor a Y channel"))?
                .to_vec();
            DepthMap { width: img.width, height: img.height, data }
        }
        _ => return Err(format_err(path, "depth map: not a .png, .npy or .exr file")),
    };
    if map.width == 0 || map.height == 0 {
        return Err(format_err(path, "depth map has no pixels"));
    }
    if let Some(i) = map.data.iter().position(|v| !v.is_finite()) {
        let w = map.width as usize;
        return Err(format_err(
            path,
            format!("depth map value {} at pixel (x {}, y {}) is not finite", map.data[i], i % w, i / w),
        ));
    }
    Ok(map)
}

fn load_png16(path: &Path) -> Result<DepthMap> {
    let img = image::open(path).map_err(|e| format_err(path, format!("not a readable PNG: {e}")))?;
    let image::DynamicImage::ImageLuma16(grey) = img else {
        return Err(format_err(
            path,
            format!("depth PNG is {:?}; a 16-bit grey PNG is expected (or give .npy / .exr)", img.color()),
        ));
    };
    let (width, height) = grey.dimensions();
    let data = grey.into_raw().into_iter().map(|v| f32::from(v) / 65536.0).collect();
    Ok(DepthMap { width, height, data })
}

fn load_npy(path: &Path) -> Result<DepthMap> {
    let bytes = std::fs::read(path).map_err(|e| io_err(path, e))?;
    let array = parse_npy(&bytes).map_err(|e| format_err(path, e))?;
    let (h, w) = match array.shape.as_slice() {
        &[h, w] | &[1, h, w] => (h, w),
        s => return Err(format_err(path, format!("depth map of shape {s:?}; (H, W) or (1, H, W) expected"))),
    };
    let data: Vec<f32> = match array.data {
        NpyData::F32(v) => v,
        NpyData::F64(v) => v.into_iter().map(|x| x as f32).collect(),
        _ => return Err(format_err(path, "depth map values are not float32 / float64")),
    };
    let size = |d: usize| u32::try_from(d).map_err(|_| format_err(path, format!("dimension {d} is too large")));
    Ok(DepthMap { width: size(w)?, height: size(h)?, data })
}

impl DepthMap {
    /// The map at `width × height` (module docs); `path` names it in the aspect-ratio error.
    /// A map already at that size is returned unchanged.
    pub fn resized(self, width: u32, height: u32, path: &Path) -> Result<DepthMap> {
        if (self.width, self.height) == (width, height) {
            return Ok(self);
        }
        let (sw, sh, dw, dh) = (f64::from(self.width), f64::from(self.height), f64::from(width), f64::from(height));
        if (sw * dh / sh - dw).abs() > 1.0 || (sh * dw / sw - dh).abs() > 1.0 {
            return Err(format_err(
                path,
                format!(
                    "depth map is {}x{}, the view is {width}x{height}: not the same aspect ratio (a map is used at the \
                     training resolution or resized to it)",
                    self.width, self.height
                ),
            ));
        }
        let (iw, ih) = (self.width as usize, self.height as usize);
        let at = |x: usize, y: usize| self.data[y * iw + x];
        let tap = |p: f64, n: usize| {
            let p = p.clamp(0.0, (n - 1) as f64);
            let i = (p.floor() as usize).min(n - 1);
            (i, (i + 1).min(n - 1), p - i as f64)
        };
        let mut data = Vec::with_capacity(width as usize * height as usize);
        for y in 0..height {
            let (y0, y1, fy) = tap((f64::from(y) + 0.5) * sh / dh - 0.5, ih);
            for x in 0..width {
                let (x0, x1, fx) = tap((f64::from(x) + 0.5) * sw / dw - 0.5, iw);
                let taps = [at(x0, y0), at(x1, y0), at(x0, y1), at(x1, y1)];
                let v = if taps.iter().all(|&t| t > 0.0) {
                    let top = f64::from(taps[0]) * (1.0 - fx) + f64::from(taps[1]) * fx;
                    let bottom = f64::from(taps[2]) * (1.0 - fx) + f64::from(taps[3]) * fx;
                    (top * (1.0 - fy) + bottom * fy) as f32
                } else {
                    0.0
                };
                data.push(v);
            }
        }
        Ok(DepthMap { width, height, data })
    }
}
