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
//!   convolution (kernel flipped, in/out axes swapped; docs/design-notes.md), so `lean` uses
//!   the dilated form;
//! - `directed`: conv 16 → dilated 16 (d 2) → dilated 16 (d 4) → dilated 4 (d 2), with
//!   `conditioned = true`: the target-conditioned ATN g_θ(x, a*) of the `directed` objective
//!   (issue 9), whose input is the stack plus one constant plane per action, 1 on the plane of
//!   the action a* to induce and 0 elsewhere.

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
}

fn default_dilation() -> i64 {
    2
}

/// Named architectures.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum AtnPreset {
    Paper,
    Lean,
    /// The target-conditioned ATN of the `directed` objective (16 channels, dilations
    /// 1-2-4-2).
    Directed,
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
        self.conditioned
            .unwrap_or(self.preset == AtnPreset::Directed)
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
            AtnPreset::Custom => self.layers.clone(),
        }
    }

    pub fn validate(&self) -> Result<(), AtnConfigError> {
        let l = self.resolved_layers();
        let Some(last) = l.last() else {
            return Err(AtnConfigError::NoLayers);
        };
        let (AtnLayer::Conv { out, .. }
        | AtnLayer::Deconv { out, .. }
        | AtnLayer::Dilated { out, .. }) = last;
        if *out != 4 {
            return Err(AtnConfigError::LastOutput(*out));
        }
        for x in &l {
            let (AtnLayer::Conv { out, kernel, .. }
            | AtnLayer::Deconv { out, kernel }
            | AtnLayer::Dilated { out, kernel, .. }) = x;
            if *out < 1 || *kernel < 1 || kernel % 2 == 0 {
                return Err(AtnConfigError::Kernel(format!("{x:?}")));
            }
            if let AtnLayer::Dilated { dilation, .. } = x
                && !(1..=16).contains(dilation)
            {
                return Err(AtnConfigError::Dilation(format!("{x:?}")));
            }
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
}

enum Layer {
    Conv(Conv2d),
    Deconv(ConvTranspose2d),
}

/// g_θ: [B, 4 (+ A), 84, 84] → [B, 4, 84, 84] (before ClipNorm).
pub struct Atn {
    layers: Vec<Layer>,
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
        let mut layers = Vec::new();
        for (i, l) in cfg.resolved_layers().into_iter().enumerate() {
            let name = format!("l{i}");
            match l {
                AtnLayer::Conv { out, kernel } | AtnLayer::Dilated { out, kernel, .. } => {
                    // "Same" padding for an odd kernel: dilation · (kernel − 1) / 2.
                    let dilation = match l {
                        AtnLayer::Dilated { dilation, .. } => dilation,
                        _ => 1,
                    };
                    let c = nn::ConvConfig {
                        padding: dilation * (kernel - 1) / 2,
                        dilation,
                        ..Default::default()
                    };
                    layers.push(Layer::Conv(Conv2d::new(p / name, c_in, out, kernel, c)));
                    c_in = out;
                }
                AtnLayer::Deconv { out, kernel } => {
                    let c = nn::ConvTransposeConfig {
                        padding: kernel - 1,
                        dilation: 2,
                        ..Default::default()
                    };
                    layers.push(Layer::Deconv(ConvTranspose2d::new(
                        p / name,
                        c_in,
                        out,
                        kernel,
                        c,
                    )));
                    c_in = out;
                }
            }
        }
        Atn {
            layers,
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
        let n = self.layers.len();
        let mut h = k.input(xs);
        for (i, l) in self.layers.iter().enumerate() {
            h = match l {
                Layer::Conv(c) => k.conv2d(&h, c),
                Layer::Deconv(c) => k.conv_transpose2d(&h, c),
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

    #[test]
    fn every_preset_keeps_84_by_84() {
        let _rng = crate::testing::torch_rng(None);
        for preset in [AtnPreset::Paper, AtnPreset::Lean, AtnPreset::Directed] {
            let vs = nn::VarStore::new(tch::Device::Cpu);
            let cfg = AtnConfig::preset(preset);
            cfg.validate().unwrap();
            let g = Atn::conditioned(&vs.root(), &cfg, 6);
            let c = if preset == AtnPreset::Directed { 10 } else { 4 };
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
}
