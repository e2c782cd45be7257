//! Scene files by extension: `.splat` ([`super::splat_format`]), `.spz` ([`super::spz`]),
//! anything else the Inria/2DGS PLY ([`super::ply`], unchanged). The CLI reads and writes
//! scenes through [`load_scene`] / [`load_scene_as`] / [`save_scene`].
//!
//! `.splat` and `.spz` hold 3D Gaussians only: writing a surfel scene to them is an error;
//! extra attributes (features, identity codes) and, for `.splat`, SH beyond degree 0 are
//! dropped, and [`save_scene`] returns a note saying so.

use std::path::Path;

use super::ply::{check_surfel_area, load_ply_as, load_ply_auto, save_ply, save_surfel_ply, LoadedPly};
use super::splat_format::{load_splat, save_splat, splat_dropped};
use super::spz::{load_spz, save_spz, spz_dropped};
use crate::error::{Error, Result};
use crate::scene::{GaussianScene, SplatKind};

/// A scene file format, chosen by extension.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SceneFormat {
    Ply,
    Splat,
    Spz,
}

impl SceneFormat {
    /// `.splat` and `.spz` (any case) by extension; everything else is PLY.
    pub fn of(path: &Path) -> SceneFormat {
        match path.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase()).as_deref() {
            Some("splat") => SceneFormat::Splat,
            Some("spz") => SceneFormat::Spz,
            _ => SceneFormat::Ply,
        }
    }

    /// "PLY", ".splat" or "SPZ".
    pub fn name(self) -> &'static str {
        match self {
            SceneFormat::Ply => "PLY",
            SceneFormat::Splat => ".splat",
            SceneFormat::Spz => "SPZ",
        }
    }
}

fn load_gaussians(path: &Path, format: SceneFormat) -> Result<LoadedPly> {
    let (scene, warnings) = match format {
        SceneFormat::Splat => {
            let l = load_splat(path)?;
            (l.scene, l.warnings)
        }
        SceneFormat::Spz => {
            let l = load_spz(path)?;
            (l.scene, l.warnings)
        }
        SceneFormat::Ply => unreachable!("PLY goes through the PLY loader"),
    };
    Ok(LoadedPly { scene, normals: None, warnings, kind: SplatKind::Gaussian3d })
}

/// Loads whatever the file holds ([`load_ply_auto`] for a PLY; `.splat`/`.spz` are 3DGS).
pub fn load_scene(path: impl AsRef<Path>) -> Result<LoadedPly> {
    let path = path.as_ref();
    match SceneFormat::of(path) {
        SceneFormat::Ply => load_ply_auto(path),
        f => load_gaussians(path, f),
    }
}

/// Loads as `kind` ([`load_ply_as`] for a PLY). A `.splat`/`.spz` scene is 3DGS: as surfels
/// it needs `from_3dgs`, which converts it as for a 3DGS PLY.
pub fn load_scene_as(path: impl AsRef<Path>, kind: SplatKind, from_3dgs: bool) -> Result<LoadedPly> {
    let path = path.as_ref();
    let format = SceneFormat::of(path);
    if format == SceneFormat::Ply {
        return load_ply_as(path, kind, from_3dgs);
    }
    let mut loaded = load_gaussians(path, format)?;
    match (kind, from_3dgs) {
        (SplatKind::Gaussian3d, _) => Ok(loaded),
        (SplatKind::Surfel2d, false) => Err(Error::Format {
            path: path.to_path_buf(),
            reason: format!(
                "a {} file holds 3D Gaussians; to render it as surfels, ask for the conversion (--mode 2dgs --from-3dgs)",
                format.name()
            ),
        }),
        (SplatKind::Surfel2d, true) => {
            loaded.scene = crate::reference::surfels_from_3dgs(&loaded.scene);
            loaded.kind = SplatKind::Surfel2d;
            loaded.warnings.push(format!(
                "converted {} 3DGS Gaussians to surfels (smallest axis dropped, it becomes the normal)",
                loaded.scene.len()
            ));
            check_surfel_area(path, &loaded.scene)?;
            Ok(loaded)
        }
    }
}

/// Writes `scene` (of `kind`) in the format of `path`'s extension, atomically: a PLY as
/// [`save_ply`] / [`save_surfel_ply`] write it (normals zero); `.splat`/`.spz` refuse a surfel
/// scene. Returns notes on what the format dropped (empty for a PLY).
pub fn save_scene(path: impl AsRef<Path>, scene: &GaussianScene, kind: SplatKind) -> Result<Vec<String>> {
    let path = path.as_ref();
    match SceneFormat::of(path) {
        SceneFormat::Ply => {
            match kind {
                SplatKind::Gaussian3d => save_ply(path, scene, None)?,
                SplatKind::Surfel2d => save_surfel_ply(path, scene, None)?,
            }
            Ok(Vec::new())
        }
        SceneFormat::Splat | SceneFormat::Spz => {
            // Neither format has a 3D filter: fold it into the scales and opacities instead.
            let baked = scene.baked_filter_3d();
            let mut notes = Vec::new();
            if baked.is_some() {
                notes.push("Mip-Splatting's 3D filter (filter_3D) folded into the scales and opacities".to_string());
            }
            let scene = baked.as_ref().unwrap_or(scene);
            if SceneFormat::of(path) == SceneFormat::Splat {
                save_splat(path, scene, kind)?;
                notes.extend(splat_dropped(scene));
            } else {
                save_spz(path, scene, kind)?;
                notes.extend(spz_dropped(scene));
            }
            Ok(notes)
        }
    }
}
