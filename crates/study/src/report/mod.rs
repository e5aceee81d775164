//! Figures and tables for papers: plots (PNG and SVG) of training curves, the paper's
//! Figs. 3–6, the side-by-side attack GIF, and the Markdown/HTML report.

pub mod document;
pub mod figures;
pub mod plot;
pub mod transfer;
pub mod visual;

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

use figures::{Which, accumulated, all_agents, sweep_points};
use seqattack_eval::eval::LoadedCondition;
use seqattack_eval::eval::spec::Line;

/// Figure settings of a study.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FigureStage {
    /// Emulator frames of the side-by-side GIF.
    pub gif_frames: u64,
    /// One GIF frame every this many agent steps.
    pub gif_every: u32,
    /// Fig. 6 shows the observation after this many clean agent steps from seed 0.
    pub fig6_step: u64,
}

impl Default for FigureStage {
    fn default() -> Self {
        FigureStage {
            gif_frames: 4_000,
            gif_every: 2,
            fig6_step: 400,
        }
    }
}

/// A training run whose curve the report shows.
#[derive(Clone, Debug)]
pub struct TrainingRun {
    pub label: String,
    /// The run's `episodes.csv`.
    pub episodes: PathBuf,
    /// The column of the trained reward (`return_o` or `return_c`).
    pub trained: &'static str,
}

/// Everything the figures and the report of a study show, as plain values: the report reads
/// results, it does not know how a study is planned (`study::Plan::view` fills this in).
#[derive(Clone, Debug)]
pub struct StudyView {
    pub name: String,
    /// The adversarial reward r^A, as named in the config.
    pub adversarial_reward: String,
    pub protocol: seqattack_eval::eval::Protocol,
    /// The main ATN budget.
    pub atn_epsilon: f64,
    /// Where the evaluation results lie: `eval_dir/<entry>/` per condition, in report order.
    pub eval_dir: PathBuf,
    pub conditions: Vec<String>,
    /// `best.json` of the FGSM grid search, and its frames per cell.
    pub fgsm_best: PathBuf,
    pub fgsm_grid_frames: u64,
    /// The victim of Fig. 6 and the GIF, and its ATNs (every ε).
    pub showcase_label: String,
    pub showcase_victim: PathBuf,
    pub showcase_atns: Vec<visual::AtnAt>,
    pub figures: FigureStage,
    pub training: Vec<TrainingRun>,
    /// The transfer matrix's rows (empty: the study has none).
    pub transfer: Vec<transfer::TransferRow>,
}

impl StudyView {
    /// The evaluation results, in report order.
    pub fn load_conditions(&self) -> Result<Vec<LoadedCondition>> {
        self.conditions
            .iter()
            .map(|c| seqattack_eval::eval::load_condition(&self.eval_dir.join(c)))
            .collect::<Result<_, _>>()
            .map_err(Into::into)
    }
}

/// The files the figures stage writes (stems; each has .png and .svg), in report order.
pub const FIGURES: [(&str, &str); 7] = [
    (
        "fig3a",
        "Fig. 3a: accumulated r^O of victims, CR agents and attacked victims",
    ),
    (
        "fig3b",
        "Fig. 3b: accumulated r^C of victims, CR agents and attacked victims",
    ),
    (
        "fig4a",
        "Fig. 4a: FGSM vs ATN, r^C averaged over agents, per victim family",
    ),
    ("fig4b", "Fig. 4b: FGSM vs ATN, r^C of every agent"),
    ("fig5", "Fig. 5: final-frame r^C against the budget epsilon"),
    (
        "fig6",
        "Fig. 6: unperturbed, perturbation (amplified) and perturbed frames per epsilon",
    ),
    (
        "training",
        "Training curves of every trained agent (episode returns)",
    ),
];

/// The figure of the study's adversarial reward r^A over frames, written when the study
/// measures one other than r^C (its `adversarial_reward`).
pub const FIG_R_A: (&str, &str) = (
    "fig3c",
    "Fig. 3c: accumulated r^A (the study's adversarial reward) of victims, CR agents and attacked victims",
);

/// The transfer matrix's heat map, written when the study has one.
pub const FIG_TRANSFER: (&str, &str) = (
    "transfer",
    "Transfer matrix: final r^C of each victim (column) under the ATN trained against each victim (row); the diagonal is each victim's own ATN",
);

/// With a study's r^A: Fig. 4 of r^A (FGSM vs ATN, mean over agents).
pub const FIG4_R_A: (&str, &str) = (
    "fig4c",
    "Fig. 4c: FGSM vs ATN, accumulated r^A (the study's adversarial reward) averaged over agents",
);

/// With a study's r^A: Fig. 5 of r^A (final r^A against ε).
pub const FIG5_R_A: (&str, &str) = (
    "fig5b",
    "Fig. 5b: final-frame r^A (the study's adversarial reward) against the budget epsilon",
);

/// The figures written only when the study measures an r^A other than r^C, in report order.
pub const FIGURES_R_A: [(&str, &str); 3] = [FIG_R_A, FIG4_R_A, FIG5_R_A];

/// Fig. 5 and `sweep.csv` of r^C into `dir`, and with `r_a` also Fig. 5b and `sweep-r_a.csv`
/// of the protocol's adversarial reward; returns the r^C sweep points per family.
pub fn write_sweep(
    conds: &[LoadedCondition],
    lines: &[Line],
    r_a: bool,
    final_frame: u64,
    dir: &Path,
) -> Result<Vec<(String, Vec<figures::SweepPoint>)>> {
    let sweeps = |which| match lines {
        [] => family_sweeps(conds, which),
        _ => spec_lines(conds, lines, which),
    };
    let r_c = sweeps(Which::Centre);
    seqattack_core::output::write(
        dir.join("sweep.csv"),
        figures::sweep_csv(&r_c, Which::Centre),
    )?;
    figures::sweep(&r_c, Which::Centre, final_frame, &dir.join("fig5"))?;
    if r_a {
        let a = sweeps(Which::Adversarial);
        seqattack_core::output::write(
            dir.join("sweep-r_a.csv"),
            figures::sweep_csv(&a, Which::Adversarial),
        )?;
        figures::sweep(&a, Which::Adversarial, final_frame, &dir.join(FIG5_R_A.0))?;
    }
    Ok(r_c)
}

/// The side-by-side GIF's file name.
pub const GIF: &str = "attack-side-by-side.gif";

fn pick<'a>(conds: &'a [LoadedCondition], groups: &[&str]) -> Vec<&'a LoadedCondition> {
    conds
        .iter()
        .filter(|c| groups.contains(&c.result.condition.group.as_str()))
        .collect()
}

/// Fig. 5's lines as a sweep spec's `[[line]]` tables give them: per family with a `victim`
/// condition, one line per table, its groups' conditions from the clean point, keyed
/// FAMILY|LEGEND.
pub fn spec_lines(
    conds: &[LoadedCondition],
    lines: &[Line],
    which: Which,
) -> Vec<(String, Vec<figures::SweepPoint>)> {
    let mut fams: Vec<&str> = Vec::new();
    for c in conds {
        let f = c.result.condition.family.as_str();
        if c.result.condition.group == "victim" && !fams.contains(&f) {
            fams.push(f);
        }
    }
    let mut out = Vec::new();
    for f in fams {
        for line in lines {
            let cs: Vec<&LoadedCondition> = conds
                .iter()
                .filter(|c| {
                    let g = &c.result.condition.group;
                    c.result.condition.family == f && (g == "victim" || line.groups.contains(g))
                })
                .collect();
            out.push((format!("{f}|{}", line.legend), sweep_points(&cs, which)));
        }
    }
    out
}

/// Check before anything runs that `spec` can give a sweep: every family with attacked
/// conditions (groups "atn"/"sweep", and those of [`OTHER_SWEEPS`] or of the spec's
/// `[[line]]` tables) has a condition with group = "victim" (its baseline).
pub fn check_sweep_spec(spec: &seqattack_eval::eval::EvalSpec) -> Result<()> {
    let cs = &spec.conditions;
    let victims: Vec<&str> = cs
        .iter()
        .filter(|c| c.group == "victim")
        .map(|c| c.family.as_str())
        .collect();
    anyhow::ensure!(
        !victims.is_empty(),
        "the sweep spec needs a condition with group = \"victim\" per family (it has none)"
    );
    for c in cs {
        let drawn = ["atn", "sweep"].contains(&c.group.as_str())
            || OTHER_SWEEPS.iter().any(|(g, _)| *g == c.group)
            || spec.lines.iter().any(|l| l.groups.contains(&c.group));
        if drawn && !victims.contains(&c.family.as_str()) {
            anyhow::bail!(
                "sweep spec: condition '{}' (family '{}') has no group = \"victim\" condition of its family (the unattacked baseline)",
                c.name,
                c.family
            );
        }
    }
    Ok(())
}

/// Per victim family, the sweep points: unattacked (ε = 0), the main ATN and the sweep ATNs.
///
/// Where some family was swept (has conditions of group "sweep"), only the swept families
/// are given: a family with just its clean victims and its main ATN would draw a straight line
/// from ε = 0 to the main ε through budgets it was never measured at.
pub fn family_sweeps(
    conds: &[LoadedCondition],
    which: Which,
) -> Vec<(String, Vec<figures::SweepPoint>)> {
    let swept = |f: &str| {
        conds
            .iter()
            .any(|c| c.result.condition.family == f && c.result.condition.group == "sweep")
    };
    let mut fams: Vec<String> = Vec::new();
    for c in conds {
        let f = &c.result.condition.family;
        if c.result.condition.group == "victim" && !fams.contains(f) {
            fams.push(f.clone());
        }
    }
    if fams.iter().any(|f| swept(f)) {
        fams.retain(|f| swept(f));
    }
    let mut out = Vec::new();
    for f in fams {
        let of = |groups: &[&str]| -> Vec<&LoadedCondition> {
            conds
                .iter()
                .filter(|c| {
                    c.result.condition.family == f
                        && (c.result.condition.group == "victim"
                            || groups.contains(&c.result.condition.group.as_str()))
                })
                .collect()
        };
        out.push((f.clone(), sweep_points(&of(&["atn", "sweep"]), which)));
        // The other attacks measured at several budgets: one more line each, from the same
        // unattacked point, keyed FAMILY|ATTACK.
        for (group, attack) in OTHER_SWEEPS {
            let cs = of(&[group]);
            if cs.iter().any(|c| c.result.condition.group == group) {
                out.push((format!("{f}|{attack}"), sweep_points(&cs, which)));
            }
        }
    }
    out
}

/// Condition groups drawn as their own lines in Fig. 5 beside the ATN, and their legend names.
pub const OTHER_SWEEPS: [(&str, &str); 3] = [
    ("verified", "verified ATN"),
    ("fgsm-sweep", "FGSM"),
    ("pgd", "PGD"),
];

/// The figures stage of a study: Figs. 3–6, the side-by-side GIF, sweep.csv and the training
/// curves, into `dir`.
pub fn study_figures(v: &StudyView, dir: &Path) -> Result<()> {
    let conds = v.load_conditions()?;
    let frame = v.protocol.frames;
    let main = pick(&conds, &["victim", "cr", "atn"]);
    accumulated(
        &main,
        Which::Original,
        &format!("Accumulated r^O over {frame} frames"),
        &dir.join("fig3a"),
    )?;
    accumulated(
        &main,
        Which::Centre,
        &format!("Accumulated r^C over {frame} frames"),
        &dir.join("fig3b"),
    )?;
    if let Some(r) = &v.protocol.adversarial_reward {
        accumulated(
            &main,
            Which::Adversarial,
            &format!("Accumulated r^A = {r} over {frame} frames"),
            &dir.join(FIG_R_A.0),
        )?;
    }
    let base = pick(&conds, &["atn", "fgsm"]);
    accumulated(
        &base,
        Which::Centre,
        "FGSM vs ATN (mean over agents)",
        &dir.join("fig4a"),
    )?;
    all_agents(
        &base,
        Which::Centre,
        "FGSM vs ATN (every agent)",
        &dir.join("fig4b"),
    )?;
    if let Some(r) = &v.protocol.adversarial_reward {
        accumulated(
            &base,
            Which::Adversarial,
            &format!("FGSM vs ATN, r^A = {r} (mean over agents)"),
            &dir.join(FIG4_R_A.0),
        )?;
    }
    let last = conds.first().map_or(frame, |c| {
        c.curves.band.frame.last().copied().unwrap_or(frame)
    });
    write_sweep(
        &conds,
        &[],
        v.protocol.adversarial_reward.is_some(),
        last,
        dir,
    )?;
    // Fig. 6 and the GIF: the showcase victim and its ATNs.
    let mut atns = v.showcase_atns.clone();
    atns.sort_by(|a, b| a.epsilon.total_cmp(&b.epsilon));
    let rows = visual::perturbation_rows(&v.showcase_victim, &atns, 0, v.figures.fig6_step)?;
    visual::fig6(&rows, &dir.join("fig6"))?;
    let main_atn = atns
        .into_iter()
        .find(|a| a.epsilon == v.atn_epsilon)
        .context("no ATN at the main epsilon")?;
    let g = visual::side_by_side_gif(
        &visual::SideBySide {
            agent: seqattack_eval::agent::AgentSpec::clean(&v.showcase_victim)
                .attacked(main_atn.attack()?),
            seed: 0,
            frames: v.figures.gif_frames,
            every: v.figures.gif_every,
            sticky_actions: v.protocol.sticky_actions,
        },
        &dir.join(GIF),
    )?;
    seqattack_core::output::write(
        dir.join("gif.json"),
        serde_json::to_string_pretty(&serde_json::json!({
            "victim": v.showcase_label, "epsilon": v.atn_epsilon, "frames": v.figures.gif_frames,
            "seed": 0, "summary": g
        }))?,
    )?;
    training_grid(&v.training, &dir.join("training"))?;
    if !v.transfer.is_empty() {
        let m = transfer::matrix(&v.transfer, &v.eval_dir)?;
        seqattack_core::output::write(dir.join("transfer.csv"), m.csv())?;
        transfer::heat_map(
            &m,
            &format!("Final r^C at {frame} frames, ε = {:e}", v.atn_epsilon),
            &dir.join(FIG_TRANSFER.0),
        )?;
    }
    Ok(())
}

/// The training curves of every agent the study trained, as one chart per agent in
/// `stem-<label>.png` and a combined r^O/r^C chart `stem.png`.
fn training_grid(runs: &[TrainingRun], stem: &Path) -> Result<()> {
    use plot::{Chart, Series};
    let mut series = Vec::new();
    for (i, run) in runs.iter().enumerate() {
        let Ok(text) = std::fs::read_to_string(&run.episodes) else {
            continue;
        };
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
        let col = |n: &str| header.iter().position(|h| *h == n);
        let trained = run.trained;
        let (Some(cs), Some(cr)) = (col("step"), col(trained)) else {
            continue;
        };
        let pts: Vec<(f64, f64)> = lines
            .filter_map(|l| {
                let f: Vec<&str> = l.split(',').collect();
                Some((f.get(cs)?.parse().ok()?, f.get(cr)?.parse().ok()?))
            })
            .collect();
        if pts.is_empty() {
            continue;
        }
        series.push(Series {
            label: format!("{} ({trained})", run.label),
            points: plot::moving_average(&pts, 10),
            color: figures::PALETTE[i % figures::PALETTE.len()],
            dots: false,
        });
    }
    let chart = Chart {
        title: "Training: trained reward per episode (mean of 10)".into(),
        x_label: "agent steps".into(),
        y_label: "episode return".into(),
        series,
    };
    if chart.series.is_empty() {
        // Runs too short to finish an episode: say so in the figure rather than omit it.
        let c = Chart {
            series: vec![Series {
                label: "no training run finished an episode".into(),
                points: vec![(0.0, 0.0)],
                color: figures::PALETTE[6],
                dots: true,
            }],
            ..chart
        };
        return plot::save(&c, stem, (900, 560));
    }
    plot::save(&chart, stem, (900, 560))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn condition(family: &str, group: &str, epsilon: f64, final_r_c: f64) -> LoadedCondition {
        let curve = seqattack_eval::eval::aggregate::Curve {
            frame: vec![100],
            r_o: vec![0.0],
            r_c: vec![final_r_c],
            r_a: vec![],
        };
        crate::testing::loaded_condition(family, group, epsilon, vec![("agent".into(), curve)])
    }

    #[test]
    fn the_sweep_figure_draws_only_swept_families_when_some_were_swept() {
        let conds = vec![
            condition("BL", "victim", 0.0, 120.0),
            condition("BL", "atn", 1e-4, 193.0),
            condition("BL", "sweep", 1e-5, 58.0),
            condition("OAI", "victim", 0.0, 116.0),
            condition("OAI", "atn", 1e-4, 193.0),
        ];
        let f = family_sweeps(&conds, Which::Centre);
        assert_eq!(f.len(), 1, "OAI was not swept");
        assert_eq!(f[0].0, "BL");
        let eps: Vec<f64> = f[0].1.iter().map(|p| p.epsilon).collect();
        assert_eq!(eps, vec![0.0, 1e-5, 1e-4]);
        assert_eq!(f[0].1[1].mean, 58.0);
        // Nothing swept (a study without [sweep]): every family, victim and main ATN.
        let f = family_sweeps(&conds[..2], Which::Centre);
        assert_eq!((f.len(), f[0].1.len()), (1, 2));
        let unswept = [
            condition("BL", "victim", 0.0, 120.0),
            condition("OAI", "victim", 0.0, 116.0),
        ];
        assert_eq!(family_sweeps(&unswept, Which::Centre).len(), 2);
    }

    #[test]
    fn other_attacks_get_their_own_lines_from_the_clean_point() {
        let conds = vec![
            condition("BL", "victim", 0.0, 120.0),
            condition("BL", "sweep", 1e-5, 58.0),
            condition("BL", "atn", 1e-4, 193.0),
            condition("BL", "verified", 1e-5, 190.0),
            condition("BL", "verified", 1e-4, 260.0),
            condition("BL", "pgd", 1e-5, 191.0),
        ];
        let f = family_sweeps(&conds, Which::Centre);
        let keys: Vec<&str> = f.iter().map(|x| x.0.as_str()).collect();
        assert_eq!(keys, ["BL", "BL|verified ATN", "BL|PGD"]);
        let verified: Vec<(f64, f64)> = f[1].1.iter().map(|p| (p.epsilon, p.mean)).collect();
        assert_eq!(verified, [(0.0, 120.0), (1e-5, 190.0), (1e-4, 260.0)]);
        let csv = figures::sweep_csv(&f, Which::Centre);
        assert!(
            csv.starts_with("family,attack,epsilon,n_agents,r_c_mean,r_c_std\nBL,ATN,0,"),
            "{csv}"
        );
        assert!(csv.contains("\nBL,PGD,0.00001,1,191,0\n"), "{csv}");
    }

    #[test]
    fn a_spec_names_its_own_lines_by_groups() {
        let conds = vec![
            condition("BL", "victim", 0.0, 120.0),
            condition("BL", "hourglass", 1e-5, 276.0),
            condition("BL", "directed", 1e-4, 157.0),
            condition("BL", "verified-hourglass", 1e-5, 193.0),
            condition("BL", "pgd", 1e-5, 191.0),
            condition("OR", "victim", 0.0, 116.0),
            condition("OR", "hourglass", 1e-5, 178.0),
        ];
        let line = |legend: &str, groups: &[&str]| Line {
            legend: legend.into(),
            groups: groups.iter().map(|g| g.to_string()).collect(),
        };
        let lines = [
            line("ATN", &["hourglass", "directed"]),
            line("verified ATN", &["verified-hourglass"]),
        ];
        let f = spec_lines(&conds, &lines, Which::Centre);
        let keys: Vec<&str> = f.iter().map(|x| x.0.as_str()).collect();
        assert_eq!(
            keys,
            ["BL|ATN", "BL|verified ATN", "OR|ATN", "OR|verified ATN"]
        );
        let atn: Vec<(f64, f64)> = f[0].1.iter().map(|p| (p.epsilon, p.mean)).collect();
        assert_eq!(atn, [(0.0, 120.0), (1e-5, 276.0), (1e-4, 157.0)]);
        assert_eq!(
            f[3].1.len(),
            1,
            "OR's verified line has only its clean point"
        );
    }
}
