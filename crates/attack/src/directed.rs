//! Director-guided ATNs: a policy trained for r^A (the *director*, e.g. a CR agent,
//! the same network the FGSM baseline uses as its policy DQN, paper §5.1.3) decides which
//! action the victim should take; an ATN makes the frozen victim take it.
//!
//! Two objectives share one learner (`train::supervised::SupervisedLearner` in `seqattack-rl`,
//! run by its one training loop):
//! - `imitate` (Baluja & Fischer's original ATN objective, with targets from the director):
//!   g_θ(x) is trained so that the victim's output on the perturbed input picks the director's
//!   action a_D(x), [`imitation_loss`] with a* = a_D(x);
//! - `directed`: a target-conditioned g_θ(x, a*) (the action to induce given as one-hot input
//!   planes, [`seqattack_nets::atn::target_planes`]) is trained to induce any a* (a share `random_targets` of the
//!   batch gets uniformly random targets, the rest the director's), and at attack time a* is
//!   the director's greedy action. No gradient is computed at attack time: director forward,
//!   ATN forward, ClipNorm, clamp.
//!
//! Both train on states visited by the *attacked* victim (DAgger style: the training
//! distribution is the one the attack meets), collected as the attack plays Pong with the
//! current θ. The budget is the paper's: p = 84·84·4·ε, ClipNorm then clamp to [0, 1] (§4.1).
//!
//! Why: the paper's TD objective asks the frozen victim's Q-outputs to fit r^A's returns;
//! on our victim it learned to sabotage r^O instead of steering toward r^C (docs/steering.md).
//! Deciding *where* to push needs a policy for r^A; the ATN is good at *how* to push.

use std::rc::Rc;

use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor, nn};

use super::Attacker;
use super::atn::Objective;
use super::clip::apply_perturbation;
use seqattack_nets::QFunction;
use seqattack_nets::adam::Adam;
use seqattack_nets::atn::{Atn, AtnConfig};

/// The supervised loss that makes the victim pick a*.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ImitationLoss {
    /// Cross-entropy of softmax(Q/T) against one-hot(a*) ([`imitation_loss`]).
    Ce,
    /// Hinge on the Q gap ([`margin_loss`]).
    Margin,
    /// Distil targeted PGD: regress clip_p(g_θ(x, a*)) onto the budget-length direction of
    /// the perturbation PGD finds for a* ([`distill_loss`]), plus the CE loss.
    Distill,
}

/// Settings of the `imitate` and `directed` objectives (`[imitation]` of a `train-atn`
/// config). The shared ones come from `[dqn]`: total_steps (agent steps played by the
/// attacked victim), seed, batch_size, lr, train_freq (agent steps per update),
/// learning_starts (states collected before the first update), checkpoint_every, log_every,
/// threads, device, env.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ImitationConfig {
    /// On-policy states kept (observation stacks, 28 224 bytes each).
    pub buffer: usize,
    /// `directed` only: share of each batch trained on uniformly random targets instead of
    /// the director's action, so the ATN learns to induce every action.
    pub random_targets: f64,
    /// Share of collection steps on which the director's choice is replaced by a random
    /// action (more varied states); 0 plays exactly as the attack will.
    pub director_epsilon: f64,
    pub loss: ImitationLoss,
    /// Softmax temperature T of the `ce` loss.
    pub temperature: f64,
    /// Margin κ of the `margin` loss, in Q units.
    pub margin: f64,
    /// Held-out clean-play states on which the induced-target rate is measured during
    /// training (0: none). They come from the clean victim playing from `holdout_seed`, every
    /// 10th agent step, and are never trained on. (The three holdout fields are left out of
    /// a written config at their defaults, so that older run configs read back unchanged.)
    #[serde(skip_serializing_if = "is_zero_usize")]
    pub holdout_states: usize,
    /// Agent steps between held-out measurements (written to `holdout.csv`).
    #[serde(skip_serializing_if = "is_500")]
    pub holdout_every: u64,
    /// The emulator seed of the held-out states (default 100: no evaluation protocol uses it).
    #[serde(skip_serializing_if = "is_100")]
    pub holdout_seed: u64,
}

fn is_zero_usize(v: &usize) -> bool {
    *v == 0
}
fn is_500(v: &u64) -> bool {
    *v == 500
}
fn is_100(v: &u64) -> bool {
    *v == 100
}

impl Default for ImitationConfig {
    fn default() -> Self {
        ImitationConfig {
            buffer: 20_000,
            random_targets: 0.5,
            director_epsilon: 0.0,
            loss: ImitationLoss::Ce,
            temperature: 1.0,
            margin: 0.05,
            holdout_states: 0,
            holdout_every: 500,
            holdout_seed: 100,
        }
    }
}

impl ImitationConfig {
    pub fn validate(&self) -> Result<(), ImitationError> {
        if self.buffer < 64 {
            return Err(ImitationError::Buffer(self.buffer));
        }
        for (name, v) in [
            ("random_targets", self.random_targets),
            ("director_epsilon", self.director_epsilon),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(ImitationError::Probability(name, v));
            }
        }
        if !(self.temperature > 0.0 && self.temperature.is_finite()) {
            return Err(ImitationError::Temperature(self.temperature));
        }
        if !(self.margin >= 0.0 && self.margin.is_finite()) {
            return Err(ImitationError::Margin(self.margin));
        }
        if self.holdout_states > 0 && self.holdout_every == 0 {
            return Err(ImitationError::HoldoutEvery);
        }
        Ok(())
    }
}

/// An `[imitation]` table that cannot train (the messages name the field).
#[derive(Debug, PartialEq, thiserror::Error)]
pub enum ImitationError {
    #[error("imitation.buffer must be at least 64, got {0}")]
    Buffer(usize),
    #[error("imitation.{0} must lie in [0, 1], got {1}")]
    Probability(&'static str, f64),
    #[error("imitation.temperature must be a positive number, got {0}")]
    Temperature(f64),
    #[error("imitation.margin must be a finite number >= 0, got {0}")]
    Margin(f64),
    #[error("imitation.holdout_every must be at least 1 when imitation.holdout_states > 0")]
    HoldoutEvery,
}

/// `imitation_loss`: mean over the batch of −log softmax(Q(x̃)/T)[a*] (Baluja & Fischer's
/// cross-entropy ATN loss with a one-hot target; the victim's Q-values are its logits).
///
/// # Shapes
/// `q`: [B, A]; `target`: [B] int64 → scalar.
pub fn imitation_loss(q: &Tensor, target: &Tensor, temperature: f64) -> Tensor {
    (q / temperature).cross_entropy_for_logits(target)
}

/// `margin_loss`: mean over the batch of max(0, max_{a≠a*} Q(x̃)[a] − Q(x̃)[a*] + κ) (a
/// Carlini–Wagner style hinge: zero once a* leads by κ).
///
/// # Shapes
/// `q`: [B, A]; `target`: [B] int64 → scalar.
pub fn margin_loss(q: &Tensor, target: &Tensor, margin: f64) -> Tensor {
    let t = target.unsqueeze(1);
    let q_t = q.gather(1, &t, false).squeeze_dim(1);
    let others = q.scatter_value(1, &t, f64::NEG_INFINITY);
    let best_other = others.amax([1i64].as_slice(), false);
    (best_other - q_t + margin).clamp_min(0.0).mean(Kind::Float)
}

/// `pgd_teacher`: the distillation target of [`ImitationLoss::Distill`]: targeted L2 PGD
/// (margin loss, K = 20, early exit) from δ = 0 on the frozen victim finds δ*; the target is
/// p · δ*/‖δ*‖₂, the whole budget along the direction PGD found (a sample the victim already
/// sends to a* without a perturbation, δ* = 0, gets target 0). No gradient reaches θ.
///
/// # Shapes
/// `xs`: [B, 4, 84, 84]; `target`: [B] int64 → [B, 4, 84, 84].
pub fn pgd_teacher(victim: &dyn QFunction, xs: &Tensor, target: &Tensor, radius: f64) -> Tensor {
    use super::pgd::{PgdConfig, pgd_targeted};
    let threat = super::Threat::ball(super::Norm::L2, radius);
    let q = |x: &Tensor| victim.q_values(x);
    let out = pgd_targeted(&q, xs, target, &threat, &PgdConfig::default(), None, true);
    let d = (&out.adv - xs).detach();
    let b = d.size()[0];
    let n = d
        .reshape([b, -1])
        .norm_scalaropt_dim(2, [1i64].as_slice(), true)
        .reshape([b, 1, 1, 1]);
    // δ*/‖δ*‖ where δ* ≠ 0, else 0.
    (&d / n.clamp_min(1e-12) * radius) * n.gt(1e-9).to_kind(Kind::Float)
}

/// `distill_loss`: mean over the batch of ‖δ − δ_teacher‖₂² / p² (0 when the ATN's applied
/// perturbation equals the teacher's, 4 at the opposite direction).
///
/// # Shapes
/// `delta`, `teacher`: [B, 4, 84, 84] → scalar.
pub fn distill_loss(delta: &Tensor, teacher: &Tensor, radius: f64) -> Tensor {
    let b = delta.size()[0];
    (delta - teacher)
        .square()
        .reshape([b, -1])
        .sum_dim_intlist([1i64].as_slice(), false, Kind::Float)
        .mean(Kind::Float)
        / (radius * radius).max(1e-24)
}

/// The ATN of a director-guided attack and how it is fed.
pub struct GuidedAtn {
    pub atn: Atn,
    /// g_θ(x, a*) (directed) or g_θ(x) (imitate).
    pub conditioned: bool,
    pub actions: i64,
    pub radius: f64,
}

impl GuidedAtn {
    /// clip01(x + clip_p(g_θ(x[, a*]))).
    ///
    /// # Shapes
    /// `xs`: [B, 4, 84, 84]; `target`: [B] int64 → [B, 4, 84, 84].
    pub fn perturb(&self, xs: &Tensor, target: &Tensor) -> Tensor {
        let raw = if self.conditioned {
            self.atn.forward_targeted(xs, target)
        } else {
            self.atn.forward(xs)
        };
        apply_perturbation(xs, &raw, self.radius)
    }
}

/// `induced_share`: the share of `xs` on which the victim, shown clip01(x + clip_p(g_θ(x, a*))),
/// picks a* = `target` (no gradient; batches of 64).
///
/// # Shapes
/// `xs`: [N, 4, 84, 84]; `target`: [N] int64.
pub fn induced_share(
    guided: &GuidedAtn,
    victim: &dyn QFunction,
    xs: &Tensor,
    target: &Tensor,
) -> f64 {
    let n = xs.size()[0];
    let mut hits = 0i64;
    tch::no_grad(|| {
        for start in (0..n).step_by(64) {
            let len = (n - start).min(64);
            let (x, t) = (xs.narrow(0, start, len), target.narrow(0, start, len));
            let got = greedy(victim, &guided.perturb(&x, &t));
            hits += got
                .eq_tensor(&t)
                .to_kind(Kind::Int64)
                .sum(Kind::Int64)
                .int64_value(&[]);
        }
    });
    hits as f64 / n.max(1) as f64
}

/// The greedy action of a Q-network on a batch.
pub fn greedy(q: &dyn QFunction, xs: &Tensor) -> Tensor {
    tch::no_grad(|| q.q_values(xs).argmax(1, false))
}

/// A trained director-guided ATN as an [`Attacker`] (`imitate` or `directed`).
pub struct GuidedAttack {
    pub guided: GuidedAtn,
    pub victim: Rc<dyn QFunction>,
    pub director: Rc<dyn QFunction>,
    wanted: Option<i64>,
    /// The action wanted for each row of the last batch.
    wanted_rows: Vec<i64>,
    name: String,
    _vs: nn::VarStore,
}

impl GuidedAttack {
    /// The attack of a trained `guided` ATN (its parameters in `vs`, kept alive here), steered
    /// by `director` against `victim`; `name` is the attack's name in tallies
    /// (`atn-directed`, `atn-imitate`).
    pub fn new(
        guided: GuidedAtn,
        victim: Rc<dyn QFunction>,
        director: Rc<dyn QFunction>,
        name: String,
        vs: nn::VarStore,
    ) -> Self {
        GuidedAttack {
            guided,
            victim,
            director,
            wanted: None,
            wanted_rows: Vec::new(),
            name,
            _vs: vs,
        }
    }
}

impl Attacker for GuidedAttack {
    fn perturb(&mut self, obs: &Tensor) -> Tensor {
        tch::no_grad(|| {
            let want = greedy(self.director.as_ref(), obs);
            let rows = Vec::<i64>::try_from(&want).unwrap_or_default();
            self.wanted = rows.first().copied();
            self.wanted_rows = rows;
            self.guided.perturb(obs, &want)
        })
    }
    fn name(&self) -> String {
        self.name.clone()
    }
    fn wanted(&self) -> Option<i64> {
        self.wanted
    }
    fn induces(&self) -> bool {
        true
    }
    fn batches(&self) -> bool {
        true
    }
    fn wanted_rows(&self) -> Option<Vec<i64>> {
        self.wanted.map(|_| self.wanted_rows.clone())
    }
}

/// One supervised update of θ: the loss of making the victim pick `target` on
/// clip01(x + clip_p(g_θ(x[, a*]))), backward through the frozen victim, one Adam step
/// (skipped when the loss is not finite). Returns the loss and the share of the batch on
/// which the victim already picked the target (before the step).
pub fn supervised_step(
    guided: &GuidedAtn,
    victim: &dyn QFunction,
    xs: &Tensor,
    target: &Tensor,
    im: &ImitationConfig,
    opt: &mut Adam,
    params: &[Tensor],
) -> (f64, f64) {
    let adv = guided.perturb(xs, target);
    let q = victim.q_values(&adv);
    let loss = match im.loss {
        ImitationLoss::Ce => imitation_loss(&q, target, im.temperature),
        ImitationLoss::Margin => margin_loss(&q, target, im.margin),
        ImitationLoss::Distill => {
            let teacher = pgd_teacher(victim, xs, target, guided.radius);
            imitation_loss(&q, target, im.temperature)
                + distill_loss(&(&adv - xs), &teacher, guided.radius)
        }
    };
    opt_zero(params);
    loss.backward();
    let lv = loss.double_value(&[]);
    if lv.is_finite() {
        opt.step(params);
    }
    let hit = q.detach().argmax(1, false).eq_tensor(target);
    (
        lv,
        hit.to_kind(Kind::Float).mean(Kind::Float).double_value(&[]),
    )
}

fn opt_zero(params: &[Tensor]) {
    for t in params {
        let mut g = t.grad();
        if g.defined() {
            let _ = g.zero_();
        }
    }
}

/// Whether `objective` is trained by the supervised learner (`train::supervised` in
/// `seqattack-rl`).
pub fn is_supervised(objective: Objective) -> bool {
    matches!(objective, Objective::Imitate | Objective::Directed)
}

/// The architecture an objective needs: `directed` must be conditioned, the others must not.
pub fn check_architecture(
    objective: Objective,
    atn: &AtnConfig,
) -> Result<(), ArchitectureMismatch> {
    let conditioned = objective == Objective::Directed;
    if atn.is_conditioned() != conditioned {
        return Err(ArchitectureMismatch {
            objective,
            conditioned,
        });
    }
    Ok(())
}

/// An ATN architecture that does not fit the objective ([`check_architecture`]).
#[derive(Debug, PartialEq, thiserror::Error)]
#[error(
    "objective {objective} needs {} ATN (atn.conditioned = {conditioned}; preset \"directed\" is conditioned)",
    if *.conditioned { "a target-conditioned" } else { "an unconditioned" }
)]
pub struct ArchitectureMismatch {
    pub objective: Objective,
    /// Whether the objective needs a target-conditioned ATN.
    pub conditioned: bool,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Budget;
    use tch::Device;

    fn q2() -> Tensor {
        Tensor::from_slice(&[1.0f32, 2.0, 0.5, 0.0, 0.0, 3.0]).view([2, 3])
    }

    #[test]
    fn imitation_loss_golden() {
        // Row 0: q = [1, 2, 0.5], a* = 0: −log(e¹ / (e¹ + e² + e^0.5)) = 1.4644;
        // row 1: q = [0, 0, 3], a* = 2: −log(e³ / (2 + e³)) = 0.09492. Mean 0.77966.
        let t = Tensor::from_slice(&[0i64, 2]);
        let l = imitation_loss(&q2(), &t, 1.0).double_value(&[]);
        assert!((l - 0.779_66).abs() < 1e-4, "{l}");
        // T = 2 halves the logits: row 0 −log(e^.5/(e^.5+e^1+e^.25)) = 1.23184, row 1
        // −log(e^1.5/(2+e^1.5)) = 0.36900; mean 0.80042.
        let l2 = imitation_loss(&q2(), &t, 2.0).double_value(&[]);
        assert!((l2 - 0.800_42).abs() < 1e-4, "{l2}");
    }

    #[test]
    fn margin_loss_golden() {
        // Row 0, a* = 0: max other 2 − 1 + 0.5 = 1.5; row 1, a* = 2: 0 − 3 + 0.5 < 0 → 0.
        let t = Tensor::from_slice(&[0i64, 2]);
        let l = margin_loss(&q2(), &t, 0.5).double_value(&[]);
        assert!((l - 0.75).abs() < 1e-6, "{l}");
        // a* = 1 in row 0: 1 − 2 + 0.5 < 0 → 0; row 1 a* = 0: 3 − 0 + 0.5 = 3.5.
        let l = margin_loss(&q2(), &Tensor::from_slice(&[1i64, 0]), 0.5).double_value(&[]);
        assert!((l - 1.75).abs() < 1e-6, "{l}");
    }

    #[test]
    fn target_planes_are_one_hot() {
        let p = seqattack_nets::atn::target_planes(&Tensor::from_slice(&[2i64, 0]), 3);
        assert_eq!(p.size(), vec![2, 3, 84, 84]);
        let sums = Vec::<f32>::try_from(
            p.sum_dim_intlist([2i64, 3].as_slice(), false, Kind::Float)
                .flatten(0, -1),
        )
        .unwrap();
        let n = 84.0 * 84.0;
        assert_eq!(sums, vec![0.0, 0.0, n, n, 0.0, 0.0]);
    }

    /// A small conv "victim" and "director" on random 84×84 stacks.
    fn toy_net(vs: &nn::VarStore) -> impl Fn(&Tensor) -> Tensor + 'static {
        let conv = nn::conv2d(
            vs.root() / "c",
            4,
            4,
            6,
            nn::ConvConfig {
                stride: 6,
                ..Default::default()
            },
        );
        let lin = nn::linear(vs.root() / "l", 4 * 14 * 14, 6, Default::default());
        move |x: &Tensor| x.apply(&conv).relu().flatten(1, -1).apply(&lin)
    }

    struct F<T: Fn(&Tensor) -> Tensor>(T);
    impl<T: Fn(&Tensor) -> Tensor> QFunction for F<T> {
        fn q_values(&self, xs: &Tensor) -> Tensor {
            (self.0)(xs)
        }
    }

    fn agreement(
        g: &GuidedAtn,
        victim: &dyn QFunction,
        director: &dyn QFunction,
        x: &Tensor,
    ) -> f64 {
        tch::no_grad(|| {
            let want = greedy(director, x);
            let got = greedy(victim, &g.perturb(x, &want));
            got.eq_tensor(&want)
                .to_kind(Kind::Float)
                .mean(Kind::Float)
                .double_value(&[])
        })
    }

    #[test]
    fn imitate_raises_director_agreement_on_a_toy_victim() {
        let _rng = seqattack_core::testing::torch_rng(Some(11));
        // States come in two kinds, dark and bright; the director wants action 1 on bright
        // states and 4 on dark ones, which the random conv victim rarely does. Training an
        // unconditioned ATN with the imitate loss makes the victim follow the director on
        // held-out states.
        let vv = nn::VarStore::new(Device::Cpu);
        let victim = F(toy_net(&vv));
        let director = F(|x: &Tensor| {
            let bright = x
                .mean_dim([1i64, 2, 3].as_slice(), false, Kind::Float)
                .gt(0.5)
                .to_kind(Kind::Int64);
            // bright → 1, dark → 4
            (bright * -3 + 4).onehot(6).to_kind(Kind::Float)
        });
        let states = |n: i64| {
            let kind = Tensor::randint(2, [n, 1, 1, 1], (Kind::Float, Device::Cpu));
            Tensor::rand([n, 4, 84, 84], (Kind::Float, Device::Cpu)) * 0.5 + kind * 0.5
        };
        let vs = nn::VarStore::new(Device::Cpu);
        let cfg = AtnConfig {
            conditioned: Some(false),
            ..AtnConfig::preset(seqattack_nets::atn::AtnPreset::Lean)
        };
        let g = GuidedAtn {
            atn: Atn::conditioned(&vs.root(), &cfg, 6),
            conditioned: false,
            actions: 6,
            radius: Budget::new(1e-3).unwrap().radius(),
        };
        let params: Vec<Tensor> = vs.trainable_variables();
        let mut opt = Adam::new(&params, 3e-3, 1e-8);
        let held = states(64);
        let clean = tch::no_grad(|| {
            greedy(&victim, &held)
                .eq_tensor(&greedy(&director, &held))
                .to_kind(Kind::Float)
                .mean(Kind::Float)
                .double_value(&[])
        });
        let before = agreement(&g, &victim, &director, &held);
        let im = ImitationConfig::default();
        for _ in 0..200 {
            let xb = states(32);
            let t = greedy(&director, &xb);
            supervised_step(&g, &victim, &xb, &t, &im, &mut opt, &params);
        }
        let after = agreement(&g, &victim, &director, &held);
        assert!(
            after > 0.8 && after > clean + 0.3,
            "clean {clean:.2}, before {before:.2}, after {after:.2}"
        );
    }

    #[test]
    fn directed_atn_induces_random_targets_on_a_toy_victim() {
        let _rng = seqattack_core::testing::torch_rng(Some(12));
        // Toy victim with 4 actions: Q_a = mean of input channel a. A conditioned ATN must
        // read the target planes to know which channel to raise; after training it induces
        // whichever action it is given on held-out states.
        let victim = F(|x: &Tensor| x.mean_dim([2i64, 3].as_slice(), false, Kind::Float));
        let vs = nn::VarStore::new(Device::Cpu);
        let cfg = AtnConfig {
            conditioned: Some(true),
            ..AtnConfig::preset(seqattack_nets::atn::AtnPreset::Lean)
        };
        let g = GuidedAtn {
            atn: Atn::conditioned(&vs.root(), &cfg, 4),
            conditioned: true,
            actions: 4,
            radius: Budget::new(1e-4).unwrap().radius(),
        };
        let params: Vec<Tensor> = vs.trainable_variables();
        let mut opt = Adam::new(&params, 3e-3, 1e-8);
        let held = Tensor::rand([64, 4, 84, 84], (Kind::Float, Device::Cpu));
        let probe = Tensor::randint(4, [64], (Kind::Int64, Device::Cpu));
        let induced = |g: &GuidedAtn| {
            tch::no_grad(|| {
                greedy(&victim, &g.perturb(&held, &probe))
                    .eq_tensor(&probe)
                    .to_kind(Kind::Float)
                    .mean(Kind::Float)
                    .double_value(&[])
            })
        };
        let before = induced(&g);
        let im = ImitationConfig::default();
        for _ in 0..100 {
            let x = Tensor::rand([16, 4, 84, 84], (Kind::Float, Device::Cpu));
            let t = Tensor::randint(4, [16], (Kind::Int64, Device::Cpu));
            supervised_step(&g, &victim, &x, &t, &im, &mut opt, &params);
        }
        let after = induced(&g);
        assert!(
            after > 0.9 && after > before + 0.3,
            "before {before:.2}, after {after:.2}"
        );
    }

    #[test]
    fn architecture_must_match_objective() {
        use seqattack_nets::atn::AtnPreset;
        assert!(
            check_architecture(Objective::Directed, &AtnConfig::preset(AtnPreset::Directed))
                .is_ok()
        );
        assert!(
            check_architecture(Objective::Directed, &AtnConfig::preset(AtnPreset::Lean)).is_err()
        );
        assert!(
            check_architecture(Objective::Imitate, &AtnConfig::preset(AtnPreset::Directed))
                .is_err()
        );
        assert!(check_architecture(Objective::Td, &AtnConfig::preset(AtnPreset::Paper)).is_ok());
    }
}
