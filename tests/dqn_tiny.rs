//! The DQN trainer on a tiny environment (seconds of CPU): it must learn what random play
//! cannot, resume bit for bit, stop on a NaN loss, and refuse broken checkpoints.

use std::path::{Path, PathBuf};

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use seqattack::dqn::schedule::{Exploration, SchedulePreset};
use seqattack::dqn::{DqnConfig, QFunction, TrainEnv, Trainer};
use seqattack::env::{OBS_LEN, STACK, Step};
use tch::nn::{self};

/// A cue on the left or right half of the frame; action 0 (left) or 1 (right) pays 1 when it
/// matches. Episodes are 8 steps: random play earns 4 on average, the optimum is 8.
struct Cue {
    rng: ChaCha8Rng,
    side: usize,
    t: u64,
    steps: u64,
    frame: Vec<u8>,
    nan_at: Option<u64>,
}

const LEN: u64 = 8;

impl Cue {
    fn new(seed: u64) -> Self {
        let mut c = Cue {
            rng: ChaCha8Rng::seed_from_u64(seed),
            side: 0,
            t: 0,
            steps: 0,
            frame: vec![0; OBS_LEN],
            nan_at: None,
        };
        c.draw();
        c
    }
    fn draw(&mut self) {
        self.side = self.rng.random_range(0..2);
        self.frame.fill(0);
        for y in 20..64 {
            for x in 0..42 {
                self.frame[y * 84 + x + 42 * self.side] = 255;
            }
        }
    }
}

impl TrainEnv for Cue {
    fn reset(&mut self) {
        self.t = 0;
        self.draw();
    }
    fn step(&mut self, a: usize) -> Step {
        let mut r = if a == self.side { 1.0 } else { 0.0 };
        self.steps += 1;
        if self.nan_at.is_some_and(|n| self.steps >= n) {
            r = f32::NAN;
        }
        self.t += 1;
        self.draw();
        Step {
            rewards: vec![r],
            terminated: self.t >= LEN,
            truncated: false,
        }
    }
    fn newest_frame(&self) -> &[u8] {
        &self.frame
    }
    fn observation(&self, out: &mut [u8]) {
        for k in 0..STACK {
            out[k * OBS_LEN..(k + 1) * OBS_LEN].copy_from_slice(&self.frame);
        }
    }
    fn num_actions(&self) -> usize {
        2
    }
    fn reward_names(&self) -> Vec<String> {
        vec!["r_cue".into()]
    }
    fn frames_per_step(&self) -> u64 {
        1
    }
    fn save_state(&mut self, path: &Path) -> anyhow::Result<()> {
        let s = serde_json::json!({
            "seed": self.rng.get_seed().to_vec(), "pos": self.rng.get_word_pos().to_string(),
            "side": self.side, "t": self.t, "steps": self.steps,
        });
        std::fs::write(path, s.to_string())?;
        Ok(())
    }
    fn load_state(&mut self, path: &Path) -> anyhow::Result<()> {
        let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(path)?)?;
        let seed: Vec<u8> = serde_json::from_value(v["seed"].clone())?;
        self.rng = ChaCha8Rng::from_seed(seed.try_into().unwrap());
        self.rng.set_word_pos(v["pos"].as_str().unwrap().parse()?);
        self.side = v["side"].as_u64().unwrap() as usize;
        self.t = v["t"].as_u64().unwrap();
        self.steps = v["steps"].as_u64().unwrap();
        self.frame.fill(0);
        for y in 20..64 {
            for x in 0..42 {
                self.frame[y * 84 + x + 42 * self.side] = 255;
            }
        }
        Ok(())
    }
}

/// A small Q-network: 14×14 average pooling, then two dense layers.
fn tiny(p: &nn::Path, hidden: i64) -> Box<dyn QFunction> {
    let l1 = nn::linear(p / "l1", 4 * 6 * 6, hidden, Default::default());
    let l2 = nn::linear(p / "l2", hidden, 2, Default::default());
    Box::new(nn::func(move |x| {
        x.avg_pool2d([14, 14], [14, 14], [0, 0], false, true, None)
            .flatten(1, -1)
            .apply(&l1)
            .relu()
            .apply(&l2)
    }))
}

fn config(total: u64) -> DqnConfig {
    DqnConfig {
        total_steps: total,
        seed: 5,
        lr: 1e-3,
        gamma: 0.5,
        learning_starts: 200,
        train_freq: 1,
        target_update: 100,
        checkpoint_every: 1000,
        log_every: 100,
        threads: 1,
        device: "cpu".into(),
        replay: seqattack::dqn::ReplayConfig {
            capacity: 2000,
            ..Default::default()
        },
        exploration: Exploration {
            preset: SchedulePreset::Custom,
            scale: 1.0,
            points: vec![(0.0, 1.0), (1000.0, 0.05)],
        },
        ..Default::default()
    }
}

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("seqattack-dqn-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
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
    let d = dir("learn");
    let build = |p: &nn::Path| tiny(p, 32);
    let mut t = Trainer::new(config(2500), &d, Cue::new(1), 0, &build, false).unwrap();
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
}

#[test]
fn straight_and_killed_plus_resumed_runs_are_bit_identical() {
    let build = |p: &nn::Path| tiny(p, 16);
    let cfg = DqnConfig {
        save_replay: true,
        checkpoint_every: 300,
        ..config(600)
    };
    let a = dir("straight");
    let mut ta = Trainer::new(cfg.clone(), &a, Cue::new(2), 0, &build, false).unwrap();
    ta.run(None, false).unwrap();
    let b = dir("resumed");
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
    let c = dir("clean");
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
    let d = dir("nan");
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
    let d = dir("broken");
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
    assert!(
        err.contains("cannot read weights") && err.contains("online.safetensors"),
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
