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
    /// Open for appending; write `header` if the file is new. On resume, rows whose first
    /// column (the step) lies beyond `keep_upto` are dropped: they came after the checkpoint.
    pub fn open(path: &Path, header: &[&str], keep_upto: Option<u64>) -> Result<Self> {
        if let (Some(limit), true) = (keep_upto, path.exists()) {
            truncate_after(path, limit)?;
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
    let tmp = path.with_extension("csv.tmp");
    std::fs::write(&tmp, kept.join("\n") + "\n")?;
    std::fs::rename(&tmp, path)?;
    Ok(())
}

/// The logs of one run directory.
pub struct RunLogger {
    pub episodes: Csv,
    pub train: Csv,
    pub tb: EventWriter,
    pub dir: PathBuf,
}

pub const EPISODE_HEADER: &[&str] = &[
    "step",
    "episode",
    "frames",
    "return_o",
    "return_c",
    "return_train",
    "length",
    "epsilon",
    "wall_s",
];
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
    pub fn open(run_dir: &Path, resume_step: Option<u64>) -> Result<Self> {
        Ok(RunLogger {
            episodes: Csv::open(&run_dir.join("episodes.csv"), EPISODE_HEADER, resume_step)?,
            train: Csv::open(&run_dir.join("train.csv"), TRAIN_HEADER, resume_step)?,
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
