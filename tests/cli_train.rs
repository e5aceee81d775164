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
