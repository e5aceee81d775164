//! Selection that cannot overfit the test: a choice among candidates (a checkpoint, a
//! director, a budget) is made on *validation* seeds disjoint from every seed a result is
//! reported on, under the same protocol as the test; the number of candidates tried is kept
//! beside the pick; the pick's test condition is written, with its inputs' SHA-256 pinned,
//! before it is played (`seqattack select`, docs/evaluation.md "Selection").
//!
//! The candidates of one selection directory accumulate across runs: `candidates_tried` counts
//! every candidate ever evaluated there, so adding candidates later does not hide the search.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail, ensure};
use serde::{Deserialize, Serialize};

use crate::eval::{EvalSpec, Exec, LoadedCondition};

/// Seeds reserved for reported results: the paper protocol's 0–9 (0–4 and the held-out 5–9)
/// and the stochastic protocol's 0–29. Validation seeds must avoid them.
pub const REPORTED_SEEDS: std::ops::Range<u64> = 0..30;
/// The default validation seeds: 100 seeds from 1000.
pub const VALIDATION_SEEDS: std::ops::Range<u64> = 1000..1100;

/// One candidate: a label and the weights it stands for.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Candidate {
    pub label: String,
    pub weights: PathBuf,
}

/// A candidate file's label: its run directory's name for a run's final `online.safetensors`,
/// else the file's stem.
pub fn label_of(weights: &Path) -> String {
    let stem = weights
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "candidate".into());
    match weights.parent().and_then(|p| p.file_name()) {
        Some(dir) if stem == "online" => dir.to_string_lossy().into_owned(),
        _ => stem,
    }
}

/// The kept weights of a training run (`weights-step-N.safetensors` with N ≥ `from`) and its
/// final `online.safetensors`, labelled `<run>-<N>` and `<run>-final`.
pub fn candidates_of_run(run: &Path, from: u64) -> Result<Vec<Candidate>> {
    let name = run
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .with_context(|| format!("{} is not a run directory", run.display()))?;
    let mut out = Vec::new();
    let entries = std::fs::read_dir(run)
        .with_context(|| format!("cannot read run directory {}", run.display()))?;
    for e in entries {
        let p = e?.path();
        let file = p
            .file_name()
            .map(|f| f.to_string_lossy().into_owned())
            .unwrap_or_default();
        if let Some(step) = file
            .strip_prefix("weights-step-")
            .and_then(|s| s.strip_suffix(".safetensors"))
            .and_then(|s| s.parse::<u64>().ok())
            && step >= from
        {
            out.push((
                step,
                Candidate {
                    label: format!("{name}-{step}"),
                    weights: p,
                },
            ));
        }
    }
    out.sort_by_key(|c| c.0);
    let mut out: Vec<Candidate> = out.into_iter().map(|c| c.1).collect();
    let last = run.join("online.safetensors");
    if last.is_file() {
        out.push(Candidate {
            label: format!("{name}-final"),
            weights: last,
        });
    }
    ensure!(
        !out.is_empty(),
        "run {} has no weights-step-N.safetensors with N >= {from} and no online.safetensors",
        run.display()
    );
    Ok(out)
}

/// Refuse validation seeds that a reported result uses.
pub fn refuse_reported_seeds(seeds: &[u64]) -> Result<()> {
    if let Some(s) = seeds.iter().find(|s| REPORTED_SEEDS.contains(s)) {
        bail!(
            "validation seed {s} is one results are reported on (seeds {}..{} are the protocols' \
             test seeds): choose on seeds no reported number uses, e.g. {}..{}",
            REPORTED_SEEDS.start,
            REPORTED_SEEDS.end - 1,
            VALIDATION_SEEDS.start,
            VALIDATION_SEEDS.end - 1
        );
    }
    Ok(())
}

/// A candidate's validation result.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Ranked {
    pub label: String,
    pub weights: String,
    pub sha256: String,
    /// The ranked statistic: mean final r^C (or r^A with an adversarial reward) over seeds.
    pub score: f64,
    pub score_ci95: Option<[f64; 2]>,
    pub stall_share: f64,
    pub success_rate: Option<f64>,
}

/// `selection.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SelectionReport {
    /// What the score is: "r_c" or "r_a".
    pub score: String,
    pub protocol: crate::eval::Protocol,
    /// Every candidate ever evaluated in this directory (label, SHA-256), this run's included.
    pub tried: Vec<(String, String)>,
    /// This run's candidates, best first.
    pub ranked: Vec<Ranked>,
    pub pick: String,
}

impl SelectionReport {
    pub fn candidates_tried(&self) -> usize {
        self.tried.len()
    }
}

/// Evaluate every condition of `spec` (one per candidate, named by its label, the candidate's
/// weights at `role_of`) on its validation protocol into `dir`, rank them, and write
/// `dir/selection.json`. The pick is the best score; ties keep the earlier candidate.
pub fn select(
    spec: &EvalSpec,
    candidates: &[Candidate],
    dir: &Path,
    exec: Exec,
) -> Result<SelectionReport> {
    refuse_reported_seeds(&spec.protocol.seeds)?;
    let report_path = dir.join("selection.json");
    let earlier: Option<SelectionReport> = std::fs::read_to_string(&report_path)
        .ok()
        .map(|t| {
            serde_json::from_str(&t).with_context(|| format!("invalid {}", report_path.display()))
        })
        .transpose()?;
    if let Some(e) = &earlier {
        ensure!(
            e.protocol.seeds == spec.protocol.seeds
                && e.protocol.sticky_actions == spec.protocol.sticky_actions
                && e.protocol.frames == spec.protocol.frames,
            "{} holds a selection on other validation games (seeds, frames or sticky actions); select into another directory",
            dir.display()
        );
    }
    let conds = crate::eval::run_spec(spec, dir, true, exec)?;
    let by_r_a = spec.protocol.adversarial_reward.is_some();
    let mut ranked: Vec<Ranked> = conds
        .iter()
        .zip(candidates)
        .map(|(l, c)| rank(l, c, by_r_a))
        .collect::<Result<_>>()?;
    // Stable: among equal scores the earlier candidate stays first.
    ranked.sort_by(|a, b| b.score.total_cmp(&a.score));
    let mut tried = earlier.map(|e| e.tried).unwrap_or_default();
    for r in &ranked {
        let key = (r.label.clone(), r.sha256.clone());
        if !tried.contains(&key) {
            tried.push(key);
        }
    }
    let report = SelectionReport {
        score: if by_r_a { "r_a" } else { "r_c" }.into(),
        protocol: spec.protocol.clone(),
        tried,
        pick: ranked
            .first()
            .map(|r| r.label.clone())
            .context("no candidates")?,
        ranked,
    };
    let json = serde_json::to_string_pretty(&report).expect("a selection is JSON");
    seqattack_core::output::write_named(report_path, json)?;
    Ok(report)
}

fn rank(l: &LoadedCondition, c: &Candidate, by_r_a: bool) -> Result<Ranked> {
    let m = &l.result.summary;
    let key = c.weights.display().to_string();
    let sha = l
        .result
        .sha256
        .get(&key)
        .cloned()
        .with_context(|| format!("no checksum of candidate {key} in its condition"))?;
    let score = if by_r_a {
        m.r_a_mean.context("the protocol measured no r^A")?
    } else {
        m.r_c_mean
    };
    Ok(Ranked {
        label: c.label.clone(),
        weights: key,
        sha256: sha,
        score,
        score_ci95: if by_r_a { None } else { m.r_c_ci95 },
        stall_share: m.stall_share,
        success_rate: m.success_rate_mean,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reported_seeds_are_refused_for_validation() {
        let e = refuse_reported_seeds(&[1000, 29]).unwrap_err().to_string();
        assert!(
            e.contains("validation seed 29") && e.contains("1000..1099"),
            "{e}"
        );
        assert!(refuse_reported_seeds(&[30, 1000, 1099]).is_ok());
    }

    #[test]
    fn a_runs_candidates_are_its_kept_weights_from_a_step_and_its_final_weights() {
        let d = std::env::temp_dir().join(format!("seqattack-select-{}", std::process::id()));
        let run = d.join("cr-x");
        std::fs::create_dir_all(&run).unwrap();
        for f in [
            "weights-step-0000300000.safetensors",
            "weights-step-0000050000.safetensors",
            "weights-step-0000325000.safetensors",
            "online.safetensors",
            "config.toml",
        ] {
            std::fs::write(run.join(f), b"x").unwrap();
        }
        let c = candidates_of_run(&run, 100_000).unwrap();
        let labels: Vec<&str> = c.iter().map(|c| c.label.as_str()).collect();
        assert_eq!(labels, ["cr-x-300000", "cr-x-325000", "cr-x-final"]);
        std::fs::remove_file(run.join("online.safetensors")).unwrap();
        let e = candidates_of_run(&run, 400_000).unwrap_err().to_string();
        assert!(
            e.contains("no weights-step-N.safetensors with N >= 400000"),
            "{e}"
        );
        std::fs::remove_dir_all(d).ok();
    }
}
