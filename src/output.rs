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
