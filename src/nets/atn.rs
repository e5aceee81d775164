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
//!   convolution (kernel flipped, in/out axes swapped) and the latter measured 25–30 % faster
//!   here (DESIGN.md), so `lean` uses the dilated form.

use serde::{Deserialize, Serialize};
use tch::{Tensor, nn};

/// One layer of g_θ. All are stride 1 with "same" padding.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum AtnLayer {
    /// Convolution.
    Conv { out: i64, kernel: i64 },
    /// Transposed convolution with dilation 2 (the paper's deconvolution).
    Deconv { out: i64, kernel: i64 },
    /// Convolution with dilation 2 (same function class as `deconv`, faster).
    Dilated { out: i64, kernel: i64 },
}

/// Named architectures.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum AtnPreset {
    Paper,
    Lean,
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
}

impl Default for AtnConfig {
    fn default() -> Self {
        AtnConfig {
            preset: AtnPreset::Lean,
            layers: vec![],
        }
    }
}

impl AtnConfig {
    pub fn resolved_layers(&self) -> Vec<AtnLayer> {
        use AtnLayer::*;
        match self.preset {
            AtnPreset::Paper => vec![
                Conv { out: 16, kernel: 3 },
                Conv { out: 16, kernel: 3 },
                Deconv { out: 16, kernel: 3 },
                Deconv { out: 4, kernel: 3 },
            ],
            AtnPreset::Lean => vec![
                Conv { out: 8, kernel: 3 },
                Dilated { out: 8, kernel: 3 },
                Dilated { out: 4, kernel: 3 },
            ],
            AtnPreset::Custom => self.layers.clone(),
        }
    }

    pub fn validate(&self) -> Result<(), String> {
        let l = self.resolved_layers();
        let Some(last) = l.last() else {
            return Err("atn.layers is empty: give at least one layer for preset custom".into());
        };
        let (AtnLayer::Conv { out, .. }
        | AtnLayer::Deconv { out, .. }
        | AtnLayer::Dilated { out, .. }) = last;
        if *out != 4 {
            return Err(format!(
                "the last ATN layer must output 4 channels (the frame stack), got {out}"
            ));
        }
        for x in &l {
            let (AtnLayer::Conv { out, kernel }
            | AtnLayer::Deconv { out, kernel }
            | AtnLayer::Dilated { out, kernel }) = x;
            if *out < 1 || *kernel < 1 || kernel % 2 == 0 {
                return Err(format!("ATN layer {x:?}: need out >= 1 and an odd kernel"));
            }
        }
        Ok(())
    }
}

enum Layer {
    Conv(nn::Conv2D),
    Deconv(nn::ConvTranspose2D),
}

/// g_θ: [B, 4, 84, 84] → [B, 4, 84, 84] (before ClipNorm).
pub struct Atn {
    layers: Vec<Layer>,
}

impl Atn {
    pub fn new(p: &nn::Path, cfg: &AtnConfig) -> Self {
        let mut c_in = 4;
        let mut layers = Vec::new();
        for (i, l) in cfg.resolved_layers().into_iter().enumerate() {
            let name = format!("l{i}");
            match l {
                AtnLayer::Conv { out, kernel } | AtnLayer::Dilated { out, kernel } => {
                    // "Same" padding for an odd kernel: dilation · (kernel − 1) / 2.
                    let dilation = if matches!(l, AtnLayer::Dilated { .. }) {
                        2
                    } else {
                        1
                    };
                    let c = nn::ConvConfig {
                        padding: dilation * (kernel - 1) / 2,
                        dilation,
                        ..Default::default()
                    };
                    layers.push(Layer::Conv(nn::conv2d(p / name, c_in, out, kernel, c)));
                    c_in = out;
                }
                AtnLayer::Deconv { out, kernel } => {
                    let c = nn::ConvTransposeConfig {
                        padding: kernel - 1,
                        dilation: 2,
                        ..Default::default()
                    };
                    layers.push(Layer::Deconv(nn::conv_transpose2d(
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
        Atn { layers }
    }

    /// # Shapes
    /// `xs`: [B, 4, 84, 84] in [0, 1] → raw perturbation [B, 4, 84, 84].
    pub fn forward(&self, xs: &Tensor) -> Tensor {
        let n = self.layers.len();
        let mut h = xs.shallow_clone();
        for (i, l) in self.layers.iter().enumerate() {
            h = match l {
                Layer::Conv(c) => h.apply(c),
                Layer::Deconv(c) => h.apply(c),
            };
            if i + 1 < n {
                h = h.relu();
            }
        }
        h
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_preset_keeps_84_by_84() {
        for preset in [AtnPreset::Paper, AtnPreset::Lean] {
            let vs = nn::VarStore::new(tch::Device::Cpu);
            let cfg = AtnConfig {
                preset,
                layers: vec![],
            };
            cfg.validate().unwrap();
            let g = Atn::new(&vs.root(), &cfg);
            let y = g.forward(&Tensor::rand(
                [2, 4, 84, 84],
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
        };
        assert!(bad.validate().unwrap_err().contains("4 channels"));
        let even = AtnConfig {
            preset: AtnPreset::Custom,
            layers: vec![AtnLayer::Conv { out: 4, kernel: 2 }],
        };
        assert!(even.validate().is_err());
        let t: AtnConfig = toml::from_str(
            "preset = \"custom\"\nlayers = [{kind = \"deconv\", out = 4, kernel = 3}]",
        )
        .unwrap();
        assert!(t.validate().is_ok());
    }
}
