//! seqattack: sequential adversarial attacks on deep RL agents for long-term adversarial
//! goals (Tretschk, Oh, Fritz), on real Atari Pong.

pub mod agent;
pub mod attack;
pub mod bench;
pub mod cli;
pub mod device;
pub mod dqn;
pub mod env;
pub mod eval;
pub mod import;
pub mod interrupt;
pub mod manifest;
pub mod nets;
pub mod npy;
pub mod output;
pub mod play;
pub mod progress;
pub mod render;
pub mod replay;
pub mod report;
pub mod reward;
pub mod study;
pub mod train;
