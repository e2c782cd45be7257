//! NeRF-synthetic / Blender datasets: `transforms_train.json` and, when present next to it,
//! `transforms_test.json` (the dataset's own test split; `transforms_val.json` is ignored, as
//! in 3DGS). Each file is the transforms format read by `transforms` (`camera_angle_x`,
//! extension-less `file_path`, OpenGL camera-to-world); the images are RGBA PNGs that
//! `load_image` composites over the background. Without a test file the split falls back to
//! every `eval_every`-th view.

use std::path::Path;

use super::{transforms, DatasetOptions, Loaded};
use crate::error::Result;

/// Loads `train` (a `transforms_train.json`) and its sibling `transforms_test.json`.
pub(crate) fn load(train: &Path, opts: &DatasetOptions) -> Result<Loaded> {
    let mut loaded = transforms::read_views(train, opts, false, Vec::new())?;
    let test = train.with_file_name("transforms_test.json");
    if test.is_file() {
        let t = transforms::read_views(&test, opts, true, std::mem::take(&mut loaded.warnings))?;
        loaded.views.extend(t.views);
        loaded.sizes.extend(t.sizes);
        loaded.warnings = t.warnings;
        loaded.has_test_split = true;
    }
    Ok(loaded)
}
