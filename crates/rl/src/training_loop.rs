//! The one training loop of every trainer (paper §3.1's DQN, §4's ATN objectives): it owns the
//! step and episode counters, the sampler, stop (Ctrl-C) and resume, `train.csv`,
//! `episodes.csv` and the TensorBoard events, the checkpoint cadence, the NaN guard and the
//! final save. What one step plays and what one update learns belong to a [`Learner`]: the TD
//! learner of [`crate::dqn::trainer`] (victims, CR agents, directors, the TD-trained ATN) and the
//! supervised learner of [`crate::train::supervised`] (director-guided ATNs).
//!
//! A checkpoint's `state.json` holds the loop's counters and sampler position next to the
//! learner's own fields, flattened into one object (the field names of every earlier
//! checkpoint, so runs started before this loop existed resume).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use anyhow::{Context, Result};
use rand_chacha::ChaCha8Rng;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::dqn::DqnConfig;
use crate::dqn::checkpoint::{self, RngPosition};
use crate::dqn::logger::RunLogger;

/// Why the loop refused to start or stopped.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error(
        "loss became {value} at step {step} (update {update}); training stopped. The last good checkpoint is {last_checkpoint}"
    )]
    NanLoss {
        step: u64,
        update: u64,
        value: f64,
        last_checkpoint: String,
    },
    #[error("--resume: {} has no checkpoint to resume from", .0.display())]
    NothingToResume(PathBuf),
    #[error(
        "run directory {} already holds a run; use --resume to continue it or choose another --run-dir",
        .0.display()
    )]
    RunDirTaken(PathBuf),
}

/// When the loop logs, checkpoints and stops (the fields of [`DqnConfig`] of the same names).
#[derive(Clone, Copy, Debug)]
pub struct Cadence {
    pub total_steps: u64,
    pub log_every: u64,
    pub checkpoint_every: u64,
    /// Keep each checkpoint's weights as `weights-step-N.safetensors` from this step on (0: never).
    pub keep_weights_from: u64,
}

impl Cadence {
    pub fn of(cfg: &DqnConfig) -> Self {
        Cadence {
            total_steps: cfg.total_steps,
            log_every: cfg.log_every,
            checkpoint_every: cfg.checkpoint_every,
            keep_weights_from: cfg.keep_weights_from,
        }
    }
}

/// One row of a CSV log and the TensorBoard scalars logged with it.
pub struct Row {
    pub fields: Vec<String>,
    pub scalars: Vec<(&'static str, f32)>,
}

/// Where the loop stands when an episode ends (the step that ended it counted).
pub struct EpisodeEnd {
    pub step: u64,
    /// Episodes finished, this one included.
    pub episode: u64,
    pub wall_s: f64,
}

/// What the loop measured over the agent steps since the last `train.csv` row.
pub struct Window {
    pub step: u64,
    /// Mean loss of the window's updates (`None`: no update).
    pub loss: Option<f64>,
    /// Updates in the window.
    pub window_updates: u64,
    pub steps_per_s: f64,
    /// Updates since the run began.
    pub updates: u64,
    /// Mean milliseconds per update (`None`: no update).
    pub update_ms: Option<f64>,
    pub wall_s: f64,
}

/// What a finished (or interrupted) run reports.
#[derive(Clone, Debug)]
pub struct TrainOutcome {
    pub steps: u64,
    pub episodes: u64,
    pub interrupted: bool,
    pub final_weights: PathBuf,
    pub last_checkpoint: PathBuf,
}

/// What is trained, and how one agent step plays and one update learns. The loop calls, for
/// each agent step: [`play`](Learner::play), [`end_episode`](Learner::end_episode) when that
/// step ended one, [`learn`](Learner::learn), [`train_row`](Learner::train_row) every
/// `log_every` steps, then [`after_step`](Learner::after_step).
pub trait Learner {
    /// The learner's fields of a checkpoint's `state.json`.
    type State: Serialize + DeserializeOwned;
    /// Columns of `train.csv` and `episodes.csv`, the step first.
    const TRAIN_HEADER: &'static [&'static str];
    fn episode_header(&self) -> Vec<&'static str>;

    /// Play agent step `step` (0-based: the steps done before it); whether it ended an episode.
    fn play(&mut self, rng: &mut ChaCha8Rng, step: u64) -> Result<bool>;
    /// The episode's `episodes.csv` row; the learner starts the next episode.
    fn end_episode(&mut self, at: &EpisodeEnd) -> Result<Row>;
    /// After `step` steps: one update when it is due, its loss (a non-finite loss stops the run).
    fn learn(&mut self, rng: &mut ChaCha8Rng, step: u64) -> Result<Option<f64>>;
    /// The `train.csv` row closing `window`; the learner starts its own window sums afresh.
    fn train_row(&mut self, window: &Window) -> Row;
    /// Work due after a step (target sync, held-out measurements).
    fn after_step(&mut self, step: u64, wall_s: f64) -> Result<()>;
    /// Open logs of the learner's own (`keep`: the checkpoint resumed from, as for [`crate::dqn::logger::Csv`]).
    fn open_logs(&mut self, _run_dir: &Path, _keep: Option<u64>) -> Result<()> {
        Ok(())
    }
    /// Its fields for `state.json`.
    fn state(&self) -> Self::State;
    /// Write its checkpoint files (weights, optimizer, environment, ...) into `dir`.
    fn save(&mut self, dir: &Path) -> Result<()>;
    /// Continue from checkpoint `dir`, taken after `step` steps.
    fn restore(&mut self, dir: &Path, state: Self::State, step: u64) -> Result<()>;
    /// Begin a new run (reset the environment).
    fn start_fresh(&mut self);
    /// Write the trained weights to `path` (atomically).
    fn save_weights(&self, path: &Path) -> Result<()>;
}

/// `state.json`: the loop's counters and sampler, and the learner's fields, in one object.
#[derive(Serialize, Deserialize)]
struct Saved<S> {
    step: u64,
    updates: u64,
    episodes: u64,
    wall_s: f64,
    #[serde(flatten)]
    rng: RngPosition,
    #[serde(flatten)]
    learner: S,
}

/// Sums over the steps since the last `train.csv` row.
struct WindowSums {
    started: Instant,
    from_step: u64,
    loss: f64,
    updates: u64,
    update_s: f64,
}

impl WindowSums {
    fn new(step: u64) -> Self {
        WindowSums {
            started: Instant::now(),
            from_step: step,
            loss: 0.0,
            updates: 0,
            update_s: 0.0,
        }
    }
}

/// A run: its learner, directory, cadence, counters and sampler.
pub struct TrainingLoop<L: Learner> {
    pub learner: L,
    run_dir: PathBuf,
    cadence: Cadence,
    rng: ChaCha8Rng,
    step: u64,
    updates: u64,
    episodes: u64,
    wall_s: f64,
    stop: Option<Arc<AtomicBool>>,
}

impl<L: Learner> TrainingLoop<L> {
    /// A new run in `run_dir` (refused if a checkpoint is there, intact or damaged: a run is
    /// never started over silently), or with `resume` the continuation of its latest checkpoint.
    pub fn start(
        learner: L,
        run_dir: &Path,
        cadence: Cadence,
        rng: ChaCha8Rng,
        resume: bool,
    ) -> Result<Self> {
        let latest = checkpoint::latest(run_dir);
        match (resume, &latest) {
            (true, Ok(None)) => return Err(TrainError::NothingToResume(run_dir.into()).into()),
            (false, Ok(Some(_)) | Err(_)) => {
                return Err(TrainError::RunDirTaken(run_dir.into()).into());
            }
            _ => {}
        }
        let latest = latest?;
        std::fs::create_dir_all(run_dir)
            .with_context(|| format!("cannot create run directory {}", run_dir.display()))?;
        let mut run = TrainingLoop {
            learner,
            run_dir: run_dir.to_path_buf(),
            cadence,
            rng,
            step: 0,
            updates: 0,
            episodes: 0,
            wall_s: 0.0,
            stop: None,
        };
        match latest {
            Some(dir) => run.restore(&dir)?,
            None => run.learner.start_fresh(),
        }
        Ok(run)
    }

    fn restore(&mut self, dir: &Path) -> Result<()> {
        let text = std::fs::read_to_string(dir.join("state.json"))
            .with_context(|| format!("checkpoint {} is incomplete", dir.display()))?;
        let saved: Saved<L::State> = serde_json::from_str(&text)
            .with_context(|| format!("checkpoint {}: bad state.json", dir.display()))?;
        self.learner.restore(dir, saved.learner, saved.step)?;
        self.rng = saved.rng.restore()?;
        (self.step, self.updates, self.episodes) = (saved.step, saved.updates, saved.episodes);
        self.wall_s = saved.wall_s;
        Ok(())
    }

    /// Stop at the next step when the flag is raised (Ctrl-C), writing a checkpoint first.
    pub fn stop_on(&mut self, flag: Arc<AtomicBool>) {
        self.stop = Some(flag);
    }

    /// Agent steps done.
    pub fn step(&self) -> u64 {
        self.step
    }

    fn stopped(&self) -> bool {
        self.stop
            .as_ref()
            .is_some_and(|f| f.load(Ordering::Relaxed))
    }

    /// Train until `total_steps` (or `stop_at`, if given, for tests that simulate a kill).
    pub fn run(&mut self, stop_at: Option<u64>, progress: bool) -> Result<TrainOutcome> {
        let keep = (self.step > 0).then_some(self.step);
        let episode_header = self.learner.episode_header();
        let mut log = RunLogger::open(&self.run_dir, keep, L::TRAIN_HEADER, &episode_header)?;
        self.learner.open_logs(&self.run_dir, keep)?;
        let c = self.cadence;
        let end = stop_at.unwrap_or(c.total_steps).min(c.total_steps);
        let bar = seqattack_core::progress::bar(c.total_steps, "steps", progress);
        bar.set_position(self.step);
        let (t0, wall0) = (Instant::now(), self.wall_s);
        let wall = || wall0 + t0.elapsed().as_secs_f64();
        let mut window = WindowSums::new(self.step);
        let mut last_ckpt = checkpoint::latest(&self.run_dir)?
            .map(|p| p.display().to_string())
            .unwrap_or_else(|| "none".into());
        let mut interrupted = false;
        while self.step < end {
            if self.stopped() {
                interrupted = true;
                break;
            }
            let done = self.learner.play(&mut self.rng, self.step)?;
            self.step += 1;
            let step = self.step;
            if done {
                self.episodes += 1;
                let at = EpisodeEnd {
                    step,
                    episode: self.episodes,
                    wall_s: wall(),
                };
                let row = self.learner.end_episode(&at)?;
                log_row(&mut log.episodes, &mut log.tb, step, row)?;
            }
            self.learn(step, &mut window, &last_ckpt)?;
            if step.is_multiple_of(c.log_every) {
                self.log_window(&mut log, &mut window, wall())?;
                bar.set_position(step);
            }
            self.learner.after_step(step, wall())?;
            if step.is_multiple_of(c.checkpoint_every) && step < c.total_steps {
                self.wall_s = wall();
                log.flush()?;
                last_ckpt = self.checkpoint()?.display().to_string();
                if c.keep_weights_from > 0 && step >= c.keep_weights_from {
                    let kept = self
                        .run_dir
                        .join(format!("weights-step-{step:010}.safetensors"));
                    self.learner.save_weights(&kept)?;
                }
            }
        }
        bar.finish_and_clear();
        self.wall_s = wall();
        log.flush()?;
        let last_checkpoint = self.checkpoint()?;
        let final_weights = self.run_dir.join("online.safetensors");
        self.learner.save_weights(&final_weights)?;
        Ok(TrainOutcome {
            steps: self.step,
            episodes: self.episodes,
            interrupted,
            final_weights,
            last_checkpoint,
        })
    }

    /// One update when due, timed, with the NaN guard.
    fn learn(&mut self, step: u64, window: &mut WindowSums, last_ckpt: &str) -> Result<()> {
        let t = Instant::now();
        let Some(loss) = self.learner.learn(&mut self.rng, step)? else {
            return Ok(());
        };
        if !loss.is_finite() {
            return Err(TrainError::NanLoss {
                step,
                update: self.updates,
                value: loss,
                last_checkpoint: last_ckpt.to_string(),
            }
            .into());
        }
        self.updates += 1;
        window.update_s += t.elapsed().as_secs_f64();
        window.loss += loss;
        window.updates += 1;
        Ok(())
    }

    /// The `train.csv` row (and scalars, `charts/SPS` among them) of the window ending now.
    fn log_window(
        &mut self,
        log: &mut RunLogger,
        window: &mut WindowSums,
        wall_s: f64,
    ) -> Result<()> {
        let dt = window.started.elapsed().as_secs_f64().max(1e-9);
        let n = window.updates;
        let mean = |v: f64| (n > 0).then(|| v / n as f64);
        let w = Window {
            step: self.step,
            loss: mean(window.loss),
            window_updates: n,
            steps_per_s: (self.step - window.from_step) as f64 / dt,
            updates: self.updates,
            update_ms: mean(window.update_s * 1e3),
            wall_s,
        };
        let mut row = self.learner.train_row(&w);
        row.scalars.push(("charts/SPS", w.steps_per_s as f32));
        log_row(&mut log.train, &mut log.tb, self.step, row)?;
        log.flush()?;
        *window = WindowSums::new(self.step);
        Ok(())
    }

    /// Write a checkpoint of everything needed to continue.
    pub fn checkpoint(&mut self) -> Result<PathBuf> {
        let saved = Saved {
            step: self.step,
            updates: self.updates,
            episodes: self.episodes,
            wall_s: self.wall_s,
            rng: RngPosition::capture(&self.rng),
            learner: self.learner.state(),
        };
        let json = serde_json::to_string_pretty(&saved)?;
        let learner = &mut self.learner;
        checkpoint::write(&self.run_dir, self.step, |dir| {
            learner.save(dir)?;
            seqattack_core::output::write(dir.join("state.json"), &json)?;
            Ok(())
        })
    }
}

fn log_row(
    csv: &mut crate::dqn::logger::Csv,
    tb: &mut crate::dqn::tensorboard::EventWriter,
    step: u64,
    row: Row,
) -> Result<()> {
    csv.row(&row.fields)?;
    for (tag, v) in row.scalars {
        tb.scalar(tag, step as i64, v)?;
    }
    Ok(())
}

/// A logged number with six decimals; NaN (nothing measured) as an empty field.
pub fn fmt6(v: f64) -> String {
    if v.is_nan() {
        String::new()
    } else {
        format!("{v:.6}")
    }
}

#[cfg(test)]
mod tests {
    //! The loop's own duties, over a learner that only counts (the TD and supervised learners
    //! run in it in `tests/dqn_tiny.rs`, `tests/cli_train.rs` and `tests/cli_objectives.rs`).
    use super::*;
    use rand::{RngExt, SeedableRng};

    /// Episodes of 7 steps; an update every 2nd step with loss = the step (NaN at `nan_at`);
    /// a random draw per step, so a resumed sampler shows in its `draws`.
    #[derive(Default)]
    struct Counter {
        plays: u64,
        episode_len: u64,
        draws: Vec<u32>,
        nan_at: Option<u64>,
    }

    #[derive(Serialize, Deserialize)]
    struct CounterState {
        plays: u64,
        episode_len: u64,
    }

    impl Learner for Counter {
        type State = CounterState;
        const TRAIN_HEADER: &'static [&'static str] = &["step", "loss", "updates"];
        fn episode_header(&self) -> Vec<&'static str> {
            vec!["step", "episode", "length"]
        }
        fn play(&mut self, rng: &mut ChaCha8Rng, _step: u64) -> Result<bool> {
            self.plays += 1;
            self.episode_len += 1;
            self.draws.push(rng.random_range(0..1000));
            Ok(self.episode_len == 7)
        }
        fn end_episode(&mut self, at: &EpisodeEnd) -> Result<Row> {
            let fields = vec![
                at.step.to_string(),
                at.episode.to_string(),
                self.episode_len.to_string(),
            ];
            self.episode_len = 0;
            Ok(Row {
                fields,
                scalars: vec![("charts/episodic_length", 7.0)],
            })
        }
        fn learn(&mut self, _rng: &mut ChaCha8Rng, step: u64) -> Result<Option<f64>> {
            if self.nan_at == Some(step) {
                return Ok(Some(f64::NAN));
            }
            Ok(step.is_multiple_of(2).then_some(step as f64))
        }
        fn train_row(&mut self, w: &Window) -> Row {
            Row {
                fields: vec![
                    w.step.to_string(),
                    w.loss.map(fmt6).unwrap_or_default(),
                    w.updates.to_string(),
                ],
                scalars: vec![],
            }
        }
        fn after_step(&mut self, _step: u64, _wall_s: f64) -> Result<()> {
            Ok(())
        }
        fn state(&self) -> CounterState {
            CounterState {
                plays: self.plays,
                episode_len: self.episode_len,
            }
        }
        /// The files a checkpoint is checked for ([`checkpoint::damage`]), the step in each.
        fn save(&mut self, dir: &Path) -> Result<()> {
            for f in ["online.safetensors", "adam.safetensors"] {
                let t = vec![("plays".to_string(), tch::Tensor::from(self.plays as f32))];
                seqattack_nets::weights::save_tensors_atomic(&t, &dir.join(f))?;
            }
            Ok(std::fs::write(dir.join("env.npz"), self.plays.to_string())?)
        }
        fn restore(&mut self, dir: &Path, s: CounterState, step: u64) -> Result<()> {
            assert_eq!(
                std::fs::read_to_string(dir.join("env.npz"))?,
                step.to_string()
            );
            (self.plays, self.episode_len) = (s.plays, s.episode_len);
            Ok(())
        }
        fn start_fresh(&mut self) {}
        fn save_weights(&self, path: &Path) -> Result<()> {
            Ok(std::fs::write(path, self.plays.to_string())?)
        }
    }

    const CADENCE: Cadence = Cadence {
        total_steps: 30,
        log_every: 5,
        checkpoint_every: 10,
        keep_weights_from: 20,
    };

    fn rng() -> ChaCha8Rng {
        ChaCha8Rng::seed_from_u64(7)
    }

    fn column(path: &Path, k: usize) -> Vec<String> {
        std::fs::read_to_string(path)
            .unwrap()
            .lines()
            .skip(1)
            .map(|l| l.split(',').nth(k).unwrap().to_string())
            .collect()
    }

    #[test]
    fn it_logs_checkpoints_keeps_weights_and_saves_at_the_end() {
        let dir = tempfile::tempdir().unwrap();
        let mut run =
            TrainingLoop::start(Counter::default(), dir.path(), CADENCE, rng(), false).unwrap();
        let out = run.run(None, false).unwrap();
        assert_eq!((out.steps, out.episodes, out.interrupted), (30, 4, false));
        let train = dir.path().join("train.csv");
        assert_eq!(column(&train, 0), ["5", "10", "15", "20", "25", "30"]);
        // Updates at even steps: the window 1–5 holds steps 2 and 4, mean loss 3.
        assert_eq!(column(&train, 1)[0], "3.000000");
        assert_eq!(column(&train, 2), ["2", "5", "7", "10", "12", "15"]);
        let episodes = dir.path().join("episodes.csv");
        assert_eq!(column(&episodes, 0), ["7", "14", "21", "28"]);
        assert_eq!(column(&episodes, 1), ["1", "2", "3", "4"]);
        for kept in [20, 30] {
            let p = dir
                .path()
                .join(format!("weights-step-{kept:010}.safetensors"));
            assert_eq!(p.exists(), kept == 20, "kept from step 20, not at the end");
        }
        assert_eq!(std::fs::read_to_string(out.final_weights).unwrap(), "30");
        assert!(out.last_checkpoint.ends_with("step-0000000030"));
        assert!(dir.path().join("tb").is_dir(), "TensorBoard events");
    }

    #[test]
    fn a_resumed_run_continues_counters_sampler_and_logs_as_if_never_stopped() {
        let whole = tempfile::tempdir().unwrap();
        let mut a =
            TrainingLoop::start(Counter::default(), whole.path(), CADENCE, rng(), false).unwrap();
        a.run(None, false).unwrap();
        let split = tempfile::tempdir().unwrap();
        let mut b =
            TrainingLoop::start(Counter::default(), split.path(), CADENCE, rng(), false).unwrap();
        // Killed at step 13: the checkpoint of step 10 is what resumes, the rows after it go.
        b.run(Some(13), false).unwrap();
        std::fs::remove_dir_all(split.path().join("checkpoints/step-0000000013")).unwrap();
        std::fs::write(split.path().join("checkpoints/latest"), "step-0000000010").unwrap();
        let draws_before: Vec<u32> = b.learner.draws[..10].to_vec();
        let mut c =
            TrainingLoop::start(Counter::default(), split.path(), CADENCE, rng(), true).unwrap();
        assert_eq!(c.step(), 10);
        c.run(None, false).unwrap();
        let mut draws = draws_before;
        draws.extend(&c.learner.draws);
        assert_eq!(
            draws, a.learner.draws,
            "the sampler continues where it stood"
        );
        for (file, k) in [("train.csv", 2), ("episodes.csv", 1)] {
            assert_eq!(
                column(&split.path().join(file), k),
                column(&whole.path().join(file), k),
                "{file}"
            );
        }
    }

    #[test]
    fn a_taken_directory_nothing_to_resume_and_a_nan_loss_are_refused_by_name() {
        let dir = tempfile::tempdir().unwrap();
        let err = |r: Result<TrainingLoop<Counter>>| r.err().unwrap().to_string();
        let e = err(TrainingLoop::start(
            Counter::default(),
            dir.path(),
            CADENCE,
            rng(),
            true,
        ));
        assert!(e.contains("has no checkpoint to resume from"), "{e}");
        let nan = Counter {
            nan_at: Some(16),
            ..Counter::default()
        };
        let mut run = TrainingLoop::start(nan, dir.path(), CADENCE, rng(), false).unwrap();
        let e = run.run(None, false).unwrap_err().to_string();
        assert!(
            e.contains("loss became NaN at step 16 (update 7)")
                && e.contains("checkpoints/step-0000000010"),
            "{e}"
        );
        let e = err(TrainingLoop::start(
            Counter::default(),
            dir.path(),
            CADENCE,
            rng(),
            false,
        ));
        assert!(e.contains("already holds a run; use --resume"), "{e}");
    }
}
