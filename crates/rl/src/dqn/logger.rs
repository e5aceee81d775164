//! Training logs people use: per-episode and periodic CSVs plus TensorBoard scalars under
//! `charts/` and `losses/` (as CleanRL names them).

use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

use super::tensorboard::EventWriter;

/// A CSV file that is appended to across resumptions.
pub struct Csv {
    out: BufWriter<File>,
}

impl Csv {
    /// Open for appending; write `header` if the file is new. On resume (`keep_upto` =
    /// the checkpoint's step), rows whose first column (the step) lies beyond it are dropped:
    /// they came after the checkpoint. A fresh run (`None`) starts the log afresh, saying so
    /// when an earlier run (one that stopped before its first checkpoint) left one.
    pub fn open(path: &Path, header: &[&str], keep_upto: Option<u64>) -> Result<Self> {
        match keep_upto {
            Some(limit) if path.exists() => truncate_after(path, limit)?,
            None if std::fs::metadata(path).is_ok_and(|m| m.len() > 0) => {
                eprintln!(
                    "note: {} holds the log of an earlier run that stopped before its first checkpoint; starting it afresh",
                    path.display()
                );
                std::fs::remove_file(path)
                    .with_context(|| format!("cannot replace log {}", path.display()))?;
            }
            _ => {}
        }
        let new = !path.exists() || std::fs::metadata(path)?.len() == 0;
        let f = OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .with_context(|| format!("cannot open log {}", path.display()))?;
        let mut out = BufWriter::new(f);
        if new {
            writeln!(out, "{}", header.join(","))?;
        }
        Ok(Csv { out })
    }

    pub fn row(&mut self, fields: &[String]) -> Result<()> {
        writeln!(self.out, "{}", fields.join(","))?;
        Ok(())
    }

    pub fn flush(&mut self) -> Result<()> {
        self.out.flush()?;
        Ok(())
    }
}

fn truncate_after(path: &Path, limit: u64) -> Result<()> {
    let f = File::open(path)?;
    let mut kept = Vec::new();
    for (i, line) in BufReader::new(f).lines().enumerate() {
        let line = line?;
        let keep = i == 0
            || line
                .split(',')
                .next()
                .and_then(|s| s.parse::<u64>().ok())
                .is_some_and(|s| s <= limit);
        if keep {
            kept.push(line);
        }
    }
    seqattack_core::output::write(path, kept.join("\n") + "\n")?;
    Ok(())
}

/// The logs of one run directory.
pub struct RunLogger {
    pub episodes: Csv,
    pub train: Csv,
    pub tb: EventWriter,
    pub dir: PathBuf,
}

/// The first columns of every learner's `episodes.csv`: where the episode ended and its
/// returns (r^O, r^C, the trained reward).
pub const EPISODE_RETURNS: [&str; 6] = [
    "step",
    "episode",
    "frames",
    "return_o",
    "return_c",
    "return_train",
];

/// The TD learner's `episodes.csv` columns: [`EPISODE_RETURNS`], then these.
pub const EPISODE_TAIL: [&str; 3] = ["length", "epsilon", "wall_s"];

/// The TD learner's `train.csv` columns.
pub const TRAIN_HEADER: &[&str] = &[
    "step",
    "loss",
    "mean_q",
    "epsilon",
    "beta",
    "steps_per_s",
    "replay_len",
    "updates",
    "update_ms",
    "wall_s",
];

impl RunLogger {
    /// Open the logs of `run_dir` with the given CSV headers (`resume_step`: see [`Csv::open`]).
    pub fn open(
        run_dir: &Path,
        resume_step: Option<u64>,
        train_header: &[&str],
        episode_header: &[&str],
    ) -> Result<Self> {
        let tb = run_dir.join("tb");
        if resume_step.is_none() && tb.is_dir() {
            // A fresh run: event files of an earlier, checkpoint-less run would mix into its
            // curves.
            for e in std::fs::read_dir(&tb)?.filter_map(|e| e.ok()) {
                if e.file_name()
                    .to_string_lossy()
                    .starts_with("events.out.tfevents.")
                {
                    std::fs::remove_file(e.path())?;
                }
            }
        }
        Ok(RunLogger {
            episodes: Csv::open(&run_dir.join("episodes.csv"), episode_header, resume_step)?,
            train: Csv::open(&run_dir.join("train.csv"), train_header, resume_step)?,
            tb: EventWriter::create(&run_dir.join("tb"))?,
            dir: run_dir.to_path_buf(),
        })
    }

    pub fn flush(&mut self) -> Result<()> {
        self.episodes.flush()?;
        self.train.flush()?;
        self.tb.flush()?;
        Ok(())
    }
}
