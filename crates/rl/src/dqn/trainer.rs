//! The DQN learner of OpenAI baselines' `deepq.learn`, which the paper ran (§5.2):
//! ε-greedy acting, replay, an update every `train_freq` steps after `learning_starts`,
//! target sync every `target_update` steps. The one training loop
//! ([`crate::training_loop`]) runs it: checkpointed, resumable and logged.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use anyhow::{Context, Result};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor, nn};

use super::adam::{Adam, clip_grad_norm_per_variable};
use super::config::DqnConfig;
use super::logger::{EPISODE_RETURNS, EPISODE_TAIL, TRAIN_HEADER};
use super::loss::{double_q_target, td_target, weighted_huber_loss};
use super::{QBuilder, QFunction, TrainEnv};
use crate::replay::{Batch, ReplayBuffer, ReplayKind};
use crate::training_loop::{
    Cadence, EpisodeEnd, Learner, Row, TrainOutcome, TrainingLoop, Window, fmt6,
};
use seqattack_core::env::{OBS_LEN, STACK};
use seqattack_nets::obs_to_tensor;
use seqattack_nets::weights::{load_into, save_atomic, save_tensors_atomic};

/// The TD learner's fields of a checkpoint's `state.json` (the loop's counters and sampler
/// sit beside them).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TdState {
    episode_returns: Vec<f64>,
    episode_len: u64,
    episode_start: bool,
    adam_step: i64,
    replay_saved: bool,
    config_toml: String,
}

/// The TD learner (baselines' `deepq.learn`): ε-greedy acting into the replay memory, one
/// double-Q update every `train_freq` steps after `learning_starts`, target sync every
/// `target_update` steps. It plays and learns; [`TrainingLoop`] runs it.
pub struct TdLearner<'a, E: TrainEnv> {
    pub cfg: DqnConfig,
    device: Device,
    online_vs: nn::VarStore,
    target_vs: nn::VarStore,
    online: Box<dyn QFunction>,
    target: Box<dyn QFunction>,
    params: Vec<(String, Tensor)>,
    /// The same parameters without names, as Adam and the update take them.
    tensors: Vec<Tensor>,
    opt: Adam,
    replay: ReplayBuffer,
    env: E,
    /// Index in the env's rewards of the one trained for.
    train_idx: usize,
    reward_names: Vec<String>,
    /// Returns of the running episode per reward, and the trained (clipped) one last.
    episode_returns: Vec<f64>,
    episode_len: u64,
    episode_start: bool,
    config_toml: String,
    /// ε of the last step played (logged with its episode and window).
    last_eps: f64,
    /// Sum of the mean Q of the window's updates.
    q_sum: f64,
    obs: Vec<u8>,
    frame: Vec<u8>,
    batch: Batch,
    _builder: std::marker::PhantomData<&'a ()>,
}

/// A DQN run: the TD learner in the training loop.
pub struct Trainer<'a, E: TrainEnv> {
    run: TrainingLoop<TdLearner<'a, E>>,
}

impl<'a, E: TrainEnv> Trainer<'a, E> {
    /// A new run in `run_dir` (created), or the continuation of its latest checkpoint when
    /// `resume` is set. `train_idx` is the index of the trained reward in the env's rewards.
    pub fn new(
        cfg: DqnConfig,
        run_dir: &Path,
        env: E,
        train_idx: usize,
        build: &QBuilder<'a>,
        resume: bool,
    ) -> Result<Self> {
        let cadence = Cadence::of(&cfg);
        let rng = ChaCha8Rng::seed_from_u64(cfg.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0xD0);
        let learner = TdLearner::new(cfg, env, train_idx, build, resume)?;
        let run = TrainingLoop::start(learner, run_dir, cadence, rng, resume)?;
        seqattack_core::output::write(run_dir.join("config.toml"), &run.learner.config_toml)?;
        Ok(Trainer { run })
    }

    /// Stop at the next step when the flag is raised (Ctrl-C), writing a checkpoint first.
    pub fn stop_on(&mut self, flag: Arc<AtomicBool>) {
        self.run.stop_on(flag);
    }

    pub fn step(&self) -> u64 {
        self.run.step()
    }

    pub fn cfg(&self) -> &DqnConfig {
        &self.run.learner.cfg
    }

    pub fn online_vars(&self) -> &nn::VarStore {
        &self.run.learner.online_vs
    }

    /// Greedy action of the online network.
    pub fn greedy(&self, obs: &[u8]) -> usize {
        self.run.learner.greedy(obs)
    }

    /// Train until `total_steps` (or `stop_at`, if given, for tests that simulate a kill).
    pub fn run(&mut self, stop_at: Option<u64>, progress: bool) -> Result<TrainOutcome> {
        self.run.run(stop_at, progress)
    }

    /// Write a checkpoint of everything needed to continue.
    pub fn checkpoint(&mut self) -> Result<PathBuf> {
        self.run.checkpoint()
    }
}

impl<'a, E: TrainEnv> TdLearner<'a, E> {
    /// The networks (online from `init_from` when set on a new run), Adam and the replay
    /// memory; nothing is written.
    pub fn new(
        cfg: DqnConfig,
        env: E,
        train_idx: usize,
        build: &QBuilder<'a>,
        resume: bool,
    ) -> Result<Self> {
        cfg.validate()?;
        let device =
            seqattack_core::device::parse_device(&cfg.device).map_err(anyhow::Error::msg)?;
        seqattack_nets::precision::flush_denormals();
        tch::set_num_threads(cfg.threads as i32);
        tch::manual_seed(cfg.seed as i64);
        let mut online_vs = nn::VarStore::new(device);
        let online = build(&online_vs.root());
        if !resume && !cfg.init_from.is_empty() {
            // Fine-tuning: names and shapes are checked before anything is copied, and before
            // the run directory exists, so a mismatch leaves nothing behind.
            load_into(&mut online_vs, Path::new(&cfg.init_from))
                .with_context(|| format!("config field init_from = {}", cfg.init_from))?;
        }
        let mut target_vs = nn::VarStore::new(device);
        let target = build(&target_vs.root());
        target_vs.freeze();
        tch::no_grad(|| target_vs.copy(&online_vs))
            .context("target network does not match the online network")?;
        let mut params: Vec<(String, Tensor)> = online_vs
            .variables()
            .into_iter()
            .filter(|(_, t)| t.requires_grad())
            .collect();
        params.sort_by(|a, b| a.0.cmp(&b.0));
        let tensors: Vec<Tensor> = params.iter().map(|(_, t)| t.shallow_clone()).collect();
        let opt = Adam::new(&tensors, cfg.lr, cfg.adam_eps);
        let kind = if cfg.replay.prioritized {
            ReplayKind::Prioritized {
                alpha: cfg.replay.alpha,
                eps: cfg.replay.eps,
            }
        } else {
            ReplayKind::Uniform
        };
        let replay = ReplayBuffer::new(cfg.replay.capacity, kind);
        let reward_names = env.reward_names();
        anyhow::ensure!(
            train_idx < reward_names.len(),
            "training reward index {train_idx} out of range"
        );
        let config_toml = toml::to_string(&cfg)?;
        Ok(TdLearner {
            cfg,
            device,
            online_vs,
            target_vs,
            online,
            target,
            params,
            tensors,
            opt,
            replay,
            env,
            train_idx,
            episode_returns: vec![0.0; reward_names.len() + 1],
            reward_names,
            episode_len: 0,
            episode_start: true,
            config_toml,
            last_eps: 1.0,
            q_sum: 0.0,
            obs: vec![0u8; STACK * OBS_LEN],
            frame: vec![0u8; OBS_LEN],
            batch: Batch::default(),
            _builder: std::marker::PhantomData,
        })
    }

    fn epsilon(&self, step: u64) -> f64 {
        self.cfg
            .exploration
            .epsilon((step * self.env.frames_per_step()) as f64)
    }

    /// PER β annealed linearly from β₀ to 1 over the run (baselines).
    fn beta(&self, step: u64) -> f64 {
        let b0 = self.cfg.replay.beta0;
        b0 + (1.0 - b0) * (step as f64 / self.cfg.total_steps as f64).min(1.0)
    }

    /// Greedy action of the online network.
    pub fn greedy(&self, obs: &[u8]) -> usize {
        tch::no_grad(|| {
            let x = obs_to_tensor(obs, 1, self.device);
            self.online.q_values(&x).argmax(1, false).int64_value(&[0]) as usize
        })
    }

    /// The training reward of a step: the trained one, clipped to its sign when configured.
    fn train_reward(&self, r: f32) -> f32 {
        if self.cfg.clip_reward {
            r.signum() * (r != 0.0) as i32 as f32
        } else {
            r
        }
    }

    fn reset_episode(&mut self) {
        self.episode_returns.iter_mut().for_each(|r| *r = 0.0);
        self.episode_len = 0;
        self.episode_start = true;
        self.env.reset();
    }
}

impl<E: TrainEnv> Learner for TdLearner<'_, E> {
    type State = TdState;
    const TRAIN_HEADER: &'static [&'static str] = TRAIN_HEADER;
    fn episode_header(&self) -> Vec<&'static str> {
        [&EPISODE_RETURNS[..], &EPISODE_TAIL[..]].concat()
    }

    /// Act ε-greedily and store the transition.
    fn play(&mut self, rng: &mut ChaCha8Rng, step: u64) -> Result<bool> {
        let eps = self.epsilon(step);
        self.last_eps = eps;
        self.env.observation(&mut self.obs);
        let action = if rng.random::<f64>() < eps {
            rng.random_range(0..self.env.num_actions())
        } else {
            self.greedy(&self.obs)
        };
        self.frame.copy_from_slice(self.env.newest_frame());
        let s = self.env.step(action);
        let r_train = self.train_reward(s.rewards[self.train_idx]);
        self.replay
            .push(&self.frame, action, r_train, s.done(), self.episode_start);
        self.episode_start = false;
        for (acc, v) in self.episode_returns.iter_mut().zip(&s.rewards) {
            *acc += *v as f64;
        }
        let n = self.reward_names.len();
        self.episode_returns[n] += r_train as f64;
        self.episode_len += 1;
        Ok(s.done())
    }

    fn end_episode(&mut self, at: &EpisodeEnd) -> Result<Row> {
        let idx = |name: &str| self.reward_names.iter().position(|n| n == name);
        let get = |i: Option<usize>| i.map(|i| self.episode_returns[i]).unwrap_or(f64::NAN);
        let (ro, rc) = (get(idx("r_o")), get(idx("r_c")));
        let rt = self.episode_returns[self.train_idx];
        let fields = vec![
            at.step.to_string(),
            at.episode.to_string(),
            (at.step * self.env.frames_per_step()).to_string(),
            fmt6(ro),
            fmt6(rc),
            fmt6(rt),
            self.episode_len.to_string(),
            fmt6(self.last_eps),
            format!("{:.1}", at.wall_s),
        ];
        let scalars = vec![
            ("charts/episodic_return", rt as f32),
            ("charts/return_o", ro as f32),
            ("charts/return_c", rc as f32),
            ("charts/episodic_length", self.episode_len as f32),
        ];
        self.reset_episode();
        Ok(Row { fields, scalars })
    }

    /// One gradient step on a replay batch once the memory holds enough.
    fn learn(&mut self, rng: &mut ChaCha8Rng, step: u64) -> Result<Option<f64>> {
        let ready = self.replay.len() as u64
            >= self
                .cfg
                .learning_starts
                .min(self.cfg.replay.capacity as u64)
                .max(self.cfg.batch_size as u64);
        if step <= self.cfg.learning_starts || !ready || !step.is_multiple_of(self.cfg.train_freq) {
            return Ok(None);
        }
        let beta = self.beta(step);
        self.replay
            .sample(self.cfg.batch_size, beta, rng, &mut self.batch);
        let nets = TdNets {
            online: self.online.as_ref(),
            target: self.target.as_ref(),
            params: &self.tensors,
        };
        let out = learn_step(&nets, &mut self.opt, &self.batch, &self.cfg, self.device)?;
        if out.loss.is_finite() {
            self.replay
                .update_priorities(&self.batch.indices, &out.td_abs);
            self.q_sum += out.mean_q;
        }
        Ok(Some(out.loss))
    }

    fn train_row(&mut self, w: &Window) -> Row {
        let loss = w.loss.unwrap_or(f64::NAN);
        let q = match w.window_updates {
            0 => f64::NAN,
            n => self.q_sum / n as f64,
        };
        self.q_sum = 0.0;
        let fields = vec![
            w.step.to_string(),
            fmt6(loss),
            fmt6(q),
            fmt6(self.last_eps),
            fmt6(self.beta(w.step)),
            format!("{:.1}", w.steps_per_s),
            self.replay.len().to_string(),
            w.updates.to_string(),
            w.update_ms.map(|v| format!("{v:.2}")).unwrap_or_default(),
            format!("{:.1}", w.wall_s),
        ];
        let mut scalars = Vec::new();
        if w.window_updates > 0 {
            scalars.push(("losses/td_loss", loss as f32));
            scalars.push(("losses/q_values", q as f32));
        }
        scalars.push(("charts/epsilon", self.last_eps as f32));
        Row { fields, scalars }
    }

    /// Target sync every `target_update` steps once learning has started.
    fn after_step(&mut self, step: u64, _wall_s: f64) -> Result<()> {
        if step > self.cfg.learning_starts && step.is_multiple_of(self.cfg.target_update) {
            tch::no_grad(|| self.target_vs.copy(&self.online_vs))?;
        }
        Ok(())
    }

    fn state(&self) -> TdState {
        TdState {
            episode_returns: self.episode_returns.clone(),
            episode_len: self.episode_len,
            episode_start: self.episode_start,
            adam_step: self.opt.step,
            replay_saved: self.cfg.save_replay,
            config_toml: self.config_toml.clone(),
        }
    }

    fn save(&mut self, dir: &Path) -> Result<()> {
        save_atomic(&self.online_vs, &dir.join("online.safetensors"))?;
        save_atomic(&self.target_vs, &dir.join("target.safetensors"))?;
        save_adam(&self.opt, &self.params, &dir.join("adam.safetensors"))?;
        self.env.save_state(&dir.join("env.npz"))?;
        if self.cfg.save_replay {
            self.replay.save(&dir.join("replay.npz"))?;
        }
        Ok(())
    }

    fn restore(&mut self, dir: &Path, s: TdState, _step: u64) -> Result<()> {
        load_into(&mut self.online_vs, &dir.join("online.safetensors"))?;
        load_into(&mut self.target_vs, &dir.join("target.safetensors"))?;
        load_adam(&mut self.opt, &self.params, &dir.join("adam.safetensors"))?;
        self.opt.step = s.adam_step;
        self.env
            .load_state(&dir.join("env.npz"))
            .with_context(|| format!("checkpoint {}: environment state", dir.display()))?;
        if s.replay_saved {
            self.replay.load(&dir.join("replay.npz"))?;
        }
        if s.config_toml != self.config_toml {
            eprintln!("note: resuming with a config that differs from the checkpoint's");
        }
        (self.episode_returns, self.episode_len) = (s.episode_returns, s.episode_len);
        self.episode_start = s.episode_start;
        if !s.replay_saved {
            // A clean continuation: the replay refills before updates resume.
            self.reset_episode();
        }
        Ok(())
    }

    fn start_fresh(&mut self) {
        self.env.reset();
    }

    fn save_weights(&self, path: &Path) -> Result<()> {
        Ok(save_atomic(&self.online_vs, path)?)
    }
}

/// The networks one update touches.
pub struct TdNets<'n> {
    pub online: &'n dyn QFunction,
    pub target: &'n dyn QFunction,
    /// The trained parameters (the online network's, θ only for the ATN).
    pub params: &'n [Tensor],
}

/// What one update reports.
pub struct StepOut {
    pub loss: f64,
    pub mean_q: f64,
    /// |TD| per sample, the new replay priorities.
    pub td_abs: Vec<f32>,
}

/// The DQN objective on a sampled batch (paper eq. 3 with baselines' double-Q target, Huber
/// loss and importance weights), before any gradient: (loss, Q of the taken actions, TD
/// errors). The targets are computed without gradient; everything is f32 whatever the
/// networks compute in.
pub fn td_loss(
    nets: &TdNets,
    batch: &Batch,
    cfg: &DqnConfig,
    device: Device,
) -> (Tensor, Tensor, Tensor) {
    let bi = batch.actions.len() as i64;
    let obs = obs_to_tensor(&batch.obs, bi, device);
    let next = obs_to_tensor(&batch.next_obs, bi, device);
    let actions = Tensor::from_slice(&batch.actions)
        .to_device(device)
        .unsqueeze(1);
    let rewards = Tensor::from_slice(&batch.rewards).to_device(device);
    let dones = Tensor::from_slice(&batch.dones).to_device(device);
    let weights = Tensor::from_slice(&batch.weights).to_device(device);
    let y = tch::no_grad(|| {
        let next_t = nets.target.q_values(&next);
        if cfg.double_q {
            let next_o = nets.online.q_values(&next);
            double_q_target(&rewards, &dones, &next_o, &next_t, cfg.gamma)
        } else {
            td_target(&rewards, &dones, &next_t, cfg.gamma)
        }
    });
    let q = nets
        .online
        .q_values(&obs)
        .gather(1, &actions, false)
        .squeeze_dim(1);
    let td = &q - &y;
    (weighted_huber_loss(&td, &weights), q, td)
}

/// One DQN update on a sampled batch: [`td_loss`], its gradient, per-variable gradient
/// clipping and Adam. No step is taken when the loss is not finite.
pub fn learn_step(
    nets: &TdNets,
    opt: &mut Adam,
    batch: &Batch,
    cfg: &DqnConfig,
    device: Device,
) -> Result<StepOut> {
    let (loss, q, td) = td_loss(nets, batch, cfg, device);
    for t in nets.params {
        let mut g = t.grad();
        if g.defined() {
            let _ = g.zero_();
        }
    }
    loss.backward();
    let loss_v = loss.double_value(&[]);
    if !loss_v.is_finite() {
        return Ok(StepOut {
            loss: loss_v,
            mean_q: f64::NAN,
            td_abs: vec![],
        });
    }
    if cfg.grad_clip > 0.0 {
        clip_grad_norm_per_variable(nets.params, cfg.grad_clip);
    }
    opt.step(nets.params);
    let td_abs = Vec::<f32>::try_from(td.detach().abs().to_device(Device::Cpu))?;
    Ok(StepOut {
        loss: loss_v,
        mean_q: q.detach().mean(Kind::Float).double_value(&[]),
        td_abs,
    })
}

/// Adam's moments as `m.NAME` / `v.NAME` tensors (checkpoints of every trainer).
pub(crate) fn save_adam(opt: &Adam, params: &[(String, Tensor)], path: &Path) -> Result<()> {
    let mut t = Vec::new();
    for (((name, _), m), v) in params.iter().zip(&opt.m).zip(&opt.v) {
        t.push((format!("m.{name}"), m.shallow_clone()));
        t.push((format!("v.{name}"), v.shallow_clone()));
    }
    save_tensors_atomic(&t, path)?;
    Ok(())
}

/// Restore what [`save_adam`] wrote, checking names and shapes.
pub(crate) fn load_adam(opt: &mut Adam, params: &[(String, Tensor)], path: &Path) -> Result<()> {
    let map: std::collections::HashMap<String, Tensor> = Tensor::read_safetensors(path)
        .with_context(|| format!("cannot read optimizer state {}", path.display()))?
        .into_iter()
        .collect();
    for (i, (name, p)) in params.iter().enumerate() {
        for (prefix, dst) in [("m", &mut opt.m[i]), ("v", &mut opt.v[i])] {
            let key = format!("{prefix}.{name}");
            let src = map
                .get(&key)
                .with_context(|| format!("{}: no tensor {key}", path.display()))?;
            anyhow::ensure!(
                src.size() == p.size(),
                "{}: {key} has shape {:?}, expected {:?}",
                path.display(),
                src.size(),
                p.size()
            );
            tch::no_grad(|| dst.copy_(src));
        }
    }
    Ok(())
}
