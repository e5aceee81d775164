//! One writer per run directory: a training run (`train`, `train --resume`, `train-atn`), a
//! study job and an evaluation's output directory hold an exclusive lock on `DIR/.seqattack.lock`
//! for their whole life, and a second writer is refused before it reads or writes anything,
//! with a message naming the holder.
//!
//! The lock is an advisory `flock(2)` on the file (through [`std::fs::File::try_lock`]), so it
//! is released by the kernel when the holder exits, however it exits: a crashed run never
//! leaves a stale lock behind. The file itself stays (it holds the last holder's pid, host,
//! start time and command line, for the message); its presence means nothing without the
//! lock. Some network filesystems do not enforce `flock` across hosts: on a cluster, give
//! every job its own directory (the study does).

use std::collections::HashSet;
use std::fs::{File, OpenOptions, TryLockError};
use std::io::{Read, Seek, Write};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// The lock file's name inside a run directory.
pub const LOCK_FILE: &str = ".seqattack.lock";

#[derive(Debug, thiserror::Error)]
pub enum LockError {
    #[error(
        "{dir} is in use by another seqattack run ({holder}); two writers would mix their logs, weights and checkpoints. Wait for it to end, or use another directory"
    )]
    Held { dir: String, holder: String },
    #[error("cannot lock {path}: {msg}")]
    Io { path: String, msg: String },
}

/// Directories this process holds, so that nested callers (a study job that runs a training)
/// share the one lock instead of refusing themselves.
static HELD: Mutex<Option<HashSet<PathBuf>>> = Mutex::new(None);

/// An exclusive lock on a run directory, released when dropped.
#[derive(Debug)]
pub struct RunLock {
    file: Option<File>,
    dir: PathBuf,
    /// The directory did not exist before: if the run leaves nothing in it but the lock (it
    /// was refused after locking), it is removed again, so a refusal leaves nothing behind.
    created: bool,
}

impl RunLock {
    /// Lock `dir` (created if missing) for this process, or say who holds it.
    pub fn acquire(dir: &Path) -> Result<RunLock, LockError> {
        let io = |p: &Path, e: std::io::Error| LockError::Io {
            path: p.display().to_string(),
            msg: e.to_string(),
        };
        let created = !dir.exists();
        std::fs::create_dir_all(dir).map_err(|e| io(dir, e))?;
        let key = std::fs::canonicalize(dir).map_err(|e| io(dir, e))?;
        {
            let mut held = HELD.lock().unwrap_or_else(|p| p.into_inner());
            if held.get_or_insert_with(HashSet::new).contains(&key) {
                // Already ours (an outer caller holds it): a guard that releases nothing.
                return Ok(RunLock {
                    file: None,
                    dir: key,
                    created: false,
                });
            }
        }
        let path = key.join(LOCK_FILE);
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(|e| io(&path, e))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(TryLockError::WouldBlock) => {
                let mut holder = String::new();
                let _ = file.read_to_string(&mut holder);
                let holder = holder.trim();
                return Err(LockError::Held {
                    dir: dir.display().to_string(),
                    holder: if holder.is_empty() {
                        "holder unknown: it has not written its name yet".into()
                    } else {
                        holder.replace('\n', ", ")
                    },
                });
            }
            Err(TryLockError::Error(e)) => return Err(io(&path, e)),
        }
        let me = holder_line();
        let written = file
            .set_len(0)
            .and_then(|_| file.rewind())
            .and_then(|_| file.write_all(me.as_bytes()))
            .and_then(|_| file.flush());
        written.map_err(|e| io(&path, e))?;
        HELD.lock()
            .unwrap_or_else(|p| p.into_inner())
            .get_or_insert_with(HashSet::new)
            .insert(key.clone());
        Ok(RunLock {
            file: Some(file),
            dir: key,
            created,
        })
    }
}

impl Drop for RunLock {
    fn drop(&mut self) {
        if let Some(f) = self.file.take() {
            if let Some(held) = HELD.lock().unwrap_or_else(|p| p.into_inner()).as_mut() {
                held.remove(&self.dir);
            }
            let only_lock = self.created
                && std::fs::read_dir(&self.dir).is_ok_and(|rd| {
                    rd.flatten()
                        .all(|e| e.file_name() == std::ffi::OsStr::new(LOCK_FILE))
                });
            if only_lock {
                let _ = std::fs::remove_file(self.dir.join(LOCK_FILE));
                let _ = std::fs::remove_dir(&self.dir);
            }
            let _ = f.unlock();
        }
    }
}

/// `pid P on host H since T: COMMAND`, what a refused writer is told.
fn holder_line() -> String {
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|h| h.trim().to_string())
        .unwrap_or_else(|_| "unknown".into());
    let since = utc_now();
    let cmd: Vec<String> = std::env::args_os()
        .map(|a| a.to_string_lossy().escape_debug().to_string())
        .collect();
    format!(
        "pid {} on host {host} since {since}: {}\n",
        std::process::id(),
        cmd.join(" ")
    )
}

/// The current time in UTC as `YYYY-MM-DD HH:MM:SS UTC`.
fn utc_now() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs() as i64)
        .unwrap_or(0);
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    // Days since 1970-01-01 to a civil date (H. Hinnant's `civil_from_days`).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02} {:02}:{:02}:{:02} UTC",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_lock_in_another_open_file_is_refused_and_nested_ones_share() {
        let d = std::env::temp_dir().join(format!("seqattack-lock-{}", std::process::id()));
        let a = RunLock::acquire(&d).unwrap();
        // Same process, same directory: the nested guard shares the lock.
        let b = RunLock::acquire(&d).unwrap();
        assert!(b.file.is_none());
        drop(b);
        // Another open file description of the lock file cannot take it while `a` holds it.
        let f = File::open(d.join(LOCK_FILE)).unwrap();
        assert!(matches!(f.try_lock(), Err(TryLockError::WouldBlock)));
        drop(a);
        f.try_lock().unwrap();
        drop(f);
        let _ = std::fs::remove_dir_all(&d);
    }
}
