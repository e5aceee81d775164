//! The Nature DQN (Mnih et al. 2015), the victims' and CR agents' network (paper §4.1,
//! §5.2.1), with an optional dueling head (Wang et al. 2016; baselines' default).

use serde::{Deserialize, Serialize};
use tch::{Tensor, nn, nn::Module};

use super::precision::{Compute, Conv2d};

/// Architecture options; `Default` is the Nature network the paper names (§4.1), without
/// the dueling head that baselines' Atari example adds (`dueling = true` turns it on).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct QNetConfig {
    /// Units of the dense layer after the convolutions (Nature: 512).
    pub hidden: i64,
    /// Separate value and advantage streams, Q = V + A − mean(A).
    pub dueling: bool,
}

impl Default for QNetConfig {
    fn default() -> Self {
        QNetConfig {
            hidden: 512,
            dueling: false,
        }
    }
}

/// Nature DQN: conv 32×8×8/4, 64×4×4/2, 64×3×3/1, dense `hidden`, one output per action.
#[derive(Debug)]
pub struct QNet {
    c1: Conv2d,
    c2: Conv2d,
    c3: Conv2d,
    fc: nn::Linear,
    out: nn::Linear,
    /// Dueling: the value stream's hidden and output layers.
    value: Option<(nn::Linear, nn::Linear)>,
    /// Precision and layout of the forward pass ([`Compute::EXACT`] unless a trainer sets it).
    compute: Compute,
}

/// Features after the third convolution: 64 × 7 × 7.
const CONV_OUT: i64 = 64 * 7 * 7;

impl QNet {
    pub fn new(p: &nn::Path, cfg: &QNetConfig, actions: i64) -> Self {
        let conv = |s: &str, i, o, k, st| {
            Conv2d::new(
                p / s,
                i,
                o,
                k,
                nn::ConvConfig {
                    stride: st,
                    ..Default::default()
                },
            )
        };
        QNet {
            c1: conv("c1", 4, 32, 8, 4),
            c2: conv("c2", 32, 64, 4, 2),
            c3: conv("c3", 64, 64, 3, 1),
            fc: nn::linear(p / "fc", CONV_OUT, cfg.hidden, Default::default()),
            out: nn::linear(p / "out", cfg.hidden, actions, Default::default()),
            value: cfg.dueling.then(|| {
                (
                    nn::linear(p / "v_fc", CONV_OUT, cfg.hidden, Default::default()),
                    nn::linear(p / "v_out", cfg.hidden, 1, Default::default()),
                )
            }),
            compute: Compute::EXACT,
        }
    }

    /// The same network computing as `compute` says (weights unchanged).
    pub fn with_compute(mut self, compute: Compute) -> Self {
        self.compute = compute;
        self
    }
}

impl QNet {
    /// Outputs: one per action.
    pub fn actions(&self) -> i64 {
        self.out.ws.size()[0]
    }
}

impl Module for QNet {
    /// # Shapes
    /// `xs`: [B, 4, 84, 84] floats in [0, 1] → [B, actions].
    fn forward(&self, xs: &Tensor) -> Tensor {
        let k = &self.compute;
        let mut h = k.input(xs);
        for c in [&self.c1, &self.c2, &self.c3] {
            h = k.conv2d(&h, c).relu();
        }
        let h = h.flatten(1, -1);
        let adv = k.linear(&k.linear(&h, &self.fc).relu(), &self.out);
        let q = match &self.value {
            None => adv,
            Some((v_fc, v_out)) => {
                let v = k.linear(&k.linear(&h, v_fc).relu(), v_out);
                let mean = adv.mean_dim(-1, true, adv.kind());
                v + adv - mean
            }
        };
        k.output(q)
    }
}

/// 8-bit observations [B, 4, 84, 84] to floats in [0, 1] on `device` (the network boundary).
pub fn obs_to_tensor(obs: &[u8], batch: i64, device: tch::Device) -> Tensor {
    let mut x = Tensor::from_slice(obs)
        .view([batch, 4, 84, 84])
        .to_device(device)
        .to_kind(tch::Kind::Float);
    let _ = x.g_div_scalar_(255.0);
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shapes_and_parameter_count() {
        let _rng = seqattack_core::testing::torch_rng(None);
        let vs = nn::VarStore::new(tch::Device::Cpu);
        let cfg = QNetConfig {
            hidden: 512,
            dueling: false,
        };
        let q = QNet::new(&vs.root(), &cfg, 6);
        let y = q.forward(&Tensor::zeros(
            [3, 4, 84, 84],
            (tch::Kind::Float, tch::Device::Cpu),
        ));
        assert_eq!(y.size(), vec![3, 6]);
        // Nature DQN: 8224 + 32832 + 36928 + 1606144 + 3078 = 1 687 206 parameters.
        let n: i64 = vs
            .trainable_variables()
            .iter()
            .map(|t| t.numel() as i64)
            .sum();
        assert_eq!(n, 1_687_206);
    }

    #[test]
    fn dueling_head_centres_advantages() {
        // Q = V + A − mean(A) (Wang et al. 2016, as baselines' dueling head). With the output
        // layers' weights zeroed, A is the `out` bias [1, …, 6] (mean 3.5) and V the `v_out`
        // bias 10 whatever the input, so Q = 10 + a − 3.5 = [7.5, …, 12.5] exactly.
        let _rng = seqattack_core::testing::torch_rng(None);
        let vs = nn::VarStore::new(tch::Device::Cpu);
        let q = QNet::new(
            &vs.root(),
            &QNetConfig {
                dueling: true,
                ..Default::default()
            },
            6,
        );
        tch::no_grad(|| {
            let mut vars = vs.variables();
            let _ = vars.get_mut("out.weight").unwrap().zero_();
            vars.get_mut("out.bias")
                .unwrap()
                .copy_(&Tensor::from_slice(&[1f32, 2., 3., 4., 5., 6.]));
            let _ = vars.get_mut("v_out.weight").unwrap().zero_();
            let _ = vars.get_mut("v_out.bias").unwrap().fill_(10.0);
        });
        let x = Tensor::rand([2, 4, 84, 84], (tch::Kind::Float, tch::Device::Cpu));
        let y = q.forward(&x);
        assert_eq!(y.size(), vec![2, 6]);
        let got = Vec::<f32>::try_from(y.flatten(0, -1)).unwrap();
        let want: Vec<f32> = (0..2)
            .flat_map(|_| (1..=6).map(|a| 6.5 + a as f32))
            .collect();
        assert_eq!(got, want);
        // With random output layers too, the mean of Q over actions is V: centring removes
        // exactly the advantages' mean.
        let vs2 = nn::VarStore::new(tch::Device::Cpu);
        let cfg = QNetConfig {
            dueling: true,
            ..Default::default()
        };
        let q2 = QNet::new(&vs2.root(), &cfg, 6);
        let y2 = q2.forward(&x);
        let v = {
            let h = x
                .apply(&q2.c1.layer)
                .relu()
                .apply(&q2.c2.layer)
                .relu()
                .apply(&q2.c3.layer)
                .relu()
                .flatten(1, -1);
            let (v_fc, v_out) = q2.value.as_ref().unwrap();
            h.apply(v_fc).relu().apply(v_out).squeeze_dim(1)
        };
        let diff = (y2.mean_dim(-1, false, tch::Kind::Float) - v)
            .abs()
            .max()
            .double_value(&[]);
        assert!(diff < 1e-5, "mean_a Q - V = {diff}");
    }
}
