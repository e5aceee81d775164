//! Test support for the unit tests of every seqattack crate (not part of the API).

use std::sync::{Mutex, MutexGuard};

static TORCH_RNG: Mutex<()> = Mutex::new(());

/// Serialise the tests that draw from libtorch's one global generator (network
/// initialisation, `rand`, `randn`), seeding it first when asked: the test harness runs
/// tests on parallel threads, and a seeded test's draws must be its own to be repeatable.
pub fn torch_rng(seed: Option<i64>) -> MutexGuard<'static, ()> {
    let g = TORCH_RNG.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(s) = seed {
        tch::manual_seed(s);
    }
    g
}

/// A 1-D f32 tensor of `v`.
pub fn tensor(v: &[f32]) -> tch::Tensor {
    tch::Tensor::from_slice(v)
}

/// Every element of `x`, flattened.
pub fn values(x: &tch::Tensor) -> Vec<f32> {
    Vec::<f32>::try_from(x.flatten(0, -1)).unwrap()
}
