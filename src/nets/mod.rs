//! Networks: the victims' Q-network (and, with the attack issue, the ATN).

pub mod qnet;

pub use precision::{Compute, Precision, PrecisionSetting};
pub use qnet::{QNet, QNetConfig, obs_to_tensor};
pub mod atn;
pub mod precision;
pub mod weights;
