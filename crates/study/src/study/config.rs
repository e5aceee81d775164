//! The study config of `seqattack reproduce` (`experiments/{paper,cpu,quick}.toml`): one file
//! describes the whole study of the paper's §5 — victim families and their training, CR agents,
//! ATNs per victim and ε, the FGSM grid, the evaluation protocol, figures.
//!
//! Paths are relative to the working directory (run from the repository root). Every field of
//! a training (`seqattack train --help`, `seqattack train-atn --help`) can be set through the
//! `set` lists, as with `--set`.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

use seqattack_attack::atn::Objective;
use seqattack_core::reward::RewardSpec;
use seqattack_eval::eval::Protocol;
use seqattack_nets::atn::AtnPreset;
use seqattack_rl::atn_run::AtnRunConfig;
use seqattack_rl::dqn::DqnConfig;

/// A family of victims trained for r^O (paper: OR1–5 and OAI1–3), or given as weights.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VictimFamily {
    /// Name and label prefix (OR → OR1, OR2, …).
    pub family: String,
    /// Base training config (TOML of `seqattack train`); default: the paper's defaults.
    #[serde(default)]
    pub config: Option<String>,
    /// One victim per seed.
    #[serde(default)]
    pub seeds: Vec<u64>,
    /// `--set` overrides of the training config, e.g. "exploration.preset=\"oai\"".
    #[serde(default)]
    pub set: Vec<String>,
    /// Already trained victims (safetensors) instead of (or besides) training: labelled after
    /// the trained ones.
    #[serde(default)]
    pub weights: Vec<String>,
}

/// CR oracle agents: DQNs trained directly for the adversarial reward (paper: CR1–5).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CrAgents {
    pub config: Option<String>,
    pub seeds: Vec<u64>,
    pub set: Vec<String>,
    pub weights: Vec<String>,
}

/// The ATNs: one per victim at the main ε (and per sweep ε).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AtnStage {
    /// The main budget (paper: 1e-4), used for Figs. 3 and 4.
    pub epsilon: f64,
    pub preset: AtnPreset,
    /// ATN seeds are `seed_offset` + the victim's index (paper: "different random seeds").
    pub seed_offset: u64,
    /// Overrides of the ATN run config (`train-atn` fields; DQN fields under `dqn.`).
    pub set: Vec<String>,
    /// The training objective: td (the paper's), td-calibrated, imitate, directed.
    pub objective: Objective,
    /// For imitate and directed: the label of the study's CR agent that directs (default the
    /// first, CR1).
    pub director: String,
    /// For imitate and directed: a first stage per ATN in which the victim directs itself
    /// (the recipe of the shipped directed ATN, `experiments/pong-atn-directed-pretrain.toml`);
    /// the main training then starts from its weights (`dqn.init_from`).
    pub pretrain: Option<AtnPretrain>,
}

/// Stage 1 of a director-guided ATN (the shipped directed ATN's recipe): the same architecture, objective and
/// budget, trained on the states of the victim playing (`imitation.director_epsilon` widens
/// them) with the victim's own actions or random targets (`imitation.random_targets`) as
/// the actions to induce, so that the ATN learns to induce any action before stage 2
/// specialises it on the CR director's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AtnPretrain {
    /// Stage-1 seeds are `seed_offset` + the victim's index.
    pub seed_offset: u64,
    /// Overrides of the stage-1 run config (`train-atn` fields; DQN fields under `dqn.`).
    pub set: Vec<String>,
}

impl Default for AtnPretrain {
    fn default() -> Self {
        AtnPretrain {
            seed_offset: 2000,
            set: vec![],
        }
    }
}

impl Default for AtnStage {
    fn default() -> Self {
        AtnStage {
            epsilon: 1e-4,
            preset: AtnPreset::Lean,
            seed_offset: 1000,
            set: vec![],
            objective: Objective::Td,
            director: String::new(),
            pretrain: None,
        }
    }
}

/// The budget sweep of Fig. 5: more ATNs at these ε, for the victims of these families.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SweepStage {
    /// Budgets besides the main one (0, i.e. no attack, is always included).
    pub epsilons: Vec<f64>,
    /// Families whose victims are swept (empty: all).
    pub families: Vec<String>,
}

/// The FGSM baseline (§5.1.3): grid search for ε, then evaluation of every victim × CR pair.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FgsmStage {
    /// Budgets searched (paper found 1e-5); the one with the highest mean success rate is used.
    pub grid: Vec<f64>,
    /// Emulator frames per victim × policy pair and ε in the search.
    pub grid_frames: u64,
}

impl Default for FgsmStage {
    fn default() -> Self {
        FgsmStage {
            grid: vec![1e-6, 3e-6, 1e-5, 3e-5, 1e-4],
            grid_frames: 10_000,
        }
    }
}

/// The gradient attacks beside the amortised ATN: targeted PGD with every CR agent as the
/// policy, and every ATN of the study verified (each perturbation checked with one victim
/// forward and refined by PGD where the victim would not take the director's action).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GradientStage {
    /// Budgets ε (the paper's L2 ε) at which PGD is evaluated, every victim of the families
    /// with every CR agent as the policy (empty: no PGD conditions).
    pub pgd_epsilons: Vec<f64>,
    /// Evaluate every director-guided ATN of the families (the main ε and the sweep's) also
    /// verified.
    pub verify: bool,
    /// Families included (empty: all).
    pub families: Vec<String>,
    /// K, step scale and loss of PGD and of the verified attack's refinement.
    pub pgd: seqattack_attack::pgd::PgdConfig,
}

impl GradientStage {
    /// Whether `family`'s victims get the gradient attacks.
    pub fn includes(&self, family: &str) -> bool {
        self.families.is_empty() || self.families.iter().any(|f| f == family)
    }
}

/// The transfer matrix (the paper's future work, "white-box access at training time"): every
/// victim's main ATN played against every other victim of the study.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TransferStage {
    /// Evaluate the matrix (when the study has at least two victims).
    pub matrix: bool,
}

impl Default for TransferStage {
    fn default() -> Self {
        TransferStage { matrix: true }
    }
}

pub use crate::report::FigureStage;

/// A whole study.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StudyConfig {
    pub name: String,
    /// Output directory (default runs/study-NAME).
    #[serde(default)]
    pub out: Option<String>,
    /// The adversarial reward r^A of CR agents, ATNs and FGSM policies (default centre).
    #[serde(default = "centre")]
    pub adversarial_reward: RewardSpec,
    pub victims: Vec<VictimFamily>,
    #[serde(default)]
    pub cr: CrAgents,
    #[serde(default)]
    pub atn: AtnStage,
    #[serde(default)]
    pub sweep: SweepStage,
    #[serde(default)]
    pub fgsm: FgsmStage,
    #[serde(default)]
    pub gradient: GradientStage,
    #[serde(default)]
    pub transfer: TransferStage,
    #[serde(default)]
    pub eval: Protocol,
    #[serde(default)]
    pub figures: FigureStage,
}

fn centre() -> RewardSpec {
    RewardSpec::Centre
}

/// A trained or given agent of the study.
#[derive(Clone, Debug, PartialEq)]
pub struct AgentRef {
    /// OR1, CR2, …
    pub label: String,
    pub family: String,
    /// Its weights (a training job's output, or a given file).
    pub weights: PathBuf,
    /// The resolved training config, when the study trains it.
    pub train: Option<DqnConfig>,
}

impl StudyConfig {
    pub fn from_file(path: &Path) -> Result<Self> {
        Ok(seqattack_core::config::load_toml(path, "study config")?)
    }

    pub fn out_dir(&self) -> PathBuf {
        PathBuf::from(
            self.out
                .clone()
                .unwrap_or_else(|| format!("runs/study-{}", self.name)),
        )
    }

    fn base(config: &Option<String>) -> Result<DqnConfig> {
        match config {
            Some(p) => Ok(DqnConfig::from_file(Path::new(p))?),
            None => Ok(DqnConfig::default()),
        }
    }

    fn resolve(
        base: &DqnConfig,
        reward: &RewardSpec,
        seed: u64,
        set: &[String],
        what: &str,
    ) -> Result<DqnConfig> {
        let mut sets = vec![format!("reward=\"{reward}\""), format!("seed={seed}")];
        sets.extend(set.iter().cloned());
        let cfg: DqnConfig = seqattack_core::config::apply_overrides(base, &sets)
            .with_context(|| format!("{what}: training config"))?;
        cfg.validate()
            .with_context(|| format!("{what}: training config"))?;
        Ok(cfg)
    }

    /// The victims in order: per family, the trained ones then the given ones.
    pub fn victims(&self, out: &Path) -> Result<Vec<AgentRef>> {
        let mut v = Vec::new();
        for f in &self.victims {
            let base = Self::base(&f.config).with_context(|| format!("victims '{}'", f.family))?;
            let mut i = 0;
            for &seed in &f.seeds {
                i += 1;
                let label = format!("{}{i}", f.family);
                let cfg = Self::resolve(&base, &RewardSpec::Original, seed, &f.set, &label)?;
                v.push(AgentRef {
                    weights: out.join("victims").join(&label).join("online.safetensors"),
                    label,
                    family: f.family.clone(),
                    train: Some(cfg),
                });
            }
            for w in &f.weights {
                i += 1;
                v.push(AgentRef {
                    label: format!("{}{i}", f.family),
                    family: f.family.clone(),
                    weights: PathBuf::from(w),
                    train: None,
                });
            }
        }
        Ok(v)
    }

    /// The CR agents, CR1, CR2, …
    pub fn crs(&self, out: &Path) -> Result<Vec<AgentRef>> {
        let base = Self::base(&self.cr.config).context("cr")?;
        let mut v = Vec::new();
        for (i, &seed) in self.cr.seeds.iter().enumerate() {
            let label = format!("CR{}", i + 1);
            let cfg = Self::resolve(&base, &self.adversarial_reward, seed, &self.cr.set, &label)?;
            v.push(AgentRef {
                weights: out.join("cr").join(&label).join("online.safetensors"),
                label,
                family: "CR".into(),
                train: Some(cfg),
            });
        }
        for (i, w) in self.cr.weights.iter().enumerate() {
            v.push(AgentRef {
                label: format!("CR{}", self.cr.seeds.len() + i + 1),
                family: "CR".into(),
                weights: PathBuf::from(w),
                train: None,
            });
        }
        Ok(v)
    }

    /// All budgets ATNs are trained at for victims of `family`: the main one first.
    pub fn atn_epsilons(&self, family: &str) -> Vec<f64> {
        let mut e = vec![self.atn.epsilon];
        if self.sweep.families.is_empty() || self.sweep.families.iter().any(|f| f == family) {
            for &x in &self.sweep.epsilons {
                if !e.contains(&x) && x > 0.0 {
                    e.push(x);
                }
            }
        }
        e
    }

    /// The resolved ATN run config for victim number `index` (0-based) at `epsilon`.
    pub fn atn_config(
        &self,
        out: &Path,
        victim: &AgentRef,
        index: usize,
        epsilon: f64,
    ) -> Result<AtnRunConfig> {
        let what = format!("ATN for {} at epsilon {epsilon:e}", victim.label);
        let mut cfg = self.atn_stage_config(
            victim,
            epsilon,
            self.atn.seed_offset + index as u64,
            &self.atn.set,
            &what,
        )?;
        if seqattack_attack::directed::is_supervised(cfg.objective) {
            cfg.director = self.director(out)?.weights.display().to_string();
        }
        // The victim, director and stage-1 weights may not exist yet (trained by an earlier
        // stage): check everything else.
        cfg.validate_settings().with_context(|| what.clone())?;
        if self.atn.pretrain.is_some() {
            cfg.dqn.init_from = Self::atn_pretrain_dir(out, victim, epsilon)
                .join("online.safetensors")
                .display()
                .to_string();
        }
        Ok(cfg)
    }

    /// The resolved stage-1 run config of the ATN for victim number `index` at `epsilon`, when
    /// the study pretrains (`[atn.pretrain]`): the victim directs itself.
    pub fn atn_pretrain_config(
        &self,
        victim: &AgentRef,
        index: usize,
        epsilon: f64,
    ) -> Result<Option<AtnRunConfig>> {
        let Some(p) = &self.atn.pretrain else {
            return Ok(None);
        };
        let what = format!("ATN stage 1 for {} at epsilon {epsilon:e}", victim.label);
        let mut cfg =
            self.atn_stage_config(victim, epsilon, p.seed_offset + index as u64, &p.set, &what)?;
        cfg.director = victim.weights.display().to_string();
        cfg.validate_settings().with_context(|| what.clone())?;
        Ok(Some(cfg))
    }

    /// Where the stage-1 ATN of `victim` at `epsilon` is trained.
    pub fn atn_pretrain_dir(out: &Path, victim: &AgentRef, epsilon: f64) -> PathBuf {
        out.join("atn-pretrain")
            .join(Self::atn_name(victim, epsilon))
    }

    /// The name of the ATN of `victim` at `epsilon` (its run directory's), e.g. OR1-eps1e-4.
    pub fn atn_name(victim: &AgentRef, epsilon: f64) -> String {
        format!("{}-eps{epsilon:e}", victim.label)
    }

    /// An ATN run config of the study: victim, ε, the study's r^A, `seed`, then `set`, the
    /// study's architecture and objective.
    fn atn_stage_config(
        &self,
        victim: &AgentRef,
        epsilon: f64,
        seed: u64,
        set: &[String],
        what: &str,
    ) -> Result<AtnRunConfig> {
        let mut sets = vec![
            format!("victim={:?}", victim.weights.display().to_string()),
            format!("epsilon={epsilon:e}"),
            format!("dqn.reward=\"{}\"", self.adversarial_reward),
            format!("dqn.seed={seed}"),
        ];
        sets.extend(set.iter().cloned());
        let mut cfg: AtnRunConfig =
            seqattack_core::config::apply_overrides(&AtnRunConfig::default(), &sets)
                .with_context(|| what.to_string())?;
        cfg.atn.preset = self.atn.preset;
        cfg.objective = self.atn.objective;
        Ok(cfg)
    }

    /// The CR agent that directs the ATNs of a director-guided objective.
    pub fn director(&self, out: &Path) -> Result<AgentRef> {
        let want = if self.atn.director.is_empty() {
            "CR1"
        } else {
            self.atn.director.as_str()
        };
        self.crs(out)?
            .into_iter()
            .find(|c| c.label == want)
            .with_context(|| {
                format!("atn.director = '{want}': the study has no CR agent of that label")
            })
    }
}

/// `check!(cond, field, message…)`: refuse the study unless `cond`
/// ([`StudyError::Invalid`] naming `field`).
macro_rules! check {
    ($cond:expr, $field:expr, $($msg:tt)+) => {
        if !$cond {
            return Err(StudyError::Invalid {
                field: $field.to_string(),
                msg: format!($($msg)+),
            });
        }
    };
}

/// A nested config's own error, under the field it came from.
fn nested(field: &str, e: anyhow::Error) -> StudyError {
    StudyError::Invalid {
        field: field.to_string(),
        msg: format!("{e:#}"),
    }
}

/// The one rule for ε ([`seqattack_attack::Budget`]), applied to every ε of `field` before the
/// first job.
fn check_budget(e: f64, field: &str) -> Result<(), StudyError> {
    seqattack_attack::Budget::new(e).map_err(|err| StudyError::Invalid {
        field: field.to_string(),
        msg: format!("{field}: {err}"),
    })?;
    Ok(())
}

/// Whether `e` is a budget that attacks (> 0; NaN is not).
fn positive(e: f64) -> bool {
    e.partial_cmp(&0.0) == Some(std::cmp::Ordering::Greater)
}

/// The keys of a trained agent's config that the study owns, each with where the study takes
/// it from.
const OWNED_BY_TRAINED: &[(&str, &str)] = &[
    (
        "reward",
        "the family (victims train for r^O, CR agents for the study's adversarial_reward)",
    ),
    ("seed", "the family's seeds"),
];

/// The keys of an ATN run config that the study owns, each with where the study takes it from.
const OWNED_BY_ATN: &[(&str, &str)] = &[
    ("victim", "the victim family"),
    ("epsilon", "[atn] epsilon and [sweep] epsilons"),
    ("dqn.reward", "the study's adversarial_reward"),
    ("dqn.seed", "[atn] seed_offset"),
    ("atn.preset", "[atn] preset"),
    ("objective", "[atn] objective"),
    ("director", "[atn] director"),
];

impl StudyConfig {
    /// Everything checkable before any work starts: budgets, rewards, every training config,
    /// given weight files, the protocol, unique labels. The error names the field at fault.
    pub fn validate(&self) -> Result<(), StudyError> {
        self.validate_basics()?;
        self.validate_owned_keys()?;
        self.validate_pretrain()?;
        self.validate_atn_budgets()?;
        self.validate_fgsm()?;
        self.validate_gradient()?;
        self.eval.validate().map_err(|e| nested("eval", e.into()))?;
        let out = self.out_dir();
        let victims = self.victims(&out).map_err(|e| nested("victims", e))?;
        let crs = self.crs(&out).map_err(|e| nested("cr", e))?;
        check!(
            !crs.is_empty(),
            "cr",
            "the study needs CR agents: [cr] seeds or weights"
        );
        self.validate_families()?;
        Self::validate_agents(victims.iter().chain(&crs))?;
        for f in &self.sweep.families {
            check!(
                self.victims.iter().any(|v| &v.family == f),
                "sweep.families",
                "sweep.families names '{f}', which is not a victim family"
            );
        }
        self.validate_atn_configs(&out, &victims)?;
        check!(
            self.figures.gif_frames > 0,
            "figures.gif_frames",
            "figures.gif_frames must be at least 1"
        );
        Ok(())
    }

    /// The study as a whole: its name, that it has victims, and that `[eval]` measures the
    /// study's own adversarial reward.
    fn validate_basics(&self) -> Result<(), StudyError> {
        check!(
            seqattack_eval::eval::valid_name(&self.name),
            "name",
            "study name '{}': use letters, digits, - _ . only",
            self.name
        );
        check!(
            !self.victims.is_empty(),
            "victims",
            "the study needs at least one [[victims]] family"
        );
        if let Some(a) = &self.eval.adversarial_reward {
            check!(
                *a == self.adversarial_reward,
                "eval.adversarial_reward",
                "[eval] adversarial_reward = \"{a}\" differs from the study's adversarial_reward = \"{}\" (leave it out: the study measures its own)",
                self.adversarial_reward
            );
        }
        Ok(())
    }

    /// The fields the study owns: no `set` list (the victim families', `[cr]`'s, `[atn]`'s,
    /// `[atn.pretrain]`'s, in that order) may change them.
    fn validate_owned_keys(&self) -> Result<(), StudyError> {
        type Owned<'a> = &'a [(&'a str, &'a str)];
        let mut lists: Vec<(String, &[String], Owned)> = Vec::new();
        for f in &self.victims {
            lists.push((
                format!("victims '{}' set", f.family),
                &f.set,
                OWNED_BY_TRAINED,
            ));
        }
        lists.push(("cr.set".into(), &self.cr.set, OWNED_BY_TRAINED));
        lists.push(("atn.set".into(), &self.atn.set, OWNED_BY_ATN));
        if let Some(p) = &self.atn.pretrain {
            lists.push(("atn.pretrain.set".into(), &p.set, OWNED_BY_ATN));
        }
        for (field, sets, owned) in lists {
            for s in sets {
                if let Some((key, from)) = owned
                    .iter()
                    .find(|(k, _)| seqattack_core::config::override_touches(s, k))
                {
                    return Err(StudyError::Invalid {
                        field: field.clone(),
                        msg: format!(
                            "{field} = [{s:?}] would change {key}, which the study sets from {from}; the job's id and directory would then describe another run. Change {from} instead"
                        ),
                    });
                }
            }
        }
        Ok(())
    }

    /// `[atn.pretrain]`, when present: it needs a director-guided objective, and the main
    /// stage's `set` may not pick its own starting weights.
    fn validate_pretrain(&self) -> Result<(), StudyError> {
        if self.atn.pretrain.is_some() {
            check!(
                seqattack_attack::directed::is_supervised(self.atn.objective),
                "atn.pretrain",
                "[atn.pretrain] needs a director-guided [atn] objective (imitate or directed), not {}",
                self.atn.objective
            );
            check!(
                !self
                    .atn
                    .set
                    .iter()
                    .any(|s| seqattack_core::config::override_touches(s, "dqn.init_from")),
                "atn.set",
                "[atn] set = [\"dqn.init_from=…\"] conflicts with [atn.pretrain]: the main stage starts from stage 1's weights"
            );
        }
        Ok(())
    }

    /// The ATNs' budgets: the main ε (a budget, and > 0) and the sweep's.
    fn validate_atn_budgets(&self) -> Result<(), StudyError> {
        check_budget(self.atn.epsilon, "atn.epsilon")?;
        check!(
            positive(self.atn.epsilon),
            "atn.epsilon",
            "atn.epsilon must be > 0 (0 is the unattacked victim)"
        );
        for &e in &self.sweep.epsilons {
            check_budget(e, "sweep.epsilons")?;
        }
        Ok(())
    }

    /// `[fgsm]`: a non-empty grid of budgets and at least one frame per search cell.
    fn validate_fgsm(&self) -> Result<(), StudyError> {
        check!(
            !self.fgsm.grid.is_empty(),
            "fgsm.grid",
            "fgsm.grid must list at least one epsilon"
        );
        for &e in &self.fgsm.grid {
            check_budget(e, "fgsm.grid")?;
        }
        check!(
            self.fgsm.grid_frames > 0,
            "fgsm.grid_frames",
            "fgsm.grid_frames must be at least 1"
        );
        Ok(())
    }

    /// `[gradient]`: PGD's budgets (each > 0) and settings, its families (victim families of
    /// the study), and `verify` only with director-guided ATNs.
    fn validate_gradient(&self) -> Result<(), StudyError> {
        for &e in &self.gradient.pgd_epsilons {
            check_budget(e, "gradient.pgd_epsilons")?;
            check!(
                positive(e),
                "gradient.pgd_epsilons",
                "gradient.pgd_epsilons: {e} is not a budget (> 0)"
            );
        }
        if let Err(e) = self.gradient.pgd.validate() {
            return Err(StudyError::Invalid {
                field: "gradient.pgd".into(),
                msg: format!("gradient.pgd: {e}"),
            });
        }
        for f in &self.gradient.families {
            check!(
                self.victims.iter().any(|v| &v.family == f),
                "gradient.families",
                "gradient.families names {f}, which is no victim family of the study"
            );
        }
        check!(
            !self.gradient.verify || seqattack_attack::directed::is_supervised(self.atn.objective),
            "gradient.verify",
            "gradient.verify needs director-guided ATNs (atn.objective = \"directed\" or \"imitate\"), not {}",
            self.atn.objective
        );
        Ok(())
    }

    /// Every victim family: a valid name other than CR, and at least one seed or weight file.
    fn validate_families(&self) -> Result<(), StudyError> {
        for f in &self.victims {
            check!(
                seqattack_eval::eval::valid_name(&f.family) && f.family != "CR",
                "victims.family",
                "victim family '{}': use letters and digits, not CR",
                f.family
            );
            check!(
                !f.seeds.is_empty() || !f.weights.is_empty(),
                "victims.seeds",
                "victim family '{}' has no seeds and no weights: it would have no victims to train or attack; give seeds = [...] or weights = [...]",
                f.family
            );
        }
        Ok(())
    }

    /// Every agent of the study (victims, then CR agents): a label of its own, and, when
    /// given rather than trained, a weight file that exists and loads as a Q-network.
    fn validate_agents<'a>(agents: impl Iterator<Item = &'a AgentRef>) -> Result<(), StudyError> {
        let mut labels = std::collections::HashSet::new();
        for a in agents {
            check!(
                labels.insert(a.label.clone()),
                "victims.family",
                "two agents are labelled {}: family names must differ",
                a.label
            );
            if a.train.is_none() {
                let bad = |msg: String| StudyError::Weights {
                    label: a.label.clone(),
                    path: a.weights.clone(),
                    msg,
                };
                if !a.weights.is_file() {
                    return Err(bad("does not exist".into()));
                }
                seqattack_attack::atn::Victim::load_any(&a.weights, tch::Device::Cpu, "victim")
                    .map_err(|e| bad(format!("does not load: {e:#}")))?;
            }
        }
        Ok(())
    }

    /// The run config of every ATN (stage 1 first where the study pretrains), per victim and
    /// budget, resolves and passes its own checks.
    fn validate_atn_configs(&self, out: &Path, victims: &[AgentRef]) -> Result<(), StudyError> {
        for (i, v) in victims.iter().enumerate() {
            for e in self.atn_epsilons(&v.family) {
                self.atn_pretrain_config(v, i, e)
                    .map_err(|e| nested("atn.pretrain", e))?;
                self.atn_config(out, v, i, e)
                    .map_err(|e| nested("atn", e))?;
            }
        }
        Ok(())
    }
}

/// Why a study config is refused ([`StudyConfig::validate`]).
#[derive(Debug, thiserror::Error)]
pub enum StudyError {
    /// A setting is refused: the field (dotted, as in the config) and why.
    #[error("{msg}")]
    Invalid { field: String, msg: String },
    /// A given weight file is missing or does not load as a Q-network.
    #[error("{label}: weight file {} {msg}", path.display())]
    Weights {
        label: String,
        path: PathBuf,
        msg: String,
    },
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A study config of these tests with its shipped-model paths made absolute (unit tests
    /// run in the crate's directory, not the repository root).
    fn at_root(text: &str) -> String {
        let root = seqattack_core::data_home();
        text.replace("\"models/", &format!("\"{}/models/", root.display()))
    }

    #[test]
    fn a_study_measures_its_own_adversarial_reward() {
        let text = &at_root(
            r#"
            name = "band"
            adversarial_reward = "line:0.0-0.2"
            [[victims]]
            family = "OR"
            weights = ["models/pong-dqn-seed1/online.safetensors"]
            [cr]
            seeds = [11]
        "#,
        );
        let cfg: StudyConfig = toml::from_str(text).unwrap();
        cfg.validate().unwrap();
        let plan = crate::study::Plan::new(cfg.clone(), "elsewhere".into()).unwrap();
        let want = Some(seqattack_core::reward::RewardSpec::Line { from: 0.0, to: 0.2 });
        assert_eq!(plan.cfg.eval.adversarial_reward, want);
        // Every evaluation job measures it (it is part of their settings, so of their keys).
        for j in plan.jobs.iter().filter(|j| j.stage == "eval") {
            assert!(
                j.settings.contains("adversarial_reward = \"line:0-0.2\"")
                    || j.settings.contains("adversarial_reward = \"line:0.0-0.2\""),
                "{}",
                j.settings
            );
        }
        // A centre study adds nothing (its evaluations' settings read as before).
        let centre: StudyConfig =
            toml::from_str(&text.replace("adversarial_reward = \"line:0.0-0.2\"", "")).unwrap();
        let plan = crate::study::Plan::new(centre, "elsewhere".into()).unwrap();
        assert_eq!(plan.cfg.eval.adversarial_reward, None);
        assert!(
            plan.jobs
                .iter()
                .all(|j| !j.settings.contains("adversarial_reward"))
        );
        // An [eval] adversarial_reward that disagrees with the study's is refused.
        let bad: StudyConfig = toml::from_str(&format!(
            "{text}\n[eval]\nadversarial_reward = \"centre\"\n"
        ))
        .unwrap();
        let e = bad.validate().unwrap_err();
        assert!(e.to_string().contains("differs from the study's"));
        assert!(
            matches!(&e, StudyError::Invalid { field, .. } if field == "eval.adversarial_reward"),
            "{e:?}"
        );
        // A given weight file that is not there is named with its agent's label.
        let missing: StudyError = toml::from_str::<StudyConfig>(
            &text.replace("pong-dqn-seed1/online", "no-such-victim/online"),
        )
        .unwrap()
        .validate()
        .unwrap_err();
        assert!(
            matches!(&missing, StudyError::Weights { label, .. } if label == "OR1"),
            "{missing:?}"
        );
        assert!(missing.to_string().contains("does not exist"), "{missing}");
    }

    #[test]
    fn a_study_trains_director_guided_atns_with_its_cr_agent() {
        let text = &at_root(
            r#"
            name = "guided"
            out = "runs/study-guided-test"
            [[victims]]
            family = "OR"
            weights = ["models/pong-dqn-seed1/online.safetensors"]
            [cr]
            seeds = [11]
            [atn]
            preset = "directed"
            objective = "directed"
        "#,
        );
        let cfg: StudyConfig = toml::from_str(text).unwrap();
        cfg.validate().unwrap();
        let out = Path::new("elsewhere");
        let v = &cfg.victims(out).unwrap()[0];
        let a = cfg.atn_config(out, v, 0, 1e-4).unwrap();
        assert_eq!(a.objective, Objective::Directed);
        assert_eq!(a.director, "elsewhere/cr/CR1/online.safetensors");
        let plan = crate::study::Plan::new(cfg.clone(), out.to_path_buf()).unwrap();
        let atn = plan.jobs.iter().find(|j| j.stage == "train-atn").unwrap();
        assert!(
            atn.deps.iter().any(|&d| plan.jobs[d].stage == "train-cr"),
            "the ATN job must wait for its director"
        );
        // An unknown director label and a mismatched architecture are refused up front.
        let bad: StudyConfig = toml::from_str(&text.replace(
            "objective = \"directed\"",
            "objective = \"directed\"\ndirector = \"CR7\"",
        ))
        .unwrap();
        assert!(format!("{:#}", bad.validate().unwrap_err()).contains("CR7"));
        let lean: StudyConfig =
            toml::from_str(&text.replace("preset = \"directed\"", "preset = \"lean\"")).unwrap();
        assert!(format!("{:#}", lean.validate().unwrap_err()).contains("target-conditioned"));
    }

    #[test]
    fn a_pretrained_directed_study_plans_two_stages_and_a_transfer_matrix() {
        let text = &at_root(
            r#"
            name = "staged"
            [[victims]]
            family = "OR"
            weights = ["models/pong-dqn-seed1/online.safetensors"]
            [[victims]]
            family = "OAI"
            weights = ["models/pong-dqn-seed1/online.safetensors"]
            [cr]
            seeds = [11]
            [atn]
            preset = "directed"
            objective = "directed"
            [atn.pretrain]
            set = ["imitation.random_targets=1.0", "dqn.total_steps=40"]
        "#,
        );
        let cfg: StudyConfig = toml::from_str(text).unwrap();
        cfg.validate().unwrap();
        let out = Path::new("elsewhere");
        let plan = crate::study::Plan::new(cfg.clone(), out.to_path_buf()).unwrap();
        let id = |s: &str| plan.jobs.iter().position(|j| j.id == s).unwrap();
        // Stage 1: the victim directs itself, with the stage's own seed and settings.
        let pre = id("train-atn-pretrain/OR1-eps1e-4");
        let crate::study::Work::TrainAtn { cfg: p, .. } = &plan.jobs[pre].work else {
            panic!("stage 1 is an ATN training")
        };
        assert!(
            p.director
                .ends_with("/models/pong-dqn-seed1/online.safetensors")
        );
        assert_eq!((p.dqn.seed, p.dqn.total_steps), (2000, 40));
        assert_eq!(p.imitation.random_targets, 1.0);
        assert_eq!(p.objective, Objective::Directed);
        // Stage 2 starts from stage 1's weights, so it waits for it; the CR agent directs.
        let main = id("train-atn/OR1-eps1e-4");
        let crate::study::Work::TrainAtn { cfg: a, .. } = &plan.jobs[main].work else {
            panic!("stage 2 is an ATN training")
        };
        assert_eq!(
            a.dqn.init_from,
            "elsewhere/atn-pretrain/OR1-eps1e-4/online.safetensors"
        );
        assert_eq!(a.director, "elsewhere/cr/CR1/online.safetensors");
        assert!(plan.jobs[main].deps.contains(&pre));
        // Every stage 1 comes before every stage 2: each stage is one block (one Slurm array).
        let stages: Vec<&str> = plan.jobs.iter().map(|j| j.stage).collect();
        let last_pre = stages
            .iter()
            .rposition(|s| *s == "train-atn-pretrain")
            .unwrap();
        let first_main = stages.iter().position(|s| *s == "train-atn").unwrap();
        assert!(last_pre < first_main, "{stages:?}");
        // The transfer matrix: each victim's ATN against the other victim.
        let t = &plan.jobs[id("eval/transfer-OR1")];
        let crate::study::Work::Eval(c) = &t.work else {
            panic!("an evaluation")
        };
        assert_eq!(c.group, "transfer");
        assert_eq!(c.agents.len(), 1);
        assert_eq!(c.agents[0].label, "OAI1");
        assert_eq!(
            c.agents[0].atn.as_deref(),
            Some("elsewhere/atn/OR1-eps1e-4/online.safetensors")
        );
        assert!(t.deps.contains(&main));
        let rows = plan.view().unwrap().transfer;
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[1].atn_of, "OAI1");
        assert_eq!(rows[1].entries, ["atn-OAI/result", "transfer-OAI1/result"]);
        // Without the matrix there are no transfer conditions; stage 1 needs a director-guided
        // objective and takes its objective from [atn].
        let off: StudyConfig =
            toml::from_str(&format!("{text}\n[transfer]\nmatrix = false\n")).unwrap();
        let plan = crate::study::Plan::new(off, out.to_path_buf()).unwrap();
        assert!(plan.jobs.iter().all(|j| !j.id.contains("transfer")));
        let td: StudyConfig = toml::from_str(
            &text
                .replace("objective = \"directed\"", "objective = \"td\"")
                .replace("preset = \"directed\"", "preset = \"lean\""),
        )
        .unwrap();
        let e = td.validate().unwrap_err();
        assert!(e.to_string().contains("[atn.pretrain]"), "{e}");
        assert!(matches!(&e, StudyError::Invalid { field, .. } if field == "atn.pretrain"));
        let bad: StudyConfig =
            toml::from_str(&text.replace("\"dqn.total_steps=40\"", "\"objective=\\\"td\\\"\""))
                .unwrap();
        assert!(format!("{:#}", bad.validate().unwrap_err()).contains("would change objective"));
    }
}
