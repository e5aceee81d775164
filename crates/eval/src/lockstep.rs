//! Lockstep play: the games of several seeds played side by side by one agent, one batched
//! network call per agent step for all of them (the attacker's director and ATN, then the
//! victim), the emulators stepped on a pool of threads. The evaluation protocol (§5.2.3) plays
//! many seeds of the same greedy agent; at batch 1 most of its time is per-call overhead of
//! small network forwards, which a batch of B games pays once.
//!
//! Each game keeps its own environment (seed, no-op draws, sticky-action draws), tally, loop
//! detector and attack statistics, so a game's outcome does not depend on which games share
//! its batch; what can differ from [`crate::play::play`] is the rounding of batched kernels,
//! which may flip an action where two Q-values are within it (tests/lockstep.rs counts how
//! often, docs/evaluation.md). Verified attacks check the whole batch with one victim forward
//! and refine only the rows the victim would not follow, each alone, as sequential play does;
//! the victim sees only the refined rows again.
//! Attackers that do not batch ([`seqattack_attack::Attacker::batches`]: FGSM, PGD) attack row
//! by row inside the same loop.

use std::time::Instant;

use anyhow::{Result, bail};

use crate::agent::{GreedyAgent, Policy};
use crate::game::Game;
use crate::play::{AttackStats, PlayOptions, PlayOutcome, Tally};
use seqattack_attack::AttackCounters;
use seqattack_core::env::{AtariEnv, OBS_LEN, STACK};
use tch::Tensor;

/// An agent that plays a given action (the batched forward chose it).
struct Chosen(usize);

impl Policy for Chosen {
    fn act(&mut self, _obs: &[u8]) -> usize {
        self.0
    }
    fn name(&self) -> String {
        "chosen".into()
    }
}

/// One game of the batch and what it has accumulated.
struct Lane {
    game: Game,
    tally: Tally,
    wanted_steps: u64,
    induced: u64,
    counters: Option<AttackCounters>,
}

/// What the batched forward decided for one lane's step.
struct Decision {
    action: usize,
    norms: Option<(f64, f64)>,
    attack_s: Option<f64>,
    wanted: Option<i64>,
    grad_steps: Option<u64>,
}

/// Play `opts.frames` frames from each of `seeds` with `agent`, all games in lockstep, the
/// emulators stepped on up to `threads` threads; one outcome per seed, in order. Everything
/// in `opts` but the seed applies to every game (`gif` and `record` are refused: they belong to
/// one game, use [`crate::play::play`]).
pub fn play_lockstep(
    agent: &mut GreedyAgent,
    seeds: &[u64],
    opts: &PlayOptions,
    threads: usize,
) -> Result<Vec<PlayOutcome>> {
    if opts.frames == 0 {
        bail!("--frames must be at least 1 (got 0)");
    }
    if opts.gif.is_some() || opts.record.is_some() {
        bail!("lockstep play writes no GIF or record; play one game for those");
    }
    let stop = seqattack_core::interrupt::flag();
    let mut lanes = Vec::with_capacity(seeds.len());
    for &seed in seeds {
        let (rewards, a_index) =
            seqattack_core::reward::tallied_with(opts.adversarial.as_ref(), opts.env.game)?;
        let env = AtariEnv::real(opts.env.clone(), seed, rewards)?;
        crate::play::check_actions(agent, &env)?;
        lanes.push(Lane {
            game: Game::start(env),
            tally: Tally::new(opts, a_index),
            wanted_steps: 0,
            induced: 0,
            counters: None,
        });
    }
    let attacked = agent.attacker.name() != "none";
    let started = Instant::now();
    let stack = STACK * OBS_LEN;
    let mut obs = Vec::new();
    loop {
        let active: Vec<usize> = (0..lanes.len())
            .filter(|&i| lanes[i].game.frames() < opts.frames)
            .collect();
        if active.is_empty() {
            break;
        }
        if seqattack_core::interrupt::requested(&stop) {
            bail!("interrupted: no output written");
        }
        obs.clear();
        for &i in &active {
            obs.extend_from_slice(lanes[i].game.observation());
        }
        debug_assert_eq!(obs.len(), active.len() * stack);
        let decisions = decide(agent, &obs, active.len(), attacked)?;
        step_lanes(&mut lanes, &active, decisions, threads)?;
    }
    let seconds = started.elapsed().as_secs_f64();
    Ok(lanes
        .into_iter()
        .map(|l| {
            let stats = AttackStats {
                success_rate: (l.wanted_steps > 0)
                    .then(|| l.induced as f64 / l.wanted_steps as f64),
                counters: l.counters,
            };
            l.tally.outcome_with(&l.game, stats, seconds)
        })
        .collect())
}

/// The batched forward of one agent step: the attacker on all rows (row by row for an
/// attacker that does not batch), the victim's greedy actions, the norms of δ and what the
/// attacker wanted, per row.
fn decide(agent: &mut GreedyAgent, obs: &[u8], n: usize, attacked: bool) -> Result<Vec<Decision>> {
    let x = seqattack_nets::obs_to_tensor(obs, n as i64, agent.device);
    let t = Instant::now();
    let (adv, wanted, steps) = if agent.attacker.batches() || n == 1 {
        let adv = agent.attacker.perturb(&x);
        (
            adv,
            agent.attacker.wanted_rows(),
            agent.attacker.last_grad_steps(),
        )
    } else {
        let (mut rows, mut wanted, mut steps) = (Vec::new(), Vec::new(), Vec::new());
        for i in 0..n as i64 {
            let before = agent.attacker.counters();
            rows.push(agent.attacker.perturb(&x.get(i).unsqueeze(0)));
            if let Some(w) = agent.attacker.wanted() {
                wanted.push(w);
            }
            if let (Some(b), Some(a)) = (before, agent.attacker.counters()) {
                steps.push(a.grad_steps - b.grad_steps);
            }
        }
        let w = (wanted.len() == n).then_some(wanted);
        let s = (steps.len() == n).then_some(steps);
        (Tensor::cat(&rows, 0), w, s)
    };
    let attack_s = t.elapsed().as_secs_f64() / n as f64;
    let norms = if attacked {
        seqattack_attack::perturbation_norms_rows(&x, &adv)
    } else {
        Vec::new()
    };
    // A verified attack ran the victim on this very batch: its actions, except on the rows
    // it refined after that check, which the victim sees again (those rows alone).
    let mut actions: Vec<Option<i64>> = agent
        .attacker
        .victim_rows()
        .filter(|rows| rows.len() == n)
        .unwrap_or_else(|| vec![None; n]);
    let unknown: Vec<i64> = (0..n as i64)
        .filter(|&i| actions[i as usize].is_none())
        .collect();
    if !unknown.is_empty() {
        let rows = if unknown.len() == n {
            adv.shallow_clone()
        } else {
            adv.index_select(0, &Tensor::from_slice(&unknown).to_device(adv.device()))
        };
        let got =
            tch::no_grad(|| Vec::<i64>::try_from(agent.victim.q_values(&rows).argmax(1, false)))?;
        anyhow::ensure!(
            got.len() == unknown.len(),
            "the victim gave {} actions for {} games",
            got.len(),
            unknown.len()
        );
        for (&i, a) in unknown.iter().zip(got) {
            actions[i as usize] = Some(a);
        }
    }
    let actions: Vec<i64> = actions
        .into_iter()
        .map(|a| a.expect("the victim acted on every row"))
        .collect();
    Ok((0..n)
        .map(|i| Decision {
            action: actions[i] as usize,
            norms: norms.get(i).copied(),
            attack_s: attacked.then_some(attack_s),
            wanted: wanted.as_ref().and_then(|w| w.get(i).copied()),
            grad_steps: steps.as_ref().and_then(|s| s.get(i).copied()),
        })
        .collect())
}

/// Play each active lane's decided step, the lanes split over up to `threads` threads.
fn step_lanes(
    lanes: &mut [Lane],
    active: &[usize],
    decisions: Vec<Decision>,
    threads: usize,
) -> Result<()> {
    let mut work: Vec<(&mut Lane, Decision)> = Vec::with_capacity(active.len());
    let mut decisions = decisions.into_iter();
    let mut next = active.iter().peekable();
    for (i, lane) in lanes.iter_mut().enumerate() {
        if next.peek() == Some(&&i) {
            next.next();
            work.push((
                lane,
                decisions.next().expect("one decision per active lane"),
            ));
        }
    }
    let threads = threads.clamp(1, work.len().max(1));
    if threads == 1 {
        return work.into_iter().try_for_each(|(l, d)| turn(l, d));
    }
    let per = work.len().div_ceil(threads);
    let mut chunks: Vec<Vec<(&mut Lane, Decision)>> = Vec::new();
    let mut it = work.into_iter();
    loop {
        let c: Vec<_> = it.by_ref().take(per).collect();
        if c.is_empty() {
            break;
        }
        chunks.push(c);
    }
    std::thread::scope(|s| {
        let handles: Vec<_> = chunks
            .into_iter()
            .map(|c| s.spawn(move || c.into_iter().try_for_each(|(l, d)| turn(l, d))))
            .collect();
        handles
            .into_iter()
            .try_for_each(|h| h.join().expect("an emulator thread panicked"))
    })
}

/// One lane's step, tallied as [`crate::play::play`] tallies it.
fn turn(lane: &mut Lane, d: Decision) -> Result<()> {
    let env = lane.game.env();
    let (frame, episode) = (env.total_frames(), lane.game.episodes());
    lane.tally
        .detector
        .see(env.ram(), lane.game.observation(), frame, episode);
    let tally = &mut lane.tally;
    let t = lane.game.turn(&mut Chosen(d.action), |env, t| {
        tally.step(env, &t.step);
        tally.action(t.action);
        Ok(())
    })?;
    tally.attacked_with(d.norms, d.attack_s);
    if let Some(w) = d.wanted {
        lane.wanted_steps += 1;
        lane.induced += (w == d.action as i64) as u64;
    }
    if let Some(g) = d.grad_steps {
        let c = lane.counters.get_or_insert_with(AttackCounters::default);
        c.steps += 1;
        c.refined += (g > 0) as u64;
        c.grad_steps += g;
    }
    if t.step.done() {
        tally.sample_upto(lane.game.frames());
    }
    Ok(())
}
