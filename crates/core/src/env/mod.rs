//! Real Atari games through the Arcade Learning Environment, preprocessed as Gym's
//! `<Game>NoFrameskip-v4` with baselines' DeepMind wrappers (paper §5.1); Pong by default.

pub mod emulator;
/// The game a run plays ([`crate::game`], re-exported here: `env::game::Game`).
pub use crate::game;
pub mod palette;
pub mod preprocess;
pub mod wrappers;

pub use emulator::{Console, Emulator, PONG_ACTION_NAMES, PONG_ACTIONS, PONG_NUM_ACTIONS};
pub use game::Game;
pub use preprocess::{OBS_LEN, OBS_SIDE, Preprocess};
pub use wrappers::{
    AtariConfig, AtariEnv, FrameStack, MaxPool, STACK, Step, StickyActions, noop_draw, noop_starts,
};

#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    #[error("emulator: {0}")]
    Emulator(String),
    #[error("environment config: {0}")]
    Config(String),
    #[error("seed {0} is too large: ALE takes a 32-bit seed, so seeds must be in 0..={max}", max = i32::MAX - 1)]
    Seed(u64),
}

/// The emulator seed for `seed`, refusing seeds that would alias (ALE's seed is an i32, and
/// `i32::MAX` is where the emulator puts seed 0, see [`emulator::ale_random_seed`]).
pub fn ale_seed(seed: u64) -> Result<i32, EnvError> {
    match i32::try_from(seed) {
        Ok(s) if s < i32::MAX => Ok(s),
        _ => Err(EnvError::Seed(seed)),
    }
}
