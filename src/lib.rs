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
pub mod export;
pub mod hardware;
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
pub mod runlock;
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

    /// An evaluated condition as read back from disk, for report and figure tests: `agents`
    /// with their (seed-averaged) curves, the band over them, every other field default.
    pub fn loaded_condition(
        family: &str,
        group: &str,
        epsilon: f64,
        agents: Vec<(String, crate::eval::aggregate::Curve)>,
    ) -> crate::eval::LoadedCondition {
        let attack = if group == "victim" {
            crate::eval::AttackKind::None
        } else {
            crate::eval::AttackKind::Atn
        };
        let curves: Vec<_> = agents.iter().map(|a| a.1.clone()).collect();
        crate::eval::LoadedCondition {
            result: crate::eval::ConditionResult {
                condition: crate::eval::Condition {
                    name: format!("{group}-{family}-{epsilon}"),
                    group: group.into(),
                    family: family.into(),
                    attack,
                    epsilon,
                    atn_preset: crate::nets::atn::AtnPreset::Lean,
                    norm: Default::default(),
                    verify: false,
                    pgd: Default::default(),
                    agents: vec![],
                },
                protocol: crate::eval::Protocol::default(),
                sha256: Default::default(),
                seeds: vec![],
                summary: crate::eval::ConditionSummary::default(),
                seqattack_version: String::new(),
            },
            curves: crate::eval::ConditionCurves {
                band: crate::eval::aggregate::band(&curves),
                agents,
            },
        }
    }
}
