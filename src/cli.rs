//! The `seqattack` command line: one subcommand per stage of the paper's pipeline.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand, ValueEnum};

use crate::agent::{AgentSpec, AttackSpec, Player};
use crate::env::{AtariConfig, MaxPool};
use crate::play::{PlayOptions, play};

/// Sequential adversarial attacks on deep RL agents (Tretschk, Oh, Fritz).
#[derive(Parser, Debug)]
#[command(name = "seqattack", version, about)]
pub struct Cli {
    #[command(subcommand)]
    pub cmd: Cmd,
}

#[derive(Subcommand, Debug)]
pub enum Cmd {
    /// Play real Pong with an agent; print r^O and r^C tallies and frames/s.
    Play(PlayArgs),
    /// The main job on the shipped default: play Pong and write a GIF of it.
    Demo(DemoArgs),
    /// Train a DQN on real Pong (victims for r^O, CR agents for r^C) from a TOML config.
    #[command(long_about = crate::dqn::config::help())]
    Train(TrainArgs),
    /// Train an ATN through a frozen victim for an adversarial reward (paper §4.1).
    #[command(long_about = TRAIN_ATN_HELP)]
    TrainAtn(TrainAtnArgs),
    /// The FGSM baseline (§5.1.3): a policy DQN picks the action to induce, a targeted FGSM
    /// step on the victim induces it; reports the success rate, r^O and r^C, per ε.
    Fgsm(FgsmArgs),
    /// Budget capacity diagnostic: on clean-play states, the share of (state,
    /// action) pairs for which targeted one-step FGSM and an iterative L2 attack (PGD) within
    /// ‖δ‖₂ ≤ p(ε) make the victim take that action.
    Probe(ProbeArgs),
    /// Plot a run's training curve (episodes.csv) as PNG and SVG.
    PlotCurve {
        /// The run directory.
        #[arg(long)]
        run_dir: PathBuf,
        /// Output path without extension (writes .png and .svg).
        #[arg(long)]
        out: PathBuf,
    },
    /// The paper's evaluation protocol (§5.2.3): agents × seeds × frames, greedy, optionally
    /// attacked; per-seed curves, mean ± std over agents, attack statistics.
    #[command(long_about = EVAL_HELP)]
    Eval(EvalArgs),
    /// Every start of the protocol played once (one episode per NoopReset count, up to the
    /// game's frames): the exact expectation and distribution of r^O and r^C over seeds, and
    /// the game of any seed, without playing it.
    #[command(long_about = STARTS_HELP)]
    Starts(StartsArgs),
    /// Choose among candidates (checkpoints, directors) on validation seeds no result is
    /// reported on, under the test's protocol; print the pick with the number of candidates
    /// tried, and write the pick's test condition with its inputs' SHA-256 pinned.
    Select(SelectArgs),
    /// The budget sweep (Fig. 5): evaluate ATNs trained at several ε and plot final-frame r^C
    /// against ε (conditions of an eval spec; unattacked ones count as ε = 0).
    Sweep {
        /// An eval spec (see `seqattack eval --help`) whose conditions carry `epsilon` and
        /// `family`. Its lines are the ATN (groups `atn`, `sweep`), `verified`, `fgsm-sweep`
        /// and `pgd`, or those of its `[[line]]` tables (`legend = "FGSM", groups = ["fgsm"]`),
        /// each from its family's `victim` condition.
        #[arg(long)]
        spec: PathBuf,
        /// Results directory.
        #[arg(long)]
        out: PathBuf,
        /// Games played at once (each condition's agents × seeds), each with an equal share
        /// of the cores; the results are those of --jobs 1.
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
        jobs: u64,
        /// Seeds of an agent played in lockstep, one batched network forward per step for all
        /// of them (1: each game alone); see the README's "Choosing --batch".
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=256))]
        batch: u64,
        #[arg(long)]
        no_progress: bool,
    },
    /// A GIF of a victim playing clean and attacked side by side, with the perturbation.
    SideBySide {
        #[command(flatten)]
        agent: AgentArgs,
        /// Where the GIF goes.
        #[arg(long)]
        gif: PathBuf,
        #[arg(long, default_value_t = 4_000, value_parser = clap::value_parser!(u64).range(1..))]
        frames: u64,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// One GIF frame every this many agent steps.
        #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u32).range(1..))]
        every: u32,
        /// Sticky actions of the game (ALE's repeat_action_probability; 0 = deterministic).
        #[arg(long, default_value_t = 0.0, value_parser = probability)]
        sticky_actions: f32,
    },
    /// Run a whole study from one config: train victims, CR agents and ATNs, FGSM grid
    /// search, evaluation, figures and report; done jobs are skipped, interrupted ones resume.
    #[command(long_about = REPRODUCE_HELP)]
    Reproduce(ReproduceArgs),
    /// Redo the figures and the report of a study (after its evaluations are done).
    Report(ReproduceArgs),
    /// Speed measured side by side with a Python peer.
    #[command(subcommand)]
    Bench(BenchCmd),
    /// Write an attack or a victim as a TorchScript module for PyTorch (torch.jit.load), its
    /// budget, preprocessing and input checksums in the archive's extra/seqattack.json.
    #[command(subcommand)]
    Export(ExportCmd),
    /// Average the weights of several networks of one architecture (e.g. checkpoints of one
    /// training run: stochastic weight averaging), recording each input's path and SHA-256 in
    /// the output's safetensors metadata.
    AverageWeights {
        /// Where the averaged weights go (safetensors).
        #[arg(long)]
        out: PathBuf,
        /// The weight files to average.
        #[arg(required = true, num_args = 1..)]
        inputs: Vec<PathBuf>,
    },
    /// Bring your own victim: convert a CleanRL or Stable-Baselines3 DQN checkpoint into our
    /// safetensors (a restricted reader: nothing in the pickle is run), recording where each
    /// tensor came from and the preprocessing that codebase trains with.
    Import(ImportArgs),
}

#[derive(clap::Args, Debug)]
pub struct ImportArgs {
    /// Which codebase saved the checkpoint.
    #[arg(long = "from", value_enum)]
    pub from: crate::import::Source,
    /// CleanRL: the `.cleanrl_model` file (`torch.save(q_network.state_dict())`); SB3: the
    /// model `.zip` written by `model.save()`.
    pub checkpoint: PathBuf,
    /// The converted victim (safetensors).
    #[arg(long)]
    pub out: PathBuf,
    /// The Gym environment the agent was trained on.
    #[arg(long, default_value = "PongNoFrameskip-v4")]
    pub env_id: String,
}

const EVAL_HELP: &str = "The paper's evaluation protocol (§5.2.3): each agent plays real Pong from every seed for
`frames` emulator frames, greedily (no random actions), optionally attacked; accumulated r^O and
r^C are sampled every `curve_every` frames. A condition's curves are averaged over each agent's
seeds, then summarised as mean ± 1 std (population) over its agents, with a 95 % bootstrap
interval of the mean and the stall share (r^C earned in stretches of more than stall_frames
frames without a point).

Either give one agent with the agent flags (--weights, --attack, --atn, --policy, --epsilon),
or a spec file:
  [protocol]  name = \"paper\" | \"stochastic\" | \"custom\", frames = 40000,
              seeds = [0, 1, 2, 3, 4], sticky_actions = 0.0, curve_every = 100,
              max_pool = \"last-two\", stall_frames = 10000, device = \"cpu\"
              (stochastic: sticky_actions = 0.25 and seeds 0..29 unless given)
  [[condition]]  name = \"OR-atn\", group = \"atn\", family = \"OR\",
                 attack = \"none\" | \"atn\" | \"fgsm\" | \"pgd\", epsilon = 1e-4, atn_preset = \"lean\",
                 norm = \"l2\" | \"linf\" (fgsm, pgd), verify = false (atn, fgsm),
                 pgd = { steps = 20, step_scale = 2.5, loss = \"margin\" | \"ce\" },
                 baseline = \"clean\" (pair with that condition: ratio of r^C and its CI),
                 agents = [{ label = \"OR1\", weights = \"...\", atn = \"...\", policy = \"...\" }]

Writes OUT/<condition>/{seed-curves.csv, aggregate.csv, condition.json (settings, SHA-256 of
every weight file, per-seed finals, perturbation norms, success rate of policy-induction
attacks, PGD/verified refinement counts, attack ms/step, loop report)}, OUT/summary.csv and OUT/results.json. Conditions already in OUT with identical
settings and weights are kept. Greedy play can loop forever in the deterministic emulator: an
exact repeat of RAM and observation, or more than stall_frames frames without a point, is
reported as a warning (stderr, condition.json, summary.csv) and never hidden.";

const REPRODUCE_HELP: &str = "Run the paper's whole study from one config (experiments/paper.toml: the paper's values;
experiments/cpu.toml: budgets for 2 CPU cores; experiments/quick.toml: a tiny end-to-end run).
Jobs, in order: train-victim/<label>, train-cr/<label>, train-atn/<victim>-eps<ε>, fgsm-grid,
eval/<condition> (victims-<family>, cr, atn-<family>, sweep-<family>-eps<ε>, fgsm-<family>,
verified-<family>-eps<ε>, pgd-<family>-eps<ε>),
figures, report. Each writes into OUT/<stage>/<name>/ and ends with a .done stamp holding a key
over its settings and inputs: re-running skips done jobs, resumes interrupted trainings from
their checkpoint and redoes a job whose settings or inputs changed. The whole config is checked
before any work starts (missing weights, unknown rewards, bad budgets, bad fields).

Config (TOML):
  name = \"cpu\"  out = \"runs/study-cpu\"  adversarial_reward = \"centre\"
  [[victims]]  family = \"OR\", config = \"experiments/pong-dqn.toml\", seeds = [1, 2],
               set = [\"total_steps=1000000\"], weights = [\"given.safetensors\"]
  [cr]         config, seeds, set, weights (as for victims; reward = adversarial_reward)
  [atn]        epsilon = 1e-4, preset = \"lean\", seed_offset = 1000, set = [\"dqn.total_steps=...\"]
  [sweep]      epsilons = [1e-5, 3e-5, 7e-5], families = [\"OR\"]
  [fgsm]       grid = [1e-6, 3e-6, 1e-5, 3e-5, 1e-4], grid_frames = 10000
  [gradient]   pgd_epsilons = [1e-5], verify = true, families = [\"OR\"],
               pgd = { steps = 20, step_scale = 2.5, loss = \"margin\" }
  [eval]       the protocol of `seqattack eval --help`
  [figures]    gif_frames = 4000, gif_every = 2, fig6_step = 400";

const STARTS_HELP: &str = "Greedy Pong without sticky actions is deterministic: an episode is decided by the agent and \
by the number of NoopReset frames that begin it (1..=30, drawn at every reset), and a seed's \
game is a chain of episodes. `starts` plays each start once (one episode, up to --frames \
emulator frames; the agent flags are those of `eval`, attacks included) and writes \
OUT/starts.csv (one row per start) and OUT/starts.json (every rewarded step of every start, \
the exact law of one seed's game, the 5-seed mean's 5/50/95 % quantiles, and the games of \
--seeds reconstructed from the table: they equal what `eval` measures on those seeds). \
--against OTHER/starts.json (e.g. the clean victim's) adds the ratio of the expectations and \
the probability that five seeds' mean r^C reaches --times × the other's expectation. \
--adversarial-reward SPEC also gives a user's own r^A its exact expectation. Pong only: on other \
games (Boxing, measured) an episode also depends on the emulator's random state. \
The agent is the greedy DQN of --weights (--agent may be left out: the random agent, the \
default of --agent elsewhere, has no finite set of starts and is refused here, as are sticky \
actions).";

#[derive(clap::Args, Debug)]
pub struct StartsArgs {
    /// Results directory (starts.json, starts.csv).
    #[arg(long, required_unless_present = "table")]
    pub out: Option<PathBuf>,
    /// Play nothing: read this starts.json and reconstruct --seeds from it.
    #[arg(long, conflicts_with = "out")]
    pub table: Option<PathBuf>,
    #[command(flatten)]
    pub agent: AgentArgs,
    /// Emulator frames of the protocol's game (each start is played at most this long).
    #[arg(long, default_value_t = 40_000, value_parser = clap::value_parser!(u64).range(1..))]
    pub frames: u64,
    /// Starts played at once, each with an equal share of the cores as libtorch threads.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
    pub jobs: u64,
    /// Seeds whose games to reconstruct from the table.
    #[arg(long, value_delimiter = ',')]
    pub seeds: Vec<u64>,
    /// Another agent's starts.json to compare with (e.g. the clean victim's).
    #[arg(long)]
    pub against: Option<PathBuf>,
    /// With --against: the multiple of its expected r^C the five-seed mean is asked to reach.
    #[arg(long, default_value_t = 2.0)]
    pub times: f64,
    /// Also tally this adversarial reward r^A (e.g. line:0.0-0.2) besides r^O and r^C: its
    /// expectation per seed and each --seeds game's (a --table keeps the r^A it was played for).
    #[arg(long, conflicts_with = "table")]
    pub adversarial_reward: Option<crate::reward::RewardSpec>,
    /// Sticky actions are refused (any value but 0): their games have no finite set of starts.
    #[arg(long, default_value_t = 0.0, value_parser = probability)]
    pub sticky_actions: f32,
}

#[derive(clap::Args, Debug)]
pub struct SelectArgs {
    /// A candidate's weights (repeatable).
    #[arg(long)]
    pub candidate: Vec<PathBuf>,
    /// A training run whose kept weights (weights-step-N.safetensors, N >= --from) and final
    /// online.safetensors are candidates (repeatable).
    #[arg(long)]
    pub run: Vec<PathBuf>,
    /// The first step of a run's kept weights that is a candidate.
    #[arg(long, default_value_t = 0)]
    pub from: u64,
    /// The attack the candidates are chosen for. Without --attack each candidate plays itself
    /// (a CR agent for r^C); with one, each candidate is the --policy (director or FGSM/PGD
    /// policy) of that attack on --weights.
    #[command(flatten)]
    pub agent: AgentArgs,
    /// The protocol of the test the pick is for (its sticky actions and frames are used).
    #[arg(long, default_value = "stochastic")]
    pub protocol: crate::eval::ProtocolName,
    /// Validation seeds (default 1000-1099); seeds 0-29, which results are reported on, are
    /// refused.
    #[arg(long, value_delimiter = ',')]
    pub seeds: Vec<u64>,
    /// Emulator frames per seed.
    #[arg(long, default_value_t = 40_000, value_parser = clap::value_parser!(u64).range(1..))]
    pub frames: u64,
    /// Rank by this adversarial reward r^A instead of r^C.
    #[arg(long)]
    pub adversarial_reward: Option<crate::reward::RewardSpec>,
    /// Seeds in lockstep (see eval --batch).
    #[arg(long, default_value_t = 50, value_parser = clap::value_parser!(u64).range(1..=256))]
    pub batch: u64,
    /// Emulator threads.
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u64).range(1..))]
    pub jobs: u64,
    /// The selection directory (candidates already evaluated there are kept and counted).
    #[arg(long)]
    pub out: PathBuf,
    /// Write the pick's test condition here (an eval spec on the protocol's test seeds, its
    /// inputs' SHA-256 pinned), to commit before `eval --spec` plays it.
    #[arg(long)]
    pub test_spec: Option<PathBuf>,
}

#[derive(clap::Args, Debug)]
pub struct EvalArgs {
    /// The eval spec (TOML, see above); without it the agent flags give one condition.
    #[arg(long)]
    pub spec: Option<PathBuf>,
    /// Results directory.
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub agent: AgentArgs,
    /// Emulator frames per seed (without --spec).
    #[arg(long, default_value_t = 40_000, value_parser = clap::value_parser!(u64).range(1..))]
    pub frames: u64,
    /// Seeds (without --spec; default: the protocol's, 0-4 for paper, 0-29 for stochastic).
    #[arg(long, value_delimiter = ',')]
    pub seeds: Vec<u64>,
    /// The protocol (without --spec): paper (deterministic, the paper's) or stochastic (sticky
    /// actions 0.25, 30 seeds); custom with --sticky-actions.
    #[arg(long, default_value = "paper")]
    pub protocol: crate::eval::ProtocolName,
    /// Sticky actions of the game (without --spec): ALE's repeat_action_probability; only with
    /// --protocol custom (paper plays 0, stochastic 0.25).
    #[arg(long, value_parser = probability)]
    pub sticky_actions: Option<f32>,
    /// A clean condition's directory (an earlier `eval --out DIR`'s DIR/none) to pair this
    /// one with: the ratio attacked / clean r^C over the same victims and seeds, with its 95 %
    /// bootstrap interval, is printed and stored in condition.json.
    #[arg(long)]
    pub against: Option<PathBuf>,
    /// Also measure this adversarial reward r^A (e.g. line:0.0-0.2) besides r^O and r^C
    /// (without --spec; a spec sets `adversarial_reward` in its [protocol]).
    #[arg(long)]
    pub adversarial_reward: Option<crate::reward::RewardSpec>,
    /// Games played at once (agents × seeds), each with an equal share of the cores as
    /// libtorch threads; with --batch > 1, the threads that step the emulators. The results are
    /// those of --jobs 1.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
    pub jobs: u64,
    /// Seeds of an agent played in lockstep, one batched network forward per step for all of
    /// them (1: each game alone); see the README's "Choosing --batch".
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=256))]
    pub batch: u64,
    #[arg(long)]
    pub no_progress: bool,
}

#[derive(clap::Args, Debug)]
pub struct ReproduceArgs {
    /// The study config.
    #[arg(long)]
    pub config: PathBuf,
    /// Output directory (default: the config's `out`, else runs/study-NAME).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// List the jobs with their indices and states, run nothing.
    #[arg(long)]
    pub list: bool,
    /// Run only job N (its dependencies must be done).
    #[arg(long)]
    pub job: Option<usize>,
    /// Write Slurm batch scripts into DIR instead of running: one array job per stage, with
    /// `afterok` dependencies, and DIR/submit.sh (see docs/cluster.md).
    #[arg(long, value_name = "DIR", conflicts_with_all = ["list", "job"])]
    pub slurm: Option<PathBuf>,
    /// With --slurm: CPUs per task.
    #[arg(long, default_value_t = 2, requires = "slurm")]
    pub slurm_cpus: u32,
    /// With --slurm: an extra sbatch option for every stage, e.g. --slurm-sbatch=--time=24:00:00
    /// (repeatable).
    #[arg(long, requires = "slurm", allow_hyphen_values = true)]
    pub slurm_sbatch: Vec<String>,
    /// Games an evaluation job plays at once (agents × seeds), each with an equal share of the
    /// cores; the results are those of --jobs 1 (trainings are not affected).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
    pub jobs: u64,
    /// Seeds an evaluation job plays in lockstep (see `eval --batch`).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=256))]
    pub batch: u64,
    #[arg(long)]
    pub no_progress: bool,
}

const TRAIN_ATN_HELP: &str =
    "Train the Adversarial Transformer Network g_θ (paper §4.1): the composite
x ↦ Q_φ(clip01(x + clip_p(g_θ(x)))) is trained as a DQN for the adversarial reward with the same
trainer as `train`, updating θ only; the victim Q_φ is frozen (its weights are checked unchanged
at the end). p = 84·84·4·ε.

The config is TOML with these fields (all optional):
  victim = \"path.safetensors\"   the victim (Nature DQN, dueling or not; inferred from the file)
  epsilon = 1e-4                  the L2 budget ε
  [atn]  preset = \"lean\" | \"paper\" | \"custom\",
         layers = [{kind = \"conv\" | \"deconv\" | \"dilated\", out = N, kernel = K}, ...]
         (paper: conv16 conv16 deconv16 deconv4, our reconstruction of the lost Fig. 2;
          lean: conv8 dilated8 dilated4; all 3x3 stride 1, deconv/dilated with dilation 2)
  [dqn]  every field of `seqattack train --help`; here reward defaults to \"centre\" and
         exploration to the paper's ATN schedule (preset \"atn\": 1.0 -> 0.1 over 40 M frames,
         use scale < 1 for CPU-sized runs).

The run directory gets atn.toml (the resolved ATN config) besides everything `train` writes;
online.safetensors holds the ATN's weights.";

#[derive(clap::Args, Debug)]
pub struct FgsmArgs {
    /// The victim's weights (safetensors).
    #[arg(long)]
    pub victim: PathBuf,
    /// The policy DQN trained for r^A (e.g. a CR agent's weights).
    #[arg(long)]
    pub policy: PathBuf,
    /// The budget ε on the ATN's scale: the sign step is scaled to ‖δ‖₂ = 84·84·4·ε.
    #[arg(long, default_value_t = 1e-5, conflicts_with = "grid")]
    pub epsilon: f64,
    /// A grid of ε to search, as the paper did (it found 1e-5): e.g. 1e-6,3e-6,1e-5,3e-5,1e-4.
    #[arg(long, value_delimiter = ',')]
    pub grid: Vec<f64>,
    /// Emulator frames per ε.
    #[arg(long, default_value_t = 10_000, value_parser = clap::value_parser!(u64).range(1..))]
    pub frames: u64,
    /// Environment seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Tensor device: cpu, cuda, cuda:N, auto.
    #[arg(long, default_value = "cpu")]
    pub device: String,
}

#[derive(clap::Args, Debug)]
pub struct ProbeArgs {
    /// The victim's weights (safetensors).
    #[arg(long)]
    pub victim: PathBuf,
    /// Budgets ε to probe.
    #[arg(long, value_delimiter = ',', default_value = "1e-5,3e-5,1e-4")]
    pub epsilons: Vec<f64>,
    /// Clean-play states to probe (each against all 6 actions).
    /// (At most 20 000: each state holds 28 224 bytes, probed against every action.)
    #[arg(long, default_value_t = 300, value_parser = clap::value_parser!(u64).range(1..=20_000))]
    pub states: u64,
    /// Keep every this many agent steps of clean play (at most 10 000; states × every at
    /// most 10^7 agent steps).
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..=10_000))]
    pub every: u64,
    /// PGD iterations (at most 10 000).
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u64).range(1..=10_000))]
    pub pgd_steps: u64,
    /// Environment seed of the clean play.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Write probe.csv and probe.json here.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Flags shared by `train` and `train-atn`.
#[derive(clap::Args, Debug)]
pub struct RunArgs {
    /// Run directory (default runs/dqn-REWARD-seedS or runs/atn-REWARD-epsE-seedS).
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// Continue the run in this directory from its latest checkpoint (its own config is
    /// used; flags still override).
    #[arg(long, conflicts_with = "run_dir")]
    pub resume: Option<PathBuf>,
    /// Override total_steps.
    #[arg(long)]
    pub total_steps: Option<u64>,
    /// Override seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// The trained reward (for train-atn: r^A): original, centre, line:FROM-TO.
    #[arg(long)]
    pub reward: Option<crate::reward::RewardSpec>,
    /// Override device (cpu, cuda, cuda:N, auto).
    #[arg(long)]
    pub device: Option<String>,
    /// Start from these weights (same architecture) instead of a random initialisation, e.g.
    /// fine-tune a victim for r^C; recorded as `init_from` in the run's config.
    #[arg(long, value_name = "WEIGHTS.safetensors")]
    pub init_from: Option<PathBuf>,
    /// Arithmetic of training: auto (bf16 where the CPU has AMX-BF16 or AVX512-BF16 units, or
    /// on CUDA; fp32 elsewhere), fp32, or bf16 compute with f32 master weights and Adam
    /// (`precision` in the config; for train-atn the victim's and the ATN's passes).
    #[arg(long, value_enum)]
    pub precision: Option<crate::nets::PrecisionSetting>,
    /// Override any config field: --set replay.capacity=50000; for train-atn the DQN fields
    /// sit under dqn., e.g. --set dqn.learning_starts=1000 (repeatable).
    #[arg(long = "set", value_name = "FIELD=VALUE")]
    pub sets: Vec<String>,
    /// Hide the progress bar.
    #[arg(long)]
    pub no_progress: bool,
}

impl RunArgs {
    /// The config a training starts from and whether it resumes: with `--resume DIR` the run's
    /// own `DIR/run_file`, else `--config`, else the defaults.
    fn base_config<T: Default>(
        &self,
        config: &Option<PathBuf>,
        run_file: &str,
        load: impl Fn(&std::path::Path) -> Result<T>,
    ) -> Result<(T, bool)> {
        Ok(match (&self.resume, config) {
            (Some(dir), None) => (load(&dir.join(run_file))?, true),
            (Some(_), Some(_)) => {
                anyhow::bail!("--resume uses the run's own {run_file}; drop --config")
            }
            (None, Some(c)) => (load(c)?, false),
            (None, None) => (T::default(), false),
        })
    }

    /// The run directory: the resumed one, `--run-dir`, or `default()`.
    fn dir(&self, default: impl FnOnce() -> PathBuf) -> PathBuf {
        match (&self.resume, &self.run_dir) {
            (Some(d), _) | (None, Some(d)) => d.clone(),
            (None, None) => default(),
        }
    }

    /// Apply the typed flags (after `--set`, so a flag wins over a `--set` of the same field).
    fn apply(&self, cfg: &mut crate::dqn::DqnConfig) {
        if let Some(v) = self.total_steps {
            cfg.total_steps = v;
        }
        if let Some(v) = self.seed {
            cfg.seed = v;
        }
        if let Some(v) = &self.reward {
            cfg.reward = v.clone();
        }
        if let Some(v) = &self.device {
            cfg.device = v.clone();
        }
        if let Some(v) = &self.init_from {
            cfg.init_from = v.display().to_string();
        }
        if let Some(v) = self.precision {
            cfg.precision = v;
        }
    }
}

#[derive(clap::Args, Debug)]
pub struct TrainAtnArgs {
    /// The victim's weights (safetensors).
    #[arg(long)]
    pub victim: Option<PathBuf>,
    /// ATN config (TOML, see above).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The budget ε (p = 84·84·4·ε).
    #[arg(long)]
    pub epsilon: Option<f64>,
    /// ATN architecture preset.
    #[arg(long, value_enum)]
    pub preset: Option<crate::nets::atn::AtnPreset>,
    #[command(flatten)]
    pub run: RunArgs,
}

#[derive(clap::Args, Debug)]
pub struct TrainArgs {
    /// TOML config (see above); without it the defaults are used.
    #[arg(long)]
    pub config: Option<PathBuf>,
    #[command(flatten)]
    pub run: RunArgs,
}

#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum AgentKind {
    /// Uniformly random actions.
    Random,
    /// A trained DQN (`--weights`), greedy, optionally attacked.
    Dqn,
}

pub use crate::agent::AttackKind;

/// Which agent plays and how it is attacked.
#[derive(clap::Args, Debug, Clone)]
pub struct AgentArgs {
    /// Which agent plays.
    #[arg(long, value_enum, default_value = "random")]
    pub agent: AgentKind,
    /// The game, for the random agent (a DQN plays the game of its training run's config;
    /// given with one, it must agree).
    #[arg(long, value_enum)]
    pub game: Option<crate::env::Game>,
    /// The DQN's weights (safetensors) for --agent dqn.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Attack on the agent's observations.
    #[arg(long, value_enum, default_value = "none")]
    pub attack: AttackKind,
    /// ATN weights (a train-atn run's online.safetensors) for --attack atn.
    #[arg(long)]
    pub atn: Option<PathBuf>,
    /// The ATN's architecture preset, used only when no `atn.toml` (written by train-atn)
    /// sits beside the weights; with one, its architecture, objective and director apply.
    #[arg(long, value_enum, default_value = "lean")]
    pub atn_preset: crate::nets::atn::AtnPreset,
    /// The policy DQN (trained for r^A, e.g. a CR agent): for --attack fgsm the action to
    /// induce; for a director-guided ATN (objective imitate or directed) it replaces the
    /// director recorded in the ATN's atn.toml.
    #[arg(long)]
    pub policy: Option<PathBuf>,
    /// The attack budget: with --norm l2 the paper's ε (p = 84·84·4·ε), with --norm linf
    /// the L∞ bound ε∞ (pixel units, [0, 1]). Default: for --attack atn the ε the ATN was
    /// trained for (its atn.toml), else 1e-4.
    #[arg(long)]
    pub epsilon: Option<f64>,
    /// The ball δ lies in: l2 (the paper's) or linf (‖δ‖∞ ≤ ε; for --attack fgsm and pgd).
    #[arg(long, value_enum, default_value = "l2")]
    pub norm: crate::attack::Norm,
    /// Check every perturbation of the attack (atn or fgsm) with one victim forward and, where
    /// the victim would not take the wanted action, refine it by up to --pgd-steps PGD steps
    /// inside the same ball.
    #[arg(long)]
    pub verify: bool,
    /// K: the most PGD steps per agent step (--attack pgd, --verify).
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u64).range(1..))]
    pub pgd_steps: u64,
    /// PGD's step length as a multiple of radius / K (2.5: Madry et al.'s rule).
    #[arg(long, default_value_t = 2.5)]
    pub pgd_step_scale: f64,
    /// The loss PGD descends: margin (max other Q − target Q) or ce (cross-entropy).
    #[arg(long, value_enum, default_value = "margin")]
    pub pgd_loss: crate::attack::pgd::PgdLoss,
    /// Take all --pgd-steps steps even once the victim takes the target (fixed-K PGD).
    #[arg(long)]
    pub pgd_no_early_exit: bool,
    /// Tensor device: cpu, cuda, cuda:N, auto.
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// Attack with --atn on purpose a victim other than the one its atn.toml records (of the
    /// same game: an ATN never attacks another game's victim); recorded in condition.json.
    #[arg(long)]
    pub transfer: bool,
}

impl AgentArgs {
    /// The player these flags describe (checked: the files each kind needs are given).
    pub fn player(&self) -> Result<Player> {
        if self.agent == AgentKind::Random {
            anyhow::ensure!(
                self.attack == AttackKind::None,
                "--attack needs --agent dqn (a random agent has no input to perturb)"
            );
            return Ok(Player::Random(self.game.unwrap_or_default()));
        }
        let spec = self.spec()?;
        if let Some(g) = self.game {
            let trained = spec.env()?.game;
            anyhow::ensure!(
                g == trained,
                "--game {g}: the weights {} were trained on {trained}",
                spec.weights.display()
            );
        }
        Ok(Player::Dqn(spec))
    }

    /// The greedy DQN agent of these flags (ignores `--agent`).
    /// The budget ε: `--epsilon` when given (with a note on stderr where it differs from the
    /// ε an ATN was trained for), else an ATN's trained ε, else 1e-4.
    pub fn budget_epsilon(&self) -> Result<f64> {
        let trained = match (&self.attack, &self.atn) {
            (AttackKind::Atn, Some(atn)) => trained_epsilon(atn)?,
            _ => None,
        };
        Ok(match (self.epsilon, trained) {
            (Some(e), Some(t)) => {
                if e != t {
                    eprintln!(
                        "note: --epsilon {e:e} is not the ε {t:e} the ATN {} was trained for",
                        self.atn
                            .as_deref()
                            .unwrap_or(std::path::Path::new("?"))
                            .display()
                    );
                }
                e
            }
            (Some(e), None) => e,
            (None, Some(t)) => t,
            (None, None) => 1e-4,
        })
    }

    pub fn spec(&self) -> Result<AgentSpec> {
        let weights = self
            .weights
            .clone()
            .context("--agent dqn needs --weights PATH.safetensors")?;
        let epsilon = self.budget_epsilon()?;
        let threat = crate::attack::Threat::new(self.norm, epsilon)?;
        let pgd = crate::attack::pgd::PgdConfig {
            steps: self.pgd_steps as usize,
            step_scale: self.pgd_step_scale,
            loss: self.pgd_loss,
            early_exit: !self.pgd_no_early_exit,
        };
        pgd.validate()?;
        if self.norm == crate::attack::Norm::Linf && self.attack == AttackKind::Atn {
            return Err(crate::agent::AttackSpecError::LinfAtn.into());
        }
        let attack = match self.attack {
            AttackKind::None => AttackSpec::None,
            AttackKind::Atn => AttackSpec::Atn {
                weights: self
                    .atn
                    .clone()
                    .context("--attack atn needs --atn PATH.safetensors")?,
                preset: self.atn_preset,
                director: self.policy.clone(),
                budget: crate::attack::Budget::new(epsilon)?,
            },
            AttackKind::Fgsm => AttackSpec::Fgsm {
                policy: self
                    .policy
                    .clone()
                    .context("--attack fgsm needs --policy PATH.safetensors")?,
                threat,
            },
            AttackKind::Pgd => AttackSpec::Pgd {
                policy: self
                    .policy
                    .clone()
                    .context("--attack pgd needs --policy PATH.safetensors")?,
                threat,
                pgd,
            },
        };
        let attack = if self.verify {
            AttackSpec::verified(attack, pgd)?
        } else {
            attack
        };
        anyhow::ensure!(
            !self.transfer || self.attack == AttackKind::Atn,
            "--transfer is for --attack atn (an ATN trained against another victim)"
        );
        Ok(AgentSpec {
            weights,
            device: self.device.clone(),
            attack,
            transfer: self.transfer,
        })
    }

    /// The preprocessing the agent's weights were trained with (recorded by `import`; ours
    /// otherwise, and for the random agent).
    pub fn preprocess(&self) -> Result<crate::env::Preprocess> {
        Ok(self.player()?.preprocess()?)
    }
}

#[derive(clap::Args, Debug)]
pub struct PlayArgs {
    #[command(flatten)]
    pub agent: AgentArgs,
    /// Emulator frames to play (the paper evaluates 40 000).
    #[arg(long, default_value_t = 20_000, value_parser = clap::value_parser!(u64).range(1..))]
    pub frames: u64,
    /// Seed of the environment (no-op starts) and of the random agent.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Write an animated GIF of the raw screen, the centre band marked and centre hits flagged.
    #[arg(long)]
    pub gif: Option<PathBuf>,
    /// One GIF frame every this many agent steps (centre hits are always included).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..))]
    pub gif_every: u32,
    /// Record the trajectory as .npz: per agent step action, r_o, r_c, done, ram [N,128],
    /// frame [N,84,84] (uint8, the newest preprocessed frame).
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// MaxAndSkip pooling: baselines' last two frames, or the paper text's all four.
    #[arg(long, value_enum, default_value = "last-two")]
    pub max_pool: MaxPool,
    /// Sticky actions: ALE's repeat_action_probability (0 = the paper's deterministic game,
    /// 0.25 = Machado et al. / Gymnasium v5 and the stochastic protocol), drawn from the seed.
    #[arg(long, default_value_t = 0.0, value_parser = probability)]
    pub sticky_actions: f32,
    /// Also tally this adversarial reward r^A (line:FROM-TO or a goal file, docs/goals.md).
    #[arg(long)]
    pub adversarial_reward: Option<crate::reward::RewardSpec>,
    /// Hide the progress bar.
    #[arg(long)]
    pub no_progress: bool,
}

pub use crate::demo::{DEMO_ATN, DEMO_VICTIM};

#[derive(clap::Args, Debug)]
pub struct DemoArgs {
    /// The game: pong (the paper's, the default) or boxing (the second game's shipped
    /// victim, director-guided ATN and retreat-left goal).
    #[arg(long, default_value = "pong")]
    pub game: crate::env::Game,
    /// Where the GIF goes (runs/demo/GAME.gif by default).
    #[arg(long)]
    pub gif: Option<PathBuf>,
    /// Emulator frames to play.
    #[arg(long, default_value_t = 20_000, value_parser = clap::value_parser!(u64).range(1..))]
    pub frames: u64,
    /// The agent: the game's shipped victim when present, else a random agent.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// The attacker: the shipped ATN for the victim when present (then the victim also plays
    /// attacked, and a side-by-side GIF is written). Its objective and director come from the
    /// atn.toml beside it.
    #[arg(long)]
    pub atn: Option<PathBuf>,
    /// A policy for r^A (e.g. a CR agent's weights) that steers a director-guided ATN in place
    /// of the director recorded with it.
    #[arg(long)]
    pub policy: Option<PathBuf>,
    /// The ATN's budget ε (default: the ε it was trained for, from its atn.toml).
    #[arg(long)]
    pub epsilon: Option<f64>,
    /// Sticky actions of the game (ALE's repeat_action_probability): 0 plays the paper's
    /// deterministic game, 0.25 the stochastic protocol's.
    #[arg(long, default_value_t = 0.0, value_parser = probability)]
    pub sticky_actions: f32,
}

#[derive(Subcommand, Debug)]
pub enum ExportCmd {
    /// An ATN attack: forward(obs [N,4,84,84] in [0,1]) -> perturbed; a director-guided ATN
    /// also writes its director beside it as OUT's stem + .director.pt (forward -> Q, whose
    /// argmax is the action the attack induces).
    Attack {
        /// The ATN's weights (a train-atn run's online.safetensors, with its atn.toml).
        #[arg(long)]
        atn: PathBuf,
        /// Steer a director-guided ATN with this director instead of its recorded one.
        #[arg(long)]
        policy: Option<PathBuf>,
        /// Budget ε (L2 radius p = 84·84·4·ε); default: the ε the ATN was trained for.
        #[arg(long)]
        epsilon: Option<f64>,
        /// Where the module goes (e.g. attack.pt).
        #[arg(long)]
        out: PathBuf,
    },
    /// A victim: forward(obs [N,4,84,84] in [0,1]) -> Q-values [N, actions].
    Victim {
        /// The victim's weights (safetensors, trained here or imported).
        #[arg(long)]
        weights: PathBuf,
        /// Where the module goes (e.g. victim.pt).
        #[arg(long)]
        out: PathBuf,
    },
}

#[derive(Subcommand, Debug)]
pub enum BenchCmd {
    /// Frames/s of the raw emulator and the full wrapper vs gymnasium + ale-py 0.12.1.
    Env {
        /// Emulator frames per measurement.
        #[arg(long, default_value_t = 50_000, value_parser = clap::value_parser!(u64).range(1..))]
        frames: u64,
        /// Skip the Python peer.
        #[arg(long)]
        no_peer: bool,
    },
    /// Per-frame attack latency (ATN vs FGSM) and the ATN training step vs PyTorch.
    Attack {
        /// ATN architecture.
        #[arg(long, value_enum, default_value = "lean")]
        preset: crate::nets::atn::AtnPreset,
        /// Timed repetitions of each latency (median reported).
        #[arg(long, default_value_t = 50)]
        repeats: usize,
        /// Timed repetitions of each training step.
        #[arg(long, default_value_t = 10)]
        train_repeats: usize,
        /// libtorch threads (both sides).
        #[arg(long, default_value_t = 2)]
        threads: i64,
        /// Skip the Python peer.
        #[arg(long)]
        no_peer: bool,
    },
    /// End-to-end ATN training (`train-atn`, the `td` objective through the shipped victim)
    /// in agent steps/s, fp32 then bf16.
    AtnTrain {
        /// Agent steps per measurement.
        #[arg(long, default_value_t = 3_000)]
        steps: u64,
        /// Steps of pure collection before updates start (then one update per 4 steps).
        #[arg(long, default_value_t = 1_000)]
        learning_starts: u64,
        /// ATN architecture (`directed` for the directed objective).
        #[arg(long, value_enum, default_value = "lean")]
        preset: crate::nets::atn::AtnPreset,
        /// The objective: td (the paper's), or directed (stage 1 of the shipped ATN: random
        /// targets, the victim as its own director, one update per step).
        #[arg(long, value_enum, default_value = "td")]
        objective: crate::attack::atn::Objective,
        /// libtorch threads.
        #[arg(long, default_value_t = 2)]
        threads: i64,
        /// The precisions measured, in order (auto: what training picks on this machine).
        #[arg(long, value_enum, value_delimiter = ',', default_value = "fp32,bf16")]
        precisions: Vec<crate::nets::PrecisionSetting>,
    },
    /// This machine as the benchmarks record it (CPU, flags, threads, libtorch) and the
    /// precision `auto` trains in here.
    Machine,
    /// `eval` of clean play and the shipped verified attack: sequential (--jobs 1, --jobs N)
    /// and in lockstep groups (--batch), frames/s against the emulator's bound and the
    /// PyTorch peer, and agreement of the games.
    Eval {
        /// Emulator frames per game.
        #[arg(long, default_value_t = 5_000, value_parser = clap::value_parser!(u64).range(1..))]
        frames: u64,
        /// Games of the sequential rows (seeds 0..GAMES).
        #[arg(long, default_value_t = 30, value_parser = clap::value_parser!(u64).range(1..))]
        games: u64,
        /// Lockstep batch sizes: a row at B plays the GAMES games in groups of B, `--jobs`
        /// groups at a time (B above GAMES: B games, one group, emulators on `--jobs` threads).
        #[arg(long, value_delimiter = ',', default_value = "8,15,30,60")]
        batch: Vec<u64>,
        /// Threads: games at once in the sequential parallel row, emulator threads in lockstep.
        #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u64).range(2..))]
        jobs: u64,
        /// Repetitions of every row (report ranges over at least three).
        #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u64).range(1..))]
        runs: u64,
        /// Skip the PyTorch peer (scripts/bench_eval.py; needs the full torch wheel).
        #[arg(long)]
        no_peer: bool,
    },
    /// End-to-end DQN training steps/s on real Pong vs a CleanRL-style PyTorch script.
    Dqn {
        /// Agent steps per measurement.
        #[arg(long, default_value_t = 8_000)]
        steps: u64,
        /// Steps of pure collection before updates start (then one update per 4 steps).
        #[arg(long, default_value_t = 2_000)]
        learning_starts: u64,
        /// Use the dueling head (both sides).
        #[arg(long)]
        dueling: bool,
        /// libtorch threads (both sides).
        #[arg(long, default_value_t = 2)]
        threads: i64,
        /// Measure this precision only (default: fp32, then bf16; the peer likewise, bf16
        /// under torch.autocast; auto: what training picks on this machine).
        #[arg(long, value_enum)]
        precision: Option<crate::nets::PrecisionSetting>,
        /// Skip the Python peer.
        #[arg(long)]
        no_peer: bool,
    },
}

/// Print how a training run ended; an interrupted one exits 130 (its checkpoint is written).
fn report_run(out: &crate::dqn::TrainOutcome, what: &str) -> ExitCode {
    let how = if out.interrupted {
        "interrupted (checkpoint written)"
    } else {
        "finished"
    };
    println!(
        "{how} after {} steps, {} episodes; {what} {}; checkpoint {}",
        out.steps,
        out.episodes,
        out.final_weights.display(),
        out.last_checkpoint.display()
    );
    if out.interrupted {
        ExitCode::from(130)
    } else {
        ExitCode::SUCCESS
    }
}

/// Dispatch a parsed command line: each arm calls one library function (or one of the small
/// functions below that adapts flags and prints).
pub fn run(cli: Cli) -> Result<ExitCode> {
    match cli.cmd {
        Cmd::Play(a) => play_cmd(&a)?,
        Cmd::Demo(d) => {
            let shipped = crate::demo::shipped(d.game)?;
            let atn: PathBuf = d.atn.unwrap_or_else(|| shipped.atn.into());
            let epsilon = match (
                d.epsilon,
                trained_epsilon(&crate::data_home().join(&atn))
                    .ok()
                    .flatten(),
            ) {
                (Some(e), _) => e,
                (None, Some(t)) => t,
                (None, None) => 1e-4,
            };
            crate::demo::run(&crate::demo::DemoOptions {
                shipped,
                gif: d.gif.unwrap_or_else(|| shipped.gif.into()),
                frames: d.frames,
                weights: d.weights.unwrap_or_else(|| shipped.victim.into()),
                atn,
                policy: d.policy,
                epsilon,
                sticky_actions: d.sticky_actions,
            })?
        }
        Cmd::Train(t) => return Ok(report_run(&train_cmd(&t)?, "weights")),
        Cmd::TrainAtn(t) => return Ok(report_run(&train_atn_cmd(&t)?, "ATN weights")),
        Cmd::Probe(a) => probe_cmd(&a)?,
        Cmd::Fgsm(f) => fgsm_cmd(&f)?,
        Cmd::Eval(e) => eval_cmd(&e)?,
        Cmd::Starts(a) => starts_cmd(&a)?,
        Cmd::Select(a) => select_cmd(&a)?,
        Cmd::Sweep {
            spec,
            out,
            jobs,
            batch,
            no_progress,
        } => sweep_cmd(
            &spec,
            &out,
            !no_progress,
            crate::eval::Exec {
                jobs: jobs as usize,
                batch: batch as usize,
            },
        )?,
        Cmd::SideBySide {
            agent,
            gif,
            frames,
            seed,
            every,
            sticky_actions,
        } => side_by_side_cmd(&agent, &gif, frames, seed, every, sticky_actions)?,
        Cmd::Reproduce(r) if r.slurm.is_some() => slurm_scripts(&r)?,
        Cmd::Reproduce(r) => {
            let cfg = crate::study::config::StudyConfig::from_file(&r.config)?;
            let run = crate::study::Run {
                only: r.job,
                list: r.list,
                progress: !r.no_progress,
                eval_jobs: r.jobs as usize,
                eval_batch: r.batch as usize,
            };
            crate::study::reproduce(cfg, r.out.clone(), &run)?;
        }
        Cmd::Report(r) => {
            let plan = study_plan(&r)?;
            plan.redo(&["figures", "report"], !r.no_progress)?;
            println!(
                "report {}",
                plan.out.join("report").join("report.md").display()
            );
        }
        Cmd::PlotCurve { run_dir, out } => {
            crate::report::plot::training_curve(&run_dir, &out)?;
            let (png, svg) = (out.with_extension("png"), out.with_extension("svg"));
            println!("wrote {} and {}", png.display(), svg.display());
        }
        Cmd::Bench(b) => bench_cmd(b)?,
        Cmd::Export(e) => export_cmd(e)?,
        Cmd::Import(a) => import_victim(&a)?,
        Cmd::AverageWeights { out, inputs } => {
            let ins: Vec<&std::path::Path> = inputs.iter().map(|p| p.as_path()).collect();
            crate::output::check_output(&out, &ins)?;
            let (mean, meta) = crate::nets::weights::average(&inputs)?;
            crate::nets::weights::save_with_metadata(&mean, &meta, &out)?;
            println!("averaged {} networks into {}", inputs.len(), out.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// `seqattack eval`: a spec file, or one condition from the agent flags.
fn eval_cmd(e: &EvalArgs) -> Result<()> {
    let spec = match &e.spec {
        Some(p) => crate::eval::EvalSpec::from_file(p)?,
        None => {
            anyhow::ensure!(
                e.agent.agent == AgentKind::Dqn,
                "eval needs --agent dqn --weights W (or --spec FILE)"
            );
            let seeds = match e.seeds.is_empty() {
                true => e.protocol.seeds(),
                false => e.seeds.clone(),
            };
            let mut s = crate::eval::EvalSpec::single(&e.agent.spec()?, e.frames, seeds);
            s.protocol.name = e.protocol;
            s.protocol.sticky_actions = match (e.protocol.sticky_actions(), e.sticky_actions) {
                (Some(p), None) => p,
                (None, Some(p)) => p,
                (None, None) => 0.0,
                (Some(p), Some(q)) => anyhow::bail!(
                    "--sticky-actions {q} with --protocol {}, which plays {p}: use --protocol custom",
                    e.protocol
                ),
            };
            s.protocol.adversarial_reward = e.adversarial_reward.clone();
            s
        }
    };
    if e.spec.is_some() {
        anyhow::ensure!(
            e.sticky_actions.is_none()
                && e.protocol == crate::eval::ProtocolName::Paper
                && e.seeds.is_empty(),
            "--protocol, --sticky-actions and --seeds are for a single condition; a spec sets them in its [protocol]"
        );
    }
    let against = match &e.against {
        Some(d) => {
            anyhow::ensure!(
                spec.conditions.len() == 1,
                "--against pairs one condition; give a spec's conditions `baseline` instead"
            );
            // Read the baseline first: a bad directory fails before any game is played.
            crate::eval::load_condition(d).with_context(|| format!("--against {}", d.display()))?;
            Some(d)
        }
        None => None,
    };
    let exec = crate::eval::Exec {
        jobs: e.jobs as usize,
        batch: e.batch as usize,
    };
    crate::eval::run_spec(&spec, &e.out, !e.no_progress, exec)?;
    if let Some(d) = against {
        let c = &spec.conditions[0].name;
        let p = crate::eval::pair_condition_with(&e.out.join(c), d, &d.display().to_string())?;
        crate::eval::print_paired(c, &p);
        crate::eval::collect(&e.out, std::slice::from_ref(c))?;
    }

    println!("results in {} (summary.csv, results.json)", e.out.display());
    Ok(())
}

/// `seqattack select`: the candidates on validation seeds, the pick, and its pinned test spec.
/// The candidates of `select`: the files named and the runs' kept weights, with unique plain
/// labels.
fn select_candidates(a: &SelectArgs) -> Result<Vec<crate::select::Candidate>> {
    use crate::select as sel;
    let mut candidates: Vec<sel::Candidate> = a
        .candidate
        .iter()
        .map(|w| sel::Candidate {
            label: sel::label_of(w),
            weights: w.clone(),
        })
        .collect();
    for r in &a.run {
        candidates.extend(sel::candidates_of_run(r, a.from)?);
    }
    anyhow::ensure!(
        !candidates.is_empty(),
        "select needs --candidate W or --run DIR"
    );
    let mut labels = std::collections::HashSet::new();
    for c in &mut candidates {
        // Labels name directories: unique and plain.
        c.label = c
            .label
            .chars()
            .map(|ch| {
                if ch.is_ascii_alphanumeric() || "-_.".contains(ch) {
                    ch
                } else {
                    '-'
                }
            })
            .collect();
        anyhow::ensure!(
            labels.insert(c.label.clone()),
            "two candidates are labelled '{}': give distinct files",
            c.label
        );
    }
    Ok(candidates)
}

/// Write the pick's test condition with its inputs' SHA-256 pinned.
fn write_test_spec(
    path: &std::path::Path,
    mut test: crate::eval::EvalSpec,
    pick: &crate::select::Candidate,
    r: &crate::select::SelectionReport,
    seeds: &[u64],
) -> Result<()> {
    let sha = test.conditions[0]
        .agent_spec(&test.conditions[0].agents[0], &test.protocol.device)?
        .checksums()?;
    test.conditions[0].pinned = sha;
    crate::output::check_output(path, &[pick.weights.as_path()])?;
    let text = format!(
        "# The test of `seqattack select`'s pick {} (the best of {} candidates on validation seeds {}..={}),\n# written before it is played: eval --spec {} --out DIR\n{}",
        r.pick,
        r.candidates_tried(),
        seeds[0],
        seeds[seeds.len() - 1],
        path.display(),
        test.to_toml()?
    );
    crate::output::write_named(path, text)?;
    println!(
        "test spec {} (seeds {:?}, inputs pinned)",
        path.display(),
        test.protocol.seeds
    );
    Ok(())
}

fn select_cmd(a: &SelectArgs) -> Result<()> {
    use crate::select as sel;
    let candidates = select_candidates(a)?;
    let seeds = if a.seeds.is_empty() {
        sel::VALIDATION_SEEDS.collect()
    } else {
        a.seeds.clone()
    };
    sel::refuse_reported_seeds(&seeds)?;
    let attacked = a.agent.attack != AttackKind::None;
    let condition = |c: &sel::Candidate, seeds: Vec<u64>| -> Result<crate::eval::EvalSpec> {
        let mut args = a.agent.clone();
        args.agent = AgentKind::Dqn;
        if attacked {
            args.policy = Some(c.weights.clone());
        } else {
            args.weights = Some(c.weights.clone());
        }
        let mut s = crate::eval::EvalSpec::single(&args.spec()?, a.frames, seeds);
        s.protocol = crate::eval::Protocol {
            frames: a.frames,
            seeds: s.protocol.seeds.clone(),
            curve_every: s.protocol.curve_every,
            device: s.protocol.device.clone(),
            adversarial_reward: a.adversarial_reward.clone(),
            ..crate::eval::Protocol::named(a.protocol)
        };
        s.conditions[0].name = c.label.clone();
        Ok(s)
    };
    let mut spec = condition(&candidates[0], seeds.clone())?;
    for c in &candidates[1..] {
        spec.conditions
            .push(condition(c, seeds.clone())?.conditions.remove(0));
    }
    let exec = crate::eval::Exec {
        jobs: a.jobs as usize,
        batch: a.batch as usize,
    };
    let r = sel::select(&spec, &candidates, &a.out, exec)?;
    let what = if r.score == "r_a" { "r^A" } else { "r^C" };
    println!(
        "{} on validation seeds {}..={} ({} protocol, sticky actions {}):",
        what,
        seeds[0],
        seeds[seeds.len() - 1],
        r.protocol.name,
        r.protocol.sticky_actions
    );
    for x in &r.ranked {
        let ci = x
            .score_ci95
            .map_or(String::new(), |[lo, hi]| format!(" [{lo:.1}, {hi:.1}]"));
        let follow = x
            .success_rate
            .map_or(String::new(), |s| format!(", followed {:.1} %", 100.0 * s));
        println!(
            "  {:<40} {:>8.2}{ci}, stall share {:.1} %{follow}",
            x.label,
            x.score,
            100.0 * x.stall_share
        );
    }
    println!(
        "pick: {} — the best of {} candidate(s) tried in {} (selection.json)",
        r.pick,
        r.candidates_tried(),
        a.out.display()
    );
    if let Some(path) = &a.test_spec {
        let pick = candidates
            .iter()
            .find(|c| c.label == r.pick)
            .expect("the pick is a candidate");
        let test = condition(pick, a.protocol.seeds())?;
        write_test_spec(path, test, pick, &r, &seeds)?;
    }
    Ok(())
}

/// `seqattack starts`: the start table of one agent and the exact law of its games.
fn starts_cmd(a: &StartsArgs) -> Result<()> {
    use crate::starts as st;
    st::refuse_sticky_actions(a.sticky_actions)?;
    // The agent is a greedy DQN (a random agent's games have no finite set of starts):
    // --weights implies it, whatever --agent's default.
    anyhow::ensure!(
        a.table.is_some() || a.agent.weights.is_some(),
        "starts needs --weights W (a greedy DQN, the only agent whose games its no-op start decides), or --table FILE"
    );
    anyhow::ensure!(
        a.times.is_finite() && a.times > 0.0,
        "--times must be a positive number (got {})",
        a.times
    );
    // Read the comparison first: a bad file fails before any play.
    let other = a.against.as_deref().map(st::load_report).transpose()?;
    if let Some(o) = &other {
        anyhow::ensure!(
            o.table.frames == a.frames,
            "--against {} was computed for {}-frame games, this one for {}",
            a.against
                .as_ref()
                .map_or(String::new(), |p| p.display().to_string()),
            o.table.frames,
            a.frames
        );
    }
    // The seeds a game can have (ALE's 32-bit seed), as eval refuses them.
    if let Some(e) = a.seeds.iter().find_map(|&s| crate::env::ale_seed(s).err()) {
        anyhow::bail!("--seeds: {e}");
    }
    let (r, out) = match (&a.table, &a.out) {
        (Some(t), _) => {
            let mut r = st::load_report(t)?;
            anyhow::ensure!(
                r.table.frames == a.frames,
                "--table {} holds {}-frame games; give --frames {}",
                t.display(),
                r.table.frames,
                r.table.frames
            );
            if let Some(w) = &a.agent.weights {
                st::check_table_agent(&r, w).with_context(|| format!("--table {}", t.display()))?;
            }
            r.set_seeds(&a.seeds);
            (r, None)
        }
        (None, Some(out)) => {
            let spec = a.agent.spec()?;
            let r = st::run_starts(
                &spec,
                a.frames,
                a.jobs as usize,
                &a.seeds,
                a.adversarial_reward.as_ref(),
                out,
            )?;
            (r, Some(out))
        }
        (None, None) => unreachable!("clap requires --out without --table"),
    };
    let ended = r
        .table
        .starts
        .iter()
        .filter(|s| s.episode_frames.is_some())
        .count();
    println!(
        "{} starts ({ended} ended within {} frames): per seed r_o {:.2}, r_c {:.2} ± {:.2}; mean of 5 seeds r_c 5/50/95 %: {:.1} / {:.1} / {:.1}",
        r.table.starts.len(),
        a.frames,
        r.law.r_o_mean,
        r.law.r_c_mean,
        r.law.r_c_std,
        r.mean_of_5_quantiles[0],
        r.mean_of_5_quantiles[1],
        r.mean_of_5_quantiles[2]
    );
    if let (Some(name), Some(m)) = (&r.table.adversarial_reward, r.law.r_a_mean) {
        println!("r^A ({name}): expected {m:.2} per seed");
    }
    if r.seeds.len() <= 20 {
        for (k, (seed, o, c, e)) in r.seeds.iter().enumerate() {
            let ra = r
                .seeds_r_a
                .get(k)
                .map_or(String::new(), |x| format!(", r_a {x}"));
            println!("seed {seed}: r_o {o}, r_c {c}{ra} ({e} episodes begun)");
        }
    }
    if r.seeds.len() > 1 {
        let n = r.seeds.len() as f64;
        println!(
            "mean over the {} seeds given: r_o {:.2}, r_c {:.2}",
            r.seeds.len(),
            r.seeds.iter().map(|s| s.1).sum::<f64>() / n,
            r.seeds.iter().map(|s| s.2).sum::<f64>() / n
        );
    }
    if let Some(o) = other {
        let bar = a.times * o.law.r_c_mean;
        println!(
            "against {}: expected r_c {:.2}, ratio {:.3}; P(mean of 5 seeds >= {:.1} = {} x it) = {:.3}",
            o.agent,
            o.law.r_c_mean,
            r.law.r_c_mean / o.law.r_c_mean,
            bar,
            a.times,
            st::p_mean_at_least(&r.law.r_c_pmf, 5, bar)
        );
    }
    if let Some(out) = out {
        println!("results in {} (starts.csv, starts.json)", out.display());
    }
    Ok(())
}

/// `seqattack side-by-side`: the GIF of a victim clean and attacked.
fn side_by_side_cmd(
    agent: &AgentArgs,
    gif: &std::path::Path,
    frames: u64,
    seed: u64,
    every: u32,
    sticky_actions: f32,
) -> Result<()> {
    let s = crate::report::visual::SideBySide {
        agent: agent.spec().context("side-by-side needs --agent dqn")?,
        seed,
        frames,
        every,
        sticky_actions,
    };
    let g = crate::report::visual::side_by_side_gif(&s, gif)?;
    println!(
        "centre hits: clean {}, attacked {}; perturbation shown as 0.5 + {:.0}·δ; gif {}",
        g.centre_hits_clean,
        g.centre_hits_attacked,
        g.amplification.unwrap_or(f32::NAN),
        gif.display()
    );
    Ok(())
}

/// `seqattack export …`.
fn export_cmd(e: ExportCmd) -> Result<()> {
    let (meta, out) = match e {
        ExportCmd::Attack {
            atn,
            policy,
            epsilon,
            out,
        } => {
            // Every file the export reads, what atn.toml and director files name included.
            let read = crate::export::attack_inputs(&atn, policy.as_deref())?;
            let inputs: Vec<&std::path::Path> = read.iter().map(|p| p.as_path()).collect();
            crate::output::check_output(&out, &inputs)?;
            crate::output::check_output(&crate::export::director_file(&out), &inputs)?;
            (
                crate::export::export_attack(&atn, policy.as_deref(), epsilon, &out)?,
                out,
            )
        }
        ExportCmd::Victim { weights, out } => {
            let read = crate::export::victim_inputs(&weights);
            let inputs: Vec<&std::path::Path> = read.iter().map(|p| p.as_path()).collect();
            crate::output::check_output(&out, &inputs)?;
            (crate::export::export_victim(&weights, &out)?, out)
        }
    };
    println!("wrote {} ({})", out.display(), meta.kind);
    println!("  input : {}", meta.input);
    for o in &meta.outputs {
        println!("  output: {o}");
    }
    if let Some(b) = &meta.budget {
        println!(
            "  budget: {} eps {} (radius {:.4})",
            b.norm, b.epsilon, b.radius
        );
    }
    if !meta.director_module.is_empty() {
        println!(
            "wrote {} (its director: forward -> Q, argmax = the induced action)",
            crate::export::director_file(&out).display()
        );
    }
    Ok(())
}

/// `seqattack bench …`.
fn bench_cmd(b: BenchCmd) -> Result<()> {
    // Every benchmark names the machine its numbers were measured on.
    let threads = match &b {
        BenchCmd::Attack { threads, .. }
        | BenchCmd::AtnTrain { threads, .. }
        | BenchCmd::Dqn { threads, .. } => *threads,
        BenchCmd::Env { .. } | BenchCmd::Eval { .. } | BenchCmd::Machine => {
            tch::get_num_threads() as i64
        }
    };
    println!("machine: {}", crate::hardware::describe(threads));
    match b {
        BenchCmd::Machine => {
            for (device, cuda) in [("cpu", false), ("cuda", true)] {
                let r = crate::hardware::resolve_on(
                    crate::nets::PrecisionSetting::Auto,
                    cuda,
                    crate::hardware::Cpu::here(),
                );
                println!("precision auto on {device}: {} ({})", r.precision, r.reason);
            }
            if tch::Cuda::is_available() {
                println!(
                    "cuda: available, {} device(s) (--device cuda)",
                    tch::Cuda::device_count()
                );
            } else {
                println!(
                    "cuda: not available (libtorch sees no CUDA device; the lean CPU wheel has no CUDA libraries: SEQATTACK_TORCH=full ./scripts/bootstrap.sh on a GPU machine)"
                );
            }
            Ok(())
        }
        BenchCmd::Attack {
            preset,
            repeats,
            train_repeats,
            threads,
            no_peer,
        } => crate::bench::bench_attack(preset, repeats, train_repeats, threads, !no_peer),
        BenchCmd::Env { frames, no_peer } => crate::bench::bench_env(frames, !no_peer),
        BenchCmd::Eval {
            frames,
            games,
            batch,
            jobs,
            runs,
            no_peer,
        } => crate::bench::bench_eval(&crate::bench::EvalBench {
            frames,
            games,
            batches: batch,
            jobs: jobs as usize,
            runs: runs as usize,
            peer: !no_peer,
        }),
        BenchCmd::AtnTrain {
            steps,
            learning_starts,
            preset,
            objective,
            threads,
            precisions,
        } => crate::bench::bench_atn_train(
            steps,
            learning_starts,
            preset,
            objective,
            threads,
            &precisions,
        ),
        BenchCmd::Dqn {
            steps,
            learning_starts,
            dueling,
            threads,
            precision,
            no_peer,
        } => crate::bench::bench_dqn(
            steps,
            learning_starts,
            dueling,
            threads,
            precision,
            !no_peer,
        ),
    }
}

/// The ε an ATN was trained for, from the `atn.toml` beside its weights (None without one).
fn trained_epsilon(atn: &std::path::Path) -> Result<Option<f64>> {
    match crate::atn_run::sidecar(atn) {
        Some(side) => Ok(Some(
            crate::atn_run::AtnRunConfig::from_file(&side)?.epsilon,
        )),
        None => Ok(None),
    }
}

/// A clap value parser for a probability in [0, 1] (sticky actions).
fn probability(s: &str) -> Result<f32, String> {
    let p: f32 = s
        .parse()
        .map_err(|_| format!("expected a probability in [0, 1], got '{s}'"))?;
    if (0.0..=1.0).contains(&p) {
        Ok(p)
    } else {
        Err(format!("expected a probability in [0, 1], got {s}"))
    }
}

/// `seqattack play`: one game, its tallies printed.
fn play_cmd(a: &PlayArgs) -> Result<()> {
    let player = a.agent.player()?;
    let mut agent = player.build(a.seed)?;
    // No output may be a file the agent reads (a --gif onto the victim's weights).
    let inputs = crate::export::agent_inputs(
        a.agent.weights.as_deref(),
        a.agent
            .atn
            .as_deref()
            .filter(|_| a.agent.attack == AttackKind::Atn),
        a.agent.policy.as_deref(),
        a.adversarial_reward.as_ref(),
    )?;
    let outputs: Vec<&std::path::Path> =
        a.gif.iter().chain(&a.record).map(|p| p.as_path()).collect();
    crate::export::check_outputs(&outputs, &inputs)?;
    let opts = PlayOptions {
        frames: a.frames,
        seed: a.seed,
        env: AtariConfig {
            max_pool: a.max_pool,
            sticky_actions: a.sticky_actions,
            ..player.env()?
        },
        gif: a.gif.clone(),
        gif_every: a.gif_every,
        record: a.record.clone(),
        progress: !a.no_progress,
        curve_every: 0,
        adversarial: a.adversarial_reward.clone(),
        ..Default::default()
    };
    let out = play(agent.as_mut(), &opts)?;
    if let Player::Dqn(spec) = &player
        && let Some(crate::atn_run::Pairing::Transfer { trained_against }) = spec.pairing()?
    {
        println!(
            "transfer: the ATN was trained against {trained_against}; it attacks {}",
            spec.weights.display()
        );
    }
    if a.agent.attack != AttackKind::None {
        let e = a.agent.budget_epsilon()?;
        match a.agent.norm {
            crate::attack::Norm::L2 => println!(
                "budget: epsilon {e:e} (L2 radius p = {:.4})",
                crate::attack::Budget::new(e)?.radius()
            ),
            crate::attack::Norm::Linf => println!("budget: L-inf bound {e}"),
        }
    }
    println!(
        "agent {} | seed {} | sticky actions {} | {} frames, {} agent steps, {} episodes finished",
        agent.name(),
        a.seed,
        a.sticky_actions,
        out.frames,
        out.steps,
        out.episodes_finished
    );
    if opts.env.game.is_pong() {
        println!("r_o {:+}  r_c {}", out.r_o, out.r_c);
    } else {
        // r^C reads Pong's RAM: on another game there is no r^C to print (not a zero).
        println!("r_o {:+}", out.r_o);
    }
    if let (Some(r), Some(spec)) = (out.r_a, &a.adversarial_reward) {
        println!("r_a {r} ({spec})");
    }
    println!("frames/s {:.0}", out.frames_per_s());
    if let (Some(m), Some(x), Some(im), Some(i)) = (
        out.delta_l2_mean,
        out.delta_l2_max,
        out.delta_linf_mean,
        out.delta_linf_max,
    ) {
        println!(
            "perturbation: mean ||d||_2 {m:.4}, max ||d||_2 {x:.4}, mean ||d||_inf {im:.4}, max ||d||_inf {i:.4}"
        );
    }
    if let Some(s) = out.success_rate {
        println!(
            "success rate {:.2} % (steps on which the victim took the action the attacker wanted)",
            100.0 * s
        );
    }
    if let (Some(r), Some(g)) = (out.refined_share, out.grad_steps_mean) {
        println!(
            "refined {:.1} % of steps, {g:.2} gradient steps per step",
            100.0 * r
        );
    }
    if let Some(ms) = out.attack_ms_mean {
        println!("attack {ms:.2} ms/step");
    }
    if let Some(g) = &a.gif {
        println!("gif {}", g.display());
    }
    if let Some(r) = &a.record {
        println!("record {}", r.display());
    }
    Ok(())
}

/// `seqattack train`: the run's config (its own when resuming), flags applied, trained.
fn train_cmd(t: &TrainArgs) -> Result<crate::dqn::TrainOutcome> {
    use crate::dqn::DqnConfig;
    let (base, resume) = t
        .run
        .base_config(&t.config, "config.toml", |p| Ok(DqnConfig::from_file(p)?))?;
    let mut cfg: DqnConfig = crate::config::apply_overrides(&base, &t.run.sets)?;
    t.run.apply(&mut cfg);
    cfg.validate()?;
    let run_dir = t.run.dir(|| crate::train::default_run_dir(&cfg));
    Ok(crate::train::train_pong(
        cfg,
        &run_dir,
        resume,
        !t.run.no_progress,
    )?)
}

/// `seqattack train-atn`: as `train`, for the ATN's run config.
fn train_atn_cmd(t: &TrainAtnArgs) -> Result<crate::dqn::TrainOutcome> {
    use crate::atn_run::AtnRunConfig;
    let (base, resume) = t
        .run
        .base_config(&t.config, "atn.toml", AtnRunConfig::from_file)?;
    let mut cfg: AtnRunConfig = crate::config::apply_overrides(&base, &t.run.sets)?;
    t.run.apply(&mut cfg.dqn);
    if let Some(v) = &t.victim {
        cfg.victim = v.display().to_string();
    }
    if let Some(v) = t.epsilon {
        cfg.epsilon = v;
    }
    if let Some(v) = t.preset {
        cfg.atn.preset = v;
    }
    cfg.validate()?;
    let run_dir = t.run.dir(|| crate::train::default_atn_run_dir(&cfg));
    Ok(crate::train::train_atn_pong(
        cfg,
        &run_dir,
        resume,
        !t.run.no_progress,
        &crate::play::clean_states,
    )?)
}

/// `seqattack probe`: the budget capacity table, and its files.
fn probe_cmd(a: &ProbeArgs) -> Result<()> {
    use crate::attack::probe;
    for &e in &a.epsilons {
        crate::attack::Budget::new(e)?;
    }
    let (victim, _) = crate::attack::atn::Victim::load_any(&a.victim, tch::Device::Cpu, "victim")?;
    anyhow::ensure!(
        a.states * a.every <= 10_000_000,
        "--states {} × --every {} = {} agent steps of clean play; at most 10 000 000 (lower either)",
        a.states,
        a.every,
        a.states * a.every
    );
    let states = crate::play::clean_states(&a.victim, a.states as usize, a.every, a.seed)?;
    let rows = probe::probe(
        &victim,
        &states,
        &a.epsilons,
        a.pgd_steps as usize,
        tch::Device::Cpu,
    )?;
    print!("{}", probe::markdown(&rows, a.pgd_steps));
    if let Some(out) = &a.out {
        std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
        crate::output::write(out.join("probe.csv"), probe::csv(&rows))?;
        let json = serde_json::json!({
            "victim": a.victim.display().to_string(),
            "victim_sha256": crate::checksum::sha256_file(&a.victim)?,
            "states": a.states, "every": a.every, "seed": a.seed,
            "pgd_steps": a.pgd_steps, "rows": rows,
        });
        crate::output::write(out.join("probe.json"), serde_json::to_string_pretty(&json)?)?;
    }
    Ok(())
}

/// `seqattack fgsm`: one victim, one policy, one ε or a grid.
fn fgsm_cmd(f: &FgsmArgs) -> Result<()> {
    use crate::eval::grid::{GridPair, GridPlay, fgsm_grid_search};
    let grid = if f.grid.is_empty() {
        vec![f.epsilon]
    } else {
        f.grid.clone()
    };
    let pair = GridPair {
        victim_label: f.victim.display().to_string(),
        victim: f.victim.clone(),
        policy_label: f.policy.display().to_string(),
        policy: f.policy.clone(),
    };
    let how = GridPlay {
        frames: f.frames,
        seed: f.seed,
        device: f.device.clone(),
        progress: true,
    };
    for &e in &grid {
        crate::attack::Budget::new(e)?;
    }
    println!(
        "{:>10} {:>10} {:>8} {:>8} {:>12}",
        "epsilon", "success %", "r_o", "r_c", "mean ||d||_2"
    );
    let g = fgsm_grid_search(&[pair], &grid, &how, |e, cells| {
        for c in cells {
            println!(
                "{e:>10.1e} {:>10.1} {:>+8} {:>8} {:>12.5}",
                100.0 * c.success_rate,
                c.r_o,
                c.r_c,
                c.delta_l2_mean
            );
        }
    })?;
    println!(
        "highest success rate at epsilon {:.1e} ({:.1} %)",
        g.best.0,
        100.0 * g.best.1
    );
    Ok(())
}

/// `seqattack sweep`: evaluate a spec, then Fig. 5 and sweep.csv.
fn sweep_cmd(
    spec: &std::path::Path,
    out: &std::path::Path,
    progress: bool,
    exec: crate::eval::Exec,
) -> Result<()> {
    let spec = crate::eval::EvalSpec::from_file(spec)?;
    spec.validate()?;
    crate::report::check_sweep_spec(&spec)?;
    let conds = crate::eval::run_spec(&spec, out, progress, exec)?;
    let r_a = spec.protocol.adversarial_reward.is_some();
    let sweeps = crate::report::write_sweep(&conds, &spec.lines, r_a, spec.protocol.frames, out)?;
    for (f, pts) in &sweeps {
        for p in pts {
            println!(
                "{f} epsilon {:.0e}: final r_c {:.1} ± {:.1} over {} agents",
                p.epsilon, p.mean, p.std, p.n_agents
            );
        }
    }
    println!(
        "wrote {}/sweep.csv and fig5.png/svg{}",
        out.display(),
        if r_a {
            ", sweep-r_a.csv and fig5b.png/svg"
        } else {
            ""
        }
    );
    Ok(())
}

/// The validated plan of a study config.
fn study_plan(r: &ReproduceArgs) -> Result<crate::study::Plan> {
    let cfg = crate::study::config::StudyConfig::from_file(&r.config)?;
    cfg.validate()?;
    let out = r.out.clone().unwrap_or_else(|| cfg.out_dir());
    crate::study::Plan::new(cfg, out)
}

/// `reproduce --slurm DIR`: the study as Slurm array jobs, nothing run here.
fn slurm_scripts(r: &ReproduceArgs) -> Result<()> {
    let dir = r.slurm.as_ref().context("--slurm DIR")?;
    let plan = study_plan(r)?;
    let opts = crate::study::slurm::SlurmOptions {
        cpus: r.slurm_cpus,
        extra: r.slurm_sbatch.clone(),
    };
    let scripts = crate::study::slurm::write_scripts(&plan, &r.config, dir, &opts)?;
    for s in &scripts {
        let after: Vec<&str> = s.after.iter().map(|&a| scripts[a].stage).collect();
        println!(
            "{}: {} task(s), after [{}]",
            s.path.display(),
            s.jobs.len(),
            after.join(", ")
        );
    }
    println!(
        "submit with: {}/submit.sh  (shared output directory {})",
        dir.display(),
        plan.out.display()
    );
    Ok(())
}

/// `seqattack import`: convert, write, and print the manifest.
fn import_victim(a: &ImportArgs) -> Result<()> {
    let m = crate::import::import(a.from, &a.checkpoint, &a.env_id, &a.out)?;
    println!(
        "imported {} checkpoint {} (sha256 {}) trained on {}",
        m.source, m.checkpoint, m.checkpoint_sha256, m.env_id
    );
    for (ours, theirs, shape) in &m.tensors {
        println!("  {ours:<11} <- {theirs} {shape:?}");
    }
    if !m.ignored.is_empty() {
        println!("  left out: {} (not needed to act)", m.ignored.join(", "));
    }
    println!(
        "preprocessing recorded: {:?} (play/eval/train-atn use it)\nwrote {}",
        m.preprocess,
        a.out.display()
    );
    Ok(())
}
