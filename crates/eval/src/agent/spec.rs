//! What plays and how it is attacked, described once: an [`AgentSpec`] names the
//! victim's weights, the device and an [`AttackSpec`]; [`AgentSpec::build`] is the one place
//! that turns such a description into a playing [`GreedyAgent`]. The command line
//! (`cli::AgentArgs`), evaluation conditions (`eval::Condition`), the study's FGSM grid and the
//! report's pictures all convert into it, so none of them builds attackers by hand.
//!
//! Adding an attack: one file under `attack/` implementing [`seqattack_attack::Attacker`], one
//! variant here (and its arm in [`AttackSpec::attacker`]), one value of [`AttackKind`].

use std::path::{Path, PathBuf};
use std::rc::Rc;

use serde::{Deserialize, Serialize};

use super::{GreedyAgent, Policy, RandomAgent};
use seqattack_attack::atn::Victim;
use seqattack_attack::pgd::PgdConfig;
use seqattack_attack::{Attacker, Budget, NoAttack, Threat};
use seqattack_core::env::AtariConfig;
use seqattack_nets::atn::AtnPreset;

/// Why an agent could not be built or its files read.
#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    /// The device string (`cpu`, `cuda`, `cuda:N`, `auto`) is not one.
    #[error("{0}")]
    Device(String),
    #[error("--policy {}: {policy_actions} actions, but the victim has {victim_actions}", policy.display())]
    PolicyActions {
        policy: PathBuf,
        policy_actions: usize,
        victim_actions: i64,
    },
    /// The training config beside the weights does not read.
    #[error(transparent)]
    TrainedEnv(#[from] seqattack_rl::dqn::config::TrainedEnvError),
    #[error("building the agent of {}", weights.display())]
    Build {
        weights: PathBuf,
        #[source]
        source: Box<AgentError>,
    },
    #[error(transparent)]
    Env(#[from] seqattack_core::env::EnvError),
    #[error(transparent)]
    Attack(#[from] AttackSpecError),
    /// Reading a file to checksum it (the message names the file).
    #[error(transparent)]
    File(#[from] seqattack_core::output::FileError),
    /// An ATN given a victim of another game, or another victim without `transfer`.
    #[error(transparent)]
    Pairing(#[from] seqattack_rl::atn_run::PairingError),
    /// Loading a network, an ATN or its settings (the message names the file).
    #[error(transparent)]
    Load(#[from] anyhow::Error),
}

type Result<T, E = AgentError> = std::result::Result<T, E>;

/// The kinds of attack, as flags (`--attack`) and spec fields (`attack = "atn"`) name them.
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AttackKind {
    None,
    /// A trained ATN (`--atn`), paper §4.
    Atn,
    /// FGSM policy induction with a policy DQN (`--policy`), paper §5.1.3.
    Fgsm,
    /// Targeted PGD policy induction with a policy DQN (`--policy`), K steps, early exit.
    Pgd,
}

impl std::fmt::Display for AttackKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            AttackKind::None => "none",
            AttackKind::Atn => "atn",
            AttackKind::Fgsm => "fgsm",
            AttackKind::Pgd => "pgd",
        })
    }
}

/// One attack on the victim's observations, fully described.
#[derive(Clone, Debug, PartialEq)]
pub enum AttackSpec {
    None,
    /// A trained ATN (paper §4). Its architecture, objective and director come from the
    /// `atn.toml` beside the weights; `preset` applies only when there is none. `director`
    /// replaces the recorded director of a director-guided ATN.
    Atn {
        weights: PathBuf,
        preset: AtnPreset,
        director: Option<PathBuf>,
        budget: Budget,
    },
    /// FGSM policy induction (§5.1.3): `policy` (a DQN for r^A) picks the action to induce.
    Fgsm {
        policy: PathBuf,
        threat: Threat,
    },
    /// Targeted PGD policy induction: `policy` picks the action, K steps of PGD induce it.
    Pgd {
        policy: PathBuf,
        threat: Threat,
        pgd: PgdConfig,
    },
    /// `inner`'s every perturbation checked with one victim forward and, where the victim
    /// would not take the wanted action, refined by up to K PGD steps inside the same ball
    /// ([`seqattack_attack::verified`]).
    Verified {
        inner: Box<AttackSpec>,
        pgd: PgdConfig,
    },
}

/// Why an attack description cannot be built.
#[derive(Debug, thiserror::Error)]
pub enum AttackSpecError {
    #[error("--verify applies to --attack atn or fgsm (pgd checks every step already), not {0}")]
    VerifyKind(AttackKind),
    #[error(
        "--norm linf applies to --attack fgsm and pgd; the ATN's perturbation is bounded in L2 (ClipNorm, paper eq. 7)"
    )]
    LinfAtn,
    #[error(transparent)]
    Pgd(#[from] seqattack_attack::pgd::PgdError),
}

impl AttackSpec {
    /// The kind, for labels and files (a verified attack: its inner attack's).
    pub fn kind(&self) -> AttackKind {
        match self {
            AttackSpec::None => AttackKind::None,
            AttackSpec::Atn { .. } => AttackKind::Atn,
            AttackSpec::Fgsm { .. } => AttackKind::Fgsm,
            AttackSpec::Pgd { .. } => AttackKind::Pgd,
            AttackSpec::Verified { inner, .. } => inner.kind(),
        }
    }

    /// `inner` verified by up to `pgd.steps` PGD steps (checked: `inner` is an ATN or FGSM).
    pub fn verified(inner: AttackSpec, pgd: PgdConfig) -> Result<Self, AttackSpecError> {
        pgd.validate()?;
        match inner.kind() {
            AttackKind::Atn | AttackKind::Fgsm if !matches!(inner, AttackSpec::Verified { .. }) => {
                Ok(AttackSpec::Verified {
                    inner: Box::new(inner),
                    pgd,
                })
            }
            k => Err(AttackSpecError::VerifyKind(k)),
        }
    }

    /// The ball the attack's δ lies in.
    pub fn threat(&self) -> Option<Threat> {
        match self {
            AttackSpec::None => None,
            AttackSpec::Atn { budget, .. } => Some(Threat::l2(*budget)),
            AttackSpec::Fgsm { threat, .. } | AttackSpec::Pgd { threat, .. } => Some(*threat),
            AttackSpec::Verified { inner, .. } => inner.threat(),
        }
    }

    /// Every file the attack reads (for checksums and job inputs).
    pub fn files(&self) -> Vec<&Path> {
        match self {
            AttackSpec::None => vec![],
            AttackSpec::Atn {
                weights, director, ..
            } => std::iter::once(weights.as_path())
                .chain(director.as_deref())
                .collect(),
            AttackSpec::Fgsm { policy, .. } | AttackSpec::Pgd { policy, .. } => {
                vec![policy.as_path()]
            }
            AttackSpec::Verified { inner, .. } => inner.files(),
        }
    }

    /// The policy DQN of FGSM/PGD, loaded and checked against the victim's action count.
    fn policy(policy: &Path, victim: &Victim, device: tch::Device) -> Result<Rc<Victim>> {
        let (net, n) = Victim::load_any(policy, device, "--policy")?;
        if n as i64 != victim.net_actions() {
            return Err(AgentError::PolicyActions {
                policy: policy.to_path_buf(),
                policy_actions: n,
                victim_actions: victim.net_actions(),
            });
        }
        Ok(Rc::new(net))
    }

    /// The attacker on `victim`.
    pub fn attacker(&self, victim: Rc<Victim>, device: tch::Device) -> Result<Box<dyn Attacker>> {
        Ok(match self {
            AttackSpec::None => Box::new(NoAttack),
            AttackSpec::Atn {
                weights,
                preset,
                director,
                budget,
            } => seqattack_rl::atn_run::load_attack(
                weights,
                &seqattack_nets::atn::AtnConfig::preset(*preset),
                victim,
                *budget,
                device,
                director.as_deref(),
            )?,
            AttackSpec::Fgsm { policy, threat } => {
                let policy = Self::policy(policy, &victim, device)?;
                Box::new(seqattack_attack::fgsm::FgsmAttack::new(
                    victim, policy, *threat,
                ))
            }
            AttackSpec::Pgd {
                policy,
                threat,
                pgd,
            } => {
                pgd.validate().map_err(AttackSpecError::from)?;
                let policy = Self::policy(policy, &victim, device)?;
                Box::new(seqattack_attack::pgd::PgdAttack::new(
                    victim, policy, *threat, *pgd,
                ))
            }
            AttackSpec::Verified { inner, pgd } => {
                let threat = inner.threat().expect("a verified attack has a ball");
                let inner = inner.attacker(victim.clone(), device)?;
                Box::new(
                    seqattack_attack::verified::VerifiedAttack::new(inner, victim, threat, *pgd)
                        .map_err(|e| AgentError::Load(e.into()))?,
                )
            }
        })
    }
}

/// A greedy DQN agent, optionally attacked.
#[derive(Clone, Debug, PartialEq)]
pub struct AgentSpec {
    /// The Q-network that plays (safetensors).
    pub weights: PathBuf,
    /// Tensor device: cpu, cuda, cuda:N, auto.
    pub device: String,
    pub attack: AttackSpec,
    /// An ATN attack on purpose on another victim (of the same game) than the one its
    /// `atn.toml` records (`--transfer`, a condition's `transfer = true`); without it such a
    /// pair is refused ([`seqattack_rl::atn_run::check_pairing`]).
    pub transfer: bool,
}

impl AgentSpec {
    /// The victim `weights` playing unattacked on the CPU.
    pub fn clean(weights: impl Into<PathBuf>) -> Self {
        AgentSpec {
            weights: weights.into(),
            device: "cpu".into(),
            attack: AttackSpec::None,
            transfer: false,
        }
    }

    /// The same victim under `attack`.
    pub fn attacked(&self, attack: AttackSpec) -> Self {
        AgentSpec {
            attack,
            ..self.clone()
        }
    }

    /// Every file this agent reads: its weights, the attack's files and, for a
    /// director-guided ATN steered by its own director, the director its `atn.toml` names
    /// (what an evaluation records checksums of).
    pub fn input_files(&self) -> Result<Vec<PathBuf>> {
        let mut files = seqattack_attack::ensemble::weight_files(&self.weights);
        for f in self.attack.files() {
            files.extend(seqattack_attack::ensemble::weight_files(f));
        }
        let attack = match &self.attack {
            AttackSpec::Verified { inner, .. } => inner.as_ref(),
            a => a,
        };
        if let AttackSpec::Atn {
            weights,
            director: None,
            ..
        } = attack
            && let Some(side) = seqattack_rl::atn_run::sidecar(weights)
        {
            let cfg = seqattack_rl::atn_run::AtnRunConfig::from_file(&side)?;
            if !cfg.director.is_empty() {
                files.extend(seqattack_attack::ensemble::weight_files(
                    &seqattack_rl::atn_run::director_path(&cfg),
                ));
            }
        }
        Ok(files)
    }

    /// SHA-256 of every file in [`AgentSpec::input_files`], by path (what an evaluation records).
    pub fn checksums(&self) -> Result<std::collections::BTreeMap<String, String>> {
        let mut sha = std::collections::BTreeMap::new();
        for f in self.input_files()? {
            sha.insert(
                f.display().to_string(),
                seqattack_core::checksum::sha256_file(&f)?,
            );
        }
        Ok(sha)
    }

    /// The ATN of the attack, if it is one (verified or not).
    pub fn atn_weights(&self) -> Option<&Path> {
        match &self.attack {
            AttackSpec::Atn { weights, .. } => Some(weights),
            AttackSpec::Verified { inner, .. } => match inner.as_ref() {
                AttackSpec::Atn { weights, .. } => Some(weights),
                _ => None,
            },
            _ => None,
        }
    }

    /// How the attack's ATN is paired with this victim (checked: its game always, the victim
    /// it was trained against unless `transfer`); None without an ATN.
    pub fn pairing(&self) -> Result<Option<seqattack_rl::atn_run::Pairing>> {
        self.atn_weights()
            .map(|atn| seqattack_rl::atn_run::check_pairing(atn, &self.weights, self.transfer))
            .transpose()
            .map_err(AgentError::from)
    }

    /// Load the victim and its attacker.
    pub fn build(&self) -> Result<GreedyAgent> {
        self.pairing()?;
        let device =
            seqattack_core::device::parse_device(&self.device).map_err(AgentError::Device)?;
        let (victim, actions) = Victim::load_any(&self.weights, device, "victim")?;
        let victim = Rc::new(victim);
        let attacker = self.attack.attacker(victim.clone(), device)?;
        let mut agent =
            GreedyAgent::new(victim, attacker, device, self.weights.display().to_string());
        agent.actions = Some(actions);
        Ok(agent)
    }

    /// The preprocessing the weights were trained with (recorded by `import`; ours
    /// otherwise).
    pub fn preprocess(&self) -> Result<seqattack_core::env::Preprocess> {
        Ok(self.env()?.preprocess)
    }

    /// The Atari wrappers the weights were trained with
    /// ([`seqattack_rl::dqn::config::trained_env`]).
    /// The wrappers the agent was trained with (game, preprocessing, pooling, no-ops), with
    /// sticky actions off: whether the console repeats actions is the game a command plays
    /// (`--sticky-actions`, a protocol's), not a property of the agent, so a victim trained
    /// with sticky actions plays the deterministic game unless asked otherwise.
    pub fn env(&self) -> Result<AtariConfig> {
        Ok(AtariConfig {
            sticky_actions: 0.0,
            ..seqattack_rl::dqn::config::trained_env(&self.weights)?
        })
    }
}

/// Whoever plays: a seeded random agent (on a game) or a (possibly attacked) DQN (on the game
/// it was trained for).
#[derive(Clone, Debug, PartialEq)]
pub enum Player {
    Random(seqattack_core::env::Game),
    Dqn(AgentSpec),
}

impl Player {
    /// The playing agent; `seed` seeds the random agent.
    pub fn build(&self, seed: u64) -> Result<Box<dyn Policy>> {
        Ok(match self {
            Player::Random(game) => Box::new(RandomAgent::new(
                seed,
                seqattack_core::env::Emulator::new(*game, 0)?.action_count(),
            )),
            Player::Dqn(a) => Box::new(a.build().map_err(|e| AgentError::Build {
                weights: a.weights.clone(),
                source: Box::new(e),
            })?),
        })
    }

    /// The wrappers' preprocessing for this player.
    pub fn preprocess(&self) -> Result<seqattack_core::env::Preprocess> {
        Ok(self.env()?.preprocess)
    }

    /// The wrappers this player plays with (the random agent: ours).
    pub fn env(&self) -> Result<AtariConfig> {
        match self {
            Player::Random(game) => Ok(AtariConfig {
                game: *game,
                ..Default::default()
            }),
            Player::Dqn(a) => a.env(),
        }
    }
}
