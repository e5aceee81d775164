//! SHA-256 of files and bytes, hex: the identity of every weight file the toolkit records
//! (eval conditions, ATN runs' victims and directors, study job keys, the model manifest).

use std::path::Path;

/// SHA-256 of a file, hex.
pub fn sha256_file(path: &Path) -> Result<String, crate::output::FileError> {
    let bytes = std::fs::read(path).map_err(crate::output::FileError::of("read", path))?;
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
