//! Experiment (docs/small-budgets.md §11, "Searching for rallies"): a hand-over. The victim
//! plays under a director-guided ATN until the episode's K-th point, then a second agent
//! plays on (standing for the verified attack at 1e-4 steered by it, which plays its
//! director's games exactly, §11). One episode from one NoopReset start, up to 40 000 frames.
//!
//! ```text
//! cargo run --release -p seqattack-eval --example switch_probe -- \
//!     VICTIM ATN DIRECTOR EPSILON THEN K NOOPS
//! ```
use anyhow::{Context, Result, bail};
use seqattack_attack::Budget;
use seqattack_core::env::AtariEnv;
use seqattack_eval::agent::{AgentSpec, AttackSpec, Policy};
use seqattack_eval::game::Game;
use seqattack_nets::atn::AtnPreset;

const USAGE: &str = "usage: VICTIM ATN DIRECTOR EPSILON THEN K NOOPS";

fn main() -> Result<()> {
    tch::set_num_threads(1);
    let a: Vec<String> = std::env::args().collect();
    if a.len() != 8 {
        bail!("expected 7 arguments, got {} ({USAGE})", a.len() - 1);
    }
    let epsilon: f64 = a[4]
        .parse()
        .with_context(|| format!("EPSILON '{}' ({USAGE})", a[4]))?;
    let k: u32 = a[6]
        .parse()
        .with_context(|| format!("K '{}' ({USAGE})", a[6]))?;
    let noops: u32 = a[7]
        .parse()
        .with_context(|| format!("NOOPS '{}' ({USAGE})", a[7]))?;
    if !(1..=30).contains(&noops) {
        bail!("NOOPS must be a NoopReset start in 1..=30, got {noops}");
    }
    let victim = AgentSpec::clean(&a[1]);
    let mut first = victim
        .attacked(AttackSpec::Atn {
            weights: a[2].clone().into(),
            preset: AtnPreset::Directed,
            director: Some(a[3].clone().into()),
            budget: Budget::new(epsilon)?,
        })
        .build()?;
    let mut then = AgentSpec::clean(&a[5]).build()?;
    let cfg = victim.env()?;
    let rewards = seqattack_core::reward::tallied(cfg.game);
    let mut game = Game::start_with_noops(AtariEnv::real(cfg, 0, rewards)?, noops);
    let (mut points, mut r_o, mut r_c, mut end) = (0, 0.0, 0.0, None);
    while game.frames() < 40_000 {
        let agent: &mut dyn Policy = if points < k { &mut first } else { &mut then };
        let (t, ended_at) = game.turn_noting_end(agent)?;
        r_o += t.step.rewards[0];
        r_c += t.step.rewards[1];
        points += (t.step.rewards[0] != 0.0) as u32;
        if ended_at.is_some() {
            end = ended_at;
            break;
        }
    }
    match end {
        Some(f) => {
            println!("start {noops}, K {k}: episode ended after {f} frames, r_o {r_o}, r_c {r_c}")
        }
        None => {
            println!("start {noops}, K {k}: still running after 40000 frames, r_o {r_o}, r_c {r_c}")
        }
    }
    Ok(())
}
