//! Real Atari Pong through the Arcade Learning Environment, preprocessed as Gym's
//! `PongNoFrameskip-v4` with baselines' DeepMind wrappers (paper §5.1).

pub mod emulator;
pub mod preprocess;
pub mod wrappers;

pub use emulator::{Console, Emulator, PONG_ACTION_NAMES, PONG_ACTIONS};
pub use preprocess::{OBS_LEN, OBS_SIDE};
pub use wrappers::{AtariConfig, AtariEnv, FrameStack, MaxPool, STACK, Step};

#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    #[error("emulator: {0}")]
    Emulator(String),
    #[error("environment config: {0}")]
    Config(String),
}
