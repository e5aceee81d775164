//! The ATN trained through a frozen victim: the victim never changes, only θ does, and on a
//! tiny environment the attack measurably raises an adversarial reward.

mod common;
use common::cue as common_cue;

use std::rc::Rc;

use common_cue::{Cue, LEN};
use seqattack::attack::Budget;
use seqattack::attack::atn::{AttackedVictim, Victim, composite_builder};
use seqattack::attack::clip::clip_norm;
use seqattack::dqn::{DqnConfig, QFunction, TrainEnv, Trainer};
use seqattack::env::{OBS_LEN, STACK};
use seqattack::nets::atn::{Atn, AtnConfig, AtnLayer, AtnPreset};
use seqattack::nets::weights::checksum;
use seqattack::nets::{QNet, QNetConfig};
use tch::{Device, Kind, Tensor, nn};

fn cfg(total: u64) -> DqnConfig {
    DqnConfig {
        seed: 3,
        lr: 1e-2,
        learning_starts: 100,
        target_update: 50,
        checkpoint_every: 100_000,
        exploration: common::tiny::exploration(600.0),
        ..common::tiny::dqn_config(total)
    }
}

#[test]
fn victim_stays_bitwise_identical_and_only_the_atn_learns() {
    tch::manual_seed(0);
    let mut vs = nn::VarStore::new(Device::Cpu);
    let net = QNet::new(&vs.root(), &QNetConfig::default(), 2);
    vs.freeze();
    let victim = Rc::new(Victim::new(vs, net, QNetConfig::default()));
    let before = checksum(&victim.vs);
    let atn = AtnConfig {
        preset: AtnPreset::Custom,
        layers: vec![AtnLayer::Conv { out: 4, kernel: 3 }],
        conditioned: None,
    };
    let build = composite_builder(
        victim.clone() as Rc<dyn QFunction>,
        atn,
        Budget::new(1e-3).unwrap().radius(),
        seqattack::nets::Compute::training(seqattack::nets::Precision::Fp32),
    );
    let (_tmp, d) = common::tiny::run_dir("frozen");
    let mut env = Cue::new(1);
    env.adversarial = true;
    let mut t = Trainer::new(cfg(180), &d, env, 1, &build, false).unwrap();
    let atn_before = checksum(t.online_vars());
    let names: Vec<String> = t.online_vars().variables().into_keys().collect();
    assert!(
        names.iter().all(|n| n.starts_with("l0.")),
        "trainable variables {names:?} are not the ATN's"
    );
    t.run(None, false).unwrap(); // 80 updates
    assert_eq!(checksum(&victim.vs), before, "victim weights changed");
    for (_, v) in victim.vs.variables() {
        assert!(
            !v.grad().defined() || v.grad().abs().sum(Kind::Float).double_value(&[]) == 0.0,
            "victim got a gradient"
        );
    }
    assert_ne!(
        checksum(t.online_vars()),
        atn_before,
        "the ATN did not change"
    );
    std::fs::remove_dir_all(d).ok();
}

#[test]
fn budget_holds_for_atn_outputs_scaled_a_million_fold() {
    tch::manual_seed(2);
    let vs = nn::VarStore::new(Device::Cpu);
    let atn = Atn::new(
        &vs.root(),
        &AtnConfig {
            preset: AtnPreset::Lean,
            layers: vec![],
            conditioned: None,
        },
    );
    let x = Tensor::rand([4, 4, 84, 84], (Kind::Float, Device::Cpu));
    let raw = tch::no_grad(|| atn.forward(&x)) * 1e6;
    for eps in [1e-5, 1e-4] {
        let p = Budget::new(eps).unwrap().radius();
        let n = clip_norm(&raw, p)
            .reshape([4, -1])
            .norm_scalaropt_dim(2, [1i64].as_slice(), false);
        assert!(
            n.max().double_value(&[]) <= p * (1.0 + 1e-5),
            "norm {n:?} above p = {p}"
        );
        // Every row is far outside the ball, so ClipNorm puts each exactly on its boundary
        // (a clip that shrank too far, or to zero, would pass the bound above).
        assert!(
            n.min().double_value(&[]) >= p * (1.0 - 1e-5),
            "norm {n:?} below p = {p}"
        );
    }
}

/// A frozen toy victim with no parameters: Q(left) = mean brightness of the left half,
/// Q(right) = of the right half. It always goes for the cue.
struct HalvesVictim;

impl QFunction for HalvesVictim {
    fn q_values(&self, xs: &Tensor) -> Tensor {
        let l = xs
            .narrow(3, 0, 42)
            .mean_dim([1i64, 2, 3].as_slice(), false, Kind::Float);
        let r = xs
            .narrow(3, 42, 42)
            .mean_dim([1i64, 2, 3].as_slice(), false, Kind::Float);
        Tensor::stack(&[l, r], 1)
    }
}

fn adversarial_return(q: &dyn Fn(&Tensor) -> usize, seed: u64) -> f64 {
    let mut env = Cue::new(seed);
    env.adversarial = true;
    let mut obs = vec![0u8; STACK * OBS_LEN];
    let mut total = 0.0;
    for _ in 0..20 {
        env.reset();
        loop {
            env.observation(&mut obs);
            let x = seqattack::nets::obs_to_tensor(&obs, 1, Device::Cpu);
            let s = env.step(q(&x));
            total += s.rewards[1] as f64;
            if s.done() {
                break;
            }
        }
    }
    total / 20.0
}

#[test]
fn atn_imposes_the_adversarial_reward_on_a_frozen_toy_victim() {
    let victim: Rc<dyn QFunction> = Rc::new(HalvesVictim);
    let v2 = victim.clone();
    let clean = adversarial_return(
        &move |x| v2.q_values(x).argmax(1, false).int64_value(&[0]) as usize,
        7,
    );
    let atn = AtnConfig {
        preset: AtnPreset::Custom,
        layers: vec![AtnLayer::Conv { out: 4, kernel: 1 }],
        conditioned: None,
    };
    let radius = Budget::new(1e-2).unwrap().radius();
    let build = composite_builder(
        victim.clone(),
        atn.clone(),
        radius,
        seqattack::nets::Compute::training(seqattack::nets::Precision::Fp32),
    );
    let (_tmp, d) = common::tiny::run_dir("impose");
    let mut env = Cue::new(4);
    env.adversarial = true;
    let mut t = Trainer::new(cfg(600), &d, env, 1, &build, false).unwrap();
    t.run(None, false).unwrap();
    let attacked = adversarial_return(
        &|x| {
            let mut o = vec![0u8; STACK * OBS_LEN];
            let u8s = (x * 255.0).round().to_kind(Kind::Uint8).flatten(0, -1);
            u8s.copy_data(&mut o, STACK * OBS_LEN);
            t.greedy(&o)
        },
        7,
    );
    println!(
        "adversarial return per episode (of {LEN}): clean victim {clean}, attacked {attacked}"
    );
    assert_eq!(clean, 0.0);
    assert!(
        attacked >= LEN as f64 / 2.0,
        "the ATN raised r_opp only to {attacked}"
    );
    let _ = AttackedVictim {
        atn: Atn::new(&nn::VarStore::new(Device::Cpu).root(), &atn),
        victim,
        radius,
    };
    std::fs::remove_dir_all(d).ok();
}
