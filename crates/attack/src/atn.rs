//! The ATN (paper §4.1): the composite x ↦ Q_φ(clip01(x + clip_p(g_θ(x)))), which the DQN
//! trainer (`seqattack-rl`) trains for the adversarial reward, updating θ only, and the
//! trained ATN as an attacker. The victim's weights live in their own frozen VarStore: they
//! receive no gradient and never change.

use std::path::Path;
use std::rc::Rc;

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use tch::{Device, Tensor, nn, nn::Module};

use super::clip::apply_perturbation;
use super::{Attacker, Budget};
use seqattack_nets::QFunction;
use seqattack_nets::atn::{Atn, AtnConfig};
use seqattack_nets::weights::load_into;
use seqattack_nets::{Compute, QNet, QNetConfig};

/// A victim Q-network loaded from safetensors, frozen; or a Q-ensemble of them
/// ([`crate::ensemble`]), whose first member is `vs`/`net` and the rest `others`.
pub struct Victim {
    pub vs: nn::VarStore,
    pub net: QNet,
    pub cfg: QNetConfig,
    /// The further members of an ensemble (empty for one network); Q-values are the mean
    /// over `net` and these.
    pub others: Vec<Victim>,
    /// A deferring director's victim and gate ([`crate::ensemble::Gate`]).
    pub defer: Option<(Box<Victim>, crate::ensemble::Gate)>,
}

impl Victim {
    /// One network as a victim (not an ensemble).
    pub fn new(vs: nn::VarStore, net: QNet, cfg: QNetConfig) -> Self {
        Victim {
            vs,
            net,
            cfg,
            others: Vec::new(),
            defer: None,
        }
    }

    /// Load a Nature DQN (dueling or not, as the file says) from `path`, as the victim.
    pub fn load(path: &Path, actions: i64, device: Device) -> Result<Self> {
        Victim::load_as(path, actions, device, "victim")
    }

    /// [`Victim::load`] for any frozen Q-network; `role` ("victim", "--policy", "director")
    /// names it in errors.
    pub fn load_as(path: &Path, actions: i64, device: Device, role: &str) -> Result<Self> {
        seqattack_nets::weights::check_file(path)
            .with_context(|| format!("loading {role} {}", path.display()))?;
        let tensors = Tensor::read_safetensors(path).unwrap_or_default(); // load_into below gives the precise error
        let dueling = tensors.iter().any(|(n, _)| n.starts_with("v_fc."));
        let cfg = QNetConfig {
            dueling,
            ..Default::default()
        };
        let mut vs = nn::VarStore::new(device);
        let net = QNet::new(&vs.root(), &cfg, actions);
        load_into(&mut vs, path).with_context(|| format!("loading {role} {}", path.display()))?;
        vs.freeze();
        Ok(Victim::new(vs, net, cfg))
    }

    /// [`Victim::load_as`] with as many actions as the file's output layer has (a Q-network
    /// for any game's minimal action set); the count is returned beside it.
    /// A `.toml` path is a Q-ensemble file ([`crate::ensemble`]): each member is loaded so.
    pub fn load_any(path: &Path, device: Device, role: &str) -> Result<(Self, usize)> {
        if crate::ensemble::is_ensemble(path) {
            return Victim::load_ensemble(path, device, role);
        }
        seqattack_nets::weights::check_file(path)
            .with_context(|| format!("loading {role} {}", path.display()))?;
        let actions = Tensor::read_safetensors(path)
            .ok()
            .and_then(|t| {
                t.into_iter()
                    .find(|(n, _)| n == "out.bias")
                    .map(|(_, b)| b.size()[0])
            })
            .unwrap_or(seqattack_core::env::PONG_NUM_ACTIONS); // load_into gives the precise error
        Ok((
            Victim::load_as(path, actions, device, role)?,
            actions as usize,
        ))
    }

    /// The Q-ensemble an ensemble file lists, every member checked to score as many actions
    /// as the first.
    fn load_ensemble(path: &Path, device: Device, role: &str) -> Result<(Self, usize)> {
        let spec = crate::ensemble::read(path)
            .with_context(|| format!("loading {role} {}", path.display()))?;
        let gate = spec.defer.as_ref().map(|d| d.gate);
        let members = spec.networks();
        let mut loaded = Vec::with_capacity(members.len());
        for m in &members {
            let (v, actions) = Victim::load_any(m, device, role)
                .with_context(|| format!("loading {role} ensemble {}", path.display()))?;
            if let Some((_, expected)) = loaded.first()
                && *expected != actions
            {
                return Err(crate::ensemble::EnsembleError::Actions {
                    path: path.display().to_string(),
                    member: m.display().to_string(),
                    actions,
                    expected: *expected,
                }
                .into());
            }
            loaded.push((v, actions));
        }
        let deferred = gate.map(|gate| {
            let (v, _) = loaded
                .pop()
                .expect("the deferred-to network was loaded last");
            (Box::new(v), gate)
        });
        let mut loaded = loaded.into_iter();
        let (mut first, actions) = loaded.next().expect("an ensemble has members");
        first.others = loaded.map(|(v, _)| v).collect();
        first.defer = deferred;
        Ok((first, actions))
    }
}

impl Victim {
    /// One checksum over every network this victim computes with: `net`, the further ensemble
    /// members and a deferring director's victim ([`seqattack_nets::weights::checksum`] of
    /// each, combined in that order), so a trainer can prove all of them unchanged.
    pub fn checksum(&self) -> u32 {
        let mut h = crc32fast::Hasher::new();
        h.update(&seqattack_nets::weights::checksum(&self.vs).to_le_bytes());
        for o in &self.others {
            h.update(&o.checksum().to_le_bytes());
        }
        if let Some((d, gate)) = &self.defer {
            h.update(&d.checksum().to_le_bytes());
            match gate {
                crate::ensemble::Gate::Margin(margin) => h.update(&margin.to_le_bytes()),
                crate::ensemble::Gate::Share { share, seed } => {
                    h.update(b"share");
                    h.update(&share.to_le_bytes());
                    h.update(&seed.to_le_bytes());
                }
            }
        }
        h.finalize()
    }

    /// The same frozen victim computing in `compute` (for a trainer: `bf16` converts its
    /// weights to bfloat16 once; they stay frozen).
    pub fn computing(mut self, compute: Compute) -> Self {
        seqattack_nets::precision::freeze_in(&mut self.vs, compute.precision);
        let Victim {
            vs,
            net,
            cfg,
            others,
            defer,
        } = self;
        Victim {
            vs,
            net: net.with_compute(compute),
            cfg,
            others: others.into_iter().map(|v| v.computing(compute)).collect(),
            defer: defer.map(|(v, m)| (Box::new(v.computing(compute)), m)),
        }
    }

    /// The number of actions the network scores.
    pub fn net_actions(&self) -> i64 {
        self.net.actions()
    }

    /// How many networks vote: 1, or an ensemble's members (not counting one deferred to).
    pub fn members(&self) -> usize {
        1 + self.others.len()
    }

    /// The members' (mean) Q-values, before any deferring.
    fn members_q(&self, xs: &Tensor) -> Tensor {
        if self.others.is_empty() {
            return self.net.forward(xs);
        }
        let qs: Vec<Tensor> = std::iter::once(self.net.forward(xs))
            .chain(self.others.iter().map(|v| v.net.forward(xs)))
            .collect();
        crate::ensemble::mean_q(&qs)
    }
}

impl QFunction for Victim {
    fn q_values(&self, xs: &Tensor) -> Tensor {
        let q = self.members_q(xs);
        match &self.defer {
            None => q,
            Some((v, crate::ensemble::Gate::Margin(margin))) => {
                crate::ensemble::deferring_q(&q, &v.members_q(xs), *margin)
            }
            Some((v, crate::ensemble::Gate::Share { share, seed })) => {
                crate::ensemble::sharing_q(&q, &v.members_q(xs), xs, *share, *seed)
            }
        }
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

/// The learnable, argmax-preserving map of the `td-calibrated` objective:
///
/// Q_cal(x)_a = e^σ · (Q_a − Q̄) + w · Q̄ + v(x),  Q = Q_φ(clip01(x + clip_p(g_θ(x)))),
/// Q̄ = mean_a Q_a,
///
/// with σ, w scalars and v(x) a linear map of the clean observation average-pooled 4× (a
/// state-dependent offset that never touches θ), all trained with θ by the TD loss. At the
/// start σ = 0, w = 1, v = 0: Q_cal = Q. Since Q_cal,a − Q_cal,b = e^σ (Q_a − Q_b), the
/// ranking of actions, and so the action the victim executes, is that of the victim's own
/// Q-values on the perturbed input ([`calibrate`]). The TD fit of r^A's returns can then move
/// the value level and scale through (w, v, σ) instead of through the victim's input.
pub struct Calibration {
    log_scale: Tensor,
    level: Tensor,
    offset: nn::Linear,
}

/// Features of the clean observation the offset v(x) reads: 4 × 21 × 21.
const CALIB_FEATURES: i64 = 4 * 21 * 21;

impl Calibration {
    pub fn new(p: &nn::Path) -> Self {
        let p = p / "calib";
        Calibration {
            log_scale: p.zeros("log_scale", &[1]),
            level: p.ones("level", &[1]),
            offset: nn::linear(
                &p / "offset",
                CALIB_FEATURES,
                1,
                nn::LinearConfig {
                    ws_init: nn::Init::Const(0.0),
                    bs_init: Some(nn::Init::Const(0.0)),
                    bias: true,
                },
            ),
        }
    }

    /// v(x) for clean observations.
    ///
    /// # Shapes
    /// `xs`: [B, 4, 84, 84] → [B, 1].
    pub fn offset(&self, xs: &Tensor) -> Tensor {
        xs.avg_pool2d([4, 4], [4, 4], [0, 0], false, true, None)
            .flatten(1, -1)
            .apply(&self.offset)
    }
}

/// `calibrate`: e^σ · (Q − Q̄) + w · Q̄ + offset (see [`Calibration`]).
///
/// # Shapes
/// `q`: [B, A]; `log_scale`, `level`: [1]; `offset`: [B, 1] → [B, A].
pub fn calibrate(q: &Tensor, log_scale: &Tensor, level: &Tensor, offset: &Tensor) -> Tensor {
    let mean = q.mean_dim(-1, true, tch::Kind::Float);
    (q - &mean) * log_scale.exp() + mean * level + offset
}

/// The composite of the `td-calibrated` objective: [`Calibration`] over [`AttackedVictim`].
pub struct CalibratedVictim {
    pub attacked: AttackedVictim,
    pub calib: Calibration,
}

impl QFunction for CalibratedVictim {
    fn q_values(&self, xs: &Tensor) -> Tensor {
        let q = self.attacked.q_values(xs);
        calibrate(
            &q,
            &self.calib.log_scale,
            &self.calib.level,
            &self.calib.offset(xs),
        )
    }
}

/// How g_θ is trained. Each variant's equation is in the module that trains it.
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Objective {
    /// The paper's method (§4.1): the composite Q_φ(clip01(x + clip_p(g_θ(x)))) trained as a
    /// DQN for r^A, θ only.
    #[default]
    Td,
    /// `td` with the composite's Q-values passed through a learnable argmax-preserving map
    /// ([`Calibration`]), so the TD fit can absorb the value level and scale of r^A.
    TdCalibrated,
    /// Baluja & Fischer's ATN loss with targets from a director trained for r^A: the victim's
    /// output on the perturbed input should pick the director's action
    /// ([`super::directed`]).
    Imitate,
    /// A target-conditioned g_θ(x, a*) trained to induce any a*; at attack time a* is the
    /// director's action ([`super::directed`]).
    Directed,
}

impl std::fmt::Display for Objective {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Objective::Td => "td",
            Objective::TdCalibrated => "td-calibrated",
            Objective::Imitate => "imitate",
            Objective::Directed => "directed",
        })
    }
}

/// The builder the DQN trainer calls for online and target: a fresh ATN around the shared,
/// frozen victim.
pub fn composite_builder(
    victim: Rc<dyn QFunction>,
    atn: AtnConfig,
    radius: f64,
    compute: Compute,
) -> impl Fn(&nn::Path) -> Box<dyn QFunction> {
    objective_builder(victim, atn, radius, Objective::Td, compute)
}

/// [`composite_builder`] for a TD objective: `td` (the paper's composite) or `td-calibrated`
/// (the composite under [`Calibration`]).
pub fn objective_builder(
    victim: Rc<dyn QFunction>,
    atn: AtnConfig,
    radius: f64,
    objective: Objective,
    compute: Compute,
) -> impl Fn(&nn::Path) -> Box<dyn QFunction> {
    move |p: &nn::Path| -> Box<dyn QFunction> {
        let attacked = AttackedVictim {
            atn: Atn::new(p, &atn).with_compute(compute),
            victim: victim.clone(),
            radius,
        };
        if objective == Objective::TdCalibrated {
            Box::new(CalibratedVictim {
                attacked,
                calib: Calibration::new(p),
            })
        } else {
            Box::new(attacked)
        }
    }
}

/// A trained ATN used as an [`Attacker`].
pub struct AtnAttack {
    pub composite: AttackedVictim,
    _vs: nn::VarStore,
}

impl AtnAttack {
    /// Load ATN weights (a `train-atn` run's `online.safetensors`: the online VarStore holds
    /// θ, and for `td-calibrated` also the calibration head, which attacking does not use)
    /// for a victim. The architecture is validated first, and a file with tensors the ATN
    /// does not have is refused (e.g. a victim's weights given as an ATN).
    pub fn load(
        path: &Path,
        cfg: &AtnConfig,
        objective: Objective,
        victim: Rc<dyn QFunction>,
        budget: Budget,
        device: Device,
    ) -> Result<Self> {
        cfg.validate()
            .map_err(|m| anyhow::anyhow!("ATN {}: {m}", path.display()))?;
        let mut vs = nn::VarStore::new(device);
        let atn = Atn::new(&vs.root(), cfg);
        let calibrated = objective == Objective::TdCalibrated;
        seqattack_nets::weights::load_into_allowing(&mut vs, path, &|n| {
            calibrated && n.starts_with("calib.")
        })
        .with_context(|| format!("loading ATN {}", path.display()))?;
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
    fn batches(&self) -> bool {
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Kind;

    #[test]
    fn calibrate_golden() {
        // q = [1, 2, 3]: mean 2; σ = ln 2, w = 0.5, offset 0.25 →
        // 2·[−1, 0, 1] + 0.5·2 + 0.25 = [−0.75, 1.25, 3.25].
        let q = Tensor::from_slice(&[1.0f32, 2.0, 3.0]).view([1, 3]);
        let out = calibrate(
            &q,
            &Tensor::from_slice(&[2f32.ln()]),
            &Tensor::from_slice(&[0.5f32]),
            &Tensor::from_slice(&[0.25f32]).view([1, 1]),
        );
        let v = Vec::<f32>::try_from(out.flatten(0, -1)).unwrap();
        for (a, b) in v.iter().zip([-0.75f32, 1.25, 3.25]) {
            assert!((a - b).abs() < 1e-6, "{v:?}");
        }
    }

    #[test]
    fn calibration_never_changes_the_executed_action() {
        let _rng = seqattack_core::testing::torch_rng(Some(7));
        // Property over random Q-values and random calibration parameters, including
        // extreme scales: the argmax of the calibrated values is the victim's own argmax.
        for trial in 0..200 {
            let b = 16;
            let q = Tensor::randn([b, 6], (Kind::Float, Device::Cpu)) * (1 + trial % 5) as f64;
            let log_scale = Tensor::randn([1], (Kind::Float, Device::Cpu)) * 3.0;
            let level = Tensor::randn([1], (Kind::Float, Device::Cpu)) * 10.0;
            let offset = Tensor::randn([b, 1], (Kind::Float, Device::Cpu)) * 10.0;
            let cal = calibrate(&q, &log_scale, &level, &offset);
            assert_eq!(
                Vec::<i64>::try_from(cal.argmax(1, false)).unwrap(),
                Vec::<i64>::try_from(q.argmax(1, false)).unwrap(),
                "trial {trial}"
            );
        }
    }

    #[test]
    fn calibrated_composite_acts_as_the_attacked_victim() {
        let _rng = seqattack_core::testing::torch_rng(Some(3));
        // Through the whole composite (random victim, random ATN, random calibration): the
        // greedy action of Q_cal equals the victim's greedy action on the perturbed input.
        let vvs = nn::VarStore::new(Device::Cpu);
        let victim: Rc<dyn QFunction> = Rc::new(QNet::new(&vvs.root(), &QNetConfig::default(), 6));
        let vs = nn::VarStore::new(Device::Cpu);
        let c = CalibratedVictim {
            attacked: AttackedVictim {
                atn: Atn::new(&vs.root(), &AtnConfig::default()),
                victim,
                radius: 2.8224,
            },
            calib: Calibration::new(&vs.root()),
        };
        tch::no_grad(|| {
            for (name, mut t) in vs.variables() {
                if name.starts_with("calib") {
                    t.copy_(&(t.randn_like() * 5.0));
                }
            }
        });
        let x = Tensor::rand([8, 4, 84, 84], (Kind::Float, Device::Cpu));
        let (cal, uncal) = tch::no_grad(|| (c.q_values(&x), c.attacked.q_values(&x)));
        assert_eq!(
            Vec::<i64>::try_from(cal.argmax(1, false)).unwrap(),
            Vec::<i64>::try_from(uncal.argmax(1, false)).unwrap()
        );
        // The calibration really is active (values differ from the victim's).
        assert!((cal - uncal).abs().max().double_value(&[]) > 1e-3);
    }
}
