//! DQN training (paper §3.1, §5.2): victims for r^O, CR agents for r^C, and (and
//! the ATN through a frozen victim. The network being trained is a parameter
//! ([`QFunction`] built by a [`QBuilder`]), and so is the environment ([`TrainEnv`]).

pub mod checkpoint;
pub mod config;
pub mod logger;
pub mod loss;
pub mod schedule;
pub mod tensorboard;
pub mod trainer;

use std::path::Path;

use tch::nn;

pub use crate::training_loop::{TrainError, TrainOutcome};
pub use config::{DqnConfig, ReplayConfig};
pub use trainer::{StepOut, TdLearner, TdNets, Trainer, learn_step, td_loss};

use seqattack_core::env::{AtariEnv, Emulator, Step};

/// The Q-function trait and Adam live with the networks (`seqattack-nets`); re-exported
/// here, where the trainer uses them.
pub use seqattack_nets::{QFunction, adam};

/// Builds the trained network's parameters under a path (called for online and target).
pub type QBuilder<'a> = dyn Fn(&nn::Path) -> Box<dyn QFunction> + 'a;

/// What the trainer needs from an environment. [`AtariEnv`] on Pong is the real one.
pub trait TrainEnv {
    fn reset(&mut self);
    fn step(&mut self, action: usize) -> Step;
    /// The newest 84×84 frame of the current observation.
    fn newest_frame(&self) -> &[u8];
    /// The [4, 84, 84] observation, oldest frame first.
    fn observation(&self, out: &mut [u8]);
    fn num_actions(&self) -> usize;
    /// Names of the rewards in [`Step::rewards`].
    fn reward_names(&self) -> Vec<String>;
    /// Emulator frames per agent step (schedules are given in frames).
    fn frames_per_step(&self) -> u64;
    /// Save and restore the complete environment state for resumption.
    fn save_state(&mut self, path: &Path) -> anyhow::Result<()>;
    fn load_state(&mut self, path: &Path) -> anyhow::Result<()>;
}

impl TrainEnv for AtariEnv<Emulator> {
    fn reset(&mut self) {
        AtariEnv::reset(self)
    }
    fn step(&mut self, action: usize) -> Step {
        AtariEnv::step(self, action)
    }
    fn newest_frame(&self) -> &[u8] {
        AtariEnv::newest_frame(self)
    }
    fn observation(&self, out: &mut [u8]) {
        AtariEnv::observation(self, out)
    }
    fn num_actions(&self) -> usize {
        AtariEnv::num_actions(self)
    }
    fn reward_names(&self) -> Vec<String> {
        AtariEnv::reward_names(self)
    }
    fn frames_per_step(&self) -> u64 {
        self.config().frame_skip as u64
    }
    fn save_state(&mut self, path: &Path) -> anyhow::Result<()> {
        Ok(self.save_snapshot(path)?)
    }
    fn load_state(&mut self, path: &Path) -> anyhow::Result<()> {
        Ok(self.load_snapshot(path)?)
    }
}
