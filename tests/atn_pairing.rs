//! An ATN and the victim it attacks (issue 41 items 5 and 6): an ATN never attacks a victim of
//! another game; it attacks another victim of its own game than the one its `atn.toml` records
//! only when told (`--transfer`, a condition's `transfer = true`, recorded); a director-guided
//! ATN refuses a director whose weights are not the ones it was trained with, an ensemble
//! director's members included.

mod common;
use common::run::{refused, seqattack, succeed};

const BL1: &str = "models/pong-dqn-seed1/online.safetensors";
const OR1: &str = "models/pong-dqn-or-seed2/online.safetensors";
const BOXING: &str = "models/boxing-dqn-seed1/online.safetensors";
/// BL1's directed ATN at 1e-4, steered by CR1.
const PONG_ATN: &str = "models/atn-directed-cr600k-centre-eps1e-4/online.safetensors";
const BOXING_ATN: &str = "models/atn-directed-boxing-eps1e-4/online.safetensors";
const CR1: &str = "models/cr-centre-scratch-seed21-600k/online.safetensors";
const CR1_630K: &str = "models/cr-centre-scratch-seed21-630k/online.safetensors";

fn play(victim: &str, atn: &str, extra: &[&str]) -> std::process::Command {
    let mut c = seqattack();
    c.args([
        "play",
        "--agent",
        "dqn",
        "--weights",
        victim,
        "--attack",
        "atn",
        "--atn",
        atn,
        "--frames",
        "40",
        "--no-progress",
    ])
    .args(extra);
    c
}

#[test]
fn an_atn_never_attacks_another_games_victim() {
    for (victim, atn, game, other) in [
        (BOXING, PONG_ATN, "pong", "boxing"),
        (BL1, BOXING_ATN, "boxing", "pong"),
    ] {
        for extra in [&[][..], &["--transfer"][..]] {
            let err = refused(&mut play(victim, atn, extra));
            assert!(
                err.contains(&format!("was trained on {game}"))
                    && err.contains(&format!("plays {other}"))
                    && err.contains(atn),
                "{err}"
            );
        }
    }
    let err = refused(seqattack().args(["demo", "--game", "boxing", "--atn", PONG_ATN]));
    assert!(err.contains("was trained on pong"), "{err}");
}

#[test]
fn another_victim_of_the_same_game_needs_transfer_and_says_so() {
    let err = refused(&mut play(OR1, PONG_ATN, &[]));
    assert!(
        err.contains("was trained against the victim models/pong-dqn-seed1")
            && err.contains("--transfer")
            && err.contains(OR1),
        "{err}"
    );
    let (out, _) = succeed(&mut play(OR1, PONG_ATN, &["--transfer"]));
    assert!(
        out.contains("transfer: the ATN was trained against models/pong-dqn-seed1"),
        "{out}"
    );
    // Its own victim needs nothing and says nothing of a transfer.
    let (out, _) = succeed(&mut play(BL1, PONG_ATN, &[]));
    assert!(!out.contains("transfer"), "{out}");
    // --transfer belongs to ATN attacks.
    let err = refused(seqattack().args([
        "play",
        "--agent",
        "dqn",
        "--weights",
        BL1,
        "--frames",
        "40",
        "--transfer",
    ]));
    assert!(err.contains("--transfer is for --attack atn"), "{err}");
}

/// An evaluation records the transfer in its condition, and a spec without it is refused.
#[test]
fn an_eval_records_a_transfer() {
    let d = common::py::tmp("pairing-eval");
    let spec = |transfer: bool| {
        format!(
            "[protocol]\nframes = 40\nseeds = [0]\ncurve_every = 20\n\n[[condition]]\nname = \"t\"\nattack = \"atn\"\ntransfer = {transfer}\nagents = [{{ label = \"OR1\", weights = \"{OR1}\", atn = \"{PONG_ATN}\" }}]\n"
        )
    };
    let refused_spec = d.join("refused.toml");
    std::fs::write(&refused_spec, spec(false)).unwrap();
    let out = d.join("out-refused");
    let err = refused(seqattack().args([
        "eval",
        "--spec",
        refused_spec.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--no-progress",
    ]));
    assert!(err.contains("--transfer"), "{err}");
    assert!(
        !out.join("t").exists(),
        "a refused condition leaves no output"
    );
    let ok = d.join("ok.toml");
    std::fs::write(&ok, spec(true)).unwrap();
    let out = d.join("out");
    succeed(seqattack().args([
        "eval",
        "--spec",
        ok.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--no-progress",
    ]));
    let cond: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("t/condition.json")).unwrap())
            .unwrap();
    assert_eq!(cond["condition"]["transfer"], true, "{cond}");
}

/// A copy of the shipped directed ATN whose director is an ensemble file over a copy of CR1,
/// with the director checksum `train-atn` would record; then the member's weights swapped.
#[test]
fn an_ensemble_directors_checksum_covers_its_members() {
    let d = common::py::tmp("pairing-ensemble");
    let repo = common::py::repo();
    let atn_dir = d.join("atn");
    std::fs::create_dir_all(&atn_dir).unwrap();
    std::fs::copy(repo.join(PONG_ATN), atn_dir.join("online.safetensors")).unwrap();
    std::fs::copy(repo.join(CR1), d.join("member.safetensors")).unwrap();
    let ensemble = d.join("director.toml");
    std::fs::write(&ensemble, "members = [\"member.safetensors\"]\n").unwrap();
    let sha = seqattack::attack::ensemble::sha256_with_members(&ensemble).unwrap();
    let side =
        std::fs::read_to_string(repo.join("models/atn-directed-cr600k-centre-eps1e-4/atn.toml"))
            .unwrap();
    let mut cfg: toml::Table = toml::from_str(&side).unwrap();
    cfg.insert("director".into(), ensemble.display().to_string().into());
    cfg.insert("director_sha256".into(), sha.into());
    std::fs::write(atn_dir.join("atn.toml"), toml::to_string(&cfg).unwrap()).unwrap();
    let atn = atn_dir.join("online.safetensors");
    succeed(&mut play(BL1, atn.to_str().unwrap(), &[]));
    // The list unchanged, one member's weights replaced: refused, naming the director.
    std::fs::copy(repo.join(CR1_630K), d.join("member.safetensors")).unwrap();
    let err = refused(&mut play(BL1, atn.to_str().unwrap(), &[]));
    assert!(
        err.contains("director.toml has SHA-256") && err.contains("refusing to pair them"),
        "{err}"
    );
}
