//! Q-ensembles (`seqattack_attack::ensemble`): a `.toml` file listing Q-networks stands
//! wherever weights are read, acts on the mean of their Q-values, records every member's
//! checksum, and refuses members that do not fit together, naming them.

mod common;
use common::py as common_py;

use std::path::{Path, PathBuf};

use seqattack::attack::atn::Victim;
use seqattack::dqn::QFunction;
use seqattack::nets::weights::save_atomic;
use seqattack::nets::{QNet, QNetConfig};
use tch::{Device, Kind, Tensor, nn};

const VICTIM: &str = "models/pong-dqn-seed1/online.safetensors";

/// A random Nature DQN with `actions` outputs, saved to `dir/name`.
fn random_net(dir: &Path, name: &str, seed: i64, actions: i64) -> PathBuf {
    tch::manual_seed(seed);
    let vs = nn::VarStore::new(Device::Cpu);
    let _ = QNet::new(&vs.root(), &QNetConfig::default(), actions);
    let p = dir.join(name);
    save_atomic(&vs, &p).unwrap();
    p
}

fn ensemble(dir: &Path, name: &str, members: &[&Path]) -> PathBuf {
    let list: Vec<String> = members
        .iter()
        .map(|m| format!("{:?}", m.display().to_string()))
        .collect();
    let p = dir.join(name);
    std::fs::write(&p, format!("members = [{}]\n", list.join(", "))).unwrap();
    p
}

#[test]
fn an_ensemble_scores_the_mean_of_its_members_and_passes_gradients() {
    let d = common_py::tmp("ensemble-mean");
    let a = random_net(d.path(), "a.safetensors", 1, 6);
    let b = random_net(d.path(), "b.safetensors", 2, 6);
    // Relative member paths are taken from the ensemble file's directory.
    let e = ensemble(
        d.path(),
        "e.toml",
        &[Path::new("a.safetensors"), Path::new("b.safetensors")],
    );
    let (ens, actions) = Victim::load_any(&e, Device::Cpu, "victim").unwrap();
    assert_eq!((actions, ens.members()), (6, 2));
    let (va, _) = Victim::load_any(&a, Device::Cpu, "victim").unwrap();
    let (vb, _) = Victim::load_any(&b, Device::Cpu, "victim").unwrap();
    tch::manual_seed(3);
    let x = Tensor::rand([3, 4, 84, 84], (Kind::Float, Device::Cpu)).set_requires_grad(true);
    let want = (va.q_values(&x) + vb.q_values(&x)) / 2.0;
    let got = ens.q_values(&x);
    assert_eq!(got.size(), vec![3, 6]);
    let diff = (&got - &want).abs().max().double_value(&[]);
    assert!(diff < 1e-6, "ensemble Q differs from the mean by {diff}");
    // The attacks differentiate through the ensemble: its input gradient is the mean of the
    // members' own gradients, taken on separate leaves of the same input.
    let weights = Tensor::rand([3, 6], (Kind::Float, Device::Cpu));
    let grad_of = |f: &dyn Fn(&Tensor) -> Tensor| {
        let leaf = x.detach().set_requires_grad(true);
        (f(&leaf) * &weights).sum(Kind::Float).backward();
        leaf.grad()
    };
    let g = grad_of(&|t| ens.q_values(t));
    let ga = grad_of(&|t| va.q_values(t));
    let gb = grad_of(&|t| vb.q_values(t));
    let want_g = (&ga + &gb) / 2.0;
    let scale = want_g.abs().max().double_value(&[]);
    assert!(scale > 0.0, "the members pass no gradient");
    let gdiff = (&g - &want_g).abs().max().double_value(&[]);
    assert!(
        gdiff <= 1e-5 * scale,
        "ensemble input gradient differs from the members' mean by {gdiff} (scale {scale})"
    );
    // Not one member's alone: the two members' gradients differ by far more than the tolerance.
    let apart = (&ga - &gb).abs().max().double_value(&[]);
    assert!(apart > 1e-2 * scale, "members too alike to tell: {apart}");
}

#[test]
fn ensembles_that_do_not_fit_are_refused_by_name() {
    let d = common_py::tmp("ensemble-bad");
    let a = random_net(d.path(), "a.safetensors", 1, 6);
    let three = random_net(d.path(), "three.safetensors", 2, 3);
    let err = |p: &Path| match Victim::load_any(p, Device::Cpu, "director") {
        Ok(_) => panic!("{} loaded", p.display()),
        Err(e) => format!("{e:#}"),
    };
    let e = err(&ensemble(d.path(), "actions.toml", &[&a, &three]));
    assert!(
        e.contains("actions.toml") && e.contains("three.safetensors") && e.contains("3 actions"),
        "{e}"
    );
    let missing = d.path().join("missing.safetensors");
    let e = err(&ensemble(d.path(), "missing.toml", &[&a, &missing]));
    assert!(
        e.contains("missing.toml") && e.contains("missing.safetensors"),
        "{e}"
    );
    let e = err(&ensemble(d.path(), "none.toml", &[]));
    assert!(e.contains("none.toml") && e.contains("no members"), "{e}");
    // Members trained with other wrappers would see other observations.
    let other = d.path().join("other");
    std::fs::create_dir(&other).unwrap();
    let b = random_net(&other, "b.safetensors", 3, 6);
    std::fs::write(other.join("config.toml"), "[env]\nnoop_max = 5\n").unwrap();
    let wrappers = ensemble(d.path(), "wrappers.toml", &[&a, &b]);
    let e = format!(
        "{:#}",
        seqattack::dqn::config::trained_env(&wrappers).unwrap_err()
    );
    assert!(
        e.contains("wrappers.toml") && e.contains("other/b.safetensors") && e.contains("wrappers"),
        "{e}"
    );
}

/// `seqattack eval` of `weights` for 3 000 frames on seed 0 into `dir/out`: the curve rows
/// without their first column (the agent's label).
fn eval_curves(dir: &Path, weights: &Path, out: &str) -> Vec<String> {
    let out = dir.join(out);
    let (rc, _, err) = common_py::seqattack_at_root(&[
        "eval",
        "--agent",
        "dqn",
        "--weights",
        weights.to_str().unwrap(),
        "--frames",
        "3000",
        "--seeds",
        "0",
        "--out",
        out.to_str().unwrap(),
        "--no-progress",
    ]);
    assert_eq!(rc, 0, "{err}");
    std::fs::read_to_string(out.join("none/seed-curves.csv"))
        .unwrap()
        .lines()
        .map(|l| l.split_once(',').map_or("", |(_, rest)| rest).to_string())
        .collect()
}

/// A director file in `dir`: `member` deferring to `to` through `gate` (its TOML lines).
fn deferring(dir: &Path, name: &str, member: &Path, to: &Path, gate: &str) -> std::path::PathBuf {
    let p = dir.join(name);
    std::fs::write(
        &p,
        format!(
            "members = [{:?}]\ndefer_to = {:?}\n{gate}\n",
            member.display().to_string(),
            to.display().to_string()
        ),
    )
    .unwrap();
    p
}

#[test]
fn a_deferring_director_plays_the_victim_at_margin_zero_and_itself_at_a_huge_margin() {
    // Director: the fine-tuned CR agent; deferred to: the shipped victim. With margin 0 every
    // disagreement goes to the victim, so the games are the victim's; with a margin no Q-gap
    // reaches, they are the director's.
    let d = common_py::tmp("ensemble-defer");
    let root = common_py::repo();
    let cr = root.join("models/cr-centre-ft100k/online.safetensors");
    let victim = root.join(VICTIM);
    let defer = |name: &str, margin: f64| {
        deferring(
            d.path(),
            name,
            &cr,
            &victim,
            &format!("defer_margin = {margin}"),
        )
    };
    let as_victim = eval_curves(d.path(), &defer("zero.toml", 0.0), "zero");
    let as_director = eval_curves(d.path(), &defer("huge.toml", 1e9), "huge");
    assert_eq!(as_victim, eval_curves(d.path(), &victim, "victim"));
    assert_eq!(as_director, eval_curves(d.path(), &cr, "director"));
    assert_ne!(
        as_victim, as_director,
        "the two policies should play differently"
    );
}

#[test]
fn a_share_gated_director_plays_the_victim_at_share_one_and_itself_at_zero() {
    // The same pair with a share gate: share 1 hands every observation to the victim, share 0
    // none; in between (0.5) the games are neither's, and the same for the same seed.
    let d = common_py::tmp("ensemble-share");
    let root = common_py::repo();
    let cr = root.join("models/cr-centre-ft100k/online.safetensors");
    let victim = root.join(VICTIM);
    let gated = |name: &str, share: f64, seed: u32| {
        let gate = format!("defer_share = {share}\ndefer_seed = {seed}");
        deferring(d.path(), name, &cr, &victim, &gate)
    };
    let as_victim = eval_curves(d.path(), &victim, "victim");
    let as_director = eval_curves(d.path(), &cr, "director");
    assert_eq!(
        eval_curves(d.path(), &gated("one.toml", 1.0, 3), "one"),
        as_victim
    );
    assert_eq!(
        eval_curves(d.path(), &gated("zero.toml", 0.0, 3), "zero"),
        as_director
    );
    let half = eval_curves(d.path(), &gated("half.toml", 0.5, 3), "half");
    assert!(
        half != as_victim && half != as_director,
        "a half share played one policy's games"
    );
    assert_eq!(
        eval_curves(d.path(), &gated("again.toml", 0.5, 3), "again"),
        half
    );
}

#[test]
fn eval_plays_an_ensemble_of_one_network_as_that_network_and_records_every_member() {
    // Two copies of the shipped victim: the mean of equal Q-values is the same greedy policy,
    // so the games are the network's own; condition.json holds each member's SHA-256.
    let d = common_py::tmp("ensemble-eval");
    let root = common_py::repo();
    let copy = d.path().join("copy.safetensors");
    std::fs::copy(root.join(VICTIM), &copy).unwrap();
    let e = ensemble(d.path(), "twice.toml", &[&root.join(VICTIM), &copy]);
    let single = eval_curves(d.path(), &root.join(VICTIM), "single");
    assert!(single.len() > 20);
    assert_eq!(
        single,
        eval_curves(d.path(), &e, "twice"),
        "the ensemble played other games"
    );
    let cond = std::fs::read_to_string(d.path().join("twice/none/condition.json")).unwrap();
    for f in ["twice.toml", "copy.safetensors", VICTIM] {
        assert!(cond.contains(f), "condition.json lacks {f}:\n{cond}");
    }
}

#[test]
fn the_victim_checksum_covers_every_member_and_the_deferred_to_network() {
    let d = common_py::tmp("ensemble-checksum");
    let a = random_net(d.path(), "a.safetensors", 1, 6);
    random_net(d.path(), "b.safetensors", 2, 6);
    random_net(d.path(), "v.safetensors", 4, 6);
    let e = ensemble(
        d.path(),
        "e.toml",
        &[Path::new("a.safetensors"), Path::new("b.safetensors")],
    );
    let deferring = d.path().join("d.toml");
    std::fs::write(
        &deferring,
        "members = [\"a.safetensors\"]\ndefer_to = \"v.safetensors\"\ndefer_margin = 0.5\n",
    )
    .unwrap();
    let sum = |p: &Path| {
        Victim::load_any(p, Device::Cpu, "victim")
            .unwrap()
            .0
            .checksum()
    };
    let (ens0, def0) = (sum(&e), sum(&deferring));
    assert_eq!(ens0, sum(&e), "the checksum is a function of the weights");
    assert_ne!(ens0, sum(&a), "a second member changes the checksum");
    // Changing only the second member, or only the deferred-to victim, changes it.
    random_net(d.path(), "b.safetensors", 3, 6);
    assert_ne!(sum(&e), ens0);
    random_net(d.path(), "v.safetensors", 5, 6);
    assert_ne!(sum(&deferring), def0);
    // And a changed weight inside a loaded second member is seen without reloading.
    let (v, _) = Victim::load_any(&e, Device::Cpu, "victim").unwrap();
    let before = v.checksum();
    tch::no_grad(|| {
        for (_, mut t) in v.others[0].vs.variables() {
            let _ = t.g_add_scalar_(1.0);
        }
    });
    assert_ne!(v.checksum(), before);
}
