//! `seqattack bench …`: our speed measured side by side with a Python peer, reported as a
//! ratio (the machine is noisy; absolute numbers move, ratios much less).

use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::env::emulator::{Console, Emulator, PONG_ACTIONS, SCREEN_RGB_LEN};
use crate::env::{AtariConfig, AtariEnv, OBS_LEN, STACK};
use crate::reward::{OriginalReward, centre_reward};

/// The repository root the binary was built from (for the committed peer scripts and venv).
pub fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The project venv's Python, or `SEQATTACK_PYTHON`.
pub fn python() -> PathBuf {
    std::env::var_os("SEQATTACK_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| repo_root().join(".venv/bin/python"))
}

/// Run a committed peer script and parse the JSON line it prints last.
pub fn run_peer(script: &str, args: &[String]) -> Result<serde_json::Value> {
    let py = python();
    let path = repo_root().join("scripts").join(script);
    let out = Command::new(&py)
        .arg(&path)
        .args(args)
        .output()
        .with_context(|| format!("cannot run {} {}", py.display(), path.display()))?;
    if !out.status.success() {
        bail!(
            "peer {} failed ({}):\n{}",
            path.display(),
            out.status,
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let stdout = String::from_utf8_lossy(&out.stdout);
    let line = stdout
        .lines()
        .rev()
        .find(|l| l.trim_start().starts_with('{'))
        .with_context(|| format!("peer {} printed no JSON line:\n{stdout}", path.display()))?;
    serde_json::from_str(line).with_context(|| format!("peer printed bad JSON: {line}"))
}

/// Raw emulator: act + RGB screen per frame, random minimal actions.
pub fn raw_frames_per_s(frames: u64, seed: u64) -> Result<f64> {
    let mut emu = Emulator::pong(seed as i32)?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut screen = vec![0u8; SCREEN_RGB_LEN];
    let t = Instant::now();
    for _ in 0..frames {
        emu.act(PONG_ACTIONS[rng.random_range(0..6)]);
        emu.screen_rgb(&mut screen);
        if emu.game_over() {
            emu.reset_game();
        }
    }
    Ok(frames as f64 / t.elapsed().as_secs_f64())
}

/// Full wrapper stack with r^O and r^C, random actions; emulator frames per second.
pub fn wrapped_frames_per_s(frames: u64, seed: u64) -> Result<f64> {
    let mut env = AtariEnv::pong(
        AtariConfig::default(),
        seed,
        vec![Box::new(OriginalReward), Box::new(centre_reward())],
    )?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut obs = vec![0u8; STACK * OBS_LEN];
    let t = Instant::now();
    env.reset();
    while env.total_frames() < frames {
        let s = env.step(rng.random_range(0..6));
        env.observation(&mut obs);
        if s.done() {
            env.reset();
        }
    }
    Ok(env.total_frames() as f64 / t.elapsed().as_secs_f64())
}

/// `seqattack bench env`.
pub fn bench_env(frames: u64, peer: bool) -> Result<()> {
    let seed = 0;
    // Alternate ours and the peer's so both see the same machine noise.
    let ours_raw = raw_frames_per_s(frames, seed)?;
    let ours_wrapped = wrapped_frames_per_s(frames, seed)?;
    println!("seqattack raw emulator   : {ours_raw:>9.0} frames/s");
    println!("seqattack full wrapper   : {ours_wrapped:>9.0} frames/s");
    if !peer {
        return Ok(());
    }
    let v = run_peer(
        "bench_env.py",
        &[
            "--frames".into(),
            frames.to_string(),
            "--seed".into(),
            "0".into(),
        ],
    )?;
    let f = |k: &str| {
        v[k].as_f64()
            .with_context(|| format!("peer JSON lacks {k}: {v}"))
    };
    let (peer_raw, peer_wrapped) = (f("raw_frames_per_s")?, f("wrapped_frames_per_s")?);
    let name = v["impl"].as_str().unwrap_or("peer");
    println!("{name:<25}: raw {peer_raw:>9.0} frames/s, wrapped {peer_wrapped:>9.0} frames/s");
    println!("ratio raw     (ours/peer): {:.2}x", ours_raw / peer_raw);
    println!(
        "ratio wrapped (ours/peer): {:.2}x",
        ours_wrapped / peer_wrapped
    );
    Ok(())
}

/// `seqattack bench dqn`: end-to-end DQN training steps/s on real Pong (acting, env, replay,
/// updates), ours and the CleanRL-style PyTorch script `scripts/bench_dqn.py`, same
/// hyperparameters, one after the other.
pub fn bench_dqn(
    steps: u64,
    learning_starts: u64,
    dueling: bool,
    threads: i64,
    peer: bool,
) -> Result<()> {
    use crate::dqn::DqnConfig;
    use crate::dqn::schedule::{Exploration, SchedulePreset};
    anyhow::ensure!(
        learning_starts < steps,
        "--learning-starts must be below --steps"
    );
    let cfg = DqnConfig {
        total_steps: steps,
        learning_starts,
        checkpoint_every: steps * 10,
        log_every: steps,
        threads,
        device: "cpu".into(),
        net: crate::nets::QNetConfig {
            dueling,
            ..Default::default()
        },
        // As the peer: ε 1 → 0.01 over the first 10 % of the steps.
        exploration: Exploration {
            preset: SchedulePreset::Custom,
            scale: 1.0,
            points: vec![(0.0, 1.0), (0.1 * steps as f64 * 4.0, 0.01)],
        },
        ..Default::default()
    };
    let dir = std::env::temp_dir().join(format!("seqattack-bench-dqn-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let t = Instant::now();
    let out = crate::train::train_pong(cfg, &dir, false, true)?;
    let ours = out.steps as f64 / t.elapsed().as_secs_f64();
    let _ = std::fs::remove_dir_all(&dir);
    let updates = (steps - learning_starts) / 4;
    println!(
        "seqattack (tch)        : {ours:>7.1} steps/s  ({steps} steps, {updates} updates, {threads} threads)"
    );
    if !peer {
        return Ok(());
    }
    let mut args: Vec<String> = vec![
        "--steps".into(),
        steps.to_string(),
        "--learning-starts".into(),
        learning_starts.to_string(),
        "--threads".into(),
        threads.to_string(),
    ];
    if dueling {
        args.push("--dueling".into());
    }
    let v = run_peer("bench_dqn.py", &args).context(
        "the PyTorch peer needs the full torch wheel: SEQATTACK_TORCH=full ./scripts/bootstrap.sh, or SEQATTACK_PYTHON=<python with torch>",
    )?;
    let theirs = v["steps_per_s"]
        .as_f64()
        .with_context(|| format!("peer JSON lacks steps_per_s: {v}"))?;
    let name = v["impl"].as_str().unwrap_or("peer");
    println!("{name:<23}: {theirs:>7.1} steps/s");
    println!("ratio (ours/peer)      : {:.2}x", ours / theirs);
    Ok(())
}
