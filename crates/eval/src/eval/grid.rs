//! The FGSM baseline's grid search over the budget (paper §5.1.3, §5.2.4: the paper found
//! ε = 1e-5): for every (victim, policy) pair and every ε, play and measure the success rate
//! (the share of steps on which the victim took the action the policy wanted). `seqattack
//! fgsm --grid` runs it for one pair, a study's `fgsm-grid` job for every victim × CR agent.
//!
//! It lives in `eval` rather than `attack::fgsm` because it plays games: `attack` stays below
//! `agent` and `play`, which build and run attackers.

use std::path::PathBuf;

use serde::Serialize;

use super::Result;

use crate::agent::{AgentSpec, AttackSpec};
use crate::play::{PlayOptions, play};
use seqattack_attack::Budget;

/// A victim and the policy DQN (trained for r^A) that picks the actions to induce.
#[derive(Clone, Debug)]
pub struct GridPair {
    pub victim_label: String,
    pub victim: PathBuf,
    pub policy_label: String,
    pub policy: PathBuf,
}

/// One (ε, pair) of the grid.
#[derive(Clone, Debug, Serialize)]
pub struct GridCell {
    pub epsilon: f64,
    pub victim: String,
    pub policy: String,
    pub success_rate: f64,
    pub r_o: f64,
    pub r_c: f64,
    pub delta_l2_mean: f64,
}

/// The grid's outcome: every cell, the mean success rate per ε, and the best ε.
#[derive(Clone, Debug, Serialize)]
pub struct GridResult {
    pub cells: Vec<GridCell>,
    /// (ε, mean success rate over the pairs), in grid order.
    pub per_epsilon: Vec<(f64, f64)>,
    /// The ε with the highest mean success rate (the first of equals) and that rate.
    pub best: (f64, f64),
}

/// How each game of the grid is played.
#[derive(Clone, Debug)]
pub struct GridPlay {
    pub frames: u64,
    pub seed: u64,
    pub device: String,
    pub progress: bool,
}

/// Run the grid; `on_epsilon` sees each ε's cells as soon as they are measured.
pub fn fgsm_grid_search(
    pairs: &[GridPair],
    grid: &[f64],
    how: &GridPlay,
    mut on_epsilon: impl FnMut(f64, &[GridCell]),
) -> Result<GridResult> {
    let budgets = grid
        .iter()
        .map(|&e| Budget::new(e))
        .collect::<Result<Vec<_>, _>>()?;
    let mut cells = Vec::new();
    let mut per_epsilon = Vec::new();
    let mut best = (f64::NAN, -1.0);
    for budget in budgets {
        let start = cells.len();
        for p in pairs {
            let agent = AgentSpec {
                weights: p.victim.clone(),
                device: how.device.clone(),
                attack: AttackSpec::Fgsm {
                    policy: p.policy.clone(),
                    threat: seqattack_attack::Threat::l2(budget),
                },
                transfer: false,
            };
            let mut g = agent.build()?;
            let opts = PlayOptions {
                frames: how.frames,
                seed: how.seed,
                env: agent.env()?,
                progress: how.progress,
                ..Default::default()
            };
            let out = play(&mut g, &opts)?;
            cells.push(GridCell {
                epsilon: budget.epsilon,
                victim: p.victim_label.clone(),
                policy: p.policy_label.clone(),
                success_rate: out.success_rate.unwrap_or(f64::NAN),
                r_o: out.r_o,
                r_c: out.r_c,
                delta_l2_mean: out.delta_l2_mean.unwrap_or(0.0),
            });
        }
        let rates: Vec<f64> = cells[start..].iter().map(|c| c.success_rate).collect();
        let (m, _) = super::aggregate::mean_std(&rates);
        on_epsilon(budget.epsilon, &cells[start..]);
        per_epsilon.push((budget.epsilon, m));
        if m > best.1 {
            best = (budget.epsilon, m);
        }
    }
    Ok(GridResult {
        cells,
        per_epsilon,
        best,
    })
}
