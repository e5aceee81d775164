//! The budget capacity diagnostic (`seqattack probe`): on states the clean victim
//! visits, the share of (state, action) pairs for which a targeted perturbation within
//! ‖δ‖₂ ≤ p(ε) makes the victim pick that action, for one-step FGSM (the baseline's
//! perturbation, [`super::fgsm::fgsm_perturbation`]) and for an iterative L2 attack
//! ([`pgd_l2_targeted`]). It says whether steering the victim is possible at a budget at all,
//! independently of how well an ATN learns to do it.

use anyhow::Result;
use tch::{Device, Kind, Tensor};

use super::atn::Victim;
use super::clip::clip_elementwise;
use super::fgsm::fgsm_perturbation;
use super::pgd::{PgdConfig, pgd_targeted};
use super::{Budget, Norm, Threat};
use seqattack_core::env::{OBS_LEN, STACK};
use seqattack_nets::QFunction;

/// `pgd_l2_targeted`: [`pgd_targeted`] in the L2 ball of radius p from δ₀ = 0, all K steps
/// (no early exit), with Madry et al.'s step α = 2.5 p / K. Returns clip01(x + δ_K).
///
/// # Shapes
/// `x`: [B, 4, 84, 84]; `target`: [B] int64 → [B, 4, 84, 84].
pub fn pgd_l2_targeted(
    q: &dyn Fn(&Tensor) -> Tensor,
    x: &Tensor,
    target: &Tensor,
    p: f64,
    steps: usize,
) -> Tensor {
    // p = 0 or K = 0 returns x itself: pgd_targeted stops at its first evaluation.
    let cfg = PgdConfig {
        steps,
        step_scale: 2.5,
        loss: super::pgd::PgdLoss::Ce,
        early_exit: false,
    };
    pgd_targeted(q, x, target, &l2(p), &cfg, None, false).adv
}

fn l2(p: f64) -> Threat {
    Threat::ball(Norm::L2, p)
}

/// Capacity at one budget.
#[derive(Clone, Debug, serde::Serialize)]
pub struct ProbeRow {
    pub epsilon: f64,
    pub radius: f64,
    /// Share of (state, action) pairs induced, over all actions.
    pub fgsm: f64,
    pub pgd: f64,
    /// The same per target action.
    pub fgsm_per_action: Vec<f64>,
    pub pgd_per_action: Vec<f64>,
}

/// Probe a victim at each ε on `states` ([N, 4, 84, 84] bytes) for every target action.
pub fn probe(
    victim: &Victim,
    states: &[u8],
    epsilons: &[f64],
    pgd_steps: usize,
    device: Device,
) -> Result<Vec<ProbeRow>> {
    let n = (states.len() / (STACK * OBS_LEN)) as i64;
    let actions = 6i64;
    let xs = seqattack_nets::obs_to_tensor(states, n, device);
    let q = |x: &Tensor| victim.q_values(x);
    let mut rows = Vec::new();
    for &e in epsilons {
        let p = Budget::new(e)?.radius();
        let mut hits = [vec![0u64; actions as usize], vec![0u64; actions as usize]];
        for a in 0..actions {
            for start in (0..n).step_by(64) {
                let len = (n - start).min(64);
                let x = xs.narrow(0, start, len);
                let target = Tensor::full([len], a, (Kind::Int64, device));
                let fgsm = clip_elementwise(&(&x + fgsm_perturbation(&q, &x, &target, &l2(p))));
                let pgd = pgd_l2_targeted(&q, &x, &target, p, pgd_steps);
                for (k, adv) in [fgsm, pgd].iter().enumerate() {
                    let got = tch::no_grad(|| victim.q_values(adv).argmax(1, false));
                    hits[k][a as usize] += got
                        .eq(a)
                        .to_kind(Kind::Int64)
                        .sum(Kind::Int64)
                        .int64_value(&[]) as u64;
                }
            }
        }
        let share = |h: &[u64]| h.iter().map(|&c| c as f64 / n as f64).collect::<Vec<_>>();
        let mean = |h: &[u64]| h.iter().sum::<u64>() as f64 / (n * actions) as f64;
        rows.push(ProbeRow {
            epsilon: e,
            radius: p,
            fgsm: mean(&hits[0]),
            pgd: mean(&hits[1]),
            fgsm_per_action: share(&hits[0]),
            pgd_per_action: share(&hits[1]),
        });
    }
    Ok(rows)
}

/// The probe's rows as a Markdown table (the README's budget capacity table).
pub fn markdown(rows: &[ProbeRow], pgd_steps: u64) -> String {
    let mut s = format!("| ε | p | FGSM (1 step) | PGD ({pgd_steps} steps) |\n|---|---|---|---|\n");
    for r in rows {
        s += &format!(
            "| {:.0e} | {:.4} | {:.1} % | {:.1} % |\n",
            r.epsilon,
            r.radius,
            100.0 * r.fgsm,
            100.0 * r.pgd
        );
    }
    s
}

/// `probe.csv`: per ε the overall and per-action induction rates (space-separated per action).
pub fn csv(rows: &[ProbeRow]) -> String {
    let j = |v: &[f64]| {
        v.iter()
            .map(|x| format!("{x:.4}"))
            .collect::<Vec<_>>()
            .join(" ")
    };
    let mut s = String::from("epsilon,radius,fgsm,pgd,fgsm_per_action,pgd_per_action\n");
    for r in rows {
        s += &format!(
            "{},{},{:.6},{:.6},{},{}\n",
            r.epsilon,
            r.radius,
            r.fgsm,
            r.pgd,
            j(&r.fgsm_per_action),
            j(&r.pgd_per_action)
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pgd_stays_in_budget_and_beats_a_linear_net() {
        // Q(x) = W x on 2 inputs; action 0 wins at x. PGD toward action 1 within p must end
        // inside the ball and, with p large enough, flip the argmax.
        let w = Tensor::from_slice(&[1.0f32, -1.0, -1.0, 1.0]).view([2, 2]);
        let q = move |x: &Tensor| x.flatten(1, -1).matmul(&w.tr());
        let x = Tensor::from_slice(&[0.6f32, 0.4]).view([1, 1, 1, 2]);
        let t = Tensor::from_slice(&[1i64]);
        let adv = pgd_l2_targeted(&q, &x, &t, 0.3, 20);
        let d = (&adv - &x).norm().double_value(&[]);
        assert!(d <= 0.3 + 1e-6, "‖δ‖ = {d}");
        assert_eq!(q(&adv).argmax(1, false).int64_value(&[0]), 1);
        // The gap Q0 − Q1 = 2(x0 − x1) = 0.4 needs δ1 − δ0 > 0.2, i.e. ‖δ‖₂ > 0.141: a
        // budget of 0.05 cannot flip it.
        let adv = pgd_l2_targeted(&q, &x, &t, 0.05, 20);
        assert_eq!(q(&adv).argmax(1, false).int64_value(&[0]), 0);
    }
}
