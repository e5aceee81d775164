//! Atomic checkpoints: each is written into a temporary directory, renamed into place as
//! `checkpoints/step-N`, and only then named by `checkpoints/latest` (itself replaced by
//! rename). A kill at any moment leaves the previous checkpoint whole.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Where a ChaCha8 sampler stands, as a checkpoint's `state.json` stores it (flattened into
/// each trainer's state, so the field names are those of every existing checkpoint).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct RngPosition {
    pub rng_seed: Vec<u8>,
    pub rng_stream: u64,
    pub rng_word_pos: String,
}

impl RngPosition {
    pub fn capture(rng: &ChaCha8Rng) -> Self {
        RngPosition {
            rng_seed: rng.get_seed().to_vec(),
            rng_stream: rng.get_stream(),
            rng_word_pos: rng.get_word_pos().to_string(),
        }
    }

    /// The sampler exactly where it was captured.
    pub fn restore(&self) -> Result<ChaCha8Rng> {
        use rand::SeedableRng;
        let seed: [u8; 32] = self
            .rng_seed
            .clone()
            .try_into()
            .map_err(|_| anyhow::anyhow!("bad rng seed in state.json"))?;
        let mut rng = ChaCha8Rng::from_seed(seed);
        rng.set_stream(self.rng_stream);
        rng.set_word_pos(self.rng_word_pos.parse()?);
        Ok(rng)
    }
}

/// Checkpoints kept besides the newest.
const KEEP_OLD: usize = 1;

pub fn checkpoints_dir(run_dir: &Path) -> PathBuf {
    run_dir.join("checkpoints")
}

/// Write a checkpoint for `step`; `fill` writes the files into the directory it is given.
pub fn write(run_dir: &Path, step: u64, fill: impl FnOnce(&Path) -> Result<()>) -> Result<PathBuf> {
    let dir = checkpoints_dir(run_dir);
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let name = format!("step-{step:010}");
    let tmp = dir.join(format!(".tmp-{name}"));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp)?;
    }
    std::fs::create_dir_all(&tmp)?;
    // A failed write (a full disk, say) removes its temporary: nothing half-written stays.
    let filled = fill(&tmp).and_then(|()| {
        // Durable before it is published: a power cut after the rename cannot leave a named
        // checkpoint with unwritten files.
        seqattack_core::output::sync_tree(&tmp)
            .with_context(|| format!("cannot flush checkpoint {}", tmp.display()))
    });
    if let Err(e) = filled {
        let _ = std::fs::remove_dir_all(&tmp);
        return Err(e.context(format!(
            "cannot write checkpoint {}",
            dir.join(&name).display()
        )));
    }
    let fin = dir.join(&name);
    if fin.exists() {
        std::fs::remove_dir_all(&fin)?;
    }
    std::fs::rename(&tmp, &fin)
        .with_context(|| format!("cannot move checkpoint into {}", fin.display()))?;
    seqattack_core::output::sync_dir(&dir)?;
    seqattack_core::output::write(dir.join("latest"), &name)
        .with_context(|| format!("cannot write {}", dir.join("latest").display()))?;
    prune(&dir, &name)?;
    Ok(fin)
}

fn prune(dir: &Path, newest: &str) -> Result<()> {
    let mut old: Vec<String> = std::fs::read_dir(dir)?
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("step-") && n.as_str() != newest)
        .collect();
    old.sort();
    let drop = old.len().saturating_sub(KEEP_OLD);
    for n in &old[..drop] {
        std::fs::remove_dir_all(dir.join(n))?;
    }
    Ok(())
}

/// What is wrong with a checkpoint directory, structurally, or `None` when it is intact: its
/// `state.json` (written last by both trainers) parses as a JSON object, the files both
/// trainers write (`online.safetensors`, `adam.safetensors`, `env.npz`) are there, the replay
/// memory too where `state.json` says it was saved, and every safetensors file passes the
/// weights loader's own header check ([`seqattack_nets::weights::check_file`]: a truncated one does
/// not). No checksums: a flipped bit inside a tensor passes.
pub fn damage(p: &Path) -> Option<String> {
    let state = match std::fs::read(p.join("state.json")) {
        Err(_) => return Some("state.json is missing".into()),
        Ok(b) => serde_json::from_slice::<serde_json::Value>(&b).ok(),
    };
    let Some(state) = state.as_ref().and_then(|v| v.as_object()) else {
        return Some("state.json is not a JSON object".into());
    };
    let replay = state.get("replay_saved").and_then(|v| v.as_bool()) == Some(true);
    let mut need = vec!["online.safetensors", "adam.safetensors", "env.npz"];
    if replay {
        need.push("replay.npz");
    }
    if let Some(f) = need.iter().find(|f| !p.join(f).is_file()) {
        return Some(format!("{f} is missing"));
    }
    let rd = std::fs::read_dir(p).ok()?;
    rd.filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|f| f.extension().is_some_and(|x| x == "safetensors"))
        .find_map(|f| {
            seqattack_nets::weights::check_file(&f)
                .err()
                .map(|e| e.to_string())
        })
}

/// Whether a checkpoint directory is complete and undamaged ([`damage`]).
pub fn intact(p: &Path) -> bool {
    damage(p).is_none()
}

/// The newest complete checkpoint of a run, if any: the one `checkpoints/latest` names, or,
/// when that file is missing, unreadable or names a missing or incomplete checkpoint, the
/// newest intact `step-*` directory (said on stderr).
pub fn latest(run_dir: &Path) -> Result<Option<PathBuf>> {
    let dir = checkpoints_dir(run_dir);
    let f = dir.join("latest");
    let named = std::fs::read_to_string(&f).ok().map(|n| dir.join(n.trim()));
    // The named checkpoint's damage, if it is there but damaged (said if nothing replaces it).
    let named_damage = named
        .as_ref()
        .filter(|p| p.is_dir())
        .and_then(|p| damage(p).map(|d| (p.clone(), d)));
    if named.as_ref().is_some_and(|p| p.is_dir()) && named_damage.is_none() {
        return Ok(named);
    }
    let mut steps: Vec<PathBuf> = match std::fs::read_dir(&dir) {
        Ok(rd) => rd
            .filter_map(|e| e.ok())
            .map(|e| e.path())
            .filter(|p| {
                p.file_name()
                    .is_some_and(|n| n.to_string_lossy().starts_with("step-"))
                    && intact(p)
            })
            .collect(),
        Err(_) => return Ok(None),
    };
    steps.sort();
    let newest = steps.pop();
    match (&newest, named_damage) {
        (Some(p), Some((bad, why))) => eprintln!(
            "note: checkpoint {} is damaged ({why}); using the newest intact one, {}",
            bad.display(),
            p.display()
        ),
        (Some(p), None) => eprintln!(
            "note: {} is missing or does not name a complete checkpoint; using the newest intact one, {}",
            f.display(),
            p.display()
        ),
        (None, Some((bad, why))) => anyhow::bail!(
            "checkpoint {} is damaged ({why}) and no earlier intact checkpoint is left to resume from",
            bad.display()
        ),
        (None, None) => {}
    }
    Ok(newest)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_failed_write_leaves_no_temporary_and_the_previous_checkpoint() {
        let run = std::env::temp_dir().join(format!("seqattack-ckpt-fail-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&run);
        write(&run, 1, |d| {
            std::fs::write(d.join("state.json"), "{}")?;
            Ok(())
        })
        .unwrap();
        // A write that fails half-way (a full disk, say): a big file written, then an error.
        let e = write(&run, 2, |d| {
            std::fs::write(d.join("online.safetensors"), vec![0u8; 1 << 20])?;
            anyhow::bail!("No space left on device")
        })
        .unwrap_err();
        assert!(format!("{e:#}").contains("step-0000000002"), "{e:#}");
        let left: Vec<String> = std::fs::read_dir(checkpoints_dir(&run))
            .unwrap()
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .collect();
        assert!(left.iter().all(|n| !n.starts_with(".tmp")), "{left:?}");
        assert_eq!(
            std::fs::read_to_string(checkpoints_dir(&run).join("latest")).unwrap(),
            "step-0000000001"
        );
        std::fs::remove_dir_all(&run).unwrap();
    }
}
