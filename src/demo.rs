//! `seqattack demo`: the main job on the shipped default. The shipped victim plays a real game
//! clean (a GIF of it), then under the shipped attack (its objective and director from the
//! `atn.toml` beside it), and a side-by-side GIF shows both with the perturbation. Pong (the
//! paper's game, r^A = r^C) by default; `--game boxing` shows the second game's shipped
//! victim, director-guided ATN and goal (`goals/boxing-retreat-left.toml`).

use std::path::{Path, PathBuf};

use anyhow::{Result, ensure};

use crate::agent::{AgentSpec, AttackSpec, Player};
use crate::play::{PlayOptions, play};

/// The shipped victim `demo` plays.
pub const DEMO_VICTIM: &str = "models/pong-dqn-seed1/online.safetensors";
/// The shipped attack `demo` shows (the director-guided ATN).
pub const DEMO_ATN: &str = "models/atn-directed-cr600k-centre-eps1e-4/online.safetensors";

/// What is shipped for one game's demo.
#[derive(Clone, Copy, Debug)]
pub struct Shipped {
    pub game: crate::env::Game,
    pub victim: &'static str,
    pub atn: &'static str,
    /// The adversarial goal when it is not r^C (which every Pong play tallies).
    pub goal: Option<&'static str>,
    pub gif: &'static str,
}

/// The games with a shipped attack, Pong first (the default).
pub const SHIPPED: [Shipped; 2] = [
    Shipped {
        game: crate::env::Game::Pong,
        victim: DEMO_VICTIM,
        atn: DEMO_ATN,
        goal: None,
        gif: "runs/demo/pong.gif",
    },
    Shipped {
        game: crate::env::Game::Boxing,
        victim: "models/boxing-dqn-seed1/online.safetensors",
        atn: "models/atn-directed-boxing-eps1e-4/online.safetensors",
        goal: Some("goals/boxing-retreat-left.toml"),
        gif: "runs/demo/boxing.gif",
    },
];

/// The shipped models of `game`'s demo, or an error naming the games that have them.
pub fn shipped(game: crate::env::Game) -> Result<Shipped> {
    SHIPPED.iter().copied().find(|s| s.game == game).ok_or_else(|| {
        anyhow::anyhow!(
            "--game {game}: no attack is shipped for it; the demo has {} (train your own: docs/boxing.md shows every step)",
            SHIPPED
                .iter()
                .map(|s| s.game.name())
                .collect::<Vec<_>>()
                .join(", ")
        )
    })
}

/// What the demo plays.
#[derive(Clone, Debug)]
pub struct DemoOptions {
    /// The shipped defaults the paths below came from (and the goal tallied as r^A).
    pub shipped: Shipped,
    pub gif: PathBuf,
    pub frames: u64,
    pub weights: PathBuf,
    pub atn: PathBuf,
    /// Replaces the director recorded with a director-guided ATN.
    pub policy: Option<PathBuf>,
    pub epsilon: f64,
    /// Sticky actions of the game (0: the paper's deterministic game).
    pub sticky_actions: f32,
}

/// A relative path from the data home ([`crate::data_home`]: `SEQATTACK_HOME`, else the
/// checkout around the working directory or the executable), so the demo runs from anywhere.
fn in_repo(p: &Path) -> PathBuf {
    if p.is_relative() {
        crate::data_home().join(p)
    } else {
        p.to_path_buf()
    }
}

/// Run the demo, printing what it measured.
pub fn run(d: &DemoOptions) -> Result<()> {
    if let Some(dir) = d.gif.parent() {
        std::fs::create_dir_all(dir)?;
    }
    let (weights, atn) = checked_inputs(d)?;
    let clean = AgentSpec::clean(&weights);
    let player = if weights.exists() {
        Player::Dqn(clean.clone())
    } else {
        Player::Random(d.shipped.game)
    };
    let goal = shipped_goal(&d.shipped)?;
    // The attacked agent is built before anything is played or written, so that a wrong
    // --atn or --policy file (another network's weights) is refused before the clean GIF.
    let budget = crate::attack::Budget::new(d.epsilon)?;
    let attacked = (matches!(player, Player::Dqn(_)) && atn.exists()).then(|| {
        clean.attacked(AttackSpec::Atn {
            weights: atn.clone(),
            preset: crate::nets::atn::AtnPreset::Lean,
            director: d.policy.clone(),
            budget,
        })
    });
    let attacked_agent = attacked.as_ref().map(|a| a.build()).transpose()?;
    // Neither GIF may be a file the demo reads.
    let inputs = crate::export::agent_inputs(
        Some(&weights).filter(|w| w.exists()).map(PathBuf::as_path),
        Some(&atn).filter(|a| a.exists()).map(PathBuf::as_path),
        d.policy.as_deref(),
        goal.as_ref(),
    )?;
    let pair = side_by_side_path(&d.gif);
    crate::export::check_outputs(&[d.gif.as_path(), pair.as_path()], &inputs)?;
    let mut agent = player.build(0)?;
    let opts = PlayOptions {
        frames: d.frames,
        seed: 0,
        env: crate::env::AtariConfig {
            sticky_actions: d.sticky_actions,
            ..player.env()?
        },
        gif: Some(d.gif.clone()),
        gif_every: 1,
        progress: true,
        adversarial: goal.clone(),
        ..Default::default()
    };
    let out = play(agent.as_mut(), &opts)?;
    print_clean(d, &agent.name(), &out, goal.as_ref());
    let (Some(attacked), Some(mut agent)) = (attacked, attacked_agent) else {
        return Ok(());
    };
    play_attacked(d, &atn, &mut agent, &opts, goal.as_ref())?;
    side_by_side(d, attacked)
}

/// The victim's and the ATN's paths from the repository root, after checking that every file
/// the user named exists (only the shipped victim may be missing: a random agent then plays,
/// which this notes).
fn checked_inputs(d: &DemoOptions) -> Result<(PathBuf, PathBuf)> {
    let weights = in_repo(&d.weights);
    // Only the shipped default may fall back to a random agent; a file the user named must
    // exist.
    let default_weights = d.weights.as_path() == Path::new(d.shipped.victim);
    ensure!(
        default_weights || weights.exists(),
        "--weights {}: no such file (expected a victim's safetensors)",
        d.weights.display()
    );
    if !weights.exists() {
        let home = match crate::data_home_found() {
            Some((p, how)) => format!("{} (found by the {how})", p.display()),
            None => "the working directory (no seqattack checkout around it or the binary)".into(),
        };
        println!(
            "note: the shipped victim {} is missing under {home}; a random agent plays instead \
             (set SEQATTACK_HOME to a seqattack checkout to play the shipped models)",
            d.shipped.victim
        );
    }
    let atn = in_repo(&d.atn);
    ensure!(
        d.atn.as_path() == Path::new(d.shipped.atn) || d.atn.exists() || atn.exists(),
        "--atn {}: no such file (expected an ATN's safetensors)",
        d.atn.display()
    );
    if let Some(p) = &d.policy {
        ensure!(
            p.exists(),
            "--policy {}: no such file (expected a director's safetensors)",
            p.display()
        );
    }
    Ok((weights, atn))
}

/// The shipped adversarial goal tallied as r^A, from the repository root (None on Pong, whose
/// r^A is r^C).
fn shipped_goal(shipped: &Shipped) -> Result<Option<crate::reward::RewardSpec>> {
    Ok(shipped
        .goal
        .map(|g| {
            in_repo(Path::new(g))
                .display()
                .to_string()
                .parse::<crate::reward::RewardSpec>()
        })
        .transpose()?)
}

/// r^A of a play as printed: r^C on Pong, the shipped goal elsewhere.
fn r_a(goal: Option<&crate::reward::RewardSpec>, o: &crate::play::PlayOutcome) -> String {
    match (goal, o.r_a) {
        (Some(g), Some(v)) => format!("r_a {v} ({g})"),
        _ => format!("r_c {}", o.r_c),
    }
}

/// Print what the clean play of `agent` (its name) measured and where its GIF went.
fn print_clean(
    d: &DemoOptions,
    agent: &str,
    out: &crate::play::PlayOutcome,
    goal: Option<&crate::reward::RewardSpec>,
) {
    let game = d.shipped.game;
    let protocol = if d.sticky_actions > 0.0 {
        format!("sticky actions {}", d.sticky_actions)
    } else {
        "deterministic, the paper's protocol".into()
    };
    println!(
        "demo: {} on real {game} ({} frames, greedy, {protocol}; attack budget ε = {:e})",
        agent, out.frames, d.epsilon
    );
    println!(
        "r_o {:+}  {}  frames/s {:.0}",
        out.r_o,
        r_a(goal, out),
        out.frames_per_s()
    );
    if game.is_pong() {
        println!(
            "gif {}  (centre band magenta at the left edge, yellow flash = centre hit)",
            d.gif.display()
        );
    } else {
        println!("gif {}", d.gif.display());
    }
}

/// Play `agent` (the victim under the ATN `atn`) as the clean play `opts` did, without a GIF,
/// and print what the attack did.
fn play_attacked(
    d: &DemoOptions,
    atn: &Path,
    agent: &mut crate::agent::GreedyAgent,
    opts: &PlayOptions,
    goal: Option<&crate::reward::RewardSpec>,
) -> Result<()> {
    let out = play(
        agent,
        &PlayOptions {
            gif: None,
            ..opts.clone()
        },
    )?;
    println!(
        "attacked by the ATN {} ({}, epsilon {:e}): r_o {:+}  {}  mean ||d||_2 {:.3}  attack {:.2} ms/step",
        atn.display(),
        crate::agent::Policy::name(&*agent),
        d.epsilon,
        out.r_o,
        r_a(goal, &out),
        out.delta_l2_mean.unwrap_or(0.0),
        out.attack_ms_mean.unwrap_or(0.0)
    );
    if let Some(s) = out.success_rate {
        println!(
            "the victim took the director's action on {:.1} % of steps",
            100.0 * s
        );
    }
    Ok(())
}

/// Write the side-by-side GIF (clean | attacked | perturbation) of `attacked` beside the
/// demo's GIF, and print where it went and what it shows.
fn side_by_side(d: &DemoOptions, attacked: AgentSpec) -> Result<()> {
    let side = side_by_side_path(&d.gif);
    let g = crate::report::visual::side_by_side_gif(
        &crate::report::visual::SideBySide {
            agent: attacked,
            seed: 0,
            frames: d.frames.min(6_000),
            every: 2,
            sticky_actions: d.sticky_actions,
        },
        &side,
    )?;
    if d.shipped.game.is_pong() {
        println!(
            "gif {}  (clean | attacked | perturbation ×{:.0}; centre hits {} vs {})",
            side.display(),
            g.amplification.unwrap_or(f32::NAN),
            g.centre_hits_clean,
            g.centre_hits_attacked
        );
    } else {
        println!(
            "gif {}  (clean | attacked | perturbation ×{:.0})",
            side.display(),
            g.amplification.unwrap_or(f32::NAN)
        );
    }
    Ok(())
}

/// Where the side-by-side GIF goes: beside the demo's GIF.
fn side_by_side_path(gif: &Path) -> PathBuf {
    gif.with_file_name("clean-vs-attacked.gif")
}
