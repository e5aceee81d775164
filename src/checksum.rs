//! SHA-256 of files and bytes, hex: the identity of every weight file the toolkit records
//! (eval conditions, ATN runs' victims and directors, study job keys, the model manifest).

use std::path::Path;

/// A file that could not be read to hash it.
#[derive(Debug, thiserror::Error)]
#[error("cannot read {}", path.display())]
pub struct ChecksumError {
    pub path: std::path::PathBuf,
    #[source]
    pub source: std::io::Error,
}

/// SHA-256 of a file, hex.
pub fn sha256_file(path: &Path) -> Result<String, ChecksumError> {
    let bytes = std::fs::read(path).map_err(|source| ChecksumError {
        path: path.to_path_buf(),
        source,
    })?;
    Ok(sha256_hex(&bytes))
}

/// SHA-256 of bytes already in memory, hex.
pub fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest;
    sha2::Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}
