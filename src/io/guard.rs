//! Output hygiene shared by the commands: an output file's folder is checked before any work
//! starts, no output may replace one of the command's inputs, and temporary files that killed
//! runs of this program left behind (`<name>.tmp-<pid>`, see `write_atomic`) are removed.

use std::path::{Path, PathBuf};

use super::io_err;
use crate::error::{Error, Result};

/// Checks, before any work, that `path` can be written as a file: its folder exists and is a
/// folder, and `path` is not a folder itself. `what` names the option (`-o`).
pub fn check_output_file(path: &Path, what: &str) -> Result<()> {
    if path.as_os_str().is_empty() {
        return Err(Error::InvalidArgument(format!("{what}: the output path is empty")));
    }
    if path.is_dir() {
        return Err(Error::InvalidArgument(format!("{what} {}: is a folder, not a file", path.display())));
    }
    let parent = parent_dir(path);
    match std::fs::metadata(&parent) {
        Ok(m) if m.is_dir() => Ok(()),
        Ok(_) => {
            Err(Error::InvalidArgument(format!("{what} {}: {} is not a folder", path.display(), parent.display())))
        }
        Err(e) => Err(Error::InvalidArgument(format!(
            "{what} {}: its folder {} cannot be used ({e}); create it first",
            path.display(),
            parent.display()
        ))),
    }
}

/// The folder `path` is in (`.` for a bare file name).
pub fn parent_dir(path: &Path) -> PathBuf {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// Whether `a` and `b` name the same file: the same inode where both exist (hard links,
/// symlinks), else the same absolute path once the folder is resolved.
pub fn same_file(a: &Path, b: &Path) -> bool {
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        if let (Ok(x), Ok(y)) = (std::fs::metadata(a), std::fs::metadata(b)) {
            return x.dev() == y.dev() && x.ino() == y.ino();
        }
    }
    match (resolved(a), resolved(b)) {
        (Some(x), Some(y)) => x == y,
        _ => false,
    }
}

/// `path` with its folder canonicalised (the file itself may not exist yet).
fn resolved(path: &Path) -> Option<PathBuf> {
    if let Ok(p) = path.canonicalize() {
        return Some(p);
    }
    let name = path.file_name()?;
    Some(parent_dir(path).canonicalize().ok()?.join(name))
}

/// Refuses an output that would replace one of the inputs (`(option, path)` pairs).
pub fn refuse_overwriting_inputs(output: &Path, what: &str, inputs: &[(&str, &Path)]) -> Result<()> {
    for (name, input) in inputs {
        if same_file(output, input) {
            return Err(Error::InvalidArgument(format!(
                "{what} {} is the {name} {}: the output would replace its own input; write it elsewhere",
                output.display(),
                input.display()
            )));
        }
    }
    Ok(())
}

/// The process id of a temporary file name of this program (`<name>.tmp-<pid>`).
fn temp_file_pid(name: &str) -> Option<u32> {
    let (_, pid) = name.rsplit_once(".tmp-")?;
    if pid.is_empty() || !pid.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    pid.parse().ok()
}

/// Whether process `pid` may still be running (true where that cannot be told: then nothing
/// is removed).
fn may_be_running(pid: u32) -> bool {
    let proc = Path::new("/proc");
    if !proc.join("self").exists() {
        return true;
    }
    pid == std::process::id() || proc.join(pid.to_string()).exists()
}

/// Removes the temporary files (`<name>.tmp-<pid>`) that runs of this program which are no
/// longer running left in `dir` (not recursive). Returns the removed paths.
pub fn remove_stale_temp_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(io_err(dir, e)),
    };
    let mut removed = Vec::new();
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let Some(pid) = temp_file_pid(&name) else { continue };
        if may_be_running(pid) || !entry.file_type().is_ok_and(|t| t.is_file()) {
            continue;
        }
        let path = entry.path();
        std::fs::remove_file(&path).map_err(|e| io_err(&path, e))?;
        removed.push(path);
    }
    Ok(removed)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn temp_names_and_same_files() {
        assert_eq!(temp_file_pid("point_cloud.ply.tmp-123"), Some(123));
        assert_eq!(temp_file_pid("ckpt.tmp-9"), Some(9));
        assert_eq!(temp_file_pid("notes.tmp-x1"), None);
        assert_eq!(temp_file_pid("plain.ply"), None);
        let dir = std::env::temp_dir().join(format!("vksplat-guard-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let a = dir.join("a.ply");
        std::fs::write(&a, b"x").unwrap();
        assert!(same_file(&a, &dir.join(".").join("a.ply")));
        assert!(!same_file(&a, &dir.join("b.ply")));
        // A dead pid's temp file goes, a live one's (ours) stays.
        let dead = dir.join(format!("a.ply.tmp-{}", u32::MAX - 1));
        let live = dir.join(format!("a.ply.tmp-{}", std::process::id()));
        std::fs::write(&dead, b"x").unwrap();
        std::fs::write(&live, b"x").unwrap();
        let removed = remove_stale_temp_files(&dir).unwrap();
        assert_eq!(removed, vec![dead.clone()]);
        assert!(live.exists() && a.exists() && !dead.exists());
        assert!(check_output_file(&dir.join("no/such/out.png"), "-o").unwrap_err().to_string().contains("no/such"));
        assert!(check_output_file(&dir, "-o").is_err());
        check_output_file(&a, "-o").unwrap();
        let _ = std::fs::remove_dir_all(&dir);
    }
}
