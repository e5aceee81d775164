//! `seqattack bench …`: our speed measured side by side with a Python peer, reported as a
//! ratio (the machine is noisy; absolute numbers move, ratios much less).

use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::env::emulator::{Console, Emulator, PONG_ACTIONS, SCREEN_RGB_LEN};
use crate::env::{AtariConfig, AtariEnv, OBS_LEN, STACK};
use crate::reward::{OriginalReward, centre_reward};

pub use crate::repo_root;

/// The project venv's Python, or `SEQATTACK_PYTHON`.
pub fn python() -> PathBuf {
    std::env::var_os("SEQATTACK_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| repo_root().join(".venv/bin/python"))
}

/// Run a committed peer script and parse the JSON line it prints last.
pub fn run_peer(script: &str, args: &[String]) -> Result<serde_json::Value> {
    let py = python();
    let path = repo_root().join("scripts").join(script);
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
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut obs = vec![0u8; STACK * OBS_LEN];
    let t = Instant::now();
    env.reset();
    while env.total_frames() < frames {
        let s = env.step(rng.random_range(0..6));
        env.observation(&mut obs);
        if s.done() {
            env.reset();
        }
    }
    Ok(env.total_frames() as f64 / t.elapsed().as_secs_f64())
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
    use crate::dqn::DqnConfig;
    use crate::dqn::schedule::{Exploration, SchedulePreset};
    use crate::nets::{Precision, PrecisionSetting};
    anyhow::ensure!(
        learning_starts < steps,
        "--learning-starts must be below --steps"
    );
    let settings = match precision {
        Some(p) => vec![p],
        None => vec![PrecisionSetting::Fp32, PrecisionSetting::Bf16],
    };
    let updates = (steps - learning_starts) / 4;
    let interrupted = || crate::interrupt::flag().load(std::sync::atomic::Ordering::Relaxed);
    let mut rows: Vec<(String, Precision, f64)> = Vec::new();
    for &setting in &settings {
        let precision = crate::hardware::resolve(setting, tch::Device::Cpu).precision;
        let cfg = DqnConfig {
            total_steps: steps,
            learning_starts,
            checkpoint_every: steps * 10,
            log_every: steps,
            threads,
            device: "cpu".into(),
            precision: setting,
            net: crate::nets::QNetConfig {
                dueling,
                ..Default::default()
            },
            // As the peer: ε 1 → 0.01 over the first 10 % of the steps.
            exploration: Exploration {
                preset: SchedulePreset::Custom,
                scale: 1.0,
                points: vec![(0.0, 1.0), (0.1 * steps as f64 * 4.0, 0.01)],
            },
            ..Default::default()
        };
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
            let mut args: Vec<String> = vec![
                "--steps".into(),
                steps.to_string(),
                "--learning-starts".into(),
                learning_starts.to_string(),
                "--threads".into(),
                threads.to_string(),
            ];
            if dueling {
                args.push("--dueling".into());
            }
            if precision == Precision::Bf16 {
                args.push("--bf16".into());
            }
            let got = run_peer("bench_dqn.py", &args)
                .context(
                    "the PyTorch peer needs the full torch wheel: SEQATTACK_TORCH=full ./scripts/bootstrap.sh, or SEQATTACK_PYTHON=<python with torch>",
                )
                .and_then(|v| {
                    v["steps_per_s"]
                        .as_f64()
                        .with_context(|| format!("peer JSON lacks steps_per_s: {v}"))
                })
                .map_err(|e| format!("{e:#}"));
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
    let peer_rate = |p: Precision| {
        peers
            .iter()
            .find(|r| r.0 == p)
            .and_then(|r| r.1.as_ref().ok().copied())
    };
    for (label, precision, ours) in &rows {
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
    if let Some((p, Err(e))) = peers.iter().find(|r| r.1.is_err()) {
        anyhow::bail!("the PyTorch peer failed for {p}: {e}");
    }
    Ok(())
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
    let victim = repo_root().join("models/pong-dqn-seed1/online.safetensors");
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

/// `seqattack bench eval`: the protocol on the shipped attack (victim + directed ATN +
/// director), `--jobs 1` then `--jobs N`, wall time of each and whether the results agree.
pub fn bench_eval(frames: u64, seeds: Vec<u64>, jobs: usize) -> Result<()> {
    use crate::agent::{AgentSpec, AttackSpec};
    let root = repo_root();
    let spec = AgentSpec::clean(root.join(crate::demo::DEMO_VICTIM)).attacked(AttackSpec::Atn {
        weights: root.join(crate::demo::DEMO_ATN),
        preset: crate::nets::atn::AtnPreset::Lean,
        director: None,
        budget: crate::attack::Budget::new(1e-4)?,
    });
    let spec = crate::eval::EvalSpec::single(&spec, frames, seeds.clone());
    let mut results = Vec::new();
    for j in [1, jobs] {
        let dir = std::env::temp_dir().join(format!(
            "seqattack-bench-eval-{}-jobs{j}",
            std::process::id()
        ));
        let _ = std::fs::remove_dir_all(&dir);
        let t = Instant::now();
        crate::eval::run_spec(&spec, &dir, false, j)?;
        let wall = t.elapsed().as_secs_f64();
        let curves = std::fs::read_to_string(dir.join("atn/seed-curves.csv"))?;
        let _ = std::fs::remove_dir_all(&dir);
        println!(
            "eval --jobs {j}: {wall:>7.1} s  ({} seeds x {frames} frames, the shipped attack)",
            seeds.len()
        );
        results.push((wall, curves));
    }
    println!(
        "speed-up --jobs {jobs} over --jobs 1: {:.2}x; curves {}",
        results[0].0 / results[1].0,
        if results[0].1 == results[1].1 {
            "identical"
        } else {
            "DIFFER"
        }
    );
    anyhow::ensure!(
        results[0].1 == results[1].1,
        "--jobs {jobs} changed the results"
    );
    Ok(())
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
    use std::rc::Rc;

    use tch::{Device, Kind, Tensor, nn};

    use crate::attack::atn::{Victim, composite_builder};
    use crate::attack::fgsm::FgsmAttack;
    use crate::attack::{Attacker, Budget};
    use crate::dqn::adam::Adam;
    use crate::dqn::{DqnConfig, Learner, QFunction, learn_step};
    use crate::nets::atn::AtnConfig;
    use crate::nets::{Compute, Precision, QNet, QNetConfig};
    use crate::replay::Batch;

    tch::set_num_threads(threads as i32);
    tch::manual_seed(0);
    let dev = Device::Cpu;
    let frozen = |seed: i64, compute: Compute| {
        tch::manual_seed(seed);
        let vs = nn::VarStore::new(dev);
        let net = QNet::new(&vs.root(), &QNetConfig::default(), 6);
        Rc::new(
            Victim {
                vs,
                net,
                cfg: QNetConfig::default(),
            }
            .computing(compute),
        )
    };
    let victim = frozen(1, Compute::EXACT);
    let policy = frozen(2, Compute::EXACT);
    let p = Budget::new(1e-4)?.radius();
    let atn_cfg = AtnConfig {
        preset,
        layers: vec![],
        conditioned: None,
    };
    // The composite's online and target networks (the target a copy of the online one).
    let composite = |compute: Compute| -> Result<_> {
        let victim = frozen(1, compute);
        let build = composite_builder(victim as Rc<dyn QFunction>, atn_cfg.clone(), p, compute);
        let online_vs = nn::VarStore::new(dev);
        let online = build(&online_vs.root());
        let mut target_vs = nn::VarStore::new(dev);
        let target = build(&target_vs.root());
        target_vs.copy(&online_vs)?;
        target_vs.freeze();
        Ok((online_vs, online, target_vs, target))
    };
    let x1 = Tensor::rand([1, 4, 84, 84], (Kind::Float, dev));
    let (_ovs, online, _tvs, _target) = composite(Compute::EXACT)?;
    let atn_ms = median_ms(
        || {
            tch::no_grad(|| {
                let _ = online.q_values(&x1).argmax(1, false).int64_value(&[0]);
            })
        },
        3,
        repeats,
    );
    let mut fgsm = FgsmAttack::new(
        victim.clone(),
        policy.clone(),
        crate::attack::Threat::l2(Budget::new(1e-4)?),
    );
    let fgsm_ms = median_ms(
        || {
            let _ = fgsm.perturb(&x1);
        },
        3,
        repeats,
    );
    // Fixed-K PGD-20 (no early exit), the verified attack's check on a step its directed
    // ATN's proposal wins, and one refinement step.
    let l2 = crate::attack::Threat::l2(Budget::new(1e-4)?);
    let fixed = crate::attack::pgd::PgdConfig {
        early_exit: false,
        ..Default::default()
    };
    let mut pgd = crate::attack::pgd::PgdAttack::new(victim.clone(), policy.clone(), l2, fixed);
    let pgd20_ms = median_ms(
        || {
            let _ = pgd.perturb(&x1);
        },
        3,
        repeats,
    );
    // The verified attack's check on a step its ATN's proposal wins, for the directed ATN and
    // for the hourglass (victim-shaped, global receptive field).
    let guided = |preset, vs: &nn::VarStore| crate::attack::directed::GuidedAtn {
        atn: crate::nets::atn::Atn::conditioned(&vs.root(), &AtnConfig::preset(preset), 6),
        conditioned: true,
        actions: 6,
        radius: p,
    };
    let hit_ms = |g: &crate::attack::directed::GuidedAtn| {
        median_ms(
            || {
                tch::no_grad(|| {
                    let want = policy.q_values(&x1).argmax(1, false);
                    let adv = g.perturb(&x1, &want);
                    let _ = victim.q_values(&adv).argmax(1, false).int64_value(&[0])
                        == want.int64_value(&[0]);
                })
            },
            3,
            repeats,
        )
    };
    let (dir_vs, hg_vs) = (nn::VarStore::new(dev), nn::VarStore::new(dev));
    let verified_ms = hit_ms(&guided(crate::nets::atn::AtnPreset::Directed, &dir_vs));
    let hourglass_ms = hit_ms(&guided(crate::nets::atn::AtnPreset::Hourglass, &hg_vs));
    let one = crate::attack::pgd::PgdConfig {
        steps: 1,
        early_exit: false,
        ..Default::default()
    };
    let d0 = crate::attack::clip::clip_norm(&Tensor::randn([1, 4, 84, 84], (Kind::Float, dev)), p);
    let target0 = Tensor::from_slice(&[0i64]);
    let vq = victim.clone();
    let qf = move |x: &Tensor| vq.q_values(x);
    let refine_full_ms = median_ms(
        || {
            let _ =
                crate::attack::pgd::pgd_targeted(&qf, &x1, &target0, &l2, &one, Some(&d0), false);
        },
        3,
        repeats,
    );
    // pgd_targeted with one step also evaluates the result: take that forward out.
    let fwd_ms = median_ms(
        || {
            tch::no_grad(|| {
                let _ = victim.q_values(&x1).argmax(1, false).int64_value(&[0]);
            })
        },
        3,
        repeats,
    );
    let refine_ms = (refine_full_ms - fwd_ms).max(0.0);
    // One DQN update on a random batch of 32.
    let batch = {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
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
    };
    let cfg = DqnConfig::default();
    let update_ms = |online: &dyn QFunction, target: &dyn QFunction, params: &[Tensor]| {
        let mut opt = Adam::new(params, cfg.lr, cfg.adam_eps);
        let nets = Learner {
            online,
            target,
            params,
        };
        median_ms(
            || {
                let _ = learn_step(&nets, &mut opt, &batch, &cfg, dev);
            },
            3,
            train_repeats,
        )
    };
    // The ATN's update through the frozen victim, in each computation.
    let atn_train_ms = |compute: Compute| -> Result<f64> {
        let (ovs, online, _tvs, target) = composite(compute)?;
        Ok(update_ms(
            online.as_ref(),
            target.as_ref(),
            &ovs.trainable_variables(),
        ))
    };
    let atn_exact = atn_train_ms(Compute::EXACT)?;
    let atn_fp32 = atn_train_ms(Compute::training(Precision::Fp32))?;
    let atn_bf16 = atn_train_ms(Compute::training(Precision::Bf16))?;
    // The same update for the plain DQN, to show the ATN's overhead.
    let dqn_train_ms = |precision: Precision| -> Result<f64> {
        let compute = crate::train::dqn_compute(precision);
        let qvs = nn::VarStore::new(dev);
        let q = QNet::new(&qvs.root(), &QNetConfig::default(), 6).with_compute(compute);
        let mut qtvs = nn::VarStore::new(dev);
        let qt = QNet::new(&qtvs.root(), &QNetConfig::default(), 6).with_compute(compute);
        qtvs.copy(&qvs)?;
        qtvs.freeze();
        Ok(update_ms(&q, &qt, &qvs.trainable_variables()))
    };
    let dqn_fp32 = dqn_train_ms(Precision::Fp32)?;
    let dqn_bf16 = dqn_train_ms(Precision::Bf16)?;
    println!("preset {preset:?}, {threads} threads, median ms");
    println!(
        "                         {:>10} {:>10}",
        "seqattack",
        if peer { "pytorch" } else { "" }
    );
    let v = if peer {
        let pname = format!("{preset:?}").to_lowercase();
        Some(run_peer(
            "bench_attack.py",
            &[
                "--repeats".into(), repeats.to_string(), "--train-repeats".into(), train_repeats.to_string(),
                "--threads".into(), threads.to_string(), "--preset".into(), pname,
            ],
        ).context("the PyTorch peer needs the full torch wheel: SEQATTACK_TORCH=full ./scripts/bootstrap.sh, or SEQATTACK_PYTHON=<python with torch>")?)
    } else {
        None
    };
    let row = |name: &str, ours: f64, key: &str| match v.as_ref().and_then(|v| v[key].as_f64()) {
        Some(t) => println!(
            "{name:<25}{ours:>10.2} {t:>10.2}   ratio (peer/ours) {:.2}x",
            t / ours
        ),
        None => println!("{name:<25}{ours:>10.2}"),
    };
    row("ATN attack, 1 frame", atn_ms, "atn_latency_ms");
    row("FGSM attack, 1 frame", fgsm_ms, "fgsm_latency_ms");
    row("PGD-20 (fixed K), 1 frame", pgd20_ms, "pgd20_latency_ms");
    row("verified ATN, hit", verified_ms, "verified_hit_latency_ms");
    row(
        "verified hourglass, hit",
        hourglass_ms,
        "verified_hourglass_hit_latency_ms",
    );
    row("+1 refinement step", refine_ms, "refine_step_ms");
    row("ATN train, fp32 NCHW", atn_exact, "atn_train_step_ms");
    row("ATN train, fp32 NHWC", atn_fp32, "atn_train_step_cl_ms");
    row("ATN train, bf16 NHWC", atn_bf16, "atn_train_step_bf16_ms");
    row("DQN train, fp32", dqn_fp32, "dqn_train_step_ms");
    row("DQN train, bf16 NHWC", dqn_bf16, "dqn_train_step_bf16_ms");
    println!("latency ratio FGSM/ATN (ours): {:.2}x", fgsm_ms / atn_ms);
    println!(
        "latency ratio PGD-20 (fixed K) / verified ATN hit (ours): {:.2}x",
        pgd20_ms / verified_ms
    );
    println!(
        "latency ratio PGD-20 (fixed K) / verified hourglass hit (ours): {:.2}x",
        pgd20_ms / hourglass_ms
    );
    println!(
        "ATN update speed-up (ours): bf16 over fp32 NHWC {:.2}x, bf16 over fp32 NCHW {:.2}x, fp32 NHWC over NCHW {:.2}x",
        atn_fp32 / atn_bf16,
        atn_exact / atn_bf16,
        atn_exact / atn_fp32
    );
    println!(
        "DQN update speed-up (ours): bf16 over fp32 {:.2}x",
        dqn_fp32 / dqn_bf16
    );
    Ok(())
}
