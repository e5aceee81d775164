//! The verified attack: an attacker that has the victim's weights can check, before the
//! victim acts, whether it will take the wanted action. Any policy-induction attack (a
//! director-guided ATN, FGSM) proposes δ; one victim forward on clip01(x + δ) checks it; where
//! the victim would not take the target, up to K steps of targeted PGD refine δ, starting from
//! the proposal and inside the same ball ([`super::pgd::pgd_targeted`]). Where the proposal
//! already works (most steps for a good ATN) the cost is the proposal plus one forward; the
//! amortised attacker does the bulk of the work and PGD closes the last gap.

use std::rc::Rc;

use tch::Tensor;

use super::pgd::{PgdConfig, Tally, pgd_targeted};
use super::threat::Threat;
use super::{AttackCounters, Attacker};
use seqattack_nets::QFunction;

/// An inner policy-induction attacker whose every perturbation is checked and refined.
pub struct VerifiedAttack {
    pub inner: Box<dyn Attacker>,
    pub victim: Rc<dyn QFunction>,
    pub threat: Threat,
    pub cfg: PgdConfig,
    tally: Tally,
    /// Gradient steps of each row of the last batch.
    last_steps: Vec<u64>,
    /// The victim's action on each row of the last output where the batched check found it
    /// (None for a refined row).
    last_took: Vec<Option<i64>>,
}

/// An attack that cannot be verified: it does not say which action it wants.
#[derive(Debug, thiserror::Error)]
#[error(
    "--verify needs an attack that induces chosen actions (a director-guided ATN, objective imitate or directed, or FGSM); {0} does not say which action it wants"
)]
pub struct NotInducing(pub String);

impl VerifiedAttack {
    /// Wrap `inner`, whose perturbations lie in `threat`'s ball.
    pub fn new(
        inner: Box<dyn Attacker>,
        victim: Rc<dyn QFunction>,
        threat: Threat,
        cfg: PgdConfig,
    ) -> Result<Self, NotInducing> {
        if !inner.induces() {
            return Err(NotInducing(inner.name()));
        }
        Ok(VerifiedAttack {
            inner,
            victim,
            threat,
            cfg,
            tally: Tally::default(),
            last_steps: Vec::new(),
            last_took: Vec::new(),
        })
    }
}

impl VerifiedAttack {
    /// A batch `[B, …]`: the inner attacker's proposals for all rows at once, one victim
    /// forward checks them all, and each row the victim would not follow is refined alone,
    /// exactly as [`Attacker::perturb`] refines a single observation, so a row's result does
    /// not depend on the rows beside it.
    fn perturb_rows(&mut self, obs: &Tensor) -> Tensor {
        let proposal = self.inner.perturb(obs);
        let want = self
            .inner
            .wanted_rows()
            .expect("an inducing attacker names the actions it wanted");
        let start = self.threat.project(&(&proposal - obs));
        let (adv, took) = tch::no_grad(|| {
            let adv = crate::clip::clip_elementwise(&(obs + &start));
            let took = Vec::<i64>::try_from(self.victim.q_values(&adv).argmax(1, false))
                .unwrap_or_default();
            (adv, took)
        });
        self.last_steps = vec![0; want.len()];
        self.last_took = took.iter().map(|&a| Some(a)).collect();
        let mut rows: Vec<Tensor> = Vec::new();
        let misses: Vec<usize> = (0..want.len()).filter(|&i| took[i] != want[i]).collect();
        if misses.is_empty() {
            for _ in &want {
                self.tally.add(0);
            }
            return adv;
        }
        let victim = self.victim.clone();
        let q = move |x: &Tensor| victim.q_values(x);
        for (i, &w) in want.iter().enumerate() {
            if !misses.contains(&i) {
                self.tally.add(0);
                rows.push(adv.get(i as i64).unsqueeze(0));
                continue;
            }
            let target = Tensor::from_slice(&[w]).to_device(obs.device());
            let x = obs.get(i as i64).unsqueeze(0);
            let s = start.get(i as i64).unsqueeze(0);
            let out = pgd_targeted(&q, &x, &target, &self.threat, &self.cfg, Some(&s), true);
            self.tally.add(out.grad_steps);
            self.last_steps[i] = out.grad_steps;
            // Checked at batch 1 inside the walk; the caller runs the batch again.
            self.last_took[i] = None;
            rows.push(out.adv);
        }
        Tensor::cat(&rows, 0)
    }
}

impl Attacker for VerifiedAttack {
    fn perturb(&mut self, obs: &Tensor) -> Tensor {
        if obs.size()[0] != 1 {
            return self.perturb_rows(obs);
        }
        let proposal = self.inner.perturb(obs);
        let want = self
            .inner
            .wanted()
            .expect("an inducing attacker names the action it wanted");
        let target = Tensor::from_slice(&[want]).to_device(obs.device());
        let victim = self.victim.clone();
        let q = move |x: &Tensor| victim.q_values(x);
        // The proposal is inside the ball already (ClipNorm then clamp only shrink δ);
        // projecting again only guards against rounding.
        let start = self.threat.project(&(&proposal - obs));
        // The check, without building a graph: most steps of a good proposer end here.
        let checked = tch::no_grad(|| {
            let adv = crate::clip::clip_elementwise(&(obs + &start));
            let hit = self
                .victim
                .q_values(&adv)
                .argmax(1, false)
                .int64_value(&[0])
                == want;
            hit.then_some(adv)
        });
        if let Some(adv) = checked {
            self.tally.add(0);
            self.last_steps = vec![0];
            self.last_took = vec![Some(want)];
            return adv;
        }
        let out = pgd_targeted(
            &q,
            obs,
            &target,
            &self.threat,
            &self.cfg,
            Some(&start),
            true,
        );
        self.tally.add(out.grad_steps);
        self.last_steps = vec![out.grad_steps];
        self.last_took = vec![None];
        out.adv
    }
    fn name(&self) -> String {
        format!("{}+verify{}", self.inner.name(), self.cfg.steps)
    }
    fn batches(&self) -> bool {
        self.inner.batches()
    }
    fn wanted_rows(&self) -> Option<Vec<i64>> {
        self.inner.wanted_rows()
    }
    fn last_grad_steps(&self) -> Option<Vec<u64>> {
        Some(self.last_steps.clone())
    }
    fn victim_rows(&self) -> Option<Vec<Option<i64>>> {
        Some(self.last_took.clone())
    }
    fn wanted(&self) -> Option<i64> {
        self.inner.wanted()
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
    use crate::Norm;
    use seqattack_nets::{QNet, QNetConfig};
    use tch::{Device, Kind, nn};

    /// A stand-in proposer: returns `x + scale · noise` and wants `want`.
    struct Fixed {
        want: i64,
        noise: Tensor,
    }

    impl Attacker for Fixed {
        fn perturb(&mut self, obs: &Tensor) -> Tensor {
            (obs + &self.noise).clamp(0.0, 1.0)
        }
        fn name(&self) -> String {
            "fixed".into()
        }
        fn wanted(&self) -> Option<i64> {
            Some(self.want)
        }
        fn induces(&self) -> bool {
            true
        }
    }

    struct Untargeted;
    impl Attacker for Untargeted {
        fn perturb(&mut self, obs: &Tensor) -> Tensor {
            obs.shallow_clone()
        }
        fn name(&self) -> String {
            "untargeted".into()
        }
    }

    fn victim() -> (Rc<dyn QFunction>, nn::VarStore) {
        let mut vs = nn::VarStore::new(Device::Cpu);
        let net = QNet::new(&vs.root(), &QNetConfig::default(), 6);
        vs.freeze();
        (Rc::new(net), vs)
    }

    #[test]
    fn a_working_proposal_costs_no_gradient_and_a_failing_one_is_refined_in_the_ball() {
        let _rng = seqattack_core::testing::torch_rng(Some(7));
        let (q, _vs) = victim();
        let x = Tensor::rand([1, 4, 84, 84], (Kind::Float, Device::Cpu));
        let scores = tch::no_grad(|| q.q_values(&x));
        let clean = scores.argmax(1, false).int64_value(&[0]);
        let worst = scores.argmin(1, false).int64_value(&[0]);
        let threat = Threat::ball(Norm::L2, 5.0);
        let cfg = PgdConfig::default();
        // Proposing nothing while wanting the clean action: verified at once.
        let inner = Fixed {
            want: clean,
            noise: x.zeros_like(),
        };
        let mut v = VerifiedAttack::new(Box::new(inner), q.clone(), threat, cfg).unwrap();
        let adv = v.perturb(&x);
        assert_eq!((&adv - &x).abs().max().double_value(&[]), 0.0);
        let c = v.counters().unwrap();
        assert_eq!((c.steps, c.refined, c.grad_steps), (1, 0, 0));
        // Wanting the action the victim ranks last, from a small random proposal: refined
        // until the victim takes it, never leaving the ball.
        let noise = Tensor::randn([1, 4, 84, 84], (Kind::Float, Device::Cpu)) * 1e-3;
        let inner = Fixed { want: worst, noise };
        let mut v = VerifiedAttack::new(Box::new(inner), q.clone(), threat, cfg).unwrap();
        let adv = v.perturb(&x);
        let took = tch::no_grad(|| q.q_values(&adv).argmax(1, false).int64_value(&[0]));
        assert_eq!(took, worst, "the refinement did not induce the target");
        assert!((&adv - &x).norm().double_value(&[]) <= 5.0 + 1e-4);
        let c = v.counters().unwrap();
        assert_eq!((c.steps, c.refined), (1, 1));
        assert!(c.grad_steps >= 1 && c.grad_steps <= cfg.steps as u64);
        assert_eq!(v.wanted(), Some(worst));
    }

    #[test]
    fn an_attack_without_a_wanted_action_cannot_be_verified() {
        let (q, _vs) = victim();
        let e = VerifiedAttack::new(
            Box::new(Untargeted),
            q,
            Threat::ball(Norm::L2, 1.0),
            PgdConfig::default(),
        )
        .err()
        .expect("refused");
        assert!(
            e.to_string()
                .contains("untargeted does not say which action"),
            "{e}"
        );
    }
}
