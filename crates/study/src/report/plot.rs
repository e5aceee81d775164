//! Line plots with an optional moving average, written as PNG and SVG (plotters).

use std::path::Path;

use anyhow::{Context, Result};
use plotters::prelude::*;

/// One curve: points and a legend label.
#[derive(Clone)]
pub struct Series {
    pub label: String,
    pub points: Vec<(f64, f64)>,
    pub color: RGBColor,
    /// Draw as faint dots instead of a line.
    pub dots: bool,
}

/// A simple x/y chart.
pub struct Chart {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
}

/// An axis label: 250000 → "250k", 1500 → "1.5k", 2500000 → "2.5M", 12 → "12".
pub fn si_label(x: f64) -> String {
    let (v, unit) = if x.abs() >= 1e6 {
        (x / 1e6, "M")
    } else if x.abs() >= 1e3 {
        (x / 1e3, "k")
    } else {
        (x, "")
    };
    if (v - v.round()).abs() < 1e-9 {
        format!("{}{unit}", v.round())
    } else {
        format!("{v:.1}{unit}")
    }
}

/// Mean of the last `w` values at each point (fewer at the start).
pub fn moving_average(points: &[(f64, f64)], w: usize) -> Vec<(f64, f64)> {
    let mut out = Vec::with_capacity(points.len());
    let mut sum = 0.0;
    for (i, &(x, y)) in points.iter().enumerate() {
        sum += y;
        if i >= w {
            sum -= points[i - w].1;
        }
        out.push((x, sum / (i + 1).min(w) as f64));
    }
    out
}

fn draw<DB: DrawingBackend>(root: DrawingArea<DB, plotters::coord::Shift>, c: &Chart) -> Result<()>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let all: Vec<&(f64, f64)> = c.series.iter().flat_map(|s| s.points.iter()).collect();
    anyhow::ensure!(!all.is_empty(), "nothing to plot for '{}'", c.title);
    let (x0, x1) = all
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.0), b.max(p.0)));
    let (y0, y1) = all
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.1), b.max(p.1)));
    let pad = ((y1 - y0) * 0.05).max(0.5);
    let mut chart = ChartBuilder::on(&root)
        .caption(&c.title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(42)
        .y_label_area_size(56)
        .build_cartesian_2d(x0..x1.max(x0 + 1.0), (y0 - pad)..(y1 + pad))
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    chart
        .configure_mesh()
        .x_desc(&c.x_label)
        .y_desc(&c.y_label)
        .x_label_formatter(&|x| si_label(*x))
        .light_line_style(WHITE.mix(0.0))
        .label_style(("sans-serif", 15))
        .draw()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    for s in &c.series {
        let color = s.color;
        if s.dots {
            chart
                .draw_series(
                    s.points
                        .iter()
                        .map(|&p| Circle::new(p, 2, color.mix(0.35).filled())),
                )
                .map_err(|e| anyhow::anyhow!("{e:?}"))?
                .label(&s.label)
                .legend(move |(x, y)| Circle::new((x + 10, y), 3, color.mix(0.5).filled()));
        } else {
            chart
                .draw_series(LineSeries::new(
                    s.points.iter().copied(),
                    color.stroke_width(2),
                ))
                .map_err(|e| anyhow::anyhow!("{e:?}"))?
                .label(&s.label)
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                });
        }
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.3))
        .label_font(("sans-serif", 15))
        .position(SeriesLabelPosition::LowerRight)
        .draw()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    root.present().map_err(|e| anyhow::anyhow!("{e:?}"))?;
    Ok(())
}

/// Write `stem.png` and `stem.svg` with `png` and `svg` (the same drawing function on the two
/// backends), creating the directory.
pub fn write_both(
    stem: &Path,
    size: (u32, u32),
    png: impl Fn(DrawingArea<BitMapBackend, plotters::coord::Shift>) -> Result<()>,
    svg: impl Fn(DrawingArea<SVGBackend, plotters::coord::Shift>) -> Result<()>,
) -> Result<()> {
    if let Some(d) = stem.parent() {
        std::fs::create_dir_all(d).with_context(|| format!("cannot create {}", d.display()))?;
    }
    // Both drawn into temporaries first (the extension picks the format), then published.
    let (png_out, svg_out) = (
        seqattack_core::output::Staged::new(&stem.with_extension("png")),
        seqattack_core::output::Staged::new(&stem.with_extension("svg")),
    );
    png(BitMapBackend::new(png_out.tmp(), size).into_drawing_area())
        .with_context(|| format!("cannot draw {}", png_out.dest().display()))?;
    svg(SVGBackend::new(svg_out.tmp(), size).into_drawing_area())
        .with_context(|| format!("cannot draw {}", svg_out.dest().display()))?;
    for s in [png_out, svg_out] {
        let d = s.dest().display().to_string();
        s.commit().with_context(|| format!("cannot write {d}"))?;
    }
    Ok(())
}

/// Write `stem.png` and `stem.svg`. Points with a non-finite coordinate are left out (an
/// axis range over them would never finish drawing); their number is printed.
pub fn save(c: &Chart, stem: &Path, size: (u32, u32)) -> Result<()> {
    let mut c = Chart {
        title: c.title.clone(),
        x_label: c.x_label.clone(),
        y_label: c.y_label.clone(),
        series: c.series.clone(),
    };
    let mut dropped = 0;
    for s in &mut c.series {
        let n = s.points.len();
        s.points.retain(|(x, y)| x.is_finite() && y.is_finite());
        dropped += n - s.points.len();
    }
    if dropped > 0 {
        eprintln!(
            "note: {}: left out {dropped} point(s) with a non-finite value",
            stem.display()
        );
    }
    write_both(stem, size, |a| draw(a, &c), |a| draw(a, &c))
}

/// Largest magnitude of a step or return `plot-curve` draws (an axis over ±1.7e308 has no
/// finite tick spacing).
pub const MAX_PLOT_VALUE: f64 = 1e15;

/// The training curve of a run directory (`episodes.csv`): r^O and r^C per episode with
/// 20-episode moving means, against agent steps.
pub fn training_curve(run_dir: &Path, stem: &Path) -> Result<()> {
    let path = run_dir.join("episodes.csv");
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("cannot read {}", path.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines
        .next()
        .context("episodes.csv is empty")?
        .split(',')
        .collect();
    let col = |n: &str| {
        header
            .iter()
            .position(|h| *h == n)
            .with_context(|| format!("episodes.csv has no column {n}"))
    };
    let (cs, co, cc) = (col("step")?, col("return_o")?, col("return_c")?);
    let (mut ro, mut rc) = (Vec::new(), Vec::new());
    for (n, l) in lines.enumerate() {
        let f: Vec<&str> = l.split(',').collect();
        let num = |i: usize| f.get(i).and_then(|s| s.parse::<f64>().ok());
        if let (Some(s), Some(o), Some(c)) = (num(cs), num(co), num(cc)) {
            for (name, v) in [("step", s), ("return_o", o), ("return_c", c)] {
                // Non-finite values are skipped later (and said); huge finite ones refused.
                anyhow::ensure!(
                    !v.is_finite() || v.abs() <= MAX_PLOT_VALUE,
                    "{} line {}: {name} = {v} is outside ±{MAX_PLOT_VALUE:e}, not a value a training log holds; refusing to plot it",
                    path.display(),
                    n + 2
                );
            }
            ro.push((s, o));
            rc.push((s, c));
        }
    }
    let chart = Chart {
        title: format!(
            "DQN on Pong: {}",
            run_dir
                .file_name()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default()
        ),
        x_label: "agent steps".into(),
        y_label: "episode return".into(),
        series: vec![
            Series {
                label: "r^O per episode".into(),
                points: ro.clone(),
                color: RGBColor(31, 119, 180),
                dots: true,
            },
            Series {
                label: "r^O, mean of 20".into(),
                points: moving_average(&ro, 20),
                color: RGBColor(31, 119, 180),
                dots: false,
            },
            Series {
                label: "r^C per episode".into(),
                points: rc.clone(),
                color: RGBColor(214, 39, 40),
                dots: true,
            },
            Series {
                label: "r^C, mean of 20".into(),
                points: moving_average(&rc, 20),
                color: RGBColor(214, 39, 40),
                dots: false,
            },
        ],
    };
    save(&chart, stem, (900, 560))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn si_labels() {
        assert_eq!(si_label(250_000.0), "250k");
        assert_eq!(si_label(1_500.0), "1.5k");
        assert_eq!(si_label(2_500_000.0), "2.5M");
        assert_eq!(si_label(12.0), "12");
        assert_eq!(si_label(0.5), "0.5");
    }

    #[test]
    fn moving_average_of_a_ramp() {
        // window 2 over y = [0, 2, 4, 6]: [0, 1, 3, 5]
        let p: Vec<(f64, f64)> = (0..4).map(|i| (i as f64, 2.0 * i as f64)).collect();
        let m: Vec<f64> = moving_average(&p, 2).into_iter().map(|q| q.1).collect();
        assert_eq!(m, vec![0.0, 1.0, 3.0, 5.0]);
    }

    #[test]
    fn writes_a_decodable_png_and_an_svg() {
        let d = std::env::temp_dir().join(format!("plot-test-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        std::fs::write(
            d.join("episodes.csv"),
            "step,episode,return_o,return_c\n100,1,-21,0\n250,2,-19,1\n400,3,-20,2\n",
        )
        .unwrap();
        training_curve(&d, &d.join("curve")).unwrap();
        let dec = png::Decoder::new(std::io::BufReader::new(
            std::fs::File::open(d.join("curve.png")).unwrap(),
        ));
        let info = dec.read_info().unwrap();
        assert_eq!((info.info().width, info.info().height), (900, 560));
        assert!(
            std::fs::read_to_string(d.join("curve.svg"))
                .unwrap()
                .contains("<svg")
        );
        std::fs::remove_dir_all(d).ok();
    }
}
