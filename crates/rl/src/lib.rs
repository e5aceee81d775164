//! Training (paper §4, §5.2): the replay memory, the DQN trainer (victims, CR agents,
//! directors, the TD-trained ATN through the frozen victim), the supervised trainer of
//! director-guided ATNs, and every training-run config (`config.toml`, `atn.toml`).

pub mod atn_run;
pub mod dqn;
pub mod replay;
pub mod train;
pub mod training_loop;
