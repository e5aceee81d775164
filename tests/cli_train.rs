//! `train` and `train-atn` on real Pong through the binary: a killed run resumes; an ATN run
//! on a victim checkpoint logs r^O and r^C, checkpoints and resumes.

mod common;
use common::py as common_py;

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_seqattack"))
}

fn ok(c: &mut Command) -> String {
    let o = c.output().unwrap();
    assert!(
        o.status.success(),
        "{:?} failed:\n{}",
        c,
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

#[test]
fn killed_training_resumes_and_atn_trains_on_its_checkpoint() {
    let d = common_py::tmp("cli-train");
    let run = d.join("victim");
    // Collection is fast before learning starts: kill the run after its first checkpoint.
    let mut child = bin()
        .args([
            "train",
            "--run-dir",
            run.to_str().unwrap(),
            "--total-steps",
            "4000",
            "--no-progress",
        ])
        .args([
            "--set",
            "learning_starts=3800",
            "--set",
            "checkpoint_every=1000",
            "--set",
            "replay.capacity=5000",
        ])
        .args(["--set", "device=\"cpu\""])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let t = Instant::now();
    while !run.join("checkpoints/latest").exists() {
        assert!(
            t.elapsed() < Duration::from_secs(120),
            "no checkpoint after 120 s"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let out = ok(bin().args(["train", "--resume", run.to_str().unwrap(), "--no-progress"]));
    assert!(out.contains("finished after 4000 steps"), "{out}");
    let episodes = std::fs::read_to_string(run.join("episodes.csv")).unwrap();
    assert!(
        episodes.starts_with("step,episode,frames,return_o,return_c"),
        "{episodes}"
    );

    // An ATN through that victim, for r^C.
    let atn = d.join("atn");
    let victim = run.join("online.safetensors");
    let common = [
        "--set",
        "dqn.learning_starts=100",
        "--set",
        "dqn.checkpoint_every=100",
        "--set",
        "dqn.replay.capacity=1000",
        "--set",
        "dqn.log_every=50",
        "--no-progress",
    ];
    let out = ok(bin()
        .args([
            "train-atn",
            "--victim",
            victim.to_str().unwrap(),
            "--reward",
            "centre",
            "--epsilon",
            "1e-4",
        ])
        .args([
            "--run-dir",
            atn.to_str().unwrap(),
            "--total-steps",
            "160",
            "--device",
            "cpu",
        ])
        .args(common));
    assert!(out.contains("finished after 160 steps"), "{out}");
    let train = std::fs::read_to_string(atn.join("train.csv")).unwrap();
    assert!(
        train.lines().count() >= 4 && train.contains("\n150,"),
        "{train}"
    );
    assert!(atn.join("checkpoints/latest").exists() && atn.join("atn.toml").exists());
    // Resume with a larger budget: the replay memory (not saved here) refills for
    // learning_starts steps, then the ATN learns again (updates continue, weights change).
    let updates = |csv: &str, step: &str| -> u64 {
        let head: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
        let col = head.iter().position(|h| *h == "updates").unwrap();
        let row = csv
            .lines()
            .find(|l| l.starts_with(&format!("{step},")))
            .unwrap_or_else(|| panic!("no row {step} in\n{csv}"));
        row.split(',').nth(col).unwrap().parse().unwrap()
    };
    let before = updates(&train, "150");
    let weights_before = std::fs::read(atn.join("online.safetensors")).unwrap();
    let out = ok(bin()
        .args([
            "train-atn",
            "--resume",
            atn.to_str().unwrap(),
            "--total-steps",
            "400",
        ])
        .args(common));
    assert!(out.contains("finished after 400 steps"), "{out}");
    let train = std::fs::read_to_string(atn.join("train.csv")).unwrap();
    let after = updates(&train, "400");
    assert!(
        after >= before + 20,
        "updates {before} at step 150, {after} at 400: the resumed run must learn"
    );
    assert_ne!(
        std::fs::read(atn.join("online.safetensors")).unwrap(),
        weights_before,
        "the resumed run left the ATN unchanged"
    );
    // The ATN plays against the victim through `play`.
    let out = ok(bin()
        .args([
            "play",
            "--agent",
            "dqn",
            "--weights",
            victim.to_str().unwrap(),
            "--attack",
            "atn",
        ])
        .args([
            "--atn",
            atn.join("online.safetensors").to_str().unwrap(),
            "--epsilon",
            "1e-4",
            "--frames",
            "400",
            "--no-progress",
        ]));
    assert!(
        out.contains("r_o") && out.contains("r_c") && out.contains("max ||d||_2"),
        "{out}"
    );
    std::fs::remove_dir_all(d).ok();
}

/// Issue 41 item 10: a real-Pong training (sticky actions on, so the emulator's and the
/// repeat draws' states are part of what must survive) killed with SIGKILL between two
/// checkpoints and resumed ends with the same weights, byte for byte, and the same episode
/// log as a straight run of the same config.
#[test]
fn a_killed_real_pong_training_resumes_bit_for_bit() {
    let d = common_py::tmp("cli-resume-bits");
    let args = |run: &std::path::Path| {
        let mut c = bin();
        c.args(["train", "--run-dir", run.to_str().unwrap()])
            .args(["--total-steps", "1500", "--no-progress"])
            .args([
                "--set",
                "learning_starts=200",
                "--set",
                "checkpoint_every=500",
            ])
            .args(["--set", "replay.capacity=2000", "--set", "save_replay=true"])
            .args(["--set", "log_every=100", "--set", "threads=1"])
            .args([
                "--set",
                "env.sticky_actions=0.25",
                "--set",
                "device=\"cpu\"",
            ]);
        c
    };
    let straight = d.join("straight");
    ok(&mut args(&straight));
    let killed = d.join("killed");
    let mut child = args(&killed)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let latest = killed.join("checkpoints/latest");
    let t = Instant::now();
    while !std::fs::read_to_string(&latest).is_ok_and(|s| s.trim() == "step-0000000500") {
        assert!(
            t.elapsed() < Duration::from_secs(300),
            "no checkpoint at step 500 after 300 s"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    // Past the checkpoint, mid-way to the next one.
    std::thread::sleep(Duration::from_millis(500));
    assert!(
        child.try_wait().unwrap().is_none(),
        "the run ended before it could be killed"
    );
    child.kill().unwrap();
    child.wait().unwrap();
    assert_eq!(
        std::fs::read_to_string(&latest).unwrap().trim(),
        "step-0000000500"
    );
    let out = ok(bin().args([
        "train",
        "--resume",
        killed.to_str().unwrap(),
        "--no-progress",
    ]));
    assert!(out.contains("finished after 1500 steps"), "{out}");
    assert!(
        std::fs::read(straight.join("online.safetensors")).unwrap()
            == std::fs::read(killed.join("online.safetensors")).unwrap(),
        "the weights of the killed and resumed run differ from the straight run's"
    );
    // Each episode once, with the same returns (the columns before the wall-clock ones).
    let rows = |run: &std::path::Path| -> Vec<String> {
        std::fs::read_to_string(run.join("episodes.csv"))
            .unwrap()
            .lines()
            .map(|l| l.split(',').take(5).collect::<Vec<_>>().join(","))
            .collect()
    };
    let episodes = rows(&straight);
    assert!(episodes.len() >= 2, "no episode ended: {episodes:?}");
    assert_eq!(episodes, rows(&killed));
    std::fs::remove_dir_all(d).ok();
}
