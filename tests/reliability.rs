//! The newer surfaces, used as a careless or hostile user would: generated Slurm scripts, a
//! study's `set` lists, validation before any work, numeric bounds, odd paths, signals. Each
//! refusal exits 2 naming the field, file or limit, and leaves nothing behind.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

mod common;
use common::py as common_py;
use common::temp as common_temp;
use common_temp::TempDir;

/// Run the binary in `cwd`: (exit code, stdout, stderr).
fn run_in(cwd: &Path, args: &[&str]) -> (i32, String, String) {
    common_py::seqattack_in(cwd, args)
}

/// The quick study without given weights (so it validates from any directory), with `edit`
/// applied to its text.
fn study_config(dir: &Path, edit: impl Fn(String) -> String) -> std::path::PathBuf {
    let text = std::fs::read_to_string(common_py::repo().join("experiments/quick.toml")).unwrap();
    let text = text.replace(
        "weights = [\"models/pong-dqn-seed1/online.safetensors\"]\n",
        "",
    );
    let p = dir.join("study.toml");
    std::fs::write(&p, edit(text)).unwrap();
    p
}

#[test]
fn slurm_scripts_hold_no_line_a_value_can_create() {
    let t = TempDir::new("slurm-inject");
    let marker = t.path().join("PWNED");
    // A working directory and a --slurm directory whose names carry a newline and a command.
    let evil = format!("a\ntouch {}\nb", marker.display());
    let cwd = t.path().join(&evil);
    std::fs::create_dir_all(&cwd).unwrap();
    let cfg = study_config(t.path(), |s| s);
    let cfg_s = cfg.to_str().unwrap();
    let (rc, _, err) = run_in(&cwd, &["reproduce", "--config", cfg_s, "--slurm", "s"]);
    assert_eq!(rc, 2, "{err}");
    assert!(
        err.contains("working directory") && err.contains("Slurm"),
        "{err}"
    );
    assert!(!cwd.join("s").exists(), "scripts were written");
    let sdir = t.path().join(&evil).join("slurm");
    let (rc, _, err) = run_in(
        t.path(),
        &[
            "reproduce",
            "--config",
            cfg_s,
            "--slurm",
            sdir.to_str().unwrap(),
        ],
    );
    assert_eq!(rc, 2, "{err}");
    assert!(err.contains("--slurm directory"), "{err}");
    for bad in ["%j", "back\\slash", "quote\"d"] {
        let d = t.path().join(bad);
        let (rc, _, err) = run_in(
            t.path(),
            &[
                "reproduce",
                "--config",
                cfg_s,
                "--slurm",
                d.to_str().unwrap(),
            ],
        );
        assert_eq!(rc, 2, "{bad}: {err}");
        assert!(!d.exists(), "{bad}: created");
    }
    // An output directory or an sbatch option with a control character.
    for args in [
        vec!["--out", "o\nut"],
        vec!["--slurm-sbatch=--time=1\r--wrap=x"],
    ] {
        let mut a = vec!["reproduce", "--config", cfg_s, "--slurm", "fine"];
        a.extend(args.iter().copied());
        let (rc, _, err) = run_in(t.path(), &a);
        assert_eq!(rc, 2, "{args:?}: {err}");
        assert!(err.contains("control character"), "{args:?}: {err}");
    }
    assert!(!marker.exists());
    // A path with spaces is fine: every line is a shebang, a comment, a directive, the job list
    // or the one exec line, and bash runs the scripts without executing anything else.
    let cwd = t.path().join("with space");
    std::fs::create_dir_all(&cwd).unwrap();
    let (rc, out, err) = run_in(&cwd, &["reproduce", "--config", cfg_s, "--slurm", "s d"]);
    assert_eq!(rc, 0, "{err}");
    assert!(out.contains("submit with"), "{out}");
    let sdir = cwd.join("s d");
    let mut scripts = 0;
    for e in std::fs::read_dir(&sdir).unwrap().flatten() {
        let p = e.path();
        if p.extension().is_some_and(|x| x == "sbatch") {
            scripts += 1;
            let text = std::fs::read_to_string(&p).unwrap();
            for line in text.lines() {
                assert!(
                    line.starts_with("#!/bin/bash")
                        || line.starts_with("# seqattack study")
                        || line.starts_with("# exec:")
                        || line.starts_with("#SBATCH --")
                        || line.starts_with("JOBS=(")
                        || line.starts_with("exec '"),
                    "{}: unexpected line {line:?}",
                    p.display()
                );
            }
            assert!(text.contains("#SBATCH --chdir=\""), "{text}");
            assert!(text.contains("#SBATCH --requeue"), "{text}");
        }
    }
    assert!(scripts >= 3);
    // submit.sh with a stub sbatch that records its arguments.
    let bin = t.path().join("bin");
    std::fs::create_dir_all(&bin).unwrap();
    let log = t.path().join("sbatch.log");
    std::fs::write(
        bin.join("sbatch"),
        format!(
            "#!/bin/bash\nprintf '%s\\n' \"$@\" >> '{}'\necho 42\n",
            log.display()
        ),
    )
    .unwrap();
    Command::new("chmod")
        .arg("+x")
        .arg(bin.join("sbatch"))
        .status()
        .unwrap();
    let o = Command::new("bash")
        .arg(sdir.join("submit.sh"))
        .env(
            "PATH",
            format!("{}:{}", bin.display(), std::env::var("PATH").unwrap()),
        )
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let calls = std::fs::read_to_string(&log).unwrap();
    assert_eq!(calls.matches("--parsable").count(), scripts, "{calls}");
    assert!(calls.contains("--dependency=afterok:42"), "{calls}");
    assert!(!marker.exists());
}

#[test]
fn a_study_set_list_cannot_change_what_the_study_owns() {
    let t = TempDir::new("owned-sets");
    let cases: &[(&str, &str, &str, &str)] = &[
        // (the table's set line to replace, the new entry, field, owned key)
        ("[atn]\n", "epsilon=1e-3", "atn.set", "epsilon"),
        (
            "[atn]\n",
            "victim=\\\"models/x.safetensors\\\"",
            "atn.set",
            "victim",
        ),
        (
            "[atn]\n",
            "dqn.reward=\\\"original\\\"",
            "atn.set",
            "dqn.reward",
        ),
        ("[atn]\n", " dqn.seed =5", "atn.set", "dqn.seed"),
        ("[atn]\n", "dqn={}", "atn.set", "dqn.reward"),
        ("[atn]\n", "director=\\\"x\\\"", "atn.set", "director"),
        ("[cr]\n", "reward=\\\"original\\\"", "cr.set", "reward"),
        ("[[victims]]\n", "seed=4", "victims 'OR' set", "seed"),
    ];
    for (table, entry, field, key) in cases {
        let cfg = study_config(t.path(), |s| {
            // Put the entry first in that table's set list.
            let at = s.find(table).unwrap();
            let set = at + s[at..].find("set = [").unwrap() + "set = [".len();
            format!("{}\"{entry}\", {}", &s[..set], &s[set..])
        });
        let out = t.path().join("out");
        let (rc, _, err) = run_in(
            t.path(),
            &[
                "reproduce",
                "--config",
                cfg.to_str().unwrap(),
                "--out",
                out.to_str().unwrap(),
                "--list",
            ],
        );
        assert_eq!(rc, 2, "{entry}: {err}");
        assert!(
            err.contains(field) && err.contains(&format!("would change {key}")),
            "{entry}: {err}"
        );
        assert!(!out.exists());
    }
    // Fields the study does not own pass (imitation.director_epsilon is not `director`).
    let cfg = study_config(t.path(), |s| {
        s.replace(
            "set = [\"dqn.total_steps=200\"",
            "set = [\"imitation.director_epsilon=0.1\", \"dqn.total_steps=200\"",
        )
    });
    let (rc, _, err) = run_in(
        t.path(),
        &["reproduce", "--config", cfg.to_str().unwrap(), "--list"],
    );
    assert_eq!(rc, 0, "{err}");
}

#[test]
fn refusals_come_before_any_work_and_leave_nothing() {
    let t = TempDir::new("before-work");
    // A victim family with no seeds and no weights.
    let cfg = study_config(t.path(), |s| s.replace("seeds = [1]\n", "seeds = []\n"));
    let out = t.path().join("study-out");
    let started = Instant::now();
    let (rc, _, err) = run_in(
        t.path(),
        &[
            "reproduce",
            "--config",
            cfg.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ],
    );
    assert_eq!(rc, 2, "{err}");
    assert!(
        err.contains("family 'OR' has no seeds and no weights"),
        "{err}"
    );
    assert!(started.elapsed() < Duration::from_secs(20));
    assert!(!out.exists());
    // Eval conditions named like the evaluation's own output files.
    let w = common_py::repo().join("models/pong-dqn-seed1/online.safetensors");
    for name in [
        "summary.csv",
        "spec.toml",
        "results.json",
        ".hidden",
        "fig5.png",
    ] {
        let spec = t.path().join("spec.toml.in");
        std::fs::write(
            &spec,
            format!(
                "[protocol]\nframes = 100\nseeds = [0]\ncurve_every = 100\n\n[[condition]]\nname = \"{name}\"\nattack = \"none\"\nepsilon = 0.0\n\n[[condition.agents]]\nlabel = \"V\"\nweights = \"{}\"\n",
                w.display()
            ),
        )
        .unwrap();
        let out = t.path().join("eval-out");
        let (rc, _, err) = run_in(
            t.path(),
            &[
                "eval",
                "--spec",
                spec.to_str().unwrap(),
                "--out",
                out.to_str().unwrap(),
                "--no-progress",
            ],
        );
        assert_eq!(rc, 2, "{name}: {err}");
        assert!(err.contains("taken by a file"), "{name}: {err}");
        assert!(!out.exists(), "{name}: created the output");
    }
    // demo --policy given an ATN's weights: refused before the clean GIF is written.
    let gif = t.path().join("demo").join("pong.gif");
    let (rc, _, err) = run_in(
        &common_py::repo(),
        &[
            "demo",
            "--frames",
            "200",
            "--policy",
            "models/atn-directed-cr600k-centre-eps1e-4/online.safetensors",
            "--gif",
            gif.to_str().unwrap(),
        ],
    );
    assert_eq!(rc, 2, "{err}");
    assert!(!gif.exists(), "the clean GIF was written first");
}

#[test]
fn numbers_past_their_bounds_are_refused_naming_the_field() {
    let t = TempDir::new("bounds");
    let victim = "models/pong-dqn-seed1/online.safetensors";
    let repo = common_py::repo();
    for (args, want) in [
        (
            vec![
                "probe",
                "--victim",
                victim,
                "--states",
                "18446744073709551615",
            ],
            "--states",
        ),
        (
            vec!["probe", "--victim", victim, "--states", "100000000"],
            "--states",
        ),
        (
            vec![
                "probe",
                "--victim",
                victim,
                "--every",
                "18446744073709551615",
            ],
            "--every",
        ),
        (
            vec![
                "probe", "--victim", victim, "--states", "20000", "--every", "10000",
            ],
            "at most 10 000 000",
        ),
    ] {
        let t0 = Instant::now();
        let (rc, _, err) = run_in(&repo, &args);
        assert_eq!(rc, 2, "{args:?}: {err}");
        assert!(err.contains(want), "{args:?}: {err}");
        assert!(t0.elapsed() < Duration::from_secs(20), "{args:?}");
    }
    for (set, field) in [
        ("replay.capacity=1000000000000", "replay.capacity"),
        ("batch_size=10000000", "batch_size"),
        ("net.hidden=100000000", "net.hidden"),
        ("total_steps=100000000000000", "total_steps"),
    ] {
        let run = t.path().join("run");
        let (rc, _, err) = run_in(
            &repo,
            &["train", "--run-dir", run.to_str().unwrap(), "--set", set],
        );
        assert_eq!(rc, 2, "{set}: {err}");
        assert!(
            err.contains(field) && err.contains("at most"),
            "{set}: {err}"
        );
        assert!(!run.exists(), "{set}: created the run directory");
    }
    // plot-curve on returns near the largest double: refused at once, not a hang.
    let run = t.path().join("log");
    std::fs::create_dir_all(&run).unwrap();
    std::fs::write(
        run.join("episodes.csv"),
        "step,return_o,return_c\n1,1.7e308,0\n2,-1.7e308,1\n",
    )
    .unwrap();
    let t0 = Instant::now();
    let (rc, _, err) = run_in(
        t.path(),
        &[
            "plot-curve",
            "--run-dir",
            run.to_str().unwrap(),
            "--out",
            t.path().join("c").to_str().unwrap(),
        ],
    );
    assert_eq!(rc, 2, "{err}");
    assert!(err.contains("return_o") && err.contains("line 2"), "{err}");
    assert!(t0.elapsed() < Duration::from_secs(20));
    assert!(!t.path().join("c.png").exists());
}

#[test]
fn a_non_utf8_path_is_named_as_such() {
    use std::os::unix::ffi::OsStrExt;
    let t = TempDir::new("non-utf8");
    let name = std::ffi::OsStr::from_bytes(b"w\xff.safetensors");
    let p = t.path().join(name);
    std::fs::copy(
        common_py::repo().join("models/pong-dqn-seed1/online.safetensors"),
        &p,
    )
    .unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_seqattack"))
        .args(["play", "--agent", "dqn", "--weights"])
        .arg(&p)
        .args(["--frames", "10"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("not valid UTF-8"), "{err}");
    assert!(!err.contains("does not exist"), "{err}");
}

#[test]
fn sigterm_during_reproduce_checkpoints_and_exits_130() {
    let t = TempDir::new("sigterm-reproduce");
    let cfg = study_config(t.path(), |s| {
        s.replacen("total_steps=300", "total_steps=200000", 1)
    });
    let out = t.path().join("out");
    let child = Command::new(env!("CARGO_BIN_EXE_seqattack"))
        .current_dir(t.path())
        .args([
            "reproduce",
            "--config",
            cfg.to_str().unwrap(),
            "--no-progress",
        ])
        .arg("--out")
        .arg(&out)
        .args(["--job", "0"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Wait until the training is under way (its log exists), then stop it as Slurm would.
    let log = out.join("victims").join("OR1").join("train.csv");
    let t0 = Instant::now();
    while !log.exists() && t0.elapsed() < Duration::from_secs(120) {
        std::thread::sleep(Duration::from_millis(200));
    }
    assert!(log.exists(), "the job never started");
    Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    let o = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(130), "{err}");
    let ck = out
        .join("victims")
        .join("OR1")
        .join("checkpoints")
        .join("latest");
    assert!(ck.is_file(), "no checkpoint at SIGTERM: {err}");
}
