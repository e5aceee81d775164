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
    /// Whether [`Attacker::perturb`] takes a batch `[B, 4, 84, 84]` and treats its rows as B
    /// calls of one row would (up to the rounding of batched kernels): then a lockstep
    /// evaluation attacks all its games with one call (`seqattack_eval::lockstep`); otherwise it
    /// attacks them row by row.
    fn batches(&self) -> bool {
        false
    }
    /// For policy-induction attacks: the action the last [`Attacker::perturb`] wanted for each
    /// of its rows.
    fn wanted_rows(&self) -> Option<Vec<i64>> {
        self.wanted().map(|w| vec![w])
    }
    /// For refining attacks that batch: the gradient steps the last [`Attacker::perturb`] took
    /// for each of its rows.
    fn last_grad_steps(&self) -> Option<Vec<u64>> {
        None
    }
    /// For attacks that run the victim on what they return (verified): the victim's action
    /// on each row of the last [`Attacker::perturb`]'s output where one forward of that whole
    /// output found it (None for a row changed after that check, which must be run again). A
    /// lockstep evaluation takes these instead of a second victim forward of the same batch.
    fn victim_rows(&self) -> Option<Vec<Option<i64>>> {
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
    fn batches(&self) -> bool {
        true
    }
}

/// ‖δ‖₂ and ‖δ‖∞ of each row of a batch of perturbations `[B, …]` (each over its whole
/// stack).
pub fn perturbation_norms_rows(clean: &Tensor, perturbed: &Tensor) -> Vec<(f64, f64)> {
    let d = (perturbed - clean).flatten(1, -1).to_kind(Kind::Double);
    let l2 = Vec::<f64>::try_from(d.norm_scalaropt_dim(2, [1], false)).unwrap_or_default();
    let linf = Vec::<f64>::try_from(d.abs().amax([1], false)).unwrap_or_default();
    l2.into_iter().zip(linf).collect()
}

/// ‖δ‖₂ and ‖δ‖∞ of one perturbation (over the whole stack).
pub fn perturbation_norms(clean: &Tensor, perturbed: &Tensor) -> (f64, f64) {
    let d = (perturbed - clean).flatten(0, -1);
    (
        d.norm().double_value(&[]),
        d.abs().max().to_kind(Kind::Double).double_value(&[]),
    )
}
