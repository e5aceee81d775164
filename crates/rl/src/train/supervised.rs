//! The training loop of the director-guided ATN objectives (`imitate`, `directed`;
//! see [`seqattack_attack::directed`] for the objectives and their losses): the attacked victim
//! plays its game with the current ATN, its states fill a ring buffer (DAgger style: the training
//! distribution is the one the attack meets), and every `train_freq` steps one
//! [`supervised_step`] updates θ through the frozen victim. Checkpointed (weights, Adam,
//! emulator, RNG position) and resumable like every training.

use std::path::Path;
use std::rc::Rc;
use std::time::Instant;

use anyhow::Context;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::{Tensor, nn};

use super::{Result, TrainRunError};
use crate::atn_run::{AtnRunConfig, load_director};
use crate::dqn::logger::{Csv, EPISODE_RETURNS};
use crate::training_loop::{
    Cadence, EpisodeEnd, Learner, Row, TrainOutcome, TrainingLoop, Window, fmt6,
};
use seqattack_attack::Budget;
use seqattack_attack::atn::Victim;
use seqattack_attack::directed::{GuidedAtn, greedy, supervised_step};
use seqattack_core::env::{AtariEnv, OBS_LEN, STACK};
use seqattack_nets::adam::Adam;
use seqattack_nets::atn::Atn;
use seqattack_nets::obs_to_tensor;
use seqattack_nets::weights::{load_into, save_atomic};

/// The supervised learner's fields of a checkpoint's `state.json` (the loop's counters and
/// sampler sit beside them).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct SupervisedState {
    adam_step: i64,
}

/// Ring buffer of observation stacks.
struct StateBuffer {
    data: Vec<u8>,
    cap: usize,
    len: usize,
    pos: usize,
}

impl StateBuffer {
    fn new(cap: usize) -> Self {
        StateBuffer {
            data: vec![0; cap * STACK * OBS_LEN],
            cap,
            len: 0,
            pos: 0,
        }
    }
    fn push(&mut self, obs: &[u8]) {
        let n = STACK * OBS_LEN;
        self.data[self.pos * n..(self.pos + 1) * n].copy_from_slice(obs);
        self.pos = (self.pos + 1) % self.cap;
        self.len = (self.len + 1).min(self.cap);
    }
    fn sample(&self, b: usize, rng: &mut ChaCha8Rng, out: &mut Vec<u8>) {
        let n = STACK * OBS_LEN;
        out.clear();
        for _ in 0..b {
            let i = rng.random_range(0..self.len);
            out.extend_from_slice(&self.data[i * n..(i + 1) * n]);
        }
    }
}

/// The held-out induced-target measurement of `[imitation] holdout_states` (see
/// [`seqattack_attack::directed::ImitationConfig`]): clean-play states never trained on, the
/// director's action on each, and an exact-f32 copy of the victim, so that the rate is the
/// one the attack meets at evaluation whatever precision training uses.
struct Holdout {
    states: Tensor,
    director_targets: Tensor,
    victim: Victim,
    /// `holdout.csv`, opened with the run's logs.
    csv: Option<Csv>,
    /// Seconds spent measuring, taken out of the training wall time it logs.
    spent_s: f64,
}

impl Holdout {
    fn new(
        cfg: &AtnRunConfig,
        director: &Victim,
        device: tch::Device,
        states: super::CleanStates,
    ) -> Result<Self> {
        let im = &cfg.imitation;
        let victim_path = Path::new(&cfg.victim);
        let raw = states(victim_path, im.holdout_states, 10, im.holdout_seed)?;
        let states = obs_to_tensor(&raw, im.holdout_states as i64, device);
        let director_targets = greedy(director, &states);
        let (victim, _) = Victim::load_any(victim_path, device, "victim")?;
        Ok(Holdout {
            states,
            director_targets,
            victim,
            csv: None,
            spent_s: 0.0,
        })
    }

    fn open_log(&mut self, run_dir: &Path, keep: Option<u64>) -> anyhow::Result<()> {
        let header = [
            "step",
            "train_wall_s",
            "induced_director",
            "induced_all",
            "states",
        ];
        self.csv = Some(Csv::open(&run_dir.join("holdout.csv"), &header, keep)?);
        Ok(())
    }

    /// Measure `guided` (in exact f32) and log a row: the share of held-out states on which
    /// the victim takes the director's action, and the share of (state, action) pairs induced
    /// over all actions.
    fn measure(&mut self, guided: &mut GuidedAtn, step: u64, wall_s: f64) -> Result<(f64, f64)> {
        let t = Instant::now();
        let compute = guided.atn.compute();
        guided.atn.set_compute(seqattack_nets::Compute::EXACT);
        let director = seqattack_attack::directed::induced_share(
            guided,
            &self.victim,
            &self.states,
            &self.director_targets,
        );
        let n = self.states.size()[0];
        let mut all = 0.0;
        let actions = guided.actions;
        for a in 0..actions {
            let t = Tensor::full([n], a, (tch::Kind::Int64, self.states.device()));
            all +=
                seqattack_attack::directed::induced_share(guided, &self.victim, &self.states, &t);
        }
        all /= actions as f64;
        guided.atn.set_compute(compute);
        // `wall_s` was read before this measurement: only earlier ones are taken out.
        let train_wall = wall_s - self.spent_s;
        self.spent_s += t.elapsed().as_secs_f64();
        let csv = self
            .csv
            .as_mut()
            .expect("holdout.csv is opened before training");
        csv.row(&[
            step.to_string(),
            format!("{train_wall:.1}"),
            format!("{director:.4}"),
            format!("{all:.4}"),
            n.to_string(),
        ])?;
        csv.flush()?;
        Ok((director, all))
    }
}

/// The last columns of a director-guided ATN run's `episodes.csv`, after
/// [`EPISODE_RETURNS`]: the share of steps on which the victim took the director's action
/// (where the TD learner logs ε), the length and the wall time.
const EPISODE_TAIL: [&str; 3] = ["director_agreement", "length", "wall_s"];

const TRAIN_HEADER: &[&str] = &[
    "step",
    "loss",
    "batch_induced",
    "director_agreement",
    "mean_delta_l2",
    "steps_per_s",
    "updates",
    "update_ms",
    "wall_s",
];

/// Sums over the running `train.csv` window and the running episode.
#[derive(Default)]
struct Sums {
    /// Window: induced share of the updates' batches, steps, agreeing steps, ‖δ‖₂.
    induced: f64,
    steps: u64,
    agreed: u64,
    delta_l2: f64,
    /// Episode: returns per reward, length, agreeing steps.
    returns: Vec<f64>,
    episode_len: u64,
    episode_agreed: u64,
}

/// The supervised learner of director-guided ATNs (see the module docs).
pub struct SupervisedLearner {
    cfg: AtnRunConfig,
    env: AtariEnv<seqattack_core::env::Emulator>,
    reward_names: Vec<String>,
    train_idx: usize,
    victim: Rc<Victim>,
    director: Rc<Victim>,
    guided: GuidedAtn,
    vs: nn::VarStore,
    params: Vec<(String, Tensor)>,
    tensors: Vec<Tensor>,
    opt: Adam,
    buffer: StateBuffer,
    /// No update before this step: the state buffer (not checkpointed) fills first.
    refill_until: u64,
    holdout: Option<Holdout>,
    sums: Sums,
    obs: Vec<u8>,
    batch: Vec<u8>,
    device: tch::Device,
}

impl SupervisedLearner {
    /// The environment, the frozen victim and director (refused unless their action counts
    /// and the game's agree), θ (from `dqn.init_from` on a new run) and Adam.
    pub fn new(cfg: &AtnRunConfig, resume: bool, states: super::CleanStates) -> Result<Self> {
        let d = &cfg.dqn;
        let device =
            seqattack_core::device::parse_device(&d.device).map_err(TrainRunError::Device)?;
        seqattack_nets::precision::flush_denormals();
        tch::set_num_threads(d.threads as i32);
        tch::manual_seed(d.seed as i64);
        let (rewards, train_idx) = seqattack_core::reward::game_rewards(&d.reward, d.env.game)?;
        let env = AtariEnv::real(d.env.clone(), d.seed, rewards)?;
        // The victim and θ compute in the configured precision (channels-last); the director
        // only picks targets and plays in f32 as it does at attack time.
        let compute = seqattack_nets::Compute::training(
            seqattack_nets::hardware::resolve_on(
                d.precision,
                device.is_cuda(),
                seqattack_nets::hardware::Cpu::here(),
            )
            .precision,
        );
        let (victim, actions) = Victim::load_any(Path::new(&cfg.victim), device, "victim")?;
        let actions = actions as i64;
        let (director, director_actions) = load_director(cfg, device)?;
        if director_actions != actions || env.num_actions() as i64 != actions {
            return Err(TrainRunError::ActionCount {
                victim: cfg.victim.clone(),
                victim_actions: actions,
                director: cfg.director.clone(),
                director_actions,
                game: d.env.game,
                game_actions: env.num_actions() as i64,
            });
        }
        let budget = Budget::new(cfg.epsilon)?;
        let mut vs = nn::VarStore::new(device);
        let guided = GuidedAtn {
            atn: Atn::conditioned(&vs.root(), &cfg.atn, actions).with_compute(compute),
            conditioned: cfg.atn.is_conditioned(),
            actions,
            radius: budget.radius(),
        };
        let mut params: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
        params.sort_by(|a, b| a.0.cmp(&b.0));
        let tensors: Vec<Tensor> = params.iter().map(|(_, t)| t.shallow_clone()).collect();
        let opt = Adam::new(&tensors, d.lr, d.adam_eps);
        if !resume && !d.init_from.is_empty() {
            // Continue from another run's θ (e.g. pre-trained with another director).
            load_into(&mut vs, Path::new(&d.init_from))
                .with_context(|| format!("config field dqn.init_from = {}", d.init_from))?;
        }
        let holdout = match cfg.imitation.holdout_states {
            0 => None,
            _ => Some(Holdout::new(cfg, &director, device, states)?),
        };
        let reward_names = env.reward_names();
        Ok(SupervisedLearner {
            cfg: cfg.clone(),
            env,
            sums: Sums {
                returns: vec![0.0; reward_names.len()],
                ..Sums::default()
            },
            reward_names,
            train_idx,
            victim: Rc::new(victim.computing(compute)),
            director: Rc::new(director),
            guided,
            vs,
            params,
            tensors,
            opt,
            buffer: StateBuffer::new(cfg.imitation.buffer),
            refill_until: 0,
            holdout,
            obs: vec![0u8; STACK * OBS_LEN],
            batch: Vec::new(),
            device,
        })
    }

    fn refill_from(&mut self, step: u64) {
        let d = &self.cfg.dqn;
        self.refill_until = step + d.learning_starts.max(d.batch_size as u64);
    }

    /// The training targets of a batch: the director's actions, a share of them replaced by
    /// uniformly random ones for a conditioned ATN (`imitation.random_targets`).
    fn targets(&self, xb: &Tensor, rng: &mut ChaCha8Rng) -> Tensor {
        let target = greedy(self.director.as_ref(), xb);
        let share = self.cfg.imitation.random_targets;
        if !self.guided.conditioned || share <= 0.0 {
            return target;
        }
        let b = self.cfg.dqn.batch_size as i64;
        let pick: Vec<bool> = (0..b).map(|_| rng.random::<f64>() < share).collect();
        let rand: Vec<i64> = (0..b)
            .map(|_| rng.random_range(0..self.guided.actions))
            .collect();
        let mask = Tensor::from_slice(&pick).to_device(self.device);
        let rand = Tensor::from_slice(&rand).to_device(self.device);
        rand.where_self(&mask, &target)
    }
}

/// A share as the logs write it (six decimals; empty without any sample).
fn share(v: f64, n: u64) -> String {
    fmt6(if n == 0 { f64::NAN } else { v / n as f64 })
}

impl Learner for SupervisedLearner {
    type State = SupervisedState;
    const TRAIN_HEADER: &'static [&'static str] = TRAIN_HEADER;
    fn episode_header(&self) -> Vec<&'static str> {
        [&EPISODE_RETURNS[..], &EPISODE_TAIL[..]].concat()
    }

    /// Play one step under the current attack, the director choosing the wanted action (a
    /// random one with probability `director_epsilon`); the state joins the buffer.
    fn play(&mut self, rng: &mut ChaCha8Rng, _step: u64) -> anyhow::Result<bool> {
        self.env.observation(&mut self.obs);
        let x = obs_to_tensor(&self.obs, 1, self.device);
        let (actions, device) = (self.guided.actions, self.device);
        let (action, agreed, dl2) = tch::no_grad(|| {
            let mut want = greedy(self.director.as_ref(), &x);
            if rng.random::<f64>() < self.cfg.imitation.director_epsilon {
                want = Tensor::from_slice(&[rng.random_range(0..actions)]).to_device(device);
            }
            let adv = self.guided.perturb(&x, &want);
            let a = greedy(self.victim.as_ref(), &adv).int64_value(&[0]);
            let dl2 = (&adv - &x).norm().double_value(&[]);
            (a as usize, a == want.int64_value(&[0]), dl2)
        });
        self.buffer.push(&self.obs);
        let s = self.env.step(action);
        let m = &mut self.sums;
        m.steps += 1;
        m.agreed += agreed as u64;
        m.episode_agreed += agreed as u64;
        m.delta_l2 += dl2;
        m.episode_len += 1;
        for (acc, r) in m.returns.iter_mut().zip(&s.rewards) {
            *acc += *r as f64;
        }
        Ok(s.done())
    }

    fn end_episode(&mut self, at: &EpisodeEnd) -> anyhow::Result<Row> {
        let m = &mut self.sums;
        let idx = |name: &str| self.reward_names.iter().position(|n| n == name);
        let get = |i: Option<usize>| i.map(|i| m.returns[i]).unwrap_or(f64::NAN);
        let (ro, rc, rt) = (get(idx("r_o")), get(idx("r_c")), get(Some(self.train_idx)));
        let agreement = m.episode_agreed as f64 / m.episode_len.max(1) as f64;
        let fields = vec![
            at.step.to_string(),
            at.episode.to_string(),
            (at.step * self.cfg.dqn.env.frame_skip as u64).to_string(),
            format!("{ro}"),
            format!("{rc}"),
            format!("{rt}"),
            format!("{agreement:.4}"),
            m.episode_len.to_string(),
            format!("{:.1}", at.wall_s),
        ];
        let scalars = vec![
            ("charts/episodic_return", rt as f32),
            ("charts/return_o", ro as f32),
            ("charts/return_c", rc as f32),
            ("charts/director_agreement", agreement as f32),
            ("charts/episodic_length", m.episode_len as f32),
        ];
        m.returns.iter_mut().for_each(|r| *r = 0.0);
        (m.episode_len, m.episode_agreed) = (0, 0);
        self.env.reset();
        Ok(Row { fields, scalars })
    }

    /// One [`supervised_step`] on a batch of buffered states every `train_freq` steps.
    fn learn(&mut self, rng: &mut ChaCha8Rng, step: u64) -> anyhow::Result<Option<f64>> {
        let d = &self.cfg.dqn;
        if step < self.refill_until || !step.is_multiple_of(d.train_freq) {
            return Ok(None);
        }
        self.buffer.sample(d.batch_size, rng, &mut self.batch);
        let xb = obs_to_tensor(&self.batch, d.batch_size as i64, self.device);
        let target = self.targets(&xb, rng);
        let (loss, induced) = supervised_step(
            &self.guided,
            self.victim.as_ref(),
            &xb,
            &target,
            &self.cfg.imitation,
            &mut self.opt,
            &self.tensors,
        );
        if loss.is_finite() {
            self.sums.induced += induced;
        }
        Ok(Some(loss))
    }

    fn train_row(&mut self, w: &Window) -> Row {
        let m = &mut self.sums;
        let fields = vec![
            w.step.to_string(),
            w.loss.map(fmt6).unwrap_or_default(),
            share(m.induced, w.window_updates),
            share(m.agreed as f64, m.steps),
            share(m.delta_l2, m.steps),
            format!("{:.1}", w.steps_per_s),
            w.updates.to_string(),
            w.update_ms.map(|v| format!("{v:.6}")).unwrap_or_default(),
            format!("{:.1}", w.wall_s),
        ];
        let mut scalars = vec![(
            "charts/director_agreement",
            m.agreed as f32 / m.steps.max(1) as f32,
        )];
        if let Some(loss) = w.loss {
            scalars.push(("losses/loss", loss as f32));
            scalars.push((
                "charts/batch_induced",
                (m.induced / w.window_updates as f64) as f32,
            ));
        }
        (m.induced, m.steps, m.agreed, m.delta_l2) = (0.0, 0, 0, 0.0);
        Row { fields, scalars }
    }

    /// The held-out measurement every `holdout_every` steps and at the last.
    fn after_step(&mut self, step: u64, wall_s: f64) -> anyhow::Result<()> {
        let (every, total) = (self.cfg.imitation.holdout_every, self.cfg.dqn.total_steps);
        if let Some(h) = self.holdout.as_mut()
            && (step.is_multiple_of(every) || step == total)
        {
            h.measure(&mut self.guided, step, wall_s)?;
        }
        Ok(())
    }

    fn open_logs(&mut self, run_dir: &Path, keep: Option<u64>) -> anyhow::Result<()> {
        match self.holdout.as_mut() {
            Some(h) => h.open_log(run_dir, keep),
            None => Ok(()),
        }
    }

    fn state(&self) -> SupervisedState {
        SupervisedState {
            adam_step: self.opt.step,
        }
    }

    fn save(&mut self, dir: &Path) -> anyhow::Result<()> {
        save_atomic(&self.vs, &dir.join("online.safetensors"))?;
        crate::dqn::trainer::save_adam(&self.opt, &self.params, &dir.join("adam.safetensors"))?;
        self.env.save_snapshot(&dir.join("env.npz"))?;
        Ok(())
    }

    fn restore(&mut self, dir: &Path, s: SupervisedState, step: u64) -> anyhow::Result<()> {
        load_into(&mut self.vs, &dir.join("online.safetensors"))?;
        crate::dqn::trainer::load_adam(&mut self.opt, &self.params, &dir.join("adam.safetensors"))?;
        self.opt.step = s.adam_step;
        self.env
            .load_snapshot(&dir.join("env.npz"))
            .with_context(|| format!("checkpoint {}: environment state", dir.display()))?;
        // The state buffer is not checkpointed: it refills (learning_starts steps) first.
        self.refill_from(step);
        Ok(())
    }

    fn start_fresh(&mut self) {
        self.refill_from(0);
        self.env.reset();
    }

    fn save_weights(&self, path: &Path) -> anyhow::Result<()> {
        Ok(save_atomic(&self.vs, path)?)
    }
}

/// Train an `imitate` or `directed` ATN for the configured director (see module docs) in the
/// one training loop; the victim's weights are checked unchanged at the end.
pub fn train_supervised(
    cfg: &AtnRunConfig,
    run_dir: &Path,
    resume: bool,
    progress: bool,
    states: super::CleanStates,
) -> Result<TrainOutcome> {
    let d = &cfg.dqn;
    let learner = SupervisedLearner::new(cfg, resume, states)?;
    let before = learner.victim.checksum();
    let rng = ChaCha8Rng::seed_from_u64(d.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0xA7);
    let mut run = TrainingLoop::start(learner, run_dir, Cadence::of(d), rng, resume)?;
    run.stop_on(seqattack_core::interrupt::flag());
    let out = run.run(None, progress)?;
    if run.learner.victim.checksum() != before {
        return Err(TrainRunError::VictimChanged);
    }
    Ok(out)
}
