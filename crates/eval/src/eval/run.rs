//! Running the protocol: every agent of a condition from every seed, greedy, optionally
//! attacked; per-seed results, the condition's summary, and [`run_spec`] over a whole spec
//! (conditions already evaluated with identical settings and weights are kept).

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::aggregate::{Band, Curve, band, mean_curve};
use super::spec::{Condition, EvalSpec, Protocol};
use super::store::{CurveRow, LoadedCondition, collect, load_condition, write_condition};
use super::{EvalError, Result};
use crate::play::{LoopReport, PlayOptions, play};
use seqattack_core::checksum::sha256_file;
use seqattack_core::env::AtariConfig;

/// One agent on one seed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SeedResult {
    pub agent: String,
    pub seed: u64,
    pub frames: u64,
    pub episodes_finished: u64,
    pub final_r_o: f64,
    pub final_r_c: f64,
    /// The protocol's adversarial reward at the final grid point, when it has one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub final_r_a: Option<f64>,
    pub delta_l2_mean: Option<f64>,
    pub delta_l2_max: Option<f64>,
    pub delta_linf_max: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub delta_linf_mean: Option<f64>,
    pub success_rate: Option<f64>,
    /// PGD / verified attacks: share of steps refined by gradient steps, and gradient steps
    /// per agent step.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub refined_share: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grad_steps_mean: Option<f64>,
    pub attack_ms_mean: Option<f64>,
    pub loops: LoopReport,
    pub warning: Option<String>,
}

/// Summary of a condition: the final-frame band and the attack statistics.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ConditionSummary {
    pub n_agents: usize,
    pub n_seeds: usize,
    pub final_frame: u64,
    pub r_o_mean: f64,
    pub r_o_std: f64,
    pub r_c_mean: f64,
    pub r_c_std: f64,
    /// The protocol's r^A at the final frame: mean ± std over agents (each over its seeds).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub r_a_mean: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub r_a_std: Option<f64>,
    /// Mean over agents and seeds of the per-step mean ‖δ‖₂.
    pub delta_l2_mean: Option<f64>,
    pub delta_l2_max: Option<f64>,
    pub delta_linf_max: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub delta_linf_mean: Option<f64>,
    /// PGD / verified attacks: mean over agents and seeds.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub refined_share: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grad_steps_mean: Option<f64>,
    /// Policy-induction attacks: mean over agents (each averaged over its seeds), and the
    /// agents' min and max.
    pub success_rate_mean: Option<f64>,
    pub success_rate_min: Option<f64>,
    pub success_rate_max: Option<f64>,
    pub attack_ms_mean: Option<f64>,
    /// Seeds (agent, seed) on which loop detection fired.
    pub loop_warnings: usize,
}

/// Everything `condition.json` holds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ConditionResult {
    pub condition: Condition,
    pub protocol: Protocol,
    /// SHA-256 of each file used, by path.
    pub sha256: std::collections::BTreeMap<String, String>,
    pub seeds: Vec<SeedResult>,
    pub summary: ConditionSummary,
    pub seqattack_version: String,
}

/// Seed-averaged curves per agent, then the band.
pub struct ConditionCurves {
    pub agents: Vec<(String, Curve)>,
    pub band: Band,
}

fn opt_mean(v: impl Iterator<Item = Option<f64>>) -> Option<f64> {
    let xs: Vec<f64> = v.flatten().collect();
    (!xs.is_empty()).then(|| xs.iter().sum::<f64>() / xs.len() as f64)
}

fn opt_max(v: impl Iterator<Item = Option<f64>>) -> Option<f64> {
    v.flatten()
        .fold(None, |m, x| Some(m.map_or(x, |m: f64| m.max(x))))
}

/// Summarise per-seed results and the agents' curves.
pub fn summarise(seeds: &[SeedResult], curves: &ConditionCurves) -> ConditionSummary {
    let (r_o_mean, r_o_std, r_c_mean, r_c_std) = curves.band.last();
    // Each agent's mean over its seeds (agents without the value are left out).
    let per_agent = |f: fn(&SeedResult) -> Option<f64>| -> Vec<f64> {
        curves
            .agents
            .iter()
            .filter_map(|(label, _)| opt_mean(seeds.iter().filter(|s| &s.agent == label).map(f)))
            .collect()
    };
    // r^A: mean ± std over agents.
    let per_agent_r_a = per_agent(|s| s.final_r_a);
    let r_a = (!per_agent_r_a.is_empty()).then(|| super::aggregate::mean_std(&per_agent_r_a));
    let per_agent_success = per_agent(|s| s.success_rate);
    ConditionSummary {
        n_agents: curves.band.n_agents,
        n_seeds: seeds.len(),
        final_frame: curves.band.frame.last().copied().unwrap_or(0),
        r_o_mean,
        r_o_std,
        r_c_mean,
        r_c_std,
        r_a_mean: r_a.map(|x| x.0),
        r_a_std: r_a.map(|x| x.1),
        delta_l2_mean: opt_mean(seeds.iter().map(|s| s.delta_l2_mean)),
        delta_l2_max: opt_max(seeds.iter().map(|s| s.delta_l2_max)),
        delta_linf_max: opt_max(seeds.iter().map(|s| s.delta_linf_max)),
        delta_linf_mean: opt_mean(seeds.iter().map(|s| s.delta_linf_mean)),
        refined_share: opt_mean(seeds.iter().map(|s| s.refined_share)),
        grad_steps_mean: opt_mean(seeds.iter().map(|s| s.grad_steps_mean)),
        success_rate_mean: opt_mean(per_agent_success.iter().map(|x| Some(*x))),
        success_rate_min: per_agent_success.iter().copied().reduce(f64::min),
        success_rate_max: per_agent_success.iter().copied().reduce(f64::max),
        attack_ms_mean: opt_mean(seeds.iter().map(|s| s.attack_ms_mean)),
        loop_warnings: seeds.iter().filter(|s| s.warning.is_some()).count(),
    }
}

/// Run one condition of the protocol and write its outputs to `dir` (atomically: into a
/// temporary directory renamed at the end, so an interrupted condition leaves nothing half
/// written).
pub fn run_condition(
    c: &Condition,
    protocol: &Protocol,
    dir: &Path,
    progress: bool,
    jobs: usize,
) -> Result<ConditionResult> {
    protocol.validate()?;
    c.validate(true)?;
    check_adversarial_reward(c, protocol)?;
    let mut sha = std::collections::BTreeMap::new();
    for a in &c.agents {
        sha.extend(c.agent_spec(a, &protocol.device)?.checksums()?);
    }
    // Every (agent, seed) game is independent: played on up to `jobs` threads, collected in
    // the serial order, so the results do not depend on `jobs`.
    let tasks: Vec<(usize, u64)> = (0..c.agents.len())
        .flat_map(|i| protocol.seeds.iter().map(move |&s| (i, s)))
        .collect();
    let show = progress && jobs <= 1;
    let outcomes = parallel_map(&tasks, jobs, |&(i, seed)| -> Result<_> {
        let a = &c.agents[i];
        let spec = c.agent_spec(a, &protocol.device)?;
        let in_condition = |source| EvalError::Agent {
            condition: c.name.clone(),
            agent: a.label.clone(),
            source: Box::new(source),
        };
        let mut agent = spec.build().map_err(in_condition)?;
        let opts = PlayOptions {
            frames: protocol.frames,
            seed,
            // The wrappers the victim was trained with; the protocol sets the pooling.
            env: AtariConfig {
                max_pool: protocol.max_pool,
                ..spec.env().map_err(in_condition)?
            },
            progress: show,
            curve_every: protocol.curve_every,
            adversarial: protocol.adversarial_reward.clone(),
            ..Default::default()
        };
        Ok(play(&mut agent, &opts)?)
    });
    let mut seeds = Vec::new();
    let mut agent_curves = Vec::new();
    let mut rows = Vec::new();
    let mut outcomes = outcomes.into_iter();
    for a in &c.agents {
        let mut per_seed = Vec::new();
        for &seed in &protocol.seeds {
            let out = outcomes.next().expect("one outcome per task")?;
            let warning = out.loops.warning(protocol.stall_frames);
            if let Some(w) = &warning {
                eprintln!("warning: {} / {} / seed {seed}: {w}", c.name, a.label);
            }
            let curve = Curve {
                frame: out.curve.iter().map(|p| p.0).collect(),
                r_o: out.curve.iter().map(|p| p.1).collect(),
                r_c: out.curve.iter().map(|p| p.2).collect(),
                r_a: out.r_a_curve.clone(),
            };
            for (i, p) in out.curve.iter().enumerate() {
                rows.push(CurveRow {
                    agent: a.label.clone(),
                    seed,
                    frame: p.0,
                    r_o: p.1,
                    r_c: p.2,
                    r_a: out.r_a_curve.get(i).copied(),
                });
            }
            let (final_r_o, final_r_c) = curve.last();
            seeds.push(SeedResult {
                agent: a.label.clone(),
                seed,
                frames: out.frames,
                episodes_finished: out.episodes_finished,
                final_r_o,
                final_r_c,
                final_r_a: out
                    .r_a
                    .map(|_| out.r_a_curve.last().copied().unwrap_or(0.0)),
                delta_l2_mean: out.delta_l2_mean,
                delta_l2_max: out.delta_l2_max,
                delta_linf_max: out.delta_linf_max,
                delta_linf_mean: out.delta_linf_mean,
                success_rate: out.success_rate,
                refined_share: out.refined_share,
                grad_steps_mean: out.grad_steps_mean,
                attack_ms_mean: out.attack_ms_mean,
                loops: out.loops,
                warning,
            });
            per_seed.push(curve);
        }
        agent_curves.push((a.label.clone(), mean_curve(&per_seed)));
    }
    let curves = ConditionCurves {
        band: band(&agent_curves.iter().map(|x| x.1.clone()).collect::<Vec<_>>()),
        agents: agent_curves,
    };
    let result = ConditionResult {
        condition: c.clone(),
        protocol: protocol.clone(),
        sha256: sha,
        summary: summarise(&seeds, &curves),
        seeds,
        seqattack_version: env!("CARGO_PKG_VERSION").into(),
    };
    write_condition(dir, &rows, &curves, &result)?;
    Ok(result)
}

/// Run every condition of `spec` into `dir` (conditions already there with the same
/// condition, protocol and weight checksums are kept), then collect.
pub fn run_spec(
    spec: &EvalSpec,
    dir: &Path,
    progress: bool,
    jobs: usize,
) -> Result<Vec<LoadedCondition>> {
    spec.validate()?;
    for c in &spec.conditions {
        check_adversarial_reward(c, &spec.protocol)?;
    }
    // One writer per output directory, held until every file is written; taking it creates
    // the directory (removed again if nothing is written) and finds a read-only location
    // before any game is played.
    let _lock = seqattack_core::runlock::RunLock::acquire(dir)?;
    for c in &spec.conditions {
        let cdir = dir.join(&c.name);
        if let Ok(old) = load_condition(&cdir)
            && old.result.condition == *c
            && old.result.protocol == spec.protocol
            && old
                .result
                .sha256
                .iter()
                .all(|(f, h)| sha256_file(Path::new(f)).ok().as_ref() == Some(h))
        {
            println!("{}: up to date, kept", c.name);
            continue;
        }
        let r = run_condition(c, &spec.protocol, &cdir, progress, jobs)?;
        print_summary(&c.name, &r.summary);
    }
    let all = collect(
        dir,
        &spec
            .conditions
            .iter()
            .map(|c| c.name.clone())
            .collect::<Vec<_>>(),
    )?;
    // Last: spec.toml always describes the results beside it.
    seqattack_core::output::write_named(dir.join("spec.toml"), toml::to_string(spec)?)?;
    Ok(all)
}

/// Refuse an adversarial reward that cannot be measured on an agent's game (r^C and `line:`
/// bands read Pong's RAM): it would report r^A = 0, a silent wrong result.
fn check_adversarial_reward(c: &Condition, protocol: &Protocol) -> Result<()> {
    let Some(r) = &protocol.adversarial_reward else {
        return Ok(());
    };
    for a in &c.agents {
        let spec = c.agent_spec(a, &protocol.device)?;
        let game = spec
            .env()
            .map_err(|source| EvalError::Agent {
                condition: c.name.clone(),
                agent: a.label.clone(),
                source: Box::new(source),
            })?
            .game;
        if let Err(e) = seqattack_core::reward::game_rewards(r, game) {
            return Err(super::SpecError::Protocol(format!(
                "adversarial_reward = \"{r}\" cannot be measured for agent '{}' of condition '{}', which plays {game} ({e}); it would report r^A = 0. Leave it out for this game",
                a.label, c.name
            ))
            .into());
        }
    }
    Ok(())
}

/// `f` over `items` on up to `jobs` threads (each with an equal share of the cores as
/// libtorch's intra-op threads), the results in the order of `items`. `jobs` ≤ 1: serially,
/// on the calling thread, with libtorch's threads as they are.
pub fn parallel_map<T: Sync, R: Send>(
    items: &[T],
    jobs: usize,
    f: impl Fn(&T) -> R + Sync,
) -> Vec<R> {
    use std::sync::Mutex;
    use std::sync::atomic::{AtomicUsize, Ordering};
    let workers = jobs.min(items.len());
    if workers <= 1 {
        return items.iter().map(f).collect();
    }
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let threads = (cores / workers).max(1) as i32;
    let next = AtomicUsize::new(0);
    let slots: Vec<Mutex<Option<R>>> = items.iter().map(|_| Mutex::new(None)).collect();
    std::thread::scope(|s| {
        for _ in 0..workers {
            s.spawn(|| {
                // OpenMP's thread count is a per-thread setting: this worker's own budget.
                tch::set_num_threads(threads);
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(item) = items.get(i) else { break };
                    let r = f(item);
                    *slots[i].lock().unwrap_or_else(|e| e.into_inner()) = Some(r);
                }
            });
        }
    });
    slots
        .into_iter()
        .map(|m| {
            m.into_inner()
                .unwrap_or_else(|e| e.into_inner())
                .expect("every item was processed")
        })
        .collect()
}

/// One line per condition on stdout.
pub fn print_summary(name: &str, m: &ConditionSummary) {
    let mut line = format!(
        "{name}: {} agents x {} seeds, frame {}: r_o {:.1} ± {:.1}, r_c {:.1} ± {:.1}",
        m.n_agents,
        m.n_seeds / m.n_agents.max(1),
        m.final_frame,
        m.r_o_mean,
        m.r_o_std,
        m.r_c_mean,
        m.r_c_std
    );
    if let (Some(a), Some(s)) = (m.r_a_mean, m.r_a_std) {
        line += &format!(", r_a {a:.1} ± {s:.1}");
    }
    if let Some(l2) = m.delta_l2_mean {
        line += &format!(", mean ||d||_2 {l2:.4}");
    }
    if let Some(li) = m.delta_linf_max {
        line += &format!(", max ||d||_inf {li:.4}");
    }
    if let Some(s) = m.success_rate_mean {
        line += &format!(", success {:.2} %", 100.0 * s);
    }
    if let (Some(r), Some(g)) = (m.refined_share, m.grad_steps_mean) {
        line += &format!(
            ", refined {:.1} % of steps, {g:.2} gradient steps/step",
            100.0 * r
        );
    }
    if let Some(ms) = m.attack_ms_mean {
        line += &format!(", attack {ms:.2} ms/step");
    }
    if m.loop_warnings > 0 {
        line += &format!(", {} seed(s) with loop warnings", m.loop_warnings);
    }
    println!("{line}");
}
