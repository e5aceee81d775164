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

/// The repository root the binary was built from: the shipped models, the committed peer
/// scripts and the project's venv are found from it (this crate lives in `crates/core`).
pub fn repo_root() -> std::path::PathBuf {
    let here = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    here.parent()
        .and_then(|crates| crates.parent())
        .unwrap_or(here)
        .to_path_buf()
}
