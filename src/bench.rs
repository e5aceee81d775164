//! `seqattack bench …`: our speed measured side by side with a Python peer, reported as a
//! ratio (the machine is noisy; absolute numbers move, ratios much less).

use std::path::PathBuf;
use std::process::Command;
use std::rc::Rc;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tch::{Device, Kind, Tensor, nn};

use crate::attack::atn::{Victim, composite_builder};
use crate::attack::fgsm::FgsmAttack;
use crate::attack::{Attacker, Budget};
use crate::dqn::adam::Adam;
use crate::dqn::{DqnConfig, QFunction, TdNets, learn_step};
use crate::env::emulator::{Console, Emulator, PONG_ACTIONS, SCREEN_RGB_LEN};
use crate::env::{AtariConfig, AtariEnv};
use crate::nets::atn::AtnConfig;
use crate::nets::{Compute, Precision, QNet, QNetConfig};
use crate::replay::Batch;
use crate::reward::{OriginalReward, centre_reward};

pub use crate::data_home;

mod eval;
pub use eval::{EvalBench, bench_eval};

/// The project venv's Python, or `SEQATTACK_PYTHON`.
pub fn python() -> PathBuf {
    std::env::var_os("SEQATTACK_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| data_home().join(".venv/bin/python"))
}

/// Run a committed peer script and parse the JSON line it prints last.
pub fn run_peer(script: &str, args: &[String]) -> Result<serde_json::Value> {
    let py = python();
    let path = data_home().join("scripts").join(script);
    let out = Command::new(&py)
        .arg(&path)
        .args(args)
        .output()
        .with_context(|| format!("cannot run {} {}", py.display(), path.display()))?;
    if !out.status.success() {
        bail!(
            "peer {} failed ({}):\n{}",
            path.display(),
            out.status,
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let stdout = String::from_utf8_lossy(&out.stdout);
    let line = stdout
        .lines()
        .rev()
        .find(|l| l.trim_start().starts_with('{'))
        .with_context(|| format!("peer {} printed no JSON line:\n{stdout}", path.display()))?;
    serde_json::from_str(line).with_context(|| format!("peer printed bad JSON: {line}"))
}

/// The emulator core alone: act per frame, no screen read (the ceiling of any screen path).
pub fn act_frames_per_s(frames: u64, seed: u64) -> Result<f64> {
    let mut emu = Emulator::pong(crate::env::ale_seed(seed)?)?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let t = Instant::now();
    for _ in 0..frames {
        emu.act(PONG_ACTIONS[rng.random_range(0..6)]);
        if emu.game_over() {
            emu.reset_game();
        }
    }
    Ok(frames as f64 / t.elapsed().as_secs_f64())
}

/// Raw emulator: act + RGB screen per frame, random minimal actions.
pub fn raw_frames_per_s(frames: u64, seed: u64) -> Result<f64> {
    let mut emu = Emulator::pong(crate::env::ale_seed(seed)?)?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut screen = vec![0u8; SCREEN_RGB_LEN];
    let t = Instant::now();
    for _ in 0..frames {
        emu.act(PONG_ACTIONS[rng.random_range(0..6)]);
        emu.screen_rgb(&mut screen);
        if emu.game_over() {
            emu.reset_game();
        }
    }
    Ok(frames as f64 / t.elapsed().as_secs_f64())
}

/// Full wrapper stack with r^O and r^C, random actions; emulator frames per second. `rgb`:
/// read RGB screens (`getScreenRGB`) instead of the palette path.
pub fn wrapped_frames_per_s(frames: u64, seed: u64, rgb: bool) -> Result<f64> {
    let mut env = AtariEnv::real(
        AtariConfig::default(),
        seed,
        vec![Box::new(OriginalReward), Box::new(centre_reward())],
    )?;
    if rgb {
        env = env.rgb_path();
    }
    let mut agent = seqattack_eval::agent::RandomAgent::new(seed, env.num_actions());
    let t = Instant::now();
    // The game loop of every evaluation: act, step, observe, reset at an episode's end.
    let mut game = seqattack_eval::game::Game::start(env);
    while game.frames() < frames {
        game.turn(&mut agent, |_, _| Ok(()))?;
    }
    Ok(game.frames() as f64 / t.elapsed().as_secs_f64())
}

/// `seqattack bench env`.
pub fn bench_env(frames: u64, peer: bool) -> Result<()> {
    let seed = 0;
    // Alternate ours and the peer's so both see the same machine noise.
    let ours_act = act_frames_per_s(frames, seed)?;
    let ours_raw = raw_frames_per_s(frames, seed)?;
    let ours_rgb = wrapped_frames_per_s(frames, seed, true)?;
    let ours_wrapped = wrapped_frames_per_s(frames, seed, false)?;
    println!("seqattack emulator alone : {ours_act:>9.0} frames/s (act, no screen)");
    println!("seqattack raw emulator   : {ours_raw:>9.0} frames/s");
    println!("seqattack wrapper, RGB   : {ours_rgb:>9.0} frames/s (getScreenRGB path)");
    println!("seqattack full wrapper   : {ours_wrapped:>9.0} frames/s (palette path)");
    if !peer {
        return Ok(());
    }
    let v = run_peer(
        "bench_env.py",
        &[
            "--frames".into(),
            frames.to_string(),
            "--seed".into(),
            "0".into(),
        ],
    )?;
    let f = |k: &str| {
        v[k].as_f64()
            .with_context(|| format!("peer JSON lacks {k}: {v}"))
    };
    let (peer_raw, peer_wrapped) = (f("raw_frames_per_s")?, f("wrapped_frames_per_s")?);
    let name = v["impl"].as_str().unwrap_or("peer");
    println!("{name:<25}: raw {peer_raw:>9.0} frames/s, wrapped {peer_wrapped:>9.0} frames/s");
    println!("ratio raw     (ours/peer): {:.2}x", ours_raw / peer_raw);
    println!(
        "ratio wrapped (ours/peer): {:.2}x",
        ours_wrapped / peer_wrapped
    );
    Ok(())
}

/// What a PyTorch peer's failure adds: how to get a Python that has torch.
pub(crate) const TORCH_PEER_HINT: &str = "the PyTorch peer needs the full torch wheel: SEQATTACK_TORCH=full ./scripts/bootstrap.sh, or SEQATTACK_PYTHON=<python with torch>";

/// `seqattack bench dqn`: end-to-end DQN training steps/s on real Pong (acting, env, replay,
/// updates), ours and the CleanRL-style PyTorch script `scripts/bench_dqn.py`, same
/// hyperparameters, one after the other. Every row is printed even when the peer fails or the
/// run is interrupted; a failed peer then makes the command fail, after the rows.
pub fn bench_dqn(
    steps: u64,
    learning_starts: u64,
    dueling: bool,
    threads: i64,
    precision: Option<crate::nets::PrecisionSetting>,
    peer: bool,
) -> Result<()> {
    use crate::nets::PrecisionSetting;
    anyhow::ensure!(
        learning_starts < steps,
        "--learning-starts must be below --steps"
    );
    let bench = DqnBench {
        steps,
        learning_starts,
        dueling,
        threads,
    };
    let settings = match precision {
        Some(p) => vec![p],
        None => vec![PrecisionSetting::Fp32, PrecisionSetting::Bf16],
    };
    let updates = (steps - learning_starts) / 4;
    let interrupted = || crate::interrupt::flag().load(std::sync::atomic::Ordering::Relaxed);
    let mut rows: Vec<(String, Precision, f64)> = Vec::new();
    for &setting in &settings {
        let precision = crate::hardware::resolve(setting, tch::Device::Cpu).precision;
        let cfg = bench.config(setting);
        let dir = std::env::temp_dir().join(format!("seqattack-bench-dqn-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let t = Instant::now();
        let out = crate::train::train_pong(cfg, &dir, false, true);
        let _ = std::fs::remove_dir_all(&dir);
        let out = out?;
        let ours = out.steps as f64 / t.elapsed().as_secs_f64();
        let label = setting_label(setting, precision);
        println!(
            "seqattack (tch) {label:<10}: {ours:>7.1} steps/s  ({} steps, {updates} updates, {threads} threads){}",
            out.steps,
            if out.interrupted {
                " (interrupted)"
            } else {
                ""
            }
        );
        rows.push((label, precision, ours));
        if out.interrupted {
            break;
        }
    }
    let mut peers: Vec<(Precision, std::result::Result<f64, String>)> = Vec::new();
    if peer && !interrupted() {
        let mut wanted: Vec<Precision> = rows.iter().map(|r| r.1).collect();
        wanted.dedup();
        for precision in wanted {
            let got = bench.peer_rate(precision);
            match &got {
                Ok(theirs) => println!("pytorch {precision:<18}: {theirs:>7.1} steps/s"),
                Err(e) => println!("pytorch {precision:<18}: failed ({})", first_line(e)),
            }
            peers.push((precision, got));
            if interrupted() {
                break;
            }
        }
    }
    print_dqn_ratios(&rows, &peers);
    if let Some((p, Err(e))) = peers.iter().find(|r| r.1.is_err()) {
        anyhow::bail!("the PyTorch peer failed for {p}: {e}");
    }
    Ok(())
}

/// What `bench dqn` trains, ours and the peer alike.
#[derive(Clone, Copy, Debug)]
struct DqnBench {
    steps: u64,
    learning_starts: u64,
    dueling: bool,
    threads: i64,
}

impl DqnBench {
    /// Our training config in `precision`: the peer's hyperparameters, on the CPU, with no
    /// checkpoint and one log line.
    fn config(&self, precision: crate::nets::PrecisionSetting) -> DqnConfig {
        use crate::dqn::schedule::{Exploration, SchedulePreset};
        let steps = self.steps;
        DqnConfig {
            total_steps: steps,
            learning_starts: self.learning_starts,
            checkpoint_every: steps * 10,
            log_every: steps,
            threads: self.threads,
            device: "cpu".into(),
            precision,
            net: QNetConfig {
                dueling: self.dueling,
                ..Default::default()
            },
            // As the peer: ε 1 → 0.01 over the first 10 % of the steps.
            exploration: Exploration {
                preset: SchedulePreset::Custom,
                scale: 1.0,
                points: vec![(0.0, 1.0), (0.1 * steps as f64 * 4.0, 0.01)],
            },
            ..Default::default()
        }
    }

    /// The PyTorch peer's steps/s in `precision`, or why it failed (the whole chain, one
    /// string).
    fn peer_rate(&self, precision: Precision) -> std::result::Result<f64, String> {
        let mut args: Vec<String> = vec![
            "--steps".into(),
            self.steps.to_string(),
            "--learning-starts".into(),
            self.learning_starts.to_string(),
            "--threads".into(),
            self.threads.to_string(),
        ];
        if self.dueling {
            args.push("--dueling".into());
        }
        if precision == Precision::Bf16 {
            args.push("--bf16".into());
        }
        run_peer("bench_dqn.py", &args)
            .context(TORCH_PEER_HINT)
            .and_then(|v| {
                v["steps_per_s"]
                    .as_f64()
                    .with_context(|| format!("peer JSON lacks steps_per_s: {v}"))
            })
            .map_err(|e| format!("{e:#}"))
    }
}

/// The ratios of `bench dqn`: ours over the peer's in each precision both ran, and our bf16
/// over the peer's fp32.
fn print_dqn_ratios(
    rows: &[(String, Precision, f64)],
    peers: &[(Precision, std::result::Result<f64, String>)],
) {
    let peer_rate = |p: Precision| {
        peers
            .iter()
            .find(|r| r.0 == p)
            .and_then(|r| r.1.as_ref().ok().copied())
    };
    for (label, precision, ours) in rows {
        if let Some(theirs) = peer_rate(*precision) {
            println!("ratio (ours/peer) {label:<8}: {:.2}x", ours / theirs);
        }
    }
    if let (Some(bf16), Some(fp32_peer)) = (
        rows.iter().find(|r| r.1 == Precision::Bf16),
        peer_rate(Precision::Fp32),
    ) {
        println!("ratio (ours bf16 / peer fp32): {:.2}x", bf16.2 / fp32_peer);
    }
}

fn first_line(s: &str) -> &str {
    s.lines().next().unwrap_or(s)
}

/// `seqattack bench atn-train`: `train-atn` end to end (acting through the attacked victim,
/// the environment, replay, updates) on the shipped victim, fp32 then bf16.
pub fn bench_atn_train(
    steps: u64,
    learning_starts: u64,
    preset: crate::nets::atn::AtnPreset,
    objective: crate::attack::atn::Objective,
    threads: i64,
    precisions: &[crate::nets::PrecisionSetting],
) -> Result<()> {
    use crate::atn_run::AtnRunConfig;
    use crate::attack::atn::Objective;
    use crate::nets::PrecisionSetting;
    anyhow::ensure!(
        learning_starts < steps,
        "--learning-starts must be below --steps"
    );
    anyhow::ensure!(!precisions.is_empty(), "--precisions names none");
    let victim = data_home().join("models/pong-dqn-seed1/online.safetensors");
    let mut rates: Vec<(PrecisionSetting, crate::nets::Precision, f64)> = Vec::new();
    for &precision in precisions {
        let resolved = crate::hardware::resolve(precision, tch::Device::Cpu).precision;
        let mut cfg = AtnRunConfig {
            victim: victim.display().to_string(),
            ..Default::default()
        };
        cfg.atn.preset = preset;
        cfg.dqn.total_steps = steps;
        cfg.dqn.learning_starts = learning_starts;
        cfg.dqn.checkpoint_every = steps * 10;
        cfg.dqn.log_every = steps;
        cfg.dqn.threads = threads;
        cfg.dqn.device = "cpu".into();
        cfg.dqn.precision = precision;
        cfg.dqn.replay.capacity = 10_000;
        let updates = match objective {
            Objective::Directed => {
                // Stage 1 of the shipped ATN (experiments/pong-atn-directed-pretrain.toml).
                cfg.objective = Objective::Directed;
                cfg.atn.preset = crate::nets::atn::AtnPreset::Directed;
                cfg.director = cfg.victim.clone();
                cfg.imitation.random_targets = 1.0;
                cfg.imitation.director_epsilon = 0.25;
                cfg.dqn.train_freq = 1;
                cfg.dqn.lr = 1e-3;
                steps - learning_starts
            }
            Objective::Td => (steps - learning_starts) / 4,
            other => anyhow::bail!("bench atn-train measures td or directed, not {other}"),
        };
        let dir = std::env::temp_dir().join(format!(
            "seqattack-bench-atn-{}-{precision}",
            std::process::id()
        ));
        let _ = std::fs::remove_dir_all(&dir);
        let t = Instant::now();
        let out = crate::train::train_atn_pong(cfg, &dir, false, true, &crate::play::clean_states)?;
        let rate = out.steps as f64 / t.elapsed().as_secs_f64();
        let _ = std::fs::remove_dir_all(&dir);
        println!(
            "train-atn {objective} {:<12}: {rate:>7.1} agent steps/s  ({steps} steps, {updates} updates, {threads} threads, preset {:?})",
            setting_label(precision, resolved),
            cfg_preset(objective, preset)
        );
        rates.push((precision, resolved, rate));
        if out.interrupted {
            println!("(interrupted after {} steps)", out.steps);
            break;
        }
    }
    let rate = |p: PrecisionSetting| rates.iter().find(|r| r.0 == p).map(|r| r.2);
    if let (Some(fp32), Some(bf16)) = (rate(PrecisionSetting::Fp32), rate(PrecisionSetting::Bf16)) {
        println!("ratio bf16/fp32: {:.2}x", bf16 / fp32);
    }
    if let (Some(fp32), Some(auto)) = (rate(PrecisionSetting::Fp32), rate(PrecisionSetting::Auto)) {
        println!("ratio auto/fp32: {:.2}x", auto / fp32);
    }
    Ok(())
}

/// `auto → bf16`, or the setting itself.
fn setting_label(
    setting: crate::nets::PrecisionSetting,
    resolved: crate::nets::Precision,
) -> String {
    if setting == crate::nets::PrecisionSetting::Auto {
        format!("auto→{resolved}")
    } else {
        setting.to_string()
    }
}

fn cfg_preset(
    objective: crate::attack::atn::Objective,
    preset: crate::nets::atn::AtnPreset,
) -> crate::nets::atn::AtnPreset {
    match objective {
        crate::attack::atn::Objective::Directed => crate::nets::atn::AtnPreset::Directed,
        _ => preset,
    }
}

fn median_ms(mut f: impl FnMut(), warmup: usize, repeats: usize) -> f64 {
    for _ in 0..warmup {
        f();
    }
    let mut t: Vec<f64> = (0..repeats)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(|a, b| a.partial_cmp(b).expect("finite times"));
    t[t.len() / 2]
}

/// `seqattack bench attack`: per-frame attack latency (ATN forward vs FGSM forward+backward,
/// batch 1) and the ATN training step (batch 32), ours and `scripts/bench_attack.py`'s.
pub fn bench_attack(
    preset: crate::nets::atn::AtnPreset,
    repeats: usize,
    train_repeats: usize,
    threads: i64,
    peer: bool,
) -> Result<()> {
    tch::set_num_threads(threads as i32);
    tch::manual_seed(0);
    let dev = Device::Cpu;
    let victim = frozen_qnet(dev, 1, Compute::EXACT);
    let policy = frozen_qnet(dev, 2, Compute::EXACT);
    let radius = Budget::new(1e-4)?.radius();
    let atn_cfg = AtnConfig {
        preset,
        layers: vec![],
        conditioned: None,
    };
    let x1 = Tensor::rand([1, 4, 84, 84], (Kind::Float, dev));
    let bench = AttackBench {
        dev,
        victim,
        policy,
        atn_cfg,
        radius,
        x1,
        repeats,
    };
    let latency = bench.latencies()?;
    let update = bench.update_times(train_repeats)?;
    println!("preset {preset:?}, {threads} threads, median ms");
    println!(
        "                         {:>10} {:>10}",
        "seqattack",
        if peer { "pytorch" } else { "" }
    );
    let v = if peer {
        Some(attack_peer(preset, repeats, train_repeats, threads)?)
    } else {
        None
    };
    print_attack_rows(&latency, &update, v.as_ref());
    print_attack_ratios(&latency, &update);
    Ok(())
}

/// A frozen, randomly initialised Nature DQN (6 actions) computing in `compute`, drawn after
/// seeding `tch`'s generator with `seed`: `bench attack`'s stand-in victim and director.
fn frozen_qnet(dev: Device, seed: i64, compute: Compute) -> Rc<Victim> {
    tch::manual_seed(seed);
    let vs = nn::VarStore::new(dev);
    let net = QNet::new(&vs.root(), &QNetConfig::default(), 6);
    Rc::new(Victim::new(vs, net, QNetConfig::default()).computing(compute))
}

/// The composite (ATN + frozen victim) an ATN update trains: its online network and the target
/// (a frozen copy of the online one), with their variable stores.
struct Composite {
    online_vs: nn::VarStore,
    online: Box<dyn QFunction>,
    /// Holds the target's variables as long as the target lives.
    _target_vs: nn::VarStore,
    target: Box<dyn QFunction>,
}

/// `bench attack`'s per-frame latencies (median ms, batch 1).
struct AttackLatencies {
    atn: f64,
    fgsm: f64,
    /// Fixed-K PGD-20 (no early exit).
    pgd20: f64,
    /// The verified attack's check on a step its directed ATN's proposal wins.
    verified: f64,
    /// The same for the hourglass ATN.
    hourglass: f64,
    /// One refinement step, its result's evaluation taken out.
    refine: f64,
}

/// `bench attack`'s update times (median ms, batch 32): the ATN's through the frozen victim in
/// each computation, and the plain DQN's to show the ATN's overhead.
struct UpdateTimes {
    atn_exact: f64,
    atn_fp32: f64,
    atn_bf16: f64,
    dqn_fp32: f64,
    dqn_bf16: f64,
}

/// What every measurement of `bench attack` shares.
struct AttackBench {
    dev: Device,
    /// The frozen victim (seed 1).
    victim: Rc<Victim>,
    /// The director whose greedy action the attacks want (seed 2).
    policy: Rc<Victim>,
    atn_cfg: AtnConfig,
    /// The L2 radius p of the budget ε = 1e-4.
    radius: f64,
    /// The frame every attack perturbs.
    x1: Tensor,
    /// Timed runs per latency, after 3 warm-up runs.
    repeats: usize,
}

impl AttackBench {
    /// The median ms of `f` over `self.repeats` runs, after 3 warm-up runs.
    fn ms(&self, f: impl FnMut()) -> f64 {
        median_ms(f, 3, self.repeats)
    }

    /// The composite through a fresh victim (seed 1) computing in `compute`.
    fn composite(&self, compute: Compute) -> Result<Composite> {
        let victim = frozen_qnet(self.dev, 1, compute);
        let build = composite_builder(
            victim as Rc<dyn QFunction>,
            self.atn_cfg.clone(),
            self.radius,
            compute,
        );
        let online_vs = nn::VarStore::new(self.dev);
        let online = build(&online_vs.root());
        let mut target_vs = nn::VarStore::new(self.dev);
        let target = build(&target_vs.root());
        target_vs.copy(&online_vs)?;
        target_vs.freeze();
        Ok(Composite {
            online_vs,
            online,
            _target_vs: target_vs,
            target,
        })
    }

    /// The per-frame latencies: the ATN, FGSM, fixed-K PGD-20, the verified attack's hits and
    /// one refinement step, measured in this order.
    fn latencies(&self) -> Result<AttackLatencies> {
        let x1 = &self.x1;
        let composite = self.composite(Compute::EXACT)?;
        let atn = self.ms(|| {
            tch::no_grad(|| {
                let _ = composite
                    .online
                    .q_values(x1)
                    .argmax(1, false)
                    .int64_value(&[0]);
            })
        });
        let mut fgsm = FgsmAttack::new(
            self.victim.clone(),
            self.policy.clone(),
            crate::attack::Threat::l2(Budget::new(1e-4)?),
        );
        let fgsm_ms = self.ms(|| {
            let _ = fgsm.perturb(x1);
        });
        // Fixed-K PGD-20 (no early exit), the verified attack's check on a step its directed
        // ATN's proposal wins, and one refinement step.
        let l2 = crate::attack::Threat::l2(Budget::new(1e-4)?);
        let fixed = crate::attack::pgd::PgdConfig {
            early_exit: false,
            ..Default::default()
        };
        let mut pgd =
            crate::attack::pgd::PgdAttack::new(self.victim.clone(), self.policy.clone(), l2, fixed);
        let pgd20 = self.ms(|| {
            let _ = pgd.perturb(x1);
        });
        // The verified attack's check on a step its ATN's proposal wins, for the directed ATN and
        // for the hourglass (victim-shaped, global receptive field).
        let (dir_vs, hg_vs) = (nn::VarStore::new(self.dev), nn::VarStore::new(self.dev));
        let verified = self.hit_ms(&self.guided(crate::nets::atn::AtnPreset::Directed, &dir_vs));
        let hourglass = self.hit_ms(&self.guided(crate::nets::atn::AtnPreset::Hourglass, &hg_vs));
        let refine = self.refine_step_ms(&l2);
        Ok(AttackLatencies {
            atn,
            fgsm: fgsm_ms,
            pgd20,
            verified,
            hourglass,
            refine,
        })
    }

    /// A fresh conditioned ATN of `preset` (its variables in `vs`), as the verified attack
    /// proposes with it.
    fn guided(
        &self,
        preset: crate::nets::atn::AtnPreset,
        vs: &nn::VarStore,
    ) -> crate::attack::directed::GuidedAtn {
        crate::attack::directed::GuidedAtn {
            atn: crate::nets::atn::Atn::conditioned(&vs.root(), &AtnConfig::preset(preset), 6),
            conditioned: true,
            actions: 6,
            radius: self.radius,
        }
    }

    /// The verified attack's check on a step `g`'s proposal wins: the director's action, the
    /// proposal for it, and whether the victim takes it.
    fn hit_ms(&self, g: &crate::attack::directed::GuidedAtn) -> f64 {
        let x1 = &self.x1;
        self.ms(|| {
            tch::no_grad(|| {
                let want = self.policy.q_values(x1).argmax(1, false);
                let adv = g.perturb(x1, &want);
                let _ = self
                    .victim
                    .q_values(&adv)
                    .argmax(1, false)
                    .int64_value(&[0])
                    == want.int64_value(&[0]);
            })
        })
    }

    /// One refinement step (targeted PGD under `l2`, one step from a random start), without
    /// the forward pass `pgd_targeted` adds to evaluate its result.
    fn refine_step_ms(&self, l2: &crate::attack::Threat) -> f64 {
        let x1 = &self.x1;
        let one = crate::attack::pgd::PgdConfig {
            steps: 1,
            early_exit: false,
            ..Default::default()
        };
        let d0 = crate::attack::clip::clip_norm(
            &Tensor::randn([1, 4, 84, 84], (Kind::Float, self.dev)),
            self.radius,
        );
        let target0 = Tensor::from_slice(&[0i64]);
        let vq = self.victim.clone();
        let qf = move |x: &Tensor| vq.q_values(x);
        let refine_full_ms = self.ms(|| {
            let _ = crate::attack::pgd::pgd_targeted(&qf, x1, &target0, l2, &one, Some(&d0), false);
        });
        // pgd_targeted with one step also evaluates the result: take that forward out.
        let fwd_ms = self.ms(|| {
            tch::no_grad(|| {
                let _ = self.victim.q_values(x1).argmax(1, false).int64_value(&[0]);
            })
        });
        (refine_full_ms - fwd_ms).max(0.0)
    }

    /// The update times, each update timed over `repeats` runs on one random batch: the ATN's
    /// through the frozen victim in each computation, then the plain DQN's.
    fn update_times(&self, repeats: usize) -> Result<UpdateTimes> {
        let updates = UpdateBench {
            batch: random_batch(),
            cfg: DqnConfig::default(),
            dev: self.dev,
            repeats,
        };
        // The ATN's update through the frozen victim, in each computation.
        let atn_train_ms = |compute: Compute| -> Result<f64> {
            let c = self.composite(compute)?;
            Ok(updates.ms(
                c.online.as_ref(),
                c.target.as_ref(),
                &c.online_vs.trainable_variables(),
            ))
        };
        let atn_exact = atn_train_ms(Compute::EXACT)?;
        let atn_fp32 = atn_train_ms(Compute::training(Precision::Fp32))?;
        let atn_bf16 = atn_train_ms(Compute::training(Precision::Bf16))?;
        // The same update for the plain DQN, to show the ATN's overhead.
        let dqn_fp32 = updates.dqn_ms(Precision::Fp32)?;
        let dqn_bf16 = updates.dqn_ms(Precision::Bf16)?;
        Ok(UpdateTimes {
            atn_exact,
            atn_fp32,
            atn_bf16,
            dqn_fp32,
            dqn_bf16,
        })
    }
}

/// A random replay batch of 32 (ChaCha8, seed 0), one done in 20, to time updates on.
fn random_batch() -> Batch {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let n = 32 * 4 * 84 * 84;
    Batch {
        obs: (0..n).map(|_| rng.random::<u8>()).collect(),
        next_obs: (0..n).map(|_| rng.random::<u8>()).collect(),
        actions: (0..32).map(|_| rng.random_range(0..6)).collect(),
        rewards: (0..32).map(|_| rng.random_range(-1..=1) as f32).collect(),
        dones: (0..32).map(|i| (i % 20 == 0) as u8 as f32).collect(),
        weights: (0..32).map(|_| 0.5 + 0.5 * rng.random::<f32>()).collect(),
        indices: (0..32).collect(),
    }
}

/// One DQN update (`learn_step`, default hyperparameters) timed on a fixed batch.
struct UpdateBench {
    batch: Batch,
    cfg: DqnConfig,
    dev: Device,
    /// Timed updates, after 3 warm-up updates.
    repeats: usize,
}

impl UpdateBench {
    /// The median ms of one update of `online` (its trained `params`) towards `target`, with a
    /// fresh Adam.
    fn ms(&self, online: &dyn QFunction, target: &dyn QFunction, params: &[Tensor]) -> f64 {
        let mut opt = Adam::new(params, self.cfg.lr, self.cfg.adam_eps);
        let nets = TdNets {
            online,
            target,
            params,
        };
        median_ms(
            || {
                let _ = learn_step(&nets, &mut opt, &self.batch, &self.cfg, self.dev);
            },
            3,
            self.repeats,
        )
    }

    /// The plain DQN's update in `precision`, its target a frozen copy of the online network.
    fn dqn_ms(&self, precision: Precision) -> Result<f64> {
        let compute = crate::train::dqn_compute(precision);
        let qvs = nn::VarStore::new(self.dev);
        let q = QNet::new(&qvs.root(), &QNetConfig::default(), 6).with_compute(compute);
        let mut qtvs = nn::VarStore::new(self.dev);
        let qt = QNet::new(&qtvs.root(), &QNetConfig::default(), 6).with_compute(compute);
        qtvs.copy(&qvs)?;
        qtvs.freeze();
        Ok(self.ms(&q, &qt, &qvs.trainable_variables()))
    }
}

/// `scripts/bench_attack.py`'s timings for the same settings (the JSON line it prints).
fn attack_peer(
    preset: crate::nets::atn::AtnPreset,
    repeats: usize,
    train_repeats: usize,
    threads: i64,
) -> Result<serde_json::Value> {
    let pname = format!("{preset:?}").to_lowercase();
    let args: [String; 8] = [
        "--repeats".into(),
        repeats.to_string(),
        "--train-repeats".into(),
        train_repeats.to_string(),
        "--threads".into(),
        threads.to_string(),
        "--preset".into(),
        pname,
    ];
    run_peer("bench_attack.py", &args).context(TORCH_PEER_HINT)
}

/// The rows of `bench attack`'s table: ours, and where the peer's JSON `peer` has the row its
/// time and the ratio.
fn print_attack_rows(l: &AttackLatencies, u: &UpdateTimes, peer: Option<&serde_json::Value>) {
    let row = |name: &str, ours: f64, key: &str| match peer.and_then(|v| v[key].as_f64()) {
        Some(t) => println!(
            "{name:<25}{ours:>10.2} {t:>10.2}   ratio (peer/ours) {:.2}x",
            t / ours
        ),
        None => println!("{name:<25}{ours:>10.2}"),
    };
    row("ATN attack, 1 frame", l.atn, "atn_latency_ms");
    row("FGSM attack, 1 frame", l.fgsm, "fgsm_latency_ms");
    row("PGD-20 (fixed K), 1 frame", l.pgd20, "pgd20_latency_ms");
    row("verified ATN, hit", l.verified, "verified_hit_latency_ms");
    row(
        "verified hourglass, hit",
        l.hourglass,
        "verified_hourglass_hit_latency_ms",
    );
    row("+1 refinement step", l.refine, "refine_step_ms");
    row("ATN train, fp32 NCHW", u.atn_exact, "atn_train_step_ms");
    row("ATN train, fp32 NHWC", u.atn_fp32, "atn_train_step_cl_ms");
    row("ATN train, bf16 NHWC", u.atn_bf16, "atn_train_step_bf16_ms");
    row("DQN train, fp32", u.dqn_fp32, "dqn_train_step_ms");
    row("DQN train, bf16 NHWC", u.dqn_bf16, "dqn_train_step_bf16_ms");
}

/// `bench attack`'s own ratios: the latencies against each other, and the updates' speed-ups.
fn print_attack_ratios(l: &AttackLatencies, u: &UpdateTimes) {
    println!("latency ratio FGSM/ATN (ours): {:.2}x", l.fgsm / l.atn);
    println!(
        "latency ratio PGD-20 (fixed K) / verified ATN hit (ours): {:.2}x",
        l.pgd20 / l.verified
    );
    println!(
        "latency ratio PGD-20 (fixed K) / verified hourglass hit (ours): {:.2}x",
        l.pgd20 / l.hourglass
    );
    println!(
        "ATN update speed-up (ours): bf16 over fp32 NHWC {:.2}x, bf16 over fp32 NCHW {:.2}x, fp32 NHWC over NCHW {:.2}x",
        u.atn_fp32 / u.atn_bf16,
        u.atn_exact / u.atn_bf16,
        u.atn_exact / u.atn_fp32
    );
    println!(
        "DQN update speed-up (ours): bf16 over fp32 {:.2}x",
        u.dqn_fp32 / u.dqn_bf16
    );
}
