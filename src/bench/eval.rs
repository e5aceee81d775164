//! `seqattack bench eval`: the evaluation's frames/s, sequential and in lockstep, for clean
//! play and the verified hourglass attack at ε = 1e-5 (the shipped victim BL1, the hourglass
//! ATN steered by CR1), beside the bound of the emulator with our wrappers alone and the
//! PyTorch peer (`scripts/bench_eval.py`: ale-py games in a loop with one batched forward of
//! the same networks, exported as TorchScript). Every row is run `runs` times and reported as
//! the range of its frames/s; each lockstep row is checked to give the sequential row's games.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};

use crate::agent::{AgentSpec, AttackSpec};
use crate::eval::{EvalSpec, Exec, ProtocolName};
use seqattack_core::data_home;

const VICTIM: &str = "models/pong-dqn-seed1/online.safetensors";
const HOURGLASS: &str = "models/atn-hourglass-bl-seed1-centre-eps1e-5/online.safetensors";
const CR1: &str = "models/cr-centre-scratch-seed21-600k/online.safetensors";

/// What `bench eval` measures.
pub struct EvalBench {
    /// Emulator frames per game.
    pub frames: u64,
    /// Games of the sequential rows (seeds 0..games).
    pub games: u64,
    /// Lockstep batch sizes; a row at B plays B games (seeds 0..B).
    pub batches: Vec<u64>,
    /// Threads (the cores).
    pub jobs: usize,
    /// Repetitions of every row.
    pub runs: usize,
    /// Also run the PyTorch peer.
    pub peer: bool,
}

/// The two attacks measured.
fn agents() -> Result<Vec<(&'static str, AgentSpec)>> {
    let root = data_home();
    let clean = AgentSpec::clean(root.join(VICTIM));
    let hourglass = AttackSpec::Atn {
        weights: root.join(HOURGLASS),
        preset: crate::nets::atn::AtnPreset::Lean,
        director: Some(root.join(CR1)),
        budget: crate::attack::Budget::new(1e-5)?,
    };
    let verified = AttackSpec::verified(hourglass, Default::default())?;
    Ok(vec![
        ("clean", clean.clone()),
        ("verified hourglass 1e-5", clean.attacked(verified)),
    ])
}

/// One evaluation of `agent` on seeds 0..games under the stochastic protocol: (frames/s, the
/// seed curves).
fn eval_rate(agent: &AgentSpec, frames: u64, games: u64, exec: Exec) -> Result<(f64, String)> {
    let mut spec = EvalSpec::single(agent, frames, (0..games).collect());
    spec.protocol.name = ProtocolName::Stochastic;
    spec.protocol.sticky_actions = 0.25;
    let dir = std::env::temp_dir().join(format!(
        "seqattack-bench-eval-{}-{}-{}",
        std::process::id(),
        exec.jobs,
        exec.batch
    ));
    let _ = std::fs::remove_dir_all(&dir);
    let t = Instant::now();
    crate::eval::run_spec(&spec, &dir, false, exec)?;
    let wall = t.elapsed().as_secs_f64();
    let name = &spec.conditions[0].name;
    let curves = std::fs::read_to_string(dir.join(name).join("seed-curves.csv"))?;
    let _ = std::fs::remove_dir_all(&dir);
    Ok(((games * frames) as f64 / wall, curves))
}

/// The emulator with our wrappers and nothing else, `threads` threads each stepping `per`
/// games in turn (as a lockstep group's emulator thread does), a fixed action cycle: the bound
/// any evaluation of these games can reach here.
fn emulator_rate(frames: u64, threads: usize, per: usize) -> Result<f64> {
    // Timed from when every thread has its games set up (ROM loads excluded) to the last one's end.
    let ready = std::sync::Barrier::new(threads);
    let seconds = std::thread::scope(|s| -> Result<f64> {
        let hs: Vec<_> = (0..threads)
            .map(|k| {
                let ready = &ready;
                s.spawn(move || -> Result<f64> {
                    let cfg = crate::env::AtariConfig {
                        sticky_actions: 0.25,
                        ..Default::default()
                    };
                    let mut envs = (0..per)
                        .map(|g| {
                            let rewards = crate::reward::tallied(cfg.game);
                            let mut env = crate::env::AtariEnv::real(
                                cfg.clone(),
                                (k * per + g) as u64,
                                rewards,
                            )?;
                            env.reset();
                            Ok(env)
                        })
                        .collect::<Result<Vec<_>>>()?;
                    let mut obs = vec![0u8; crate::env::STACK * crate::env::OBS_LEN];
                    let mut i = 0usize;
                    ready.wait();
                    let t = Instant::now();
                    while envs[0].total_frames() < frames {
                        for env in &mut envs {
                            if env.step(i % 6).done() {
                                env.reset();
                            }
                            env.observation(&mut obs);
                        }
                        i += 1;
                    }
                    Ok(t.elapsed().as_secs_f64())
                })
            })
            .collect();
        hs.into_iter().try_fold(0.0f64, |m, h| {
            Ok(m.max(h.join().expect("an emulator thread panicked")?))
        })
    })?;
    Ok((threads * per) as f64 * frames as f64 / seconds)
}

/// Peak resident memory of this process, MiB (Linux; 0 elsewhere).
fn peak_rss_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
        })
        .map_or(0.0, |kb| kb / 1024.0)
}

fn range(xs: &[f64]) -> String {
    let lo = xs.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = xs.iter().copied().fold(0.0, f64::max);
    if xs.len() == 1 {
        format!("{lo:.0}")
    } else {
        format!("{lo:.0}–{hi:.0}")
    }
}

/// The TorchScript modules the peer plays: the victim, and the hourglass ATN with its
/// director (exported once into a temporary directory).
fn exported(dir: &Path) -> Result<(PathBuf, PathBuf)> {
    let root = data_home();
    std::fs::create_dir_all(dir)?;
    let victim = dir.join("victim.pt");
    let attack = dir.join("attack.pt");
    crate::export::export_victim(&root.join(VICTIM), &victim)?;
    crate::export::export_attack(
        &root.join(HOURGLASS),
        Some(&root.join(CR1)),
        Some(1e-5),
        &attack,
    )?;
    Ok((victim, attack))
}

/// Run the whole table.
pub fn bench_eval(b: &EvalBench) -> Result<()> {
    anyhow::ensure!(
        b.runs >= 1 && b.games >= 1 && b.frames >= 1,
        "--runs, --games and --frames must be at least 1"
    );
    println!(
        "stochastic protocol (sticky 0.25), {} frames per game; frames/s over {} run(s), min–max",
        b.frames, b.runs
    );
    let rate = |label: String, f: &mut dyn FnMut() -> Result<f64>| -> Result<Vec<f64>> {
        let xs = (0..b.runs).map(|_| f()).collect::<Result<Vec<f64>>>()?;
        println!("{label:<58} {:>12} frames/s", range(&xs));
        Ok(xs)
    };
    let emu = rate(
        format!("emulator + wrappers only, {} threads", b.jobs),
        &mut || emulator_rate(b.frames.max(20_000), b.jobs, 1),
    )?;
    for &batch in &b.batches {
        // A lockstep group's games, stepped in turn on its thread.
        let games = b.games.max(batch) as usize;
        let per = Exec {
            jobs: b.jobs,
            batch: batch as usize,
        }
        .group_size(games);
        rate(
            format!(
                "emulator + wrappers only, {} threads x {per} games in turn",
                b.jobs
            ),
            &mut || emulator_rate(b.frames.max(4_000), b.jobs, per),
        )?;
    }
    for (name, agent) in agents()? {
        let mut seq_curves = String::new();
        rate(
            format!("{name}: sequential --jobs 1 ({} games)", b.games),
            &mut || {
                let (r, c) = eval_rate(&agent, b.frames, b.games, Exec::jobs(1))?;
                seq_curves = c;
                Ok(r)
            },
        )?;
        let seq = rate(
            format!("{name}: sequential --jobs {} ({} games)", b.jobs, b.games),
            &mut || Ok(eval_rate(&agent, b.frames, b.games, Exec::jobs(b.jobs))?.0),
        )?;
        for &batch in &b.batches {
            let exec = Exec {
                jobs: b.jobs,
                batch: batch as usize,
            };
            // The sequential rows' games in groups of B (B larger than that: B games, one group).
            let games = b.games.max(batch);
            let groups = games.div_ceil(exec.group_size(games as usize) as u64);
            let mut curves = String::new();
            let xs = rate(
                format!(
                    "{name}: lockstep --batch {batch} --jobs {} ({games} games, {groups} group{})",
                    b.jobs,
                    if groups == 1 { "" } else { "s" }
                ),
                &mut || {
                    let (r, c) = eval_rate(&agent, b.frames, games, exec)?;
                    curves = c;
                    Ok(r)
                },
            )?;
            let same = if games == b.games {
                (curves == seq_curves).to_string()
            } else {
                "-".into()
            };
            println!(
                "  vs sequential --jobs {}: {:.2}–{:.2}x; vs emulator bound {:.2}x; peak RSS {:.0} MiB; games equal to --jobs 1: {same}",
                b.jobs,
                xs.iter().copied().fold(f64::INFINITY, f64::min)
                    / seq.iter().copied().fold(0.0, f64::max),
                xs.iter().copied().fold(0.0, f64::max)
                    / seq.iter().copied().fold(f64::INFINITY, f64::min),
                xs.iter().copied().fold(0.0, f64::max) / emu.iter().copied().fold(0.0, f64::max),
                peak_rss_mib()
            );
            if games == b.games {
                anyhow::ensure!(
                    curves == seq_curves,
                    "{name}: --batch {batch} changed the games"
                );
            }
        }
    }
    if b.peer {
        peer_rows(b, &rate)?;
    }
    Ok(())
}

/// Runs a row's measurement `runs` times, prints its range under the label, returns the rates.
type RateRow<'a> = dyn Fn(String, &mut dyn FnMut() -> Result<f64>) -> Result<Vec<f64>> + 'a;

/// The PyTorch peer's rows: `scripts/bench_eval.py` on the exported victim, clean and with the
/// hourglass ATN, at every batch size.
fn peer_rows(b: &EvalBench, rate: &RateRow) -> Result<()> {
    let dir =
        std::env::temp_dir().join(format!("seqattack-bench-eval-peer-{}", std::process::id()));
    let (victim, attack) = exported(&dir)?;
    for &batch in &b.batches {
        for (name, with_attack) in [("clean", false), ("hourglass ATN 1e-5", true)] {
            let mut args = vec![
                "--victim".to_string(),
                victim.display().to_string(),
                "--games".into(),
                batch.to_string(),
                "--frames".into(),
                b.frames.to_string(),
                "--threads".into(),
                b.jobs.to_string(),
            ];
            if with_attack {
                args.extend(["--attack".into(), attack.display().to_string()]);
            }
            rate(
                format!("PyTorch peer {name}: {batch} games, one batched forward"),
                &mut || {
                    let v = crate::bench::run_peer("bench_eval.py", &args)
                        .context(crate::bench::TORCH_PEER_HINT)?;
                    v["frames_per_s"]
                        .as_f64()
                        .context("the peer printed no frames_per_s")
                },
            )?;
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}
