// A tiny environment and network for trainer and attack tests (seconds of CPU).
#![allow(dead_code)]
use std::path::Path;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use seqattack::dqn::{QFunction, TrainEnv};
use seqattack::env::{OBS_LEN, STACK, Step};
use tch::nn;

/// A cue on the left or right half of the frame; action 0 (left) or 1 (right) pays 1 when it
/// matches. Episodes are 8 steps: random play earns 4 on average, the optimum is 8.
pub struct Cue {
    rng: ChaCha8Rng,
    pub side: usize,
    t: u64,
    steps: u64,
    frame: Vec<u8>,
    pub nan_at: Option<u64>,
    /// Also pay r_opp: 1 when the action is the side without the cue (an adversarial goal).
    pub adversarial: bool,
}

pub const LEN: u64 = 8;

impl Cue {
    pub fn new(seed: u64) -> Self {
        let mut c = Cue {
            rng: ChaCha8Rng::seed_from_u64(seed),
            side: 0,
            t: 0,
            steps: 0,
            frame: vec![0; OBS_LEN],
            nan_at: None,
            adversarial: false,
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
        let side = self.side;
        let mut r = if a == side { 1.0 } else { 0.0 };
        self.steps += 1;
        if self.nan_at.is_some_and(|n| self.steps >= n) {
            r = f32::NAN;
        }
        self.t += 1;
        self.draw();
        let mut rewards = vec![r];
        if self.adversarial {
            rewards.push(if a == 1 - side { 1.0 } else { 0.0 });
        }
        Step {
            rewards,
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
        if self.adversarial {
            vec!["r_cue".into(), "r_opp".into()]
        } else {
            vec!["r_cue".into()]
        }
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
pub fn tiny(p: &nn::Path, hidden: i64) -> Box<dyn QFunction> {
    tiny_computing(p, hidden, seqattack::nets::Compute::EXACT)
}

/// [`tiny`] computing as `k` says (e.g. bf16 with f32 master weights).
#[allow(dead_code)]
pub fn tiny_computing(
    p: &nn::Path,
    hidden: i64,
    k: seqattack::nets::Compute,
) -> Box<dyn QFunction> {
    let l1 = nn::linear(p / "l1", 4 * 6 * 6, hidden, Default::default());
    let l2 = nn::linear(p / "l2", hidden, 2, Default::default());
    Box::new(nn::func(move |x| {
        let h = k
            .input(x)
            .avg_pool2d([14, 14], [14, 14], [0, 0], false, true, None)
            .flatten(1, -1);
        k.output(k.linear(&k.linear(&h, &l1).relu(), &l2))
    }))
}
