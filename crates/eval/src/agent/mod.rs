//! Agents that choose actions (indices into the game's minimal set) from the observation stack, and [`spec`]: the one
//! description of an agent and its attack that every command builds from.

mod spec;

/// Where the victim's wrappers come from: re-exported from the run configs (`seqattack-rl`).
pub use seqattack_rl::dqn::config::trained_env;
pub use spec::{AgentError, AgentSpec, AttackKind, AttackSpec, AttackSpecError, Player};

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Picks an action (index into Pong's minimal set) from a [4, 84, 84] 8-bit observation.
pub trait Policy {
    fn act(&mut self, obs: &[u8]) -> usize;
    /// A name for logs.
    fn name(&self) -> String;
    /// How many actions the agent chooses among, when it is fixed (a Q-network's outputs);
    /// `play` refuses a game with another number.
    fn actions(&self) -> Option<usize> {
        None
    }
    /// ‖δ‖₂ and ‖δ‖∞ of the perturbation applied on the last step, when attacked.
    fn last_perturbation(&self) -> Option<(f64, f64)> {
        None
    }
    /// The attacker's success rate so far (policy-induction attacks), when there is one.
    fn attack_success_rate(&self) -> Option<f64> {
        None
    }
    /// The attacker's gradient refinement counts so far (PGD, verified attacks).
    fn attack_counters(&self) -> Option<seqattack_attack::AttackCounters> {
        None
    }
    /// Wall-clock seconds the attacker took on the last step, when attacked.
    fn last_attack_seconds(&self) -> Option<f64> {
        None
    }
    /// δ of the newest frame of the last step ([84 × 84], perturbed − clean), when attacked
    /// and asked to keep it.
    fn last_delta_newest(&self) -> Option<Vec<f32>> {
        None
    }
}

/// A trained Q-network acting greedily (the paper's evaluation takes no random actions), its
/// input optionally perturbed by an attacker (§4).
pub struct GreedyAgent {
    pub victim: std::rc::Rc<dyn seqattack_nets::QFunction>,
    pub attacker: Box<dyn seqattack_attack::Attacker>,
    pub device: tch::Device,
    pub label: String,
    last: Option<(f64, f64)>,
    last_seconds: Option<f64>,
    /// Keep δ of the newest frame each step (for visualisations).
    pub keep_delta: bool,
    last_delta: Option<Vec<f32>>,
    /// The victim's number of outputs, when known.
    pub actions: Option<usize>,
    /// Steps on which the attacker wanted an action, and those on which the victim took it.
    wanted_steps: u64,
    induced: u64,
}

impl GreedyAgent {
    pub fn new(
        victim: std::rc::Rc<dyn seqattack_nets::QFunction>,
        attacker: Box<dyn seqattack_attack::Attacker>,
        device: tch::Device,
        label: String,
    ) -> Self {
        GreedyAgent {
            victim,
            attacker,
            device,
            label,
            last: None,
            last_seconds: None,
            keep_delta: false,
            last_delta: None,
            actions: None,
            wanted_steps: 0,
            induced: 0,
        }
    }
}

impl Policy for GreedyAgent {
    fn act(&mut self, obs: &[u8]) -> usize {
        let x = seqattack_nets::obs_to_tensor(obs, 1, self.device);
        let t = std::time::Instant::now();
        let adv = self.attacker.perturb(&x);
        let attacked = self.attacker.name() != "none";
        self.last_seconds = attacked.then(|| t.elapsed().as_secs_f64());
        self.last = attacked.then(|| seqattack_attack::perturbation_norms(&x, &adv));
        if self.keep_delta && attacked {
            let d = (&adv - &x)
                .get(0)
                .get(3)
                .to_device(tch::Device::Cpu)
                .flatten(0, -1);
            self.last_delta = Vec::<f32>::try_from(&d).ok();
        }
        let action = tch::no_grad(|| {
            self.victim
                .q_values(&adv)
                .argmax(1, false)
                .int64_value(&[0])
        });
        if let Some(w) = self.attacker.wanted() {
            self.wanted_steps += 1;
            self.induced += (w == action) as u64;
        }
        action as usize
    }
    fn name(&self) -> String {
        format!("{} (attack: {})", self.label, self.attacker.name())
    }
    fn actions(&self) -> Option<usize> {
        self.actions
    }
    fn last_perturbation(&self) -> Option<(f64, f64)> {
        self.last
    }
    fn attack_success_rate(&self) -> Option<f64> {
        (self.wanted_steps > 0).then(|| self.induced as f64 / self.wanted_steps as f64)
    }
    fn attack_counters(&self) -> Option<seqattack_attack::AttackCounters> {
        self.attacker.counters()
    }
    fn last_attack_seconds(&self) -> Option<f64> {
        self.last_seconds
    }
    fn last_delta_newest(&self) -> Option<Vec<f32>> {
        self.last_delta.clone()
    }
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
    fn actions(&self) -> Option<usize> {
        Some(self.actions)
    }
}
