//! seqattack's ground layer: the Atari environment (ALE with the DeepMind wrappers, paper
//! §5.1), the rewards and goals it pays (r^O, r^C, TOML goals), and the plumbing every layer
//! above uses: files written atomically, npy/npz, checksums, the model manifest, run locks,
//! the interrupt flag, progress bars and devices. Nothing here knows about networks.
//!
//! Inside, `game` (the games and their RAM size) is below `reward`, and `reward` below `env`:
//! the environment pays rewards; rewards read the game's RAM, not the environment.

pub mod checksum;
pub mod config;
pub mod device;
pub mod env;
pub mod game;
pub mod interrupt;
pub mod manifest;
pub mod npy;
pub mod output;
pub mod progress;
pub mod render;
pub mod reward;
pub mod runlock;
#[doc(hidden)]
pub mod testing;

/// Where seqattack finds its data: the shipped models and `models/manifest.toml`, the goal
/// files, the peer scripts and the project's venv. In this order:
/// 1. `SEQATTACK_HOME`, when set (a copied or `cargo install`ed binary);
/// 2. the checkout holding the working directory: its nearest ancestor with
///    `models/manifest.toml`;
/// 3. the checkout holding the running executable (a build in its `target/`);
/// 4. else the working directory itself (relative paths then mean what they say).
///
/// Nothing is fixed at compile time, so a binary moved elsewhere looks where it runs.
pub fn data_home() -> std::path::PathBuf {
    data_home_found()
        .map(|(p, _)| p)
        .unwrap_or_else(|| std::path::PathBuf::from("."))
}

/// [`data_home`] with how it was found (`"SEQATTACK_HOME"`, `"working directory"`,
/// `"executable"`), or None where none of the three gives one.
pub fn data_home_found() -> Option<(std::path::PathBuf, &'static str)> {
    use std::path::{Path, PathBuf};
    if let Some(h) = std::env::var_os("SEQATTACK_HOME").filter(|h| !h.is_empty()) {
        return Some((PathBuf::from(h), "SEQATTACK_HOME"));
    }
    let checkout = |from: &Path| {
        from.ancestors()
            .find(|d| d.join("models/manifest.toml").is_file())
            .map(Path::to_path_buf)
    };
    if let Some(d) = std::env::current_dir().ok().and_then(|c| checkout(&c)) {
        return Some((d, "working directory"));
    }
    std::env::current_exe()
        .ok()
        .and_then(|e| e.canonicalize().ok())
        .and_then(|e| checkout(&e))
        .map(|d| (d, "executable"))
}
