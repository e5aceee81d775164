//! Atomic output files: every file a command produces (GIF, npz, CSV, JSON, TOML, PNG, SVG,
//! reports, weights, checkpoints) is written under a temporary name in its own directory,
//! flushed to disk, and published by one rename. A failure, panic or signal before the rename
//! leaves any older file of that name untouched, and the temporary is removed when its
//! [`Staged`] guard is dropped.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// A file being written: `tmp()` is where to write it, [`Staged::commit`] publishes it at
/// its destination. Dropped without commit, the temporary is deleted.
#[derive(Debug)]
pub struct Staged {
    tmp: PathBuf,
    dest: PathBuf,
    committed: bool,
}

impl Staged {
    /// Reserve a temporary beside `dest`: `.<stem>.partial-<pid>-<n>.<ext>`, keeping the
    /// extension so writers that pick a format from it (plotters) still work.
    pub fn new(dest: &Path) -> Self {
        static N: AtomicU64 = AtomicU64::new(0);
        let n = N.fetch_add(1, Ordering::Relaxed);
        let stem = dest
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let ext = dest
            .extension()
            .map(|e| format!(".{}", e.to_string_lossy()))
            .unwrap_or_default();
        let name = format!(".{stem}.partial-{}-{n}{ext}", std::process::id());
        Staged {
            tmp: dest.with_file_name(name),
            dest: dest.to_path_buf(),
            committed: false,
        }
    }

    pub fn tmp(&self) -> &Path {
        &self.tmp
    }

    pub fn dest(&self) -> &Path {
        &self.dest
    }

    /// fsync the temporary, rename it onto the destination, fsync the directory.
    pub fn commit(mut self) -> std::io::Result<()> {
        sync_file(&self.tmp)?;
        std::fs::rename(&self.tmp, &self.dest)?;
        self.committed = true;
        sync_dir(parent(&self.dest))
    }
}

impl Drop for Staged {
    fn drop(&mut self) {
        if !self.committed {
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

fn parent(p: &Path) -> &Path {
    match p.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    }
}

/// Flush a written file's data to disk.
pub fn sync_file(p: &Path) -> std::io::Result<()> {
    std::fs::File::open(p)?.sync_all()
}

/// Make a directory's entries (creations, renames) durable.
pub fn sync_dir(d: &Path) -> std::io::Result<()> {
    std::fs::File::open(d)?.sync_all()
}

/// Write `bytes` to `path` atomically.
pub fn write(path: impl AsRef<Path>, bytes: impl AsRef<[u8]>) -> std::io::Result<()> {
    let s = Staged::new(path.as_ref());
    let mut f = std::fs::File::create(s.tmp())?;
    f.write_all(bytes.as_ref())?;
    drop(f);
    s.commit()
}

/// A filesystem operation that failed, naming the operation and the path ("cannot write
/// runs/x/summary.csv: No space left on device" once the source is printed): the one file
/// error that evaluation, training and checksums report.
#[derive(Debug, thiserror::Error)]
#[error("cannot {op} {}", path.display())]
pub struct FileError {
    /// What was attempted: "read", "write", "create", "replace".
    pub op: &'static str,
    pub path: PathBuf,
    #[source]
    pub source: std::io::Error,
}

impl FileError {
    /// For `map_err`: the failure of `op` on `path`.
    pub fn of(op: &'static str, path: &Path) -> impl FnOnce(std::io::Error) -> FileError {
        let path = path.to_path_buf();
        move |source| FileError { op, path, source }
    }
}

/// [`write`] with the destination named in the error.
pub fn write_named(path: impl AsRef<Path>, bytes: impl AsRef<[u8]>) -> Result<(), FileError> {
    let path = path.as_ref();
    write(path, bytes).map_err(FileError::of("write", path))
}

/// `create_dir_all` with the directory named in the error.
pub fn create_dir_named(path: &Path) -> Result<(), FileError> {
    std::fs::create_dir_all(path).map_err(FileError::of("create", path))
}

/// fsync every file in `dir` and `dir` itself (for a directory published by rename).
pub fn sync_tree(dir: &Path) -> std::io::Result<()> {
    for e in std::fs::read_dir(dir)? {
        let e = e?;
        if e.file_type()?.is_file() {
            sync_file(&e.path())?;
        }
    }
    sync_dir(dir)
}

/// An output that would replace one of the command's own inputs, or a shipped model.
#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    #[error(
        "output {out} is the same file as the input {input}; writing it would replace the input. Choose another output path"
    )]
    IsInput { out: String, input: String },
    #[error(
        "output {out} is the shipped model {listed} named in {manifest}; replacing it would make every later load fail its checksum. Choose another output path"
    )]
    Shipped {
        out: String,
        listed: String,
        manifest: String,
    },
}

/// The identity of an existing file: device and inode, so that another spelling, a symbolic
/// link or a hard link of the same file compare equal.
fn identity(p: &Path) -> Option<(u64, u64)> {
    use std::os::unix::fs::MetadataExt;
    std::fs::metadata(p).ok().map(|m| (m.dev(), m.ino()))
}

/// Refuse an output `out` that is one of `inputs` (by file identity) or a model listed in the
/// shipped manifest, before any work is done. An output that does not exist yet is no input.
pub fn check_output(out: &Path, inputs: &[&Path]) -> Result<(), OutputError> {
    let Some(id) = identity(out) else {
        return Ok(());
    };
    if let Some(i) = inputs.iter().find(|i| identity(i) == Some(id)) {
        return Err(OutputError::IsInput {
            out: out.display().to_string(),
            input: i.display().to_string(),
        });
    }
    let loc = crate::manifest::location();
    if let Ok(m) = crate::manifest::Manifest::load(&loc) {
        let base = loc
            .parent()
            .and_then(Path::parent)
            .unwrap_or(Path::new("."));
        // A shipped model's weights and its training config both.
        if let Some(listed) = m
            .model
            .iter()
            .flat_map(|e| [&e.path, &e.config])
            .find(|p| !p.is_empty() && identity(&base.join(p)) == Some(id))
        {
            return Err(OutputError::Shipped {
                out: out.display().to_string(),
                listed: listed.clone(),
                manifest: loc.display().to_string(),
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_dropped_stage_leaves_the_old_file_and_no_temporary() {
        let d = std::env::temp_dir().join(format!("seqattack-output-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        let p = d.join("a.csv");
        write(&p, "old").unwrap();
        {
            let s = Staged::new(&p);
            assert!(s.tmp().extension().unwrap() == "csv");
            std::fs::write(s.tmp(), "half").unwrap();
        }
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "old");
        assert_eq!(std::fs::read_dir(&d).unwrap().count(), 1);
        write(&p, "new").unwrap();
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "new");
        assert_eq!(std::fs::read_dir(&d).unwrap().count(), 1);
        std::fs::remove_dir_all(&d).unwrap();
    }
}
