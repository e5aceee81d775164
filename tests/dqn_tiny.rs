//! The DQN trainer on a tiny environment (seconds of CPU): it must learn what random play
//! cannot, resume bit for bit, stop on a NaN loss, and refuse broken checkpoints.

mod common;
use common::cue as common_cue;

use common_cue::{Cue, LEN, tiny, tiny_computing};
use seqattack::dqn::{DqnConfig, TrainEnv, Trainer};
use seqattack::env::{OBS_LEN, STACK};
use tch::nn;

fn config(total: u64) -> DqnConfig {
    DqnConfig {
        seed: 5,
        lr: 1e-3,
        learning_starts: 200,
        target_update: 100,
        checkpoint_every: 1000,
        ..common::tiny::dqn_config(total)
    }
}

fn weights(t: &Trainer<Cue>) -> Vec<(String, Vec<f32>)> {
    let mut v: Vec<(String, Vec<f32>)> = t
        .online_vars()
        .variables()
        .into_iter()
        .map(|(n, x)| (n, Vec::<f32>::try_from(x.flatten(0, -1)).unwrap()))
        .collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v
}

#[test]
fn dqn_learns_what_random_play_cannot() {
    let build = |p: &nn::Path| tiny(p, 32);
    learns(&build, config(2500), "learn");
}

#[test]
fn dqn_learns_in_bf16_mixed_precision() {
    use seqattack::nets::{Compute, Precision};
    let k = Compute::training(Precision::Bf16);
    let build = move |p: &nn::Path| tiny_computing(p, 32, k);
    let t = learns(
        &build,
        DqnConfig {
            precision: Precision::Bf16.into(),
            ..config(2500)
        },
        "learn-bf16",
    );
    // The master weights stay f32.
    for (n, w) in t.online_vars().variables() {
        assert_eq!(w.kind(), tch::Kind::Float, "{n}");
    }
}

/// Train on the cue task and check that greedy play beats random play.
fn learns<'a>(
    build: &'a seqattack::dqn::QBuilder<'a>,
    cfg: DqnConfig,
    name: &str,
) -> Trainer<'a, Cue> {
    let (_tmp, d) = common::tiny::run_dir(name);
    let mut t = Trainer::new(cfg, &d, Cue::new(1), 0, build, false).unwrap();
    t.run(None, false).unwrap();
    // Greedy evaluation on fresh episodes.
    let mut env = Cue::new(99);
    let mut obs = vec![0u8; STACK * OBS_LEN];
    let (mut total, episodes) = (0.0, 20);
    for _ in 0..episodes {
        env.reset();
        loop {
            env.observation(&mut obs);
            let s = env.step(t.greedy(&obs));
            total += s.rewards[0] as f64;
            if s.done() {
                break;
            }
        }
    }
    let mean = total / episodes as f64;
    println!(
        "greedy mean return {mean} of {LEN} (random play: {})",
        LEN / 2
    );
    assert!(mean >= 7.5, "DQN reached only {mean}");
    let csv = std::fs::read_to_string(d.join("episodes.csv")).unwrap();
    assert!(csv.lines().count() > 100, "episodes.csv has too few rows");
    assert!(std::fs::read_dir(d.join("tb")).unwrap().count() == 1);
    std::fs::remove_dir_all(d).ok();
    t
}

#[test]
fn straight_and_killed_plus_resumed_runs_are_bit_identical() {
    let build = |p: &nn::Path| tiny(p, 16);
    let cfg = DqnConfig {
        save_replay: true,
        checkpoint_every: 300,
        ..config(600)
    };
    let (_tmp_a, a) = common::tiny::run_dir("straight");
    let mut ta = Trainer::new(cfg.clone(), &a, Cue::new(2), 0, &build, false).unwrap();
    ta.run(None, false).unwrap();
    let (_tmp_b, b) = common::tiny::run_dir("resumed");
    {
        let mut tb = Trainer::new(cfg.clone(), &b, Cue::new(2), 0, &build, false).unwrap();
        tb.run(Some(300), false).unwrap(); // then the process "dies"
    }
    let mut tb = Trainer::new(cfg.clone(), &b, Cue::new(2), 0, &build, true).unwrap();
    assert_eq!(tb.step(), 300);
    tb.run(None, false).unwrap();
    assert_eq!(tb.step(), 600);
    assert!(
        weights(&ta) == weights(&tb),
        "weights differ after resumption"
    );
    // The episode log has each episode once.
    let (ea, eb) = (
        std::fs::read_to_string(a.join("episodes.csv")).unwrap(),
        std::fs::read_to_string(b.join("episodes.csv")).unwrap(),
    );
    let rows = |s: &str| {
        s.lines()
            .map(|l| l.split(',').take(7).collect::<Vec<_>>().join(","))
            .collect::<Vec<_>>()
    };
    assert_eq!(rows(&ea), rows(&eb));

    // Without the replay in the checkpoint: a clean continuation to the end.
    let (_tmp_c, c) = common::tiny::run_dir("clean");
    let cfg = DqnConfig {
        save_replay: false,
        ..cfg
    };
    Trainer::new(cfg.clone(), &c, Cue::new(2), 0, &build, false)
        .unwrap()
        .run(Some(300), false)
        .unwrap();
    let mut tc = Trainer::new(cfg, &c, Cue::new(2), 0, &build, true).unwrap();
    let out = tc.run(None, false).unwrap();
    assert_eq!(out.steps, 600);
    for d in [a, b, c] {
        std::fs::remove_dir_all(d).ok();
    }
}

#[test]
fn nan_loss_stops_and_keeps_the_last_checkpoint() {
    let (_tmp_d, d) = common::tiny::run_dir("nan");
    let build = |p: &nn::Path| tiny(p, 16);
    let cfg = DqnConfig {
        checkpoint_every: 300,
        ..config(1000)
    };
    let mut env = Cue::new(3);
    env.nan_at = Some(450);
    let mut t = Trainer::new(cfg.clone(), &d, env, 0, &build, false).unwrap();
    let err = format!("{:#}", t.run(None, false).unwrap_err());
    assert!(err.contains("loss became NaN"), "{err}");
    assert!(err.contains("step-0000000300"), "{err}");
    drop(t);
    // The checkpoint it names is whole and resumable.
    let t = Trainer::new(cfg, &d, Cue::new(3), 0, &build, true).unwrap();
    assert_eq!(t.step(), 300);
    std::fs::remove_dir_all(d).ok();
}

#[test]
fn broken_checkpoints_are_refused_clearly() {
    let (_tmp_d, d) = common::tiny::run_dir("broken");
    let build = |p: &nn::Path| tiny(p, 16);
    let cfg = DqnConfig {
        checkpoint_every: 300,
        ..config(300)
    };
    Trainer::new(cfg.clone(), &d, Cue::new(4), 0, &build, false)
        .unwrap()
        .run(None, false)
        .unwrap();
    // A network of another size: the error names the tensor and both shapes.
    let other = |p: &nn::Path| tiny(p, 24);
    let err = format!(
        "{:#}",
        Trainer::new(cfg.clone(), &d, Cue::new(4), 0, &other, true)
            .err()
            .unwrap()
    );
    assert!(
        err.contains("tensor 'l1.bias' has shape [16], the network expects [24]"),
        "{err}"
    );
    // A truncated weights file.
    let ck = seqattack::dqn::checkpoint::latest(&d).unwrap().unwrap();
    let f = ck.join("online.safetensors");
    let bytes = std::fs::read(&f).unwrap();
    std::fs::write(&f, &bytes[..bytes.len() / 2]).unwrap();
    let err = format!(
        "{:#}",
        Trainer::new(cfg.clone(), &d, Cue::new(4), 0, &build, true)
            .err()
            .unwrap()
    );
    // Caught by the header check before any tensor is read.
    assert!(
        err.contains("does not fit the file") && err.contains("online.safetensors"),
        "{err}"
    );
    // Starting a new run over an existing one is refused, not overwritten.
    let err = format!(
        "{:#}",
        Trainer::new(cfg, &d, Cue::new(4), 0, &build, false)
            .err()
            .unwrap()
    );
    assert!(err.contains("already holds a run"), "{err}");
    std::fs::remove_dir_all(d).ok();
}
