//! Experience replay for DQN (paper §3.1, §5.2.1): 100 000 transitions stored as single 8-bit
//! 84×84 frames, stacks rebuilt on sampling; uniform or prioritized (Schaul et al.) with the
//! baselines parameters α = 0.6, β annealed 0.4 → 1, priorities |TD| + 1e-6.

use rand::{Rng, RngExt};
use serde::{Deserialize, Serialize};

use seqattack_core::env::{OBS_LEN, STACK};

/// A segment tree over `capacity` leaves (rounded up to a power of two) answering prefix-sum
/// queries (`find_prefixsum`) and the minimum, as in baselines' `SumSegmentTree` /
/// `MinSegmentTree`. Leaves with priority 0 are never sampled and do not count for the min.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SumTree {
    size: usize,
    sum: Vec<f64>,
    min: Vec<f64>,
}

impl SumTree {
    pub fn new(capacity: usize) -> Self {
        let size = capacity.next_power_of_two();
        SumTree {
            size,
            sum: vec![0.0; 2 * size],
            min: vec![f64::INFINITY; 2 * size],
        }
    }

    /// Set leaf `i` to `p` (0 removes it).
    pub fn set(&mut self, i: usize, p: f64) {
        let mut k = i + self.size;
        self.sum[k] = p;
        self.min[k] = if p > 0.0 { p } else { f64::INFINITY };
        while k > 1 {
            k /= 2;
            self.sum[k] = self.sum[2 * k] + self.sum[2 * k + 1];
            self.min[k] = self.min[2 * k].min(self.min[2 * k + 1]);
        }
    }

    pub fn get(&self, i: usize) -> f64 {
        self.sum[i + self.size]
    }

    pub fn total(&self) -> f64 {
        self.sum[1]
    }

    /// Smallest positive leaf (∞ when empty).
    pub fn min(&self) -> f64 {
        self.min[1]
    }

    /// The highest index `i` with `sum(leaves[..i]) <= mass`, restricted to positive leaves.
    pub fn find_prefixsum(&self, mut mass: f64) -> usize {
        let mut k = 1;
        while k < self.size {
            if self.sum[2 * k] > mass {
                k *= 2;
            } else {
                mass -= self.sum[2 * k];
                k = 2 * k + 1;
            }
        }
        // Float round-off can land on an empty leaf at the right edge: step back to a filled one.
        let mut i = k - self.size;
        while self.sum[i + self.size] <= 0.0 && i > 0 {
            i -= 1;
        }
        i
    }
}

/// How transitions are drawn.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum ReplayKind {
    Uniform,
    /// Proportional prioritized replay.
    Prioritized {
        alpha: f64,
        eps: f64,
    },
}

/// A sampled batch: observations and next observations as [B, 4, 84, 84] u8.
#[derive(Clone, Debug, Default)]
pub struct Batch {
    pub obs: Vec<u8>,
    pub next_obs: Vec<u8>,
    pub actions: Vec<i64>,
    pub rewards: Vec<f32>,
    pub dones: Vec<f32>,
    /// Importance-sampling weights (all 1 for uniform replay).
    pub weights: Vec<f32>,
    pub indices: Vec<usize>,
}

/// Circular replay memory of single frames.
///
/// Slot `i` holds the newest frame of observation s_t, the action a_t, reward r_t and whether
/// the episode ended after it; the next observation is the stack ending at slot `i + 1`.
/// A slot is a sampleable transition once its successor is written (or it ended the episode)
/// and while the three frames before it are still in memory.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ReplayBuffer {
    capacity: usize,
    frames: Vec<u8>,
    actions: Vec<u8>,
    rewards: Vec<f32>,
    dones: Vec<bool>,
    /// The slot's frame is an episode's first observation (stack = 4 copies of it).
    starts: Vec<bool>,
    /// Next slot to write.
    head: usize,
    len: usize,
    kind: ReplayKind,
    tree: Option<SumTree>,
    max_priority: f64,
}

impl ReplayBuffer {
    pub fn new(capacity: usize, kind: ReplayKind) -> Self {
        assert!(
            capacity > STACK + 1,
            "replay capacity must exceed the frame stack"
        );
        ReplayBuffer {
            capacity,
            frames: vec![0u8; capacity * OBS_LEN],
            actions: vec![0; capacity],
            rewards: vec![0.0; capacity],
            dones: vec![false; capacity],
            starts: vec![false; capacity],
            head: 0,
            len: 0,
            kind,
            tree: matches!(kind, ReplayKind::Prioritized { .. }).then(|| SumTree::new(capacity)),
            max_priority: 1.0,
        }
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Store the step taken from observation s_t (given by its newest frame), a_t, r_t, done_t;
    /// `episode_start` when s_t is the reset observation.
    pub fn push(
        &mut self,
        frame: &[u8],
        action: usize,
        reward: f32,
        done: bool,
        episode_start: bool,
    ) {
        let h = self.head;
        self.frames[h * OBS_LEN..(h + 1) * OBS_LEN].copy_from_slice(frame);
        self.actions[h] = action as u8;
        self.rewards[h] = reward;
        self.dones[h] = done;
        self.starts[h] = episode_start;
        self.head = (h + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
        let prio = self.max_priority;
        let ReplayKind::Prioritized { alpha, .. } = self.kind else {
            return;
        };
        let prev = (h + self.capacity - 1) % self.capacity;
        let prev_ok = self.len > 1 && !self.dones[prev] && self.history_ok(prev);
        // The slots whose history was just overwritten stop being sampleable.
        let broken: Vec<usize> = (1..STACK)
            .map(|k| (h + k) % self.capacity)
            .filter(|&j| self.len == self.capacity && !self.history_ok(j))
            .collect();
        let Some(tree) = self.tree.as_mut() else {
            return;
        };
        // A slot is a transition only once its successor is stored (or when terminal).
        tree.set(h, if done { prio.powf(alpha) } else { 0.0 });
        if prev_ok && tree.get(prev) == 0.0 {
            tree.set(prev, prio.powf(alpha));
        }
        for j in broken {
            tree.set(j, 0.0);
        }
    }

    /// Slot `i`'s three predecessors (up to its episode start) are still in memory.
    fn history_ok(&self, i: usize) -> bool {
        if self.len < self.capacity {
            // Nothing overwritten: history before slot 0 does not exist, but slot 0 is a start.
            return true;
        }
        // Distance from the oldest slot (head) to i; history needs up to STACK-1 older slots
        // unless an episode start comes first.
        let age = (i + self.capacity - self.head) % self.capacity;
        if age >= STACK - 1 {
            return true;
        }
        (0..=age).any(|k| self.starts[(i + self.capacity - k) % self.capacity])
    }

    /// Slot `i` can be sampled as a transition.
    pub fn is_valid(&self, i: usize) -> bool {
        if i >= self.len {
            return false;
        }
        let newest = (self.head + self.capacity - 1) % self.capacity;
        (self.dones[i] || i != newest) && self.history_ok(i)
    }

    /// Write the 4-frame stack ending at slot `i` into `out` (oldest first), repeating an
    /// episode's first frame as baselines' FrameStack does at reset.
    pub fn stack_into(&self, i: usize, out: &mut [u8]) {
        let mut src = [i; STACK];
        let mut cur = i;
        for k in (0..STACK - 1).rev() {
            if !self.starts[cur] {
                cur = (cur + self.capacity - 1) % self.capacity;
            }
            src[k] = cur;
        }
        for (k, &s) in src.iter().enumerate() {
            out[k * OBS_LEN..(k + 1) * OBS_LEN]
                .copy_from_slice(&self.frames[s * OBS_LEN..(s + 1) * OBS_LEN]);
        }
    }

    /// Draw `n` transitions; `beta` is the importance-sampling exponent (ignored for uniform).
    pub fn sample<R: Rng>(&self, n: usize, beta: f64, rng: &mut R, batch: &mut Batch) {
        batch.indices.clear();
        batch.weights.clear();
        match (&self.tree, self.kind) {
            (Some(tree), ReplayKind::Prioritized { .. }) => {
                let total = tree.total();
                let seg = total / n as f64;
                for j in 0..n {
                    let mass = (rng.random::<f64>() + j as f64) * seg;
                    batch.indices.push(tree.find_prefixsum(mass));
                }
                let count = self.len as f64;
                let p_min = tree.min() / total;
                let max_w = (p_min * count).powf(-beta);
                for &i in &batch.indices {
                    let p = tree.get(i) / total;
                    batch.weights.push(((p * count).powf(-beta) / max_w) as f32);
                }
            }
            _ => {
                while batch.indices.len() < n {
                    let i = rng.random_range(0..self.len);
                    if self.is_valid(i) {
                        batch.indices.push(i);
                    }
                }
                batch.weights.resize(n, 1.0);
            }
        }
        self.gather(batch);
    }

    fn gather(&self, b: &mut Batch) {
        let n = b.indices.len();
        b.obs.resize(n * STACK * OBS_LEN, 0);
        b.next_obs.resize(n * STACK * OBS_LEN, 0);
        b.actions.clear();
        b.rewards.clear();
        b.dones.clear();
        let sz = STACK * OBS_LEN;
        for (j, &i) in b.indices.iter().enumerate() {
            self.stack_into(i, &mut b.obs[j * sz..(j + 1) * sz]);
            // A terminal transition's next observation is masked out of the target.
            let next = if self.dones[i] {
                i
            } else {
                (i + 1) % self.capacity
            };
            self.stack_into(next, &mut b.next_obs[j * sz..(j + 1) * sz]);
            b.actions.push(self.actions[i] as i64);
            b.rewards.push(self.rewards[i]);
            b.dones.push(if self.dones[i] { 1.0 } else { 0.0 });
        }
    }

    /// New priorities |TD| + eps for sampled transitions (prioritized replay only).
    pub fn update_priorities(&mut self, indices: &[usize], td_abs: &[f32]) {
        let ReplayKind::Prioritized { alpha, eps } = self.kind else {
            return;
        };
        let valid: Vec<bool> = indices.iter().map(|&i| self.is_valid(i)).collect();
        let Some(tree) = self.tree.as_mut() else {
            return;
        };
        for ((&i, &td), ok) in indices.iter().zip(td_abs).zip(valid) {
            let p = td as f64 + eps;
            // A slot overwritten since it was sampled keeps its fresh priority.
            if ok && tree.get(i) > 0.0 {
                tree.set(i, p.powf(alpha));
            }
            self.max_priority = self.max_priority.max(p);
        }
    }
}

impl ReplayBuffer {
    /// Write the whole memory to a `.npz` (for bit-identical resumption).
    pub fn save(&self, path: &std::path::Path) -> Result<(), seqattack_core::npy::NpyError> {
        let mut w = seqattack_core::npy::NpzWriter::create(path)?;
        w.add("frames", &self.frames, &[self.capacity, OBS_LEN])?;
        w.add("actions", &self.actions, &[self.capacity])?;
        w.add("rewards", &self.rewards, &[self.capacity])?;
        let flags: Vec<u8> = self
            .dones
            .iter()
            .zip(&self.starts)
            .map(|(&d, &s)| d as u8 | (s as u8) << 1)
            .collect();
        w.add("flags", &flags, &[self.capacity])?;
        w.add("head_len", &[self.head as i64, self.len as i64], &[2])?;
        w.add("max_priority", &[self.max_priority], &[1])?;
        if let Some(t) = &self.tree {
            let leaves: Vec<f64> = (0..self.capacity).map(|i| t.get(i)).collect();
            w.add("priorities", &leaves, &[self.capacity])?;
        }
        w.finish()?;
        Ok(())
    }

    /// Restore memory saved by [`ReplayBuffer::save`] into a buffer of the same configuration.
    pub fn load(&mut self, path: &std::path::Path) -> Result<(), seqattack_core::npy::NpyError> {
        use seqattack_core::npy::get;
        let m = seqattack_core::npy::read_npz(path)?;
        let (frames, _) = get::<u8>(&m, "frames")?;
        if frames.len() != self.frames.len() {
            let saved = frames.len() / OBS_LEN;
            return Err(seqattack_core::npy::NpyError::Shape(format!(
                "{}: the checkpoint's replay memory holds {saved} slots, but this run's replay.capacity is {}; resume with the capacity it was saved with (--set replay.capacity={saved})",
                path.display(),
                self.capacity
            )));
        }
        self.frames = frames;
        self.actions = get::<u8>(&m, "actions")?.0;
        self.rewards = get::<f32>(&m, "rewards")?.0;
        let flags = get::<u8>(&m, "flags")?.0;
        self.dones = flags.iter().map(|f| f & 1 != 0).collect();
        self.starts = flags.iter().map(|f| f & 2 != 0).collect();
        let hl = get::<i64>(&m, "head_len")?.0;
        self.head = hl[0] as usize;
        self.len = hl[1] as usize;
        self.max_priority = get::<f64>(&m, "max_priority")?.0[0];
        if let Some(t) = self.tree.as_mut() {
            let (p, _) = get::<f64>(&m, "priorities")?;
            for (i, v) in p.into_iter().enumerate() {
                t.set(i, v);
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn frame(v: u8) -> Vec<u8> {
        vec![v; OBS_LEN]
    }

    fn firsts(stack: &[u8]) -> Vec<u8> {
        (0..STACK).map(|k| stack[k * OBS_LEN]).collect()
    }

    #[test]
    fn sum_tree_prefix_sums_and_min() {
        // leaves [1, 0, 3, 2]: prefix sums 1, 1, 4, 6
        let mut t = SumTree::new(4);
        for (i, p) in [1.0, 0.0, 3.0, 2.0].into_iter().enumerate() {
            t.set(i, p);
        }
        assert_eq!(t.total(), 6.0);
        assert_eq!(t.min(), 1.0); // zero leaves do not count
        assert_eq!(t.find_prefixsum(0.5), 0);
        assert_eq!(t.find_prefixsum(1.0), 2); // mass 1.0 falls past leaf 0 and skips empty leaf 1
        assert_eq!(t.find_prefixsum(3.99), 2);
        assert_eq!(t.find_prefixsum(4.0), 3);
        assert_eq!(t.find_prefixsum(5.999), 3);
    }

    #[test]
    fn sum_tree_sampling_frequencies_follow_priorities() {
        let mut t = SumTree::new(3);
        for (i, p) in [1.0, 2.0, 7.0].into_iter().enumerate() {
            t.set(i, p);
        }
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let mut counts = [0usize; 3];
        for _ in 0..100_000 {
            counts[t.find_prefixsum(rng.random::<f64>() * t.total())] += 1;
        }
        for (c, p) in counts.iter().zip([0.1, 0.2, 0.7]) {
            assert!((*c as f64 / 1e5 - p).abs() < 0.01, "{counts:?}");
        }
    }

    #[test]
    fn per_weights_match_baselines_formula() {
        // Priorities after alpha: [1, 2, 7] (set directly), N = 3, beta = 0.5.
        // w_i = (p_i/sum * N)^-beta / (p_min/sum * N)^-beta = (p_i / p_min)^-beta
        // -> [1, 2^-0.5 = 0.70710677, 7^-0.5 = 0.37796447]
        let mut b = ReplayBuffer::new(
            8,
            ReplayKind::Prioritized {
                alpha: 1.0,
                eps: 1e-6,
            },
        );
        b.push(&frame(1), 0, 0.0, true, true);
        b.push(&frame(2), 0, 0.0, true, true);
        b.push(&frame(3), 0, 0.0, true, true);
        let tree = b.tree.as_mut().unwrap();
        tree.set(0, 1.0);
        tree.set(1, 2.0);
        tree.set(2, 7.0);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut batch = Batch::default();
        b.sample(64, 0.5, &mut rng, &mut batch);
        for (&i, &w) in batch.indices.iter().zip(&batch.weights) {
            let want = [1.0f32, 0.70710677, 0.37796447][i];
            assert!((w - want).abs() < 1e-6, "index {i}: {w} vs {want}");
        }
    }

    #[test]
    fn stacks_repeat_the_first_frame_across_episode_starts() {
        let mut b = ReplayBuffer::new(16, ReplayKind::Uniform);
        // Episode A: frames 1, 2 (ends); episode B: frames 10, 11, 12, 13, 14.
        b.push(&frame(1), 0, 0.0, false, true);
        b.push(&frame(2), 1, 1.0, true, false);
        for (k, v) in [10u8, 11, 12, 13, 14].into_iter().enumerate() {
            b.push(&frame(v), 2, 0.0, false, k == 0);
        }
        let mut s = vec![0u8; STACK * OBS_LEN];
        b.stack_into(1, &mut s);
        assert_eq!(firsts(&s), vec![1, 1, 1, 2]);
        b.stack_into(2, &mut s);
        assert_eq!(firsts(&s), vec![10, 10, 10, 10]);
        b.stack_into(4, &mut s);
        assert_eq!(firsts(&s), vec![10, 10, 11, 12]);
        b.stack_into(6, &mut s);
        assert_eq!(firsts(&s), vec![11, 12, 13, 14]);
        // The newest slot has no successor yet; a terminal one is valid on its own.
        assert!(!b.is_valid(6) && b.is_valid(5) && b.is_valid(1));
    }

    #[test]
    fn push_overwrites_when_full_and_invalidates_broken_history() {
        let mut b = ReplayBuffer::new(
            6,
            ReplayKind::Prioritized {
                alpha: 0.6,
                eps: 1e-6,
            },
        );
        for v in 0..8u8 {
            b.push(&frame(v), 0, 0.0, false, v == 0);
        }
        // Slots now hold frames [6, 7, 2, 3, 4, 5]; head = 2 (oldest is frame 2).
        assert_eq!(b.len(), 6);
        let mut s = vec![0u8; STACK * OBS_LEN];
        b.stack_into(1, &mut s);
        assert_eq!(firsts(&s), vec![4, 5, 6, 7]);
        // Frames 2, 3, 4 lost their history (frames 0, 1 are gone): not sampleable.
        for i in [2, 3, 4] {
            assert!(!b.is_valid(i), "slot {i}");
            assert_eq!(b.tree.as_ref().unwrap().get(i), 0.0, "slot {i}");
        }
        assert!(b.is_valid(5) && b.is_valid(0) && !b.is_valid(1));
        assert!(b.tree.as_ref().unwrap().get(5) > 0.0);
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let mut batch = Batch::default();
        b.sample(32, 0.4, &mut rng, &mut batch);
        assert!(
            batch.indices.iter().all(|&i| i == 5 || i == 0),
            "{:?}",
            batch.indices
        );
        // Next observation of slot 5 is the stack ending at slot 0 (frame 6).
        let j = batch.indices.iter().position(|&i| i == 5).unwrap();
        let sz = STACK * OBS_LEN;
        assert_eq!(
            firsts(&batch.next_obs[j * sz..(j + 1) * sz]),
            vec![3, 4, 5, 6]
        );
    }

    #[test]
    fn priorities_update_to_abs_td_plus_eps_pow_alpha() {
        let mut b = ReplayBuffer::new(
            8,
            ReplayKind::Prioritized {
                alpha: 0.5,
                eps: 1e-6,
            },
        );
        for v in 0..4u8 {
            b.push(&frame(v), 0, 0.0, false, v == 0);
        }
        b.update_priorities(&[1], &[4.0]);
        // (4 + 1e-6)^0.5
        assert!((b.tree.as_ref().unwrap().get(1) - 2.00000025).abs() < 1e-7);
        assert_eq!(b.max_priority, 4.000001);
    }
}
