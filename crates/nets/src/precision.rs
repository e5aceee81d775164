//! How a network computes: the arithmetic (`fp32` or `bf16` on the CPU's AMX /
//! AVX-512 BF16 units through oneDNN) and the memory layout of its activations.
//!
//! Mixed precision is written out, since tch's `autocast` is CUDA-only: under `bf16` a layer
//! casts its input and its weights to bfloat16 *inside the autograd graph* and the network's
//! output is cast back to f32. The weights themselves stay f32 (the master copy that Adam
//! updates, with f32 moments), and the gradient of the cast is the cast of the gradient, so
//! backpropagation delivers f32 gradients to them, as `torch.autocast` does. A frozen network
//! whose VarStore was converted to bfloat16 once ([`freeze_in`]) pays no cast per call.
//!
//! Channels-last (NHWC strides for the same NCHW tensor) lets libtorch take oneDNN's
//! convolution kernels; in the default contiguous layout a *dilated* convolution falls back to
//! libtorch's slow reference kernel, which is what made the ATN's update cost ≈3.7× a DQN
//! update (`bench attack`). Values are those of the contiguous computation up to f32 rounding.
//!
//! The default [`Compute`] (f32, contiguous) is the computation of `nn::Module::forward`, so
//! acting and evaluation reproduce the trained agents bit for bit, with one exception: a
//! strided transposed convolution whose kernel the stride divides runs as the equal sub-pixel
//! convolution in every computation ([`conv_transpose2d_subpixel`]), the same sums in another
//! order (the hourglass ATN's upsampling; f32 rounding only).

use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor, nn};

/// Arithmetic of a network's forward and backward passes.
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Precision {
    /// Single precision everywhere (the default; what acting and evaluation use).
    #[default]
    Fp32,
    /// bfloat16 compute with f32 master weights, f32 Adam and an f32 loss.
    Bf16,
}

impl Precision {
    /// The tensor kind the layers compute in.
    pub fn kind(self) -> Kind {
        match self {
            Precision::Fp32 => Kind::Float,
            Precision::Bf16 => Kind::BFloat16,
        }
    }
}

/// The arithmetic a training config asks for: `auto` (the default) resolves, when the run
/// starts, to bf16 on CUDA and on a CPU with bf16 matrix units and to fp32 elsewhere
/// ([`crate::hardware::resolve`]); the run records what it resolved to.
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PrecisionSetting {
    /// bf16 where the hardware has bf16 units (AMX-BF16, AVX512-BF16, CUDA), else fp32.
    #[default]
    Auto,
    /// Single precision.
    Fp32,
    /// bf16 compute with f32 master weights, f32 Adam and an f32 loss (warns on a CPU without
    /// bf16 units, where it is slower than fp32).
    Bf16,
}

impl From<Precision> for PrecisionSetting {
    fn from(p: Precision) -> Self {
        match p {
            Precision::Fp32 => PrecisionSetting::Fp32,
            Precision::Bf16 => PrecisionSetting::Bf16,
        }
    }
}

impl std::fmt::Display for PrecisionSetting {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            PrecisionSetting::Auto => "auto",
            PrecisionSetting::Fp32 => "fp32",
            PrecisionSetting::Bf16 => "bf16",
        })
    }
}

impl std::fmt::Display for Precision {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Precision::Fp32 => "fp32",
            Precision::Bf16 => "bf16",
        })
    }
}

/// Precision and layout of one network's computation.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Compute {
    pub precision: Precision,
    /// Convolutions on channels-last activations.
    pub channels_last: bool,
}

impl Compute {
    /// f32, contiguous: `nn::Module::forward` (up to the sub-pixel transposed convolutions).
    pub const EXACT: Compute = Compute {
        precision: Precision::Fp32,
        channels_last: false,
    };

    /// The computation of a trainer at `precision`: channels-last, which oneDNN's kernels
    /// want (bf16 convolutions need it to reach the matrix units, dilated f32 ones to leave
    /// the reference kernel).
    pub fn training(precision: Precision) -> Compute {
        Compute {
            precision,
            channels_last: true,
        }
    }

    fn is_exact(&self) -> bool {
        *self == Compute::EXACT
    }

    /// The network's input in this computation's kind and layout.
    ///
    /// # Shapes
    /// `xs`: [B, C, H, W] → [B, C, H, W].
    pub fn input(&self, xs: &Tensor) -> Tensor {
        let x = xs.to_kind(self.precision.kind());
        if self.channels_last && x.dim() == 4 {
            channels_last(&x)
        } else {
            x
        }
    }

    /// The network's output as f32 (losses and TD targets are computed in f32).
    pub fn output(&self, ys: Tensor) -> Tensor {
        ys.to_kind(Kind::Float)
    }

    /// `w` (a weight, or a tensor added to activations) in this computation's precision.
    pub fn weight(&self, w: &Tensor) -> Tensor {
        w.to_kind(self.precision.kind())
    }

    /// A convolution layer on an input from [`Compute::input`].
    pub fn conv2d(&self, xs: &Tensor, c: &Conv2d) -> Tensor {
        if self.is_exact() {
            return xs.apply(&c.layer);
        }
        self.conv2d_with(xs, &c.layer.ws, c.layer.bs.as_ref(), &c.config)
    }

    /// A convolution of an input from [`Compute::input`] with weights `w` (and bias `b`) in
    /// the precision of this computation, configured as `config`.
    pub fn conv2d_with(
        &self,
        xs: &Tensor,
        w: &Tensor,
        b: Option<&Tensor>,
        config: &nn::ConvConfig,
    ) -> Tensor {
        xs.conv2d(
            &self.weight(w),
            b.map(|b| self.weight(b)).as_ref(),
            [config.stride; 2],
            [config.padding; 2],
            [config.dilation; 2],
            config.groups,
        )
    }

    /// A transposed convolution layer on an input from [`Compute::input`]. A strided one
    /// whose kernel the stride divides (the hourglass ATN's upsampling) runs as the equal
    /// stride-1 convolution and pixel shuffle of [`conv_transpose2d_subpixel`], the rest as
    /// libtorch's transposed convolution.
    pub fn conv_transpose2d(&self, xs: &Tensor, c: &ConvTranspose2d) -> Tensor {
        let k = &c.config;
        let kernel = c.layer.ws.size()[2];
        let subpixel = k.padding == 0
            && k.output_padding == 0
            && k.dilation == 1
            && k.groups == 1
            && kernel == c.layer.ws.size()[3]
            && kernel % k.stride == 0;
        if subpixel {
            return conv_transpose2d_subpixel(
                xs,
                &self.weight(&c.layer.ws),
                c.layer.bs.as_ref().map(|b| self.weight(b)).as_ref(),
                k.stride,
            );
        }
        if self.is_exact() {
            return xs.apply(&c.layer);
        }
        Tensor::conv_transpose2d(
            xs,
            &self.weight(&c.layer.ws),
            c.layer.bs.as_ref().map(|b| self.weight(b)).as_ref(),
            [k.stride; 2],
            [k.padding; 2],
            [k.output_padding; 2],
            k.groups,
            [k.dilation; 2],
        )
    }

    /// A dense layer.
    pub fn linear(&self, xs: &Tensor, l: &nn::Linear) -> Tensor {
        if self.is_exact() {
            return xs.apply(l);
        }
        xs.linear(
            &self.weight(&l.ws),
            l.bs.as_ref().map(|b| self.weight(b)).as_ref(),
        )
    }
}

/// The transposed convolution of `xs` with `w` ([C_in, C_out, k, k], no padding, stride `s`
/// dividing k), computed as a stride-1 convolution and a pixel shuffle ("sub-pixel
/// convolution", Shi et al. 2016): output pixel s·j + r gathers x[j − t]·w[r + s·t] for
/// t < m = k/s, which is a convolution of x, padded by m − 1, with the kernel
/// K[o·s² + r_y·s + r_x, i, m−1−t_y, m−1−t_x] = w[i, o, r_y + s·t_y, r_x + s·t_x], whose s²·C_out
/// channels the shuffle interleaves into the s× larger map. Same output size,
/// s·(H − 1) + k, and the same sums up to their order (f32 rounding); gradients flow to `w`
/// through the reshapes. On 2 AVX2 cores it is ≈ 3× faster than libtorch's transposed
/// kernel for the hourglass ATN's 8×8/4 layer (docs/speed.md).
///
/// # Shapes
/// `xs`: [B, C_in, H, W]; `w`: [C_in, C_out, k, k]; `b`: [C_out] → [B, C_out, s(H−1)+k, s(W−1)+k].
pub fn conv_transpose2d_subpixel(xs: &Tensor, w: &Tensor, b: Option<&Tensor>, s: i64) -> Tensor {
    let [c_in, c_out, k, _] = w.size()[..] else {
        panic!("a transposed convolution's weight is [C_in, C_out, k, k]");
    };
    let m = k / s;
    let kernel = w
        .view([c_in, c_out, m, s, m, s])
        .permute([1, 3, 5, 0, 2, 4])
        .reshape([c_out * s * s, c_in, m, m])
        .flip([2, 3]);
    let y = xs
        .conv2d(&kernel, None::<&Tensor>, [1, 1], [m - 1, m - 1], [1, 1], 1)
        .pixel_shuffle(s);
    match b {
        Some(b) => y + b.view([1, c_out, 1, 1]),
        None => y,
    }
}

/// A 2-D convolution that keeps its configuration (tch's is private), so that
/// [`Compute::conv2d`] can run it on cast weights.
#[derive(Debug)]
pub struct Conv2d {
    pub layer: nn::Conv2D,
    config: nn::ConvConfig,
}

impl Conv2d {
    /// Its stride, padding, dilation and groups.
    pub fn config(&self) -> &nn::ConvConfig {
        &self.config
    }

    /// `nn::conv2d` (same variables, same initialisation); zero padding only.
    pub fn new(p: nn::Path, c_in: i64, c_out: i64, kernel: i64, config: nn::ConvConfig) -> Self {
        assert!(
            matches!(config.padding_mode, nn::PaddingMode::Zeros),
            "Conv2d supports zero padding only"
        );
        Conv2d {
            layer: nn::conv2d(p, c_in, c_out, kernel, config),
            config,
        }
    }
}

/// A 2-D transposed convolution that keeps its configuration (see [`Conv2d`]).
#[derive(Debug)]
pub struct ConvTranspose2d {
    pub layer: nn::ConvTranspose2D,
    config: nn::ConvTransposeConfig,
}

impl ConvTranspose2d {
    /// `nn::conv_transpose2d` (same variables, same initialisation).
    pub fn new(
        p: nn::Path,
        c_in: i64,
        c_out: i64,
        kernel: i64,
        config: nn::ConvTransposeConfig,
    ) -> Self {
        ConvTranspose2d {
            layer: nn::conv_transpose2d(p, c_in, c_out, kernel, config),
            config,
        }
    }
}

/// The same [B, C, H, W] tensor with channels-last strides (what PyTorch's
/// `memory_format=torch.channels_last` makes; tch has no memory-format argument).
pub fn channels_last(xs: &Tensor) -> Tensor {
    xs.permute([0, 2, 3, 1]).contiguous().permute([0, 3, 1, 2])
}

/// Flush denormal floats to zero on this thread (x86-64 MXCSR FTZ and DAZ; no-op elsewhere),
/// as `torch.set_flush_denormal(True)` does. Trainers call it before their first tensor
/// operation, so libtorch's worker threads, created later from this one, inherit it.
///
/// Why: as DQN training proceeds, Adam's second moments and some gradients decay into the
/// denormal range, where every operation on them takes a slow microcode path. Values that
/// small change nothing a DQN learns; training runs are therefore not bit-identical to runs of
/// releases before this change (evaluation does not flush, and plays the trained weights
/// exactly).
pub fn flush_denormals() {
    #[cfg(target_arch = "x86_64")]
    {
        const FTZ: u32 = 1 << 15;
        const DAZ: u32 = 1 << 6;
        // SAFETY: reading and writing this thread's MXCSR only changes how it rounds
        // denormal SSE/AVX results and inputs; no memory is involved.
        #[allow(deprecated)]
        unsafe {
            use std::arch::x86_64::{_mm_getcsr, _mm_setcsr};
            _mm_setcsr(_mm_getcsr() | FTZ | DAZ);
        }
    }
}

/// Convert a frozen network's VarStore to `precision` once, so its layers cast nothing per
/// call (its f32 weights are not kept: only for networks that never train).
pub fn freeze_in(vs: &mut nn::VarStore, precision: Precision) {
    vs.freeze();
    if precision == Precision::Bf16 {
        vs.bfloat16();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn flushed_denormals_are_zero_on_this_thread() {
        std::thread::spawn(|| {
            let tiny = std::hint::black_box(1e-39f32); // denormal
            assert!(std::hint::black_box(tiny * 1.0) > 0.0);
            flush_denormals();
            assert_eq!(
                std::hint::black_box(tiny) * std::hint::black_box(1.0f32),
                0.0
            );
        })
        .join()
        .unwrap();
    }

    /// The sub-pixel form equals libtorch's transposed convolution, forward and backward (to
    /// x, w and b), for the hourglass ATN's three layers, a stride-1 one and odd sizes, in both
    /// layouts.
    #[test]
    fn subpixel_transposed_convolution_is_the_transposed_convolution() {
        let _rng = seqattack_core::testing::torch_rng(Some(7));
        let opts = (Kind::Float, Device::Cpu);
        for (c_in, c_out, k, s, h) in [
            (32, 4, 8, 4, 20),
            (64, 32, 4, 2, 9),
            (64, 64, 3, 1, 7),
            (3, 5, 6, 3, 4),
            (2, 3, 4, 4, 5),
        ] {
            for cl in [false, true] {
                let x0 = Tensor::randn([2, c_in, h, h + 1], opts);
                let x0 = if cl { channels_last(&x0) } else { x0 };
                let w0 = Tensor::randn([c_in, c_out, k, k], opts) * 0.1;
                let b0 = Tensor::randn([c_out], opts);
                let up = Tensor::randn([2, c_out, s * (h - 1) + k, s * h + k], opts);
                let run = |sub: bool| {
                    let (x, w, b) = (
                        x0.copy().set_requires_grad(true),
                        w0.copy().set_requires_grad(true),
                        b0.copy().set_requires_grad(true),
                    );
                    let y = if sub {
                        conv_transpose2d_subpixel(&x, &w, Some(&b), s)
                    } else {
                        Tensor::conv_transpose2d(
                            &x,
                            &w,
                            Some(&b),
                            [s, s],
                            [0, 0],
                            [0, 0],
                            1,
                            [1, 1],
                        )
                    };
                    (&y * &up).sum(Kind::Float).backward();
                    (y.detach(), x.grad(), w.grad(), b.grad())
                };
                let (want, got) = (run(false), run(true));
                assert_eq!(got.0.size(), want.0.size(), "{c_in} {c_out} {k}/{s}");
                for (name, g, e) in [
                    ("y", &got.0, &want.0),
                    ("dx", &got.1, &want.1),
                    ("dw", &got.2, &want.2),
                    ("db", &got.3, &want.3),
                ] {
                    let err = (g - e).abs().max().double_value(&[]);
                    let scale = e.abs().max().double_value(&[]).max(1.0);
                    assert!(
                        err <= 1e-5 * scale,
                        "{name} of {c_in}->{c_out} {k}x{k}/{s} (channels-last {cl}): off by {err} of {scale}"
                    );
                }
            }
        }
    }

    #[test]
    fn channels_last_keeps_values_and_changes_strides() {
        let _rng = seqattack_core::testing::torch_rng(Some(1));
        let x = Tensor::rand([2, 3, 5, 7], (Kind::Float, Device::Cpu));
        let y = channels_last(&x);
        assert_eq!(y.size(), x.size());
        assert_eq!(y.stride(), vec![3 * 5 * 7, 1, 7 * 3, 3]);
        assert!(x.equal(&y));
    }

    #[test]
    fn exact_compute_is_the_module_forward() {
        let _rng = seqattack_core::testing::torch_rng(Some(2));
        let vs = nn::VarStore::new(Device::Cpu);
        let c = Conv2d::new(vs.root() / "c", 4, 8, 3, Default::default());
        let l = nn::linear(vs.root() / "l", 10, 3, Default::default());
        let x = Tensor::rand([2, 4, 9, 9], (Kind::Float, Device::Cpu));
        let v = Tensor::rand([2, 10], (Kind::Float, Device::Cpu));
        let e = Compute::EXACT;
        assert!(e.conv2d(&e.input(&x), &c).equal(&x.apply(&c.layer)));
        assert!(e.linear(&v, &l).equal(&v.apply(&l)));
    }

    #[test]
    fn bf16_compute_gives_f32_gradients_to_f32_weights() {
        let _rng = seqattack_core::testing::torch_rng(Some(3));
        let vs = nn::VarStore::new(Device::Cpu);
        let c = Conv2d::new(
            vs.root() / "c",
            4,
            8,
            3,
            nn::ConvConfig {
                dilation: 2,
                padding: 2,
                ..Default::default()
            },
        );
        let x = Tensor::rand([2, 4, 9, 9], (Kind::Float, Device::Cpu));
        let k = Compute::training(Precision::Bf16);
        let y = k.output(k.conv2d(&k.input(&x), &c));
        assert_eq!(y.kind(), Kind::Float);
        y.sum(Kind::Float).backward();
        let g = c.layer.ws.grad();
        assert!(g.defined());
        assert_eq!(g.kind(), Kind::Float);
        assert_eq!(c.layer.ws.kind(), Kind::Float);
        // Within bf16's 8 significant bits of the f32 result.
        let f = x.apply(&c.layer);
        let rel = ((y.detach() - &f).abs().max() / f.abs().max()).double_value(&[]);
        assert!(rel < 2e-2, "relative difference {rel}");
    }
}
