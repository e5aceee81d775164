//! Targeted projected gradient descent (Madry et al.) as a policy-induction attack: the
//! policy DQN trained for r^A picks the action a* to induce (as for FGSM, paper §5.1.3), and
//! up to K steps of PGD on CE(softmax(Q(clip01(x + δ))), a*) inside the threat's ball make the
//! frozen victim take it. Each step first runs the victim on the current input: once the victim
//! already picks a*, that sample stops (early exit), so an easy state costs one forward.
//!
//! The same loop, started from another attack's δ instead of 0, is the refinement of the
//! verified attack ([`super::verified`]).

use std::rc::Rc;

use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

use super::clip::clip_elementwise;
use super::threat::Threat;
use super::{AttackCounters, Attacker};
use seqattack_nets::QFunction;

/// The loss PGD descends toward the target action a*.
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PgdLoss {
    /// Cross-entropy of softmax(Q) against one-hot(a*) (as FGSM).
    Ce,
    /// The Carlini–Wagner gap max_{a≠a*} Q_a − Q_{a*} ([`crate::directed::margin_loss`]
    /// with κ = 0): its gradient is the direction that closes the gap, undamped by a softmax
    /// that other actions dominate.
    #[default]
    Margin,
}

impl std::fmt::Display for PgdLoss {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            PgdLoss::Ce => "ce",
            PgdLoss::Margin => "margin",
        })
    }
}

/// PGD's settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PgdConfig {
    /// K: the most gradient steps per agent step.
    pub steps: usize,
    /// The step length as a multiple of radius / K (α = step_scale · r / K; 2.5 is Madry et
    /// al.'s rule, which lets a walk from the centre reach the boundary with room to move
    /// along it).
    pub step_scale: f64,
    pub loss: PgdLoss,
    /// Stop a sample's walk as soon as the victim takes a* (false: all K steps, the budget
    /// probe's and the literature's fixed-K PGD; the victim's choice is still checked first).
    pub early_exit: bool,
}

impl Default for PgdConfig {
    fn default() -> Self {
        PgdConfig {
            steps: 20,
            step_scale: 2.5,
            loss: PgdLoss::default(),
            early_exit: true,
        }
    }
}

/// PGD settings that cannot run.
#[derive(Debug, PartialEq, thiserror::Error)]
pub enum PgdError {
    #[error("PGD steps must be at least 1, got 0")]
    Steps,
    #[error(
        "PGD step scale must be a positive finite number (alpha = scale * radius / steps), got {0}"
    )]
    StepScale(f64),
}

impl PgdConfig {
    pub fn validate(&self) -> Result<(), PgdError> {
        if self.steps == 0 {
            return Err(PgdError::Steps);
        }
        if !(self.step_scale > 0.0 && self.step_scale.is_finite()) {
            return Err(PgdError::StepScale(self.step_scale));
        }
        Ok(())
    }

    /// α = step_scale · r / K.
    pub fn alpha(&self, threat: &Threat) -> f64 {
        self.step_scale * threat.radius / self.steps as f64
    }
}

/// What one batched PGD run did.
pub struct PgdOutcome {
    /// clip01(x + δ), the input the victim was last evaluated on, per sample.
    pub adv: Tensor,
    /// Per sample: whether the victim picks the target on `adv` ([B] bool).
    pub induced: Tensor,
    /// Gradient steps taken, summed over the batch.
    pub grad_steps: u64,
}

/// `pgd_targeted`: δ₀ = `start` (or 0), then for k = 0 … K: evaluate Q(clip01(x + δ_k)); a
/// sample whose argmax is a* stops when `early_exit` (its δ is kept); the others take
/// δ_{k+1} = Π(δ_k + step(∇_δ CE)) with the threat's steepest step of length α and projection
/// ([`Threat::steepest_step`], [`Threat::project`]). Without `early_exit` every sample takes
/// all K steps (the budget probe's rule). The loss is averaged over the batch; each sample's
/// step is normalised on its own, so the batch size does not change a sample's walk.
///
/// # Shapes
/// `x`: [B, 4, 84, 84] in [0, 1]; `target`: [B] int64; `start`: like `x`, inside the ball.
pub fn pgd_targeted(
    q: &dyn Fn(&Tensor) -> Tensor,
    x: &Tensor,
    target: &Tensor,
    threat: &Threat,
    cfg: &PgdConfig,
    start: Option<&Tensor>,
    early_exit: bool,
) -> PgdOutcome {
    let x = x.detach();
    let b = x.size()[0];
    let mut delta = match start {
        Some(d) => d.detach(),
        None => x.zeros_like(),
    };
    let alpha = cfg.alpha(threat);
    let mut grad_steps = 0u64;
    for k in 0..=cfg.steps {
        // The last pass only evaluates the result: no graph.
        let last = k == cfg.steps || threat.radius <= 0.0;
        let d = delta.detach().set_requires_grad(!last);
        let adv = clip_elementwise(&(&x + &d));
        let logits = if last {
            tch::no_grad(|| q(&adv))
        } else {
            q(&adv)
        };
        let hit = logits.detach().argmax(1, false).eq_tensor(target);
        let active = if early_exit {
            hit.logical_not()
        } else {
            hit.ones_like()
        };
        let n_active = active
            .to_kind(Kind::Int64)
            .sum(Kind::Int64)
            .int64_value(&[]);
        if last || n_active == 0 {
            return PgdOutcome {
                adv: adv.detach(),
                induced: hit,
                grad_steps,
            };
        }
        let loss = match cfg.loss {
            PgdLoss::Ce => logits.cross_entropy_for_logits(target),
            PgdLoss::Margin => crate::directed::margin_loss(&logits, target, 0.0),
        };
        let g = Tensor::run_backward(&[loss], &[&d], false, false)
            .pop()
            .expect("one gradient");
        let stepped = threat.project(&(d.detach() + threat.steepest_step(&g, alpha)));
        let mask = active.view([b, 1, 1, 1]);
        delta = stepped.where_self(&mask, &d.detach());
        grad_steps += n_active as u64;
    }
    unreachable!("the loop returns at k = steps")
}

/// Counts of a policy-induction attack that runs PGD, over the steps played so far.
#[derive(Clone, Copy, Debug, Default)]
pub(super) struct Tally {
    steps: u64,
    refined: u64,
    grad_steps: u64,
}

impl Tally {
    pub(super) fn add(&mut self, grad_steps: u64) {
        self.steps += 1;
        self.refined += (grad_steps > 0) as u64;
        self.grad_steps += grad_steps;
    }
    pub(super) fn counters(&self) -> AttackCounters {
        AttackCounters {
            steps: self.steps,
            refined: self.refined,
            grad_steps: self.grad_steps,
        }
    }
}

/// The PGD adversary: the policy's desired action, induced on the victim by targeted PGD.
pub struct PgdAttack {
    pub victim: Rc<dyn QFunction>,
    pub policy: Rc<dyn QFunction>,
    pub threat: Threat,
    pub cfg: PgdConfig,
    wanted: Option<i64>,
    tally: Tally,
}

impl PgdAttack {
    pub fn new(
        victim: Rc<dyn QFunction>,
        policy: Rc<dyn QFunction>,
        threat: Threat,
        cfg: PgdConfig,
    ) -> Self {
        PgdAttack {
            victim,
            policy,
            threat,
            cfg,
            wanted: None,
            tally: Tally::default(),
        }
    }
}

impl Attacker for PgdAttack {
    fn perturb(&mut self, obs: &Tensor) -> Tensor {
        let want = tch::no_grad(|| self.policy.q_values(obs).argmax(1, false));
        let victim = self.victim.clone();
        let q = move |x: &Tensor| victim.q_values(x);
        let out = pgd_targeted(
            &q,
            obs,
            &want,
            &self.threat,
            &self.cfg,
            None,
            self.cfg.early_exit,
        );
        self.wanted = Some(want.int64_value(&[0]));
        self.tally.add(out.grad_steps);
        out.adv
    }
    fn name(&self) -> String {
        let fixed = if self.cfg.early_exit { "" } else { "-fixed" };
        format!("pgd-{}{fixed}", self.cfg.steps)
    }
    fn wanted(&self) -> Option<i64> {
        self.wanted
    }
    fn induces(&self) -> bool {
        true
    }
    fn counters(&self) -> Option<AttackCounters> {
        Some(self.tally.counters())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::threat::Norm;

    fn linear() -> impl Fn(&Tensor) -> Tensor {
        // Q(x) = W x on 2 inputs; action 0 wins at x = [0.6, 0.4] by 0.4.
        let w = Tensor::from_slice(&[1.0f32, -1.0, -1.0, 1.0]).view([2, 2]);
        move |x: &Tensor| x.flatten(1, -1).matmul(&w.tr())
    }

    #[test]
    fn pgd_stays_in_each_ball_and_flips_only_when_the_ball_allows() {
        let q = linear();
        let x = Tensor::from_slice(&[0.6f32, 0.4]).view([1, 1, 1, 2]);
        let t = Tensor::from_slice(&[1i64]);
        let cfg = PgdConfig::default();
        // L2: flipping needs δ1 − δ0 > 0.2, i.e. ‖δ‖₂ > 0.141.
        for (norm, r, flips) in [
            (Norm::L2, 0.3, true),
            (Norm::L2, 0.05, false),
            // L∞: δ1 − δ0 ≤ 2ε∞, so ε∞ > 0.1 is needed.
            (Norm::Linf, 0.15, true),
            (Norm::Linf, 0.05, false),
        ] {
            let th = Threat::ball(norm, r);
            let out = pgd_targeted(&q, &x, &t, &th, &cfg, None, true);
            let d = &out.adv - &x;
            let size = match norm {
                Norm::L2 => d.norm().double_value(&[]),
                Norm::Linf => d.abs().max().double_value(&[]),
            };
            assert!(size <= r + 1e-6, "{norm}: |δ| = {size} > {r}");
            let took = q(&out.adv).argmax(1, false).int64_value(&[0]);
            assert_eq!(
                (took == 1, out.induced.int64_value(&[0]) == 1),
                (flips, flips)
            );
            // Early exit: a flip ends the walk before K steps; a hopeless ball takes all K.
            if flips {
                assert!(out.grad_steps < cfg.steps as u64, "{}", out.grad_steps);
            } else {
                assert_eq!(out.grad_steps, cfg.steps as u64);
            }
        }
    }

    #[test]
    fn early_exit_is_per_sample_and_an_induced_start_costs_no_gradient() {
        let q = linear();
        // Sample 0 already picks action 1; sample 1 needs pushing.
        let x = Tensor::from_slice(&[0.4f32, 0.6, 0.6, 0.4]).view([2, 1, 1, 2]);
        let t = Tensor::from_slice(&[1i64, 1]);
        let th = Threat::ball(Norm::L2, 0.3);
        let out = pgd_targeted(&q, &x, &t, &th, &PgdConfig::default(), None, true);
        // The induced sample is returned untouched.
        let d0 = (out.adv.get(0) - x.get(0)).abs().max().double_value(&[]);
        assert_eq!(d0, 0.0);
        assert_eq!(
            Vec::<bool>::try_from(&out.induced).unwrap(),
            vec![true, true]
        );
        // Started where the target already wins: one forward, no gradient step.
        let start = Tensor::from_slice(&[-0.15f32, 0.15]).view([1, 1, 1, 2]);
        let x1 = x.narrow(0, 1, 1);
        let out = pgd_targeted(
            &q,
            &x1,
            &t.narrow(0, 1, 1),
            &th,
            &PgdConfig::default(),
            Some(&start),
            true,
        );
        assert_eq!(out.grad_steps, 0);
        assert!(((&out.adv - &x1) - &start).abs().max().double_value(&[]) < 1e-6);
    }

    #[test]
    fn bad_settings_are_refused() {
        let bad = PgdConfig {
            steps: 0,
            ..Default::default()
        };
        assert_eq!(bad.validate(), Err(PgdError::Steps));
        let bad = PgdConfig {
            step_scale: f64::NAN,
            ..Default::default()
        };
        assert!(
            bad.validate()
                .unwrap_err()
                .to_string()
                .contains("step scale")
        );
    }
}
