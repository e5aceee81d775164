//! The shipped models' manifest (`models/manifest.toml`): for each model its
//! SHA-256, kind, config, seed, agent steps, frames, wall time, machine, precision and
//! evaluation numbers. Loading a weights file that the manifest names verifies its checksum
//! and refuses a mismatch, so a figure is never made with a silently changed model.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

#[derive(Debug, thiserror::Error)]
pub enum ManifestError {
    #[error("cannot read the model manifest {path}: {msg}")]
    Read { path: String, msg: String },
    #[error(
        "{path} has SHA-256 {found}, but {manifest} lists it with {expected}; refusing a changed shipped model (restore it with git, or update the manifest if the change is intended)"
    )]
    Mismatch {
        path: String,
        found: String,
        expected: String,
        manifest: String,
    },
}

/// Evaluation numbers of a model (the paper's protocol, greedy).
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Eval {
    pub r_o: f64,
    pub r_c: f64,
    /// The adversarial goal's return, for a model of a game or goal other than Pong's r^C.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub r_a: Option<f64>,
    /// That goal's file (`goals/NAME.toml`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub goal: Option<String>,
    pub seeds: u32,
    pub frames: u64,
    pub note: String,
}

/// One shipped model.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Entry {
    /// Repository-relative path of the weights.
    pub path: String,
    pub sha256: String,
    /// victim, cr or atn.
    pub kind: String,
    pub what: String,
    pub config: String,
    pub seed: u64,
    pub agent_steps: u64,
    pub frames: u64,
    pub wall_s: f64,
    pub machine: String,
    pub precision: String,
    pub eval: Option<Eval>,
}

#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    #[serde(default)]
    pub model: Vec<Entry>,
}

/// Where the manifest is: `SEQATTACK_MANIFEST`, else the repository's `models/manifest.toml`.
pub fn location() -> PathBuf {
    std::env::var_os("SEQATTACK_MANIFEST")
        .map(PathBuf::from)
        .unwrap_or_else(|| crate::data_home().join("models/manifest.toml"))
}

impl Manifest {
    pub fn load(path: &Path) -> Result<Self, ManifestError> {
        let err = |m: String| ManifestError::Read {
            path: path.display().to_string(),
            msg: m,
        };
        let text = std::fs::read_to_string(path).map_err(|e| err(e.to_string()))?;
        toml::from_str(&text).map_err(|e| err(e.to_string()))
    }

    /// The entry for `weights`, matched by canonical path (paths in the manifest are relative
    /// to the directory above `models/`).
    pub fn entry(&self, base: &Path, weights: &Path) -> Option<&Entry> {
        let want = std::fs::canonicalize(weights).ok()?;
        self.model
            .iter()
            .find(|e| std::fs::canonicalize(base.join(&e.path)).ok().as_ref() == Some(&want))
    }
}

/// If the manifest names `weights`, check its SHA-256. Files it does not name (a user's own
/// victim, a new run) and a missing manifest pass.
pub fn verify(weights: &Path) -> Result<(), ManifestError> {
    let loc = location();
    if !loc.is_file() {
        return Ok(());
    }
    let m = Manifest::load(&loc)?;
    let base = loc
        .parent()
        .and_then(Path::parent)
        .unwrap_or(Path::new("."))
        .to_path_buf();
    let Some(e) = m.entry(&base, weights) else {
        return Ok(());
    };
    let found = crate::checksum::sha256_file(weights).map_err(|x| ManifestError::Read {
        path: weights.display().to_string(),
        msg: x.to_string(),
    })?;
    if found != e.sha256 {
        return Err(ManifestError::Mismatch {
            path: weights.display().to_string(),
            found,
            expected: e.sha256.clone(),
            manifest: loc.display().to_string(),
        });
    }
    Ok(())
}
