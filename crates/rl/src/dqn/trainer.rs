//! The DQN training loop of OpenAI baselines' `deepq.learn`, which the paper ran (§5.2):
//! ε-greedy acting, replay, an update every `train_freq` steps after `learning_starts`,
//! target sync every `target_update` steps; checkpointed, resumable and logged.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use anyhow::{Context, Result};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor, nn};

use super::adam::{Adam, clip_grad_norm_per_variable};
use super::config::DqnConfig;
use super::logger::RunLogger;
use super::loss::{double_q_target, td_target, weighted_huber_loss};
use super::{QBuilder, QFunction, TrainEnv, checkpoint};
use crate::replay::{Batch, ReplayBuffer, ReplayKind};
use seqattack_core::env::{OBS_LEN, STACK};
use seqattack_nets::obs_to_tensor;
use seqattack_nets::weights::{load_into, save_atomic, save_tensors_atomic};

#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error(
        "loss became {value} at step {step} (update {update}); training stopped. The last good checkpoint is {last_checkpoint}"
    )]
    NanLoss {
        step: u64,
        update: u64,
        value: f64,
        last_checkpoint: String,
    },
}

/// Counters and RNG position saved in `state.json` of every checkpoint.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct LoopState {
    step: u64,
    updates: u64,
    episodes: u64,
    episode_returns: Vec<f64>,
    episode_len: u64,
    episode_start: bool,
    #[serde(flatten)]
    rng: checkpoint::RngPosition,
    adam_step: i64,
    wall_s: f64,
    replay_saved: bool,
    config_toml: String,
}

/// What a finished (or interrupted) run reports.
#[derive(Clone, Debug)]
pub struct TrainOutcome {
    pub steps: u64,
    pub episodes: u64,
    pub interrupted: bool,
    pub final_weights: PathBuf,
    pub last_checkpoint: PathBuf,
}

/// A DQN run: the online and target networks, optimizer, replay, environment and logs.
pub struct Trainer<'a, E: TrainEnv> {
    pub cfg: DqnConfig,
    run_dir: PathBuf,
    device: Device,
    online_vs: nn::VarStore,
    target_vs: nn::VarStore,
    online: Box<dyn QFunction>,
    target: Box<dyn QFunction>,
    params: Vec<(String, Tensor)>,
    opt: Adam,
    replay: ReplayBuffer,
    env: E,
    rng: ChaCha8Rng,
    st: LoopState,
    /// Index in the env's rewards of the one trained for.
    train_idx: usize,
    reward_names: Vec<String>,
    stop: Option<Arc<AtomicBool>>,
    _builder: std::marker::PhantomData<&'a ()>,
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
        std::fs::create_dir_all(run_dir)
            .with_context(|| format!("cannot create run directory {}", run_dir.display()))?;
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
        let mut opt = Adam::new(&tensors, cfg.lr, cfg.adam_eps);
        let kind = if cfg.replay.prioritized {
            ReplayKind::Prioritized {
                alpha: cfg.replay.alpha,
                eps: cfg.replay.eps,
            }
        } else {
            ReplayKind::Uniform
        };
        let mut replay = ReplayBuffer::new(cfg.replay.capacity, kind);
        let reward_names = env.reward_names();
        anyhow::ensure!(
            train_idx < reward_names.len(),
            "training reward index {train_idx} out of range"
        );
        let rng = ChaCha8Rng::seed_from_u64(cfg.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0xD0);
        let config_toml = toml::to_string(&cfg)?;
        let mut st = LoopState {
            step: 0,
            updates: 0,
            episodes: 0,
            episode_returns: vec![0.0; reward_names.len() + 1],
            episode_len: 0,
            episode_start: true,
            rng: checkpoint::RngPosition {
                rng_word_pos: "0".into(),
                ..Default::default()
            },
            adam_step: 0,
            wall_s: 0.0,
            replay_saved: false,
            config_toml,
        };
        let mut env = env;
        let mut rng = rng;
        let ckpt = if resume {
            checkpoint::latest(run_dir)?
        } else {
            None
        };
        if resume && ckpt.is_none() {
            anyhow::bail!(
                "--resume: {} has no checkpoint to resume from",
                run_dir.display()
            );
        }
        // A checkpoint there, intact or damaged, means a run: never started over silently.
        if !resume && checkpoint::latest(run_dir).map_or(true, |c| c.is_some()) {
            anyhow::bail!(
                "run directory {} already holds a run; use --resume to continue it or choose another --run-dir",
                run_dir.display()
            );
        }
        if let Some(dir) = &ckpt {
            let s: LoopState = serde_json::from_str(
                &std::fs::read_to_string(dir.join("state.json"))
                    .with_context(|| format!("checkpoint {} is incomplete", dir.display()))?,
            )
            .with_context(|| format!("checkpoint {}: bad state.json", dir.display()))?;
            load_into(&mut online_vs, &dir.join("online.safetensors"))?;
            load_into(&mut target_vs, &dir.join("target.safetensors"))?;
            load_adam(&mut opt, &params, &dir.join("adam.safetensors"))?;
            opt.step = s.adam_step;
            env.load_state(&dir.join("env.npz"))
                .with_context(|| format!("checkpoint {}: environment state", dir.display()))?;
            if s.replay_saved {
                replay.load(&dir.join("replay.npz"))?;
            }
            rng = s.rng.restore()?;
            if s.config_toml != st.config_toml {
                eprintln!("note: resuming with a config that differs from the checkpoint's");
            }
            let cfg_toml = st.config_toml.clone();
            st = s;
            st.config_toml = cfg_toml;
            if !st.replay_saved {
                // A clean continuation: the replay refills before updates resume.
                st.episode_start = true;
                env.reset();
                st.episode_returns.iter_mut().for_each(|r| *r = 0.0);
                st.episode_len = 0;
            }
        } else {
            env.reset();
        }
        seqattack_core::output::write(run_dir.join("config.toml"), &st.config_toml)?;
        Ok(Trainer {
            cfg,
            run_dir: run_dir.to_path_buf(),
            device,
            online_vs,
            target_vs,
            online,
            target,
            params,
            opt,
            replay,
            env,
            rng,
            st,
            train_idx,
            reward_names,
            stop: None,
            _builder: std::marker::PhantomData,
        })
    }

    /// Stop at the next step when the flag is raised (Ctrl-C), writing a checkpoint first.
    pub fn stop_on(&mut self, flag: Arc<AtomicBool>) {
        self.stop = Some(flag);
    }

    pub fn step(&self) -> u64 {
        self.st.step
    }

    pub fn online_vars(&self) -> &nn::VarStore {
        &self.online_vs
    }

    fn epsilon(&self) -> f64 {
        self.cfg
            .exploration
            .epsilon((self.st.step * self.env.frames_per_step()) as f64)
    }

    /// PER β annealed linearly from β₀ to 1 over the run (baselines).
    fn beta(&self) -> f64 {
        let b0 = self.cfg.replay.beta0;
        b0 + (1.0 - b0) * (self.st.step as f64 / self.cfg.total_steps as f64).min(1.0)
    }

    /// Greedy action of the online network.
    pub fn greedy(&self, obs: &[u8]) -> usize {
        tch::no_grad(|| {
            let x = obs_to_tensor(obs, 1, self.device);
            self.online.q_values(&x).argmax(1, false).int64_value(&[0]) as usize
        })
    }

    /// Train until `total_steps` (or `stop_at`, if given, for tests that simulate a kill).
    pub fn run(&mut self, stop_at: Option<u64>, progress: bool) -> Result<TrainOutcome> {
        let mut log = RunLogger::open(&self.run_dir, (self.st.step > 0).then_some(self.st.step))?;
        let total = self.cfg.total_steps;
        let end = stop_at.unwrap_or(total).min(total);
        let bar = seqattack_core::progress::bar(total, "steps", progress);
        bar.set_position(self.st.step);
        let mut obs = vec![0u8; STACK * OBS_LEN];
        let mut batch = Batch::default();
        let t0 = Instant::now();
        let wall0 = self.st.wall_s;
        let mut last_log = (Instant::now(), self.st.step);
        let (mut loss_sum, mut q_sum, mut n_upd, mut upd_time) = (0f64, 0f64, 0u64, 0f64);
        let mut last_ckpt = checkpoint::latest(&self.run_dir)?
            .map(|p| p.display().to_string())
            .unwrap_or_else(|| "none".into());
        let mut interrupted = false;
        let mut frame = vec![0u8; OBS_LEN];
        while self.st.step < end {
            if self
                .stop
                .as_ref()
                .is_some_and(|f| f.load(Ordering::Relaxed))
            {
                interrupted = true;
                break;
            }
            // Act ε-greedily.
            let eps = self.epsilon();
            self.env.observation(&mut obs);
            let action = if self.rng.random::<f64>() < eps {
                self.rng.random_range(0..self.env.num_actions())
            } else {
                self.greedy(&obs)
            };
            frame.copy_from_slice(self.env.newest_frame());
            let s = self.env.step(action);
            let r = s.rewards[self.train_idx];
            let r_train = if self.cfg.clip_reward {
                r.signum() * (r != 0.0) as i32 as f32
            } else {
                r
            };
            self.replay
                .push(&frame, action, r_train, s.done(), self.st.episode_start);
            self.st.episode_start = false;
            for (acc, v) in self.st.episode_returns.iter_mut().zip(&s.rewards) {
                *acc += *v as f64;
            }
            let n = self.reward_names.len();
            self.st.episode_returns[n] += r_train as f64;
            self.st.episode_len += 1;
            self.st.step += 1;
            let step = self.st.step;
            if s.done() {
                self.end_episode(&mut log, eps, wall0 + t0.elapsed().as_secs_f64())?;
                self.env.reset();
                self.st.episode_start = true;
            }
            // Learn.
            let ready = self.replay.len() as u64
                >= self
                    .cfg
                    .learning_starts
                    .min(self.cfg.replay.capacity as u64)
                    .max(self.cfg.batch_size as u64);
            if step > self.cfg.learning_starts && ready && step.is_multiple_of(self.cfg.train_freq)
            {
                let tu = Instant::now();
                let (loss, mean_q) = self.update(&mut batch)?;
                upd_time += tu.elapsed().as_secs_f64();
                if !loss.is_finite() {
                    return Err(TrainError::NanLoss {
                        step,
                        update: self.st.updates,
                        value: loss,
                        last_checkpoint: last_ckpt,
                    }
                    .into());
                }
                loss_sum += loss;
                q_sum += mean_q;
                n_upd += 1;
            }
            if step > self.cfg.learning_starts && step.is_multiple_of(self.cfg.target_update) {
                tch::no_grad(|| self.target_vs.copy(&self.online_vs))?;
            }
            if step.is_multiple_of(self.cfg.log_every) {
                let dt = last_log.0.elapsed().as_secs_f64().max(1e-9);
                let sps = (step - last_log.1) as f64 / dt;
                let (l, q) = if n_upd > 0 {
                    (loss_sum / n_upd as f64, q_sum / n_upd as f64)
                } else {
                    (f64::NAN, f64::NAN)
                };
                log.train.row(&[
                    step.to_string(),
                    fmt(l),
                    fmt(q),
                    fmt(eps),
                    fmt(self.beta()),
                    format!("{sps:.1}"),
                    self.replay.len().to_string(),
                    self.st.updates.to_string(),
                    if n_upd > 0 {
                        format!("{:.2}", upd_time * 1e3 / n_upd as f64)
                    } else {
                        String::new()
                    },
                    format!("{:.1}", wall0 + t0.elapsed().as_secs_f64()),
                ])?;
                if n_upd > 0 {
                    log.tb.scalar("losses/td_loss", step as i64, l as f32)?;
                    log.tb.scalar("losses/q_values", step as i64, q as f32)?;
                }
                log.tb.scalar("charts/epsilon", step as i64, eps as f32)?;
                log.tb.scalar("charts/SPS", step as i64, sps as f32)?;
                log.flush()?;
                (loss_sum, q_sum, n_upd, upd_time) = (0.0, 0.0, 0, 0.0);
                last_log = (Instant::now(), step);
                bar.set_position(step);
            }
            if step.is_multiple_of(self.cfg.checkpoint_every) && step < total {
                self.st.wall_s = wall0 + t0.elapsed().as_secs_f64();
                log.flush()?;
                last_ckpt = self.checkpoint()?.display().to_string();
                if self.cfg.keep_weights_from > 0 && step >= self.cfg.keep_weights_from {
                    let kept = self
                        .run_dir
                        .join(format!("weights-step-{step:010}.safetensors"));
                    save_atomic(&self.online_vs, &kept)?;
                }
            }
        }
        bar.finish_and_clear();
        self.st.wall_s = wall0 + t0.elapsed().as_secs_f64();
        log.flush()?;
        let last = self.checkpoint()?;
        let final_weights = self.run_dir.join("online.safetensors");
        save_atomic(&self.online_vs, &final_weights)?;
        Ok(TrainOutcome {
            steps: self.st.step,
            episodes: self.st.episodes,
            interrupted,
            final_weights,
            last_checkpoint: last,
        })
    }

    fn end_episode(&mut self, log: &mut RunLogger, eps: f64, wall: f64) -> Result<()> {
        self.st.episodes += 1;
        let idx = |name: &str| self.reward_names.iter().position(|n| n == name);
        let get = |i: Option<usize>| i.map(|i| self.st.episode_returns[i]).unwrap_or(f64::NAN);
        let (ro, rc) = (get(idx("r_o")), get(idx("r_c")));
        let rt = self.st.episode_returns[self.train_idx];
        let step = self.st.step;
        log.episodes.row(&[
            step.to_string(),
            self.st.episodes.to_string(),
            (step * self.env.frames_per_step()).to_string(),
            fmt(ro),
            fmt(rc),
            fmt(rt),
            self.st.episode_len.to_string(),
            fmt(eps),
            format!("{wall:.1}"),
        ])?;
        log.tb
            .scalar("charts/episodic_return", step as i64, rt as f32)?;
        log.tb.scalar("charts/return_o", step as i64, ro as f32)?;
        log.tb.scalar("charts/return_c", step as i64, rc as f32)?;
        log.tb.scalar(
            "charts/episodic_length",
            step as i64,
            self.st.episode_len as f32,
        )?;
        self.st.episode_returns.iter_mut().for_each(|r| *r = 0.0);
        self.st.episode_len = 0;
        Ok(())
    }

    /// One gradient step on a replay batch; returns (loss, mean Q of the taken actions).
    fn update(&mut self, batch: &mut Batch) -> Result<(f64, f64)> {
        let beta = self.beta();
        self.replay
            .sample(self.cfg.batch_size, beta, &mut self.rng, batch);
        let tensors: Vec<Tensor> = self.params.iter().map(|(_, t)| t.shallow_clone()).collect();
        let nets = Learner {
            online: self.online.as_ref(),
            target: self.target.as_ref(),
            params: &tensors,
        };
        let out = learn_step(&nets, &mut self.opt, batch, &self.cfg, self.device)?;
        if !out.loss.is_finite() {
            return Ok((out.loss, f64::NAN));
        }
        self.st.updates += 1;
        self.replay.update_priorities(&batch.indices, &out.td_abs);
        Ok((out.loss, out.mean_q))
    }

    /// Write a checkpoint of everything needed to continue.
    pub fn checkpoint(&mut self) -> Result<PathBuf> {
        self.st.rng = checkpoint::RngPosition::capture(&self.rng);
        self.st.adam_step = self.opt.step;
        self.st.replay_saved = self.cfg.save_replay;
        let st = serde_json::to_string_pretty(&self.st)?;
        let (online_vs, target_vs, opt, params) =
            (&self.online_vs, &self.target_vs, &self.opt, &self.params);
        let env = &mut self.env;
        let replay = &self.replay;
        let save_replay = self.cfg.save_replay;
        checkpoint::write(&self.run_dir, self.st.step, |dir| {
            save_atomic(online_vs, &dir.join("online.safetensors"))?;
            save_atomic(target_vs, &dir.join("target.safetensors"))?;
            save_adam(opt, params, &dir.join("adam.safetensors"))?;
            env.save_state(&dir.join("env.npz"))?;
            if save_replay {
                replay.save(&dir.join("replay.npz"))?;
            }
            seqattack_core::output::write(dir.join("state.json"), &st)?;
            Ok(())
        })
    }
}

/// The networks one update touches.
pub struct Learner<'n> {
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
    nets: &Learner,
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
    nets: &Learner,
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

fn fmt(v: f64) -> String {
    if v.is_nan() {
        String::new()
    } else {
        format!("{v:.6}")
    }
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
