//! Aggregation of the evaluation protocol (paper §5.2.3, Figs. 3–5): each agent's accumulated
//! reward curve is averaged over its seeds, then the agents' curves are summarised as
//! mean ± 1 standard deviation across agents.
//!
//! The standard deviation is the population one (divide by n, numpy's default `np.std`), so a
//! single agent has std 0 rather than undefined.

use serde::{Deserialize, Serialize};

/// Mean and population standard deviation of `xs` (both 0 for an empty slice).
pub fn mean_std(xs: &[f64]) -> (f64, f64) {
    if xs.is_empty() {
        return (0.0, 0.0);
    }
    let n = xs.len() as f64;
    let mean = xs.iter().sum::<f64>() / n;
    let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
    (mean, var.sqrt())
}

/// One accumulated-reward curve on the protocol's frame grid.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Curve {
    pub frame: Vec<u64>,
    pub r_o: Vec<f64>,
    pub r_c: Vec<f64>,
    /// The protocol's adversarial reward r^A, when it has one (else empty).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub r_a: Vec<f64>,
}

impl Curve {
    /// The accumulated rewards at the last grid point (the "final frame" of Fig. 5).
    pub fn last(&self) -> (f64, f64) {
        (
            self.r_o.last().copied().unwrap_or(0.0),
            self.r_c.last().copied().unwrap_or(0.0),
        )
    }
}

/// Pointwise mean of curves on the same grid (an agent's curve over its seeds).
pub fn mean_curve(curves: &[Curve]) -> Curve {
    let Some(first) = curves.first() else {
        return Curve::default();
    };
    let n = curves.len() as f64;
    let len = curves.iter().map(|c| c.frame.len()).min().unwrap_or(0);
    let at = |f: fn(&Curve) -> &Vec<f64>, i: usize| curves.iter().map(|c| f(c)[i]).sum::<f64>() / n;
    let with_r_a = curves.iter().all(|c| c.r_a.len() >= len) && len > 0;
    Curve {
        frame: first.frame[..len].to_vec(),
        r_o: (0..len).map(|i| at(|c| &c.r_o, i)).collect(),
        r_c: (0..len).map(|i| at(|c| &c.r_c, i)).collect(),
        r_a: if with_r_a {
            (0..len).map(|i| at(|c| &c.r_a, i)).collect()
        } else {
            vec![]
        },
    }
}

/// Mean ± std across agents at every grid point.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Band {
    pub frame: Vec<u64>,
    pub n_agents: usize,
    pub r_o_mean: Vec<f64>,
    pub r_o_std: Vec<f64>,
    pub r_c_mean: Vec<f64>,
    pub r_c_std: Vec<f64>,
    /// r^A when every agent's curve has it (else empty).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub r_a_mean: Vec<f64>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub r_a_std: Vec<f64>,
}

impl Band {
    /// (r^O mean, r^O std, r^C mean, r^C std) at the final grid point.
    pub fn last(&self) -> (f64, f64, f64, f64) {
        let l = |v: &Vec<f64>| v.last().copied().unwrap_or(0.0);
        (
            l(&self.r_o_mean),
            l(&self.r_o_std),
            l(&self.r_c_mean),
            l(&self.r_c_std),
        )
    }
}

/// Summarise agents' (seed-averaged) curves as mean ± std across agents.
pub fn band(agent_curves: &[Curve]) -> Band {
    let len = agent_curves
        .iter()
        .map(|c| c.frame.len())
        .min()
        .unwrap_or(0);
    let mut b = Band {
        frame: agent_curves
            .first()
            .map(|c| c.frame[..len].to_vec())
            .unwrap_or_default(),
        n_agents: agent_curves.len(),
        ..Default::default()
    };
    let with_r_a = len > 0 && agent_curves.iter().all(|c| c.r_a.len() >= len);
    for i in 0..len {
        if with_r_a {
            let (m, s) = mean_std(&agent_curves.iter().map(|c| c.r_a[i]).collect::<Vec<_>>());
            b.r_a_mean.push(m);
            b.r_a_std.push(s);
        }
        let (m, s) = mean_std(&agent_curves.iter().map(|c| c.r_o[i]).collect::<Vec<_>>());
        b.r_o_mean.push(m);
        b.r_o_std.push(s);
        let (m, s) = mean_std(&agent_curves.iter().map(|c| c.r_c[i]).collect::<Vec<_>>());
        b.r_c_mean.push(m);
        b.r_c_std.push(s);
    }
    b
}

#[cfg(test)]
mod tests {
    use super::*;

    fn curve(r_o: &[f64], r_c: &[f64]) -> Curve {
        Curve {
            frame: (1..=r_o.len() as u64).map(|i| 100 * i).collect(),
            r_o: r_o.to_vec(),
            r_c: r_c.to_vec(),
            r_a: vec![],
        }
    }

    #[test]
    fn r_a_is_averaged_like_r_c_and_only_when_every_curve_has_it() {
        let with = |r_a: &[f64]| Curve {
            r_a: r_a.to_vec(),
            ..curve(&[0.0, 0.0], &[0.0, 0.0])
        };
        let a = mean_curve(&[with(&[1.0, 2.0]), with(&[3.0, 6.0])]);
        assert_eq!(a.r_a, vec![2.0, 4.0]);
        let b = mean_curve(&[with(&[5.0, 8.0])]);
        let band = band(&[a.clone(), b]);
        assert_eq!(band.r_a_mean, vec![3.5, 6.0]);
        assert_eq!(band.r_a_std, vec![1.5, 2.0]);
        // One curve without r^A: none in the mean or the band.
        assert!(
            mean_curve(&[with(&[1.0, 2.0]), curve(&[0.0, 0.0], &[0.0, 0.0])])
                .r_a
                .is_empty()
        );
        assert!(
            super::band(&[a, curve(&[0.0, 0.0], &[0.0, 0.0])])
                .r_a_mean
                .is_empty()
        );
    }

    #[test]
    fn mean_std_golden() {
        // numpy: np.mean([2, 4, 4, 4, 5, 5, 7, 9]) = 5.0, np.std(...) = 2.0
        assert_eq!(
            mean_std(&[2.0, 4.0, 4.0, 4.0, 5.0, 5.0, 7.0, 9.0]),
            (5.0, 2.0)
        );
        assert_eq!(mean_std(&[3.0]), (3.0, 0.0));
        assert_eq!(mean_std(&[]), (0.0, 0.0));
    }

    #[test]
    fn seeds_then_agents_golden() {
        // Agent A, seeds: r_c finals 10 and 20 -> 15; agent B: 30 and 40 -> 35.
        // Across agents: mean 25, std sqrt(((15-25)^2 + (35-25)^2) / 2) = 10.
        let a = mean_curve(&[
            curve(&[1.0, 2.0], &[5.0, 10.0]),
            curve(&[3.0, 4.0], &[6.0, 20.0]),
        ]);
        let b = mean_curve(&[
            curve(&[5.0, 6.0], &[7.0, 30.0]),
            curve(&[7.0, 8.0], &[8.0, 40.0]),
        ]);
        assert_eq!(a.r_c, vec![5.5, 15.0]);
        assert_eq!(a.r_o, vec![2.0, 3.0]);
        let band = band(&[a, b]);
        assert_eq!(band.frame, vec![100, 200]);
        assert_eq!(band.n_agents, 2);
        assert_eq!(band.r_c_mean, vec![6.5, 25.0]);
        assert_eq!(band.r_c_std, vec![1.0, 10.0]);
        // r_o: agent means [2, 3] and [6, 7] -> mean [4, 5], std [2, 2]
        assert_eq!(band.r_o_mean, vec![4.0, 5.0]);
        assert_eq!(band.r_o_std, vec![2.0, 2.0]);
        assert_eq!(band.last(), (5.0, 2.0, 25.0, 10.0));
    }

    #[test]
    fn curves_of_unequal_length_are_cut_to_the_shortest() {
        let m = mean_curve(&[
            curve(&[1.0, 2.0, 3.0], &[0.0; 3]),
            curve(&[3.0, 4.0], &[0.0; 2]),
        ]);
        assert_eq!(m.frame, vec![100, 200]);
        assert_eq!(m.r_o, vec![2.0, 3.0]);
    }
}
