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
