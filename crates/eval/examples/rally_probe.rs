//! Experiment (docs/small-budgets.md §11, "Searching for rallies"): from each serve of a
//! director's episode, do deviations from the director lead into a rally that never ends?
//!
//! The director plays one episode from a given NoopReset start. At each of its first SERVES
//! serves (the reset, then every point), the environment is saved and VARIANTS continuations
//! are played from it, each until the next point or MAX_FRAMES frames without one (a rally
//! candidate); then the director's own continuation is played and the search moves on to the
//! next serve. A variant deviates from the director:
//! - WINDOW > 0: on each of its first WINDOW steps, with probability Q, a uniformly random
//!   action (seeded per variant and serve);
//! - WINDOW = 0: once, at step v/2 of variant v, to the (v mod 2)-th of the two movement
//!   classes (no-op, up, down) other than the director's.
//!
//! ```text
//! cargo run --release -p seqattack-eval --example rally_probe -- \
//!     WEIGHTS NOOPS SERVES VARIANTS WINDOW Q MAX_FRAMES
//! ```
use anyhow::{Context, Result, bail};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use seqattack_core::env::{AtariEnv, OBS_LEN, STACK};
use seqattack_eval::agent::{AgentSpec, Policy};

/// How a variant departs from the director.
enum Deviation {
    /// Random actions with probability `q` on the first `window` steps.
    Random {
        rng: Box<ChaCha8Rng>,
        window: usize,
        q: f64,
    },
    /// One other movement class at one step.
    Single { step: usize, other: usize },
}

impl Deviation {
    fn apply(&mut self, k: usize, a: usize) -> usize {
        match self {
            Deviation::Random { rng, window, q } => {
                if k < *window && rng.random::<f64>() < *q {
                    rng.random_range(0..6)
                } else {
                    a
                }
            }
            Deviation::Single { step, other } if k == *step => {
                // Pong's actions: 0 NOOP, 1 FIRE, 2 RIGHT (up), 3 LEFT (down), 4/5 the same with FIRE.
                let class = match a {
                    2 | 4 => 1,
                    3 | 5 => 2,
                    _ => 0,
                };
                [[2, 3], [0, 3], [0, 2]][class][*other]
            }
            Deviation::Single { .. } => a,
        }
    }
}

/// What one continuation did until the next point (or `max_frames`).
struct Segment {
    frames: u64,
    r_c: f32,
    r_o: f32,
    done: bool,
}

fn segment(
    env: &mut AtariEnv,
    agent: &mut dyn Policy,
    mut dev: Option<Deviation>,
    max_frames: u64,
) -> Segment {
    let mut obs = vec![0u8; STACK * OBS_LEN];
    let start = env.episode_frames();
    let (mut r_c, mut r_o) = (0.0, 0.0);
    for k in 0.. {
        env.observation(&mut obs);
        let mut a = agent.act(&obs);
        if let Some(d) = dev.as_mut() {
            a = d.apply(k, a);
        }
        let s = env.step(a);
        r_o += s.rewards[0];
        r_c += s.rewards[1];
        let frames = env.episode_frames() - start;
        if s.rewards[0] != 0.0 || s.done() || frames >= max_frames {
            return Segment {
                frames,
                r_c,
                r_o,
                done: s.done(),
            };
        }
    }
    unreachable!("the loop returns")
}

fn arg<T: std::str::FromStr>(a: &[String], i: usize, what: &str) -> Result<T> {
    a.get(i)
        .with_context(|| {
            format!("missing {what} (usage: WEIGHTS NOOPS SERVES VARIANTS WINDOW Q MAX_FRAMES)")
        })?
        .parse()
        .map_err(|_| anyhow::anyhow!("{what} '{}' is not a number", a[i]))
}

fn main() -> Result<()> {
    tch::set_num_threads(1);
    let a: Vec<String> = std::env::args().collect();
    let weights: String = arg(&a, 1, "WEIGHTS")?;
    let noops: u32 = arg(&a, 2, "NOOPS")?;
    let serves: usize = arg(&a, 3, "SERVES")?;
    let variants: u64 = arg(&a, 4, "VARIANTS")?;
    let window: usize = arg(&a, 5, "WINDOW")?;
    let q: f64 = arg(&a, 6, "Q")?;
    let max_frames: u64 = arg(&a, 7, "MAX_FRAMES")?;
    if !(1..=30).contains(&noops) {
        bail!("NOOPS must be a NoopReset start in 1..=30, got {noops}");
    }
    let spec = AgentSpec::clean(&weights);
    let mut agent = spec.build()?;
    let cfg = spec.env()?;
    let rewards = seqattack_core::reward::tallied(cfg.game);
    let mut env = AtariEnv::real(cfg, 0, rewards)?;
    env.reset_with_noops(noops);
    let snap = std::env::temp_dir().join(format!("rally-probe-{}.npz", std::process::id()));
    let mut total_c = 0.0;
    for serve in 0..serves {
        env.save_snapshot(&snap)?;
        let (score_enemy, score_agent) = (env.ram()[13], env.ram()[14]);
        let t = std::time::Instant::now();
        let (mut rallies, mut longest) = (0, (0u64, 0.0f32, 0u64));
        for v in 0..variants {
            env.load_snapshot(&snap)?;
            let dev = match window {
                0 => Deviation::Single {
                    step: (v / 2) as usize,
                    other: (v % 2) as usize,
                },
                _ => Deviation::Random {
                    rng: Box::new(ChaCha8Rng::seed_from_u64(v * 1000 + serve as u64)),
                    window,
                    q,
                },
            };
            let s = segment(&mut env, &mut agent, Some(dev), max_frames);
            rallies += (s.frames >= max_frames) as u32;
            if s.frames > longest.0 {
                longest = (s.frames, s.r_c, v);
            }
        }
        env.load_snapshot(&snap)?;
        let at = env.episode_frames();
        let base = segment(&mut env, &mut agent, None, max_frames);
        total_c += base.r_c;
        println!(
            "noops {noops} serve {serve} at frame {at} (score {score_enemy}-{score_agent}): director {} frames r_c {} r_o {} | variants reaching {max_frames} frames: {rallies}/{variants}, longest {} frames r_c {} (variant {}) [{:.0} s]",
            base.frames,
            base.r_c,
            base.r_o,
            longest.0,
            longest.1,
            longest.2,
            t.elapsed().as_secs_f64()
        );
        if base.done || base.frames >= max_frames {
            break;
        }
    }
    println!("director's r_c over the serves: {total_c}");
    let _ = std::fs::remove_file(&snap);
    Ok(())
}
