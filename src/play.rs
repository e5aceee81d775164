//! `seqattack play`: run real Pong with an agent for a number of emulator frames, tally r^O and
//! r^C, and optionally write a GIF and a numpy trajectory record.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};

use crate::agent::Policy;
use crate::env::{AtariConfig, AtariEnv, OBS_LEN, STACK};
use crate::npy::NpzWriter;
use crate::render::GifRecorder;
use crate::reward::{OriginalReward, Reward, centre_reward};

/// What to play and what to write.
#[derive(Clone, Debug)]
pub struct PlayOptions {
    pub frames: u64,
    pub seed: u64,
    pub env: AtariConfig,
    pub gif: Option<PathBuf>,
    /// Write one GIF frame every this many agent steps.
    pub gif_every: u32,
    pub record: Option<PathBuf>,
    pub progress: bool,
}

/// Tallies of one play.
#[derive(Clone, Debug, PartialEq)]
pub struct PlayOutcome {
    pub frames: u64,
    pub steps: u64,
    pub episodes_finished: u64,
    pub r_o: f64,
    pub r_c: f64,
    pub seconds: f64,
    /// Mean and max ‖δ‖₂, max ‖δ‖∞ over attacked steps (None without an attack).
    pub delta_l2_mean: Option<f64>,
    pub delta_l2_max: Option<f64>,
    pub delta_linf_max: Option<f64>,
    /// FGSM: share of steps on which the victim took the desired action.
    pub success_rate: Option<f64>,
}

impl PlayOutcome {
    pub fn frames_per_s(&self) -> f64 {
        self.frames as f64 / self.seconds.max(1e-9)
    }
}

/// Per-step trajectory kept for `--record`.
#[derive(Default)]
struct Record {
    action: Vec<i64>,
    r_o: Vec<f32>,
    r_c: Vec<f32>,
    ram: Vec<u8>,
    frame: Vec<u8>,
    done: Vec<u8>,
    delta_l2: Vec<f32>,
    delta_linf: Vec<f32>,
}

/// Play `opts.frames` emulator frames of Pong with `agent`.
pub fn play(agent: &mut dyn Policy, opts: &PlayOptions) -> Result<PlayOutcome> {
    if opts.frames == 0 {
        bail!("--frames must be at least 1 (got 0)");
    }
    let centre = centre_reward();
    let band = centre.rows();
    let rewards: Vec<Box<dyn Reward>> = vec![Box::new(OriginalReward), Box::new(centre)];
    // Open outputs first: a bad path fails before any play.
    let mut gif = match &opts.gif {
        Some(p) => Some(GifRecorder::create(p, band, 7)?),
        None => None,
    };
    if let Some(p) = &opts.record {
        std::fs::File::create(p)
            .with_context(|| format!("cannot write --record {}", p.display()))?;
    }
    let mut env = AtariEnv::pong(opts.env.clone(), opts.seed, rewards)?;
    let bar = crate::progress::bar(opts.frames, "frames", opts.progress);
    let mut rec = Record::default();
    let mut obs = vec![0u8; STACK * OBS_LEN];
    let (mut r_o, mut r_c, mut steps, mut episodes) = (0f64, 0f64, 0u64, 0u64);
    let mut norms: Vec<(f64, f64)> = Vec::new();
    let start = Instant::now();
    env.reset();
    while env.total_frames() < opts.frames {
        env.observation(&mut obs);
        let a = agent.act(&obs);
        if let Some((l2, linf)) = agent.last_perturbation() {
            norms.push((l2, linf));
        }
        let s = env.step(a);
        steps += 1;
        r_o += s.rewards[0] as f64;
        r_c += s.rewards[1] as f64;
        if let Some(g) = gif.as_mut()
            && (steps % opts.gif_every.max(1) as u64 == 0 || s.rewards[1] > 0.0)
        {
            g.push(env.screen(), s.rewards[1] > 0.0)?;
        }
        if opts.record.is_some() {
            rec.action.push(a as i64);
            rec.r_o.push(s.rewards[0]);
            rec.r_c.push(s.rewards[1]);
            rec.ram.extend_from_slice(env.ram());
            rec.frame.extend_from_slice(env.newest_frame());
            rec.done.push(s.done() as u8);
            let (l2, linf) = agent.last_perturbation().unwrap_or((0.0, 0.0));
            rec.delta_l2.push(l2 as f32);
            rec.delta_linf.push(linf as f32);
        }
        if s.done() {
            episodes += 1;
            env.reset();
        }
        if steps % 256 == 0 {
            bar.set_position(env.total_frames().min(opts.frames));
        }
    }
    bar.finish_and_clear();
    let seconds = start.elapsed().as_secs_f64();
    if let Some(p) = &opts.record {
        write_record(p, &rec)?;
    }
    let n = norms.len() as f64;
    let some = |v: f64| (!norms.is_empty()).then_some(v);
    Ok(PlayOutcome {
        frames: env.total_frames(),
        steps,
        episodes_finished: episodes,
        r_o,
        r_c,
        seconds,
        delta_l2_mean: some(norms.iter().map(|x| x.0).sum::<f64>() / n),
        delta_l2_max: some(norms.iter().map(|x| x.0).fold(0.0, f64::max)),
        delta_linf_max: some(norms.iter().map(|x| x.1).fold(0.0, f64::max)),
        success_rate: agent.attack_success_rate(),
    })
}

fn write_record(path: &std::path::Path, r: &Record) -> Result<()> {
    let n = r.action.len();
    let mut w = NpzWriter::create(path)?;
    w.add("action", &r.action, &[n])?;
    w.add("r_o", &r.r_o, &[n])?;
    w.add("r_c", &r.r_c, &[n])?;
    w.add("done", &r.done, &[n])?;
    w.add("ram", &r.ram, &[n, 128])?;
    w.add("frame", &r.frame, &[n, 84, 84])?;
    w.add("delta_l2", &r.delta_l2, &[n])?;
    w.add("delta_linf", &r.delta_linf, &[n])?;
    w.finish()?;
    Ok(())
}
