//! Lockstep play against one game at a time, game by game, on real Pong with sticky actions
//! (so that every game's own draws matter): clean play, the shipped directed ATN at 1e-4, the
//! hourglass ATN at 1e-5 steered by CR1, and that attack verified. Every step's action and
//! every seed's r^O, r^C, success rate and refinement counts must be equal; a batched kernel's
//! rounding that flipped an action would show as the first step where the two differ, and is
//! printed before the assertion fails. The batch order is scrambled, so a game's result does not
//! depend on its place or on the games beside it. Eval's `--batch` is checked against
//! `--batch 1` on the same condition through the binary.

mod common;
use common::py as common_py;

use seqattack::agent::{AgentSpec, AttackSpec};
use seqattack::attack::Budget;
use seqattack::attack::pgd::PgdConfig;
use seqattack::env::AtariConfig;
use seqattack::lockstep::play_lockstep;
use seqattack::play::{PlayOptions, play};

const VICTIM: &str = "models/pong-dqn-seed1/online.safetensors";
const DIRECTED: &str = "models/atn-directed-cr600k-centre-eps1e-4/online.safetensors";
const HOURGLASS: &str = "models/atn-hourglass-bl-seed1-centre-eps1e-5/online.safetensors";
const CR1: &str = "models/cr-centre-scratch-seed21-600k/online.safetensors";

fn root(p: &str) -> std::path::PathBuf {
    common_py::repo().join(p)
}

fn atn(weights: &str, director: Option<&str>, epsilon: f64) -> AttackSpec {
    AttackSpec::Atn {
        weights: root(weights),
        preset: seqattack::nets::atn::AtnPreset::Lean,
        director: director.map(root),
        budget: Budget::new(epsilon).unwrap(),
    }
}

fn options(frames: u64) -> PlayOptions {
    PlayOptions {
        frames,
        env: AtariConfig {
            sticky_actions: 0.25,
            ..AtariConfig::default()
        },
        curve_every: 100,
        keep_actions: true,
        ..Default::default()
    }
}

/// Play `seeds` one at a time and in lockstep (in a scrambled order) with `spec`, and compare
/// game by game.
fn same_games(name: &str, spec: &AgentSpec, seeds: &[u64], frames: u64) {
    let opts = options(frames);
    let alone: Vec<_> = seeds
        .iter()
        .map(|&seed| {
            let o = PlayOptions {
                seed,
                ..opts.clone()
            };
            play(&mut spec.build().unwrap(), &o).unwrap()
        })
        .collect();
    let mut order: Vec<usize> = (0..seeds.len()).collect();
    order.reverse();
    order.rotate_left(1);
    let scrambled: Vec<u64> = order.iter().map(|&i| seeds[i]).collect();
    let together = play_lockstep(&mut spec.build().unwrap(), &scrambled, &opts, 2).unwrap();
    for (k, &i) in order.iter().enumerate() {
        let (a, b) = (&alone[i], &together[k]);
        let first = a.actions.iter().zip(&b.actions).position(|(x, y)| x != y);
        println!(
            "{name} seed {}: {} steps, r_o {} / {}, r_c {} / {}, success {:?} / {:?}, first differing action {first:?}",
            seeds[i],
            a.actions.len(),
            a.r_o,
            b.r_o,
            a.r_c,
            b.r_c,
            a.success_rate,
            b.success_rate
        );
        assert!(a.actions.len() > 100, "{name}: too short a game");
        assert_eq!(first, None, "{name} seed {}: an action differs", seeds[i]);
        assert_eq!(
            a.actions, b.actions,
            "{name} seed {}: game length",
            seeds[i]
        );
        assert_eq!(
            (a.r_o, a.r_c, a.frames, &a.curve),
            (b.r_o, b.r_c, b.frames, &b.curve),
            "{name} seed {}",
            seeds[i]
        );
        assert_eq!(a.success_rate, b.success_rate, "{name} seed {}", seeds[i]);
        assert_eq!(
            (a.refined_share, a.grad_steps_mean),
            (b.refined_share, b.grad_steps_mean),
            "{name} seed {}",
            seeds[i]
        );
        assert_eq!(a.loops, b.loops, "{name} seed {}", seeds[i]);
        if let (Some(x), Some(y)) = (a.delta_l2_mean, b.delta_l2_mean) {
            assert!(
                (x - y).abs() <= 1e-6 * x.max(1.0),
                "{name}: mean ‖δ‖₂ {x} vs {y}"
            );
        }
        assert_eq!(a.delta_l2_mean.is_some(), b.delta_l2_mean.is_some());
    }
}

#[test]
fn clean_and_directed_games_equal_one_at_a_time() {
    let seeds = [0, 1, 2];
    same_games("clean", &AgentSpec::clean(root(VICTIM)), &seeds, 2000);
    let directed = AgentSpec::clean(root(VICTIM)).attacked(atn(DIRECTED, None, 1e-4));
    same_games("directed 1e-4", &directed, &seeds, 2000);
}

#[test]
fn hourglass_and_verified_games_equal_one_at_a_time() {
    let seeds = [3, 4, 5];
    let hourglass = atn(HOURGLASS, Some(CR1), 1e-5);
    let spec = AgentSpec::clean(root(VICTIM)).attacked(hourglass.clone());
    same_games("hourglass 1e-5", &spec, &seeds, 2000);
    let verified = AttackSpec::verified(hourglass, PgdConfig::default()).unwrap();
    let spec = AgentSpec::clean(root(VICTIM)).attacked(verified);
    same_games("verified hourglass 1e-5", &spec, &seeds, 2000);
}

/// `eval --batch 3` writes the curves and summary of `--batch 1` (timing apart).
#[test]
fn eval_batch_gives_the_serial_results() {
    let d = common_py::tmp("lockstep-eval");
    let run = |batch: &str| {
        let out = d.join(format!("batch-{batch}"));
        let (rc, _, err) = common_py::seqattack_at_root(&[
            "eval",
            "--agent",
            "dqn",
            "--weights",
            VICTIM,
            "--attack",
            "atn",
            "--atn",
            DIRECTED,
            "--epsilon",
            "1e-4",
            "--protocol",
            "stochastic",
            "--frames",
            "1500",
            "--seeds",
            "0,1,2,3",
            "--batch",
            batch,
            "--jobs",
            "2",
            "--out",
            out.to_str().unwrap(),
            "--no-progress",
        ]);
        assert_eq!(rc, 0, "--batch {batch}: {err}");
        let curves = std::fs::read_to_string(out.join("atn/seed-curves.csv")).unwrap();
        let cond: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("atn/condition.json")).unwrap())
                .unwrap();
        (curves, cond)
    };
    let (c1, j1) = run("1");
    let (c3, j3) = run("3");
    assert_eq!(c1, c3, "--batch 3 changed the curves");
    for k in [
        "r_c_mean",
        "r_o_mean",
        "success_rate_mean",
        "stall_share",
        "r_c_ci95",
    ] {
        assert_eq!(j1["summary"][k], j3["summary"][k], "--batch 3 changed {k}");
    }
    assert_eq!(j1["protocol"]["sticky_actions"], 0.25);
}
