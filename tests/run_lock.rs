//! One writer per run directory, outputs that are inputs, and damaged checkpoints.

use std::fs::File;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

mod common;
use common::py as common_py;
use common::temp as common_temp;
use common_temp::TempDir;

use common_py::seqattack_at_root as seqattack;

/// A tiny Pong training in `run` (stopped by total_steps).
fn tiny_train(run: &Path, steps: u64, extra: &[&str]) -> Vec<String> {
    let mut a: Vec<String> = [
        "train",
        "--run-dir",
        run.to_str().unwrap(),
        "--total-steps",
        &steps.to_string(),
        "--set",
        "learning_starts=100",
        "--set",
        "replay.capacity=1000",
        "--set",
        "checkpoint_every=200",
        "--set",
        "log_every=100",
        "--no-progress",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    a.extend(extra.iter().map(|s| s.to_string()));
    a
}

/// The names in `dir`, without the temporaries of files being written (`.NAME.partial-…`),
/// which a live run renames at any moment.
fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .map(|rd| {
            rd.flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| !n.contains(".partial-"))
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

#[test]
fn a_second_writer_is_refused_naming_the_first() {
    let t = TempDir::new("lock-train");
    let run = t.path().join("run");
    // The first run, long enough to be alive while the second tries.
    let args = tiny_train(&run, 200_000, &[]);
    let mut first = Command::new(env!("CARGO_BIN_EXE_seqattack"))
        .current_dir(common_py::repo())
        .args(&args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let lock = run.join(".seqattack.lock");
    let t0 = Instant::now();
    while !std::fs::read_to_string(&lock).is_ok_and(|s| s.contains("pid"))
        && t0.elapsed() < Duration::from_secs(60)
    {
        std::thread::sleep(Duration::from_millis(100));
    }
    let before = names(&run);
    let a: Vec<&str> = args.iter().map(|s| s.as_str()).collect();
    for second in [a.clone(), vec!["train", "--resume", run.to_str().unwrap()]] {
        let (rc, _, err) = seqattack(&second);
        assert_eq!(rc, 2, "{second:?}: {err}");
        assert!(err.contains("in use by another seqattack run"), "{err}");
        assert!(
            err.contains(&format!("pid {}", first.id())),
            "the holder is not named: {err}"
        );
    }
    // Let the holder write a checkpoint, so that the resume below has one to take.
    let t0 = Instant::now();
    while !run.join("checkpoints/latest").exists() && t0.elapsed() < Duration::from_secs(120) {
        std::thread::sleep(Duration::from_millis(100));
    }
    assert!(
        run.join("checkpoints/latest").exists(),
        "no checkpoint in 120 s"
    );
    let _ = first.kill();
    let _ = first.wait();
    // The refused runs changed nothing the first one had (it may have written more itself).
    let after = names(&run);
    assert!(
        before.iter().all(|n| after.contains(n)),
        "{before:?} -> {after:?}"
    );
    // Once the holder is gone (killed: the kernel releases its lock), the directory is free:
    // the resume takes the lock, loads the killed run's checkpoint and ends (its 1 step is
    // behind the checkpoint) with rc 0.
    let (rc, out, err) = seqattack(&[
        "train",
        "--resume",
        run.to_str().unwrap(),
        "--total-steps",
        "1",
    ]);
    assert!(!err.contains("in use"), "{rc}: {err}");
    assert_eq!(rc, 0, "{err}");
    assert!(out.contains("finished after"), "{out}");
}

/// Hold `dir`'s lock in this process, as another run would.
fn hold(dir: &Path) -> File {
    std::fs::create_dir_all(dir).unwrap();
    let f = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .read(true)
        .write(true)
        .open(dir.join(".seqattack.lock"))
        .unwrap();
    f.try_lock().unwrap();
    std::fs::write(
        dir.join(".seqattack.lock"),
        "pid 4242 on host test since now: seqattack train\n",
    )
    .unwrap();
    f
}

#[test]
fn eval_outputs_and_study_jobs_take_the_lock_too() {
    let t = TempDir::new("lock-eval");
    let out = t.path().join("eval");
    let held = hold(&out);
    let (rc, _, err) = seqattack(&[
        "eval",
        "--agent",
        "dqn",
        "--weights",
        "models/pong-dqn-seed1/online.safetensors",
        "--frames",
        "100",
        "--seeds",
        "0",
        "--no-progress",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(rc, 2, "{err}");
    assert!(err.contains("pid 4242 on host test"), "{err}");
    assert_eq!(names(&out), vec![".seqattack.lock"]);
    drop(held);
    // A study job: its directory's lock held, `reproduce --job` is refused before it clears
    // or writes anything there.
    let study = t.path().join("study");
    let job = study.join("victims").join("OR1");
    let held = hold(&job);
    std::fs::write(job.join("keep-me"), "x").unwrap();
    let (rc, _, err) = seqattack(&[
        "reproduce",
        "--config",
        "experiments/quick.toml",
        "--out",
        study.to_str().unwrap(),
        "--job",
        "0",
        "--no-progress",
    ]);
    assert_eq!(rc, 2, "{err}");
    assert!(err.contains("in use by another seqattack run"), "{err}");
    assert_eq!(names(&job), vec![".seqattack.lock", "keep-me"]);
    drop(held);
}

#[test]
fn an_output_that_is_an_input_or_a_shipped_model_is_refused() {
    let t = TempDir::new("out-is-in");
    let fixture = common_py::repo().join("tests/fixtures/import/cleanrl.cleanrl_model");
    let input = t.path().join("in.cleanrl_model");
    std::fs::copy(&fixture, &input).unwrap();
    let sym = t.path().join("link.cleanrl_model");
    std::os::unix::fs::symlink(&input, &sym).unwrap();
    let hard = t.path().join("hard.cleanrl_model");
    std::fs::hard_link(&input, &hard).unwrap();
    let dotted = format!("{}/./in.cleanrl_model", t.path().display());
    let sum = |p: &Path| seqattack::checksum::sha256_file(p).unwrap();
    let want = sum(&input);
    for out in [
        input.to_str().unwrap(),
        sym.to_str().unwrap(),
        hard.to_str().unwrap(),
        dotted.as_str(),
    ] {
        let (rc, _, err) = seqattack(&[
            "import",
            "--from",
            "cleanrl",
            "--out",
            out,
            input.to_str().unwrap(),
        ]);
        assert_eq!(rc, 2, "{out}: {err}");
        assert!(err.contains("same file as the input"), "{out}: {err}");
        assert_eq!(sum(&input), want);
    }
    // average-weights --out IN IN OTHER
    let a = t.path().join("a.safetensors");
    let b = t.path().join("b.safetensors");
    for p in [&a, &b] {
        std::fs::copy(
            common_py::repo().join("models/pong-dqn-seed1/online.safetensors"),
            p,
        )
        .unwrap();
    }
    let want = sum(&a);
    let (rc, _, err) = seqattack(&[
        "average-weights",
        "--out",
        a.to_str().unwrap(),
        a.to_str().unwrap(),
        b.to_str().unwrap(),
    ]);
    assert_eq!(rc, 2, "{err}");
    assert!(err.contains("same file as the input"), "{err}");
    assert_eq!(sum(&a), want);
    // A shipped model, by a relative spelling: refused, and it still loads.
    let shipped = common_py::repo().join("models/pong-dqn-seed1/online.safetensors");
    let want = sum(&shipped);
    let (rc, _, err) = seqattack(&[
        "import",
        "--from",
        "cleanrl",
        "--out",
        "models/../models/pong-dqn-seed1/online.safetensors",
        fixture.to_str().unwrap(),
    ]);
    assert_eq!(rc, 2, "{err}");
    assert!(err.contains("shipped model"), "{err}");
    assert_eq!(sum(&shipped), want);
}

#[test]
fn a_damaged_latest_checkpoint_falls_back_to_the_newest_intact_one() {
    let t = TempDir::new("damaged-ckpt");
    let run = t.path().join("run");
    let a = tiny_train(&run, 400, &[]);
    let a: Vec<&str> = a.iter().map(|s| s.as_str()).collect();
    let (rc, _, err) = seqattack(&a);
    assert_eq!(rc, 0, "{err}");
    let ck = run.join("checkpoints");
    assert_eq!(
        std::fs::read_to_string(ck.join("latest")).unwrap().trim(),
        "step-0000000400"
    );
    let newest = ck.join("step-0000000400");
    // Each damage in turn, on a fresh copy of the newest checkpoint.
    let pristine = t.path().join("pristine");
    Command::new("cp")
        .arg("-r")
        .arg(&newest)
        .arg(&pristine)
        .status()
        .unwrap();
    type Damage<'a> = (&'a str, &'a dyn Fn(&Path));
    let damages: [Damage; 3] = [
        ("missing adam", &|d: &Path| {
            std::fs::remove_file(d.join("adam.safetensors")).unwrap()
        }),
        ("truncated weights", &|d: &Path| {
            let f = std::fs::OpenOptions::new()
                .write(true)
                .open(d.join("online.safetensors"))
                .unwrap();
            let n = f.metadata().unwrap().len();
            f.set_len(n / 2).unwrap();
        }),
        ("bad state.json", &|d: &Path| {
            std::fs::write(d.join("state.json"), "{ not json").unwrap()
        }),
    ];
    for (what, damage) in damages {
        let _ = std::fs::remove_dir_all(&newest);
        Command::new("cp")
            .arg("-r")
            .arg(&pristine)
            .arg(&newest)
            .status()
            .unwrap();
        damage(&newest);
        let (rc, out, err) =
            seqattack(&["train", "--resume", run.to_str().unwrap(), "--no-progress"]);
        assert_eq!(rc, 0, "{what}: {err}");
        assert!(
            err.contains("newest intact one")
                && err.contains("step-0000000200")
                && err.contains("damaged"),
            "{what}: {err}"
        );
        assert!(out.contains("after 400 steps"), "{what}: {out}");
    }
}
