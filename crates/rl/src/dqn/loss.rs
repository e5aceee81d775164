//! The DQN objective (paper eq. 3) with baselines' refinements: double-Q targets, the Huber
//! loss and importance weights from prioritized replay.

use tch::{Kind, Tensor};

/// `td_target`: y = r + γ (1 − done) max_a Q'(s', a)   (paper eq. 3, target network Q').
///
/// # Shapes
/// `rewards`, `dones`: [B]; `next_q_target`: [B, A] → [B].
pub fn td_target(rewards: &Tensor, dones: &Tensor, next_q_target: &Tensor, gamma: f64) -> Tensor {
    let best = next_q_target.max_dim(1, false).0;
    rewards + (1.0 - dones) * gamma * best
}

/// `double_q_target`: y = r + γ (1 − done) Q'(s', argmax_a Q(s', a))   (van Hasselt et al.).
///
/// # Shapes
/// `next_q_online`, `next_q_target`: [B, A] → [B].
pub fn double_q_target(
    rewards: &Tensor,
    dones: &Tensor,
    next_q_online: &Tensor,
    next_q_target: &Tensor,
    gamma: f64,
) -> Tensor {
    let a = next_q_online.argmax(1, true);
    let q = next_q_target.gather(1, &a, false).squeeze_dim(1);
    rewards + (1.0 - dones) * gamma * q
}

/// `huber`: 0.5 x² for |x| ≤ δ, δ (|x| − 0.5 δ) otherwise (baselines' `huber_loss`, δ = 1).
pub fn huber(x: &Tensor, delta: f64) -> Tensor {
    let a = x.abs();
    let quad = a.clamp_max(delta);
    let lin = &a - &quad;
    quad.square() * 0.5 + lin * delta
}

/// Mean of importance-weighted Huber losses of the TD errors.
pub fn weighted_huber_loss(td: &Tensor, weights: &Tensor) -> Tensor {
    (huber(td, 1.0) * weights).mean(Kind::Float)
}

#[cfg(test)]
mod tests {
    use super::*;

    use seqattack_core::testing::{tensor as t, values as v};

    #[test]
    fn targets_against_hand_computation() {
        let r = t(&[1.0, 0.0, -1.0]);
        let d = t(&[0.0, 1.0, 0.0]);
        let online = t(&[0.1, 0.9, 5.0, 0.0, -1.0, -2.0]).view([3, 2]);
        let target = t(&[2.0, 3.0, 4.0, 1.0, 0.5, 0.25]).view([3, 2]);
        // td_target: [1 + .99*3, 0 (done), -1 + .99*0.5] = [3.97, 0, -0.505]
        let y = v(&td_target(&r, &d, &target, 0.99));
        for (a, b) in y.iter().zip([3.97f32, 0.0, -0.505]) {
            assert!((a - b).abs() < 1e-6, "{y:?}");
        }
        // double: argmax online = [1, 0, 0] -> target picks [3.0, 4.0 (masked), 0.5]
        // = [1 + .99*3, 0, -1 + .99*0.5]; row 0 same as max, row 2 too; change row 0:
        let online2 = t(&[0.9, 0.1, 5.0, 0.0, -3.0, -2.0]).view([3, 2]);
        // argmax online2 = [0, 0, 1] -> [1 + .99*2, 0, -1 + .99*0.25] = [2.98, 0, -0.7525]
        let y = v(&double_q_target(&r, &d, &online2, &target, 0.99));
        for (a, b) in y.iter().zip([2.98f32, 0.0, -0.7525]) {
            assert!((a - b).abs() < 1e-6, "{y:?}");
        }
        let _ = online;
    }

    #[test]
    fn huber_values_and_gradient() {
        // x = [-3, -0.5, 0, 0.5, 2]: [2.5, 0.125, 0, 0.125, 1.5]; d/dx = clamp(x, -1, 1)
        let x = t(&[-3.0, -0.5, 0.0, 0.5, 2.0]).set_requires_grad(true);
        let y = huber(&x, 1.0);
        assert_eq!(v(&y), vec![2.5, 0.125, 0.0, 0.125, 1.5]);
        y.sum(Kind::Float).backward();
        assert_eq!(v(&x.grad()), vec![-1.0, -0.5, 0.0, 0.5, 1.0]);
    }

    #[test]
    fn weights_scale_the_loss() {
        // mean([0.5*1*2, 1.5*0.5]) = mean([1.0, 0.75]) = 0.875  (td = [1 -> 0.5, 2 -> 1.5])
        let l = weighted_huber_loss(&t(&[1.0, 2.0]), &t(&[2.0, 0.5]));
        assert!((l.double_value(&[]) - 0.875).abs() < 1e-7);
    }
}
