//! Issue 10, table-driven: each bad input gives a non-zero exit and a message that names the
//! field or file, and leaves no partial output behind. (Classes covered so far: ATN/victim
//! confusion, wrong dtype, non-finite values, extra tensors, not-a-file and lying headers,
//! unrepresentable budgets everywhere an ε enters, a mistyped demo path, seeds beyond ALE's
//! 32 bits, one zero config field named alone, eval and sweep specs refused before anything
//! runs, a missing --policy named as such, resuming an ATN run against another victim.)

mod common;
use common::py as common_py;

use std::path::{Path, PathBuf};

use tch::{Kind, Tensor};

const VICTIM: &str = "models/pong-dqn-seed1/online.safetensors";
const ATN: &str = "models/atn-centre-eps1e-4/online.safetensors";

use common_py::seqattack_at_root as seqattack;

/// The victim's tensors, changed by `f`, written to `dir/name`.
fn victim_variant(dir: &Path, name: &str, f: impl Fn(&mut Vec<(String, Tensor)>)) -> PathBuf {
    let mut t = Tensor::read_safetensors(common_py::repo().join(VICTIM)).unwrap();
    f(&mut t);
    let p = dir.join(name);
    Tensor::write_safetensors(&t, &p).unwrap();
    p
}

fn argv(a: &[&str]) -> Vec<String> {
    a.iter().map(|s| s.to_string()).collect()
}

fn play_with_weights(w: &str) -> Vec<String> {
    argv(&[
        "play",
        "--agent",
        "dqn",
        "--weights",
        w,
        "--frames",
        "50",
        "--no-progress",
    ])
}

#[test]
fn bad_inputs_fail_clearly_and_leave_nothing() {
    let d = common_py::tmp("bad-input");
    let s = |p: &Path| p.display().to_string();
    let nan = victim_variant(&d, "nan.safetensors", |t| {
        t[0].1 = t[0].1.full_like(f64::NAN);
    });
    let int = victim_variant(&d, "int.safetensors", |t| {
        t[0].1 = t[0].1.to_kind(Kind::Int);
    });
    let extra = victim_variant(&d, "extra.safetensors", |t| {
        t.push((
            "stowaway".into(),
            Tensor::zeros([3], (Kind::Float, tch::Device::Cpu)),
        ));
    });
    // A header that claims far more data than the file has.
    let liar = d.join("liar.safetensors");
    std::fs::write(&liar, [&u64::MAX.to_le_bytes()[..], b"{}"].concat()).unwrap();
    // The victim's file as an ATN, in a directory without atn.toml.
    let bare = d.join("bare");
    std::fs::create_dir_all(&bare).unwrap();
    std::fs::copy(
        common_py::repo().join(VICTIM),
        bare.join("online.safetensors"),
    )
    .unwrap();
    let attacked = |atn: &str, extra: &[&str]| {
        let mut v: Vec<String> = argv(&[
            "play",
            "--agent",
            "dqn",
            "--weights",
            VICTIM,
            "--attack",
            "atn",
            "--atn",
            atn,
            "--frames",
            "50",
            "--no-progress",
        ]);
        v.extend(extra.iter().map(|x| x.to_string()));
        v
    };
    let gif = d.join("must-not-exist.gif");
    let spec = |name: &str, body: &str| {
        let p = d.join(name);
        std::fs::write(&p, format!("[protocol]\nframes = 100\nseeds = [0]\n{body}")).unwrap();
        s(&p)
    };
    let empty_spec = spec("empty.toml", "");
    let missing_spec = spec(
        "missing.toml",
        "[[condition]]\nname = \"c\"\nagents = [{ label = \"A\", weights = \"nope.safetensors\" }]\n",
    );
    let huge_eps_spec = spec(
        "huge-eps.toml",
        &format!(
            "[[condition]]\nname = \"c\"\nattack = \"atn\"\nepsilon = 1e35\nagents = [{{ label = \"A\", weights = \"{VICTIM}\", atn = \"{ATN}\" }}]\n"
        ),
    );
    let victimless_sweep = spec(
        "victimless.toml",
        &format!(
            "[[condition]]\nname = \"atn\"\ngroup = \"atn\"\nfamily = \"OR\"\nattack = \"atn\"\nagents = [{{ label = \"A\", weights = \"{VICTIM}\", atn = \"{ATN}\" }}]\n"
        ),
    );
    let eval_out = d.join("eval-out");
    let eval = |spec: &str| {
        argv(&[
            "eval",
            "--spec",
            spec,
            "--out",
            &s(&eval_out),
            "--no-progress",
        ])
    };
    let rows: Vec<(&str, Vec<String>, Vec<&str>)> = vec![
        (
            "NaN weights",
            play_with_weights(&s(&nan)),
            vec!["nan.safetensors", "non-finite"],
        ),
        (
            "I32 weights",
            play_with_weights(&s(&int)),
            vec!["int.safetensors", "dtype I32"],
        ),
        (
            "extra tensor",
            play_with_weights(&s(&extra)),
            vec!["extra.safetensors", "'stowaway' is not used"],
        ),
        (
            "not a regular file",
            play_with_weights("/dev/zero"),
            vec!["/dev/zero", "not a regular file"],
        ),
        (
            "header larger than the file",
            play_with_weights(&s(&liar)),
            vec!["liar.safetensors", "header declares"],
        ),
        (
            "custom preset with no layers",
            attacked(
                &s(&bare.join("online.safetensors")),
                &["--atn-preset", "custom"],
            ),
            vec!["atn.layers is empty"],
        ),
        (
            "victim file given as the ATN",
            attacked(&s(&bare.join("online.safetensors")), &[]),
            vec!["loading ATN", "not used by the network"],
        ),
        (
            "unrepresentable budget",
            attacked(ATN, &["--epsilon", "1e35", "--gif", &s(&gif)]),
            vec!["epsilon", "32-bit float"],
        ),
        (
            "a network with no hidden units",
            argv(&[
                "train",
                "--set",
                "net.hidden=0",
                "--run-dir",
                &s(&d.join("nohidden")),
            ]),
            vec!["net.hidden", "at least 1"],
        ),
        (
            "mistyped demo victim",
            argv(&[
                "demo",
                "--weights",
                "models/pong-dqn-seed1/onlin.safetensors",
                "--frames",
                "10",
            ]),
            vec!["--weights", "onlin.safetensors", "no such file"],
        ),
        (
            "seed beyond 32 bits (train)",
            argv(&[
                "train",
                "--set",
                "seed=4294967296",
                "--run-dir",
                &s(&d.join("bigseed")),
            ]),
            vec!["config field seed", "4294967296", "32-bit"],
        ),
        (
            "seed beyond 32 bits (eval)",
            argv(&[
                "eval",
                "--agent",
                "dqn",
                "--weights",
                VICTIM,
                "--seeds",
                "4294967297",
                "--out",
                &s(&eval_out),
            ]),
            vec!["seed 4294967297", "32-bit"],
        ),
        (
            "one zero field is named alone",
            argv(&[
                "train",
                "--set",
                "target_update=0",
                "--run-dir",
                &s(&d.join("zero")),
            ]),
            vec!["config field target_update: must be at least 1"],
        ),
        (
            "train --resume with --config",
            argv(&[
                "train",
                "--resume",
                &s(&d.join("zero")),
                "--config",
                "experiments/pong-dqn.toml",
            ]),
            vec!["--resume uses the run's own config.toml; drop --config"],
        ),
        (
            "train-atn --resume with --config",
            argv(&[
                "train-atn",
                "--resume",
                &s(&d.join("zero")),
                "--config",
                "experiments/pong-atn.toml",
            ]),
            vec!["--resume uses the run's own atn.toml; drop --config"],
        ),
        (
            "eval spec without conditions",
            eval(&empty_spec),
            vec!["no [[condition]]"],
        ),
        (
            "eval spec naming a missing file",
            eval(&missing_spec),
            vec!["condition 'c'", "nope.safetensors", "does not exist"],
        ),
        (
            "eval spec with an unrepresentable budget",
            eval(&huge_eps_spec),
            vec!["condition 'c'", "epsilon", "32-bit float"],
        ),
        (
            "sweep spec without its baseline, refused before evaluating",
            argv(&[
                "sweep",
                "--spec",
                &victimless_sweep,
                "--out",
                &s(&eval_out),
                "--no-progress",
            ]),
            vec!["group = \"victim\""],
        ),
        (
            "missing FGSM policy named as the policy",
            argv(&[
                "play",
                "--agent",
                "dqn",
                "--weights",
                VICTIM,
                "--attack",
                "fgsm",
                "--policy",
                "models/none.safetensors",
                "--frames",
                "10",
            ]),
            vec!["loading --policy models/none.safetensors"],
        ),
        (
            "unreadable config, its OS error said once",
            argv(&["train", "--config", "experiments/nope.toml"]),
            vec!["cannot read config experiments/nope.toml"],
        ),
    ];
    for (what, args, needles) in rows {
        let a: Vec<&str> = args.iter().map(|x| x.as_str()).collect();
        let (rc, _, err) = seqattack(&a);
        assert_ne!(rc, 0, "{what}: exit 0");
        assert_ne!(rc, 101, "{what}: panicked\n{err}");
        for n in needles {
            assert!(err.contains(n), "{what}: message lacks '{n}':\n{err}");
        }
        assert!(
            err.matches("(os error").count() <= 1,
            "{what}: an OS error printed twice:\n{err}"
        );
    }
    assert!(
        !eval_out.join("spec.toml").exists(),
        "a refused eval or sweep wrote spec.toml"
    );
    assert!(!gif.exists(), "a refused run wrote its GIF");
    for r in ["nohidden", "bigseed", "zero"] {
        assert!(
            !d.join(r).exists(),
            "a refused train created its run directory {r}"
        );
    }
    std::fs::remove_dir_all(d).ok();
}

#[test]
fn resuming_an_atn_run_against_another_victim_is_refused() {
    let d = common_py::tmp("resume-victim");
    let victim = d.join("victim.safetensors");
    std::fs::copy(common_py::repo().join(VICTIM), &victim).unwrap();
    let run = d.join("atn");
    let (rc, _, err) = seqattack(&[
        "train-atn",
        "--victim",
        victim.to_str().unwrap(),
        "--run-dir",
        run.to_str().unwrap(),
        "--total-steps",
        "40",
        "--set",
        "dqn.learning_starts=1000",
        "--set",
        "dqn.replay.capacity=100",
        "--set",
        "dqn.device=\"cpu\"",
        "--no-progress",
    ]);
    assert_eq!(rc, 0, "{err}");
    let side = std::fs::read_to_string(run.join("atn.toml")).unwrap();
    assert!(side.contains("victim_sha256 = \""), "{side}");
    // Another network under the same name.
    let mut t = Tensor::read_safetensors(&victim).unwrap();
    t[0].1 = &t[0].1 + 1.0;
    Tensor::write_safetensors(&t, &victim).unwrap();
    let before = std::fs::read_to_string(run.join("train.csv")).unwrap();
    let (rc, _, err) = seqattack(&[
        "train-atn",
        "--resume",
        run.to_str().unwrap(),
        "--total-steps",
        "80",
        "--no-progress",
    ]);
    assert_ne!(rc, 0);
    assert!(
        err.contains("victim") && err.contains("SHA-256") && err.contains("trained against"),
        "{err}"
    );
    assert_eq!(
        std::fs::read_to_string(run.join("train.csv")).unwrap(),
        before,
        "a refused resume touched the run"
    );
    std::fs::remove_dir_all(d).ok();
}

#[test]
fn plot_curve_skips_non_finite_values_instead_of_hanging() {
    let d = common_py::tmp("plot-inf");
    std::fs::write(
        d.join("episodes.csv"),
        "step,episode,frames,return_o,return_c\n100,1,400,-21,0\n200,2,800,inf,1\n300,3,1200,-19,NaN\n400,4,1600,-18,2\n",
    )
    .unwrap();
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_seqattack"))
        .args(["plot-curve", "--run-dir", d.to_str().unwrap(), "--out"])
        .arg(d.join("curve"))
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let t = std::time::Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if t.elapsed() > std::time::Duration::from_secs(60) {
            child.kill().ok();
            panic!("plot-curve still running after 60 s on non-finite values");
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    };
    let mut err = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut err).unwrap();
    assert!(status.success(), "{err}");
    assert!(err.contains("non-finite"), "{err}");
    assert!(d.join("curve.png").is_file() && d.join("curve.svg").is_file());
    std::fs::remove_dir_all(d).ok();
}
