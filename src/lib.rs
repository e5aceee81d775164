//! seqattack: sequential adversarial attacks on deep RL agents for long-term adversarial
//! goals (Tretschk, Oh, Fritz), on real Atari Pong.

pub mod agent;
pub mod attack;
pub mod bench;
pub mod checksum;
pub mod cli;
pub mod config;
pub mod demo;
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

/// The repository root the binary was built from: the shipped models, the committed peer
/// scripts and the project's venv are found from it.
pub fn repo_root() -> std::path::PathBuf {
    std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Test support shared by the unit tests.
#[cfg(test)]
pub(crate) mod testing {
    use std::sync::{Mutex, MutexGuard};

    static TORCH_RNG: Mutex<()> = Mutex::new(());

    /// Serialise the tests that draw from libtorch's one global generator (network
    /// initialisation, `rand`, `randn`), seeding it first when asked: the test harness runs
    /// tests on parallel threads, and a seeded test's draws must be its own to be repeatable.
    pub fn torch_rng(seed: Option<i64>) -> MutexGuard<'static, ()> {
        let g = TORCH_RNG.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(s) = seed {
            tch::manual_seed(s);
        }
        g
    }
}
