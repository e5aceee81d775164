//! Issue 40 item 7: the binary finds its data (shipped models, manifest, goals) at run time,
//! not through the build tree's path: a copy of it in a temporary directory, run from
//! another, plays the shipped models through `SEQATTACK_HOME` or from inside a checkout, and
//! without either says where it looked.

use std::path::Path;
use std::process::Command;

mod common;
use common::py as common_py;

/// `bin demo --frames 60` in `cwd`, with `home` as SEQATTACK_HOME (or none): (rc, stdout, stderr).
fn demo(bin: &Path, cwd: &Path, home: Option<&Path>, gif: &Path) -> (i32, String, String) {
    let mut c = Command::new(bin);
    c.current_dir(cwd)
        .env_remove("SEQATTACK_HOME")
        .env_remove("SEQATTACK_MANIFEST")
        .args(["demo", "--frames", "60", "--gif"])
        .arg(gif);
    if let Some(h) = home {
        c.env("SEQATTACK_HOME", h);
    }
    let o = c.output().unwrap();
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

#[test]
fn a_copied_binary_finds_the_shipped_models_at_run_time() {
    let d = common_py::tmp("installable");
    let bin_dir = d.join("bin");
    let elsewhere = d.join("elsewhere");
    std::fs::create_dir_all(&bin_dir).unwrap();
    std::fs::create_dir_all(&elsewhere).unwrap();
    let bin = bin_dir.join("seqattack");
    std::fs::copy(env!("CARGO_BIN_EXE_seqattack"), &bin).unwrap();
    let repo = common_py::repo();
    let shipped = "models/pong-dqn-seed1/online.safetensors (attack: none)";

    // 1. SEQATTACK_HOME names the checkout.
    let (rc, out, err) = demo(&bin, &elsewhere, Some(&repo), &d.join("a/pong.gif"));
    assert_eq!(rc, 0, "{err}");
    assert!(
        out.contains(shipped) && out.contains("attacked by the ATN"),
        "{out}"
    );
    // 2. No SEQATTACK_HOME, run from inside the checkout (a subdirectory of it).
    let (rc, out, err) = demo(&bin, &repo.join("docs"), None, &d.join("b/pong.gif"));
    assert_eq!(rc, 0, "{err}");
    assert!(out.contains(shipped), "{out}");
    // 3. Neither: the binary says where it looked, plays a random agent, and names the fix.
    let (rc, out, err) = demo(&bin, &elsewhere, None, &d.join("c/pong.gif"));
    assert_eq!(rc, 0, "{err}");
    assert!(
        out.contains("is missing under the working directory") && out.contains("SEQATTACK_HOME"),
        "{out}"
    );
    assert!(!out.contains("attacked by the ATN"), "{out}");
    // The binary under test itself lives in the checkout's target/: found by the executable.
    let (rc, out, err) = demo(
        Path::new(env!("CARGO_BIN_EXE_seqattack")),
        &elsewhere,
        None,
        &d.join("e/pong.gif"),
    );
    assert_eq!(rc, 0, "{err}");
    assert!(out.contains(shipped), "{out}");
    std::fs::remove_dir_all(d).ok();
}
