// A temporary directory for one test, removed when the test ends (also when it fails: the
// guard is dropped while the panic unwinds).
#![allow(dead_code)]
use std::path::{Path, PathBuf};

pub struct TempDir(pub PathBuf);

impl TempDir {
    /// `$TMPDIR/seqattack-test-PID-NAME`, new and empty.
    pub fn new(name: &str) -> Self {
        let d = std::env::temp_dir().join(format!("seqattack-test-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        TempDir(d)
    }

    pub fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        // A test may have made parts read-only: give write back before removing.
        let _ = std::process::Command::new("chmod")
            .args(["-R", "u+w"])
            .arg(&self.0)
            .status();
        let _ = std::fs::remove_dir_all(&self.0);
    }
}
