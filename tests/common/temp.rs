// A temporary directory for one test (tempfile), removed when the test ends: also when it
// fails, since the guard is dropped while the panic unwinds.
#![allow(dead_code)]
use std::ops::Deref;
use std::path::{Path, PathBuf};

pub struct TempDir(tempfile::TempDir);

impl TempDir {
    /// A new, empty `$TMPDIR/seqattack-test-NAME-XXXXXX`.
    pub fn new(name: &str) -> Self {
        TempDir(
            tempfile::Builder::new()
                .prefix(&format!("seqattack-test-{name}-"))
                .tempdir()
                .unwrap(),
        )
    }

    pub fn path(&self) -> &Path {
        self.0.path()
    }

    /// The path as an owned `PathBuf` (the directory still goes when the guard does).
    pub fn to_path_buf(&self) -> PathBuf {
        self.0.path().to_path_buf()
    }
}

impl Deref for TempDir {
    type Target = Path;
    fn deref(&self) -> &Path {
        self.0.path()
    }
}

impl AsRef<Path> for TempDir {
    fn as_ref(&self) -> &Path {
        self.0.path()
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        // A test may have made parts read-only: give write back before tempfile removes it.
        if self.0.path().exists() {
            let _ = std::process::Command::new("chmod")
                .args(["-R", "u+w"])
                .arg(self.0.path())
                .stderr(std::process::Stdio::null())
                .status();
        }
    }
}
