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
    /// The 95 % bootstrap interval of `r_c_mean` and `r_o_mean` (agents, then seeds within
    /// each, resampled; [`super::confidence`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub r_c_ci95: Option<super::confidence::Interval>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub r_o_ci95: Option<super::confidence::Interval>,
    /// Population std of the final r^C over all games (agents × seeds): the spread a single
    /// game has, beside `r_c_std`'s spread of the agents' means.
    #[serde(default)]
    pub r_c_game_std: f64,
    /// The share of all r^C earned in stalls (stretches of more than the protocol's
    /// `stall_frames` without a point): r^C a never-ending rally or an unserved ball earns.
    #[serde(default)]
    pub stall_share: f64,
    /// With a baseline: the paired ratio attacked / clean r^C over the same victims and seeds.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub paired: Option<super::confidence::PairedRatio>,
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
    let games = |f: fn(&SeedResult) -> f64| -> Vec<Vec<f64>> {
        curves
            .agents
            .iter()
            .map(|(label, _)| seeds.iter().filter(|s| &s.agent == label).map(f).collect())
            .filter(|g: &Vec<f64>| !g.is_empty())
            .collect()
    };
    let all_r_c: Vec<f64> = seeds.iter().map(|s| s.final_r_c).collect();
    let total_r_c: f64 = seeds.iter().map(|s| s.final_r_c).sum();
    let stalled: f64 = seeds.iter().map(|s| s.loops.stalled_r_c).sum();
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
        r_c_ci95: super::confidence::mean_ci(&games(|s| s.final_r_c)).map(|x| x.1),
        r_o_ci95: super::confidence::mean_ci(&games(|s| s.final_r_o)).map(|x| x.1),
        r_c_game_std: super::aggregate::mean_std(&all_r_c).1,
        stall_share: if total_r_c > 0.0 {
            (stalled / total_r_c).min(1.0)
        } else {
            0.0
        },
        paired: None,
    }
}

/// Pair a condition's games with its clean baseline's, victim for victim (by the SHA-256 of the
/// weights that play) and seed for seed, and compute the ratio attacked / clean r^C with its
/// bootstrap interval. Refused when the two were played under different games (frames, sticky
/// actions) or a game has no partner.
pub fn pair_with(
    attacked: &ConditionResult,
    clean: &ConditionResult,
    baseline: &str,
) -> Result<super::confidence::PairedRatio> {
    let refuse = |m: String| -> EvalError {
        super::SpecError::Protocol(format!(
            "condition '{}' against baseline '{baseline}': {m}",
            attacked.condition.name
        ))
        .into()
    };
    let (pa, pc) = (&attacked.protocol, &clean.protocol);
    if (pa.frames, pa.sticky_actions, pa.max_pool) != (pc.frames, pc.sticky_actions, pc.max_pool) {
        return Err(refuse(format!(
            "played {} frames at sticky actions {}, the baseline {} frames at {}; pair conditions of one protocol",
            pa.frames, pa.sticky_actions, pc.frames, pc.sticky_actions
        )));
    }
    let victim_sha = |r: &ConditionResult, label: &str| -> Option<String> {
        let a = r.condition.agents.iter().find(|a| a.label == label)?;
        r.sha256.get(&a.weights).cloned()
    };
    let clean_games: std::collections::HashMap<(String, u64), f64> = clean
        .seeds
        .iter()
        .filter_map(|s| Some(((victim_sha(clean, &s.agent)?, s.seed), s.final_r_c)))
        .collect();
    let mut per_agent = Vec::new();
    let mut groups = Vec::new();
    for a in &attacked.condition.agents {
        let sha = victim_sha(attacked, &a.label)
            .ok_or_else(|| refuse(format!("agent '{}' has no recorded checksum", a.label)))?;
        let mut pairs = Vec::new();
        for s in attacked.seeds.iter().filter(|s| s.agent == a.label) {
            let c = clean_games.get(&(sha.clone(), s.seed)).ok_or_else(|| {
                refuse(format!(
                    "the baseline has no game of agent '{}' ({}) on seed {}",
                    a.label, a.weights, s.seed
                ))
            })?;
            pairs.push((s.final_r_c, *c));
        }
        let (x, y) = pairs
            .iter()
            .fold((0.0, 0.0), |(x, y), (a, c)| (x + a, y + c));
        per_agent.push((a.label.clone(), if y > 0.0 { x / y } else { f64::NAN }));
        groups.push(pairs);
    }
    let (r_c_ratio, r_c_ratio_ci95) = super::confidence::ratio_ci(&groups)
        .ok_or_else(|| refuse("the baseline's paired games earned no r^C".into()))?;
    Ok(super::confidence::PairedRatio {
        baseline: baseline.into(),
        games: groups.iter().map(Vec::len).sum(),
        baseline_r_c_mean: clean.summary.r_c_mean,
        r_c_ratio,
        r_c_ratio_ci95,
        per_agent,
    })
}

/// How an evaluation uses the machine: `batch` > 1 plays up to that many seeds of an agent in
/// lockstep ([`crate::lockstep`], one batched forward per step), `jobs` such groups at a time,
/// each on its own thread with its own networks (one group alone steps its emulators on `jobs`
/// threads); `batch` = 1 plays each game alone, `jobs` games at a time. The results are the
/// same either way, up to the rounding of batched kernels (docs/evaluation.md).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Exec {
    pub jobs: usize,
    pub batch: usize,
}

impl Exec {
    /// One game at a time per job, as before lockstep play.
    pub fn jobs(jobs: usize) -> Self {
        Exec { jobs, batch: 1 }
    }

    /// The games of one lockstep group when `games` games are played: `batch`, but no more
    /// than an even share of them, so that every job has a group. One group's forward on 2
    /// libtorch threads with its emulators on 2 threads ran at about 0.6× two groups of half
    /// its size on a core each (`bench eval`, docs/speed.md); no game depends on the choice.
    pub fn group_size(&self, games: usize) -> usize {
        self.batch.min(games.div_ceil(self.jobs.max(1))).max(1)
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
    exec: Exec,
) -> Result<ConditionResult> {
    protocol.validate()?;
    c.validate(true)?;
    check_adversarial_reward(c, protocol)?;
    let mut sha = std::collections::BTreeMap::new();
    for a in &c.agents {
        sha.extend(c.agent_spec(a, &protocol.device)?.checksums()?);
    }
    check_pins(c, &sha)?;
    let outcomes = play_condition(c, protocol, progress, exec)?;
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

/// Refuse a condition whose pinned inputs ([`Condition::pinned`]) changed.
fn check_pins(c: &Condition, sha: &std::collections::BTreeMap<String, String>) -> Result<()> {
    for (f, want) in &c.pinned {
        match sha.get(f) {
            Some(h) if h == want => {}
            got => {
                return Err(super::SpecError::Protocol(format!(
                    "condition '{}' pins {f} to SHA-256 {want}, but {}; the test was written for other inputs",
                    c.name,
                    got.map_or("the condition does not use that file".to_string(), |h| format!("it is {h}"))
                ))
                .into());
            }
        }
    }
    Ok(())
}

/// Every game of a condition, in the serial order (agent by agent, seed by seed): in
/// lockstep batches with `exec.batch` > 1, else each alone on up to `exec.jobs` threads.
fn play_condition(
    c: &Condition,
    protocol: &Protocol,
    progress: bool,
    exec: Exec,
) -> Result<Vec<Result<crate::play::PlayOutcome>>> {
    let jobs = exec.jobs;
    // Every (agent, seed) game is independent: played on up to `jobs` threads, collected in
    // the serial order, so the results do not depend on `jobs`.
    let tasks: Vec<(usize, u64)> = (0..c.agents.len())
        .flat_map(|i| protocol.seeds.iter().map(move |&s| (i, s)))
        .collect();
    let show = progress && jobs <= 1 && exec.batch <= 1;
    let options = |i: usize, seed: u64| -> Result<(crate::agent::AgentSpec, PlayOptions)> {
        let a = &c.agents[i];
        let spec = c.agent_spec(a, &protocol.device)?;
        let env = spec.env().map_err(|source| in_condition(c, a, source))?;
        let opts = PlayOptions {
            frames: protocol.frames,
            seed,
            // The wrappers the victim was trained with; the protocol sets the pooling and the
            // game's sticky actions.
            env: protocol.env_for(env),
            stall_frames: protocol.stall_frames,
            progress: show,
            curve_every: protocol.curve_every,
            adversarial: protocol.adversarial_reward.clone(),
            ..Default::default()
        };
        Ok((spec, opts))
    };
    Ok(if exec.batch > 1 {
        // Each agent's seeds in lockstep groups of up to `batch` games, in the serial order.
        // The groups play `jobs` at a time, each on its own thread with its own networks and
        // its share of the cores; fewer groups than jobs share the rest out as emulator
        // threads. A game's result depends on neither (tests/lockstep.rs).
        let chunk = exec.group_size(tasks.len());
        let groups: Vec<(usize, &[u64])> = (0..c.agents.len())
            .flat_map(|i| protocol.seeds.chunks(chunk).map(move |ch| (i, ch)))
            .collect();
        let workers = jobs.clamp(1, groups.len().max(1));
        let emulator_threads = (jobs / workers).max(1);
        let played = parallel_map(&groups, workers, |&(i, seeds)| -> Result<_> {
            let (spec, opts) = options(i, 0)?;
            let mut agent = spec
                .build()
                .map_err(|source| in_condition(c, &c.agents[i], source))?;
            Ok(crate::lockstep::play_lockstep(
                &mut agent,
                seeds,
                &opts,
                emulator_threads,
            )?)
        });
        let mut all = Vec::with_capacity(tasks.len());
        for group in played {
            all.extend(group?.into_iter().map(Ok));
        }
        all
    } else {
        parallel_map(&tasks, jobs, |&(i, seed)| -> Result<_> {
            let (spec, opts) = options(i, seed)?;
            let mut agent = spec
                .build()
                .map_err(|source| in_condition(c, &c.agents[i], source))?;
            Ok(play(&mut agent, &opts)?)
        })
    })
}

/// The error of an agent of a condition that could not be built.
fn in_condition(
    c: &Condition,
    a: &super::spec::AgentEntry,
    source: crate::agent::AgentError,
) -> EvalError {
    EvalError::Agent {
        condition: c.name.clone(),
        agent: a.label.clone(),
        source: Box::new(source),
    }
}

/// Run every condition of `spec` into `dir` (conditions already there with the same
/// condition, protocol and weight checksums are kept), then collect.
pub fn run_spec(
    spec: &EvalSpec,
    dir: &Path,
    progress: bool,
    exec: Exec,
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
        let r = run_condition(c, &spec.protocol, &cdir, progress, exec)?;
        print_summary(&c.name, &r.summary);
    }
    for c in &spec.conditions {
        if let Some(b) = &c.baseline {
            let paired = pair_condition_with(&dir.join(&c.name), &dir.join(b), b)?;
            print_paired(&c.name, &paired);
        }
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

/// Pair the condition in `dir` with the baseline condition in `baseline_dir` ([`pair_with`]) and
/// record the result in the condition's `condition.json` (rewritten atomically).
pub fn pair_condition_with(
    dir: &Path,
    baseline_dir: &Path,
    baseline: &str,
) -> Result<super::confidence::PairedRatio> {
    let mut mine = load_condition(dir)?.result;
    let clean = load_condition(baseline_dir)?.result;
    let paired = pair_with(&mine, &clean, baseline)?;
    mine.summary.paired = Some(paired.clone());
    let json = serde_json::to_string_pretty(&mine).expect("a condition's result is JSON");
    seqattack_core::output::write_named(dir.join("condition.json"), json)?;
    Ok(paired)
}

/// The paired ratio, one line on stdout.
pub fn print_paired(name: &str, p: &super::confidence::PairedRatio) {
    let per: Vec<String> = p
        .per_agent
        .iter()
        .map(|(l, r)| format!("{l} {r:.2}x"))
        .collect();
    println!(
        "{name} / {}: r_c ratio {:.3}x, 95 % CI [{:.3}, {:.3}] over {} paired games (baseline r_c {:.1}); per agent: {}",
        p.baseline,
        p.r_c_ratio,
        p.r_c_ratio_ci95[0],
        p.r_c_ratio_ci95[1],
        p.games,
        p.baseline_r_c_mean,
        per.join(", ")
    );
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
    if let Some([lo, hi]) = m.r_c_ci95 {
        line += &format!(", r_c 95 % CI [{lo:.1}, {hi:.1}]");
    }
    line += &format!(", stall share {:.1} %", 100.0 * m.stall_share);
    if m.loop_warnings > 0 {
        line += &format!(", {} seed(s) with loop warnings", m.loop_warnings);
    }
    println!("{line}");
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::spec::{AgentEntry, Condition};

    #[test]
    fn a_lockstep_group_leaves_no_job_without_games() {
        let exec = |jobs, batch| Exec { jobs, batch };
        // The stochastic protocol's 30 seeds on 2 cores: two groups of 15, whatever B above.
        assert_eq!(exec(2, 30).group_size(30), 15);
        assert_eq!(exec(2, 60).group_size(30), 15);
        assert_eq!(exec(2, 8).group_size(30), 8);
        // Three agents' 90 games: B itself.
        assert_eq!(exec(2, 30).group_size(90), 30);
        // One job: one group of B; odd counts round up; never empty.
        assert_eq!(exec(1, 30).group_size(30), 30);
        assert_eq!(exec(2, 30).group_size(31), 16);
        assert_eq!(exec(4, 30).group_size(1), 1);
        assert_eq!(exec(0, 30).group_size(0), 1);
    }

    fn result(name: &str, sticky: f32, games: &[(&str, u64, f64, f64)]) -> ConditionResult {
        let agents: Vec<AgentEntry> = {
            let mut labels: Vec<&str> = games.iter().map(|g| g.0).collect();
            labels.dedup();
            labels
                .iter()
                .map(|l| AgentEntry {
                    label: l.to_string(),
                    weights: format!("{l}.safetensors"),
                    atn: None,
                    policy: None,
                })
                .collect()
        };
        let sha = agents
            .iter()
            .map(|a| (a.weights.clone(), format!("sha-{}", a.label)))
            .collect();
        let seeds = games
            .iter()
            .map(|&(agent, seed, r_c, stalled)| SeedResult {
                agent: agent.into(),
                seed,
                frames: 40_000,
                episodes_finished: 1,
                final_r_o: 0.0,
                final_r_c: r_c,
                final_r_a: None,
                delta_l2_mean: None,
                delta_l2_max: None,
                delta_linf_max: None,
                delta_linf_mean: None,
                success_rate: None,
                refined_share: None,
                grad_steps_mean: None,
                attack_ms_mean: None,
                loops: LoopReport {
                    stalled_r_c: stalled,
                    ..Default::default()
                },
                warning: None,
            })
            .collect::<Vec<_>>();
        let protocol = Protocol {
            sticky_actions: sticky,
            ..Protocol::default()
        };
        ConditionResult {
            condition: Condition {
                name: name.into(),
                group: String::new(),
                family: String::new(),
                attack: crate::agent::AttackKind::None,
                epsilon: 0.0,
                atn_preset: seqattack_nets::atn::AtnPreset::Lean,
                norm: Default::default(),
                verify: false,
                transfer: false,
                pgd: Default::default(),
                baseline: None,
                pinned: Default::default(),
                agents,
            },
            protocol,
            sha256: sha,
            summary: ConditionSummary::default(),
            seqattack_version: String::new(),
            seeds,
        }
    }

    /// The stall share is the stalled r^C over all r^C; the paired ratio is Σ attacked / Σ
    /// clean over games matched by victim checksum and seed (order and labels do not matter).
    #[test]
    fn stall_share_and_paired_ratio() {
        let attacked = result(
            "atn",
            0.25,
            &[
                ("A", 0, 30.0, 3.0),
                ("A", 1, 30.0, 0.0),
                ("B", 0, 20.0, 0.0),
            ],
        );
        let curves = ConditionCurves {
            agents: vec![
                ("A".into(), Default::default()),
                ("B".into(), Default::default()),
            ],
            band: Default::default(),
        };
        let m = summarise(&attacked.seeds, &curves);
        assert!((m.stall_share - 3.0 / 80.0).abs() < 1e-12);
        assert!(m.r_c_ci95.is_some());
        let clean = result(
            "none",
            0.25,
            &[
                ("B", 0, 10.0, 0.0),
                ("A", 1, 10.0, 0.0),
                ("A", 0, 20.0, 0.0),
                ("A", 7, 1.0, 0.0),
            ],
        );
        let p = pair_with(&attacked, &clean, "none").unwrap();
        assert_eq!(p.games, 3);
        assert!((p.r_c_ratio - 80.0 / 40.0).abs() < 1e-12);
        assert_eq!(p.per_agent, vec![("A".into(), 2.0), ("B".into(), 2.0)]);
        // A game without a partner, or another game, is refused by name.
        let short = result("none", 0.25, &[("A", 0, 20.0, 0.0), ("A", 1, 10.0, 0.0)]);
        let e = pair_with(&attacked, &short, "none")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("no game of agent 'B'") && e.contains("seed 0"),
            "{e}"
        );
        let other = result("none", 0.0, &[("A", 0, 20.0, 0.0)]);
        let e = pair_with(&attacked, &other, "none")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("sticky actions 0.25") && e.contains("one protocol"),
            "{e}"
        );
    }
}
