//! The training output folder, checked before a run starts: a folder that holds another run
//! (a checkpoint, `point_cloud/iteration_<N>` or `eval/iteration_<N>` folders) is not reused
//! silently. Continuing it takes `--resume`, replacing it `--overwrite` (which clears the old
//! `iteration_*` folders and checkpoint, so `eval OUTDIR` / `mesh OUTDIR` cannot pick up a PLY of
//! the old run). Stale temporary files of killed runs are removed.

use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
use crate::io::guard::remove_stale_temp_files;

use super::checkpoint::Checkpoint;

/// What an earlier run left in an output folder.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct EarlierRun {
    /// `OUT/ckpt` exists (its step, when its header reads).
    pub checkpoint: Option<Option<u32>>,
    /// The `N` of every `point_cloud/iteration_<N>` folder, ascending.
    pub point_clouds: Vec<u32>,
    /// The `N` of every `eval/iteration_<N>` folder, ascending.
    pub evals: Vec<u32>,
}

impl EarlierRun {
    pub fn is_empty(&self) -> bool {
        self.checkpoint.is_none() && self.point_clouds.is_empty() && self.evals.is_empty()
    }

    /// "a checkpoint at iteration 300, point_cloud/iteration_100 .. iteration_300 (3 folders)".
    pub fn describe(&self) -> String {
        let mut parts = Vec::new();
        match self.checkpoint {
            Some(Some(step)) => parts.push(format!("a checkpoint at iteration {step}")),
            Some(None) => parts.push("a checkpoint (unreadable)".to_string()),
            None => {}
        }
        for (what, list) in [("point_cloud", &self.point_clouds), ("eval", &self.evals)] {
            match list.as_slice() {
                [] => {}
                [one] => parts.push(format!("{what}/iteration_{one}")),
                [first, .., last] => {
                    parts.push(format!("{what}/iteration_{first} .. iteration_{last} ({} folders)", list.len()))
                }
            }
        }
        parts.join(", ")
    }
}

/// The iteration numbers of `dir/iteration_<N>` folders, ascending.
fn iteration_dirs(dir: &Path) -> Vec<u32> {
    let Ok(entries) = std::fs::read_dir(dir) else { return Vec::new() };
    let mut out: Vec<u32> = entries
        .flatten()
        .filter(|e| e.file_type().is_ok_and(|t| t.is_dir()))
        .filter_map(|e| e.file_name().to_str()?.strip_prefix("iteration_")?.parse().ok())
        .collect();
    out.sort_unstable();
    out
}

/// What an earlier run left in `out_dir` (empty for a missing or fresh folder).
pub fn inspect_output_dir(out_dir: &Path) -> EarlierRun {
    let ckpt = out_dir.join("ckpt");
    let checkpoint = ckpt
        .exists()
        .then(|| Checkpoint::read_header(&ckpt).ok().and_then(|h| h.get("step")?.as_u64()?.try_into().ok()));
    EarlierRun {
        checkpoint,
        point_clouds: iteration_dirs(&out_dir.join("point_cloud")),
        evals: iteration_dirs(&out_dir.join("eval")),
    }
}

/// How a run may use an output folder that holds an earlier run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct OutputPolicy {
    /// The step of the checkpoint the run resumes from (`--resume`): the folder's run is
    /// continued; only `iteration_<N>` folders past that step are in the way.
    pub resume_step: Option<u32>,
    /// `--overwrite`: clear what is in the way (the old `iteration_*` folders and checkpoint).
    pub overwrite: bool,
}

/// The plan for an output folder: what [`prepare_output_dir`] will remove, decided without
/// touching anything (so every check can run before the first change).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct OutputPlan {
    pub out_dir: PathBuf,
    /// Folders and files to remove before the run starts.
    pub remove: Vec<PathBuf>,
}

/// Checks `out_dir` for a new run under `policy`: an existing non-folder is an error; an
/// earlier run is an error naming what is there unless the run resumes (then only PLY or eval
/// folders past the checkpoint's step are in the way) or overwrites (then they are removed).
pub fn plan_output_dir(out_dir: &Path, policy: OutputPolicy) -> Result<OutputPlan> {
    let shown = out_dir.display();
    match std::fs::metadata(out_dir) {
        Ok(m) if !m.is_dir() => {
            return Err(Error::InvalidArgument(format!(
                "-o {shown}: exists and is not a folder; the output of a training run is a folder"
            )))
        }
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
            return Err(Error::Io { path: out_dir.to_path_buf(), source: e });
        }
        _ => {}
    }
    let found = inspect_output_dir(out_dir);
    let mut plan = OutputPlan { out_dir: out_dir.to_path_buf(), remove: Vec::new() };
    if found.is_empty() {
        return Ok(plan);
    }
    let in_the_way = match policy.resume_step {
        // Resuming continues the folder's run; what lies beyond the checkpoint is another run's.
        Some(step) => EarlierRun {
            checkpoint: None,
            point_clouds: found.point_clouds.iter().copied().filter(|&n| n > step).collect(),
            evals: found.evals.iter().copied().filter(|&n| n > step).collect(),
        },
        None => found.clone(),
    };
    if in_the_way.is_empty() {
        return Ok(plan);
    }
    if !policy.overwrite {
        let hint = match policy.resume_step {
            Some(step) => format!(
                "these are past the checkpoint's iteration {step}, so `eval`/`mesh` of this folder would read them \
                 instead of the resumed run; pass --overwrite to remove them, or resume into another folder"
            ),
            None => format!(
                "continue it with --resume {}, replace it with --overwrite, or choose another folder",
                out_dir.join("ckpt").display()
            ),
        };
        return Err(Error::InvalidArgument(format!(
            "-o {shown} holds another run ({}): {hint}",
            in_the_way.describe()
        )));
    }
    for n in &in_the_way.point_clouds {
        plan.remove.push(out_dir.join("point_cloud").join(format!("iteration_{n}")));
    }
    for n in &in_the_way.evals {
        plan.remove.push(out_dir.join("eval").join(format!("iteration_{n}")));
    }
    if in_the_way.checkpoint.is_some() {
        plan.remove.push(out_dir.join("ckpt"));
    }
    Ok(plan)
}

/// Carries out `plan` (removes what it lists) and removes stale temporary files of killed runs
/// in the folder and its `iteration_*` folders. Returns one note per thing removed.
pub fn prepare_output_dir(plan: &OutputPlan) -> Result<Vec<String>> {
    let mut notes = Vec::new();
    for path in &plan.remove {
        let r = if path.is_dir() { std::fs::remove_dir_all(path) } else { std::fs::remove_file(path) };
        r.map_err(|e| Error::Io { path: path.clone(), source: e })?;
        notes.push(format!("--overwrite: removed {}", path.display()));
    }
    let out = &plan.out_dir;
    let mut dirs = vec![out.clone()];
    for sub in ["point_cloud", "eval"] {
        dirs.extend(iteration_dirs(&out.join(sub)).into_iter().map(|n| out.join(sub).join(format!("iteration_{n}"))));
    }
    for dir in dirs {
        for path in remove_stale_temp_files(&dir)? {
            notes.push(format!("removed {}, a temporary file of a run that was killed", path.display()));
        }
    }
    Ok(notes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reused_folders_are_refused_unless_resumed_or_overwritten() {
        let dir = std::env::temp_dir().join(format!("vksplat-outdir-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let fresh = OutputPolicy::default();
        assert!(plan_output_dir(&dir, fresh).unwrap().remove.is_empty(), "a missing folder is fine");
        std::fs::create_dir_all(dir.join("point_cloud/iteration_100")).unwrap();
        std::fs::create_dir_all(dir.join("point_cloud/iteration_300")).unwrap();
        std::fs::write(dir.join("ckpt"), b"junk").unwrap();
        let err = plan_output_dir(&dir, fresh).unwrap_err().to_string();
        assert!(err.contains("iteration_100 .. iteration_300") && err.contains("--overwrite"), "{err}");
        assert!(err.contains("a checkpoint (unreadable)"), "{err}");
        // Resuming at 300 leaves nothing in the way; at 100, iteration_300 is.
        let resume = |step| OutputPolicy { resume_step: Some(step), overwrite: false };
        assert!(plan_output_dir(&dir, resume(300)).unwrap().remove.is_empty());
        let err = plan_output_dir(&dir, resume(100)).unwrap_err().to_string();
        assert!(err.contains("point_cloud/iteration_300") && !err.contains("iteration_100"), "{err}");
        let plan = plan_output_dir(&dir, OutputPolicy { overwrite: true, ..fresh }).unwrap();
        assert_eq!(plan.remove.len(), 3);
        let notes = prepare_output_dir(&plan).unwrap();
        assert_eq!(notes.len(), 3);
        assert!(inspect_output_dir(&dir).is_empty());
        let file = dir.join("a-file");
        std::fs::write(&file, b"x").unwrap();
        assert!(plan_output_dir(&file, fresh).unwrap_err().to_string().contains("not a folder"));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
