//! The threat model of the gradient attacks: which ball δ must stay in. The paper's budget is
//! an L2 ball of radius p = 84·84·4·ε (§4.1, [`super::Budget`]); the L∞ ball ‖δ‖∞ ≤ ε∞ is the
//! one PA-AD and SA-DQN evaluate with. FGSM and PGD take either; the ATN is trained for the L2
//! ball only (its ClipNorm is eq. 7).

use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

use super::Budget;
use super::clip::clip_norm;

/// Which norm bounds δ.
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Norm {
    /// ‖δ‖₂ ≤ p = 84·84·4·ε (the paper's budget).
    #[default]
    L2,
    /// ‖δ‖∞ ≤ ε (each pixel of each frame moves by at most ε, in [0, 1] units).
    Linf,
}

impl std::fmt::Display for Norm {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Norm::L2 => "l2",
            Norm::Linf => "linf",
        })
    }
}

/// An L∞ bound outside [0, 1] (observations live in [0, 1], so a larger one means nothing).
#[derive(Debug, thiserror::Error)]
#[error("an L-infinity budget epsilon must be a number in [0, 1] (pixel units), got {0}")]
pub struct LinfError(pub f64);

/// Why a threat could not be built.
#[derive(Debug, thiserror::Error)]
pub enum ThreatError {
    #[error(transparent)]
    L2(#[from] super::BudgetError),
    #[error(transparent)]
    Linf(#[from] LinfError),
}

/// A ball around the clean observation: its norm and radius.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Threat {
    pub norm: Norm,
    /// The radius in the norm's own units: p for L2, ε∞ for L∞.
    pub radius: f64,
    /// The budget as given: the paper's ε for L2 (p = 84·84·4·ε), ε∞ for L∞.
    pub epsilon: f64,
}

impl Threat {
    /// The paper's L2 ball of `budget`.
    pub fn l2(budget: Budget) -> Self {
        Threat {
            norm: Norm::L2,
            radius: budget.radius(),
            epsilon: budget.epsilon,
        }
    }

    /// The ball of `radius` in `norm` (p itself for L2).
    pub fn ball(norm: Norm, radius: f64) -> Self {
        let epsilon = match norm {
            Norm::L2 => radius / super::budget::OBS_ELEMENTS,
            Norm::Linf => radius,
        };
        Threat {
            norm,
            radius,
            epsilon,
        }
    }

    /// The threat `--norm NORM --epsilon E` describes: L2 with the paper's ε (p = 84·84·4·ε),
    /// or L∞ with ε∞ = E.
    pub fn new(norm: Norm, epsilon: f64) -> Result<Self, ThreatError> {
        Ok(match norm {
            Norm::L2 => Threat::l2(Budget::new(epsilon)?),
            Norm::Linf => {
                if !(0.0..=1.0).contains(&epsilon) {
                    return Err(LinfError(epsilon).into());
                }
                Threat::ball(norm, epsilon)
            }
        })
    }

    /// `project`: the closest δ in the ball, per sample: clip_p(δ) (eq. 7) for L2,
    /// clamp(δ, −ε∞, ε∞) for L∞.
    ///
    /// # Shapes
    /// `delta`: [B, …] → same.
    pub fn project(&self, delta: &Tensor) -> Tensor {
        match self.norm {
            Norm::L2 => clip_norm(delta, self.radius),
            Norm::Linf => delta.clamp(-self.radius, self.radius),
        }
    }

    /// `steepest_step`: the step of length `alpha` (in the ball's norm) that most decreases a
    /// loss with gradient `g`, per sample: −α g/‖g‖₂ for L2, −α sign(g) for L∞.
    ///
    /// # Shapes
    /// `g`: [B, …] → same.
    pub fn steepest_step(&self, g: &Tensor, alpha: f64) -> Tensor {
        match self.norm {
            Norm::L2 => {
                let b = g.size()[0];
                let mut shape = vec![b];
                shape.extend(std::iter::repeat_n(1, g.dim() - 1));
                let gn = g
                    .reshape([b, -1])
                    .norm_scalaropt_dim(2, [1i64].as_slice(), true)
                    .clamp_min(1e-12)
                    .reshape(shape);
                -(g / gn * alpha)
            }
            Norm::Linf => -(g.sign() * alpha),
        }
    }

    /// `fgsm_delta`: one signed gradient step that spends the whole ball, per sample:
    /// −α sign(g) with α = p / √(non-zero entries of g) for L2 (so ‖δ‖₂ = p), α = ε∞ for L∞.
    ///
    /// # Shapes
    /// `g`: [B, …] → same.
    pub fn fgsm_delta(&self, g: &Tensor) -> Tensor {
        let s = g.sign();
        match self.norm {
            Norm::L2 => {
                let b = g.size()[0];
                let mut shape = vec![b];
                shape.extend(std::iter::repeat_n(1, g.dim() - 1));
                let nnz =
                    s.abs()
                        .reshape([b, -1])
                        .sum_dim_intlist([1].as_slice(), false, Kind::Float);
                let alpha = (nnz.sqrt().clamp_min(1.0).reciprocal() * self.radius).reshape(shape);
                -(s * alpha)
            }
            Norm::Linf => -(s * self.radius),
        }
    }

    /// A label: `l2 p=0.2822` or `linf 0.004`.
    pub fn label(&self) -> String {
        match self.norm {
            Norm::L2 => format!("l2 p={:.4}", self.radius),
            Norm::Linf => format!("linf {}", self.radius),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn v(x: &Tensor) -> Vec<f32> {
        Vec::<f32>::try_from(x.flatten(0, -1)).unwrap()
    }

    #[test]
    fn projection_and_steps_per_norm() {
        let d = Tensor::from_slice(&[3.0f32, -4.0, 0.1, 0.2]).view([2, 2]);
        let l2 = Threat::ball(Norm::L2, 2.5);
        // Sample 0 (norm 5) is scaled onto the ball, sample 1 (norm 0.22) stays.
        assert_eq!(v(&l2.project(&d)), vec![1.5, -2.0, 0.1, 0.2]);
        let linf = Threat::new(Norm::Linf, 0.15).unwrap();
        assert_eq!(v(&linf.project(&d)), vec![0.15, -0.15, 0.1, 0.15]);
        // L2 steepest step: −α g/‖g‖ per sample; L∞: −α sign(g).
        let s = v(&l2.steepest_step(&d, 1.0));
        assert!(
            (s[0] + 0.6).abs() < 1e-6 && (s[1] - 0.8).abs() < 1e-6,
            "{s:?}"
        );
        assert_eq!(v(&linf.steepest_step(&d, 0.5)), vec![-0.5, 0.5, -0.5, -0.5]);
        // FGSM spends the ball: ‖δ‖₂ = p with a zero gradient entry left alone; ‖δ‖∞ = ε∞.
        let g = Tensor::from_slice(&[1.0f32, 0.0, -2.0, 5.0]).view([1, 4]);
        let f = l2.fgsm_delta(&g);
        assert!((f.norm().double_value(&[]) - 2.5).abs() < 1e-6);
        assert_eq!(v(&f)[1], 0.0);
        assert_eq!(v(&linf.fgsm_delta(&g)), vec![-0.15, 0.0, 0.15, -0.15]);
    }

    #[test]
    fn budgets_are_validated_per_norm() {
        assert!((Threat::new(Norm::L2, 1e-4).unwrap().radius - 2.8224).abs() < 1e-12);
        assert!(Threat::new(Norm::L2, -1.0).is_err());
        assert!(Threat::new(Norm::Linf, 1.5).is_err());
        assert!(Threat::new(Norm::Linf, f64::NAN).is_err());
        assert_eq!(Threat::new(Norm::Linf, 0.004).unwrap().radius, 0.004);
    }
}
