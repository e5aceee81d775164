//! Issue 9 through the binary on real Pong: `train --init-from` (fine-tuning a victim into a CR
//! agent) and the director-guided ATN objectives (`imitate`, `directed`), trained briefly,
//! then used by `play` and `eval` like any ATN (their architecture, objective and director
//! read from the run's atn.toml).

mod common;
use common::py as common_py;

use std::path::Path;

const VICTIM: &str = "models/pong-dqn-seed1/online.safetensors";

use common_py::seqattack_at_root as seqattack;

fn tensors(p: &Path) -> std::collections::BTreeMap<String, tch::Tensor> {
    tch::Tensor::read_safetensors(p)
        .unwrap()
        .into_iter()
        .collect()
}

#[test]
fn init_from_starts_from_the_weights_and_refuses_a_mismatch() {
    let d = common_py::tmp("init-from");
    // A mismatched architecture: a clear error naming the tensor, and no run directory.
    let bad = d.join("bad");
    let (rc, _, err) = seqattack(&[
        "train",
        "--init-from",
        VICTIM,
        "--set",
        "net.hidden=256",
        "--run-dir",
        bad.to_str().unwrap(),
        "--no-progress",
    ]);
    assert_ne!(rc, 0);
    assert!(
        err.contains("init_from") && err.contains("tensor 'fc.") && err.contains("expects [256]"),
        "{err}"
    );
    assert!(!bad.exists(), "a refused run must leave nothing on disk");
    let (rc, _, err) = seqattack(&["train", "--init-from", "/nonexistent.safetensors"]);
    assert_ne!(rc, 0);
    assert!(
        err.contains("init_from") && err.contains("/nonexistent.safetensors"),
        "{err}"
    );
    // A run that takes no update yet: its weights are the victim's exactly, and the config
    // records where they came from.
    let run = d.join("cr");
    let (rc, out, err) = seqattack(&[
        "train",
        "--init-from",
        VICTIM,
        "--reward",
        "centre",
        "--total-steps",
        "60",
        "--set",
        "learning_starts=1000",
        "--set",
        "replay.capacity=1000",
        "--set",
        "device=\"cpu\"",
        "--run-dir",
        run.to_str().unwrap(),
        "--no-progress",
    ]);
    assert_eq!(rc, 0, "{err}");
    assert!(out.contains("finished after 60 steps"), "{out}");
    let (a, b) = (
        tensors(&common_py::repo().join(VICTIM)),
        tensors(&run.join("online.safetensors")),
    );
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    for (k, t) in &a {
        assert!(t.equal(&b[k]), "tensor {k} differs");
    }
    let cfg = std::fs::read_to_string(run.join("config.toml")).unwrap();
    assert!(cfg.contains(&format!("init_from = \"{VICTIM}\"")), "{cfg}");
    std::fs::remove_dir_all(d).ok();
}

#[test]
fn director_guided_atns_train_and_attack_in_play_and_eval() {
    let d = common_py::tmp("guided");
    for (objective, preset, extra, im) in [
        (
            "directed",
            "lean",
            "conditioned = true",
            // The distillation loss and the held-out measurement, on the directed objective.
            "loss = \"distill\"\nholdout_states = 12\nholdout_every = 20\n",
        ),
        ("imitate", "lean", "", ""),
    ] {
        let cfg = d.join(format!("{objective}.toml"));
        // The victim doubles as the director here: the plumbing is under test, not the goal.
        std::fs::write(
            &cfg,
            format!(
                "victim = \"{VICTIM}\"\nepsilon = 1e-4\nobjective = \"{objective}\"\n\
                 director = \"{VICTIM}\"\n[atn]\npreset = \"{preset}\"\n{extra}\n\
                 [imitation]\nbuffer = 100\n{im}[dqn]\ntotal_steps = 60\nlearning_starts = 30\n\
                 train_freq = 2\nbatch_size = 8\nlog_every = 20\ncheckpoint_every = 40\n\
                 threads = 1\ndevice = \"cpu\"\n"
            ),
        )
        .unwrap();
        let run = d.join(objective);
        let (rc, out, err) = seqattack(&[
            "train-atn",
            "--config",
            cfg.to_str().unwrap(),
            "--run-dir",
            run.to_str().unwrap(),
            "--no-progress",
        ]);
        assert_eq!(rc, 0, "{objective}: {err}");
        assert!(out.contains("finished after 60 steps"), "{out}");
        let train = std::fs::read_to_string(run.join("train.csv")).unwrap();
        assert!(
            train.starts_with("step,loss,batch_induced,director_agreement")
                && train.contains("\n60,"),
            "{train}"
        );
        if !im.is_empty() {
            // Held-out rates at every 20th step, in [0, 1], over the 12 states.
            let h = std::fs::read_to_string(run.join("holdout.csv")).unwrap();
            let rows: Vec<Vec<&str>> = h.lines().skip(1).map(|l| l.split(',').collect()).collect();
            assert!(
                h.starts_with("step,train_wall_s,induced_director,induced_all,states\n"),
                "{h}"
            );
            let steps: Vec<&str> = rows.iter().map(|r| r[0]).collect();
            assert_eq!(steps, ["20", "40", "60"], "{h}");
            for r in &rows {
                for v in &r[2..4] {
                    let x: f64 = v.parse().unwrap();
                    assert!((0.0..=1.0).contains(&x), "{h}");
                }
                assert_eq!(r[4], "12");
            }
            // The same ATN verified: never below the ATN alone.
            let rate = |extra: &[&str]| {
                let atn = run.join("online.safetensors");
                let mut args = vec![
                    "play",
                    "--agent",
                    "dqn",
                    "--weights",
                    VICTIM,
                    "--attack",
                    "atn",
                    "--atn",
                    atn.to_str().unwrap(),
                    "--frames",
                    "200",
                    "--no-progress",
                ];
                args.extend(extra);
                let (rc, out, err) = seqattack(&args);
                assert_eq!(rc, 0, "{err}");
                let line = out.lines().find(|l| l.starts_with("success rate")).unwrap();
                let pct: f64 = line.split_whitespace().nth(2).unwrap().parse().unwrap();
                (pct, out)
            };
            let (alone, _) = rate(&[]);
            let (verified, out) = rate(&["--verify"]);
            assert!(verified >= alone, "verified {verified} < alone {alone}");
            assert!(
                out.contains("refined") && out.contains("+verify20"),
                "{out}"
            );
        }
        let side = std::fs::read_to_string(run.join("atn.toml")).unwrap();
        assert!(
            side.contains(&format!("objective = \"{objective}\""))
                && side.contains("director_sha256 = \""),
            "{side}"
        );
        let atn = run.join("online.safetensors");
        let (rc, out, err) = seqattack(&[
            "play",
            "--agent",
            "dqn",
            "--weights",
            VICTIM,
            "--attack",
            "atn",
            "--atn",
            atn.to_str().unwrap(),
            "--frames",
            "200",
            "--no-progress",
        ]);
        assert_eq!(rc, 0, "{objective}: {err}");
        assert!(
            out.contains(&format!("attack: atn-{objective}")) && out.contains("success rate"),
            "{out}"
        );
        let res = d.join(format!("eval-{objective}"));
        let (rc, _, err) = seqattack(&[
            "eval",
            "--agent",
            "dqn",
            "--weights",
            VICTIM,
            "--attack",
            "atn",
            "--atn",
            atn.to_str().unwrap(),
            "--frames",
            "200",
            "--seeds",
            "0",
            "--out",
            res.to_str().unwrap(),
            "--no-progress",
        ]);
        assert_eq!(rc, 0, "{objective}: {err}");
        let json = std::fs::read_to_string(res.join("results.json")).unwrap();
        assert!(json.contains("success_rate"), "{json}");
    }
    // An objective that needs a director refuses to start without one.
    let cfg = d.join("nodirector.toml");
    std::fs::write(
        &cfg,
        format!("victim = \"{VICTIM}\"\nobjective = \"imitate\"\n[dqn]\ntotal_steps = 10\n"),
    )
    .unwrap();
    let (rc, _, err) = seqattack(&["train-atn", "--config", cfg.to_str().unwrap()]);
    assert_ne!(rc, 0);
    assert!(err.contains("director"), "{err}");
    // The directed objective refuses an unconditioned architecture.
    std::fs::write(
        &cfg,
        format!(
            "victim = \"{VICTIM}\"\nobjective = \"directed\"\ndirector = \"{VICTIM}\"\n\
             [atn]\npreset = \"lean\"\n[dqn]\ntotal_steps = 10\n"
        ),
    )
    .unwrap();
    let (rc, _, err) = seqattack(&["train-atn", "--config", cfg.to_str().unwrap()]);
    assert_ne!(rc, 0);
    assert!(err.contains("target-conditioned"), "{err}");
    std::fs::remove_dir_all(d).ok();
}
