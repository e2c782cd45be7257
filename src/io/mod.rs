//! File formats on the host: the Inria 3DGS PLY (`ply`), the antimatter15 `.splat` (`splat_format`) and
//! Niantic's SPZ (`spz`), chosen by extension in `scene_file`, the original trainer's
//! `cameras.json` (`cameras_json`), EXR/PNG images (`image`), NumPy `.npz` (`npz`, and gsplat's test scene), feature maps as `.npy` and their PCA pictures (`npy`), triangle-mesh PLY (`mesh_ply`), rendered frames (`render`: `save_render`), plus the atomic-write helper
//! every saver uses.

pub mod cameras_json;
pub mod depth_map;
pub mod guard;
pub mod image;
pub mod mesh_ply;
pub mod npy;
pub mod npz;
pub mod ply;
pub mod render;
pub mod scene_file;
pub mod splat_format;
pub mod spz;

pub use cameras_json::{load_cameras_json, save_cameras_json, NamedCamera};
pub use depth_map::{depth_map_path, load_depth_map, DepthMap};
pub use image::{load_exr, save_exr, save_png_rgb, save_png_rgba, ChannelImage};
pub use mesh_ply::{load_mesh_ply, save_mesh_ply};
pub use npy::{
    feature_npy_path, feature_pca, feature_pca_rgb, load_feature_npy, npy_f32_bytes, read_feature_npy_info,
    save_feature_npy, save_feature_pca_png, save_npy_f32, save_npy_i32, FeatureMap, FeatureNpyInfo, FeaturePca,
};
pub use npz::{
    gsplat_test_scene, load_npz, load_npz_members, npz_f32_bytes, resized_camera, save_npz_f32, zip_stored,
    GsplatSceneOptions, NpyArray, NpyData, Npz,
};
pub use ply::{
    load_ply, load_ply_as, load_ply_auto, load_ply_detect, load_ply_expecting, save_ply, save_surfel_ply, LoadedPly,
};
pub use render::{render_channels, save_render, save_render_png};
pub use scene_file::{load_scene, load_scene_as, save_scene, SceneFormat};
pub use splat_format::{decode_splat, encode_splat, load_splat, save_splat, LoadedSplat};
pub use spz::{decode_spz, encode_spz, load_spz, save_spz, LoadedSpz};

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// `Error::Io` for `path`.
pub(crate) fn io_err(path: &Path, source: std::io::Error) -> Error {
    Error::Io { path: path.to_path_buf(), source }
}

/// `Error::Format` for `path`.
pub(crate) fn format_err(path: &Path, reason: impl Into<String>) -> Error {
    Error::Format { path: path.to_path_buf(), reason: reason.into() }
}

/// `bytes` without a leading UTF-8 byte-order mark (Windows editors write one; JSON parsers
/// reject it as "expected value at line 1 column 1").
pub(crate) fn strip_bom(bytes: &[u8]) -> &[u8] {
    bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(bytes)
}

/// The temporary name `<path>.tmp-<pid>` (same directory, so the rename stays on one
/// filesystem and is atomic).
fn tmp_path(path: &Path) -> PathBuf {
    let mut s = path.as_os_str().to_owned();
    s.push(format!(".tmp-{}", std::process::id()));
    PathBuf::from(s)
}

/// Writes a file atomically: `write` fills `<path>.tmp-<pid>`, which is flushed, fsynced and
/// renamed over `path`. On any failure the temporary file is removed and `path` is untouched.
pub(crate) fn write_atomic(path: &Path, write: impl FnOnce(&mut BufWriter<File>) -> std::io::Result<()>) -> Result<()> {
    let tmp = tmp_path(path);
    let result = (|| -> std::io::Result<()> {
        let file = File::create(&tmp)?;
        let mut w = BufWriter::with_capacity(1 << 20, file);
        write(&mut w)?;
        w.flush()?;
        let file = w.into_inner().map_err(|e| e.into_error())?;
        file.sync_all()?;
        Ok(())
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        // Named by the file asked for (the temporary name means nothing to the caller).
        return Err(io_err(path, e));
    }
    if let Err(e) = std::fs::rename(&tmp, path) {
        let _ = std::fs::remove_file(&tmp);
        return Err(io_err(path, e));
    }
    // Make the rename itself durable (best effort: not every platform can fsync a directory).
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    if let Ok(d) = File::open(dir) {
        let _ = d.sync_all();
    }
    Ok(())
}
