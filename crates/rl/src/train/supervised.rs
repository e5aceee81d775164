//! The training loop of the director-guided ATN objectives (`imitate`, `directed`;
//! see [`seqattack_attack::directed`] for the objectives and their losses): the attacked victim
//! plays its game with the current ATN, its states fill a ring buffer (DAgger style: the training
//! distribution is the one the attack meets), and every `train_freq` steps one
//! [`supervised_step`] updates θ through the frozen victim. Checkpointed (weights, Adam,
//! emulator, RNG position) and resumable like every training.

use std::path::{Path, PathBuf};
use std::rc::Rc;
use std::time::Instant;

use anyhow::Context;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::{Tensor, nn};

use super::{Result, TrainRunError};
use crate::atn_run::{AtnRunConfig, load_director};
use crate::dqn::checkpoint;
use crate::dqn::logger::Csv;
use seqattack_attack::Budget;
use seqattack_attack::atn::Victim;
use seqattack_attack::directed::{GuidedAtn, greedy, supervised_step};
use seqattack_core::env::{AtariEnv, OBS_LEN, STACK};
use seqattack_nets::adam::Adam;
use seqattack_nets::atn::Atn;
use seqattack_nets::obs_to_tensor;
use seqattack_nets::weights::{load_into, save_atomic};

#[derive(Clone, Debug, Default, Serialize, Deserialize)]
struct SupervisedState {
    step: u64,
    updates: u64,
    episodes: u64,
    adam_step: i64,
    wall_s: f64,
    #[serde(flatten)]
    rng: checkpoint::RngPosition,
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
    csv: Csv,
    /// Seconds spent measuring, taken out of the training wall time it logs.
    spent_s: f64,
}

impl Holdout {
    fn new(
        cfg: &AtnRunConfig,
        director: &Victim,
        run_dir: &Path,
        keep: Option<u64>,
        device: tch::Device,
        states: super::CleanStates,
    ) -> Result<Self> {
        let im = &cfg.imitation;
        let victim_path = Path::new(&cfg.victim);
        let raw = states(victim_path, im.holdout_states, 10, im.holdout_seed)?;
        let states = obs_to_tensor(&raw, im.holdout_states as i64, device);
        let director_targets = greedy(director, &states);
        let (victim, _) = Victim::load_any(victim_path, device, "victim")?;
        let csv = Csv::open(
            &run_dir.join("holdout.csv"),
            &[
                "step",
                "train_wall_s",
                "induced_director",
                "induced_all",
                "states",
            ],
            keep,
        )?;
        Ok(Holdout {
            states,
            director_targets,
            victim,
            csv,
            spent_s: 0.0,
        })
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
        self.csv.row(&[
            step.to_string(),
            format!("{train_wall:.1}"),
            format!("{director:.4}"),
            format!("{all:.4}"),
            n.to_string(),
        ])?;
        self.csv.flush()?;
        Ok((director, all))
    }
}

/// Train an `imitate` or `directed` ATN for the shipped director on Pong (see module docs).
pub fn train_supervised(
    cfg: &AtnRunConfig,
    run_dir: &Path,
    resume: bool,
    progress: bool,
    states: super::CleanStates,
) -> Result<crate::dqn::TrainOutcome> {
    let d = &cfg.dqn;
    let im = &cfg.imitation;
    let device = seqattack_core::device::parse_device(&d.device).map_err(TrainRunError::Device)?;
    seqattack_nets::precision::flush_denormals();
    tch::set_num_threads(d.threads as i32);
    tch::manual_seed(d.seed as i64);
    let (rewards, train_idx) = seqattack_core::reward::game_rewards(&d.reward, d.env.game)?;
    let mut env = AtariEnv::real(d.env.clone(), d.seed, rewards)?;
    let names = env.reward_names();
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
    let victim = Rc::new(victim.computing(compute));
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
    let director = Rc::new(director);
    let before = seqattack_nets::weights::checksum(&victim.vs);
    let budget = Budget::new(cfg.epsilon)?;
    let mut vs = nn::VarStore::new(device);
    let mut guided = GuidedAtn {
        atn: Atn::conditioned(&vs.root(), &cfg.atn, actions).with_compute(compute),
        conditioned: cfg.atn.is_conditioned(),
        actions,
        radius: budget.radius(),
    };
    let mut params: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
    params.sort_by(|a, b| a.0.cmp(&b.0));
    let tensors: Vec<Tensor> = params.iter().map(|(_, t)| t.shallow_clone()).collect();
    let mut opt = Adam::new(&tensors, d.lr, d.adam_eps);
    let mut rng = ChaCha8Rng::seed_from_u64(d.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0xA7);
    let mut st = SupervisedState::default();
    let ckpt = checkpoint::latest(run_dir)?;
    match (resume, &ckpt) {
        (true, None) => return Err(TrainRunError::NothingToResume(run_dir.to_path_buf())),
        (false, Some(_)) => return Err(TrainRunError::RunDirTaken(run_dir.to_path_buf())),
        _ => {}
    }
    if let Some(dir) = &ckpt {
        st = serde_json::from_str(
            &std::fs::read_to_string(dir.join("state.json"))
                .with_context(|| format!("checkpoint {} is incomplete", dir.display()))?,
        )
        .with_context(|| format!("checkpoint {}: bad state.json", dir.display()))?;
        load_into(&mut vs, &dir.join("online.safetensors"))?;
        crate::dqn::trainer::load_adam(&mut opt, &params, &dir.join("adam.safetensors"))?;
        opt.step = st.adam_step;
        env.load_snapshot(&dir.join("env.npz"))
            .with_context(|| format!("checkpoint {}: environment state", dir.display()))?;
        rng = st.rng.restore()?;
        // The state buffer is not checkpointed: it refills (learning_starts steps) first.
    } else {
        if !d.init_from.is_empty() {
            // Continue from another run's θ (e.g. pre-trained with another director).
            load_into(&mut vs, Path::new(&d.init_from))
                .with_context(|| format!("config field dqn.init_from = {}", d.init_from))?;
        }
        env.reset();
    }
    seqattack_core::output::create_dir_named(run_dir)?;
    let keep = (st.step > 0).then_some(st.step);
    let mut train_csv = Csv::open(
        &run_dir.join("train.csv"),
        &[
            "step",
            "loss",
            "batch_induced",
            "director_agreement",
            "mean_delta_l2",
            "steps_per_s",
            "updates",
            "update_ms",
            "wall_s",
        ],
        keep,
    )?;
    let mut episodes_csv = Csv::open(
        &run_dir.join("episodes.csv"),
        &[
            "step",
            "episode",
            "frames",
            "return_o",
            "return_c",
            "return_train",
            "director_agreement",
            "length",
            "wall_s",
        ],
        keep,
    )?;
    let mut holdout = match im.holdout_states {
        0 => None,
        _ => Some(Holdout::new(cfg, &director, run_dir, keep, device, states)?),
    };
    let bar = seqattack_core::progress::bar(d.total_steps, "steps", progress);
    bar.set_position(st.step);
    let mut buffer = StateBuffer::new(im.buffer);
    let refill_until = st.step + d.learning_starts.max(d.batch_size as u64);
    let mut obs = vec![0u8; STACK * OBS_LEN];
    let mut batch = Vec::new();
    let t0 = Instant::now();
    let wall0 = st.wall_s;
    let stop = seqattack_core::interrupt::flag();
    let (mut loss_sum, mut induced_sum, mut n_upd, mut upd_s) = (0f64, 0f64, 0u64, 0f64);
    let (mut agree_win, mut steps_win, mut delta_sum) = (0u64, 0u64, 0f64);
    let (mut ep_ret, mut ep_len, mut ep_agree) = (vec![0f64; names.len()], 0u64, 0u64);
    let mut last_log = (Instant::now(), st.step);
    let ro = names.iter().position(|n| n == "r_o");
    let rc = names.iter().position(|n| n == "r_c");
    while st.step < d.total_steps {
        if stop.load(std::sync::atomic::Ordering::Relaxed) {
            break;
        }
        // Play one step under the current attack.
        env.observation(&mut obs);
        let x = obs_to_tensor(&obs, 1, device);
        let (action, agreed, dl2) = tch::no_grad(|| {
            let mut want = greedy(director.as_ref(), &x);
            if rng.random::<f64>() < im.director_epsilon {
                want = Tensor::from_slice(&[rng.random_range(0..actions)]).to_device(device);
            }
            let adv = guided.perturb(&x, &want);
            let a = greedy(victim.as_ref(), &adv).int64_value(&[0]);
            let dl2 = (&adv - &x).norm().double_value(&[]);
            (a as usize, a == want.int64_value(&[0]), dl2)
        });
        buffer.push(&obs);
        let s = env.step(action);
        st.step += 1;
        steps_win += 1;
        agree_win += agreed as u64;
        ep_agree += agreed as u64;
        delta_sum += dl2;
        ep_len += 1;
        for (acc, r) in ep_ret.iter_mut().zip(&s.rewards) {
            *acc += *r as f64;
        }
        if s.done() {
            st.episodes += 1;
            let get = |i: Option<usize>| i.map(|i| ep_ret[i]).unwrap_or(f64::NAN);
            episodes_csv.row(&[
                st.step.to_string(),
                st.episodes.to_string(),
                (st.step * d.env.frame_skip as u64).to_string(),
                format!("{}", get(ro)),
                format!("{}", get(rc)),
                format!("{}", get(Some(train_idx))),
                format!("{:.4}", ep_agree as f64 / ep_len.max(1) as f64),
                ep_len.to_string(),
                format!("{:.1}", wall0 + t0.elapsed().as_secs_f64()),
            ])?;
            ep_ret.iter_mut().for_each(|r| *r = 0.0);
            (ep_len, ep_agree) = (0, 0);
            env.reset();
        }
        // Learn.
        if st.step >= refill_until && st.step.is_multiple_of(d.train_freq) {
            let tu = Instant::now();
            buffer.sample(d.batch_size, &mut rng, &mut batch);
            let xb = obs_to_tensor(&batch, d.batch_size as i64, device);
            let mut target = greedy(director.as_ref(), &xb);
            if guided.conditioned && im.random_targets > 0.0 {
                let b = d.batch_size as i64;
                let pick: Vec<bool> = (0..b)
                    .map(|_| rng.random::<f64>() < im.random_targets)
                    .collect();
                let rand: Vec<i64> = (0..b).map(|_| rng.random_range(0..actions)).collect();
                let mask = Tensor::from_slice(&pick).to_device(device);
                let rand = Tensor::from_slice(&rand).to_device(device);
                target = rand.where_self(&mask, &target);
            }
            let (lv, induced) = supervised_step(
                &guided,
                victim.as_ref(),
                &xb,
                &target,
                im,
                &mut opt,
                &tensors,
            );
            if !lv.is_finite() {
                return Err(crate::dqn::TrainError::NanLoss {
                    step: st.step,
                    update: st.updates,
                    value: lv,
                    last_checkpoint: checkpoint::latest(run_dir)?
                        .map(|p| p.display().to_string())
                        .unwrap_or_else(|| "none".into()),
                }
                .into());
            }
            st.updates += 1;
            induced_sum += induced;
            loss_sum += lv;
            n_upd += 1;
            upd_s += tu.elapsed().as_secs_f64();
        }
        if st.step.is_multiple_of(d.log_every) {
            let dt = last_log.0.elapsed().as_secs_f64().max(1e-9);
            let f = |v: f64, n: u64| {
                if n > 0 {
                    format!("{:.6}", v / n as f64)
                } else {
                    String::new()
                }
            };
            train_csv.row(&[
                st.step.to_string(),
                f(loss_sum, n_upd),
                f(induced_sum, n_upd),
                f(agree_win as f64, steps_win),
                f(delta_sum, steps_win),
                format!("{:.1}", (st.step - last_log.1) as f64 / dt),
                st.updates.to_string(),
                f(upd_s * 1e3, n_upd),
                format!("{:.1}", wall0 + t0.elapsed().as_secs_f64()),
            ])?;
            train_csv.flush()?;
            episodes_csv.flush()?;
            (loss_sum, induced_sum, n_upd, upd_s) = (0.0, 0.0, 0, 0.0);
            (agree_win, steps_win, delta_sum) = (0, 0, 0.0);
            last_log = (Instant::now(), st.step);
            bar.set_position(st.step);
        }
        if let Some(h) = holdout.as_mut()
            && (st.step.is_multiple_of(im.holdout_every) || st.step == d.total_steps)
        {
            h.measure(&mut guided, st.step, wall0 + t0.elapsed().as_secs_f64())?;
        }
        if st.step.is_multiple_of(d.checkpoint_every) && st.step < d.total_steps {
            st.wall_s = wall0 + t0.elapsed().as_secs_f64();
            write_checkpoint(run_dir, &mut st, &rng, &opt, &params, &vs, &mut env)?;
        }
    }
    bar.finish_and_clear();
    train_csv.flush()?;
    episodes_csv.flush()?;
    st.wall_s = wall0 + t0.elapsed().as_secs_f64();
    let last_checkpoint = write_checkpoint(run_dir, &mut st, &rng, &opt, &params, &vs, &mut env)?;
    let final_weights = run_dir.join("online.safetensors");
    save_atomic(&vs, &final_weights)?;
    if seqattack_nets::weights::checksum(&victim.vs) != before {
        return Err(TrainRunError::VictimChanged);
    }
    Ok(crate::dqn::TrainOutcome {
        steps: st.step,
        episodes: st.episodes,
        interrupted: st.step < d.total_steps,
        final_weights,
        last_checkpoint,
    })
}

fn write_checkpoint(
    run_dir: &Path,
    st: &mut SupervisedState,
    rng: &ChaCha8Rng,
    opt: &Adam,
    params: &[(String, Tensor)],
    vs: &nn::VarStore,
    env: &mut AtariEnv<seqattack_core::env::Emulator>,
) -> Result<PathBuf> {
    st.rng = checkpoint::RngPosition::capture(rng);
    st.adam_step = opt.step;
    let json = serde_json::to_string_pretty(st).expect("the loop state is JSON");
    Ok(checkpoint::write(run_dir, st.step, |dir| {
        save_atomic(vs, &dir.join("online.safetensors"))?;
        crate::dqn::trainer::save_adam(opt, params, &dir.join("adam.safetensors"))?;
        env.save_snapshot(&dir.join("env.npz"))?;
        std::fs::write(dir.join("state.json"), &json)?;
        Ok(())
    })?)
}
