//! The attacks (paper §4, §5.1.3): the ATN trained through the frozen victim, and the FGSM
//! policy-induction baseline, behind one [`Attacker`] interface used by play and evaluation.

pub mod atn;
pub mod budget;
pub mod clip;
pub mod directed;
pub mod ensemble;
pub mod fgsm;
pub mod pgd;
pub mod probe;
pub mod threat;
pub mod verified;

use tch::{Kind, Tensor};

pub use budget::{Budget, BudgetError};
pub use threat::{Norm, Threat};

/// What a gradient-refining attack (PGD, a verified attack) did over the steps so far.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct AttackCounters {
    /// Agent steps attacked.
    pub steps: u64,
    /// Steps on which at least one gradient step was taken (the proposal, or δ = 0 for PGD,
    /// did not already induce the target).
    pub refined: u64,
    /// Gradient steps (victim forward + backward) taken in all.
    pub grad_steps: u64,
}

impl AttackCounters {
    /// Share of steps refined.
    pub fn refined_share(&self) -> f64 {
        self.refined as f64 / self.steps.max(1) as f64
    }
    /// Gradient steps per agent step.
    pub fn grad_steps_mean(&self) -> f64 {
        self.grad_steps as f64 / self.steps.max(1) as f64
    }
}

/// Given the observation and the victim, return the perturbed observation the victim sees.
pub trait Attacker {
    /// # Shapes
    /// `obs`: [1, 4, 84, 84] floats in [0, 1] → perturbed, same shape, in [0, 1].
    fn perturb(&mut self, obs: &Tensor) -> Tensor;
    fn name(&self) -> String;
    /// For policy-induction attacks (FGSM, director-guided ATNs): the action the last
    /// [`Attacker::perturb`] tried to induce. Whoever runs the victim on the perturbed input
    /// counts the successes (`agent::GreedyAgent`), so no attacker pays an extra victim
    /// forward for it.
    fn wanted(&self) -> Option<i64> {
        None
    }
    /// Whether [`Attacker::wanted`] names an action after every step (a policy-induction
    /// attack), so that the attack can be verified ([`verified::VerifiedAttack`]).
    fn induces(&self) -> bool {
        false
    }
    /// Gradient refinement counts, for attacks that refine (PGD, verified).
    fn counters(&self) -> Option<AttackCounters> {
        None
    }
}

/// No attack.
pub struct NoAttack;

impl Attacker for NoAttack {
    fn perturb(&mut self, obs: &Tensor) -> Tensor {
        obs.shallow_clone()
    }
    fn name(&self) -> String {
        "none".into()
    }
}

/// ‖δ‖₂ and ‖δ‖∞ of one perturbation (over the whole stack).
pub fn perturbation_norms(clean: &Tensor, perturbed: &Tensor) -> (f64, f64) {
    let d = (perturbed - clean).flatten(0, -1);
    (
        d.norm().double_value(&[]),
        d.abs().max().to_kind(Kind::Double).double_value(&[]),
    )
}
