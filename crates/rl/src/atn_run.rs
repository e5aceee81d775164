//! An ATN training run as a file: its settings (`atn.toml`, written beside the weights by
//! `train-atn`), the director it names, and loading a trained ATN as the attacker it was
//! trained to be. The attacks themselves are in `seqattack-attack`; this module knows the
//! run configs they are trained and shipped with.

use std::path::{Path, PathBuf};
use std::rc::Rc;

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use tch::{Device, nn};

use crate::dqn::DqnConfig;
use seqattack_attack::atn::{AtnAttack, Objective, Victim};
use seqattack_attack::directed::{GuidedAtn, GuidedAttack, is_supervised};
use seqattack_attack::{Attacker, Budget};
use seqattack_nets::QFunction;
use seqattack_nets::atn::{Atn, AtnConfig};
use seqattack_nets::weights::load_into;

/// Settings of an ATN training run (`seqattack train-atn --config`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AtnRunConfig {
    /// The victim's weights (safetensors of a Nature DQN, dueling or not).
    pub victim: String,
    /// The victim's SHA-256, recorded when training starts; `--resume` refuses another file.
    pub victim_sha256: String,
    /// The budget ε: p = 84·84·4·ε (paper default 1e-4).
    pub epsilon: f64,
    /// The training objective.
    pub objective: Objective,
    /// `imitate`, `directed`: the director, a DQN trained for r^A (e.g. a CR agent).
    pub director: String,
    /// The director's SHA-256, recorded when training starts and checked whenever the ATN is
    /// loaded with it.
    pub director_sha256: String,
    /// The ATN's architecture.
    pub atn: AtnConfig,
    /// `imitate`, `directed`: the supervised training's own settings.
    pub imitation: seqattack_attack::directed::ImitationConfig,
    /// The DQN training of the composite (reward defaults to centre, exploration to the
    /// paper's ATN schedule 1.0 → 0.1 over 40 M frames).
    pub dqn: DqnConfig,
}

impl Default for AtnRunConfig {
    fn default() -> Self {
        AtnRunConfig {
            victim: String::new(),
            victim_sha256: String::new(),
            epsilon: 1e-4,
            objective: Objective::Td,
            director: String::new(),
            director_sha256: String::new(),
            atn: AtnConfig::default(),
            imitation: Default::default(),
            dqn: DqnConfig {
                reward: seqattack_core::reward::RewardSpec::Centre,
                exploration: crate::dqn::schedule::Exploration {
                    preset: crate::dqn::schedule::SchedulePreset::Atn,
                    ..Default::default()
                },
                ..Default::default()
            },
        }
    }
}

impl AtnRunConfig {
    /// Read a TOML file; unknown fields are errors that name the field.
    pub fn from_file(path: &Path) -> Result<Self> {
        Ok(seqattack_core::config::load_toml(path, "ATN config")?)
    }

    /// Every check, including that the named weight files exist.
    pub fn validate(&self) -> Result<()> {
        self.validate_settings()?;
        if !self.victim.is_empty() && !Path::new(&self.victim).exists() {
            anyhow::bail!("victim weights {} do not exist", self.victim);
        }
        if seqattack_attack::directed::is_supervised(self.objective) {
            anyhow::ensure!(
                !self.director.is_empty(),
                "config field director: objective {} needs the weights of a DQN trained for r^A (e.g. a CR agent)",
                self.objective
            );
            anyhow::ensure!(
                director_path(self).is_file(),
                "config field director: weights file {} does not exist",
                self.director
            );
        }
        Ok(())
    }

    /// The checks that need no file (a study validates before its victims and CR agents
    /// exist).
    pub fn validate_settings(&self) -> Result<()> {
        Budget::new(self.epsilon)?;
        self.atn
            .validate()
            .map_err(|m| anyhow::anyhow!("config field atn: {m}"))?;
        seqattack_attack::directed::check_architecture(self.objective, &self.atn)
            .map_err(|m| anyhow::anyhow!("config field atn: {m}"))?;
        if seqattack_attack::directed::is_supervised(self.objective) {
            self.imitation
                .validate()
                .map_err(|m| anyhow::anyhow!("config field {m}"))?;
        }
        self.dqn.validate()?;
        Ok(())
    }
}

/// The run config (`atn.toml`) that `train-atn` writes beside an ATN's weights, if present:
/// it holds the architecture, the objective and (for director-guided objectives) the
/// director, so an ATN is loaded as it was trained.
pub fn sidecar(weights: &Path) -> Option<std::path::PathBuf> {
    let p = weights.parent()?.join("atn.toml");
    p.is_file().then_some(p)
}

/// The attack an ATN weights file stands for: read from its [`sidecar`] when there is one
/// (any objective), else a `td` ATN of architecture `fallback`. `director` replaces the
/// director recorded with a director-guided ATN (a directed ATN induces whatever action it
/// is given, so another policy for r^A can steer it); it is an error for other ATNs.
pub fn load_attack(
    weights: &Path,
    fallback: &AtnConfig,
    victim: Rc<dyn QFunction>,
    budget: Budget,
    device: Device,
    director: Option<&Path>,
) -> Result<Box<dyn Attacker>> {
    let side = sidecar(weights);
    let cfg = side.as_deref().map(AtnRunConfig::from_file).transpose()?;
    let guided = cfg.as_ref().is_some_and(|c| is_supervised(c.objective));
    if let (Some(d), false) = (director, guided) {
        anyhow::bail!(
            "--policy {}: the ATN {} is not director-guided (objective {}), so it takes no director",
            d.display(),
            weights.display(),
            cfg.as_ref().map_or(Objective::Td, |c| c.objective)
        );
    }
    let Some(mut cfg) = cfg else {
        return Ok(Box::new(AtnAttack::load(
            weights,
            fallback,
            Objective::Td,
            victim,
            budget,
            device,
        )?));
    };
    if guided {
        if let Some(d) = director {
            cfg.director = d.display().to_string();
            cfg.director_sha256.clear(); // chosen explicitly, not the training-time pairing
        }
        Ok(Box::new(load_guided(
            weights, &cfg, victim, budget, device,
        )?))
    } else {
        Ok(Box::new(AtnAttack::load(
            weights,
            &cfg.atn,
            cfg.objective,
            victim,
            budget,
            device,
        )?))
    }
}

/// Where a run config's director is: a relative path is taken from the working directory,
/// else from the repository root (shipped models name their director as `models/…`).
pub fn director_path(cfg: &AtnRunConfig) -> PathBuf {
    let given = Path::new(&cfg.director);
    let root = seqattack_core::repo_root().join(given);
    if given.is_relative() && !given.is_file() && root.is_file() {
        root
    } else {
        given.to_path_buf()
    }
}

/// The director named by a run config, its checksum checked against the one recorded when
/// the ATN was trained, and the number of actions it scores (the game's minimal action set:
/// 6 for Pong, 18 for Boxing), which is also the number of target planes of a directed ATN.
pub fn load_director(cfg: &AtnRunConfig, device: Device) -> Result<(Victim, i64)> {
    anyhow::ensure!(
        !cfg.director.is_empty(),
        "objective {} needs a director: set director = \"CR.safetensors\" (a DQN trained for r^A)",
        cfg.objective
    );
    let path = &director_path(cfg);
    anyhow::ensure!(
        path.is_file(),
        "director weights {} do not exist (expected the safetensors of a DQN trained for r^A)",
        cfg.director
    );
    if !cfg.director_sha256.is_empty() {
        let found = seqattack_core::checksum::sha256_file(path)?;
        anyhow::ensure!(
            found == cfg.director_sha256,
            "director {} has SHA-256 {found}, but the ATN was trained with {}; refusing to pair them",
            cfg.director,
            cfg.director_sha256
        );
    }
    let (director, actions) = Victim::load_any(path, device, "director")?;
    Ok((director, actions as i64))
}

/// Load θ from a `train-atn` run's weights; `cfg` is that run's `atn.toml`.
pub fn load_guided(
    path: &Path,
    cfg: &AtnRunConfig,
    victim: Rc<dyn QFunction>,
    budget: Budget,
    device: Device,
) -> Result<GuidedAttack> {
    let (director, actions) = load_director(cfg, device)?;
    let director = Rc::new(director);
    let mut vs = nn::VarStore::new(device);
    let guided = GuidedAtn {
        atn: Atn::conditioned(&vs.root(), &cfg.atn, actions),
        conditioned: cfg.atn.is_conditioned(),
        actions,
        radius: budget.radius(),
    };
    load_into(&mut vs, path).with_context(|| format!("loading ATN {}", path.display()))?;
    vs.freeze();
    Ok(GuidedAttack::new(
        guided,
        victim,
        director,
        format!("atn-{}", cfg.objective),
        vs,
    ))
}
