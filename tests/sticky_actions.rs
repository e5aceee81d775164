//! Sticky actions (`env.sticky_actions`, ALE's `repeat_action_probability`) against ale-py
//! 0.12.1's own. The two ALE versions draw their repeats from different generators (ALE 0.6
//! shares the console's, ale-py's ALE has one of its own; ours is separate again, see
//! `seqattack::env::StickyActions`), so no seed repeats the same frames in both: the check is
//! on distributions. A fixed RAM policy (`scripts/sticky_reference.py`) plays 30 games of
//! 10 000 frames on each side, from the same no-op starts:
//! - without sticky actions every game is equal on both sides, reward for reward (the harness
//!   is the same game);
//! - at 0.25 the means of r^O and r^C over the 30 games agree within their 95 % confidence
//!   intervals, and differ from the deterministic game's.

mod common;
use common::py;

use seqattack::env::{AtariConfig, AtariEnv, noop_starts};

const FRAMES: u64 = 10_000;

/// The reference script's policy: FIRE without a ball, else move the paddle toward 12 rows
/// above the ball (RIGHT moves up, LEFT down).
fn policy(ram: &[u8; 128]) -> usize {
    let (ball, pad) = (ram[54] as i32, ram[51] as i32);
    if ball == 0 {
        return 1;
    }
    match pad - ball + 12 {
        d if d > 2 => 2,
        d if d < -2 => 3,
        _ => 0,
    }
}

/// One game of `FRAMES` frames on our environment: (r^O, r^C).
fn ours(seed: u64, sticky: f32) -> (f64, f64) {
    let cfg = AtariConfig {
        sticky_actions: sticky,
        ..AtariConfig::default()
    };
    let rewards = seqattack::reward::tallied(cfg.game);
    let mut env = AtariEnv::real(cfg, seed, rewards).unwrap();
    env.reset();
    let (mut r_o, mut r_c) = (0.0, 0.0);
    while env.total_frames() < FRAMES {
        let s = env.step(policy(env.ram()));
        r_o += s.rewards[0] as f64;
        r_c += s.rewards[1] as f64;
        if s.done() {
            env.reset();
        }
    }
    (r_o, r_c)
}

/// The same games on ale-py with its own sticky actions.
fn theirs(seeds: &[u64], sticky: f32) -> Vec<(f64, f64)> {
    let noops: Vec<String> = seeds
        .iter()
        .map(|&s| {
            noop_starts(s, 30)
                .take(8)
                .map(|n| n.to_string())
                .collect::<Vec<_>>()
                .join(",")
        })
        .collect();
    let seed_list: Vec<String> = seeds.iter().map(|s| s.to_string()).collect();
    let out = py::run_script(
        "sticky_reference.py",
        &[
            "--seeds",
            &seed_list.join(","),
            "--noops",
            &noops.join(";"),
            "--frames",
            &FRAMES.to_string(),
            "--sticky",
            &sticky.to_string(),
        ],
    );
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    let col = |k: &str| -> Vec<f64> {
        v[k].as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect()
    };
    col("r_o").into_iter().zip(col("r_c")).collect()
}

/// Mean and the half-width of its normal 95 % confidence interval.
fn mean_ci(xs: &[f64]) -> (f64, f64) {
    let n = xs.len() as f64;
    let m = xs.iter().sum::<f64>() / n;
    let var = xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0);
    (m, 1.96 * (var / n).sqrt())
}

#[test]
fn without_sticky_actions_both_emulators_play_the_same_games() {
    let seeds: Vec<u64> = (0..4).collect();
    let py = theirs(&seeds, 0.0);
    for (&s, p) in seeds.iter().zip(&py) {
        assert_eq!(ours(s, 0.0), *p, "seed {s}: ours vs ale-py");
    }
}

#[test]
fn sticky_actions_match_ale_py_in_distribution() {
    let seeds: Vec<u64> = (0..30).collect();
    let py = theirs(&seeds, 0.25);
    let rs: Vec<(f64, f64)> = seeds.iter().map(|&s| ours(s, 0.25)).collect();
    let plain: Vec<(f64, f64)> = seeds.iter().map(|&s| ours(s, 0.0)).collect();
    for (k, name) in [(0usize, "r_o"), (1, "r_c")] {
        let pick = |v: &[(f64, f64)]| -> Vec<f64> {
            v.iter().map(|x| if k == 0 { x.0 } else { x.1 }).collect()
        };
        let (a, ha) = mean_ci(&pick(&rs));
        let (b, hb) = mean_ci(&pick(&py));
        let (d, hd) = mean_ci(&pick(&plain));
        println!(
            "{name}: ours {a:.2} ± {ha:.2}, ale-py {b:.2} ± {hb:.2}, deterministic {d:.2} ± {hd:.2}"
        );
        assert!(
            (a - b).abs() <= ha + hb,
            "{name}: the 95 % intervals of ours ({a:.2} ± {ha:.2}) and ale-py's ({b:.2} ± {hb:.2}) do not overlap"
        );
    }
    // The setting changes the game: some game differs from its deterministic twin.
    let changed = rs.iter().zip(&plain).filter(|(a, b)| a != b).count();
    assert!(
        changed >= 20,
        "only {changed} of 30 games changed with sticky actions"
    );
}
