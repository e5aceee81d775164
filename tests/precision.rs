//! bf16 mixed precision (issue 12) against f32 on fixed batches: the DQN loss and its
//! gradients, and the ATN's loss and gradients through a frozen victim converted to bfloat16.
//! Tolerances: bfloat16 keeps 8 significant bits (relative rounding 2^-8 ≈ 0.4 % per
//! operation), so the loss must agree within 1 % and every parameter's gradient must point the
//! same way (cosine ≥ 0.99) with a norm within 5 % (measured when written: loss 0.06-0.11 %,
//! cosines ≥ 0.998, norms within 1.4 %). Channels-last f32 must agree with the contiguous
//! computation to f32 rounding: loss within 1e-4 relative, cosines ≥ 0.99999, gradient norms
//! within 1e-3 (a bias gradient sums ~10 000 terms with cancellation, and oneDNN's kernels
//! accumulate in another order per layout and CPU: 4.1e-4 was seen for c1.bias on an AMD EPYC
//! host, under 1e-4 on the Intel host the test was written on).

use std::rc::Rc;

mod common;

use seqattack::attack::Budget;
use seqattack::attack::atn::{Victim, composite_builder};
use seqattack::dqn::{DqnConfig, QFunction, TdNets, td_loss};
use seqattack::nets::atn::{AtnConfig, AtnPreset};
use seqattack::nets::{Compute, Precision, QNet, QNetConfig};
use seqattack::replay::Batch;
use tch::{Device, Kind, Tensor, nn};

/// The tests build networks from libtorch's one global generator: one at a time.
static TORCH_RNG: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn torch_rng() -> std::sync::MutexGuard<'static, ()> {
    TORCH_RNG.lock().unwrap_or_else(|e| e.into_inner())
}

fn batch(seed: u64) -> Batch {
    use rand::{RngExt, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let n = 32 * 4 * 84 * 84;
    // Pong-like frames: a dark background with a few bright blocks, not white noise.
    let frame = |rng: &mut rand_chacha::ChaCha8Rng| -> Vec<u8> {
        let mut f = vec![87u8; n];
        for _ in 0..32 * 4 * 6 {
            let (i, w) = (rng.random_range(0..n - 84 * 8), rng.random_range(2..8));
            for r in 0..w {
                for c in 0..2 {
                    f[i + r * 84 + c] = 236;
                }
            }
        }
        f
    };
    Batch {
        obs: frame(&mut rng),
        next_obs: frame(&mut rng),
        actions: (0..32).map(|_| rng.random_range(0..6)).collect(),
        rewards: (0..32).map(|_| rng.random_range(-1..=1) as f32).collect(),
        dones: (0..32).map(|i| (i % 20 == 0) as u8 as f32).collect(),
        weights: (0..32).map(|_| 0.5 + 0.5 * rng.random::<f32>()).collect(),
        indices: (0..32).collect(),
    }
}

/// (loss, gradients by name) of one update's objective.
fn loss_and_grads(
    online: &dyn QFunction,
    target: &dyn QFunction,
    vs: &nn::VarStore,
    b: &Batch,
) -> (f64, Vec<(String, Tensor)>) {
    let params = vs.trainable_variables();
    let nets = TdNets {
        online,
        target,
        params: &params,
    };
    let (loss, _, _) = td_loss(&nets, b, &DqnConfig::default(), Device::Cpu);
    loss.backward();
    let mut g: Vec<(String, Tensor)> = vs
        .variables()
        .into_iter()
        .filter(|(_, t)| t.requires_grad())
        .map(|(n, t)| (n, t.grad().copy()))
        .collect();
    g.sort_by(|a, b| a.0.cmp(&b.0));
    (loss.double_value(&[]), g)
}

fn assert_close(
    what: &str,
    (l32, g32): &(f64, Vec<(String, Tensor)>),
    (l, g): &(f64, Vec<(String, Tensor)>),
    loss_rel: f64,
    min_cos: f64,
    norm_rel: f64,
) {
    let d = (l - l32).abs() / l32.abs();
    println!("{what}: loss f32 {l32:.6e}, other {l:.6e}, relative difference {d:.2e}");
    assert!(
        d <= loss_rel,
        "{what}: loss differs by {d:.3e} (> {loss_rel})"
    );
    assert_eq!(g32.len(), g.len());
    for ((n, a), (m, b)) in g32.iter().zip(g) {
        assert_eq!(n, m);
        assert_eq!(b.kind(), Kind::Float, "{what}: gradient of {n} is not f32");
        let (a, b) = (a.flatten(0, -1), b.flatten(0, -1));
        let (na, nb) = (a.norm().double_value(&[]), b.norm().double_value(&[]));
        let cos = (&a * &b).sum(Kind::Float).double_value(&[]) / (na * nb);
        let nr = (nb - na).abs() / na;
        println!("  {n}: cosine {cos:.5}, norm ratio difference {nr:.2e}");
        assert!(
            cos >= min_cos,
            "{what}: gradient of {n} has cosine {cos} (< {min_cos})"
        );
        assert!(
            nr <= norm_rel,
            "{what}: gradient norm of {n} differs by {nr} (> {norm_rel})"
        );
    }
}

/// The lower bound beside [`assert_close`]'s upper ones: bf16 arithmetic really ran, so the
/// loss and every gradient differ from f32's (a bf16 path that quietly computed in f32 would
/// match to the last bit and pass the upper bounds alone). Measured when written: bf16 loss
/// 5.8e-4 (DQN) and 1.1e-3 (ATN) relative from f32's; a build whose "bf16" computed in f32
/// channels-last gave 1.0e-7 and 6.1e-5, so the bound 2e-4 separates the two by ≥ 2.9×.
fn assert_rounded(
    what: &str,
    exact: &(f64, Vec<(String, Tensor)>),
    got: &(f64, Vec<(String, Tensor)>),
) {
    let rel = (got.0 - exact.0).abs() / exact.0.abs();
    println!("{what}: loss {rel:.2e} relative from f32's");
    assert!(
        rel > 2e-4,
        "{what}: loss within {rel} of f32's: bf16 did not run"
    );
    for ((n, a), (_, b)) in exact.1.iter().zip(&got.1) {
        let d = (a - b).abs().max().double_value(&[]);
        assert!(d > 0.0, "{what}: gradient of {n} equals f32's bit for bit");
    }
}

/// The layers compute in bfloat16: the input, every convolution's and dense layer's output.
#[test]
fn bf16_activations_are_bfloat16() {
    use seqattack::nets::precision::Conv2d;
    let _rng = torch_rng();
    let vs = nn::VarStore::new(Device::Cpu);
    let k = Compute::training(Precision::Bf16);
    let conv = Conv2d::new(vs.root() / "c", 4, 8, 3, Default::default());
    let dense = nn::linear(vs.root() / "l", 8, 3, Default::default());
    let x = k.input(&Tensor::rand([2, 4, 84, 84], (Kind::Float, Device::Cpu)));
    assert_eq!(x.kind(), Kind::BFloat16);
    let h = k.conv2d(&x, &conv);
    assert_eq!(h.kind(), Kind::BFloat16, "convolution");
    let y = k.linear(
        &h.mean_dim([2i64, 3].as_slice(), false, Kind::BFloat16),
        &dense,
    );
    assert_eq!(y.kind(), Kind::BFloat16, "dense layer");
    assert_eq!(k.output(y).kind(), Kind::Float, "outputs leave as f32");
    // And the f32 training computation does not: the kinds come from the precision.
    let f = Compute::training(Precision::Fp32);
    assert_eq!(
        f.conv2d(&f.input(&x.to_kind(Kind::Float)), &conv).kind(),
        Kind::Float
    );
}

/// `precision = "bf16"` in a run's config reaches the trainer: a short real-Pong training
/// records it, says so, and ends with other weights than the same run in fp32, which itself
/// repeats bit for bit (so the difference is the arithmetic, not noise).
#[test]
fn bf16_from_a_config_reaches_the_trainer() {
    let d = common::py::tmp("precision-config");
    let train = |name: &str, precision: &str| {
        let run = d.join(name);
        let (rc, _, err) = common::py::seqattack_at_root(&[
            "train",
            "--run-dir",
            run.to_str().unwrap(),
            "--total-steps",
            "240",
            "--set",
            "learning_starts=100",
            "--set",
            "replay.capacity=500",
            "--set",
            "threads=1",
            "--set",
            "device=\"cpu\"",
            "--set",
            &format!("precision=\"{precision}\""),
            "--no-progress",
        ]);
        assert_eq!(rc, 0, "{err}");
        assert!(err.contains(&format!("precision: {precision}")), "{err}");
        let cfg = std::fs::read_to_string(run.join("config.toml")).unwrap();
        assert!(
            cfg.contains(&format!("precision = \"{precision}\"")),
            "{cfg}"
        );
        std::fs::read(run.join("online.safetensors")).unwrap()
    };
    let (a, b, c) = (train("a", "fp32"), train("b", "fp32"), train("c", "bf16"));
    assert!(a == b, "two fp32 runs of one config differ");
    assert!(a != c, "the bf16 run ended with the fp32 run's weights");
}

/// A Nature DQN pair (online, target = copy) computing as `compute`, from seed 11.
fn dqn_pair(compute: Compute) -> (nn::VarStore, QNet, QNet) {
    tch::manual_seed(11);
    let vs = nn::VarStore::new(Device::Cpu);
    let q = QNet::new(&vs.root(), &QNetConfig::default(), 6).with_compute(compute);
    tch::manual_seed(12);
    let tvs = nn::VarStore::new(Device::Cpu);
    let t = QNet::new(&tvs.root(), &QNetConfig::default(), 6).with_compute(compute);
    (vs, q, t)
}

#[test]
fn dqn_loss_and_gradients_agree_in_bf16() {
    let _rng = torch_rng();
    let b = batch(1);
    let (vs, q, t) = dqn_pair(Compute::EXACT);
    let exact = loss_and_grads(&q, &t, &vs, &b);
    let (vs, q, t) = dqn_pair(seqattack::train::dqn_compute(Precision::Bf16));
    let bf16 = loss_and_grads(&q, &t, &vs, &b);
    assert_close("DQN bf16", &exact, &bf16, 0.01, 0.99, 0.05);
    assert_rounded("DQN bf16", &exact, &bf16);
    let (vs, q, t) = dqn_pair(Compute::training(Precision::Fp32));
    let cl = loss_and_grads(&q, &t, &vs, &b);
    assert_close("DQN f32 channels-last", &exact, &cl, 1e-4, 0.999_99, 1e-3);
}

/// A random Nature DQN from `seed`, frozen, computing as `compute`.
fn frozen_victim(seed: i64, compute: Compute) -> Victim {
    tch::manual_seed(seed);
    let vs = nn::VarStore::new(Device::Cpu);
    let net = QNet::new(&vs.root(), &QNetConfig::default(), 6);
    Victim::new(vs, net, QNetConfig::default()).computing(compute)
}

/// The ATN composite (lean ATN from seed 21, victim from seed 20 computing as `compute`).
fn atn_composite(compute: Compute) -> (nn::VarStore, Box<dyn QFunction>, Box<dyn QFunction>) {
    let victim = Rc::new(frozen_victim(20, compute));
    let atn = AtnConfig {
        preset: AtnPreset::Lean,
        layers: vec![],
        conditioned: None,
    };
    let build = composite_builder(
        victim as Rc<dyn QFunction>,
        atn,
        Budget::new(1e-4).unwrap().radius(),
        compute,
    );
    tch::manual_seed(21);
    let vs = nn::VarStore::new(Device::Cpu);
    let online = build(&vs.root());
    tch::manual_seed(22);
    let tvs = nn::VarStore::new(Device::Cpu);
    let target = build(&tvs.root());
    (vs, online, target)
}

#[test]
fn atn_loss_and_gradients_agree_through_a_bf16_victim() {
    let _rng = torch_rng();
    let b = batch(2);
    let (vs, o, t) = atn_composite(Compute::EXACT);
    let exact = loss_and_grads(o.as_ref(), t.as_ref(), &vs, &b);
    let (vs, o, t) = atn_composite(Compute::training(Precision::Bf16));
    let bf16 = loss_and_grads(o.as_ref(), t.as_ref(), &vs, &b);
    assert_close("ATN bf16", &exact, &bf16, 0.01, 0.99, 0.05);
    assert_rounded("ATN bf16", &exact, &bf16);
    let (vs, o, t) = atn_composite(Compute::training(Precision::Fp32));
    let cl = loss_and_grads(o.as_ref(), t.as_ref(), &vs, &b);
    assert_close("ATN f32 channels-last", &exact, &cl, 1e-4, 0.999_99, 1e-3);
}

#[test]
fn a_bf16_victim_keeps_its_weights_frozen_and_its_outputs_f32() {
    let _rng = torch_rng();
    let v = frozen_victim(30, Compute::training(Precision::Bf16));
    for (n, t) in v.vs.variables() {
        assert_eq!(t.kind(), Kind::BFloat16, "{n}");
        assert!(!t.requires_grad(), "{n}");
    }
    let x = Tensor::rand([2, 4, 84, 84], (Kind::Float, Device::Cpu)).set_requires_grad(true);
    let q = v.q_values(&x);
    assert_eq!(q.kind(), Kind::Float);
    q.sum(Kind::Float).backward();
    assert_eq!(
        x.grad().kind(),
        Kind::Float,
        "the input gradient reaches the ATN in f32"
    );
}
