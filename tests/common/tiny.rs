// The small settings the tiny-environment trainer tests share.
#![allow(dead_code)]
use std::path::PathBuf;

use seqattack::dqn::DqnConfig;
use seqattack::dqn::schedule::{Exploration, SchedulePreset};

use super::temp::TempDir;

/// ε from 1.0 down to 0.05 over the first `frames` frames.
pub fn exploration(frames: f64) -> Exploration {
    Exploration {
        preset: SchedulePreset::Custom,
        scale: 1.0,
        points: vec![(0.0, 1.0), (frames, 0.05)],
    }
}

/// A DQN config for seconds of CPU: `total` steps, one update per step, γ = 0.5, a replay of
/// 2 000, one thread; each test sets its seed, learning rate and schedule on top.
pub fn dqn_config(total: u64) -> DqnConfig {
    DqnConfig {
        total_steps: total,
        gamma: 0.5,
        train_freq: 1,
        log_every: 100,
        threads: 1,
        device: "cpu".into(),
        replay: seqattack::dqn::ReplayConfig {
            capacity: 2000,
            ..Default::default()
        },
        exploration: exploration(1000.0),
        ..Default::default()
    }
}

/// A run directory that does not exist yet, inside a temporary directory removed when the
/// guard drops.
pub fn run_dir(name: &str) -> (TempDir, PathBuf) {
    let t = TempDir::new(name);
    let run = t.join("run");
    (t, run)
}
