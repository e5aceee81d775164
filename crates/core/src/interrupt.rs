//! The process-wide stop request: Ctrl-C (SIGINT), SIGTERM (what Slurm, `timeout` and
//! container stops send) and SIGHUP set one flag. Trainers watch it and end with a checkpoint;
//! `play` (and so `eval`, `sweep`, `demo`) stops and publishes no output, leaving any older
//! files untouched.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// The flag, registered once: every run of the process (e.g. the stages of `reproduce`)
/// watches the same one.
pub fn flag() -> Arc<AtomicBool> {
    static FLAG: std::sync::OnceLock<Arc<AtomicBool>> = std::sync::OnceLock::new();
    FLAG.get_or_init(|| {
        let stop = Arc::new(AtomicBool::new(false));
        let f = stop.clone();
        // Fails only if another handler exists (embedding programs): then signals are theirs.
        let _ = ctrlc::set_handler(move || f.store(true, Ordering::Relaxed));
        stop
    })
    .clone()
}

/// Whether a stop was requested on `flag` (get it once with [`flag`], outside loops).
pub fn requested(flag: &AtomicBool) -> bool {
    flag.load(Ordering::Relaxed)
}
