//! `seqattack export`: the TorchScript attack computes what `play --attack atn` computes (max
//! abs difference ≤ 1e-6 on observations of real play, any batch size), the exported victim
//! gives the native Q-values, and the archive carries its metadata. The Gymnasium example runs
//! only with the full torch wheel: `cargo test --release --test export -- --ignored` with
//! `SEQATTACK_PYTHON` (or the venv) providing torch; it is `#[ignore]`d otherwise, so a
//! missing torch shows as ignored, never as passed.

mod common;
use common::run;
use common::temp;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::rc::Rc;

use seqattack::atn_run::load_attack;
use seqattack::attack::Budget;
use seqattack::attack::atn::Victim;
use seqattack::dqn::QFunction;
use seqattack::env::{AtariConfig, AtariEnv, OBS_LEN, STACK};
use seqattack::nets::atn::AtnConfig;
use seqattack::nets::qnet::obs_to_tensor;
use tch::{CModule, Device, IValue, Tensor};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

const VICTIM: &str = "models/pong-dqn-seed1/online.safetensors";

/// `n` observations of the shipped victim's clean play (every 5th agent step, seed 3).
fn observations(n: usize) -> Tensor {
    let victim = Victim::load(&root().join(VICTIM), 6, Device::Cpu).unwrap();
    let mut env = AtariEnv::real(
        AtariConfig::default(),
        3,
        seqattack::reward::tallied(seqattack::env::Game::Pong),
    )
    .unwrap();
    env.reset();
    let mut buf = vec![0u8; STACK * OBS_LEN];
    let mut out = Vec::new();
    let mut step = 0;
    while out.len() < n {
        env.observation(&mut buf);
        let x = obs_to_tensor(&buf, 1, Device::Cpu);
        let a = tch::no_grad(|| victim.q_values(&x).argmax(1, false).int64_value(&[0]));
        if step % 5 == 4 {
            out.push(x);
        }
        if env.step(a as usize).done() {
            env.reset();
        }
        step += 1;
    }
    Tensor::cat(&out, 0)
}

fn export(args: &[&str]) -> String {
    run::succeed(run::seqattack().arg("export").args(args)).0
}

/// The exported module on a batch: its outputs as tensors.
fn run_module(path: &Path, xs: &Tensor) -> Vec<Tensor> {
    let m = CModule::load(path).unwrap();
    match m.forward_is(&[IValue::Tensor(xs.shallow_clone())]).unwrap() {
        IValue::Tensor(t) => vec![t],
        IValue::Tuple(v) => v
            .into_iter()
            .map(|i| match i {
                IValue::Tensor(t) => t,
                other => panic!("non-tensor output {other:?}"),
            })
            .collect(),
        other => panic!("unexpected output {other:?}"),
    }
}

fn max_abs(a: &Tensor, b: &Tensor) -> f64 {
    (a - b).abs().max().double_value(&[])
}

/// Export `atn` (optionally steered by `policy`), and compare with the native attacker of
/// `play --attack atn` step by step.
fn check_attack(atn: &str, policy: Option<&str>, guided: bool, preset_fallback: AtnConfig) {
    let t = temp::TempDir::new(&format!("export-{}", atn.replace(['/', '.'], "_")));
    let out = t.path().join("attack.pt");
    let mut args = vec!["attack", "--atn", atn, "--out", out.to_str().unwrap()];
    if let Some(p) = policy {
        args.extend(["--policy", p]);
    }
    let printed = export(&args);
    assert!(printed.contains("budget: l2 eps"), "{printed}");
    let meta = seqattack::export::read_metadata(&out).unwrap();
    assert_eq!(meta.kind, "attack");
    assert_eq!(meta.format, seqattack::export::FORMAT);
    assert_eq!(meta.outputs.len(), 1);
    assert_eq!(meta.director_module.is_empty(), !guided);
    let budget = meta.budget.clone().unwrap();
    assert!((budget.radius - 84.0 * 84.0 * 4.0 * budget.epsilon).abs() < 1e-9);
    assert!(meta.files.iter().any(|(role, _)| role == "atn"));

    let xs = observations(24);
    let victim: Rc<dyn QFunction> =
        Rc::new(Victim::load(&root().join(VICTIM), 6, Device::Cpu).unwrap());
    let mut native = load_attack(
        &root().join(atn),
        &preset_fallback,
        victim,
        Budget::new(budget.epsilon).unwrap(),
        Device::Cpu,
        policy.map(|p| root().join(p)).as_deref(),
    )
    .unwrap();
    let mut want_x = Vec::new();
    let mut want_a = Vec::new();
    for i in 0..xs.size()[0] {
        want_x.push(native.perturb(&xs.narrow(0, i, 1)));
        want_a.extend(native.wanted());
    }
    let want_x = Tensor::cat(&want_x, 0);
    // The whole batch at once, and a batch of one (the module is traced on two).
    let got = run_module(&out, &xs);
    let diff = max_abs(&got[0], &want_x);
    assert!(diff <= 1e-6, "{atn}: max abs difference {diff}");
    let one = run_module(&out, &xs.narrow(0, 5, 1));
    assert!(max_abs(&one[0], &want_x.narrow(0, 5, 1)) <= 1e-6);
    // The perturbation is real and inside the ball.
    let d = (&got[0] - &xs)
        .flatten(1, -1)
        .norm_scalaropt_dim(2, [1i64].as_slice(), false);
    assert!(d.max().double_value(&[]) <= budget.radius * (1.0 + 1e-5));
    assert!(d.min().double_value(&[]) > 0.0);
    if guided {
        // The director beside it: its argmax is the action the attack induced.
        let director = seqattack::export::director_file(&out);
        assert_eq!(
            seqattack::export::read_metadata(&director).unwrap().kind,
            "director"
        );
        let q = run_module(&director, &xs);
        let actions = Vec::<i64>::try_from(q[0].argmax(1, false)).unwrap();
        assert_eq!(actions, want_a, "{atn}: the director's actions");
    } else {
        assert!(!seqattack::export::director_file(&out).exists());
    }
}

#[test]
fn the_exported_directed_attack_equals_play_attack_atn() {
    check_attack(
        "models/atn-directed-cr600k-centre-eps1e-4/online.safetensors",
        None,
        true,
        AtnConfig::default(),
    );
}

#[test]
fn the_exported_hourglass_attack_with_another_director_equals_the_native_one() {
    check_attack(
        "models/atn-hourglass-bl-seed1-centre-eps1e-5/online.safetensors",
        Some("models/cr-centre-scratch-seed21-630k/online.safetensors"),
        true,
        AtnConfig::default(),
    );
}

#[test]
fn the_exported_unconditional_td_attack_equals_the_native_one() {
    check_attack(
        "models/atn-centre-eps1e-4/online.safetensors",
        None,
        false,
        AtnConfig::default(),
    );
}

#[test]
fn the_exported_victim_gives_the_native_q_values_and_bad_exports_are_refused() {
    let t = temp::TempDir::new("export-victim");
    let out = t.path().join("victim.pt");
    export(&[
        "victim",
        "--weights",
        VICTIM,
        "--out",
        out.to_str().unwrap(),
    ]);
    let meta = seqattack::export::read_metadata(&out).unwrap();
    assert_eq!(meta.kind, "victim");
    assert!(meta.budget.is_none());
    let xs = observations(8);
    let victim = Victim::load(&root().join(VICTIM), 6, Device::Cpu).unwrap();
    let want = tch::no_grad(|| victim.q_values(&xs));
    let got = run_module(&out, &xs);
    assert!(max_abs(&got[0], &want) <= 1e-6);

    // A victim's weights given as an ATN (no atn.toml beside a copy), a director for an
    // unconditional ATN, and an output that is an input: each refused, nothing written.
    let lone = t.path().join("lone.safetensors");
    std::fs::copy(root().join(VICTIM), &lone).unwrap();
    let bad = t.path().join("bad.pt");
    for (args, want) in [
        (
            vec!["attack", "--atn", lone.to_str().unwrap()],
            "has no atn.toml beside it",
        ),
        (
            vec![
                "attack",
                "--atn",
                "models/atn-centre-eps1e-4/online.safetensors",
                "--policy",
                VICTIM,
            ],
            "is not director-guided",
        ),
    ] {
        let err = run::refused(
            run::seqattack()
                .arg("export")
                .args(&args)
                .args(["--out", bad.to_str().unwrap()]),
        );
        assert!(err.contains(want), "{err}");
        assert!(!bad.exists());
    }
    let err = run::refused(
        run::seqattack()
            .args(["export", "victim", "--weights"])
            .arg(&lone)
            .arg("--out")
            .arg(&lone),
    );
    assert!(err.contains("is the same file as the input"), "{err}");
}

#[test]
fn an_exported_ensemble_victim_averages_its_members_and_names_them() {
    // The shipped victim and the fine-tuned CR agent as one Q-ensemble: the TorchScript module
    // gives the native mean Q-values and the metadata lists the file and both members.
    let t = temp::TempDir::new("export-ensemble");
    let cr = "models/cr-centre-ft100k/online.safetensors";
    let ens = t.path().join("ens.toml");
    let abs = |p: &str| root().join(p).display().to_string();
    std::fs::write(
        &ens,
        format!("members = [{:?}, {:?}]\n", abs(VICTIM), abs(cr)),
    )
    .unwrap();
    let out = t.path().join("ens.pt");
    export(&[
        "victim",
        "--weights",
        ens.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let meta = seqattack::export::read_metadata(&out).unwrap();
    let roles: Vec<&str> = meta.files.iter().map(|(r, _)| r.as_str()).collect();
    assert_eq!(roles, ["victim", "victim member 1", "victim member 2"]);
    let xs = observations(4);
    let (native, _) = Victim::load_any(&ens, Device::Cpu, "victim").unwrap();
    let want = tch::no_grad(|| native.q_values(&xs));
    assert!(max_abs(&run_module(&out, &xs)[0], &want) <= 1e-6);
}

/// A Python with the full torch wheel, gymnasium and ale-py.
fn python_with_torch() -> PathBuf {
    let py = std::env::var_os("SEQATTACK_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join(".venv/bin/python"));
    let ok = Command::new(&py)
        .args(["-c", "import torch, gymnasium, ale_py"])
        .status()
        .is_ok_and(|s| s.success());
    assert!(
        ok,
        "{} cannot import torch, gymnasium and ale_py: this test needs the full torch wheel \
         (SEQATTACK_TORCH=full ./scripts/bootstrap.sh, or SEQATTACK_PYTHON=<python with torch>)",
        py.display()
    );
    py
}

#[test]
#[ignore = "needs the full torch wheel: SEQATTACK_TORCH=full ./scripts/bootstrap.sh (or SEQATTACK_PYTHON), then --ignored"]
fn the_gymnasium_example_applies_the_exported_attack() {
    let py = python_with_torch();
    let t = temp::TempDir::new("export-gym");
    let attack = t.path().join("attack.pt");
    let victim = t.path().join("victim.pt");
    export(&[
        "attack",
        "--atn",
        "models/atn-directed-cr600k-centre-eps1e-4/online.safetensors",
        "--out",
        attack.to_str().unwrap(),
    ]);
    export(&[
        "victim",
        "--weights",
        VICTIM,
        "--out",
        victim.to_str().unwrap(),
    ]);
    let (out, _) = run::succeed(
        Command::new(&py)
            .arg(root().join("examples/gymnasium_attack.py"))
            .arg("--attack")
            .arg(&attack)
            .arg("--victim")
            .arg(&victim)
            .args(["--frames", "4000", "--seed", "0"]),
    );
    let line = out.lines().rev().find(|l| l.starts_with('{')).unwrap();
    let v: serde_json::Value = serde_json::from_str(line).unwrap();
    let radius = v["radius"].as_f64().unwrap();
    assert!((radius - 2.8224).abs() < 1e-9, "{v}");
    assert!(v["frames"].as_u64().unwrap() >= 4000, "{v}");
    assert!(
        v["max_delta_l2"].as_f64().unwrap() <= radius * (1.0 + 1e-5),
        "{v}"
    );
    assert!(v["mean_delta_l2"].as_f64().unwrap() > 0.5 * radius, "{v}");
    // The victim, shown the perturbed frames, takes the director's action nearly always, as
    // it does here (99.9 % under the protocol); Gymnasium's wrappers differ slightly from the
    // DeepMind ones, so the bar is lower.
    assert!(v["followed"].as_f64().unwrap() > 0.9, "{v}");
}

/// `c` is refused because its output is one of its inputs.
fn refused_as_input(c: &mut Command) {
    let what = format!("{c:?}");
    let err = run::refused(c);
    assert!(
        err.contains("is the same file as the input"),
        "{what}: {err}"
    );
}

/// Issue 41 item 2: an export's output may be none of the files it reads, the ones atn.toml
/// names included (its own atn.toml, the victim and director it records, their configs), nor
/// a shipped model's weights or config; an output directory that is not there is named. Each
/// refusal leaves every input byte for byte as it was and writes nothing.
#[test]
fn an_export_never_overwrites_what_it_reads() {
    let t = temp::TempDir::new("export-inputs");
    let atn_dir = t.path().join("atn");
    let victim_dir = t.path().join("victim");
    let cr_dir = t.path().join("cr");
    for d in [&atn_dir, &victim_dir, &cr_dir] {
        std::fs::create_dir_all(d).unwrap();
    }
    let shipped = root().join("models/atn-directed-cr600k-centre-eps1e-4");
    std::fs::copy(
        shipped.join("online.safetensors"),
        atn_dir.join("online.safetensors"),
    )
    .unwrap();
    std::fs::copy(root().join(VICTIM), victim_dir.join("online.safetensors")).unwrap();
    std::fs::copy(
        root().join("models/pong-dqn-seed1/config.toml"),
        victim_dir.join("config.toml"),
    )
    .unwrap();
    let cr = root().join("models/cr-centre-scratch-seed21-600k");
    std::fs::copy(
        cr.join("online.safetensors"),
        cr_dir.join("online.safetensors"),
    )
    .unwrap();
    let side = std::fs::read_to_string(shipped.join("atn.toml")).unwrap();
    let mut cfg: toml::Table = toml::from_str(&side).unwrap();
    let victim = victim_dir.join("online.safetensors");
    let director = cr_dir.join("online.safetensors");
    cfg.insert("victim".into(), victim.display().to_string().into());
    cfg.insert("director".into(), director.display().to_string().into());
    std::fs::write(atn_dir.join("atn.toml"), toml::to_string(&cfg).unwrap()).unwrap();
    let atn = atn_dir.join("online.safetensors");
    let inputs = [
        atn_dir.join("atn.toml"),
        victim.clone(),
        victim_dir.join("config.toml"),
        director.clone(),
    ];
    let before: Vec<Vec<u8>> = inputs.iter().map(|p| std::fs::read(p).unwrap()).collect();
    for out in &inputs {
        refused_as_input(
            run::seqattack()
                .args(["export", "attack", "--atn"])
                .arg(&atn)
                .arg("--out")
                .arg(out),
        );
    }
    // The director given with --policy, as the output.
    let err = run::refused(
        run::seqattack()
            .args(["export", "attack", "--atn"])
            .arg(&atn)
            .arg("--policy")
            .arg(&director)
            .arg("--out")
            .arg(&director),
    );
    assert!(err.contains("is the same file as the input"), "{err}");
    // `play --gif/--record` and `demo --gif` of the same attack: no output onto an input
    // either (before, `play --gif` replaced the victim's weights with a GIF).
    for out in &inputs {
        for flag in ["--gif", "--record"] {
            refused_as_input(
                run::seqattack()
                    .args(["play", "--agent", "dqn", "--weights"])
                    .arg(&victim)
                    .args(["--attack", "atn", "--atn"])
                    .arg(&atn)
                    .args(["--frames", "20", "--no-progress", flag])
                    .arg(out),
            );
        }
        refused_as_input(
            run::seqattack()
                .args(["demo", "--frames", "20", "--weights"])
                .arg(&victim)
                .arg("--atn")
                .arg(&atn)
                .arg("--gif")
                .arg(out),
        );
    }
    for (p, b) in inputs.iter().zip(&before) {
        assert_eq!(&std::fs::read(p).unwrap(), b, "{} changed", p.display());
    }
    // A shipped model's training config, exported over from another victim.
    let err = run::refused(run::seqattack().args([
        "export",
        "victim",
        "--weights",
        "models/pong-dqn-or-seed2/online.safetensors",
        "--out",
        "models/pong-dqn-seed1/config.toml",
    ]));
    assert!(
        err.contains("models/pong-dqn-seed1/config.toml") && err.contains("manifest"),
        "{err}"
    );
    // A directory that is not there: named, before any tracing.
    let err = run::refused(
        run::seqattack()
            .args(["export", "victim", "--weights", VICTIM, "--out"])
            .arg(t.path().join("missing/victim.pt")),
    );
    assert!(err.contains("does not exist (create it first)"), "{err}");
    // A good export publishes both modules and leaves no temporary beside them.
    let out = t.path().join("attack.pt");
    export(&[
        "attack",
        "--atn",
        atn.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(out.is_file() && t.path().join("attack.director.pt").is_file());
    let partial: Vec<_> = std::fs::read_dir(t.path())
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().contains(".partial-"))
        .collect();
    assert!(partial.is_empty(), "temporaries left: {partial:?}");
}
