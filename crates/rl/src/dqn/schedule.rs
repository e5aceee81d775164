//! Exploration schedules: piecewise-linear ε over emulator frames (paper §5.2.1, §5.2.2).

use serde::{Deserialize, Serialize};

/// `linear_schedule`: ε interpolated linearly between `(frame, ε)` points, constant after the
/// last one (baselines' `PiecewiseSchedule` with its `outside_value` = the last ε).
pub fn linear_schedule(points: &[(f64, f64)], frame: f64) -> f64 {
    let Some(&(_, last)) = points.last() else {
        return 0.0;
    };
    if frame <= points[0].0 {
        return points[0].1;
    }
    for w in points.windows(2) {
        let ((x0, y0), (x1, y1)) = (w[0], w[1]);
        if frame < x1 {
            let t = (frame - x0) / (x1 - x0);
            return y0 + t * (y1 - y0);
        }
    }
    last
}

/// The paper's presets, or your own points.
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SchedulePreset {
    /// OR victims: 1.0 → 0.1 over 8 M frames, then 0.1.
    Or,
    /// OAI victims: 1.0 → 0.1 over 4 M frames, → 0.01 over 36 M more.
    Oai,
    /// The ATN (§5.2.2): 1.0 → 0.1 over 40 M frames.
    Atn,
    /// `points` as given.
    Custom,
}

/// Exploration settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Exploration {
    /// Which schedule.
    pub preset: SchedulePreset,
    /// Multiplies every frame position of the schedule (CPU-sized runs use < 1).
    pub scale: f64,
    /// `[[frame, epsilon], …]` for `preset = "custom"`.
    pub points: Vec<(f64, f64)>,
}

impl Default for Exploration {
    fn default() -> Self {
        Exploration {
            preset: SchedulePreset::Or,
            scale: 1.0,
            points: vec![],
        }
    }
}

impl Exploration {
    /// The schedule's points in emulator frames, scaled.
    pub fn resolved_points(&self) -> Vec<(f64, f64)> {
        let base = match self.preset {
            SchedulePreset::Or => vec![(0.0, 1.0), (8e6, 0.1)],
            SchedulePreset::Oai => vec![(0.0, 1.0), (4e6, 0.1), (40e6, 0.01)],
            SchedulePreset::Atn => vec![(0.0, 1.0), (40e6, 0.1)],
            SchedulePreset::Custom => self.points.clone(),
        };
        base.into_iter().map(|(f, e)| (f * self.scale, e)).collect()
    }

    pub fn validate(&self) -> Result<(), ScheduleError> {
        let p = self.resolved_points();
        if p.is_empty() {
            return Err(ScheduleError::NoPoints);
        }
        if self.scale.is_nan() || self.scale <= 0.0 {
            return Err(ScheduleError::Scale(self.scale));
        }
        if p.windows(2).any(|w| w[1].0 <= w[0].0) {
            return Err(ScheduleError::Decreasing);
        }
        if let Some(&(_, e)) = p.iter().find(|&&(_, e)| !(0.0..=1.0).contains(&e)) {
            return Err(ScheduleError::Epsilon(e));
        }
        Ok(())
    }

    /// ε at an emulator frame.
    pub fn epsilon(&self, frame: f64) -> f64 {
        linear_schedule(&self.resolved_points(), frame)
    }
}

/// An exploration schedule ([`Exploration`]) that is not a schedule.
#[derive(Debug, PartialEq, thiserror::Error)]
pub enum ScheduleError {
    #[error("exploration.points is empty: give [[frame, epsilon], ...] for preset custom")]
    NoPoints,
    #[error("exploration.scale must be > 0, got {0}")]
    Scale(f64),
    #[error("exploration.points must have increasing frames")]
    Decreasing,
    #[error("exploration epsilons must lie in [0, 1], got {0}")]
    Epsilon(f64),
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_match_the_paper() {
        let or = Exploration {
            preset: SchedulePreset::Or,
            ..Default::default()
        };
        assert_eq!(or.epsilon(0.0), 1.0);
        assert!((or.epsilon(4e6) - 0.55).abs() < 1e-12);
        assert!((or.epsilon(8e6) - 0.1).abs() < 1e-12);
        assert!((or.epsilon(80e6) - 0.1).abs() < 1e-12);
        let oai = Exploration {
            preset: SchedulePreset::Oai,
            ..Default::default()
        };
        assert!((oai.epsilon(4e6) - 0.1).abs() < 1e-12);
        assert!((oai.epsilon(22e6) - 0.055).abs() < 1e-12);
        assert!((oai.epsilon(100e6) - 0.01).abs() < 1e-12);
        let scaled = Exploration {
            preset: SchedulePreset::Or,
            scale: 0.1,
            points: vec![],
        };
        assert!((scaled.epsilon(0.8e6) - 0.1).abs() < 1e-12);
    }

    #[test]
    fn custom_needs_increasing_points() {
        let bad = Exploration {
            preset: SchedulePreset::Custom,
            scale: 1.0,
            points: vec![(5.0, 1.0), (1.0, 0.1)],
        };
        assert_eq!(bad.validate(), Err(ScheduleError::Decreasing));
        let empty = Exploration {
            preset: SchedulePreset::Custom,
            ..Default::default()
        };
        assert_eq!(empty.validate(), Err(ScheduleError::NoPoints));
    }
}
