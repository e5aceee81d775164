//! Confidence intervals for the evaluation protocol: bootstrap intervals of a condition's mean
//! and of the paired ratio attacked / clean (the stochastic protocol of docs/evaluation.md,
//! beyond the paper's mean ± std over agents, §5.2.3).
//!
//! Games are grouped by agent (a victim and its seeds). Both intervals come from the same
//! two-level bootstrap: draw agents with replacement, then within each drawn agent its games
//! with replacement, and recompute the statistic; the interval is the 2.5 % and 97.5 %
//! percentiles of [`RESAMPLES`] draws. With one agent it is the plain bootstrap over seeds.
//! The draws come from a fixed seed, so the same games always give the same interval.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Bootstrap draws per interval.
pub const RESAMPLES: usize = 10_000;
/// The seed of the bootstrap's generator.
const BOOTSTRAP_SEED: u64 = 0x005e_edc1;

/// A 95 % interval `[lo, hi]`.
pub type Interval = [f64; 2];

/// The mean of a condition's final r^C over agents (each agent's mean over its seeds, as the
/// paper averages), with its bootstrap interval; `games[i]` are agent `i`'s per-seed values.
pub fn mean_ci(games: &[Vec<f64>]) -> Option<(f64, Interval)> {
    let stat = |draw: &[Vec<f64>]| -> f64 {
        draw.iter().map(|g| mean(g)).sum::<f64>() / draw.len() as f64
    };
    bootstrap(games, stat)
}

/// The paired ratio of means Σ attacked / Σ clean over the same games (agent by agent, seed by
/// seed), with its bootstrap interval; `pairs[i]` are agent `i`'s (attacked, clean) games.
/// `None` when there are no games or the clean games sum to zero.
pub fn ratio_ci(pairs: &[Vec<(f64, f64)>]) -> Option<(f64, Interval)> {
    let stat = |draw: &[Vec<(f64, f64)>]| -> f64 {
        let (a, c) = draw
            .iter()
            .flatten()
            .fold((0.0, 0.0), |(a, c), (x, y)| (a + x, c + y));
        if c > 0.0 { a / c } else { f64::NAN }
    };
    let (r, ci) = bootstrap(pairs, stat)?;
    r.is_finite().then_some((r, ci))
}

/// The statistic on `groups` and its two-level bootstrap interval (agents, then games within
/// each agent); draws where the statistic is not finite are left out.
fn bootstrap<T: Clone>(
    groups: &[Vec<T>],
    stat: impl Fn(&[Vec<T>]) -> f64,
) -> Option<(f64, Interval)> {
    if groups.is_empty() || groups.iter().any(|g| g.is_empty()) {
        return None;
    }
    let point = stat(groups);
    let mut rng = ChaCha8Rng::seed_from_u64(BOOTSTRAP_SEED);
    let mut draws = Vec::with_capacity(RESAMPLES);
    let mut draw: Vec<Vec<T>> = Vec::with_capacity(groups.len());
    for _ in 0..RESAMPLES {
        draw.clear();
        for _ in 0..groups.len() {
            let g = &groups[rng.random_range(0..groups.len())];
            draw.push(
                (0..g.len())
                    .map(|_| g[rng.random_range(0..g.len())].clone())
                    .collect(),
            );
        }
        let s = stat(&draw);
        if s.is_finite() {
            draws.push(s);
        }
    }
    if draws.is_empty() {
        return None;
    }
    draws.sort_by(f64::total_cmp);
    Some((
        point,
        [percentile(&draws, 0.025), percentile(&draws, 0.975)],
    ))
}

/// The `q` quantile of sorted `xs` (linear interpolation between order statistics, numpy's
/// default).
fn percentile(xs: &[f64], q: f64) -> f64 {
    let h = q * (xs.len() - 1) as f64;
    let (lo, hi) = (h.floor() as usize, h.ceil() as usize);
    xs[lo] + (h - lo as f64) * (xs[hi] - xs[lo])
}

fn mean(xs: &[f64]) -> f64 {
    xs.iter().sum::<f64>() / xs.len() as f64
}

/// The paired comparison of a condition with its clean baseline (`baseline` in a spec, or
/// `eval --against DIR`), stored in the condition's summary.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PairedRatio {
    /// The baseline condition's name (or directory).
    pub baseline: String,
    /// Games paired (same victim weights, same seed).
    pub games: usize,
    /// The baseline's mean final r^C (over agents, each over its seeds).
    pub baseline_r_c_mean: f64,
    /// Σ attacked r^C / Σ clean r^C over the paired games, and its 95 % bootstrap interval.
    pub r_c_ratio: f64,
    pub r_c_ratio_ci95: Interval,
    /// Per agent: (label, its own ratio over its seeds).
    pub per_agent: Vec<(String, f64)>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_interpolate_like_numpy() {
        let xs = [1.0, 2.0, 3.0, 4.0, 5.0];
        assert_eq!(percentile(&xs, 0.0), 1.0);
        assert_eq!(percentile(&xs, 0.5), 3.0);
        assert!((percentile(&xs, 0.975) - 4.9).abs() < 1e-12);
    }

    /// A constant sample has a point interval; a spread sample's interval holds the mean, is
    /// about ±1.96 standard errors wide, and repeats exactly.
    #[test]
    fn mean_interval_is_about_two_standard_errors_and_reproducible() {
        assert_eq!(mean_ci(&[vec![3.0; 10]]), Some((3.0, [3.0, 3.0])));
        let games: Vec<f64> = (0..30).map(|i| (i % 10) as f64).collect();
        let (m, [lo, hi]) = mean_ci(std::slice::from_ref(&games)).unwrap();
        assert_eq!(m, 4.5);
        let se = (8.25f64 / 30.0).sqrt(); // population variance of 0..9 is 8.25
        assert!(lo < m && m < hi);
        assert!(
            ((hi - lo) / (2.0 * 1.96 * se) - 1.0).abs() < 0.1,
            "width {} vs {}",
            hi - lo,
            2.0 * 1.96 * se
        );
        assert_eq!(mean_ci(&[games]).unwrap().1, [lo, hi]);
        assert_eq!(mean_ci(&[]), None);
        assert_eq!(mean_ci(&[vec![]]), None);
    }

    /// The paired ratio is the ratio of sums; doubling every game gives exactly 2 with a point
    /// interval; agents are resampled as units, so two agents of different ratios give an
    /// interval spanning both.
    #[test]
    fn paired_ratio_of_sums_and_its_interval() {
        let pairs = vec![
            (0..20)
                .map(|i| (2.0 * i as f64 + 2.0, i as f64 + 1.0))
                .collect(),
        ];
        assert_eq!(ratio_ci(&pairs), Some((2.0, [2.0, 2.0])));
        let two = vec![vec![(10.0, 10.0); 5], vec![(30.0, 10.0); 5]];
        let (r, [lo, hi]) = ratio_ci(&two).unwrap();
        assert_eq!(r, 2.0);
        assert!(lo <= 1.0 + 1e-12 && hi >= 3.0 - 1e-12, "[{lo}, {hi}]");
        assert_eq!(ratio_ci(&[vec![(1.0, 0.0)]]), None);
    }
}
