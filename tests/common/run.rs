// Running the binary from tests: one place for the runner and its success/failure checks.
#![allow(dead_code)]
use std::process::{Command, Output};

/// The seqattack binary, from the repository root.
pub fn seqattack() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_seqattack"));
    c.current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

fn texts(o: &Output) -> (String, String) {
    (
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// Run `c`, which must succeed; its stdout and stderr.
pub fn succeed(c: &mut Command) -> (String, String) {
    let o = c.output().unwrap();
    let (out, err) = texts(&o);
    assert!(o.status.success(), "{c:?} failed:\n{out}\n{err}");
    (out, err)
}

/// Run `c`, which must be refused with exit code 2; its stderr.
pub fn refused(c: &mut Command) -> String {
    let o = c.output().unwrap();
    let (out, err) = texts(&o);
    assert_eq!(o.status.code(), Some(2), "{c:?}:\n{out}\n{err}");
    err
}
