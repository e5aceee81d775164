//! The FGSM policy-induction baseline (paper §5.1.3, after Behzadan & Munir): a policy DQN
//! trained for r^A picks the action to induce; a targeted FGSM step on the victim pushes it
//! there.
//!
//! Budget: the paper's FGSM ε (1e-5 from its grid search) is put on the ATN's scale: the sign
//! step is scaled so that ‖δ‖₂ = p(ε) = 84·84·4·ε, i.e. δ = −α · sign(∇) with
//! α = p / √(number of non-zero gradient entries). Under an L∞ threat δ = −ε∞ · sign(∇)
//! ([`Threat::fgsm_delta`]). The perturbed input is clamped to [0, 1].

use std::rc::Rc;

use tch::Tensor;

use super::atn::Victim;
use super::clip::clip_elementwise;
use super::{Attacker, Threat};
use seqattack_nets::QFunction;

/// `fgsm_perturbation`: δ = −α · sign(∇ₓ CE(softmax(Q(x)), onehot(target))), spending the
/// whole ball (‖δ‖₂ = p, or ‖δ‖∞ = ε∞; targeted FGSM: descend the cross-entropy toward the
/// target action).
///
/// # Shapes
/// `x`: [B, 4, 84, 84]; `target`: [B] int64 → δ with the shape of `x`.
pub fn fgsm_perturbation(
    q: &dyn Fn(&Tensor) -> Tensor,
    x: &Tensor,
    target: &Tensor,
    threat: &Threat,
) -> Tensor {
    let x = x.detach().set_requires_grad(true);
    let logits = q(&x);
    let loss = logits.cross_entropy_for_logits(target);
    let g = Tensor::run_backward(&[loss], &[&x], false, false)
        .pop()
        .expect("one gradient");
    threat.fgsm_delta(&g)
}

/// The FGSM adversary: the policy's desired action, induced on the victim.
pub struct FgsmAttack {
    pub victim: Rc<Victim>,
    pub policy: Rc<Victim>,
    pub threat: Threat,
    wanted: Option<i64>,
}

impl FgsmAttack {
    pub fn new(victim: Rc<Victim>, policy: Rc<Victim>, threat: Threat) -> Self {
        FgsmAttack {
            victim,
            policy,
            threat,
            wanted: None,
        }
    }
}

impl Attacker for FgsmAttack {
    fn perturb(&mut self, obs: &Tensor) -> Tensor {
        let want = tch::no_grad(|| self.policy.q_values(obs).argmax(1, false));
        let victim = self.victim.clone();
        let q = move |x: &Tensor| victim.q_values(x);
        let delta = fgsm_perturbation(&q, obs, &want, &self.threat);
        self.wanted = Some(want.int64_value(&[0]));
        clip_elementwise(&(obs + delta)).detach()
    }
    fn name(&self) -> String {
        "fgsm".into()
    }
    fn wanted(&self) -> Option<i64> {
        self.wanted
    }
    fn induces(&self) -> bool {
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    #[test]
    fn fgsm_sign_and_scale_on_a_linear_network() {
        // Q(x) = W x with W = [[1, -1], [-1, 1]] (two actions), x = [0.6, 0.4]: action 0 wins
        // (0.2 vs -0.2). Target action 1: CE gradient wrt x is W^T (softmax - onehot(1)),
        // softmax = [σ(0.4), 1 - σ(0.4)] ≈ [0.5987, 0.4013] → grad = [1.1974, -1.1974],
        // sign = [1, -1], so δ = -α [1, -1] = α [-1, 1] with α = p / √2.
        let w = Tensor::from_slice(&[1.0f32, -1.0, -1.0, 1.0]).view([2, 2]);
        let q = move |x: &Tensor| x.flatten(1, -1).matmul(&w.tr());
        let x = Tensor::from_slice(&[0.6f32, 0.4]).view([1, 1, 1, 2]);
        let p = 0.5;
        let l2 = Threat::ball(crate::Norm::L2, p);
        let d = fgsm_perturbation(&q, &x, &Tensor::from_slice(&[1i64]), &l2);
        let dv = Vec::<f32>::try_from(d.flatten(0, -1)).unwrap();
        let a = (p / 2f64.sqrt()) as f32;
        assert!(
            (dv[0] + a).abs() < 1e-6 && (dv[1] - a).abs() < 1e-6,
            "{dv:?}"
        );
        assert!(((d.norm().double_value(&[])) - p).abs() < 1e-6);
        // The target action now wins where it did not before.
        let before = q(&x).argmax(1, false).int64_value(&[0]);
        let after = q(&(&x + &d)).argmax(1, false).int64_value(&[0]);
        assert_eq!((before, after), (0, 1));
    }

    #[test]
    fn fgsm_on_a_small_conv_net_induces_the_target() {
        let _rng = seqattack_core::testing::torch_rng(Some(1));
        let vs = tch::nn::VarStore::new(Device::Cpu);
        let conv = tch::nn::conv2d(
            vs.root() / "c",
            4,
            2,
            5,
            tch::nn::ConvConfig {
                stride: 5,
                ..Default::default()
            },
        );
        let lin = tch::nn::linear(vs.root() / "l", 2 * 16 * 16, 3, Default::default());
        let q = move |x: &Tensor| x.apply(&conv).relu().flatten(1, -1).apply(&lin);
        let x = Tensor::rand([1, 4, 84, 84], (Kind::Float, Device::Cpu));
        let q0 = q(&x);
        let before = q0.argmax(1, false).int64_value(&[0]);
        let target = (before + 1) % 3;
        let l2 = Threat::ball(crate::Norm::L2, 20.0);
        let d = fgsm_perturbation(&q, &x, &Tensor::from_slice(&[target]), &l2);
        let after = q(&(&x + &d)).argmax(1, false).int64_value(&[0]);
        assert_ne!(before, target);
        assert_eq!(after, target, "FGSM did not induce action {target}");
    }
}
