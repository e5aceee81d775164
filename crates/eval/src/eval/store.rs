//! The evaluation's files: `seed-curves.csv`, `aggregate.csv` and `condition.json` per
//! condition, `summary.csv` and `results.json` over a spec; written atomically, read back for
//! reports. CSV goes through the `csv` crate, so free-text labels survive commas and quotes;
//! numbers are written with Rust's shortest round-trip formatting (`12`, `0.5`).

use std::path::Path;

use super::{EvalError, Result};
use seqattack_core::output::FileError;

use super::aggregate::{Band, Curve, band, mean_curve};
use super::run::{ConditionCurves, ConditionResult};

/// One row of `seed-curves.csv`: accumulated rewards of one agent on one seed at a frame.
#[derive(Clone, Debug, PartialEq, serde::Deserialize)]
pub struct CurveRow {
    pub agent: String,
    pub seed: u64,
    pub frame: u64,
    pub r_o: f64,
    pub r_c: f64,
    /// The protocol's r^A, when it has one (a column only then).
    #[serde(default)]
    pub r_a: Option<f64>,
}

/// A CSV document from a header and rows of already formatted fields (into memory, from
/// UTF-8 strings, every row as long as the header: nothing here can fail).
fn csv_text(header: &[&str], rows: impl IntoIterator<Item = Vec<String>>) -> String {
    const SURE: &str = "CSV of strings into memory cannot fail";
    let mut w = csv::WriterBuilder::new()
        .terminator(csv::Terminator::Any(b'\n'))
        .from_writer(Vec::new());
    w.write_record(header).expect(SURE);
    for r in rows {
        w.write_record(&r).expect(SURE);
    }
    String::from_utf8(w.into_inner().expect(SURE)).expect(SURE)
}

/// `seed-curves.csv`.
pub fn seed_curves_csv(rows: &[CurveRow]) -> String {
    let with_r_a = rows.iter().any(|r| r.r_a.is_some());
    let mut header = vec!["agent", "seed", "frame", "r_o", "r_c"];
    if with_r_a {
        header.push("r_a");
    }
    csv_text(
        &header,
        rows.iter().map(|r| {
            let mut row = vec![
                r.agent.clone(),
                r.seed.to_string(),
                r.frame.to_string(),
                r.r_o.to_string(),
                r.r_c.to_string(),
            ];
            if with_r_a {
                row.push(r.r_a.map(|x| x.to_string()).unwrap_or_default());
            }
            row
        }),
    )
}

/// `aggregate.csv`.
pub fn band_csv(b: &Band) -> String {
    let with_r_a = !b.r_a_mean.is_empty();
    let mut header = vec![
        "frame", "n_agents", "r_o_mean", "r_o_std", "r_c_mean", "r_c_std",
    ];
    if with_r_a {
        header.extend(["r_a_mean", "r_a_std"]);
    }
    csv_text(
        &header,
        (0..b.frame.len()).map(|i| {
            let mut row = vec![
                b.frame[i].to_string(),
                b.n_agents.to_string(),
                b.r_o_mean[i].to_string(),
                b.r_o_std[i].to_string(),
                b.r_c_mean[i].to_string(),
                b.r_c_std[i].to_string(),
            ];
            if with_r_a {
                row.extend([b.r_a_mean[i].to_string(), b.r_a_std[i].to_string()]);
            }
            row
        }),
    )
}

/// Write a condition's three files into `dir`, atomically: into a temporary directory renamed
/// at the end, so an interrupted condition leaves nothing half written.
pub fn write_condition(
    dir: &Path,
    rows: &[CurveRow],
    curves: &ConditionCurves,
    result: &ConditionResult,
) -> Result<()> {
    let tmp = dir.with_extension("partial");
    let _ = std::fs::remove_dir_all(&tmp);
    seqattack_core::output::create_dir_named(&tmp)?;
    let json = serde_json::to_string_pretty(result).expect("a condition's result is JSON");
    for (name, text) in [
        ("seed-curves.csv", seed_curves_csv(rows)),
        ("aggregate.csv", band_csv(&curves.band)),
        ("condition.json", json),
    ] {
        if let Err(e) = seqattack_core::output::write_named(tmp.join(name), text) {
            // A failed write (a full disk) leaves no half-made directory behind.
            let _ = std::fs::remove_dir_all(&tmp);
            return Err(e.into());
        }
    }
    if dir.exists() {
        std::fs::remove_dir_all(dir).map_err(FileError::of("replace", dir))?;
    }
    std::fs::rename(&tmp, dir).map_err(FileError::of("write", dir))?;
    Ok(())
}

/// A condition's results read back from its directory.
pub struct LoadedCondition {
    pub result: ConditionResult,
    pub curves: ConditionCurves,
}

/// Read `seed-curves.csv`.
pub fn read_seed_curves(path: &Path) -> Result<Vec<CurveRow>> {
    let mut r = csv::Reader::from_path(path).map_err(|source| EvalError::CsvFile {
        path: path.to_path_buf(),
        source,
    })?;
    r.deserialize()
        .enumerate()
        .map(|(i, row)| {
            row.map_err(|source| EvalError::CsvRow {
                path: path.to_path_buf(),
                row: i + 1,
                source,
            })
        })
        .collect()
}

/// Read `DIR/<condition>/` written by [`write_condition`].
pub fn load_condition(dir: &Path) -> Result<LoadedCondition> {
    let j = dir.join("condition.json");
    let text = std::fs::read_to_string(&j).map_err(FileError::of("read", &j))?;
    let result: ConditionResult =
        serde_json::from_str(&text).map_err(|source| EvalError::Json {
            path: j.clone(),
            source,
        })?;
    let csv = dir.join("seed-curves.csv");
    let mut by: std::collections::BTreeMap<(String, u64), Curve> = Default::default();
    for row in read_seed_curves(&csv)? {
        let c = by.entry((row.agent, row.seed)).or_default();
        c.frame.push(row.frame);
        c.r_o.push(row.r_o);
        c.r_c.push(row.r_c);
        if let Some(a) = row.r_a {
            c.r_a.push(a);
        }
    }
    let mut agents = Vec::new();
    for a in &result.condition.agents {
        let per_seed: Vec<Curve> = by
            .iter()
            .filter(|((l, _), _)| l == &a.label)
            .map(|(_, c)| c.clone())
            .collect();
        if per_seed.is_empty() {
            return Err(EvalError::MissingCurve {
                csv,
                agent: a.label.clone(),
            });
        }
        agents.push((a.label.clone(), mean_curve(&per_seed)));
    }
    let curves = ConditionCurves {
        band: band(&agents.iter().map(|x| x.1.clone()).collect::<Vec<_>>()),
        agents,
    };
    Ok(LoadedCondition { result, curves })
}

/// `summary.csv`: one row per condition.
pub fn summary_csv(all: &[LoadedCondition]) -> String {
    let f = |x: Option<f64>| x.map(|v| v.to_string()).unwrap_or_default();
    // r^A columns only when some condition measured one (the header is unchanged otherwise).
    let with_r_a = all.iter().any(|l| l.result.summary.r_a_mean.is_some());
    // Likewise the gradient attacks' columns (norm, verify, refinement counts).
    let with_refine = all.iter().any(|l| {
        let c = &l.result.condition;
        l.result.summary.grad_steps_mean.is_some() || c.norm != seqattack_attack::Norm::L2
    });
    let mut header = vec![
        "condition",
        "group",
        "family",
        "attack",
        "epsilon",
        "n_agents",
        "n_seeds",
        "final_frame",
        "r_o_mean",
        "r_o_std",
        "r_c_mean",
        "r_c_std",
        "r_c_ci95_lo",
        "r_c_ci95_hi",
        "r_c_game_std",
        "stall_share",
        "sticky_actions",
        "r_c_ratio",
        "r_c_ratio_ci95_lo",
        "r_c_ratio_ci95_hi",
        "delta_l2_mean",
        "delta_l2_max",
        "delta_linf_max",
        "success_rate_mean",
        "success_rate_min",
        "success_rate_max",
        "attack_ms_mean",
        "loop_warnings",
    ];
    if with_r_a {
        header.extend(["r_a_mean", "r_a_std"]);
    }
    if with_refine {
        header.extend([
            "norm",
            "verify",
            "pgd_steps",
            "delta_linf_mean",
            "refined_share",
            "grad_steps_mean",
        ]);
    }
    csv_text(
        &header,
        all.iter().map(|l| {
            let (c, m) = (&l.result.condition, &l.result.summary);
            let mut row = vec![
                c.name.clone(),
                c.group.clone(),
                c.family.clone(),
                format!("{:?}", c.attack),
                c.epsilon.to_string(),
                m.n_agents.to_string(),
                m.n_seeds.to_string(),
                m.final_frame.to_string(),
                m.r_o_mean.to_string(),
                m.r_o_std.to_string(),
                m.r_c_mean.to_string(),
                m.r_c_std.to_string(),
                f(m.r_c_ci95.map(|c| c[0])),
                f(m.r_c_ci95.map(|c| c[1])),
                m.r_c_game_std.to_string(),
                m.stall_share.to_string(),
                l.result.protocol.sticky_actions.to_string(),
                f(m.paired.as_ref().map(|p| p.r_c_ratio)),
                f(m.paired.as_ref().map(|p| p.r_c_ratio_ci95[0])),
                f(m.paired.as_ref().map(|p| p.r_c_ratio_ci95[1])),
                f(m.delta_l2_mean),
                f(m.delta_l2_max),
                f(m.delta_linf_max),
                f(m.success_rate_mean),
                f(m.success_rate_min),
                f(m.success_rate_max),
                f(m.attack_ms_mean),
                m.loop_warnings.to_string(),
            ];
            if with_r_a {
                row.extend([f(m.r_a_mean), f(m.r_a_std)]);
            }
            if with_refine {
                row.extend([
                    c.norm.to_string(),
                    c.verify.to_string(),
                    c.pgd.steps.to_string(),
                    f(m.delta_linf_mean),
                    f(m.refined_share),
                    f(m.grad_steps_mean),
                ]);
            }
            row
        }),
    )
}

/// Write `summary.csv` and `results.json` over the conditions in `dir` (in the order given).
pub fn collect(dir: &Path, names: &[String]) -> Result<Vec<LoadedCondition>> {
    let mut all = Vec::new();
    for n in names {
        all.push(load_condition(&dir.join(n))?);
    }
    let json: Vec<&ConditionResult> = all.iter().map(|l| &l.result).collect();
    let json = serde_json::to_string_pretty(&json).expect("conditions' results are JSON");
    for (name, text) in [("summary.csv", summary_csv(&all)), ("results.json", json)] {
        seqattack_core::output::write_named(dir.join(name), text)?;
    }
    Ok(all)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seed_curves_round_trip_labels_with_commas_and_quotes() {
        let rows = vec![
            CurveRow {
                agent: "OR1, \"fine-tuned\"".into(),
                seed: 3,
                frame: 100,
                r_o: -2.0,
                r_c: 0.5,
                r_a: None,
            },
            CurveRow {
                agent: "plain".into(),
                seed: 0,
                frame: 200,
                r_o: 12.0,
                r_c: 7.0,
                r_a: None,
            },
        ];
        let text = seed_curves_csv(&rows);
        // Numbers as before the csv crate: shortest form, no trailing ".0".
        assert!(text.ends_with("plain,0,200,12,7\n"), "{text}");
        let d = std::env::temp_dir().join(format!("seqattack-store-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        let p = d.join("seed-curves.csv");
        std::fs::write(&p, text).unwrap();
        assert_eq!(read_seed_curves(&p).unwrap(), rows);
        // With r^A: one more column, read back too.
        let with: Vec<CurveRow> = rows
            .iter()
            .map(|r| CurveRow {
                r_a: Some(r.r_c + 1.0),
                ..r.clone()
            })
            .collect();
        let text = seed_curves_csv(&with);
        assert!(
            text.starts_with("agent,seed,frame,r_o,r_c,r_a\n") && text.ends_with(",7,8\n"),
            "{text}"
        );
        std::fs::write(&p, text).unwrap();
        assert_eq!(read_seed_curves(&p).unwrap(), with);
        std::fs::remove_dir_all(d).ok();
    }
}
