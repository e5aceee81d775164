//! The perturbation budget (paper §4.1): ε and the L2 radius p = 84 · 84 · 4 · ε, converted
//! in one place.

use serde::{Deserialize, Serialize};

/// Elements of one observation stack, the factor of p = 84·84·4·ε.
pub const OBS_ELEMENTS: f64 = 84.0 * 84.0 * 4.0;

/// An L2 budget given by the paper's ε.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Budget {
    pub epsilon: f64,
}

#[derive(Debug, thiserror::Error)]
#[error(
    "perturbation budget epsilon must be a finite number >= 0 whose radius p = 84·84·4·ε fits a 32-bit float (ε <= 1e30), got {0}"
)]
pub struct BudgetError(pub f64);

impl Budget {
    /// The one validation of ε, used everywhere: finite, ≥ 0, and p representable (the
    /// perturbation is computed in f32; ε ≤ 1e30 leaves room for norms of p-sized vectors).
    pub fn new(epsilon: f64) -> Result<Self, BudgetError> {
        if !epsilon.is_finite() || !(0.0..=1e30).contains(&epsilon) {
            return Err(BudgetError(epsilon));
        }
        Ok(Budget { epsilon })
    }

    /// From an L2 radius p.
    pub fn from_radius(p: f64) -> Result<Self, BudgetError> {
        Budget::new(p / OBS_ELEMENTS)
    }

    /// p = 84 · 84 · 4 · ε.
    pub fn radius(&self) -> f64 {
        OBS_ELEMENTS * self.epsilon
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn epsilon_and_radius() {
        // ε = 1e-4 → p = 28224e-4 = 2.8224
        assert!((Budget::new(1e-4).unwrap().radius() - 2.8224).abs() < 1e-12);
        assert!((Budget::from_radius(2.8224).unwrap().epsilon - 1e-4).abs() < 1e-16);
        assert!(Budget::new(-1e-5).is_err());
        assert!(Budget::new(f64::NAN).is_err());
        // p = 84·84·4·ε must stay a finite f32: 1e34 would overflow it.
        assert!(Budget::new(1e34).is_err());
        assert!(Budget::new(1e308).is_err());
        assert!(Budget::new(1e30).is_ok());
    }
}
