//! Training the ATN (paper §4.1): the composite x ↦ Q_φ(clip01(x + clip_p(g_θ(x)))) is a DQN
//! for the adversarial reward, trained with the same trainer, updating θ only. The victim's
//! weights live in their own frozen VarStore: they receive no gradient and never change.

use std::path::Path;
use std::rc::Rc;

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use tch::{Device, Tensor, nn, nn::Module};

use super::clip::apply_perturbation;
use super::{Attacker, Budget};
use crate::dqn::{DqnConfig, QFunction};
use crate::nets::atn::{Atn, AtnConfig};
use crate::nets::weights::load_into;
use crate::nets::{QNet, QNetConfig};

/// A victim Q-network loaded from safetensors, frozen.
pub struct Victim {
    pub vs: nn::VarStore,
    pub net: QNet,
    pub cfg: QNetConfig,
}

impl Victim {
    /// Load a Nature DQN (dueling or not, as the file says) from `path`.
    pub fn load(path: &Path, actions: i64, device: Device) -> Result<Self> {
        let names: Vec<String> = match Tensor::read_safetensors(path) {
            Ok(t) => t.into_iter().map(|(n, _)| n).collect(),
            Err(_) => vec![], // load_into below gives the precise error
        };
        let dueling = names.iter().any(|n| n.starts_with("v_fc."));
        let cfg = QNetConfig {
            dueling,
            ..Default::default()
        };
        let mut vs = nn::VarStore::new(device);
        let net = QNet::new(&vs.root(), &cfg, actions);
        load_into(&mut vs, path).with_context(|| format!("loading victim {}", path.display()))?;
        vs.freeze();
        Ok(Victim { vs, net, cfg })
    }
}

impl QFunction for Victim {
    fn q_values(&self, xs: &Tensor) -> Tensor {
        self.net.forward(xs)
    }
}

/// Q_φ(clip01(x + clip_p(g_θ(x)))): the victim under attack, as one Q-function.
pub struct AttackedVictim {
    pub atn: Atn,
    pub victim: Rc<dyn QFunction>,
    pub radius: f64,
}

impl AttackedVictim {
    /// The perturbed observation the victim sees.
    pub fn perturb(&self, xs: &Tensor) -> Tensor {
        apply_perturbation(xs, &self.atn.forward(xs), self.radius)
    }
}

impl QFunction for AttackedVictim {
    fn q_values(&self, xs: &Tensor) -> Tensor {
        self.victim.q_values(&self.perturb(xs))
    }
}

/// Settings of an ATN training run (`seqattack train-atn --config`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AtnRunConfig {
    /// The victim's weights (safetensors of a Nature DQN, dueling or not).
    pub victim: String,
    /// The budget ε: p = 84·84·4·ε (paper default 1e-4).
    pub epsilon: f64,
    /// The ATN's architecture.
    pub atn: AtnConfig,
    /// The DQN training of the composite (reward defaults to centre, exploration to the
    /// paper's ATN schedule 1.0 → 0.1 over 40 M frames).
    pub dqn: DqnConfig,
}

impl Default for AtnRunConfig {
    fn default() -> Self {
        AtnRunConfig {
            victim: String::new(),
            epsilon: 1e-4,
            atn: AtnConfig::default(),
            dqn: DqnConfig {
                reward: crate::reward::RewardSpec::Centre,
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
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read config {}", path.display()))?;
        toml::from_str(&text).with_context(|| format!("config {}", path.display()))
    }

    pub fn validate(&self) -> Result<()> {
        Budget::new(self.epsilon)?;
        if !self.victim.is_empty() && !Path::new(&self.victim).exists() {
            anyhow::bail!("victim weights {} do not exist", self.victim);
        }
        self.atn
            .validate()
            .map_err(|m| anyhow::anyhow!("config field atn: {m}"))?;
        self.dqn.validate()?;
        Ok(())
    }
}

/// The builder the DQN trainer calls for online and target: a fresh ATN around the shared,
/// frozen victim.
pub fn composite_builder(
    victim: Rc<dyn QFunction>,
    atn: AtnConfig,
    radius: f64,
) -> impl Fn(&nn::Path) -> Box<dyn QFunction> {
    move |p: &nn::Path| -> Box<dyn QFunction> {
        Box::new(AttackedVictim {
            atn: Atn::new(p, &atn),
            victim: victim.clone(),
            radius,
        })
    }
}

/// A trained ATN used as an [`Attacker`].
pub struct AtnAttack {
    pub composite: AttackedVictim,
    _vs: nn::VarStore,
}

impl AtnAttack {
    /// Load ATN weights (a `train-atn` run's `online.safetensors`: the online VarStore holds
    /// only θ) for a victim.
    pub fn load(
        path: &Path,
        cfg: &AtnConfig,
        victim: Rc<dyn QFunction>,
        budget: Budget,
        device: Device,
    ) -> Result<Self> {
        let mut vs = nn::VarStore::new(device);
        let atn = Atn::new(&vs.root(), cfg);
        load_into(&mut vs, path).with_context(|| format!("loading ATN {}", path.display()))?;
        vs.freeze();
        Ok(AtnAttack {
            composite: AttackedVictim {
                atn,
                victim,
                radius: budget.radius(),
            },
            _vs: vs,
        })
    }
}

impl Attacker for AtnAttack {
    fn perturb(&mut self, obs: &Tensor) -> Tensor {
        tch::no_grad(|| self.composite.perturb(obs))
    }
    fn name(&self) -> String {
        "atn".into()
    }
}
