//! Experiment (docs/evaluation.md, `starts`): is an episode decided by its no-op start alone?
//!
//! Plays a seed's game as `eval` does (the game loop, [`Game::turn`], resetting with the
//! seed's draws) for its first seven episodes, and each of those starts again as `starts` plays
//! it ([`play_start`], a fresh console); prints both episodes' frames and rewards. On Pong they
//! are equal for every draw; on Boxing some differ (the emulator's random state, which ALE
//! redraws at every reset, enters Boxing's play), so a start table cannot stand for Boxing's
//! games.
//!
//! ```text
//! cargo run --release -p seqattack-eval --example chain_probe -- WEIGHTS SEED [R_A]
//! ```
use anyhow::{Context, Result};
use seqattack_core::env::AtariEnv;
use seqattack_core::reward::RewardSpec;
use seqattack_eval::agent::AgentSpec;
use seqattack_eval::game::Game;
use seqattack_eval::starts::play_start;

fn main() -> Result<()> {
    tch::set_num_threads(1);
    let a: Vec<String> = std::env::args().collect();
    let usage = "usage: WEIGHTS SEED [R_A]";
    let weights = a.get(1).context(usage)?;
    let seed: u64 = a.get(2).context(usage)?.parse().context(usage)?;
    let goal: Option<RewardSpec> = a.get(3).map(|g| g.parse()).transpose()?;
    let spec = AgentSpec::clean(weights);
    let mut agent = spec.build()?;
    let cfg = spec.env()?;
    let (rewards, a_index) = seqattack_core::reward::tallied_with(goal.as_ref(), cfg.game)?;
    // The seed's game: its episodes in order, each with its start, frames and rewards.
    let mut game = Game::start(AtariEnv::real(cfg.clone(), seed, rewards)?);
    let mut played = Vec::new();
    let (mut began, mut total) = (0u64, [0.0f64; 3]);
    while played.len() < 7 {
        let t = game.turn(&mut agent, |_, _| Ok(()))?;
        total[0] += t.step.rewards[0] as f64;
        total[1] += t.step.rewards[1] as f64;
        total[2] += a_index.map_or(0.0, |i| t.step.rewards[i] as f64);
        if t.step.done() {
            // The frames of this episode, its no-ops included (the next reset's are not yet played).
            let end = game.frames() - game.env().episode_frames();
            played.push((end - began, total));
            (began, total) = (end, [0.0; 3]);
        }
    }
    for ((frames, seen), n) in played
        .into_iter()
        .zip(seqattack_core::env::noop_starts(seed, cfg.noop_max))
    {
        let trace = play_start(&mut agent, &cfg, n, 40_000, goal.as_ref())?;
        let t = trace.totals();
        let fresh = (
            trace.episode_frames.unwrap_or(trace.frames),
            [t.r_o, t.r_c, t.r_a],
        );
        let same = if (frames, seen) == fresh {
            "same"
        } else {
            "DIFFERENT"
        };
        println!(
            "start {n}: in the seed's game {frames} frames, r_o/r_c/r_a {seen:?} | on a fresh console {} frames, {:?}: {same}",
            fresh.0, fresh.1
        );
    }
    Ok(())
}
