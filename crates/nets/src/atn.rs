//! The Adversarial Transformer Network g_θ (paper §4.1, Fig. 2; Baluja & Fischer): a
//! feed-forward network from the observation stack to a perturbation of the same shape,
//! every intermediate feature map kept at 84×84.
//!
//! Figure 2 with the exact filter counts is lost from the paper's source. What it still says:
//! convolution layers, then transposed-convolution ("deconvolution") layers, always with
//! dilation 2, spatial size unchanged throughout. The architecture is therefore a list of
//! layers in the config, with two presets:
//! - `paper`: our reconstruction, conv 16 → conv 16 → deconv 16 → deconv 4 (3×3, stride 1,
//!   deconvs dilated 2), ReLU between layers, linear output;
//! - `lean`: sized for 2 CPU cores, conv 8 → dilated conv 8 → dilated conv 4. A stride-1
//!   transposed convolution with dilation 2 computes the same function class as a dilated
//!   convolution (kernel flipped, in/out axes swapped; docs/design.md), so `lean` uses
//!   the dilated form;
//! - `directed`: conv 16 → dilated 16 (d 2) → dilated 16 (d 4) → dilated 4 (d 2), with
//!   `conditioned = true`: the target-conditioned ATN g_θ(x, a*) of the `directed` objective
//!   (the directed attack), whose input is the stack plus one constant plane per action, 1 on the plane of
//!   the action a* to induce and 0 elsewhere;
//! - `hourglass`: also conditioned, but shaped like the victim instead of keeping 84×84: the
//!   Nature DQN's torso (8×8/4 → 4×4/2 → 3×3/1 strided convolutions, 32-64-64 channels), a
//!   dense bottleneck of 512 units, and the mirror of the torso in transposed convolutions
//!   back to 4×84×84. Every output pixel then depends on the whole frame, as the victim's
//!   input gradient does (the dilated presets see 19×19 or 35×35 pixels per output), at
//!   about half the multiply-adds of `directed` (docs/small-budgets.md).

use serde::{Deserialize, Serialize};
use tch::{Tensor, nn};

use super::precision::{Compute, Conv2d, ConvTranspose2d};

/// One layer of g_θ. All are stride 1 with "same" padding.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum AtnLayer {
    /// Convolution.
    Conv { out: i64, kernel: i64 },
    /// Transposed convolution with dilation 2 (the paper's deconvolution).
    Deconv { out: i64, kernel: i64 },
    /// Dilated convolution, dilation 2 unless given (dilation 2 spans the same function
    /// class as `deconv` and is faster).
    Dilated {
        out: i64,
        kernel: i64,
        #[serde(default = "default_dilation")]
        dilation: i64,
    },
    /// Strided convolution without padding (an encoder stage, like the victim's torso):
    /// size s → (s − kernel) / stride + 1.
    Down { out: i64, kernel: i64, stride: i64 },
    /// Transposed convolution with a stride, no padding (a decoder stage): size s →
    /// (s − 1) · stride + kernel.
    Up { out: i64, kernel: i64, stride: i64 },
    /// A dense bottleneck: the feature map flattened, `hidden` units (ReLU), and back to the
    /// same shape.
    Dense { hidden: i64 },
}

impl AtnLayer {
    /// Output channels (`None` for a bottleneck, which keeps its input's).
    fn out(&self) -> Option<i64> {
        match self {
            AtnLayer::Conv { out, .. }
            | AtnLayer::Deconv { out, .. }
            | AtnLayer::Dilated { out, .. }
            | AtnLayer::Down { out, .. }
            | AtnLayer::Up { out, .. } => Some(*out),
            AtnLayer::Dense { .. } => None,
        }
    }

    /// The spatial size after this layer for input size `s`, if the layer fits.
    fn size_after(&self, s: i64) -> Option<i64> {
        match *self {
            AtnLayer::Down { kernel, stride, .. } => {
                (s >= kernel && (s - kernel) % stride == 0).then(|| (s - kernel) / stride + 1)
            }
            AtnLayer::Up { kernel, stride, .. } => Some((s - 1) * stride + kernel),
            _ => Some(s),
        }
    }
}

fn default_dilation() -> i64 {
    2
}

/// Named architectures.
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AtnPreset {
    Paper,
    Lean,
    /// The target-conditioned ATN of the `directed` objective (16 channels, dilations
    /// 1-2-4-2).
    Directed,
    /// The target-conditioned encoder–bottleneck–decoder shaped like the victim (global
    /// receptive field).
    Hourglass,
    /// `layers` as given.
    Custom,
}

/// ATN architecture.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AtnConfig {
    pub preset: AtnPreset,
    /// Layers for `preset = "custom"`; the last must output 4 channels.
    pub layers: Vec<AtnLayer>,
    /// The input also holds one plane per action, the one-hot action to induce (g_θ(x, a*),
    /// the `directed` objective). `None`: as the preset says (true for `directed` only).
    pub conditioned: Option<bool>,
}

impl Default for AtnConfig {
    fn default() -> Self {
        AtnConfig {
            preset: AtnPreset::Lean,
            layers: vec![],
            conditioned: None,
        }
    }
}

impl AtnConfig {
    /// A preset's architecture.
    pub fn preset(preset: AtnPreset) -> Self {
        AtnConfig {
            preset,
            ..Default::default()
        }
    }

    /// Whether g_θ takes the action to induce as input planes.
    pub fn is_conditioned(&self) -> bool {
        self.conditioned.unwrap_or(matches!(
            self.preset,
            AtnPreset::Directed | AtnPreset::Hourglass
        ))
    }

    pub fn resolved_layers(&self) -> Vec<AtnLayer> {
        use AtnLayer::*;
        let dil = |out, dilation| Dilated {
            out,
            kernel: 3,
            dilation,
        };
        match self.preset {
            AtnPreset::Paper => vec![
                Conv { out: 16, kernel: 3 },
                Conv { out: 16, kernel: 3 },
                Deconv { out: 16, kernel: 3 },
                Deconv { out: 4, kernel: 3 },
            ],
            AtnPreset::Lean => vec![Conv { out: 8, kernel: 3 }, dil(8, 2), dil(4, 2)],
            AtnPreset::Directed => vec![
                Conv { out: 16, kernel: 3 },
                dil(16, 2),
                dil(16, 4),
                dil(4, 2),
            ],
            AtnPreset::Hourglass => vec![
                Down {
                    out: 32,
                    kernel: 8,
                    stride: 4,
                },
                Down {
                    out: 64,
                    kernel: 4,
                    stride: 2,
                },
                Down {
                    out: 64,
                    kernel: 3,
                    stride: 1,
                },
                Dense { hidden: 512 },
                Up {
                    out: 64,
                    kernel: 3,
                    stride: 1,
                },
                Up {
                    out: 32,
                    kernel: 4,
                    stride: 2,
                },
                Up {
                    out: 4,
                    kernel: 8,
                    stride: 4,
                },
            ],
            AtnPreset::Custom => self.layers.clone(),
        }
    }

    pub fn validate(&self) -> Result<(), AtnConfigError> {
        let l = self.resolved_layers();
        let Some(last) = l.last() else {
            return Err(AtnConfigError::NoLayers);
        };
        match last.out() {
            Some(4) => {}
            Some(out) => return Err(AtnConfigError::LastOutput(out)),
            None => return Err(AtnConfigError::LastOutput(0)),
        }
        let mut size = 84;
        for x in &l {
            match *x {
                AtnLayer::Conv { out, kernel }
                | AtnLayer::Deconv { out, kernel }
                | AtnLayer::Dilated { out, kernel, .. } => {
                    if !(1..=1024).contains(&out) || !(1..=31).contains(&kernel) || kernel % 2 == 0
                    {
                        return Err(AtnConfigError::Kernel(format!("{x:?}")));
                    }
                }
                AtnLayer::Down {
                    out,
                    kernel,
                    stride,
                }
                | AtnLayer::Up {
                    out,
                    kernel,
                    stride,
                } => {
                    if !(1..=1024).contains(&out)
                        || !(1..=31).contains(&kernel)
                        || !(1..=8).contains(&stride)
                    {
                        return Err(AtnConfigError::Strided(format!("{x:?}")));
                    }
                }
                AtnLayer::Dense { hidden } => {
                    if !(1..=8192).contains(&hidden) {
                        return Err(AtnConfigError::Dense(format!("{x:?}")));
                    }
                }
            }
            if let AtnLayer::Dilated { dilation, .. } = x
                && !(1..=16).contains(dilation)
            {
                return Err(AtnConfigError::Dilation(format!("{x:?}")));
            }
            size = x
                .size_after(size)
                .filter(|s| (1..=4096).contains(s))
                .ok_or_else(|| AtnConfigError::Size(format!("{x:?}"), size))?;
        }
        if size != 84 {
            return Err(AtnConfigError::OutputSize(size));
        }
        Ok(())
    }
}

/// An ATN architecture ([`AtnConfig`]) that cannot be built.
#[derive(Debug, thiserror::Error)]
pub enum AtnConfigError {
    #[error("atn.layers is empty: give at least one layer for preset custom")]
    NoLayers,
    #[error("the last ATN layer must output 4 channels (the frame stack), got {0}")]
    LastOutput(i64),
    #[error("ATN layer {0}: need out >= 1 and an odd kernel")]
    Kernel(String),
    #[error("ATN layer {0}: dilation must lie in 1..=16")]
    Dilation(String),
    #[error("ATN layer {0}: need 1 <= out <= 1024, 1 <= kernel <= 31 and 1 <= stride <= 8")]
    Strided(String),
    #[error("ATN layer {0}: need 1 <= hidden <= 8192")]
    Dense(String),
    #[error(
        "ATN layer {0} does not fit a {1}×{1} input (a strided convolution must tile it exactly)"
    )]
    Size(String, i64),
    #[error("the ATN's output is {0}×{0}; the layers must end at 84×84 (the observation's size)")]
    OutputSize(i64),
}

enum Layer {
    Conv(Conv2d),
    Deconv(ConvTranspose2d),
    /// Flatten [B, C, S, S], dense to `hidden` (ReLU), dense back, unflatten.
    Dense {
        down: nn::Linear,
        up: nn::Linear,
        shape: [i64; 3],
    },
}

/// `one_hot`: [B] int64 → [B, actions] (1 at the target, by comparison with 0..actions, so
/// no batch size is read and a traced attack takes any batch; tch's `onehot` builds zeros of
/// the batch's size).
fn one_hot(target: &Tensor, actions: i64) -> Tensor {
    let codes = Tensor::arange(actions, (tch::Kind::Int64, target.device())).unsqueeze(0);
    target.unsqueeze(1).eq_tensor(&codes)
}

/// `target_planes`: a* as input planes of g_θ(x, a*) (the directed attack, paper §4 with a
/// conditioned ATN): plane a is all ones where a = a*, else zeros.
///
/// # Shapes
/// `target`: [B] int64 → [B, actions, 84, 84] float.
pub fn target_planes(target: &Tensor, actions: i64) -> Tensor {
    one_hot(target, actions)
        .to_kind(tch::Kind::Float)
        .view([-1, actions, 1, 1])
        .expand([-1, actions, 84, 84], false)
}

/// g_θ: [B, 4 (+ A), 84, 84] → [B, 4, 84, 84] (before ClipNorm).
pub struct Atn {
    layers: Vec<Layer>,
    /// Input planes after the stack: the actions of a conditioned ATN, else 0.
    planes: i64,
    /// Precision and layout of the forward pass ([`Compute::EXACT`] unless a trainer sets it).
    compute: Compute,
}

impl Atn {
    /// g_θ(x): the stack alone as input (a conditioned config needs [`Atn::conditioned`]).
    pub fn new(p: &nn::Path, cfg: &AtnConfig) -> Self {
        Atn::with_input_planes(p, cfg, 0)
    }

    /// g_θ(x, a*) for `actions` actions when `cfg` is conditioned, else g_θ(x).
    pub fn conditioned(p: &nn::Path, cfg: &AtnConfig, actions: i64) -> Self {
        Atn::with_input_planes(p, cfg, if cfg.is_conditioned() { actions } else { 0 })
    }

    fn with_input_planes(p: &nn::Path, cfg: &AtnConfig, planes: i64) -> Self {
        let mut c_in = 4 + planes;
        let mut size = 84;
        let mut layers = Vec::new();
        for (i, l) in cfg.resolved_layers().into_iter().enumerate() {
            let name = format!("l{i}");
            let conv = |c: nn::ConvConfig, out, kernel| {
                Layer::Conv(Conv2d::new(p / &name, c_in, out, kernel, c))
            };
            let deconv = |c: nn::ConvTransposeConfig, out, kernel| {
                Layer::Deconv(ConvTranspose2d::new(p / &name, c_in, out, kernel, c))
            };
            let layer = match l {
                // "Same" padding for an odd kernel: dilation · (kernel − 1) / 2.
                AtnLayer::Conv { out, kernel } => conv(
                    nn::ConvConfig {
                        padding: (kernel - 1) / 2,
                        ..Default::default()
                    },
                    out,
                    kernel,
                ),
                AtnLayer::Dilated {
                    out,
                    kernel,
                    dilation,
                } => conv(
                    nn::ConvConfig {
                        padding: dilation * (kernel - 1) / 2,
                        dilation,
                        ..Default::default()
                    },
                    out,
                    kernel,
                ),
                AtnLayer::Deconv { out, kernel } => deconv(
                    nn::ConvTransposeConfig {
                        padding: kernel - 1,
                        dilation: 2,
                        ..Default::default()
                    },
                    out,
                    kernel,
                ),
                AtnLayer::Down {
                    out,
                    kernel,
                    stride,
                } => conv(
                    nn::ConvConfig {
                        stride,
                        ..Default::default()
                    },
                    out,
                    kernel,
                ),
                AtnLayer::Up {
                    out,
                    kernel,
                    stride,
                } => deconv(
                    nn::ConvTransposeConfig {
                        stride,
                        ..Default::default()
                    },
                    out,
                    kernel,
                ),
                AtnLayer::Dense { hidden } => {
                    let flat = c_in * size * size;
                    let q = p / &name;
                    Layer::Dense {
                        down: nn::linear(&q / "down", flat, hidden, Default::default()),
                        up: nn::linear(&q / "up", hidden, flat, Default::default()),
                        shape: [c_in, size, size],
                    }
                }
            };
            layers.push(layer);
            c_in = l.out().unwrap_or(c_in);
            size = l.size_after(size).unwrap_or(size);
        }
        Atn {
            layers,
            planes,
            compute: Compute::EXACT,
        }
    }

    /// The same ATN computing as `compute` says (weights unchanged); its output is f32.
    pub fn with_compute(mut self, compute: Compute) -> Self {
        self.compute = compute;
        self
    }

    /// How the forward pass computes ([`Atn::with_compute`]).
    pub fn compute(&self) -> Compute {
        self.compute
    }

    /// Switch how the forward pass computes, in place (weights unchanged).
    pub fn set_compute(&mut self, compute: Compute) {
        self.compute = compute;
    }

    /// # Shapes
    /// `xs`: [B, 4 (+ A planes when conditioned), 84, 84] → raw perturbation [B, 4, 84, 84].
    pub fn forward(&self, xs: &Tensor) -> Tensor {
        let k = &self.compute;
        self.forward_from(k.input(xs), 0)
    }

    /// g_θ(x, a*) of a conditioned ATN from the stack and the target actions: the forward of
    /// `x` with [`target_planes`] appended. When the first layer is an unpadded convolution
    /// (the hourglass), every window of a constant plane sees the whole plane, so the planes
    /// add Σ_kernel w[:, 4 + a*] per output channel: that layer runs on the 4 stack channels
    /// with this per-row bias instead, the same sums up to their order at 4/(4 + A) of the
    /// multiply-adds. Otherwise (padded first layers, whose border windows see zeros) the
    /// planes are appended. An unconditioned ATN ignores `target`.
    ///
    /// # Shapes
    /// `xs`: [B, 4, 84, 84]; `target`: [B] int64 → raw perturbation [B, 4, 84, 84].
    pub fn forward_targeted(&self, xs: &Tensor, target: &Tensor) -> Tensor {
        if self.planes == 0 {
            return self.forward(xs);
        }
        let k = &self.compute;
        match self.layers.first() {
            Some(Layer::Conv(c)) if c.config().padding == 0 => {
                let w = &c.layer.ws;
                let (wx, wa) = (w.narrow(1, 0, 4), w.narrow(1, 4, self.planes));
                // [B, A] one-hot × [A, out]: selects Σ_kernel w[:, 4 + a*] without reading
                // the batch size (a traced attack takes any batch).
                let per_action = wa.sum_dim_intlist([2i64, 3].as_slice(), false, wa.kind());
                let onehot = one_hot(target, self.planes).to_kind(wa.kind());
                let bias = onehot.matmul(&per_action.transpose(0, 1));
                let h = k.conv2d_with(&k.input(xs), &wx, c.layer.bs.as_ref(), c.config());
                let out = w.size()[0];
                let h = h + k.weight(&bias).view([-1, out, 1, 1]);
                self.forward_from(h, 1)
            }
            _ => self.forward(&Tensor::cat(
                &[xs.shallow_clone(), target_planes(target, self.planes)],
                1,
            )),
        }
    }

    /// The layers from `first` on, `h` the output of the layer before it (ReLU not applied
    /// yet when `first` > 0) or the input.
    fn forward_from(&self, mut h: Tensor, first: usize) -> Tensor {
        let k = &self.compute;
        let n = self.layers.len();
        if first > 0 && first < n {
            h = h.relu();
        }
        for (i, l) in self.layers.iter().enumerate().skip(first) {
            h = match l {
                Layer::Conv(c) => k.conv2d(&h, c),
                Layer::Deconv(c) => k.conv_transpose2d(&h, c),
                Layer::Dense { down, up, shape } => {
                    // Dense layers run on contiguous rows (a channels-last map is reordered).
                    // No size is read, so a traced ATN (`export`) takes any batch.
                    let flat = h.contiguous().flatten(1, -1);
                    let z = k.linear(&flat, down).relu();
                    k.linear(&z, up)
                        .view([-1, shape[0], shape[1], shape[2]])
                        .contiguous()
                }
            };
            if i + 1 < n {
                h = h.relu();
            }
        }
        k.output(h)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// g_θ(x, a*) from the target equals the forward of the stack with its planes appended,
    /// values and weight gradients, for the hourglass (the per-row bias of its unpadded first
    /// layer) and the directed preset (planes appended), exact and in the trainer's layout.
    #[test]
    fn targeted_forward_is_the_forward_of_the_stack_with_planes() {
        let _rng = seqattack_core::testing::torch_rng(Some(3));
        for preset in [AtnPreset::Hourglass, AtnPreset::Directed] {
            for compute in [
                Compute::EXACT,
                Compute::training(crate::precision::Precision::Fp32),
            ] {
                let vs = nn::VarStore::new(tch::Device::Cpu);
                let g = Atn::conditioned(&vs.root(), &AtnConfig::preset(preset), 6)
                    .with_compute(compute);
                let x = Tensor::rand([3, 4, 84, 84], (tch::Kind::Float, tch::Device::Cpu));
                let target = Tensor::from_slice(&[5i64, 0, 2]);
                let run = |fast: bool| {
                    let y = if fast {
                        g.forward_targeted(&x, &target)
                    } else {
                        g.forward(&Tensor::cat(
                            &[x.shallow_clone(), target_planes(&target, 6)],
                            1,
                        ))
                    };
                    for mut v in vs.trainable_variables() {
                        v.zero_grad();
                    }
                    (&y * &y).sum(tch::Kind::Float).backward();
                    let grads: Vec<Tensor> = vs
                        .trainable_variables()
                        .iter()
                        .map(|v| v.grad().copy())
                        .collect();
                    (y.detach(), grads)
                };
                let ((want, gw), (got, gg)) = (run(false), run(true));
                let close = |a: &Tensor, b: &Tensor| {
                    let err = (a - b).abs().max().double_value(&[]);
                    err <= 1e-5 * b.abs().max().double_value(&[]).max(1e-3)
                };
                assert!(close(&got, &want), "{preset:?} {compute:?}: outputs differ");
                for (a, b) in gg.iter().zip(&gw) {
                    assert!(
                        close(a, b),
                        "{preset:?} {compute:?}: a weight gradient differs"
                    );
                }
            }
        }
    }

    #[test]
    fn every_preset_keeps_84_by_84() {
        let _rng = seqattack_core::testing::torch_rng(None);
        for preset in [
            AtnPreset::Paper,
            AtnPreset::Lean,
            AtnPreset::Directed,
            AtnPreset::Hourglass,
        ] {
            let vs = nn::VarStore::new(tch::Device::Cpu);
            let cfg = AtnConfig::preset(preset);
            cfg.validate().unwrap();
            let g = Atn::conditioned(&vs.root(), &cfg, 6);
            let c = if cfg.is_conditioned() { 10 } else { 4 };
            let y = g.forward(&Tensor::rand(
                [2, c, 84, 84],
                (tch::Kind::Float, tch::Device::Cpu),
            ));
            assert_eq!(y.size(), vec![2, 4, 84, 84], "{preset:?}");
        }
    }

    #[test]
    fn custom_layers_are_validated() {
        let bad = AtnConfig {
            preset: AtnPreset::Custom,
            layers: vec![AtnLayer::Conv { out: 3, kernel: 3 }],
            conditioned: None,
        };
        assert!(
            bad.validate()
                .unwrap_err()
                .to_string()
                .contains("4 channels")
        );
        let even = AtnConfig {
            preset: AtnPreset::Custom,
            layers: vec![AtnLayer::Conv { out: 4, kernel: 2 }],
            conditioned: None,
        };
        assert!(even.validate().is_err());
        let t: AtnConfig = toml::from_str(
            "preset = \"custom\"\nlayers = [{kind = \"deconv\", out = 4, kernel = 3}]",
        )
        .unwrap();
        assert!(t.validate().is_ok());
    }

    #[test]
    fn the_hourglass_sees_the_whole_frame() {
        let _rng = seqattack_core::testing::torch_rng(Some(3));
        let vs = nn::VarStore::new(tch::Device::Cpu);
        let g = Atn::conditioned(&vs.root(), &AtnConfig::preset(AtnPreset::Hourglass), 6);
        // A change in one corner pixel moves the output in the opposite corner.
        let x = Tensor::rand([1, 10, 84, 84], (tch::Kind::Float, tch::Device::Cpu));
        let y = x.copy();
        let _ = y.narrow(2, 0, 1).narrow(3, 0, 1).fill_(5.0);
        let d = (g.forward(&x) - g.forward(&y))
            .narrow(2, 80, 4)
            .narrow(3, 80, 4)
            .abs()
            .sum(tch::Kind::Float)
            .double_value(&[]);
        assert!(d > 0.0);
    }

    #[test]
    fn strided_layers_must_tile_and_end_at_84() {
        use AtnLayer::*;
        let cfg = |layers| AtnConfig {
            preset: AtnPreset::Custom,
            layers,
            conditioned: Some(true),
        };
        // 84 − 5 is not a multiple of 4.
        let e = cfg(vec![
            Down {
                out: 8,
                kernel: 5,
                stride: 4,
            },
            Up {
                out: 4,
                kernel: 8,
                stride: 4,
            },
        ])
        .validate()
        .unwrap_err();
        assert!(e.to_string().contains("does not fit"), "{e}");
        // 84 → 20 → 80: not the observation's size.
        let e = cfg(vec![
            Down {
                out: 8,
                kernel: 8,
                stride: 4,
            },
            Up {
                out: 4,
                kernel: 4,
                stride: 4,
            },
        ])
        .validate()
        .unwrap_err();
        assert!(e.to_string().contains("80×80"), "{e}");
        // A bottleneck last has no 4 output channels.
        assert!(cfg(vec![Dense { hidden: 8 }]).validate().is_err());
        let ok = cfg(vec![
            Down {
                out: 8,
                kernel: 8,
                stride: 4,
            },
            Dense { hidden: 16 },
            Up {
                out: 4,
                kernel: 8,
                stride: 4,
            },
        ]);
        ok.validate().unwrap();
        let vs = nn::VarStore::new(tch::Device::Cpu);
        let g = Atn::conditioned(&vs.root(), &ok, 6);
        let y = g.forward(&Tensor::zeros(
            [3, 10, 84, 84],
            (tch::Kind::Float, tch::Device::Cpu),
        ));
        assert_eq!(y.size(), vec![3, 4, 84, 84]);
    }
}
