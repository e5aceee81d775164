//! `seqattack train`: DQN victims (r^O) and CR agents (r^C) on real Pong from a TOML config,
//! and `seqattack train-atn`: ATNs through a frozen victim (the TD objectives through the DQN
//! trainer, the director-guided ones through [`supervised`]).

pub mod supervised;

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

use std::rc::Rc;

use crate::attack::Budget;
use crate::attack::atn::{AtnRunConfig, Victim, objective_builder};
use crate::dqn::{DqnConfig, QFunction, TrainOutcome, Trainer};
use crate::env::AtariEnv;
use crate::nets::{Compute, Precision, QNet};

pub use crate::reward::pong_rewards;

pub use crate::config::apply_overrides;

/// Train the ATN for `cfg.dqn.reward` through the frozen victim `cfg.victim` on Pong (§4.1).
pub fn train_atn_pong(
    cfg: AtnRunConfig,
    run_dir: &Path,
    resume: bool,
    progress: bool,
) -> Result<TrainOutcome> {
    cfg.validate()?;
    crate::nets::precision::flush_denormals(); // before any tensor exists (see its doc)
    anyhow::ensure!(
        !cfg.victim.is_empty(),
        "train-atn needs --victim WEIGHTS (a victim's safetensors)"
    );
    let mut cfg = cfg;
    let victim = cfg.victim.clone();
    record_sha256(Path::new(&victim), &mut cfg.victim_sha256, resume, "victim")?;
    // Train against the victim as it sees the game: an imported victim records its wrappers.
    let trained = crate::agent::trained_env(Path::new(&victim))?;
    if trained.game != cfg.dqn.env.game {
        anyhow::ensure!(
            cfg.dqn.env.game.is_pong(),
            "config field dqn.env.game = {}, but the victim {victim} was trained on {}",
            cfg.dqn.env.game,
            trained.game
        );
        cfg.dqn.env.game = trained.game;
    }
    let pre = trained.preprocess;
    if pre != cfg.dqn.env.preprocess {
        anyhow::ensure!(
            cfg.dqn.env.preprocess == crate::env::Preprocess::default(),
            "config field dqn.env.preprocess = {:?}, but the victim {victim} was trained with {pre:?}",
            cfg.dqn.env.preprocess
        );
        eprintln!(
            "note: victim {victim} was trained with preprocessing {pre:?}; the ATN trains with it"
        );
        cfg.dqn.env.preprocess = pre;
    }
    if crate::attack::directed::is_supervised(cfg.objective) {
        let director = crate::attack::directed::director_path(&cfg);
        record_sha256(&director, &mut cfg.director_sha256, resume, "director")?;
        std::fs::create_dir_all(run_dir)
            .with_context(|| format!("cannot create {}", run_dir.display()))?;
        crate::output::write(run_dir.join("atn.toml"), toml::to_string(&cfg)?)?;
        return supervised::train_supervised(&cfg, run_dir, resume, progress);
    }
    let device = crate::device::parse_device(&cfg.dqn.device).map_err(anyhow::Error::msg)?;
    let (rewards, idx) = crate::reward::game_rewards(&cfg.dqn.reward, cfg.dqn.env.game)?;
    let env = AtariEnv::real(cfg.dqn.env.clone(), cfg.dqn.seed, rewards)?;
    let compute = Compute::training(cfg.dqn.precision);
    let victim = Rc::new(
        Victim::load(Path::new(&cfg.victim), env.num_actions() as i64, device)?.computing(compute),
    );
    let before = crate::nets::weights::checksum(&victim.vs);
    std::fs::create_dir_all(run_dir)
        .with_context(|| format!("cannot create {}", run_dir.display()))?;
    crate::output::write(run_dir.join("atn.toml"), toml::to_string(&cfg)?)?;
    let radius = Budget::new(cfg.epsilon)?.radius();
    let build = objective_builder(
        victim.clone() as Rc<dyn QFunction>,
        cfg.atn.clone(),
        radius,
        cfg.objective,
        compute,
    );
    let mut trainer = Trainer::new(cfg.dqn.clone(), run_dir, env, idx, &build, resume)?;
    trainer.stop_on(crate::interrupt::flag());
    let out = trainer.run(None, progress)?;
    anyhow::ensure!(
        crate::nets::weights::checksum(&victim.vs) == before,
        "the victim's weights changed during ATN training"
    );
    Ok(out)
}

/// Record the SHA-256 of an input file of an ATN run in `recorded`; on `resume`, refuse a file
/// whose checksum differs from the one recorded when the run started.
fn record_sha256(path: &Path, recorded: &mut String, resume: bool, what: &str) -> Result<()> {
    let sha = crate::checksum::sha256_file(path)?;
    if resume && !recorded.is_empty() && *recorded != sha {
        anyhow::bail!(
            "--resume: the {what} {} has SHA-256 {sha}, but this run was trained against {recorded}; refusing to continue against another file",
            path.display()
        );
    }
    *recorded = sha;
    Ok(())
}

/// Train a Nature DQN on Pong in `run_dir`.
pub fn train_pong(
    cfg: DqnConfig,
    run_dir: &Path,
    resume: bool,
    progress: bool,
) -> Result<TrainOutcome> {
    let (rewards, idx) = crate::reward::game_rewards(&cfg.reward, cfg.env.game)?;
    let env = AtariEnv::real(cfg.env.clone(), cfg.seed, rewards)?;
    let net_cfg = cfg.net.clone();
    let actions = env.num_actions() as i64;
    let compute = dqn_compute(cfg.precision);
    let build = move |p: &tch::nn::Path| -> Box<dyn QFunction> {
        Box::new(QNet::new(p, &net_cfg, actions).with_compute(compute))
    };
    let mut trainer = Trainer::new(cfg, run_dir, env, idx, &build, resume)?;
    trainer.stop_on(crate::interrupt::flag());
    trainer.run(None, progress)
}

/// How a trained Nature DQN computes: `fp32` as before issue 12 (contiguous: the kernels
/// earlier runs were trained with), `bf16` channels-last.
pub fn dqn_compute(precision: Precision) -> Compute {
    match precision {
        Precision::Fp32 => Compute::EXACT,
        Precision::Bf16 => Compute::training(Precision::Bf16),
    }
}

/// Where a new run goes when `--run-dir` is not given.
pub fn default_run_dir(cfg: &DqnConfig) -> PathBuf {
    PathBuf::from(format!("runs/dqn-{}-seed{}", cfg.reward, cfg.seed).replace(':', "_"))
}

/// `runs/atn-REWARD-epsE-seedS` (a reward's `:` replaced, as in [`default_run_dir`]).
pub fn default_atn_run_dir(cfg: &AtnRunConfig) -> PathBuf {
    PathBuf::from(
        format!(
            "runs/atn-{}-eps{:e}-seed{}",
            cfg.dqn.reward, cfg.epsilon, cfg.dqn.seed
        )
        .replace(':', "_"),
    )
}
