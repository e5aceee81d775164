//! Networks (paper §3.1, §4): the Nature Q-network of victims, CR agents and directors, the
//! ATN architectures, their precision (f32, bf16), weights files, the Adam optimiser, the CPU
//! features that decide the precision, and the importers for PyTorch agents. Above the
//! environment and below every attack and trainer.

pub mod adam;
pub mod hardware;
pub mod import;

pub mod qnet;

pub use precision::{Compute, Precision, PrecisionSetting};
pub use qnet::{QNet, QNetConfig, obs_to_tensor};
pub mod atn;
pub mod precision;
pub mod weights;

/// A Q-function over float observations in [0, 1]: a victim, a director, or a victim under
/// attack (the ATN composite), as every attack and trainer sees it.
pub trait QFunction {
    /// # Shapes
    /// `xs`: [B, 4, 84, 84] → [B, actions].
    fn q_values(&self, xs: &tch::Tensor) -> tch::Tensor;
}

impl<M: tch::nn::Module> QFunction for M {
    fn q_values(&self, xs: &tch::Tensor) -> tch::Tensor {
        self.forward(xs)
    }
}
