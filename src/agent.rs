//! Agents that choose Pong actions from the observation stack.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Picks an action (index into Pong's minimal set) from a [4, 84, 84] 8-bit observation.
pub trait Policy {
    fn act(&mut self, obs: &[u8]) -> usize;
    /// A name for logs.
    fn name(&self) -> String;
}

/// Uniformly random actions, seeded.
pub struct RandomAgent {
    rng: ChaCha8Rng,
    actions: usize,
}

impl RandomAgent {
    pub fn new(seed: u64, actions: usize) -> Self {
        RandomAgent {
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x05EE_DAC7),
            actions,
        }
    }
}

impl Policy for RandomAgent {
    fn act(&mut self, _obs: &[u8]) -> usize {
        self.rng.random_range(0..self.actions)
    }
    fn name(&self) -> String {
        "random".into()
    }
}
