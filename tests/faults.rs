//! Issue 10, lost or inconsistent data: signals end runs with their files whole. SIGTERM
//! (what Slurm, `timeout` and container stops send) checkpoints a training like Ctrl-C; an
//! interrupted `play --gif --record` leaves files that existed byte-identical and no
//! temporaries; a fresh run into a directory that a checkpoint-less run left starts its logs
//! afresh; a resume without a usable `latest` falls back to the newest intact checkpoint; a
//! replay-capacity mismatch on resume names the field; the ROM is not left once per process.

mod common;
use common::py as common_py;

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_seqattack"))
}

/// Run to completion: (exit code, stderr).
fn run(c: &mut Command) -> (i32, String) {
    let o = c.output().unwrap();
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

fn signal(child: &Child, sig: &str) {
    let ok = Command::new("kill")
        .args([sig, &child.id().to_string()])
        .status()
        .unwrap()
        .success();
    assert!(ok, "kill {sig} failed");
}

fn wait_for(what: &str, secs: u64, mut cond: impl FnMut() -> bool) {
    let t = Instant::now();
    while !cond() {
        assert!(
            t.elapsed() < Duration::from_secs(secs),
            "{what} after {secs} s"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn wait_exit(mut child: Child, secs: u64) -> (i32, String) {
    let t = Instant::now();
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            let mut err = String::new();
            std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut err).unwrap();
            return (s.code().unwrap_or(-1), err);
        }
        if t.elapsed() > Duration::from_secs(secs) {
            child.kill().ok();
            panic!("still running {secs} s after the signal");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// `train --resume run --total-steps total` with `extra` flags, to completion.
fn resume(run_dir: &Path, total: &str, extra: &[&str]) -> (i32, String) {
    run(bin()
        .args(["train", "--resume"])
        .arg(run_dir)
        .args(["--total-steps", total, "--no-progress"])
        .args(extra))
}

/// Pure collection (no updates before 10⁶ steps), so these runs are fast.
fn collect_only(c: &mut Command) -> &mut Command {
    c.args(["--set", "learning_starts=1000000"])
        .args(["--set", "replay.capacity=2000"])
        .args(["--set", "save_replay=true"])
        .args(["--set", "device=\"cpu\"", "--no-progress"])
}

fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

#[test]
fn sigterm_during_train_leaves_a_resumable_checkpoint() {
    let d = common_py::tmp("sigterm");
    let r = d.join("run");
    let child = collect_only(bin().args(["train", "--run-dir", r.to_str().unwrap()]))
        .args([
            "--total-steps",
            "1000000",
            "--set",
            "checkpoint_every=1000000",
        ])
        .args(["--set", "log_every=200"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Running for real: its log has rows.
    wait_for("no train.csv rows", 120, || {
        std::fs::read_to_string(r.join("train.csv")).is_ok_and(|s| s.lines().count() > 2)
    });
    signal(&child, "-TERM");
    let (rc, err) = wait_exit(child, 120);
    assert_eq!(rc, 130, "SIGTERM should end the run like Ctrl-C:\n{err}");
    let latest = std::fs::read_to_string(r.join("checkpoints/latest")).unwrap();
    let step: u64 = latest.trim().trim_start_matches("step-").parse().unwrap();
    assert!(step > 0);
    let (rc, err) = resume(&r, &(step + 50).to_string(), &[]);
    assert_eq!(rc, 0, "resume after SIGTERM failed:\n{err}");
    std::fs::remove_dir_all(d).ok();
}

#[test]
fn interrupted_play_leaves_existing_outputs_byte_identical() {
    let d = common_py::tmp("play-sigint");
    let (gif, npz) = (d.join("old.gif"), d.join("old.npz"));
    std::fs::write(&gif, b"the GIF of an earlier, good run").unwrap();
    std::fs::write(&npz, b"the record of an earlier, good run").unwrap();
    let child = bin()
        .args(["play", "--agent", "random", "--frames", "100000000"])
        .arg("--gif")
        .arg(&gif)
        .arg("--record")
        .arg(&npz)
        .arg("--no-progress")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Playing: its temporaries exist.
    wait_for("no temporary output", 120, || names(&d).len() >= 4);
    std::thread::sleep(Duration::from_millis(500));
    signal(&child, "-INT");
    let (rc, err) = wait_exit(child, 60);
    assert_ne!(rc, 0, "an interrupted play must not report success");
    assert!(err.contains("interrupted"), "{err}");
    assert_eq!(
        std::fs::read(&gif).unwrap(),
        b"the GIF of an earlier, good run"
    );
    assert_eq!(
        std::fs::read(&npz).unwrap(),
        b"the record of an earlier, good run"
    );
    assert_eq!(names(&d), vec!["old.gif", "old.npz"], "temporaries left");
    // A completed play replaces both.
    let (rc, err) = run(bin()
        .args(["play", "--agent", "random", "--frames", "200"])
        .arg("--gif")
        .arg(&gif)
        .arg("--record")
        .arg(&npz)
        .arg("--no-progress"));
    assert_eq!(rc, 0, "{err}");
    assert_eq!(&std::fs::read(&gif).unwrap()[..3], b"GIF");
    assert_eq!(&std::fs::read(&npz).unwrap()[..2], b"PK");
    assert_eq!(names(&d), vec!["old.gif", "old.npz"]);
    std::fs::remove_dir_all(d).ok();
}

#[test]
fn stale_logs_a_lost_latest_and_a_capacity_mismatch_are_handled() {
    let d = common_py::tmp("resume-edges");
    let r = d.join("run");
    // A run that died before its first checkpoint left logs behind.
    std::fs::create_dir_all(r.join("tb")).unwrap();
    std::fs::write(r.join("train.csv"), "step,loss\n999,garbage\n").unwrap();
    std::fs::write(r.join("episodes.csv"), "step,episode\n999,garbage\n").unwrap();
    std::fs::write(r.join("tb/events.out.tfevents.1.old.1"), b"old").unwrap();
    let (rc, err) = run(
        collect_only(bin().args(["train", "--run-dir", r.to_str().unwrap()]))
            .args(["--total-steps", "600", "--set", "checkpoint_every=200"])
            .args(["--set", "log_every=100"]),
    );
    assert_eq!(rc, 0, "{err}");
    assert!(err.contains("starting it afresh"), "{err}");
    let log = std::fs::read_to_string(r.join("train.csv")).unwrap();
    assert!(log.starts_with("step,loss,mean_q"), "{log}");
    assert!(!log.contains("garbage"), "{log}");
    assert!(!r.join("tb/events.out.tfevents.1.old.1").exists());
    // `latest` lost: the newest intact checkpoint is used, and said.
    std::fs::remove_file(r.join("checkpoints/latest")).unwrap();
    let (rc, err) = resume(&r, "700", &[]);
    assert_eq!(rc, 0, "{err}");
    assert!(
        err.contains("newest intact") && err.contains("step-0000000600"),
        "{err}"
    );
    // `latest` naming a checkpoint that is gone: the same fallback.
    std::fs::write(r.join("checkpoints/latest"), "step-0000099999").unwrap();
    let (rc, err) = resume(&r, "800", &[]);
    assert_eq!(rc, 0, "{err}");
    assert!(err.contains("step-0000000700"), "{err}");
    // Another replay capacity than the checkpoint's: the field is named.
    let before = std::fs::read_to_string(r.join("train.csv")).unwrap();
    let (rc, err) = resume(&r, "900", &["--set", "replay.capacity=3000"]);
    assert_ne!(rc, 0);
    assert!(
        err.contains("replay.capacity") && err.contains("2000") && !err.contains("malformed"),
        "{err}"
    );
    assert_eq!(
        std::fs::read_to_string(r.join("train.csv")).unwrap(),
        before,
        "a refused resume touched the log"
    );
    std::fs::remove_dir_all(d).ok();
}

#[test]
fn the_rom_is_written_once_not_once_per_process() {
    let d = common_py::tmp("rom-tmp");
    for _ in 0..2 {
        let (rc, err) = run(bin()
            .args([
                "play",
                "--agent",
                "random",
                "--frames",
                "20",
                "--no-progress",
            ])
            .env("TMPDIR", d.path()));
        assert_eq!(rc, 0, "{err}");
    }
    let n = names(&d);
    assert_eq!(n.len(), 1, "{n:?}");
    assert!(n[0].starts_with("seqattack-rom-"), "{n:?}");
    assert_eq!(names(&d.join(&n[0])), vec!["pong.bin"]);
    std::fs::remove_dir_all(d).ok();
}

/// Issue 10 item 15: the lean route's expected pip resolver block becomes one line; a real
/// pip failure still shows pip's output and fails.
#[test]
fn bootstrap_hides_the_expected_pip_resolver_block_but_not_real_errors() {
    let d = common_py::tmp("pipi");
    let fake = d.join("fake-python");
    std::fs::write(
        &fake,
        "#!/bin/sh\n\
         if [ \"$FAIL\" = 1 ]; then echo 'ERROR: No matching distribution found for nope' >&2; exit 1; fi\n\
         echo \"ERROR: pip's dependency resolver does not currently take into account all the packages that are installed. This behaviour is the source of the following dependency conflicts.\" >&2\n\
         echo 'torch 2.13.0 requires filelock, which is not installed.' >&2\n\
         echo 'torch 2.13.0 requires setuptools>=77.0.3, but you have setuptools 65.5.0 which is incompatible.' >&2\n\
         echo 'Something else worth seeing' >&2\n",
    )
    .unwrap();
    Command::new("chmod").arg("+x").arg(&fake).status().unwrap();
    let script = format!(
        "log() {{ printf '[bootstrap] %s\\n' \"$*\" >&2; }}\n{}\nVPY={} pipi x",
        {
            let b =
                std::fs::read_to_string(common_py::repo().join("scripts/bootstrap.sh")).unwrap();
            let start = b.find("pipi() {").expect("pipi in bootstrap.sh");
            let end = start + b[start..].find("\n}\n").unwrap() + 3;
            b[start..end].to_string()
        },
        fake.display()
    );
    let run_it = |fail: &str| {
        let o = Command::new("bash")
            .args(["-c", &script])
            .env("FAIL", fail)
            .output()
            .unwrap();
        (
            o.status.code().unwrap_or(-1),
            String::from_utf8_lossy(&o.stderr).into_owned(),
        )
    };
    let (rc, err) = run_it("0");
    assert_eq!(rc, 0, "{err}");
    assert!(!err.contains("ERROR") && !err.contains("requires"), "{err}");
    assert!(
        err.contains("skips torch's CUDA/Python dependencies on purpose"),
        "{err}"
    );
    assert!(err.contains("Something else worth seeing"), "{err}");
    let (rc, err) = run_it("1");
    assert_eq!(rc, 1);
    assert!(err.contains("No matching distribution"), "{err}");
    std::fs::remove_dir_all(d).ok();
}

/// Issue 41 item 9: a SIGTERM while `train-atn` sets up (its settings written, its networks
/// and clean states not yet ready) is not silent: the run ends at its first step with a
/// checkpoint, says so, exits 130, and resumes.
#[test]
fn sigterm_while_train_atn_sets_up_is_reported_and_resumable() {
    let d = common_py::tmp("sigterm-atn-setup");
    let r = d.join("run");
    let cfg = d.join("atn.toml");
    std::fs::write(
        &cfg,
        "victim = \"models/pong-dqn-seed1/online.safetensors\"\nepsilon = 1e-4\n\
         objective = \"directed\"\ndirector = \"models/cr-centre-scratch-seed21-600k/online.safetensors\"\n\
         [atn]\npreset = \"lean\"\nconditioned = true\n\
         [imitation]\nbuffer = 100\nholdout_states = 8\nholdout_every = 20\n\
         [dqn]\ntotal_steps = 100000\nlearning_starts = 20\nreward = \"centre\"\ntrain_freq = 2\n\
         batch_size = 8\nlog_every = 20\ncheckpoint_every = 100000\nthreads = 1\ndevice = \"cpu\"\n",
    )
    .unwrap();
    let out = d.join("stdout");
    let child = bin()
        .current_dir(common_py::repo())
        .args(["train-atn", "--config"])
        .arg(&cfg)
        .arg("--run-dir")
        .arg(&r)
        .arg("--no-progress")
        .stdout(std::fs::File::create(&out).unwrap())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The settings are the first file a run writes; the stop handler is in place before.
    wait_for("no atn.toml", 120, || r.join("atn.toml").exists());
    signal(&child, "-TERM");
    let (rc, err) = wait_exit(child, 120);
    let said = std::fs::read_to_string(&out).unwrap();
    assert_eq!(rc, 130, "{said}{err}");
    assert!(
        said.contains("interrupted (checkpoint written)"),
        "nothing said: {said}{err}"
    );
    let (rc, err) = run(bin()
        .current_dir(common_py::repo())
        .args(["train-atn", "--resume"])
        .arg(&r)
        .args(["--total-steps", "30", "--no-progress"]));
    assert_eq!(rc, 0, "{err}");
    std::fs::remove_dir_all(d).ok();
}
