//! Issue 14, bring your own victim: CleanRL and Stable-Baselines3 checkpoints (made with
//! PyTorch by `scripts/make_import_fixtures.py`, committed under `tests/fixtures/import`, and
//! made afresh here when the venv has the full PyTorch wheel and SB3) import into Q-networks
//! whose outputs equal PyTorch's; a pickle with anything but tensors is refused without being
//! run; wrong architectures are named; an imported victim plays and is attacked end to end
//! with the preprocessing its codebase used.

mod common;
use common::py as common_py;

use std::path::{Path, PathBuf};
use std::process::Command;

use seqattack::attack::atn::Victim;
use seqattack::env::Preprocess;
use seqattack::nets::qnet::obs_to_tensor;
use seqattack::npy::{get, read_npz};

fn fixtures() -> PathBuf {
    common_py::repo().join("tests/fixtures/import")
}

use common_py::seqattack_at_root as seqattack;

fn import(from: &str, ckpt: &Path, out: &Path) -> (i32, String, String) {
    seqattack(&[
        "import",
        "--from",
        from,
        ckpt.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ])
}

/// Import both checkpoints of `dir` and compare our Q-values with PyTorch's.
fn check_q_values(dir: &Path, out: &Path) {
    let m = read_npz(&dir.join("reference.npz")).unwrap();
    let (obs, shape) = get::<u8>(&m, "obs").unwrap();
    assert_eq!(shape, vec![5, 4, 84, 84]);
    for (from, file, key, pre) in [
        (
            "cleanrl",
            "cleanrl.cleanrl_model",
            "q_cleanrl",
            Preprocess::ResizeThenGrey,
        ),
        ("sb3", "sb3.zip", "q_sb3", Preprocess::GreyThenResize),
    ] {
        let dest = out.join(format!("{from}.safetensors"));
        let (rc, stdout, err) = import(from, &dir.join(file), &dest);
        assert_eq!(rc, 0, "{from}: {err}");
        assert!(
            stdout.contains("c1.weight") && stdout.contains("out.bias"),
            "{stdout}"
        );
        let (q_ref, _) = get::<f32>(&m, key).unwrap();
        let v = Victim::load(&dest, 6, tch::Device::Cpu).unwrap();
        let q = tch::no_grad(|| {
            seqattack::dqn::QFunction::q_values(&v, &obs_to_tensor(&obs, 5, tch::Device::Cpu))
        });
        let q: Vec<f32> = Vec::try_from(q.flatten(0, -1)).unwrap();
        let worst = q
            .iter()
            .zip(&q_ref)
            .map(|(a, b)| (a - b).abs())
            .fold(0f32, f32::max);
        assert!(worst <= 1e-5, "{from}: max |Q_ours - Q_pytorch| = {worst}");
        // The Q-values are not trivially equal (e.g. all zero).
        assert!(
            q_ref.iter().any(|x| x.abs() > 1e-3),
            "{from}: degenerate reference"
        );
        assert_eq!(seqattack::import::preprocess_of(&dest).unwrap(), pre);
    }
}

#[test]
fn imported_q_values_equal_pytorch() {
    let out = common_py::tmp("import-q");
    check_q_values(&fixtures(), &out);
    // With the full PyTorch wheel and SB3 in the venv, make the checkpoints afresh too.
    let py = seqattack::bench::python();
    let full = Command::new(&py)
        .args(["-c", "import torch, stable_baselines3"])
        .output()
        .is_ok_and(|o| o.status.success());
    if full {
        let fresh = out.join("fresh");
        common_py::run_script("make_import_fixtures.py", &[fresh.to_str().unwrap()]);
        check_q_values(&fresh, &out);
    } else {
        println!(
            "note: the venv's PyTorch does not import (lean libtorch route), so the committed fixtures were used; SEQATTACK_TORCH=full makes them afresh"
        );
    }
    std::fs::remove_dir_all(out).ok();
}

#[test]
fn a_pickle_with_a_non_tensor_object_is_refused_without_running_it() {
    let d = common_py::tmp("import-evil");
    let out = d.join("evil.safetensors");
    // The payload would `touch seqattack-pwned` in the working directory.
    let o = Command::new(env!("CARGO_BIN_EXE_seqattack"))
        .current_dir(&d)
        .args(["import", "--from", "cleanrl"])
        .arg(fixtures().join("evil.pt"))
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("posix.system") && err.contains("refusing"),
        "{err}"
    );
    assert!(!d.join("seqattack-pwned").exists(), "the payload ran");
    assert!(!out.exists(), "a refused import wrote its output");
    std::fs::remove_dir_all(d).ok();
}

#[test]
fn architecture_mismatches_name_the_tensor() {
    let d = common_py::tmp("import-arch");
    let out = d.join("x.safetensors");
    for (file, from, needles) in [
        (
            "8-actions.cleanrl_model",
            "cleanrl",
            vec!["network.9.weight", "8 actions", "6"],
        ),
        (
            "dueling.cleanrl_model",
            "cleanrl",
            vec!["value.weight", "dueling"],
        ),
        (
            "small-torso.cleanrl_model",
            "cleanrl",
            vec!["network.0.weight", "[16, 4, 8, 8]", "[32, 4, 8, 8]"],
        ),
        ("sb3.zip", "cleanrl", vec!["--from sb3"]),
        ("cleanrl.cleanrl_model", "sb3", vec!["--from cleanrl"]),
        ("reference.npz", "cleanrl", vec!["data.pkl"]),
    ] {
        let (rc, _, err) = import(from, &fixtures().join(file), &out);
        assert_eq!(rc, 2, "{file}: {err}");
        for n in needles {
            assert!(err.contains(n), "{file}: message lacks '{n}':\n{err}");
        }
        assert!(!out.exists(), "{file}: a refused import wrote its output");
    }
    // An environment whose wrappers we do not reproduce.
    let (rc, _, err) = seqattack(&[
        "import",
        "--from",
        "sb3",
        fixtures().join("sb3.zip").to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--env-id",
        "ALE/Pong-v5",
    ]);
    assert_eq!(rc, 2);
    assert!(err.contains("sticky actions"), "{err}");
    std::fs::remove_dir_all(d).ok();
}

#[test]
fn an_imported_victim_plays_and_is_attacked_end_to_end() {
    let d = common_py::tmp("import-e2e");
    let victim = d.join("cleanrl.safetensors");
    let (rc, _, err) = import(
        "cleanrl",
        &fixtures().join("cleanrl.cleanrl_model"),
        &victim,
    );
    assert_eq!(rc, 0, "{err}");
    let v = victim.to_str().unwrap();
    let (rc, out, err) = seqattack(&[
        "play",
        "--agent",
        "dqn",
        "--weights",
        v,
        "--frames",
        "400",
        "--no-progress",
    ]);
    assert_eq!(rc, 0, "{err}");
    assert!(out.contains("400 frames"), "{out}");
    let run = d.join("atn");
    let (rc, out, err) = seqattack(&[
        "train-atn",
        "--victim",
        v,
        "--reward",
        "centre",
        "--epsilon",
        "1e-4",
        "--run-dir",
        run.to_str().unwrap(),
        "--total-steps",
        "120",
        "--device",
        "cpu",
        "--set",
        "dqn.learning_starts=60",
        "--set",
        "dqn.replay.capacity=500",
        "--set",
        "dqn.log_every=40",
        "--no-progress",
    ]);
    assert_eq!(rc, 0, "{err}");
    assert!(out.contains("finished after 120 steps"), "{out}");
    assert!(err.contains("ResizeThenGrey"), "{err}");
    let side = std::fs::read_to_string(run.join("atn.toml")).unwrap();
    assert!(side.contains("preprocess = \"resize-then-grey\""), "{side}");
    let (rc, out, err) = seqattack(&[
        "play",
        "--agent",
        "dqn",
        "--weights",
        v,
        "--attack",
        "atn",
        "--atn",
        run.join("online.safetensors").to_str().unwrap(),
        "--epsilon",
        "1e-4",
        "--frames",
        "200",
        "--no-progress",
    ]);
    assert_eq!(rc, 0, "{err}");
    assert!(out.contains("||d||"), "{out}");
    std::fs::remove_dir_all(d).ok();
}
