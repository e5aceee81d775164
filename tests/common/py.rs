// Shared by integration tests that call the committed Python reference scripts.
#![allow(dead_code)]
use std::path::PathBuf;
use std::process::Command;

pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Run `scripts/NAME` with the project venv's Python (installed by scripts/bootstrap.sh).
pub fn run_script(name: &str, args: &[&str]) -> String {
    let py = seqattack::bench::python();
    assert!(
        py.exists(),
        "{} missing: run scripts/bootstrap.sh first",
        py.display()
    );
    let out = Command::new(&py)
        .arg(repo().join("scripts").join(name))
        .args(args)
        .output()
        .expect("python runs");
    assert!(
        out.status.success(),
        "{name} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// A temporary directory for one test, removed when the returned guard drops.
pub fn tmp(name: &str) -> super::temp::TempDir {
    super::temp::TempDir::new(name)
}

/// Run the `seqattack` binary from the repository root: (exit code, stdout, stderr).
pub fn seqattack_at_root(args: &[&str]) -> (i32, String, String) {
    seqattack_in(&repo(), args)
}

/// Run the `seqattack` binary in `cwd`: (exit code, stdout, stderr).
pub fn seqattack_in(cwd: &std::path::Path, args: &[&str]) -> (i32, String, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_seqattack"))
        .current_dir(cwd)
        .args(args)
        .output()
        .unwrap();
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stdout).into(),
        String::from_utf8_lossy(&o.stderr).into(),
    )
}
