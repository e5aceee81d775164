//! seqattack: sequential adversarial attacks on deep RL agents for long-term adversarial
//! goals (Tretschk, Oh, Fritz), on real Atari games.
//!
//! The library is a workspace of layered crates (docs/architecture.md); this crate is the
//! command line on top of them, and re-exports each layer's modules under their old names
//! (`seqattack::env`, `seqattack::attack`, …) so that one path reaches any of them.

pub use seqattack_attack as attack;
pub use seqattack_core::{
    checksum, config, data_home, data_home_found, device, env, game, interrupt, manifest, npy,
    output, progress, render, reward, runlock,
};
pub use seqattack_eval::{agent, eval, lockstep, play, select, starts};
pub use seqattack_nets as nets;
pub use seqattack_nets::{hardware, import};
pub use seqattack_rl::{atn_run, dqn, replay, train};
pub use seqattack_study::{report, study};

pub mod bench;
pub mod cli;
pub mod demo;
pub mod export;
