//! The paper's figures from evaluation results, as PNG and SVG:
//! Fig. 3a/3b (accumulated r^O / r^C over frames with ±1 std bands), Fig. 4 (FGSM vs ATN per
//! victim family, averaged and per agent) and Fig. 5 (final-frame r^C against ε).

use std::path::Path;

use anyhow::{Context, Result};
use plotters::prelude::*;

use seqattack_eval::eval::LoadedCondition;
use seqattack_eval::eval::aggregate::mean_std;

/// A paper-style qualitative palette (colour-blind safe, Okabe–Ito).
pub const PALETTE: [RGBColor; 8] = [
    RGBColor(0, 114, 178),
    RGBColor(213, 94, 0),
    RGBColor(0, 158, 115),
    RGBColor(204, 121, 167),
    RGBColor(230, 159, 0),
    RGBColor(86, 180, 233),
    RGBColor(120, 120, 120),
    RGBColor(240, 228, 66),
];

/// Which accumulated reward to plot.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Which {
    Original,
    Centre,
    /// The protocol's adversarial reward r^A (when it measures one).
    Adversarial,
}

impl Which {
    fn label(self) -> &'static str {
        match self {
            Which::Original => "accumulated r^O",
            Which::Centre => "accumulated r^C",
            Which::Adversarial => "accumulated r^A",
        }
    }

    /// The reward's symbol: r^O, r^C, r^A.
    pub fn symbol(self) -> &'static str {
        match self {
            Which::Original => "r^O",
            Which::Centre => "r^C",
            Which::Adversarial => "r^A",
        }
    }

    /// Its column stem in CSV files: r_o, r_c, r_a.
    pub fn column(self) -> &'static str {
        match self {
            Which::Original => "r_o",
            Which::Centre => "r_c",
            Which::Adversarial => "r_a",
        }
    }

    /// The accumulated reward along a seed-averaged curve.
    pub fn of(self, c: &seqattack_eval::eval::aggregate::Curve) -> &[f64] {
        match self {
            Which::Original => &c.r_o,
            Which::Centre => &c.r_c,
            Which::Adversarial => &c.r_a,
        }
    }
}

/// A line with an optional ±std band.
pub struct BandSeries {
    pub label: String,
    pub x: Vec<f64>,
    pub mean: Vec<f64>,
    pub std: Option<Vec<f64>>,
    pub color: RGBColor,
    pub thin: bool,
}

/// A chart of band series; `x_ticks` names categorical x positions (Fig. 5).
pub struct BandChart {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<BandSeries>,
    pub x_ticks: Option<Vec<String>>,
}

fn err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow::anyhow!("{e:?}")
}

fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, plotters::coord::Shift>,
    c: &BandChart,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(err)?;
    let mut xs = c.series.iter().flat_map(|s| s.x.iter().copied());
    let first = xs.next().context("nothing to plot")?;
    let (x0, x1) = xs.fold((first, first), |(a, b), x| (a.min(x), b.max(x)));
    let (mut y0, mut y1) = (0f64, 1f64);
    for s in &c.series {
        for (i, m) in s.mean.iter().enumerate() {
            let d = s.std.as_ref().map_or(0.0, |v| v[i]);
            y0 = y0.min(m - d);
            y1 = y1.max(m + d);
        }
    }
    let pad = (y1 - y0) * 0.06;
    let (x0, x1) = if c.x_ticks.is_some() {
        (x0 - 0.3, x1 + 0.3)
    } else {
        (x0, x1.max(x0 + 1.0))
    };
    let mut chart = ChartBuilder::on(&root)
        .caption(&c.title, ("sans-serif", 20))
        .margin(14)
        .x_label_area_size(44)
        .y_label_area_size(58)
        .build_cartesian_2d(x0..x1, (y0 - pad)..(y1 + pad))
        .map_err(err)?;
    let ticks = c.x_ticks.clone();
    let fmt = move |x: &f64| match &ticks {
        Some(t) => {
            let i = x.round();
            if (x - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < t.len() {
                t[i as usize].clone()
            } else {
                String::new()
            }
        }
        None => super::plot::si_label(*x),
    };
    let n_ticks = c.x_ticks.as_ref().map_or(8, |t| t.len() * 4 + 1);
    chart
        .configure_mesh()
        .x_desc(&c.x_label)
        .y_desc(&c.y_label)
        .x_labels(n_ticks)
        .x_label_formatter(&fmt)
        .light_line_style(WHITE.mix(0.0))
        .bold_line_style(BLACK.mix(0.08))
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(err)?;
    for s in &c.series {
        if let Some(std) = &s.std {
            let mut poly: Vec<(f64, f64)> =
                s.x.iter()
                    .zip(&s.mean)
                    .zip(std)
                    .map(|((x, m), d)| (*x, m + d))
                    .collect();
            poly.extend(
                s.x.iter()
                    .zip(&s.mean)
                    .zip(std)
                    .rev()
                    .map(|((x, m), d)| (*x, m - d)),
            );
            chart
                .draw_series(std::iter::once(Polygon::new(
                    poly,
                    s.color.mix(0.18).filled(),
                )))
                .map_err(err)?;
        }
    }
    for s in &c.series {
        let color = s.color;
        let width = if s.thin { 1 } else { 2 };
        let pts: Vec<(f64, f64)> = s.x.iter().copied().zip(s.mean.iter().copied()).collect();
        let drawn = chart
            .draw_series(LineSeries::new(pts.clone(), color.stroke_width(width)))
            .map_err(err)?;
        if !s.label.is_empty() {
            drawn.label(&s.label).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
        }
        if c.x_ticks.is_some() {
            chart
                .draw_series(pts.iter().map(|&p| Circle::new(p, 4, color.filled())))
                .map_err(err)?;
        }
    }
    if c.series.iter().any(|s| !s.label.is_empty()) {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.9))
            .border_style(BLACK.mix(0.3))
            .label_font(("sans-serif", 14))
            .position(legend_corner(c, (x0, x1), (y0 - pad, y1 + pad)))
            .draw()
            .map_err(err)?;
    }
    root.present().map_err(err)?;
    Ok(())
}

/// The corner of the plot where the legend hides the fewest points of the lines (each line
/// sampled 20 times per segment), upper left on a tie. The legend's box is taken as 45 % of
/// the plot's width and 5 % of its height per label, plus 4 %.
fn legend_corner(c: &BandChart, x: (f64, f64), y: (f64, f64)) -> SeriesLabelPosition {
    let labels = c.series.iter().filter(|s| !s.label.is_empty()).count() as f64;
    let (w, h) = (0.45, (0.04 + 0.05 * labels).min(1.0));
    let points: Vec<(f64, f64)> = c
        .series
        .iter()
        .flat_map(|s| {
            let pts: Vec<(f64, f64)> = s.x.iter().copied().zip(s.mean.iter().copied()).collect();
            let segments: Vec<(f64, f64)> = pts
                .windows(2)
                .flat_map(|p| {
                    (0..20).map(move |k| {
                        let t = k as f64 / 20.0;
                        (
                            p[0].0 + t * (p[1].0 - p[0].0),
                            p[0].1 + t * (p[1].1 - p[0].1),
                        )
                    })
                })
                .collect();
            segments.into_iter().chain(pts.last().copied())
        })
        .map(|(px, py)| ((px - x.0) / (x.1 - x.0), (py - y.0) / (y.1 - y.0)))
        .collect();
    let hidden = |left: bool, upper: bool| {
        points
            .iter()
            .filter(|(u, v)| {
                let in_x = if left { *u <= w } else { *u >= 1.0 - w };
                let in_y = if upper { *v >= 1.0 - h } else { *v <= h };
                in_x && in_y
            })
            .count()
    };
    [
        (SeriesLabelPosition::UpperLeft, true, true),
        (SeriesLabelPosition::UpperRight, false, true),
        (SeriesLabelPosition::LowerLeft, true, false),
        (SeriesLabelPosition::LowerRight, false, false),
    ]
    .into_iter()
    .min_by_key(|(_, left, upper)| hidden(*left, *upper))
    .map_or(SeriesLabelPosition::UpperLeft, |(p, ..)| p)
}

/// Figure size in pixels.
pub const SIZE: (u32, u32) = (760, 520);

/// Write `stem.png` and `stem.svg`.
pub fn save(c: &BandChart, stem: &Path) -> Result<()> {
    super::plot::write_both(stem, SIZE, |a| draw(a, c), |a| draw(a, c))
}

fn legend(l: &LoadedCondition) -> String {
    format!("{} (n={})", l.result.condition.name, l.curves.band.n_agents)
}

/// Mean ± std across agents of one condition.
fn band_series(l: &LoadedCondition, which: Which, color: RGBColor) -> BandSeries {
    let b = &l.curves.band;
    let (mean, std) = match which {
        Which::Original => (b.r_o_mean.clone(), b.r_o_std.clone()),
        Which::Centre => (b.r_c_mean.clone(), b.r_c_std.clone()),
        Which::Adversarial => (b.r_a_mean.clone(), b.r_a_std.clone()),
    };
    BandSeries {
        label: legend(l),
        x: b.frame.iter().map(|&f| f as f64).collect(),
        mean,
        std: Some(std),
        color,
        thin: false,
    }
}

/// Fig. 3a / 3b: accumulated reward over frames, one band per condition.
pub fn accumulated(
    conds: &[&LoadedCondition],
    which: Which,
    title: &str,
    stem: &Path,
) -> Result<()> {
    let series = conds
        .iter()
        .enumerate()
        .map(|(i, l)| band_series(l, which, PALETTE[i % PALETTE.len()]))
        .collect();
    over_frames(title, which, series, stem)
}

/// Save `series` of `which` against emulator frames.
fn over_frames(title: &str, which: Which, series: Vec<BandSeries>, stem: &Path) -> Result<()> {
    save(
        &BandChart {
            title: title.into(),
            x_label: "emulator frame".into(),
            y_label: which.label().into(),
            series,
            x_ticks: None,
        },
        stem,
    )
}

/// Fig. 4b: every agent's seed-averaged curve of `which`, coloured by condition.
pub fn all_agents(
    conds: &[&LoadedCondition],
    which: Which,
    title: &str,
    stem: &Path,
) -> Result<()> {
    let mut series = Vec::new();
    for (i, l) in conds.iter().enumerate() {
        for (j, (_, c)) in l.curves.agents.iter().enumerate() {
            series.push(BandSeries {
                label: if j == 0 { legend(l) } else { String::new() },
                x: c.frame.iter().map(|&f| f as f64).collect(),
                mean: which.of(c).to_vec(),
                std: None,
                color: PALETTE[i % PALETTE.len()],
                thin: true,
            });
        }
    }
    over_frames(title, which, series, stem)
}

/// One point of Fig. 5: the budget and the agents' final-frame reward (r^C, or the study's
/// r^A in Fig. 5b), mean ± std over agents.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct SweepPoint {
    pub epsilon: f64,
    pub n_agents: usize,
    pub mean: f64,
    pub std: f64,
}

/// Group conditions by ε (unattacked = 0) and take mean ± std of the agents' final `which`.
pub fn sweep_points(conds: &[&LoadedCondition], which: Which) -> Vec<SweepPoint> {
    let mut by: Vec<(f64, Vec<f64>)> = Vec::new();
    for l in conds {
        let c = &l.result.condition;
        let eps = if c.attack == seqattack_eval::eval::AttackKind::None {
            0.0
        } else {
            c.epsilon
        };
        let finals = l
            .curves
            .agents
            .iter()
            .filter_map(|(_, a)| which.of(a).last().copied());
        match by.iter_mut().find(|(e, _)| *e == eps) {
            Some((_, v)) => v.extend(finals),
            None => by.push((eps, finals.collect())),
        }
    }
    by.sort_by(|a, b| a.0.total_cmp(&b.0));
    by.into_iter()
        .map(|(epsilon, v)| {
            let (m, s) = mean_std(&v);
            SweepPoint {
                epsilon,
                n_agents: v.len(),
                mean: m,
                std: s,
            }
        })
        .collect()
}

/// Fig. 5: final-frame `which` against ε, one line per victim family (categorical axis, as
/// the budgets span decades and include 0), ±1 std band.
pub fn sweep(
    families: &[(String, Vec<SweepPoint>)],
    which: Which,
    final_frame: u64,
    stem: &Path,
) -> Result<()> {
    let mut all: Vec<f64> = families
        .iter()
        .flat_map(|(_, p)| p.iter().map(|q| q.epsilon))
        .collect();
    all.sort_by(f64::total_cmp);
    all.dedup();
    let ticks = all
        .iter()
        .map(|&e| {
            if e == 0.0 {
                "0".into()
            } else {
                format!("{e:.0e}")
            }
        })
        .collect();
    let pos = |e: f64| all.iter().position(|&x| x == e).unwrap_or(0) as f64;
    let series = families
        .iter()
        .enumerate()
        .map(|(i, (fam, points))| BandSeries {
            label: match fam.split_once('|') {
                Some((fam, attack)) => format!("{fam} victims under {attack}"),
                None => format!("{fam} victims under ATN attack"),
            },
            x: points.iter().map(|p| pos(p.epsilon)).collect(),
            mean: points.iter().map(|p| p.mean).collect(),
            std: Some(points.iter().map(|p| p.std).collect()),
            color: PALETTE[i % PALETTE.len()],
            thin: false,
        })
        .collect();
    save(
        &BandChart {
            title: format!(
                "Final-frame {} (frame {final_frame}) vs budget",
                which.symbol()
            ),
            x_label: "L2 budget epsilon".into(),
            y_label: format!("final {}", which.label()),
            series,
            x_ticks: Some(ticks),
        },
        stem,
    )
}

/// `sweep.csv` (r^C) or `sweep-r_a.csv` (the study's r^A).
pub fn sweep_csv(families: &[(String, Vec<SweepPoint>)], which: Which) -> String {
    let r = which.column();
    // An `attack` column only when some line is not the ATN's (older sweeps read back alike).
    let with_attack = families.iter().any(|(f, _)| f.contains('|'));
    let mut s = match with_attack {
        true => format!("family,attack,epsilon,n_agents,{r}_mean,{r}_std\n"),
        false => format!("family,epsilon,n_agents,{r}_mean,{r}_std\n"),
    };
    for (f, points) in families {
        let (fam, attack) = f.split_once('|').unwrap_or((f, "ATN"));
        let key = match with_attack {
            true => format!("{fam},{attack}"),
            false => fam.to_string(),
        };
        for p in points {
            s.push_str(&format!(
                "{key},{},{},{},{}\n",
                p.epsilon, p.n_agents, p.mean, p.std
            ));
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_r_a_figure_plots_the_adversarial_band() {
        // Figs. 3c, 4b and 5 of r^A read the agents' r^A curves, not r^C.
        let curve = seqattack_eval::eval::aggregate::Curve {
            frame: vec![100, 200, 300],
            r_o: vec![0.0, -1.0, -1.0],
            r_c: vec![0.0, 1.0, 1.0],
            r_a: vec![0.0, 2.0, 5.0],
        };
        let l = crate::testing::loaded_condition("OR", "victim", 0.0, vec![("OR1".into(), curve)]);
        assert_eq!(l.curves.band.r_a_mean, vec![0.0, 2.0, 5.0]);
        let s = band_series(&l, Which::Adversarial, PALETTE[0]);
        assert_eq!(s.mean, vec![0.0, 2.0, 5.0]);
        assert_eq!(Which::Adversarial.label(), "accumulated r^A");
        let d = std::env::temp_dir().join(format!("seqattack-fig3c-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        accumulated(&[&l], Which::Adversarial, "r^A", &d.join("fig3c")).unwrap();
        assert!(d.join("fig3c.png").is_file() && d.join("fig3c.svg").is_file());
        let a = sweep_points(&[&l], Which::Adversarial);
        assert_eq!((a[0].epsilon, a[0].mean, a[0].n_agents), (0.0, 5.0, 1));
        assert_eq!(sweep_points(&[&l], Which::Centre)[0].mean, 1.0);
        let csv = sweep_csv(&[("OR".into(), a.clone())], Which::Adversarial);
        assert_eq!(
            csv,
            "family,epsilon,n_agents,r_a_mean,r_a_std\nOR,0,1,5,0\n"
        );
        sweep(
            &[("OR".into(), a)],
            Which::Adversarial,
            300,
            &d.join("fig5b"),
        )
        .unwrap();
        all_agents(&[&l], Which::Adversarial, "r^A", &d.join("fig4b")).unwrap();
        assert!(d.join("fig5b.png").is_file() && d.join("fig4b.svg").is_file());
        std::fs::remove_dir_all(d).ok();
    }

    #[test]
    fn the_legend_goes_where_it_hides_the_fewest_points() {
        let line = |label: &str, x: Vec<f64>, mean: Vec<f64>| BandSeries {
            label: label.into(),
            x,
            mean,
            std: None,
            color: PALETTE[0],
            thin: false,
        };
        let chart = |series| BandChart {
            title: String::new(),
            x_label: String::new(),
            y_label: String::new(),
            series,
            x_ticks: None,
        };
        // A line rising from the lower left to the upper left, then flat along the top:
        // only the lower right is free.
        let c = chart(vec![
            line("a", vec![0.0, 1.0, 10.0], vec![0.0, 100.0, 100.0]),
            line("b", vec![0.0, 10.0], vec![100.0, 100.0]),
        ]);
        let pos = legend_corner(&c, (0.0, 10.0), (0.0, 100.0));
        assert!(matches!(pos, SeriesLabelPosition::LowerRight), "{pos:?}");
        // Everything low: the upper left (the tie's default) is free.
        let c = chart(vec![line("a", vec![0.0, 10.0], vec![0.0, 5.0])]);
        let pos = legend_corner(&c, (0.0, 10.0), (0.0, 100.0));
        assert!(matches!(pos, SeriesLabelPosition::UpperLeft), "{pos:?}");
    }
}
