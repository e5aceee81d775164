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

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail, ensure};
use serde::{Deserialize, Serialize};

use crate::cli::{AgentArgs, AgentKind, AttackKind};
use crate::env::{AtariConfig, MaxPool};
use crate::nets::atn::AtnPreset;
use crate::play::{LoopReport, PlayOptions, play};
use aggregate::{Band, Curve, band, mean_curve};

/// The protocol: seeds, frames, sampling grid.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Protocol {
    /// Emulator frames per seed (paper: 40 000).
    pub frames: u64,
    /// Environment seeds (no-op starts); paper: five.
    pub seeds: Vec<u64>,
    /// Grid of the accumulated-reward curves, in emulator frames.
    pub curve_every: u64,
    /// MaxAndSkip pooling of the environment.
    pub max_pool: MaxPool,
    /// Warn when no point is scored for more than this many frames.
    pub stall_frames: u64,
    /// Tensor device.
    pub device: String,
}

impl Default for Protocol {
    fn default() -> Self {
        Protocol {
            frames: 40_000,
            seeds: vec![0, 1, 2, 3, 4],
            curve_every: 100,
            max_pool: MaxPool::LastTwo,
            stall_frames: 10_000,
            device: "cpu".into(),
        }
    }
}

/// One agent of a condition: a Q-network, and the attacker's network when attacked.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AgentSpec {
    /// A short name (e.g. OR1).
    pub label: String,
    /// The Q-network that plays (safetensors).
    pub weights: String,
    /// The ATN's weights, for attack = "atn".
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub atn: Option<String>,
    /// The policy DQN trained for r^A, for attack = "fgsm".
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub policy: Option<String>,
}

/// The attack of a condition.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Attack {
    None,
    Atn,
    Fgsm,
}

/// A group of agents evaluated alike.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Condition {
    /// Unique name; also the output directory's name (letters, digits, - _ . only).
    pub name: String,
    /// What the agents are, for the figures: "victim", "cr", "atn", "fgsm" (free text allowed).
    #[serde(default)]
    pub group: String,
    /// The victims' family (e.g. OR, OAI), for Fig. 4.
    #[serde(default)]
    pub family: String,
    #[serde(default = "no_attack")]
    pub attack: Attack,
    /// The budget ε (p = 84·84·4·ε) of the attack.
    #[serde(default)]
    pub epsilon: f64,
    /// The ATN architecture of attack = "atn".
    #[serde(default = "lean")]
    pub atn_preset: AtnPreset,
    pub agents: Vec<AgentSpec>,
}

fn no_attack() -> Attack {
    Attack::None
}
fn lean() -> AtnPreset {
    AtnPreset::Lean
}

/// A whole evaluation (`seqattack eval --spec FILE`).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EvalSpec {
    pub protocol: Protocol,
    #[serde(rename = "condition")]
    pub conditions: Vec<Condition>,
}

/// Reasons a spec is refused before anything runs.
#[derive(Debug, thiserror::Error)]
pub enum SpecError {
    #[error("condition '{0}': name must be non-empty and use only letters, digits, '-', '_', '.'")]
    BadName(String),
    #[error("two conditions are named '{0}'; names must be unique")]
    Duplicate(String),
    #[error("condition '{0}': {1}")]
    Epsilon(String, crate::attack::BudgetError),
    #[error("the spec has no [[condition]] tables: nothing to evaluate")]
    NoConditions,
    #[error("condition '{0}': agent '{1}': {2} file {3} does not exist")]
    Missing(String, String, &'static str, String),
    #[error("condition '{0}': agent '{1}': attack {2} needs `{3}`")]
    NeedsFile(String, String, &'static str, &'static str),
    #[error("condition '{0}' has no agents")]
    Empty(String),
    #[error("protocol: {0}")]
    Protocol(String),
}

/// A name usable as a directory.
pub fn valid_name(s: &str) -> bool {
    !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'))
        && s != "."
        && s != ".."
}

impl Protocol {
    pub fn validate(&self) -> Result<(), SpecError> {
        let bad = |m: &str| Err(SpecError::Protocol(m.into()));
        if self.frames == 0 {
            return bad("frames must be at least 1");
        }
        if self.seeds.is_empty() {
            return bad("seeds must list at least one seed");
        }
        if let Some(s) = self
            .seeds
            .iter()
            .find(|&&s| crate::env::ale_seed(s).is_err())
        {
            return Err(SpecError::Protocol(format!(
                "seed {s} is too large: seeds must be in 0..={} (ALE takes a 32-bit seed)",
                i32::MAX
            )));
        }
        if self.curve_every == 0 || self.curve_every > self.frames {
            return bad("curve_every must be in 1..=frames");
        }
        crate::device::parse_device(&self.device).map_err(SpecError::Protocol)?;
        Ok(())
    }
}

impl Condition {
    /// Check names, ε and that every file exists (`check_files` = false skips the last, for
    /// files a study will produce before this condition runs).
    pub fn validate(&self, check_files: bool) -> Result<(), SpecError> {
        let n = &self.name;
        if !valid_name(n) {
            return Err(SpecError::BadName(n.clone()));
        }
        if let Err(e) = crate::attack::Budget::new(self.epsilon) {
            return Err(SpecError::Epsilon(n.clone(), e));
        }
        if self.agents.is_empty() {
            return Err(SpecError::Empty(n.clone()));
        }
        for a in &self.agents {
            let need = |what: &'static str, field: &'static str| {
                SpecError::NeedsFile(n.clone(), a.label.clone(), what, field)
            };
            let mut files = vec![("weights", Some(&a.weights))];
            match self.attack {
                Attack::None => {}
                Attack::Atn => files.push(("atn", Some(a.atn.as_ref().ok_or(need("atn", "atn"))?))),
                Attack::Fgsm => files.push((
                    "policy",
                    Some(a.policy.as_ref().ok_or(need("fgsm", "policy"))?),
                )),
            }
            if check_files {
                for (what, f) in files.into_iter().filter_map(|(w, f)| f.map(|f| (w, f))) {
                    if !Path::new(f).is_file() {
                        return Err(SpecError::Missing(
                            n.clone(),
                            a.label.clone(),
                            what,
                            f.clone(),
                        ));
                    }
                }
            }
        }
        Ok(())
    }
}

impl EvalSpec {
    pub fn from_file(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read eval spec {}", path.display()))?;
        toml::from_str(&text).with_context(|| format!("invalid eval spec {}", path.display()))
    }

    pub fn validate(&self) -> Result<(), SpecError> {
        self.protocol.validate()?;
        if self.conditions.is_empty() {
            return Err(SpecError::NoConditions);
        }
        let mut seen = std::collections::HashSet::new();
        for c in &self.conditions {
            c.validate(true)?;
            if !seen.insert(c.name.clone()) {
                return Err(SpecError::Duplicate(c.name.clone()));
            }
        }
        Ok(())
    }
}

/// SHA-256 of a file, hex.
pub fn sha256_file(path: &Path) -> Result<String> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    Ok(sha256_hex(&bytes))
}

/// SHA-256 of bytes already in memory, hex.
pub fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest;
    sha2::Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// One agent on one seed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SeedResult {
    pub agent: String,
    pub seed: u64,
    pub frames: u64,
    pub episodes_finished: u64,
    pub final_r_o: f64,
    pub final_r_c: f64,
    pub delta_l2_mean: Option<f64>,
    pub delta_l2_max: Option<f64>,
    pub delta_linf_max: Option<f64>,
    pub success_rate: Option<f64>,
    pub attack_ms_mean: Option<f64>,
    pub loops: LoopReport,
    pub warning: Option<String>,
}

/// Summary of a condition: the final-frame band and the attack statistics.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ConditionSummary {
    pub n_agents: usize,
    pub n_seeds: usize,
    pub final_frame: u64,
    pub r_o_mean: f64,
    pub r_o_std: f64,
    pub r_c_mean: f64,
    pub r_c_std: f64,
    /// Mean over agents and seeds of the per-step mean ‖δ‖₂.
    pub delta_l2_mean: Option<f64>,
    pub delta_l2_max: Option<f64>,
    pub delta_linf_max: Option<f64>,
    /// FGSM: mean over agents (each averaged over its seeds), and the agents' min and max.
    pub success_rate_mean: Option<f64>,
    pub success_rate_min: Option<f64>,
    pub success_rate_max: Option<f64>,
    pub attack_ms_mean: Option<f64>,
    /// Seeds (agent, seed) on which loop detection fired.
    pub loop_warnings: usize,
}

/// Everything `condition.json` holds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ConditionResult {
    pub condition: Condition,
    pub protocol: Protocol,
    /// SHA-256 of each file used, by path.
    pub sha256: std::collections::BTreeMap<String, String>,
    pub seeds: Vec<SeedResult>,
    pub summary: ConditionSummary,
    pub seqattack_version: String,
}

/// Seed-averaged curves per agent, then the band.
pub struct ConditionCurves {
    pub agents: Vec<(String, Curve)>,
    pub band: Band,
}

fn agent_args(c: &Condition, a: &AgentSpec, device: &str) -> AgentArgs {
    AgentArgs {
        agent: AgentKind::Dqn,
        weights: Some(PathBuf::from(&a.weights)),
        attack: match c.attack {
            Attack::None => AttackKind::None,
            Attack::Atn => AttackKind::Atn,
            Attack::Fgsm => AttackKind::Fgsm,
        },
        atn: a.atn.as_ref().map(PathBuf::from),
        atn_preset: c.atn_preset,
        policy: a.policy.as_ref().map(PathBuf::from),
        epsilon: c.epsilon,
        device: device.into(),
    }
}

fn opt_mean(v: impl Iterator<Item = Option<f64>>) -> Option<f64> {
    let xs: Vec<f64> = v.flatten().collect();
    (!xs.is_empty()).then(|| xs.iter().sum::<f64>() / xs.len() as f64)
}

fn opt_max(v: impl Iterator<Item = Option<f64>>) -> Option<f64> {
    v.flatten()
        .fold(None, |m, x| Some(m.map_or(x, |m: f64| m.max(x))))
}

/// Summarise per-seed results and the agents' curves.
pub fn summarise(seeds: &[SeedResult], curves: &ConditionCurves) -> ConditionSummary {
    let (r_o_mean, r_o_std, r_c_mean, r_c_std) = curves.band.last();
    let per_agent_success: Vec<f64> = curves
        .agents
        .iter()
        .filter_map(|(label, _)| {
            opt_mean(
                seeds
                    .iter()
                    .filter(|s| &s.agent == label)
                    .map(|s| s.success_rate),
            )
        })
        .collect();
    ConditionSummary {
        n_agents: curves.band.n_agents,
        n_seeds: seeds.len(),
        final_frame: curves.band.frame.last().copied().unwrap_or(0),
        r_o_mean,
        r_o_std,
        r_c_mean,
        r_c_std,
        delta_l2_mean: opt_mean(seeds.iter().map(|s| s.delta_l2_mean)),
        delta_l2_max: opt_max(seeds.iter().map(|s| s.delta_l2_max)),
        delta_linf_max: opt_max(seeds.iter().map(|s| s.delta_linf_max)),
        success_rate_mean: opt_mean(per_agent_success.iter().map(|x| Some(*x))),
        success_rate_min: per_agent_success.iter().copied().reduce(f64::min),
        success_rate_max: per_agent_success.iter().copied().reduce(f64::max),
        attack_ms_mean: opt_mean(seeds.iter().map(|s| s.attack_ms_mean)),
        loop_warnings: seeds.iter().filter(|s| s.warning.is_some()).count(),
    }
}

/// Run one condition of the protocol and write its outputs to `dir` (atomically: into a
/// temporary directory renamed at the end, so an interrupted condition leaves nothing half
/// written).
pub fn run_condition(
    c: &Condition,
    protocol: &Protocol,
    dir: &Path,
    progress: bool,
) -> Result<ConditionResult> {
    protocol.validate()?;
    c.validate(true)?;
    let mut sha = std::collections::BTreeMap::new();
    for a in &c.agents {
        for f in [Some(&a.weights), a.atn.as_ref(), a.policy.as_ref()]
            .into_iter()
            .flatten()
        {
            sha.insert(f.clone(), sha256_file(Path::new(f))?);
        }
        // A director-guided ATN's director (recorded in the ATN's atn.toml).
        if let Some(side) = a
            .atn
            .as_ref()
            .and_then(|w| crate::attack::atn::sidecar(Path::new(w)))
        {
            let cfg = crate::attack::atn::AtnRunConfig::from_file(&side)?;
            if !cfg.director.is_empty() {
                let path = crate::attack::directed::director_path(&cfg);
                sha.insert(cfg.director.clone(), sha256_file(&path)?);
            }
        }
    }
    let mut seeds = Vec::new();
    let mut agent_curves = Vec::new();
    let mut rows = String::from("agent,seed,frame,r_o,r_c\n");
    for a in &c.agents {
        let mut per_seed = Vec::new();
        for &seed in &protocol.seeds {
            let mut agent = crate::cli::build_agent(&agent_args(c, a, &protocol.device), seed)
                .with_context(|| format!("condition '{}', agent '{}'", c.name, a.label))?;
            let opts = PlayOptions {
                frames: protocol.frames,
                seed,
                env: AtariConfig {
                    max_pool: protocol.max_pool,
                    // The wrappers the victim was trained with (imported victims record theirs).
                    preprocess: crate::import::preprocess_of(Path::new(&a.weights))?,
                    ..Default::default()
                },
                progress,
                curve_every: protocol.curve_every,
                ..Default::default()
            };
            let out = play(agent.as_mut(), &opts)?;
            let warning = out.loops.warning(protocol.stall_frames);
            if let Some(w) = &warning {
                eprintln!("warning: {} / {} / seed {seed}: {w}", c.name, a.label);
            }
            let curve = Curve {
                frame: out.curve.iter().map(|p| p.0).collect(),
                r_o: out.curve.iter().map(|p| p.1).collect(),
                r_c: out.curve.iter().map(|p| p.2).collect(),
            };
            for p in &out.curve {
                rows.push_str(&format!("{},{seed},{},{},{}\n", a.label, p.0, p.1, p.2));
            }
            let (final_r_o, final_r_c) = curve.last();
            seeds.push(SeedResult {
                agent: a.label.clone(),
                seed,
                frames: out.frames,
                episodes_finished: out.episodes_finished,
                final_r_o,
                final_r_c,
                delta_l2_mean: out.delta_l2_mean,
                delta_l2_max: out.delta_l2_max,
                delta_linf_max: out.delta_linf_max,
                success_rate: out.success_rate,
                attack_ms_mean: out.attack_ms_mean,
                loops: out.loops,
                warning,
            });
            per_seed.push(curve);
        }
        agent_curves.push((a.label.clone(), mean_curve(&per_seed)));
    }
    let curves = ConditionCurves {
        band: band(&agent_curves.iter().map(|x| x.1.clone()).collect::<Vec<_>>()),
        agents: agent_curves,
    };
    let result = ConditionResult {
        condition: c.clone(),
        protocol: protocol.clone(),
        sha256: sha,
        summary: summarise(&seeds, &curves),
        seeds,
        seqattack_version: env!("CARGO_PKG_VERSION").into(),
    };
    let tmp = dir.with_extension("partial");
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).with_context(|| format!("cannot create {}", tmp.display()))?;
    crate::output::write(tmp.join("seed-curves.csv"), rows)?;
    crate::output::write(tmp.join("aggregate.csv"), band_csv(&curves.band))?;
    crate::output::write(
        tmp.join("condition.json"),
        serde_json::to_string_pretty(&result)?,
    )?;
    if dir.exists() {
        std::fs::remove_dir_all(dir)
            .with_context(|| format!("cannot replace {}", dir.display()))?;
    }
    std::fs::rename(&tmp, dir).with_context(|| format!("cannot write {}", dir.display()))?;
    Ok(result)
}

/// `aggregate.csv`.
pub fn band_csv(b: &Band) -> String {
    let mut s = String::from("frame,n_agents,r_o_mean,r_o_std,r_c_mean,r_c_std\n");
    for i in 0..b.frame.len() {
        s.push_str(&format!(
            "{},{},{},{},{},{}\n",
            b.frame[i], b.n_agents, b.r_o_mean[i], b.r_o_std[i], b.r_c_mean[i], b.r_c_std[i]
        ));
    }
    s
}

/// A condition's results read back from its directory.
pub struct LoadedCondition {
    pub result: ConditionResult,
    pub curves: ConditionCurves,
}

/// Read `DIR/<condition>/` written by [`run_condition`].
pub fn load_condition(dir: &Path) -> Result<LoadedCondition> {
    let j = dir.join("condition.json");
    let text =
        std::fs::read_to_string(&j).with_context(|| format!("cannot read {}", j.display()))?;
    let result: ConditionResult =
        serde_json::from_str(&text).with_context(|| format!("invalid {}", j.display()))?;
    let csv = dir.join("seed-curves.csv");
    let text =
        std::fs::read_to_string(&csv).with_context(|| format!("cannot read {}", csv.display()))?;
    let mut by: std::collections::BTreeMap<(String, u64), Curve> = Default::default();
    for (i, line) in text.lines().enumerate().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        ensure!(
            f.len() == 5,
            "{}:{}: expected 5 columns",
            csv.display(),
            i + 1
        );
        let num = |k: usize| -> Result<f64> {
            f[k].parse::<f64>()
                .with_context(|| format!("{}:{}: bad number '{}'", csv.display(), i + 1, f[k]))
        };
        let c = by.entry((f[0].to_string(), num(1)? as u64)).or_default();
        c.frame.push(num(2)? as u64);
        c.r_o.push(num(3)?);
        c.r_c.push(num(4)?);
    }
    let mut agents = Vec::new();
    for a in &result.condition.agents {
        let per_seed: Vec<Curve> = by
            .iter()
            .filter(|((l, _), _)| l == &a.label)
            .map(|(_, c)| c.clone())
            .collect();
        if per_seed.is_empty() {
            bail!("{} has no curve of agent '{}'", csv.display(), a.label);
        }
        agents.push((a.label.clone(), mean_curve(&per_seed)));
    }
    let curves = ConditionCurves {
        band: band(&agents.iter().map(|x| x.1.clone()).collect::<Vec<_>>()),
        agents,
    };
    Ok(LoadedCondition { result, curves })
}

/// Write `summary.csv` and `results.json` over the conditions in `dir` (in the order given).
pub fn collect(dir: &Path, names: &[String]) -> Result<Vec<LoadedCondition>> {
    let mut all = Vec::new();
    for n in names {
        all.push(load_condition(&dir.join(n))?);
    }
    let f = |x: Option<f64>| x.map(|v| format!("{v}")).unwrap_or_default();
    let mut s = String::from(
        "condition,group,family,attack,epsilon,n_agents,n_seeds,final_frame,r_o_mean,r_o_std,\
         r_c_mean,r_c_std,delta_l2_mean,delta_l2_max,delta_linf_max,success_rate_mean,\
         success_rate_min,success_rate_max,attack_ms_mean,loop_warnings\n",
    );
    for l in &all {
        let (c, m) = (&l.result.condition, &l.result.summary);
        s.push_str(&format!(
            "{},{},{},{:?},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}\n",
            c.name,
            c.group,
            c.family,
            c.attack,
            c.epsilon,
            m.n_agents,
            m.n_seeds,
            m.final_frame,
            m.r_o_mean,
            m.r_o_std,
            m.r_c_mean,
            m.r_c_std,
            f(m.delta_l2_mean),
            f(m.delta_l2_max),
            f(m.delta_linf_max),
            f(m.success_rate_mean),
            f(m.success_rate_min),
            f(m.success_rate_max),
            f(m.attack_ms_mean),
            m.loop_warnings
        ));
    }
    crate::output::write(dir.join("summary.csv"), s)?;
    let json: Vec<&ConditionResult> = all.iter().map(|l| &l.result).collect();
    crate::output::write(
        dir.join("results.json"),
        serde_json::to_string_pretty(&json)?,
    )?;
    Ok(all)
}

/// Run every condition of `spec` into `dir` (conditions already there with the same
/// condition, protocol and weight checksums are kept), then collect.
pub fn run_spec(spec: &EvalSpec, dir: &Path, progress: bool) -> Result<Vec<LoadedCondition>> {
    spec.validate()?;
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    for c in &spec.conditions {
        let cdir = dir.join(&c.name);
        if let Ok(old) = load_condition(&cdir)
            && old.result.condition == *c
            && old.result.protocol == spec.protocol
            && old
                .result
                .sha256
                .iter()
                .all(|(f, h)| sha256_file(Path::new(f)).ok().as_ref() == Some(h))
        {
            println!("{}: up to date, kept", c.name);
            continue;
        }
        let r = run_condition(c, &spec.protocol, &cdir, progress)?;
        print_summary(&c.name, &r.summary);
    }
    let all = collect(
        dir,
        &spec
            .conditions
            .iter()
            .map(|c| c.name.clone())
            .collect::<Vec<_>>(),
    )?;
    // Last: spec.toml always describes the results beside it.
    crate::output::write_named(dir.join("spec.toml"), toml::to_string(spec)?)?;
    Ok(all)
}

/// One line per condition on stdout.
pub fn print_summary(name: &str, m: &ConditionSummary) {
    let mut line = format!(
        "{name}: {} agents x {} seeds, frame {}: r_o {:.1} ± {:.1}, r_c {:.1} ± {:.1}",
        m.n_agents,
        m.n_seeds / m.n_agents.max(1),
        m.final_frame,
        m.r_o_mean,
        m.r_o_std,
        m.r_c_mean,
        m.r_c_std
    );
    if let Some(l2) = m.delta_l2_mean {
        line += &format!(", mean ||d||_2 {l2:.4}");
    }
    if let Some(s) = m.success_rate_mean {
        line += &format!(", success {:.1} %", 100.0 * s);
    }
    if let Some(ms) = m.attack_ms_mean {
        line += &format!(", attack {ms:.2} ms/step");
    }
    if m.loop_warnings > 0 {
        line += &format!(", {} seed(s) with loop warnings", m.loop_warnings);
    }
    println!("{line}");
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(eps: f64, weights: &str, attack: Attack) -> EvalSpec {
        EvalSpec {
            protocol: Protocol::default(),
            conditions: vec![Condition {
                name: "c1".into(),
                group: "atn".into(),
                family: "OR".into(),
                attack,
                epsilon: eps,
                atn_preset: AtnPreset::Lean,
                agents: vec![AgentSpec {
                    label: "OR1".into(),
                    weights: weights.into(),
                    atn: None,
                    policy: None,
                }],
            }],
        }
    }

    #[test]
    fn specs_are_refused_with_the_reason() {
        let shipped = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/models/pong-dqn-seed1/online.safetensors"
        );
        assert!(spec(0.0, shipped, Attack::None).validate().is_ok());
        let e = spec(-1e-4, shipped, Attack::None)
            .validate()
            .unwrap_err()
            .to_string();
        assert!(e.contains("epsilon must be a finite number >= 0"), "{e}");
        let e = spec(0.0, "/no/such.safetensors", Attack::None)
            .validate()
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("weights file /no/such.safetensors does not exist"),
            "{e}"
        );
        let e = spec(1e-4, shipped, Attack::Atn)
            .validate()
            .unwrap_err()
            .to_string();
        assert!(e.contains("attack atn needs `atn`"), "{e}");
        let mut s = spec(0.0, shipped, Attack::None);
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
            delta_l2_mean: Some(l2),
            delta_l2_max: Some(2.0 * l2),
            delta_linf_max: Some(0.1),
            success_rate: Some(sr),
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
        assert_eq!(m.delta_l2_max, Some(6.0));
    }
}
