//! Experiment (docs/evaluation.md, `starts`): is an episode decided by its no-op start alone?
//!
//! Plays a seed's first seven draws as `eval` does, episode after episode on one console,
//! and each draw again on a fresh console; prints both episodes' frames and rewards. On
//! Pong they are equal for every draw; on Boxing some differ (the emulator's random state,
//! which ALE redraws at every reset, enters Boxing's play), so a start table cannot stand for
//! Boxing's games.
//!
//! ```text
//! cargo run --release -p seqattack-eval --example chain_probe -- WEIGHTS SEED [R_A]
//! ```
use anyhow::{Context, Result};
use seqattack_core::env::{AtariConfig, AtariEnv, OBS_LEN, STACK};
use seqattack_core::reward::{Reward, RewardSpec};
use seqattack_eval::agent::{AgentSpec, Policy};

/// One episode from the environment's current reset: its frames and summed rewards.
fn episode(env: &mut AtariEnv, agent: &mut dyn Policy) -> (u64, Vec<f32>) {
    let mut obs = vec![0u8; STACK * OBS_LEN];
    let start = env.episode_frames();
    let mut total = vec![0.0f32; env.reward_names().len()];
    loop {
        env.observation(&mut obs);
        let s = env.step(agent.act(&obs));
        for (t, r) in total.iter_mut().zip(&s.rewards) {
            *t += r;
        }
        if s.done() {
            return (env.episode_frames() - start, total);
        }
    }
}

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
    let rewards = |c: &AtariConfig| -> Result<Vec<Box<dyn Reward>>> {
        Ok(match &goal {
            Some(g) => seqattack_core::reward::game_rewards(g, c.game)?.0,
            None => seqattack_core::reward::tallied(c.game),
        })
    };
    let mut chained = AtariEnv::real(cfg.clone(), seed, rewards(&cfg)?)?;
    for n in seqattack_core::env::noop_starts(seed, cfg.noop_max).take(7) {
        chained.reset_with_noops(n);
        let c = episode(&mut chained, &mut agent);
        let mut fresh = AtariEnv::real(cfg.clone(), 0, rewards(&cfg)?)?;
        fresh.reset_with_noops(n);
        let f = episode(&mut fresh, &mut agent);
        let same = if c == f { "same" } else { "DIFFERENT" };
        println!(
            "start {n}: in the seed's game {} frames, rewards {:?} | on a fresh console {} frames, rewards {:?}: {same}",
            c.0, c.1, f.0, f.1
        );
    }
    println!("rewards: {:?}", chained.reward_names());
    Ok(())
}
