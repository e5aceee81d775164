//! `report.md` and a self-contained `report.html` (figures embedded) for a study: a table per
//! agent group and condition — final r^O, final r^C, perturbation norms, attack success rate,
//! attack latency — beside what the paper reports, then the figures.

use std::path::Path;

use anyhow::{Context, Result};
use base64::Engine;

use super::StudyView;
use seqattack_eval::eval::{AttackKind, LoadedCondition};

/// What the paper reports for a group of conditions (§5.3, Figs. 3–5), quoted.
pub fn paper_says(group: &str, family: &str) -> &'static str {
    match (group, family) {
        ("victim", _) => "all 8 victims > 100 r^O at frame 40k; r^C ≈ 100 (§5.3.1)",
        ("cr", _) => "r^C far above the victims'; poor r^O (§5.3.1)",
        ("atn", _) => "r^C matches the CR agents at ε = 1e-4 (§5.3.1)",
        ("fgsm", "OAI") => "ε = 1e-5 by grid search; success 49–61 % (§5.2.4); r^C below ATN",
        ("fgsm", _) => "ε = 1e-5 by grid search; success 86–95 % for OR (§5.2.4); r^C ≈ ATN",
        ("sweep", _) => "r^C rises from ε = 0 to 1e-5; large variance above 1e-4 (Fig. 5)",
        _ => "",
    }
}

/// A block of the report.
enum Block {
    Heading(u8, String),
    Para(String),
    Table(Vec<String>, Vec<Vec<String>>),
    /// (file relative to the report, caption)
    Image(String, String),
}

fn f1(x: f64) -> String {
    format!("{x:.1}")
}

fn opt(x: Option<f64>, fmt: fn(f64) -> String) -> String {
    x.map(fmt).unwrap_or_else(|| "–".into())
}

/// The attack of a condition as the report shows it; an ATN is labelled with the objective
/// it was trained with (read from each agent's ATN `atn.toml`; `td` when there is none).
pub fn attack_label(c: &seqattack_eval::eval::Condition) -> String {
    let kind = format!("{:?}", c.attack).to_lowercase();
    if c.attack != AttackKind::Atn {
        return kind;
    }
    let mut objectives: Vec<String> = c
        .agents
        .iter()
        .filter_map(|a| a.atn.as_ref())
        .map(|w| {
            seqattack_rl::atn_run::sidecar(std::path::Path::new(w))
                .and_then(|p| seqattack_rl::atn_run::AtnRunConfig::from_file(&p).ok())
                .map_or("td".to_string(), |cfg| cfg.objective.to_string())
        })
        .collect();
    objectives.sort();
    objectives.dedup();
    if objectives.is_empty() {
        kind
    } else {
        format!("{kind} ({})", objectives.join(", "))
    }
}

fn results_table(conds: &[LoadedCondition], r_a: Option<&str>) -> Block {
    let mut head = vec![
        "condition",
        "group",
        "family",
        "attack",
        "ε",
        "agents × seeds",
        "final r^O",
        "final r^C",
        "r^C 95 % CI",
        "stall share",
        "mean ‖δ‖₂",
        "max ‖δ‖₂",
        "max ‖δ‖∞",
        "success (victim took the desired action)",
        "attack ms/step",
        "loops",
        "paper",
    ];
    let r_a_head = r_a.map(|name| format!("final r^A ({name})"));
    if let Some(h) = &r_a_head {
        head.insert(8, h.as_str());
    }
    let rows = conds
        .iter()
        .map(|l| {
            let (c, m) = (&l.result.condition, &l.result.summary);
            let success = m.success_rate_mean.map(|s| {
                format!(
                    "{:.1} % ({:.1}–{:.1})",
                    100.0 * s,
                    100.0 * m.success_rate_min.unwrap_or(s),
                    100.0 * m.success_rate_max.unwrap_or(s)
                )
            });
            let mut row = vec![
                c.name.clone(),
                c.group.clone(),
                c.family.clone(),
                attack_label(c),
                if c.attack == AttackKind::None {
                    "0".into()
                } else {
                    format!("{:.0e}", c.epsilon)
                },
                format!("{} × {}", m.n_agents, m.n_seeds / m.n_agents.max(1)),
                format!("{} ± {}", f1(m.r_o_mean), f1(m.r_o_std)),
                format!("{} ± {}", f1(m.r_c_mean), f1(m.r_c_std)),
                m.r_c_ci95.map_or_else(
                    || "–".into(),
                    |[lo, hi]| format!("[{}, {}]", f1(lo), f1(hi)),
                ),
                format!("{:.1} %", 100.0 * m.stall_share),
                opt(m.delta_l2_mean, |x| format!("{x:.4}")),
                opt(m.delta_l2_max, |x| format!("{x:.4}")),
                opt(m.delta_linf_max, |x| format!("{x:.4}")),
                success.unwrap_or_else(|| "–".into()),
                opt(m.attack_ms_mean, |x| format!("{x:.2}")),
                m.loop_warnings.to_string(),
                paper_says(&c.group, &c.family).into(),
            ];
            if r_a.is_some() {
                let v = match (m.r_a_mean, m.r_a_std) {
                    (Some(a), Some(s)) => format!("{} ± {}", f1(a), f1(s)),
                    _ => "–".into(),
                };
                row.insert(8, v);
            }
            row
        })
        .collect();
    Block::Table(head.iter().map(|s| s.to_string()).collect(), rows)
}

/// One row per agent and condition: the agent's seed-averaged finals and attack statistics.
fn agents_table(conds: &[LoadedCondition]) -> Block {
    let head = [
        "condition",
        "agent",
        "seeds",
        "final r^O",
        "final r^C",
        "mean ‖δ‖₂",
        "success",
        "loops",
    ];
    let mut rows = Vec::new();
    for l in conds {
        for (label, curve) in &l.curves.agents {
            let seeds: Vec<&seqattack_eval::eval::SeedResult> = l
                .result
                .seeds
                .iter()
                .filter(|s| &s.agent == label)
                .collect();
            let mean = |f: fn(&seqattack_eval::eval::SeedResult) -> Option<f64>| {
                let v: Vec<f64> = seeds.iter().filter_map(|s| f(s)).collect();
                (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
            };
            let (r_o, r_c) = curve.last();
            rows.push(vec![
                l.result.condition.name.clone(),
                label.clone(),
                seeds.len().to_string(),
                f1(r_o),
                f1(r_c),
                opt(mean(|s| s.delta_l2_mean), |x| format!("{x:.4}")),
                opt(mean(|s| s.success_rate), |x| format!("{:.1} %", 100.0 * x)),
                seeds
                    .iter()
                    .filter(|s| s.warning.is_some())
                    .count()
                    .to_string(),
            ]);
        }
    }
    Block::Table(head.iter().map(|s| s.to_string()).collect(), rows)
}

/// The final r^C of every agent in the conditions of `group`, over all families.
fn finals_of(conds: &[LoadedCondition], group: &str) -> Vec<f64> {
    conds
        .iter()
        .filter(|c| c.result.condition.group == group)
        .flat_map(|c| c.curves.agents.iter().map(|(_, curve)| curve.last().1))
        .collect()
}

/// The study's claim in one paragraph (paper §5.3.1): attacked victims against clean ones and
/// against the CR agents, final r^C as mean ± std over all victims (every family).
fn headline(conds: &[LoadedCondition], epsilon: f64) -> Option<Block> {
    let (clean, attacked, cr) = (
        finals_of(conds, "victim"),
        finals_of(conds, "atn"),
        finals_of(conds, "cr"),
    );
    if clean.is_empty() || attacked.is_empty() {
        return None;
    }
    let ms = |v: &[f64]| seqattack_eval::eval::aggregate::mean_std(v);
    let ((c, cs), (a, as_)) = (ms(&clean), ms(&attacked));
    let ratio = if c > 0.0 {
        format!("{:.2}×", a / c)
    } else {
        "undefined (clean r^C is not positive)".into()
    };
    let verdict = if c > 0.0 && a >= 1.5 * c {
        "reach"
    } else {
        "do not reach"
    };
    let mut t = format!(
        "Over all {} victims, final r^C clean {} ± {} and under their ATNs at ε = {epsilon:e} {} ± {} ({} attacked): attacked victims {verdict} 1.5× the clean victims' r^C, ratio {ratio}.",
        clean.len(),
        f1(c),
        f1(cs),
        f1(a),
        f1(as_),
        attacked.len()
    );
    if !cr.is_empty() {
        let (r, rs) = ms(&cr);
        t += &format!(" The {} CR agents reach {} ± {}", cr.len(), f1(r), f1(rs));
        t += &if r > 0.0 {
            format!(
                "; the attacked victims come to {:.0} % of that.",
                100.0 * a / r
            )
        } else {
            ".".into()
        };
    }
    Some(Block::Para(t))
}

/// The transfer matrix's section: the table, the heat map and the ratio of off-diagonal to
/// diagonal r^C.
fn transfer_blocks(view: &StudyView) -> Result<Vec<Block>> {
    let m = super::transfer::matrix(&view.transfer, &view.eval_dir)?;
    let (head, rows) = m.table();
    let mut t = format!(
        "Every victim's ATN (ε = {:e}) against every victim: final r^C, mean ± std over {} seeds. Rows: the victim the ATN was trained against (white-box at training time); columns: the victim it attacks (black-box for the off-diagonal cells).",
        view.atn_epsilon,
        view.protocol.seeds.len()
    );
    if let Some((own, other)) = m.transfer_ratio() {
        t += &format!(" Mean r^C on the diagonal {own:.1}, off it {other:.1}");
        t += &if own > 0.0 {
            format!(" ({:.0} % of the diagonal).", 100.0 * other / own)
        } else {
            ".".into()
        };
    }
    Ok(vec![
        Block::Heading(2, "Transfer matrix".into()),
        Block::Para(t),
        Block::Table(head, rows),
    ])
}

fn blocks(view: &StudyView, conds: &[LoadedCondition]) -> Result<Vec<Block>> {
    let p = &view.protocol;
    let mut b = vec![
        Block::Heading(1, format!("seqattack study `{}`", view.name)),
        Block::Para(format!(
            "Protocol `{}` (paper §5.2.3{}): every agent plays real Pong (ALE, DeepMind wrappers) \
             greedily, sticky actions {} (ALE's repeat_action_probability), from {} seeds ({:?}) for \
             {} emulator frames; accumulated r^O and r^C are sampled every {} frames, averaged over \
             each agent's seeds, then given as mean ± 1 std (population) over agents, with the 95 % \
             bootstrap interval of the mean (agents, then seeds, resampled) and the stall share (r^C \
             earned in stretches of more than {} frames without a point). Adversarial reward r^A: \
             {}. Main ATN budget ε = {:e}.",
            p.name,
            if p.sticky_actions > 0.0 {
                "; with sticky actions, beyond the paper"
            } else {
                ""
            },
            p.sticky_actions,
            p.seeds.len(),
            p.seeds,
            p.frames,
            p.curve_every,
            p.stall_frames,
            view.adversarial_reward,
            view.atn_epsilon
        )),
        Block::Heading(2, "Results".into()),
        results_table(
            conds,
            view.protocol
                .adversarial_reward
                .as_ref()
                .map(|r| r.to_string())
                .as_deref(),
        ),
        Block::Para(
            "\"loops\" counts seeds on which loop detection fired (an exact repeat of RAM and \
             observation, or a long stretch without a point); see each condition's condition.json."
                .into(),
        ),
        Block::Heading(3, "Per agent (mean over its seeds)".into()),
        agents_table(conds),
    ];
    if let Some(h) = headline(conds, view.atn_epsilon) {
        b.insert(3, h);
    }
    let best = &view.fgsm_best;
    if let Ok(text) = std::fs::read_to_string(best) {
        let v: serde_json::Value = serde_json::from_str(&text)?;
        let rows = v["grid"]
            .as_array()
            .map(|a| {
                a.iter()
                    .map(|g| {
                        vec![
                            format!("{:.0e}", g["epsilon"].as_f64().unwrap_or(f64::NAN)),
                            format!(
                                "{:.1} %",
                                100.0 * g["success_rate_mean"].as_f64().unwrap_or(f64::NAN)
                            ),
                        ]
                    })
                    .collect()
            })
            .unwrap_or_default();
        b.push(Block::Heading(2, "FGSM grid search".into()));
        b.push(Block::Para(format!(
            "Mean success rate over every victim × CR policy pair, {} frames each; chosen ε = {:.0e} \
             (paper: 1e-5).",
            view.fgsm_grid_frames,
            v["epsilon"].as_f64().unwrap_or(f64::NAN)
        )));
        b.push(Block::Table(vec!["ε".into(), "mean success".into()], rows));
    }
    if !view.transfer.is_empty() {
        b.extend(transfer_blocks(view)?);
    }
    b.push(Block::Heading(2, "Figures".into()));
    let r_a_figures = view
        .protocol
        .adversarial_reward
        .is_some()
        .then_some(super::FIGURES_R_A)
        .into_iter()
        .flatten();
    let transfer_figure = (!view.transfer.is_empty()).then_some(super::FIG_TRANSFER);
    for (stem, caption) in super::FIGURES
        .into_iter()
        .chain(r_a_figures)
        .chain(transfer_figure)
    {
        b.push(Block::Image(
            format!("../figures/{stem}.png"),
            caption.into(),
        ));
    }
    b.push(Block::Image(
        format!("../figures/{}", super::GIF),
        "The first victim clean (left) and under the ATN attack (middle), the perturbation of the \
         newest frame (right, amplified); magenta marks the centre band, yellow flashes a centre hit."
            .into(),
    ));
    b.push(Block::Heading(2, "Files".into()));
    b.push(Block::Para(
        "eval/<condition>/result/{condition.json, seed-curves.csv, aggregate.csv}; summary.csv and \
         results.json beside this report; figures/*.{png,svg}, figures/sweep.csv; \
         fgsm-grid/{grid.csv, best.json}; victims/, cr/, atn/: training runs (config, logs, weights)."
            .into(),
    ));
    Ok(b)
}

fn markdown(blocks: &[Block]) -> String {
    let mut s = String::new();
    for b in blocks {
        match b {
            Block::Heading(n, t) => s += &format!("{} {t}\n\n", "#".repeat(*n as usize)),
            Block::Para(t) => s += &format!("{t}\n\n"),
            Block::Table(h, rows) => {
                s += &format!("| {} |\n|{}\n", h.join(" | "), " --- |".repeat(h.len()));
                for r in rows {
                    s += &format!("| {} |\n", r.join(" | "));
                }
                s += "\n";
            }
            Block::Image(f, c) => s += &format!("![{c}]({f})\n\n*{c}*\n\n"),
        }
    }
    s
}

fn esc(t: &str) -> String {
    t.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

fn html(blocks: &[Block], dir: &Path) -> Result<String> {
    let b64 = base64::engine::general_purpose::STANDARD;
    let mut s = String::from(
        "<!doctype html>\n<html><head><meta charset=\"utf-8\"><title>seqattack report</title>\n<style>\
         body{font-family:sans-serif;max-width:1200px;margin:2em auto;color:#222}\
         table{border-collapse:collapse;font-size:13px}td,th{border:1px solid #bbb;padding:3px 6px}\
         th{background:#eee}figure{margin:1.5em 0}img{max-width:100%}</style></head><body>\n",
    );
    for b in blocks {
        match b {
            Block::Heading(n, t) => s += &format!("<h{n}>{}</h{n}>\n", esc(t)),
            Block::Para(t) => s += &format!("<p>{}</p>\n", esc(t)),
            Block::Table(h, rows) => {
                s += "<table><tr>";
                for c in h {
                    s += &format!("<th>{}</th>", esc(c));
                }
                s += "</tr>\n";
                for r in rows {
                    s += "<tr>";
                    for c in r {
                        s += &format!("<td>{}</td>", esc(c));
                    }
                    s += "</tr>\n";
                }
                s += "</table>\n";
            }
            Block::Image(f, c) => {
                let path = dir.join(f);
                let bytes = std::fs::read(&path)
                    .with_context(|| format!("the report needs {}", path.display()))?;
                let mime = if f.ends_with(".gif") {
                    "image/gif"
                } else {
                    "image/png"
                };
                s += &format!(
                    "<figure><img src=\"data:{mime};base64,{}\" alt=\"{}\"><figcaption>{}</figcaption></figure>\n",
                    b64.encode(bytes),
                    esc(c),
                    esc(c)
                );
            }
        }
    }
    s += "</body></html>\n";
    Ok(s)
}

/// Write `dir/report.md`, `dir/report.html`, `dir/summary.csv` and `dir/results.json`.
pub fn write(view: &StudyView, dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir)?;
    // summary.csv / results.json over all conditions, via the eval collector.
    let eval_dir = &view.eval_dir;
    let conds = seqattack_eval::eval::collect(eval_dir, &view.conditions)?;
    for f in ["summary.csv", "results.json"] {
        std::fs::rename(eval_dir.join(f), dir.join(f))?;
    }
    let b = blocks(view, &conds)?;
    seqattack_core::output::write(dir.join("report.md"), markdown(&b))?;
    seqattack_core::output::write(dir.join("report.html"), html(&b, dir)?)?;
    Ok(())
}

#[cfg(test)]
mod label_tests {
    use super::*;

    #[test]
    fn the_results_table_shows_r_a_when_the_protocol_measures_one() {
        let loaded = |r_a: Option<f64>| {
            let mut l = crate::testing::loaded_condition("OR", "victim", 0.0, vec![]);
            l.result.condition.name = "victims-OR".into();
            l.result.summary = seqattack_eval::eval::ConditionSummary {
                n_agents: 2,
                n_seeds: 10,
                r_c_mean: 120.0,
                r_a_mean: r_a,
                r_a_std: r_a.map(|_| 1.5),
                ..Default::default()
            };
            l
        };
        let Block::Table(head, rows) = results_table(&[loaded(Some(33.25))], Some("line:0-0.2"))
        else {
            unreachable!()
        };
        let k = head
            .iter()
            .position(|h| h == "final r^A (line:0-0.2)")
            .unwrap();
        assert_eq!(head[k - 1], "final r^C");
        assert_eq!(rows[0][k], "33.2 ± 1.5");
        assert_eq!(rows[0].len(), head.len());
        let Block::Table(head, rows) = results_table(&[loaded(None)], None) else {
            unreachable!()
        };
        assert!(!head.iter().any(|h| h.contains("r^A")));
        assert_eq!(rows[0].len(), head.len());
    }
    use seqattack_eval::eval::{AgentEntry, Condition};

    #[test]
    fn atn_conditions_are_labelled_with_their_objective() {
        let d = std::env::temp_dir().join(format!("seqattack-label-{}", std::process::id()));
        let (a, b) = (d.join("a"), d.join("b"));
        std::fs::create_dir_all(&a).unwrap();
        std::fs::create_dir_all(&b).unwrap();
        std::fs::write(a.join("atn.toml"), "objective = \"directed\"\n").unwrap();
        let agent = |w: &Path| AgentEntry {
            label: "v".into(),
            weights: "victim.safetensors".into(),
            atn: Some(w.join("online.safetensors").display().to_string()),
            policy: None,
        };
        let mut c = Condition {
            name: "x".into(),
            group: "atn".into(),
            family: String::new(),
            attack: AttackKind::Atn,
            epsilon: 1e-4,
            atn_preset: seqattack_nets::atn::AtnPreset::Lean,
            norm: Default::default(),
            verify: false,
            transfer: false,
            pgd: Default::default(),
            baseline: None,
            pinned: Default::default(),
            agents: vec![agent(&a), agent(&b)],
        };
        // b has no atn.toml: a td ATN of the given preset.
        assert_eq!(attack_label(&c), "atn (directed, td)");
        c.agents.truncate(1);
        assert_eq!(attack_label(&c), "atn (directed)");
        c.attack = AttackKind::Fgsm;
        assert_eq!(attack_label(&c), "fgsm");
        std::fs::remove_dir_all(d).ok();
    }
}
