//! The study (train and evaluate every agent of one config, resumably, locally or on Slurm)
//! and what it reports: the Markdown report, figures and perturbation visualisations.

pub mod report;
pub mod study;

/// Test support: conditions as the report reads them back.
#[cfg(test)]
pub(crate) mod testing;
