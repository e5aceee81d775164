//! `seqattack eval`: the paper's evaluation protocol (§5.2.3). Each agent plays from several
//! seeds (paper: 5) for a number of emulator frames (paper: 40 000) without random actions,
//! optionally under an attacker; the accumulated r^O and r^C are sampled along the way. Agents
//! are grouped in *conditions* (e.g. "OR victims", "CR agents", "OR + ATN ε=1e-4"); a condition's
//! curves are averaged over each agent's seeds, then summarised as mean ± 1 std over agents.
//!
//! Output of one condition, in `DIR/<condition>/`:
//! - `seed-curves.csv`: agent, seed, frame, r_o, r_c (accumulated), one row per grid point;
//! - `aggregate.csv`: frame, n_agents, r_o_mean, r_o_std, r_c_mean, r_c_std;
//! - `condition.json`: the condition, the protocol, SHA-256 of every weight file used, and per
//!   agent and seed the final tallies, perturbation norms, FGSM success rate, attack latency
//!   and the loop report.
//!
//! `collect` then writes `DIR/summary.csv` and `DIR/results.json` over all conditions.

pub mod aggregate;
pub mod confidence;
pub mod grid;
pub mod run;
pub mod spec;
pub mod store;

pub use run::{
    ConditionCurves, ConditionResult, ConditionSummary, Exec, SeedResult, pair_condition_with,
    pair_with, print_paired, print_summary, run_condition, run_spec, summarise,
};
pub use spec::{AgentEntry, Condition, EvalSpec, Protocol, ProtocolName, SpecError, valid_name};
pub use store::{LoadedCondition, band_csv, collect, load_condition};

pub use crate::agent::AttackKind;

use std::path::PathBuf;

/// Why an evaluation could not run, or its files could not be read back.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error(transparent)]
    Spec(#[from] SpecError),
    #[error(transparent)]
    Budget(#[from] seqattack_attack::BudgetError),
    /// An agent of a condition could not be built.
    #[error("condition '{condition}', agent '{agent}'")]
    Agent {
        condition: String,
        agent: String,
        #[source]
        source: Box<crate::agent::AgentError>,
    },
    /// The agent of an FGSM grid cell, or its wrappers.
    #[error(transparent)]
    Build(Box<crate::agent::AgentError>),
    #[error(transparent)]
    File(#[from] seqattack_core::output::FileError),
    #[error(transparent)]
    Lock(#[from] seqattack_core::runlock::LockError),
    #[error("cannot read {}", path.display())]
    CsvFile {
        path: PathBuf,
        #[source]
        source: csv::Error,
    },
    #[error("{}: row {row}", path.display())]
    CsvRow {
        path: PathBuf,
        row: usize,
        #[source]
        source: csv::Error,
    },
    #[error("invalid {}", path.display())]
    Json {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    #[error("{} has no curve of agent '{agent}'", csv.display())]
    MissingCurve { csv: PathBuf, agent: String },
    #[error("cannot write the evaluation spec as TOML")]
    Toml(#[from] toml::ser::Error),
    /// Playing a game (the emulator, a network, the attacker).
    #[error(transparent)]
    Play(#[from] anyhow::Error),
}

impl From<crate::agent::AgentError> for EvalError {
    fn from(e: crate::agent::AgentError) -> Self {
        EvalError::Build(Box::new(e))
    }
}

type Result<T, E = EvalError> = std::result::Result<T, E>;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::play::LoopReport;
    use aggregate::{Curve, band};
    use seqattack_nets::atn::AtnPreset;

    fn spec(eps: f64, weights: &str, attack: AttackKind) -> EvalSpec {
        EvalSpec {
            protocol: Protocol::default(),
            conditions: vec![Condition {
                name: "c1".into(),
                group: "atn".into(),
                family: "OR".into(),
                attack,
                epsilon: eps,
                atn_preset: AtnPreset::Lean,
                norm: Default::default(),
                verify: false,
                transfer: false,
                pgd: Default::default(),
                baseline: None,
                pinned: Default::default(),
                agents: vec![AgentEntry {
                    label: "OR1".into(),
                    weights: weights.into(),
                    atn: None,
                    policy: None,
                }],
            }],
            lines: Vec::new(),
        }
    }

    #[test]
    fn specs_are_refused_with_the_reason() {
        let shipped = seqattack_core::data_home().join("models/pong-dqn-seed1/online.safetensors");
        let shipped = shipped.to_str().unwrap();
        assert!(spec(0.0, shipped, AttackKind::None).validate().is_ok());
        let e = spec(-1e-4, shipped, AttackKind::None)
            .validate()
            .unwrap_err()
            .to_string();
        assert!(e.contains("epsilon must be a finite number >= 0"), "{e}");
        let e = spec(0.0, "/no/such.safetensors", AttackKind::None)
            .validate()
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("weights file /no/such.safetensors does not exist"),
            "{e}"
        );
        let e = spec(1e-4, shipped, AttackKind::Atn)
            .validate()
            .unwrap_err()
            .to_string();
        assert!(e.contains("attack atn needs `atn`"), "{e}");
        let mut s = spec(0.0, shipped, AttackKind::None);
        s.conditions.push(s.conditions[0].clone());
        assert!(
            s.validate()
                .unwrap_err()
                .to_string()
                .contains("two conditions are named 'c1'")
        );
        s.conditions[0].name = "a/b".into();
        assert!(
            s.validate()
                .unwrap_err()
                .to_string()
                .contains("name must be")
        );
        let mut p = Protocol::default();
        p.seeds.clear();
        assert!(p.validate().is_err());
    }

    #[test]
    fn summary_golden() {
        // Two agents; the FGSM success rate is averaged per agent over seeds first:
        // A: (0.5 + 0.7) / 2 = 0.6, B: 0.9 -> mean 0.75, min 0.6, max 0.9.
        let seed = |agent: &str, s: u64, sr: f64, l2: f64| SeedResult {
            agent: agent.into(),
            seed: s,
            frames: 400,
            episodes_finished: 0,
            final_r_o: 0.0,
            final_r_c: 0.0,
            final_r_a: Some(s as f64),
            delta_l2_mean: Some(l2),
            delta_l2_max: Some(2.0 * l2),
            delta_linf_max: Some(0.1),
            delta_linf_mean: None,
            success_rate: Some(sr),
            refined_share: None,
            grad_steps_mean: None,
            attack_ms_mean: Some(1.0),
            loops: LoopReport::default(),
            warning: None,
        };
        let seeds = vec![
            seed("A", 0, 0.5, 1.0),
            seed("A", 1, 0.7, 2.0),
            seed("B", 0, 0.9, 3.0),
        ];
        let c = |v: f64| Curve {
            frame: vec![100],
            r_o: vec![v],
            r_c: vec![v],
            r_a: vec![],
        };
        let agents = vec![("A".to_string(), c(1.0)), ("B".to_string(), c(3.0))];
        let curves = ConditionCurves {
            band: band(&agents.iter().map(|a| a.1.clone()).collect::<Vec<_>>()),
            agents,
        };
        let m = summarise(&seeds, &curves);
        assert_eq!((m.n_agents, m.n_seeds, m.final_frame), (2, 3, 100));
        assert_eq!((m.r_c_mean, m.r_c_std), (2.0, 1.0));
        assert!((m.success_rate_mean.unwrap() - 0.75).abs() < 1e-12);
        assert!((m.success_rate_min.unwrap() - 0.6).abs() < 1e-12);
        assert_eq!(m.success_rate_max, Some(0.9));
        assert_eq!(m.delta_l2_mean, Some(2.0));
        // r^A (final_r_a = seed here): A (0 + 1) / 2 = 0.5, B 0 -> mean 0.25, std 0.25.
        assert_eq!((m.r_a_mean, m.r_a_std), (Some(0.25), Some(0.25)));
        assert_eq!(m.delta_l2_max, Some(6.0));
    }
}
