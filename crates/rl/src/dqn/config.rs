//! `DqnConfig`: every setting of a training run. `Default` is the paper's victim training
//! (§5.2.1) on baselines' deepq defaults; the TOML file given to `seqattack train --config`
//! may set any subset of fields.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::schedule::Exploration;
use seqattack_core::env::AtariConfig;
use seqattack_core::reward::RewardSpec;
use seqattack_nets::QNetConfig;

/// Replay settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReplayConfig {
    /// Transitions kept (paper: 100 000).
    pub capacity: usize,
    /// Prioritized replay (paper, baselines) or uniform.
    pub prioritized: bool,
    /// PER exponent α.
    pub alpha: f64,
    /// PER importance exponent β at the start; annealed linearly to 1 over the run.
    pub beta0: f64,
    /// Added to |TD| for new priorities.
    pub eps: f64,
}

impl Default for ReplayConfig {
    fn default() -> Self {
        ReplayConfig {
            capacity: 100_000,
            prioritized: true,
            alpha: 0.6,
            beta0: 0.4,
            eps: 1e-6,
        }
    }
}

/// A DQN training run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DqnConfig {
    /// Agent steps to train for (one step = `env.frame_skip` emulator frames).
    pub total_steps: u64,
    /// Seeds network initialisation, environment and sampling.
    pub seed: u64,
    /// The reward trained for: original (victims), centre (CR agents), line:FROM-TO, …
    pub reward: RewardSpec,
    /// Clip the training reward to its sign (baselines' ClipRewardEnv).
    pub clip_reward: bool,
    /// Adam learning rate.
    pub lr: f64,
    /// Adam ε.
    pub adam_eps: f64,
    /// Discount γ.
    pub gamma: f64,
    /// Transitions per update.
    pub batch_size: usize,
    /// Agent steps before the first update.
    pub learning_starts: u64,
    /// Agent steps between updates.
    pub train_freq: u64,
    /// Agent steps between target-network syncs.
    pub target_update: u64,
    /// Per-variable gradient norm clip (baselines); 0 disables.
    pub grad_clip: f64,
    /// Double-Q targets.
    pub double_q: bool,
    /// Replay memory.
    pub replay: ReplayConfig,
    /// ε-greedy exploration schedule.
    pub exploration: Exploration,
    /// The Q-network.
    pub net: QNetConfig,
    /// The Atari wrappers.
    pub env: AtariConfig,
    /// Agent steps between checkpoints (one is also written at the end and on Ctrl-C).
    pub checkpoint_every: u64,
    /// Include the replay memory in checkpoints (≈700 MB at 100 000; needed for bit-identical
    /// resumption).
    pub save_replay: bool,
    /// From this agent step on (0 = never), every checkpoint also keeps its online weights as
    /// `weights-step-N.safetensors` in the run directory, for choosing a checkpoint later on
    /// validation seeds.
    #[serde(skip_serializing_if = "is_zero")]
    pub keep_weights_from: u64,
    /// Agent steps between rows of the training log.
    pub log_every: u64,
    /// Intra-op threads for libtorch.
    pub threads: i64,
    /// `cpu`, `cuda`, `cuda:N` or `auto` (CUDA when available).
    pub device: String,
    /// Arithmetic of the updates (and of acting while training): `auto` (bf16 where the
    /// hardware has bf16 units, else fp32; resolved when the run starts and recorded as such
    /// in the run's config.toml), `fp32`, or `bf16` compute with f32 master weights, f32 Adam
    /// and f32 TD targets and loss. The saved weights are f32 either way, and `eval` plays
    /// them in f32.
    pub precision: seqattack_nets::PrecisionSetting,
    /// Written by the run, not read: the machine the run started on and how its precision
    /// was resolved (CPU, flags, threads, libtorch).
    #[serde(skip_serializing_if = "String::is_empty")]
    pub machine: String,
    /// Start the online (and target) network from these weights instead of a random
    /// initialisation, e.g. a victim's, to fine-tune it for another reward (a CR agent for
    /// r^C). Names and shapes must match the configured network exactly. Empty: none.
    pub init_from: String,
}

impl Default for DqnConfig {
    fn default() -> Self {
        DqnConfig {
            total_steps: 2_000_000,
            seed: 0,
            reward: RewardSpec::Original,
            clip_reward: true,
            lr: 1e-4,
            adam_eps: 1e-8,
            gamma: 0.99,
            batch_size: 32,
            learning_starts: 10_000,
            train_freq: 4,
            target_update: 1_000,
            grad_clip: 10.0,
            double_q: true,
            replay: ReplayConfig::default(),
            exploration: Exploration::default(),
            net: QNetConfig::default(),
            env: AtariConfig::default(),
            checkpoint_every: 50_000,
            save_replay: false,
            keep_weights_from: 0,
            log_every: 1_000,
            threads: 2,
            device: "auto".into(),
            precision: seqattack_nets::PrecisionSetting::Auto,
            machine: String::new(),
            init_from: String::new(),
        }
    }
}

fn is_zero(v: &u64) -> bool {
    *v == 0
}

/// What each top-level field of [`DqnConfig`] means, for `seqattack train --help`; the
/// values shown there come from `DqnConfig::default()`, so help and defaults cannot drift.
const FIELD_HELP: &[(&str, &str)] = &[
    (
        "total_steps",
        "agent steps (1 step = env.frame_skip emulator frames)",
    ),
    ("seed", "network init, environment, sampling"),
    (
        "reward",
        "trained reward: original (r^O), centre (r^C), line:FROM-TO",
    ),
    ("clip_reward", "clip the training reward to its sign"),
    ("lr", "Adam learning rate"),
    ("adam_eps", "Adam epsilon"),
    ("gamma", "discount"),
    ("batch_size", "transitions per update"),
    ("learning_starts", "agent steps before the first update"),
    ("train_freq", "agent steps between updates"),
    ("target_update", "agent steps between target syncs"),
    ("grad_clip", "per-variable gradient norm clip (0 = off)"),
    ("double_q", "double-Q targets"),
    (
        "checkpoint_every",
        "agent steps between checkpoints (also at the end, on Ctrl-C)",
    ),
    (
        "save_replay",
        "put the replay memory in checkpoints (bit-identical resume)",
    ),
    (
        "keep_weights_from",
        "keep each checkpoint's weights from this step on (0 = never)",
    ),
    ("log_every", "agent steps between rows of train.csv"),
    ("threads", "libtorch intra-op threads"),
    ("device", "cpu, cuda, cuda:N, auto"),
    (
        "precision",
        "auto (bf16 on AMX-BF16/AVX512-BF16 CPUs and CUDA, else fp32), fp32, bf16",
    ),
    (
        "init_from",
        "start from these weights (same network), e.g. a victim's",
    ),
];

/// The allowed values of the tables' enumerated fields.
const TABLE_HELP: &[(&str, &str)] = &[
    (
        "exploration",
        "preset: \"or\" | \"oai\" | \"atn\" | \"custom\"; points = [[frame, epsilon], ...] for custom (emulator frames)",
    ),
    (
        "net",
        "dueling = true adds the dueling head to the Nature DQN",
    ),
    (
        "env",
        "max_pool: \"last-two\" (baselines) | \"all\"; preprocess: \"grey-then-resize\" | \"resize-then-grey\"",
    ),
];

/// The long help of `seqattack train`: every field with its default.
pub fn help() -> String {
    let table = match toml::Value::try_from(DqnConfig::default()) {
        Ok(toml::Value::Table(t)) => t,
        _ => unreachable!("DqnConfig serialises to a table"),
    };
    let mut s = String::from(
        "Train a DQN on real Pong (paper §5.2.1) with OpenAI baselines' deepq algorithm.\n\n\
         The config is TOML; every field is optional and defaults to the paper's values. Fields \
         (with their defaults):\n",
    );
    for (k, help) in FIELD_HELP {
        let v = table.get(*k).map(|v| v.to_string()).unwrap_or_default();
        s += &format!("  {:<27} {help}\n", format!("{k} = {v}"));
    }
    for (k, v) in &table {
        let toml::Value::Table(t) = v else { continue };
        let fields: Vec<String> = t
            .iter()
            .filter(|(_, v)| !v.is_table())
            .map(|(f, v)| format!("{f} = {v}"))
            .collect();
        s += &format!("  [{k}]  {}\n", fields.join(", "));
        if let Some((_, h)) = TABLE_HELP.iter().find(|(t, _)| t == k) {
            s += &format!("         {h}\n");
        }
    }
    s += "\nThe run directory receives config.toml (resolved), episodes.csv, train.csv, tb/ \
          (TensorBoard), checkpoints/ and online.safetensors (final weights).";
    s
}

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error(transparent)]
    File(#[from] seqattack_core::config::ConfigError),
    #[error("config field {field}: {msg}")]
    Invalid { field: &'static str, msg: String },
    #[error("config field exploration: {0}")]
    Exploration(#[from] super::schedule::ScheduleError),
}

/// Most agent steps of one training run (the paper's longest is 50 M).
pub const MAX_TOTAL_STEPS: u64 = 1_000_000_000;
/// Largest minibatch.
pub const MAX_BATCH_SIZE: u64 = 65_536;
/// Largest replay memory, in transitions (10^7 × 7 KB ≈ 70 GB: more than any machine here).
pub const MAX_REPLAY_CAPACITY: u64 = 10_000_000;
/// Widest hidden layer of the Q-network.
pub const MAX_HIDDEN: u64 = 65_536;
/// Largest frame skip.
pub const MAX_FRAME_SKIP: u64 = 64;

impl DqnConfig {
    /// Read a TOML file; unknown fields are errors that name the field.
    pub fn from_file(path: &std::path::Path) -> Result<Self, ConfigError> {
        let cfg: DqnConfig = seqattack_core::config::load_toml(path, "config")?;
        cfg.validate()?;
        Ok(cfg)
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |field, msg: String| Err(ConfigError::Invalid { field, msg });
        if self.total_steps == 0 {
            return bad("total_steps", "must be at least 1".into());
        }
        if !(self.lr > 0.0 && self.lr.is_finite()) {
            return bad("lr", format!("must be a positive number, got {}", self.lr));
        }
        if !(0.0..=1.0).contains(&self.gamma) {
            return bad("gamma", format!("must lie in [0, 1], got {}", self.gamma));
        }
        if self.batch_size == 0 {
            return bad("batch_size", "must be at least 1".into());
        }
        for (field, v) in [
            ("train_freq", self.train_freq),
            ("target_update", self.target_update),
            ("checkpoint_every", self.checkpoint_every),
            ("log_every", self.log_every),
        ] {
            if v == 0 {
                return bad(field, "must be at least 1, got 0".into());
            }
        }
        // Upper bounds: a number past these is a typo or an attack on memory, not a run
        // (the replay holds `capacity` frames of 7 KB; a batch and the hidden layer are
        // allocated whole).
        for (field, v, max) in [
            ("total_steps", self.total_steps, MAX_TOTAL_STEPS),
            ("batch_size", self.batch_size as u64, MAX_BATCH_SIZE),
            (
                "replay.capacity",
                self.replay.capacity as u64,
                MAX_REPLAY_CAPACITY,
            ),
            ("net.hidden", self.net.hidden as u64, MAX_HIDDEN),
            ("env.frame_skip", self.env.frame_skip as u64, MAX_FRAME_SKIP),
        ] {
            if v > max {
                return bad(field, format!("must be at most {max}, got {v}"));
            }
        }
        if !(0.0..=1.0).contains(&self.env.sticky_actions) {
            return bad(
                "env.sticky_actions",
                format!(
                    "must be a probability in [0, 1] (ALE's repeat_action_probability), got {}",
                    self.env.sticky_actions
                ),
            );
        }
        if seqattack_core::env::ale_seed(self.seed).is_err() {
            return bad(
                "seed",
                format!(
                    "must be in 0..={} (ALE takes a 32-bit seed), got {}",
                    i32::MAX - 1,
                    self.seed
                ),
            );
        }
        if self.replay.capacity < self.batch_size.max(8) {
            return bad(
                "replay.capacity",
                format!(
                    "must be at least max(batch_size, 8), got {}",
                    self.replay.capacity
                ),
            );
        }
        if !(0.0..=1.0).contains(&self.replay.beta0) || self.replay.alpha < 0.0 {
            return bad("replay", "need alpha >= 0 and 0 <= beta0 <= 1".into());
        }
        if self.threads < 1 {
            return bad(
                "threads",
                format!("must be at least 1, got {}", self.threads),
            );
        }
        if self.net.hidden < 1 {
            return bad(
                "net.hidden",
                format!("must be at least 1, got {}", self.net.hidden),
            );
        }
        if self.env.frame_skip == 0 {
            return bad("env.frame_skip", "must be at least 1".into());
        }
        seqattack_core::device::parse_device(&self.device).map_err(|m| ConfigError::Invalid {
            field: "device",
            msg: m,
        })?;
        if !self.init_from.is_empty() && !std::path::Path::new(&self.init_from).is_file() {
            return bad(
                "init_from",
                format!(
                    "weights file {} does not exist (expected a safetensors file of the same network)",
                    self.init_from
                ),
            );
        }
        self.exploration.validate()?;
        Ok(())
    }
}

/// Why the wrappers a Q-network was trained with cannot be told.
#[derive(Debug, thiserror::Error)]
pub enum TrainedEnvError {
    #[error("{} lies beside the weights {}: it must be their training config", config.display(), weights.display())]
    TrainingConfig {
        config: std::path::PathBuf,
        weights: std::path::PathBuf,
        #[source]
        source: ConfigError,
    },
    /// The imported weights' metadata names preprocessing that does not read.
    #[error(transparent)]
    Import(anyhow::Error),
    /// An ensemble file that does not read.
    #[error(transparent)]
    Ensemble(#[from] seqattack_attack::ensemble::EnsembleError),
    /// Two members of an ensemble were trained with different wrappers.
    #[error(
        "ensemble {}: member {} was trained with other Atari wrappers than {} ({:?} against {:?}); an ensemble's members must see the same observations",
        ensemble.display(), member.display(), first.display(), theirs, expected
    )]
    EnsembleEnv {
        ensemble: std::path::PathBuf,
        member: std::path::PathBuf,
        first: std::path::PathBuf,
        theirs: Box<AtariConfig>,
        expected: Box<AtariConfig>,
    },
}

/// The Atari wrappers a Q-network was trained with: the `[env]` table of the training run's
/// `config.toml` beside the weights (every `seqattack train` run directory has one), else the
/// preprocessing an imported victim records in its safetensors metadata, else ours (the
/// DeepMind wrappers' defaults). For a Q-ensemble file, its members' wrappers, which must
/// agree.
pub fn trained_env(weights: &Path) -> Result<AtariConfig, TrainedEnvError> {
    if seqattack_attack::ensemble::is_ensemble(weights) {
        return ensemble_env(weights);
    }
    let side = weights.parent().map(|d| d.join("config.toml"));
    match side.filter(|p| p.is_file()) {
        Some(p) => match DqnConfig::from_file(&p) {
            Ok(cfg) => Ok(cfg.env),
            Err(source) => Err(TrainedEnvError::TrainingConfig {
                config: p,
                weights: weights.to_path_buf(),
                source,
            }),
        },
        None => Ok(AtariConfig {
            preprocess: seqattack_nets::import::preprocess_of(weights)
                .map_err(TrainedEnvError::Import)?,
            ..Default::default()
        }),
    }
}

/// The wrappers every member of the ensemble file `path` was trained with.
fn ensemble_env(path: &Path) -> Result<AtariConfig, TrainedEnvError> {
    let members = seqattack_attack::ensemble::read(path)?.networks();
    let first = trained_env(&members[0])?;
    for m in &members[1..] {
        let theirs = trained_env(m)?;
        if theirs != first {
            return Err(TrainedEnvError::EnsembleEnv {
                ensemble: path.to_path_buf(),
                member: m.clone(),
                first: members[0].clone(),
                theirs: Box::new(theirs),
                expected: Box::new(first),
            });
        }
    }
    Ok(first)
}

#[cfg(test)]
mod tests {
    use super::*;

    // The generic TOML overrides (seqattack_core::config), on the config they serve most.
    #[test]
    fn overrides_set_nested_fields_and_name_unknown_ones() {
        let c: DqnConfig = seqattack_core::config::apply_overrides(
            &DqnConfig::default(),
            &["replay.capacity=5000".into(), "device=cpu".into()],
        )
        .unwrap();
        assert_eq!((c.replay.capacity, c.device.as_str()), (5000, "cpu"));
        // A field left out of the serialised default (Pong's env.game) can still be set.
        let c: DqnConfig = seqattack_core::config::apply_overrides(
            &DqnConfig::default(),
            &["env.game=\"breakout\"".into()],
        )
        .unwrap();
        assert_eq!(c.env.game, seqattack_core::env::Game::Breakout);
        let e = seqattack_core::config::apply_overrides(
            &DqnConfig::default(),
            &["replay.capacty=1".into()],
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("unknown config field 'replay.capacty'"), "{e}");
        let e =
            seqattack_core::config::apply_overrides(&DqnConfig::default(), &["nosuch.x=1".into()])
                .unwrap_err()
                .to_string();
        assert!(e.contains("no config section 'nosuch'"), "{e}");
        let e = seqattack_core::config::apply_overrides(&DqnConfig::default(), &["lr".into()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("expected FIELD=VALUE"), "{e}");
    }

    #[test]
    fn trained_env_reads_the_run_config_beside_the_weights() {
        let d = std::env::temp_dir().join(format!("seqattack-trained-env-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        let w = d.join("online.safetensors");
        tch::Tensor::write_safetensors(&[("x", tch::Tensor::zeros([1], tch::kind::FLOAT_CPU))], &w)
            .unwrap();
        // No config beside and no import metadata: our wrappers.
        assert_eq!(trained_env(&w).unwrap(), AtariConfig::default());
        std::fs::write(
            d.join("config.toml"),
            "[env]\nnoop_max = 7\nmax_pool = \"all\"\n",
        )
        .unwrap();
        let env = trained_env(&w).unwrap();
        assert_eq!(
            (env.noop_max, env.max_pool),
            (7, seqattack_core::env::MaxPool::All)
        );
        std::fs::write(d.join("config.toml"), "not_a_field = 1\n").unwrap();
        let e = format!("{:#}", anyhow::Error::from(trained_env(&w).unwrap_err()));
        assert!(
            e.contains("config.toml lies beside the weights") && e.contains("not_a_field"),
            "{e}"
        );
        std::fs::remove_dir_all(d).ok();
    }

    #[test]
    fn partial_toml_fills_defaults_and_unknown_fields_fail() {
        let c: DqnConfig = toml::from_str(
            "total_steps = 10\nreward = \"centre\"\n[replay]\nprioritized = false\n",
        )
        .unwrap();
        assert_eq!(c.total_steps, 10);
        assert_eq!(c.reward, RewardSpec::Centre);
        assert!(!c.replay.prioritized);
        assert_eq!(c.replay.capacity, 100_000);
        let e = toml::from_str::<DqnConfig>("totl_steps = 3")
            .unwrap_err()
            .to_string();
        assert!(e.contains("totl_steps"), "{e}");
        let e = toml::from_str::<DqnConfig>("reward = \"sideways\"")
            .unwrap_err()
            .to_string();
        assert!(e.contains("unknown reward 'sideways'"), "{e}");
    }

    #[test]
    fn roundtrips_through_toml() {
        let c = DqnConfig::default();
        let s = toml::to_string(&c).unwrap();
        assert_eq!(toml::from_str::<DqnConfig>(&s).unwrap(), c);
    }

    #[test]
    fn help_shows_every_field_with_its_default() {
        let h = help();
        let table = match toml::Value::try_from(DqnConfig::default()).unwrap() {
            toml::Value::Table(t) => t,
            _ => unreachable!(),
        };
        for (k, v) in &table {
            if v.is_table() {
                assert!(h.contains(&format!("[{k}]")), "help lacks [{k}]:\n{h}");
            } else {
                assert!(
                    FIELD_HELP.iter().any(|(f, _)| f == k),
                    "field {k} has no help line"
                );
                assert!(
                    h.contains(&format!("{k} = {v}")),
                    "help lacks {k} = {v}:\n{h}"
                );
            }
        }
        assert!(h.contains("checkpoint_every = 50000"), "{h}");
        assert!(h.contains("capacity = 100000"), "{h}");
    }

    #[test]
    fn validation_names_the_field() {
        let c = DqnConfig {
            lr: -1.0,
            ..Default::default()
        };
        assert!(c.validate().unwrap_err().to_string().contains("lr"));
        let c = DqnConfig {
            device: "tpu".into(),
            ..Default::default()
        };
        assert!(c.validate().unwrap_err().to_string().contains("device"));
    }
}
