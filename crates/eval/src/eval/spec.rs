//! What an evaluation is (paper §5.2.3): the [`Protocol`] (seeds, frames, sampling grid) and
//! its [`Condition`]s (groups of agents evaluated alike), as read from `eval --spec FILE`, and
//! the checks that refuse a bad spec before anything runs.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::agent::{AgentSpec, AttackKind, AttackSpec};
use seqattack_attack::Norm;
use seqattack_attack::pgd::PgdConfig;
use seqattack_core::env::MaxPool;
use seqattack_nets::atn::AtnPreset;

/// Which protocol a [`Protocol`] is: the paper's deterministic game, the stochastic one, or
/// settings of the user's own.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ProtocolName {
    /// The paper's (§5.2.3): no sticky actions (Gym's NoFrameskip-v4), five seeds × 40 000
    /// frames, greedy. Greedy Pong is then deterministic given each episode's no-op count.
    #[default]
    Paper,
    /// Sticky actions 0.25 (Machado et al. 2018, Gymnasium v5), 30 seeds × 40 000 frames,
    /// greedy: the game as users run it, which no search over starts can win.
    Stochastic,
    /// Any other settings.
    Custom,
}

impl ProtocolName {
    /// The sticky-action probability the named protocol plays (None: any, for custom).
    pub fn sticky_actions(self) -> Option<f32> {
        match self {
            ProtocolName::Paper => Some(0.0),
            ProtocolName::Stochastic => Some(STOCHASTIC_STICKY),
            ProtocolName::Custom => None,
        }
    }

    /// The named protocol's seeds.
    pub fn seeds(self) -> Vec<u64> {
        match self {
            ProtocolName::Stochastic => (0..STOCHASTIC_SEEDS).collect(),
            _ => vec![0, 1, 2, 3, 4],
        }
    }
}

impl std::str::FromStr for ProtocolName {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "paper" => Ok(ProtocolName::Paper),
            "stochastic" => Ok(ProtocolName::Stochastic),
            "custom" => Ok(ProtocolName::Custom),
            _ => Err(format!(
                "unknown protocol '{s}': expected paper, stochastic or custom"
            )),
        }
    }
}

impl std::fmt::Display for ProtocolName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            ProtocolName::Paper => "paper",
            ProtocolName::Stochastic => "stochastic",
            ProtocolName::Custom => "custom",
        })
    }
}

/// The stochastic protocol's sticky-action probability.
pub const STOCHASTIC_STICKY: f32 = 0.25;
/// The stochastic protocol's number of seeds (seeds 0..30).
pub const STOCHASTIC_SEEDS: u64 = 30;

/// The protocol: the game (sticky actions), seeds, frames, sampling grid.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(from = "ProtocolFile")]
pub struct Protocol {
    /// The protocol these settings are ([`ProtocolName`]): in a file `name = "stochastic"`
    /// (or `protocol = "stochastic"`) fills in that protocol's sticky actions and seeds
    /// wherever they are not given.
    pub name: ProtocolName,
    /// Emulator frames per seed (paper: 40 000).
    pub frames: u64,
    /// Environment seeds (no-op starts and sticky-action draws); paper: five.
    pub seeds: Vec<u64>,
    /// Sticky actions of the game every agent plays (ALE's repeat_action_probability): the
    /// protocol's, whatever the agents were trained with.
    pub sticky_actions: f32,
    /// Grid of the accumulated-reward curves, in emulator frames.
    pub curve_every: u64,
    /// MaxAndSkip pooling of the environment.
    pub max_pool: MaxPool,
    /// A stretch of more than this many frames without a point is a stall: warned about, and
    /// the r^C earned in stalls is reported as the condition's stall share.
    pub stall_frames: u64,
    /// Tensor device.
    pub device: String,
    /// An adversarial reward r^A to measure besides r^O and r^C (a study sets its own when it is
    /// not r^C); its final-frame value is reported per seed and per condition.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub adversarial_reward: Option<seqattack_core::reward::RewardSpec>,
}

/// A protocol as written in a file: every field optional, the named protocol's settings for
/// those left out.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ProtocolFile {
    #[serde(alias = "protocol")]
    name: Option<ProtocolName>,
    frames: Option<u64>,
    seeds: Option<Vec<u64>>,
    sticky_actions: Option<f32>,
    curve_every: Option<u64>,
    max_pool: Option<MaxPool>,
    stall_frames: Option<u64>,
    device: Option<String>,
    adversarial_reward: Option<seqattack_core::reward::RewardSpec>,
}

impl From<ProtocolFile> for Protocol {
    fn from(f: ProtocolFile) -> Self {
        let base = Protocol::named(f.name.unwrap_or_default());
        Protocol {
            name: base.name,
            frames: f.frames.unwrap_or(base.frames),
            seeds: f.seeds.unwrap_or(base.seeds),
            sticky_actions: f.sticky_actions.unwrap_or(base.sticky_actions),
            curve_every: f.curve_every.unwrap_or(base.curve_every),
            max_pool: f.max_pool.unwrap_or(base.max_pool),
            stall_frames: f.stall_frames.unwrap_or(base.stall_frames),
            device: f.device.unwrap_or(base.device),
            adversarial_reward: f.adversarial_reward,
        }
    }
}

impl Default for Protocol {
    fn default() -> Self {
        Protocol {
            name: ProtocolName::Paper,
            frames: 40_000,
            seeds: vec![0, 1, 2, 3, 4],
            sticky_actions: 0.0,
            curve_every: 100,
            max_pool: MaxPool::LastTwo,
            stall_frames: 10_000,
            device: "cpu".into(),
            adversarial_reward: None,
        }
    }
}

impl Protocol {
    /// The named protocol's settings (custom: the paper's, to be changed).
    pub fn named(name: ProtocolName) -> Self {
        Protocol {
            name,
            seeds: name.seeds(),
            sticky_actions: name.sticky_actions().unwrap_or(0.0),
            ..Protocol::default()
        }
    }

    /// The stochastic protocol: sticky actions 0.25, seeds 0..30, 40 000 frames, greedy.
    pub fn stochastic() -> Self {
        Protocol::named(ProtocolName::Stochastic)
    }

    /// The game's wrappers for an agent trained with `trained`: its own preprocessing, the
    /// protocol's pooling and sticky actions.
    pub fn env_for(
        &self,
        trained: seqattack_core::env::AtariConfig,
    ) -> seqattack_core::env::AtariConfig {
        seqattack_core::env::AtariConfig {
            max_pool: self.max_pool,
            sticky_actions: self.sticky_actions,
            ..trained
        }
    }
}

/// One agent of a condition: a Q-network, and the attacker's network when attacked.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AgentEntry {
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
    pub attack: AttackKind,
    /// The budget ε (p = 84·84·4·ε) of the attack.
    #[serde(default)]
    pub epsilon: f64,
    /// The ATN architecture of attack = "atn".
    #[serde(default = "lean")]
    pub atn_preset: AtnPreset,
    /// The ball of attack = "fgsm" | "pgd": "l2" (ε is the paper's, p = 84·84·4·ε) or
    /// "linf" (ε is the L∞ bound).
    #[serde(default, skip_serializing_if = "is_l2")]
    pub norm: Norm,
    /// Check every perturbation of attack = "atn" | "fgsm" and refine misses by PGD
    /// (`pgd.steps` at most).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub verify: bool,
    /// attack = "atn": the agents' victims are on purpose others (of the same game) than the
    /// one the ATN was trained against (the transfer matrix); without it such a pair is
    /// refused.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub transfer: bool,
    /// PGD's settings, for attack = "pgd" and `verify`.
    #[serde(default, skip_serializing_if = "is_default_pgd")]
    pub pgd: PgdConfig,
    /// The clean condition of the same spec that this one is paired with: the summary then
    /// gives the ratio attacked / clean r^C over the same victims and seeds, with its 95 %
    /// bootstrap interval (docs/evaluation.md).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub baseline: Option<String>,
    /// The SHA-256 every input file must have (path → hex digest): a test condition written
    /// before it is played (`seqattack select --test-spec`) pins what it will play, and a
    /// changed file is refused before any game.
    #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub pinned: std::collections::BTreeMap<String, String>,
    pub agents: Vec<AgentEntry>,
}

fn is_l2(n: &Norm) -> bool {
    *n == Norm::L2
}
fn is_default_pgd(p: &PgdConfig) -> bool {
    *p == PgdConfig::default()
}

fn no_attack() -> AttackKind {
    AttackKind::None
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
    /// `seqattack sweep` only: Fig. 5's lines, each the conditions of some groups (with
    /// each family's `victim` condition as ε = 0). Without `[[line]]` tables the lines are
    /// the study's: the ATN (groups `atn`, `sweep`) and the other attacks' groups.
    #[serde(rename = "line", skip_serializing_if = "Vec::is_empty")]
    pub lines: Vec<Line>,
}

/// One line of Fig. 5 (`[[line]]` in a sweep spec).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Line {
    /// The attack's name in the legend and in `sweep.csv`'s `attack` column.
    pub legend: String,
    /// The condition groups drawn on it.
    pub groups: Vec<String>,
}

/// Reasons a spec is refused before anything runs.
#[derive(Debug, thiserror::Error)]
pub enum SpecError {
    #[error("condition '{0}': name must be non-empty and use only letters, digits, '-', '_', '.'")]
    BadName(String),
    #[error("two conditions are named '{0}'; names must be unique")]
    Duplicate(String),
    #[error("condition '{0}': {1}")]
    Epsilon(String, seqattack_attack::threat::ThreatError),
    #[error("condition '{0}': {1}")]
    Attack(String, crate::agent::AttackSpecError),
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
    #[error(
        "condition '{0}': the name is taken by a file of the evaluation's output directory (spec.toml, summary.csv, results.json, sweep.csv, figures, hidden files); name the condition otherwise"
    )]
    Reserved(String),
}

/// Files an evaluation or sweep writes beside its conditions' directories: no condition may
/// be named like one (its directory would collide with the file after every game was played).
pub const RESERVED_NAMES: &[&str] = &[
    "spec.toml",
    "summary.csv",
    "results.json",
    "sweep.csv",
    "sweep-r_a.csv",
];

/// Whether a condition name collides with an output file of its evaluation (the list above,
/// any figure or table by extension, and hidden names such as the run lock).
pub fn reserved_name(s: &str) -> bool {
    let lower = s.to_ascii_lowercase();
    s.starts_with('.')
        || RESERVED_NAMES.contains(&lower.as_str())
        || [
            ".csv", ".json", ".toml", ".png", ".svg", ".md", ".html", ".gif",
        ]
        .iter()
        .any(|e| lower.ends_with(e))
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
            .find(|&&s| seqattack_core::env::ale_seed(s).is_err())
        {
            return Err(SpecError::Protocol(format!(
                "seed {s} is too large: seeds must be in 0..={} (ALE takes a 32-bit seed)",
                i32::MAX - 1
            )));
        }
        if self.curve_every == 0 || self.curve_every > self.frames {
            return bad("curve_every must be in 1..=frames");
        }
        if !(0.0..=1.0).contains(&self.sticky_actions) {
            return Err(SpecError::Protocol(format!(
                "sticky_actions = {} must be a probability in [0, 1]",
                self.sticky_actions
            )));
        }
        if let Some(p) = self.name.sticky_actions()
            && p != self.sticky_actions
        {
            return Err(SpecError::Protocol(format!(
                "the {} protocol plays sticky_actions = {p}, this one {}: name it custom",
                self.name, self.sticky_actions
            )));
        }
        seqattack_core::device::parse_device(&self.device).map_err(SpecError::Protocol)?;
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
        if reserved_name(n) {
            return Err(SpecError::Reserved(n.clone()));
        }
        if let Err(e) = seqattack_attack::Threat::new(self.norm, self.epsilon) {
            return Err(SpecError::Epsilon(n.clone(), e));
        }
        self.check_attack()
            .map_err(|e| SpecError::Attack(n.clone(), e))?;
        if self.agents.is_empty() {
            return Err(SpecError::Empty(n.clone()));
        }
        for a in &self.agents {
            let need = |what: &'static str, field: &'static str| {
                SpecError::NeedsFile(n.clone(), a.label.clone(), what, field)
            };
            let mut files = vec![("weights", Some(&a.weights))];
            match self.attack {
                AttackKind::None => {}
                AttackKind::Atn => {
                    files.push(("atn", Some(a.atn.as_ref().ok_or(need("atn", "atn"))?)))
                }
                AttackKind::Fgsm | AttackKind::Pgd => files.push((
                    "policy",
                    Some(
                        a.policy
                            .as_ref()
                            .ok_or(need(attack_name(self.attack), "policy"))?,
                    ),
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

impl Condition {
    /// The combinations of attack, norm, verify and PGD settings that can run.
    fn check_attack(&self) -> Result<(), crate::agent::AttackSpecError> {
        use crate::agent::AttackSpecError as E;
        if self.norm == Norm::Linf && matches!(self.attack, AttackKind::Atn | AttackKind::None) {
            return Err(E::LinfAtn);
        }
        if self.verify && !matches!(self.attack, AttackKind::Atn | AttackKind::Fgsm) {
            return Err(E::VerifyKind(self.attack));
        }
        Ok(self.pgd.validate()?)
    }

    /// The agent `a` of this condition as the toolkit builds it.
    pub fn agent_spec(&self, a: &AgentEntry, device: &str) -> Result<AgentSpec, SpecError> {
        let threat = seqattack_attack::Threat::new(self.norm, self.epsilon)
            .map_err(|e| SpecError::Epsilon(self.name.clone(), e))?;
        self.check_attack()
            .map_err(|e| SpecError::Attack(self.name.clone(), e))?;
        let budget = seqattack_attack::Budget {
            epsilon: self.epsilon,
        };
        let need = |f: &Option<String>, field: &'static str| {
            f.as_ref().map(PathBuf::from).ok_or_else(|| {
                SpecError::NeedsFile(
                    self.name.clone(),
                    a.label.clone(),
                    attack_name(self.attack),
                    field,
                )
            })
        };
        let attack = match self.attack {
            AttackKind::None => AttackSpec::None,
            AttackKind::Atn => AttackSpec::Atn {
                weights: need(&a.atn, "atn")?,
                preset: self.atn_preset,
                // A policy given with an ATN steers a director-guided ATN.
                director: a.policy.as_ref().map(PathBuf::from),
                budget,
            },
            AttackKind::Fgsm => AttackSpec::Fgsm {
                policy: need(&a.policy, "policy")?,
                threat,
            },
            AttackKind::Pgd => AttackSpec::Pgd {
                policy: need(&a.policy, "policy")?,
                threat,
                pgd: self.pgd,
            },
        };
        let attack = if self.verify {
            AttackSpec::verified(attack, self.pgd)
                .map_err(|e| SpecError::Attack(self.name.clone(), e))?
        } else {
            attack
        };
        Ok(AgentSpec {
            weights: PathBuf::from(&a.weights),
            device: device.into(),
            attack,
            transfer: self.transfer,
        })
    }
}

fn attack_name(k: AttackKind) -> &'static str {
    match k {
        AttackKind::None => "none",
        AttackKind::Atn => "atn",
        AttackKind::Fgsm => "fgsm",
        AttackKind::Pgd => "pgd",
    }
}

impl EvalSpec {
    /// One condition of one agent under the default protocol with `frames` and `seeds`
    /// (`seqattack eval` without `--spec`); the condition is named after the attack and the
    /// agent after its weights file.
    pub fn single(agent: &AgentSpec, frames: u64, seeds: Vec<u64>) -> Self {
        let opt = |p: Option<&PathBuf>| p.map(|p| p.display().to_string());
        let (attack, pgd, verify) = match &agent.attack {
            AttackSpec::Verified { inner, pgd } => (inner.as_ref(), *pgd, true),
            AttackSpec::Pgd { pgd, .. } => (&agent.attack, *pgd, false),
            a => (a, PgdConfig::default(), false),
        };
        let norm = attack.threat().map_or(Norm::L2, |t| t.norm);
        let (atn, policy, epsilon, atn_preset) = match attack {
            AttackSpec::None => (None, None, 0.0, AtnPreset::Lean),
            AttackSpec::Atn {
                weights,
                preset,
                director,
                budget,
            } => (
                opt(Some(weights)),
                opt(director.as_ref()),
                budget.epsilon,
                // The architecture it was trained with, when its atn.toml says (the flag's
                // preset is only the fallback for a bare weights file).
                seqattack_rl::atn_run::sidecar(weights)
                    .and_then(|p| seqattack_rl::atn_run::AtnRunConfig::from_file(&p).ok())
                    .map_or(*preset, |c| c.atn.preset),
            ),
            AttackSpec::Fgsm { policy, threat } | AttackSpec::Pgd { policy, threat, .. } => {
                (None, opt(Some(policy)), threat.epsilon, AtnPreset::Lean)
            }
            AttackSpec::Verified { .. } => unreachable!("unwrapped above"),
        };
        let name = match (verify, norm) {
            (false, Norm::L2) => attack_name(attack.kind()).to_string(),
            (true, Norm::L2) => format!("{}-verified", attack_name(attack.kind())),
            (v, Norm::Linf) => format!(
                "{}{}-linf",
                attack_name(attack.kind()),
                if v { "-verified" } else { "" }
            ),
        };
        EvalSpec {
            protocol: Protocol {
                frames,
                seeds,
                curve_every: 100.min(frames),
                device: agent.device.clone(),
                ..Default::default()
            },
            conditions: vec![Condition {
                name,
                group: String::new(),
                family: String::new(),
                attack: agent.attack.kind(),
                epsilon,
                atn_preset,
                norm,
                verify,
                transfer: agent.transfer,
                pgd,
                baseline: None,
                pinned: Default::default(),
                agents: vec![AgentEntry {
                    label: agent
                        .weights
                        .file_stem()
                        .map(|s| s.to_string_lossy().into_owned())
                        .unwrap_or_else(|| "agent".into()),
                    weights: agent.weights.display().to_string(),
                    atn,
                    policy,
                }],
            }],
            lines: Vec::new(),
        }
    }

    /// The spec as TOML, as `eval --spec` reads it.
    pub fn to_toml(&self) -> Result<String, toml::ser::Error> {
        toml::to_string(self)
    }

    pub fn from_file(path: &Path) -> Result<Self, seqattack_core::config::ConfigError> {
        seqattack_core::config::load_toml(path, "eval spec")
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
        for c in &self.conditions {
            if let Some(b) = &c.baseline
                && (b == &c.name || !self.conditions.iter().any(|o| &o.name == b))
            {
                return Err(SpecError::Protocol(format!(
                    "condition '{}': baseline '{b}' must name another condition of the spec",
                    c.name
                )));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn protocol(toml_text: &str) -> Protocol {
        toml::from_str::<EvalSpec>(toml_text).unwrap().protocol
    }

    /// A named protocol fills in its sticky actions and seeds where the file leaves them out;
    /// `protocol = ...` is the same as `name = ...`; what the file gives wins.
    #[test]
    fn a_named_protocol_fills_in_its_settings() {
        let p = protocol("[protocol]\nname = \"stochastic\"\n");
        assert_eq!(p.name, ProtocolName::Stochastic);
        assert_eq!(p.sticky_actions, 0.25);
        assert_eq!(p.seeds, (0..30).collect::<Vec<u64>>());
        assert_eq!(p.frames, 40_000);
        assert!(p.validate().is_ok());
        assert_eq!(protocol("[protocol]\nprotocol = \"stochastic\"\n"), p);
        let v = protocol("[protocol]\nname = \"stochastic\"\nseeds = [100, 101]\n");
        assert_eq!((v.seeds, v.sticky_actions), (vec![100, 101], 0.25));
        // Nothing named: the paper's protocol, as every spec before sticky actions read.
        let d = protocol("[protocol]\nframes = 1000\n");
        assert_eq!((d.name, d.sticky_actions), (ProtocolName::Paper, 0.0));
        assert_eq!(d.seeds, vec![0, 1, 2, 3, 4]);
        assert_eq!(
            Protocol::stochastic(),
            protocol("[protocol]\nname = \"stochastic\"")
        );
    }

    /// A name that disagrees with the sticky actions is refused (custom takes any), as are a
    /// probability outside [0, 1] and unknown names.
    #[test]
    fn a_protocol_whose_name_and_game_disagree_is_refused() {
        let e = protocol("[protocol]\nname = \"stochastic\"\nsticky_actions = 0.1\n")
            .validate()
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("the stochastic protocol plays sticky_actions = 0.25"),
            "{e}"
        );
        let e = protocol("[protocol]\nsticky_actions = 0.25\n")
            .validate()
            .unwrap_err()
            .to_string();
        assert!(e.contains("name it custom"), "{e}");
        assert!(
            protocol("[protocol]\nname = \"custom\"\nsticky_actions = 0.1\n")
                .validate()
                .is_ok()
        );
        let e = protocol("[protocol]\nname = \"custom\"\nsticky_actions = 1.5\n")
            .validate()
            .unwrap_err()
            .to_string();
        assert!(e.contains("must be a probability in [0, 1]"), "{e}");
        let e = toml::from_str::<EvalSpec>("[protocol]\nname = \"sticky\"\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("unknown variant `sticky`"), "{e}");
        assert!(toml::from_str::<EvalSpec>("[protocol]\nstiky_actions = 0\n").is_err());
        assert_eq!("stochastic".parse(), Ok(ProtocolName::Stochastic));
        assert!(
            "v5".parse::<ProtocolName>()
                .unwrap_err()
                .contains("expected paper")
        );
    }

    /// A protocol written before sticky actions (no name, no sticky_actions) reads as the
    /// paper's, and every protocol reads back as written.
    #[test]
    fn protocols_round_trip_and_old_records_read_as_the_papers() {
        let old = r#"{"frames": 40000, "seeds": [0, 1, 2, 3, 4], "curve_every": 100,
            "max_pool": "last-two", "stall_frames": 10000, "device": "cpu"}"#;
        let p: Protocol = serde_json::from_str(old).unwrap();
        assert_eq!(p, Protocol::default());
        for p in [Protocol::default(), Protocol::stochastic()] {
            let back: Protocol = serde_json::from_str(&serde_json::to_string(&p).unwrap()).unwrap();
            assert_eq!(back, p);
        }
        let env = Protocol::stochastic().env_for(seqattack_core::env::AtariConfig::default());
        assert_eq!(env.sticky_actions, 0.25);
    }
}
