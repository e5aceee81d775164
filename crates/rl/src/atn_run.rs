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
    /// The victim's SHA-256, recorded when training starts; `--resume` refuses another file, and
    /// the trained ATN refuses another victim unless told it transfers ([`check_pairing`]).
    pub victim_sha256: String,
    /// The budget ε: p = 84·84·4·ε (paper default 1e-4).
    pub epsilon: f64,
    /// The training objective.
    pub objective: Objective,
    /// `imitate`, `directed`: the director, a DQN trained for r^A (e.g. a CR agent).
    pub director: String,
    /// The director's SHA-256, recorded when training starts and checked whenever the ATN is
    /// loaded with it (an ensemble's covers its members' weights,
    /// [`seqattack_attack::ensemble::sha256_with_members`]).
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

/// Why an ATN refuses the victim it is given (§4: an ATN is trained through one frozen victim,
/// on one game).
#[derive(Debug, thiserror::Error)]
pub enum PairingError {
    #[error(
        "the ATN {atn} was trained on {atn_game} (its atn.toml, dqn.env.game), but the victim {victim} plays {victim_game}: an ATN attacks victims of its own game"
    )]
    Game {
        atn: PathBuf,
        atn_game: seqattack_core::env::Game,
        victim: PathBuf,
        victim_game: seqattack_core::env::Game,
    },
    #[error(
        "the ATN {atn} was trained against the victim {recorded} (SHA-256 {recorded_sha256}, its atn.toml), but the victim given, {victim}, is another file (SHA-256 {found}); pass --transfer (in a spec: transfer = true) to attack another victim of the same game with it on purpose"
    )]
    Victim {
        atn: PathBuf,
        recorded: String,
        recorded_sha256: String,
        victim: PathBuf,
        found: String,
    },
    #[error("checking the ATN {atn} against its victim: {source}")]
    Read {
        atn: PathBuf,
        #[source]
        source: anyhow::Error,
    },
}

/// How an ATN and the victim it attacks are paired.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Pairing {
    /// No `atn.toml` beside the weights (nothing recorded to check), or none recorded.
    Unrecorded,
    /// The victim the ATN was trained against.
    Trained,
    /// Another victim of the same game, on purpose (`--transfer`): the one it was trained
    /// against, by path.
    Transfer { trained_against: String },
}

/// Check that the ATN `atn` may attack `victim`: always of the ATN's game; the very victim its
/// `atn.toml` records (by SHA-256, an ensemble's over its members) unless `transfer`.
pub fn check_pairing(atn: &Path, victim: &Path, transfer: bool) -> Result<Pairing, PairingError> {
    let read = |source: anyhow::Error| PairingError::Read {
        atn: atn.to_path_buf(),
        source,
    };
    let Some(side) = sidecar(atn) else {
        return Ok(Pairing::Unrecorded);
    };
    let cfg = AtnRunConfig::from_file(&side).map_err(read)?;
    let victim_game = crate::dqn::config::trained_env(victim)
        .map_err(|e| read(e.into()))?
        .game;
    if victim_game != cfg.dqn.env.game {
        return Err(PairingError::Game {
            atn: atn.to_path_buf(),
            atn_game: cfg.dqn.env.game,
            victim: victim.to_path_buf(),
            victim_game,
        });
    }
    if cfg.victim_sha256.is_empty() {
        return Ok(Pairing::Unrecorded);
    }
    let found =
        seqattack_attack::ensemble::sha256_with_members(victim).map_err(|e| read(e.into()))?;
    match (found == cfg.victim_sha256, transfer) {
        (true, _) => Ok(Pairing::Trained),
        (false, true) => Ok(Pairing::Transfer {
            trained_against: cfg.victim,
        }),
        (false, false) => Err(PairingError::Victim {
            atn: atn.to_path_buf(),
            recorded: cfg.victim,
            recorded_sha256: cfg.victim_sha256,
            victim: victim.to_path_buf(),
            found,
        }),
    }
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
    let root = seqattack_core::data_home().join(given);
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
        path.exists(),
        "director weights {} do not exist (expected the safetensors of a DQN trained for r^A)",
        cfg.director
    );
    anyhow::ensure!(
        path.is_file(),
        "director {} is not a regular file (a device, a directory or a link to one); expected the safetensors of a DQN trained for r^A",
        cfg.director
    );
    if !cfg.director_sha256.is_empty() {
        // An ensemble director's covers every member's weights, not only its list.
        let found = seqattack_attack::ensemble::sha256_with_members(path)?;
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
    // The victim's action count, from one forward of a blank observation.
    let victim_actions = tch::no_grad(|| {
        victim
            .q_values(&tch::Tensor::zeros(
                [1, 4, 84, 84],
                (tch::Kind::Float, device),
            ))
            .size()[1]
    });
    anyhow::ensure!(
        actions == victim_actions,
        "the director {} scores {actions} actions, but the victim {victim_actions}: a director-guided ATN induces the victim's actions, so director and victim must play the same game",
        cfg.director,
    );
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
