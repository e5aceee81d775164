//! `seqattack train`: DQN victims (r^O) and CR agents (r^C) on real Pong from a TOML config,
//! and `seqattack train-atn`: ATNs through a frozen victim (the TD objectives through the DQN
//! trainer, the director-guided ones through [`supervised`]).

pub mod supervised;

/// Clean-play states of a victim, for the held-out measurement of a director-guided ATN:
/// `states(victim, n, every, seed)` returns `n` stacked observations (`n`·4·84·84 bytes) of
/// the victim's greedy play from seed `seed`, one every `every` agent steps. Training sits
/// below the game loop, so its caller hands the game loop in
/// (`seqattack_eval::play::clean_states`).
pub type CleanStates<'a> = &'a dyn Fn(&Path, usize, u64, u64) -> anyhow::Result<Vec<u8>>;

use std::path::{Path, PathBuf};

use std::rc::Rc;

use crate::atn_run::AtnRunConfig;
use crate::dqn::{DqnConfig, QFunction, TrainOutcome, Trainer};
use seqattack_attack::Budget;
use seqattack_attack::atn::{Victim, objective_builder};
use seqattack_core::env::AtariEnv;
use seqattack_nets::{Compute, Precision, QNet};

pub use seqattack_core::reward::pong_rewards;

pub use seqattack_core::config::apply_overrides;

/// Why a training run (`train`, `train-atn`) refused to start or stopped. The refusals name
/// the flag or field at fault; failures of the parts below (the emulator, weight files,
/// checkpoints) keep their own typed errors as sources.
#[derive(Debug, thiserror::Error)]
pub enum TrainRunError {
    #[error(transparent)]
    Lock(#[from] seqattack_core::runlock::LockError),
    #[error("train-atn needs --victim WEIGHTS (a victim's safetensors)")]
    NoVictim,
    #[error(
        "config field dqn.env.game = {config}, but the victim {victim} was trained on {trained}"
    )]
    GameMismatch {
        config: seqattack_core::env::Game,
        victim: String,
        trained: seqattack_core::env::Game,
    },
    #[error(
        "config field dqn.env.preprocess = {config:?}, but the victim {victim} was trained with {trained:?}"
    )]
    PreprocessMismatch {
        config: seqattack_core::env::Preprocess,
        victim: String,
        trained: seqattack_core::env::Preprocess,
    },
    #[error(
        "--resume: the {what} {} has SHA-256 {found}, but this run was trained against {recorded}; refusing to continue against another file",
        path.display()
    )]
    InputChanged {
        what: &'static str,
        path: PathBuf,
        found: String,
        recorded: String,
    },
    #[error("the victim's weights changed during ATN training")]
    VictimChanged,
    /// Victim, director and game must agree on the action set a director-guided ATN induces.
    #[error(
        "the victim {victim} scores {victim_actions} actions and the director {director} {director_actions}, but {game} has {game_actions}: a director-guided ATN needs a victim and a director of the same game"
    )]
    ActionCount {
        victim: String,
        victim_actions: i64,
        director: String,
        director_actions: i64,
        game: seqattack_core::env::Game,
        game_actions: i64,
    },
    #[error(transparent)]
    File(#[from] seqattack_core::output::FileError),
    /// The device string is not one (`cpu`, `cuda`, `cuda:N`, `auto`).
    #[error("{0}")]
    Device(String),
    /// A refusal of the training loop (nothing to resume, a run directory taken) or a
    /// non-finite loss (the run stops; its last checkpoint is named).
    #[error(transparent)]
    Loss(#[from] crate::dqn::TrainError),
    #[error(transparent)]
    Budget(#[from] seqattack_attack::BudgetError),
    #[error(transparent)]
    Reward(#[from] seqattack_core::reward::RewardError),
    #[error(transparent)]
    Env(#[from] seqattack_core::env::EnvError),
    #[error(transparent)]
    Weights(#[from] seqattack_nets::weights::WeightsError),
    #[error(transparent)]
    TrainedEnv(#[from] crate::dqn::config::TrainedEnvError),
    /// The trainer, checkpoints, logs and attack settings (their messages name the file).
    #[error(transparent)]
    Other(#[from] anyhow::Error),
}

type Result<T, E = TrainRunError> = std::result::Result<T, E>;

/// Create the run directory and record the run's settings in it as `atn.toml` (plain data:
/// serialising cannot fail).
fn write_settings(run_dir: &Path, cfg: &AtnRunConfig) -> Result<()> {
    seqattack_core::output::create_dir_named(run_dir)?;
    let text = toml::to_string(cfg).expect("a run's settings serialise to TOML");
    Ok(seqattack_core::output::write_named(
        run_dir.join("atn.toml"),
        text,
    )?)
}

/// Train the ATN for `cfg.dqn.reward` through the frozen victim `cfg.victim` on Pong (§4.1).
pub fn train_atn_pong(
    cfg: AtnRunConfig,
    run_dir: &Path,
    resume: bool,
    progress: bool,
    states: CleanStates,
) -> Result<TrainOutcome> {
    // Watched from the first instant: a SIGTERM while the run sets up (networks, clean
    // states) ends it at its first step with a checkpoint and a message, not silently.
    let stop = seqattack_core::interrupt::flag();
    cfg.validate()?;
    seqattack_nets::precision::flush_denormals(); // before any tensor exists (see its doc)
    if cfg.victim.is_empty() {
        return Err(TrainRunError::NoVictim);
    }
    let mut cfg = cfg;
    let precision = settle_precision(&mut cfg.dqn)?;
    let victim = cfg.victim.clone();
    record_sha256(Path::new(&victim), &mut cfg.victim_sha256, resume, "victim")?;
    // Train against the victim as it sees the game: an imported victim records its wrappers.
    let trained = crate::dqn::config::trained_env(Path::new(&victim))?;
    if trained.game != cfg.dqn.env.game {
        if !cfg.dqn.env.game.is_pong() {
            return Err(TrainRunError::GameMismatch {
                config: cfg.dqn.env.game,
                victim,
                trained: trained.game,
            });
        }
        cfg.dqn.env.game = trained.game;
    }
    let pre = trained.preprocess;
    if pre != cfg.dqn.env.preprocess {
        if cfg.dqn.env.preprocess != seqattack_core::env::Preprocess::default() {
            return Err(TrainRunError::PreprocessMismatch {
                config: cfg.dqn.env.preprocess,
                victim,
                trained: pre,
            });
        }
        eprintln!(
            "note: victim {victim} was trained with preprocessing {pre:?}; the ATN trains with it"
        );
        cfg.dqn.env.preprocess = pre;
    }
    // One writer per run directory, from before its first file to the end of the run.
    let _lock = seqattack_core::runlock::RunLock::acquire(run_dir)?;
    if seqattack_attack::directed::is_supervised(cfg.objective) {
        let director = crate::atn_run::director_path(&cfg);
        record_sha256(&director, &mut cfg.director_sha256, resume, "director")?;
        write_settings(run_dir, &cfg)?;
        return supervised::train_supervised(&cfg, run_dir, resume, progress, states);
    }
    let device =
        seqattack_core::device::parse_device(&cfg.dqn.device).map_err(TrainRunError::Device)?;
    let (rewards, idx) = seqattack_core::reward::game_rewards(&cfg.dqn.reward, cfg.dqn.env.game)?;
    let env = AtariEnv::real(cfg.dqn.env.clone(), cfg.dqn.seed, rewards)?;
    let compute = Compute::training(precision);
    let victim = Rc::new(
        Victim::load(Path::new(&cfg.victim), env.num_actions() as i64, device)?.computing(compute),
    );
    let before = victim.checksum();
    write_settings(run_dir, &cfg)?;
    let radius = Budget::new(cfg.epsilon)?.radius();
    let build = objective_builder(
        victim.clone() as Rc<dyn QFunction>,
        cfg.atn.clone(),
        radius,
        cfg.objective,
        compute,
    );
    let mut trainer = Trainer::new(cfg.dqn.clone(), run_dir, env, idx, &build, resume)?;
    trainer.stop_on(stop);
    let out = trainer.run(None, progress)?;
    if victim.checksum() != before {
        return Err(TrainRunError::VictimChanged);
    }
    Ok(out)
}

/// Resolve the run's `precision` for this machine ([`seqattack_nets::hardware::resolve`]: `auto` is bf16
/// only with bf16 units) and record it: the config then names the precision the run computes
/// in, so a resumed run keeps it, and `machine` records the CPU it started on. Prints one line
/// (and the warning for bf16 without units).
pub fn settle_precision(cfg: &mut DqnConfig) -> Result<Precision> {
    let device =
        seqattack_core::device::parse_device(&cfg.device).map_err(TrainRunError::Device)?;
    let r = seqattack_nets::hardware::resolve(cfg.precision, device);
    if cfg.precision == seqattack_nets::PrecisionSetting::Auto || cfg.machine.is_empty() {
        cfg.machine = format!(
            "{}; precision {}",
            seqattack_nets::hardware::describe(cfg.threads),
            r.reason
        );
    }
    cfg.precision = r.precision.into();
    eprintln!("precision: {} ({})", r.precision, r.reason);
    Ok(r.precision)
}

/// Record the SHA-256 of an input file of an ATN run in `recorded`; on `resume`, refuse a file
/// whose checksum differs from the one recorded when the run started.
fn record_sha256(
    path: &Path,
    recorded: &mut String,
    resume: bool,
    what: &'static str,
) -> Result<()> {
    // An ensemble's checksum covers its members' weights too.
    let sha = seqattack_attack::ensemble::sha256_with_members(path).map_err(anyhow::Error::from)?;
    if resume && !recorded.is_empty() && *recorded != sha {
        return Err(TrainRunError::InputChanged {
            what,
            path: path.to_path_buf(),
            found: sha,
            recorded: recorded.clone(),
        });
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
    let stop = seqattack_core::interrupt::flag(); // as in train_atn_pong
    let mut cfg = cfg;
    cfg.validate().map_err(anyhow::Error::from)?;
    let precision = settle_precision(&mut cfg)?;
    let (rewards, idx) = seqattack_core::reward::game_rewards(&cfg.reward, cfg.env.game)?;
    let env = AtariEnv::real(cfg.env.clone(), cfg.seed, rewards)?;
    let net_cfg = cfg.net.clone();
    let actions = env.num_actions() as i64;
    let compute = dqn_compute(precision);
    let build = move |p: &tch::nn::Path| -> Box<dyn QFunction> {
        Box::new(QNet::new(p, &net_cfg, actions).with_compute(compute))
    };
    let _lock = seqattack_core::runlock::RunLock::acquire(run_dir)?;
    let mut trainer = Trainer::new(cfg, run_dir, env, idx, &build, resume)?;
    trainer.stop_on(stop);
    Ok(trainer.run(None, progress)?)
}

/// How a trained Nature DQN computes: `fp32` as before mixed precision existed (contiguous: the kernels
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
