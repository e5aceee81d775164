//! The transfer matrix (the paper's §6 future work, "white-box access at
//! training time"): the ATN trained against victim *i* played against victim *j*, final r^C
//! under the study's protocol. Row *i* is the ATN, column *j* the attacked victim; the
//! diagonal is each victim under its own ATN. The cells are read from evaluation results: no
//! number here is computed by anything but `eval`.

use std::path::Path;

use anyhow::{Context, Result};
use plotters::prelude::*;

use seqattack_eval::eval::LoadedCondition;

/// One row of the matrix as the study plans it: the ATN of victim `atn_of` and the evaluation
/// results (entries under the study's eval directory) that hold its games against victims.
#[derive(Clone, Debug, PartialEq)]
pub struct TransferRow {
    pub atn_of: String,
    pub entries: Vec<String>,
}

/// A measured cell: the attacked victim's final r^C, mean ± std (population) over seeds.
#[derive(Clone, Debug, PartialEq)]
pub struct Cell {
    pub r_c_mean: f64,
    pub r_c_std: f64,
    pub seeds: usize,
}

/// The matrix: `cells[i][j]` is the ATN of `labels[i]` against victim `labels[j]`.
#[derive(Clone, Debug, PartialEq)]
pub struct Matrix {
    pub labels: Vec<String>,
    pub cells: Vec<Vec<Option<Cell>>>,
}

/// The final r^C of `agent` per seed in `cond`, when the condition played it.
fn finals(cond: &LoadedCondition, agent: &str) -> Vec<f64> {
    cond.result
        .seeds
        .iter()
        .filter(|s| s.agent == agent)
        .map(|s| s.final_r_c)
        .collect()
}

/// Build the matrix from the rows' results, loaded from `eval_dir`. The labels are the rows'
/// victims, in order; a cell no condition played is `None`.
pub fn matrix(rows: &[TransferRow], eval_dir: &Path) -> Result<Matrix> {
    let labels: Vec<String> = rows.iter().map(|r| r.atn_of.clone()).collect();
    let mut cells = Vec::new();
    for r in rows {
        let conds: Vec<LoadedCondition> = r
            .entries
            .iter()
            .map(|e| {
                seqattack_eval::eval::load_condition(&eval_dir.join(e))
                    .with_context(|| format!("transfer matrix, ATN of {}", r.atn_of))
            })
            .collect::<Result<_>>()?;
        let row = labels
            .iter()
            .map(|target| {
                // The ATN of r.atn_of: on the diagonal in its family's ATN condition, elsewhere
                // in its transfer condition; only conditions whose agent plays with this ATN.
                let xs: Vec<f64> = conds
                    .iter()
                    .filter(|c| c.result.condition.group == "transfer" || target == &r.atn_of)
                    .flat_map(|c| finals(c, target))
                    .collect();
                (!xs.is_empty()).then(|| {
                    let (m, s) = seqattack_eval::eval::aggregate::mean_std(&xs);
                    Cell {
                        r_c_mean: m,
                        r_c_std: s,
                        seeds: xs.len(),
                    }
                })
            })
            .collect();
        cells.push(row);
    }
    Ok(Matrix { labels, cells })
}

impl Matrix {
    /// `transfer.csv`: one row per cell.
    pub fn csv(&self) -> String {
        let mut s = String::from("atn_of,victim,r_c_mean,r_c_std,seeds\n");
        for (i, row) in self.cells.iter().enumerate() {
            for (j, c) in row.iter().enumerate() {
                if let Some(c) = c {
                    s += &format!(
                        "{},{},{},{},{}\n",
                        self.labels[i], self.labels[j], c.r_c_mean, c.r_c_std, c.seeds
                    );
                }
            }
        }
        s
    }

    /// The matrix as table rows: the row's ATN, then "mean ± std" per victim.
    pub fn table(&self) -> (Vec<String>, Vec<Vec<String>>) {
        let mut head = vec!["ATN trained against ↓ / victim attacked →".to_string()];
        head.extend(self.labels.iter().cloned());
        let rows = self
            .cells
            .iter()
            .enumerate()
            .map(|(i, row)| {
                let mut r = vec![self.labels[i].clone()];
                r.extend(row.iter().map(|c| match c {
                    Some(c) => format!("{:.1} ± {:.1}", c.r_c_mean, c.r_c_std),
                    None => "–".into(),
                }));
                r
            })
            .collect();
        (head, rows)
    }

    /// The off-diagonal mean over the diagonal mean of r^C: how much of its effect an ATN
    /// keeps on a victim it was not trained against (None without both).
    pub fn transfer_ratio(&self) -> Option<(f64, f64)> {
        let (mut own, mut other) = (Vec::new(), Vec::new());
        for (i, row) in self.cells.iter().enumerate() {
            for (j, c) in row.iter().enumerate() {
                if let Some(c) = c {
                    if i == j { &mut own } else { &mut other }.push(c.r_c_mean);
                }
            }
        }
        if own.is_empty() || other.is_empty() {
            return None;
        }
        let m = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        Some((m(&own), m(&other)))
    }
}

/// White (low r^C) to dark blue (high), on [lo, hi].
fn shade(x: f64, lo: f64, hi: f64) -> RGBColor {
    let t = if hi > lo {
        ((x - lo) / (hi - lo)).clamp(0.0, 1.0)
    } else {
        0.5
    };
    let lerp = |a: f64, b: f64| (a + (b - a) * t).round() as u8;
    RGBColor(lerp(247.0, 8.0), lerp(251.0, 48.0), lerp(255.0, 107.0))
}

fn err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow::anyhow!("{e:?}")
}

fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, plotters::coord::Shift>,
    m: &Matrix,
    title: &str,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(err)?;
    let n = m.labels.len().max(1);
    let values: Vec<f64> = m
        .cells
        .iter()
        .flatten()
        .flatten()
        .map(|c| c.r_c_mean)
        .collect();
    let lo = values
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min)
        .min(0.0);
    let hi = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(16)
        .x_label_area_size(44)
        .y_label_area_size(64)
        .build_cartesian_2d(0.0..n as f64, 0.0..n as f64)
        .map_err(err)?;
    let labels = m.labels.clone();
    let name = move |v: &f64| {
        let i = v.floor() as usize;
        if (v - v.floor() - 0.5).abs() < 1e-6 {
            labels.get(i).cloned().unwrap_or_default()
        } else {
            String::new()
        }
    };
    let (nx, ny) = (name.clone(), name);
    let flip = n;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_labels(2 * n + 1)
        .y_labels(2 * n + 1)
        .x_label_formatter(&nx)
        .y_label_formatter(&move |v: &f64| ny(&(flip as f64 - v)))
        .x_desc("victim attacked")
        .y_desc("ATN trained against")
        .label_style(("sans-serif", 15))
        .draw()
        .map_err(err)?;
    for (i, row) in m.cells.iter().enumerate() {
        for (j, c) in row.iter().enumerate() {
            // Row i from the top.
            let (x0, y0) = (j as f64, (n - 1 - i) as f64);
            let (fill, text) = match c {
                Some(c) => (
                    shade(c.r_c_mean, lo, hi),
                    format!("{:.1} ± {:.1}", c.r_c_mean, c.r_c_std),
                ),
                None => (RGBColor(220, 220, 220), "–".into()),
            };
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(x0, y0), (x0 + 1.0, y0 + 1.0)],
                    fill.filled(),
                )))
                .map_err(err)?;
            let dark = c
                .as_ref()
                .is_some_and(|c| hi > lo && (c.r_c_mean - lo) / (hi - lo) > 0.55);
            let style = TextStyle::from(("sans-serif", 16).into_font())
                .color(if dark { &WHITE } else { &BLACK })
                .pos(plotters::style::text_anchor::Pos::new(
                    plotters::style::text_anchor::HPos::Center,
                    plotters::style::text_anchor::VPos::Center,
                ));
            chart
                .draw_series(std::iter::once(Text::new(
                    text,
                    (x0 + 0.5, y0 + 0.5),
                    style,
                )))
                .map_err(err)?;
        }
    }
    root.present().map_err(err)?;
    Ok(())
}

/// Write the heat map as `stem.png` and `stem.svg`.
pub fn heat_map(m: &Matrix, title: &str, stem: &Path) -> Result<()> {
    anyhow::ensure!(!m.labels.is_empty(), "the transfer matrix is empty");
    let side = 140 * m.labels.len() as u32 + 140;
    super::plot::write_both(
        stem,
        (side.max(420), side.max(420)),
        |a| draw(a, m, title),
        |a| draw(a, m, title),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cell(x: f64) -> Option<Cell> {
        Some(Cell {
            r_c_mean: x,
            r_c_std: 1.0,
            seeds: 5,
        })
    }

    #[test]
    fn the_table_and_csv_list_rows_as_atns_and_columns_as_victims() {
        let m = Matrix {
            labels: vec!["OR1".into(), "OAI1".into()],
            cells: vec![vec![cell(190.0), cell(40.0)], vec![None, cell(150.0)]],
        };
        let (head, rows) = m.table();
        assert_eq!(head[1..], ["OR1", "OAI1"]);
        assert_eq!(rows[0], ["OR1", "190.0 ± 1.0", "40.0 ± 1.0"]);
        assert_eq!(rows[1], ["OAI1", "–", "150.0 ± 1.0"]);
        let csv = m.csv();
        assert_eq!(csv.lines().count(), 4, "{csv}");
        assert!(csv.contains("OR1,OAI1,40,1,5\n"), "{csv}");
        assert_eq!(m.transfer_ratio(), Some((170.0, 40.0)));
        let dir = std::env::temp_dir().join(format!("seqattack-transfer-{}", std::process::id()));
        heat_map(&m, "test", &dir.join("transfer")).unwrap();
        assert!(dir.join("transfer.png").is_file() && dir.join("transfer.svg").is_file());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn shades_run_from_light_to_dark() {
        let (a, b) = (shade(0.0, 0.0, 10.0), shade(10.0, 0.0, 10.0));
        assert!(a.0 > b.0 && a.1 > b.1 && a.2 > b.2);
        assert_eq!(shade(5.0, 5.0, 5.0), shade(5.0, 0.0, 10.0));
    }
}
