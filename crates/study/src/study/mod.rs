//! `seqattack reproduce`: the paper's whole study from one config, as a graph of jobs run in
//! order — train victims, train CR agents, train ATNs, FGSM grid search, one evaluation per
//! condition, figures, report.
//!
//! Every job writes into its own directory and finishes by writing `.done` holding its *key*:
//! a SHA-256 over the job's resolved settings, the keys of the jobs it depends on and the
//! checksums of the given weight files it reads. A job whose `.done` holds its current key is
//! skipped; a job that was interrupted (`.key` present, `.done` missing) resumes (trainings
//! from their last checkpoint); a job whose settings changed starts over. Each job can be run
//! alone by its index (`--job N`, after `--list`), so a study can be spread over a cluster.

pub mod config;
pub mod slurm;

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail, ensure};
use sha2::Digest;

use config::{AgentRef, StudyConfig};
use seqattack_eval::eval::{AgentEntry, AttackKind, Condition};

/// What a job does.
#[derive(Clone, Debug)]
pub enum Work {
    TrainVictim(AgentRef),
    TrainCr(AgentRef),
    TrainAtn {
        victim: AgentRef,
        cfg: Box<seqattack_rl::atn_run::AtnRunConfig>,
    },
    FgsmGrid,
    Eval(Box<Condition>),
    Figures,
    Report,
}

/// One job of the study.
#[derive(Clone, Debug)]
pub struct Job {
    pub id: String,
    pub stage: &'static str,
    pub dir: PathBuf,
    pub deps: Vec<usize>,
    /// The files the job reads: given weights are checksummed into its key, and the jobs that
    /// produce the others are its dependencies.
    pub inputs: Vec<PathBuf>,
    /// The resolved settings that define the job (hashed into its key).
    pub settings: String,
    pub work: Work,
}

/// The study's jobs in running order, with the ATN weights by (victim, ε).
pub struct Plan {
    pub cfg: StudyConfig,
    pub out: PathBuf,
    pub jobs: Vec<Job>,
    pub victims: Vec<AgentRef>,
    pub crs: Vec<AgentRef>,
    /// Games an evaluation job plays at once (not part of any key: results are identical).
    pub eval_workers: usize,
    /// Seeds an evaluation job plays in lockstep (1: each alone; not part of any key).
    pub eval_batch: usize,
    keys: std::cell::RefCell<std::collections::HashMap<usize, String>>,
}

/// The state of a job on disk.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Status {
    Done,
    Partial,
    Pending,
    Stale,
}

fn eps_tag(e: f64) -> String {
    format!("{e:e}")
}

/// The main ATNs' weights by (victim label, ε as [`eps_tag`] writes it).
type AtnWeights = std::collections::HashMap<(String, String), PathBuf>;

/// Jobs being planned, with the job that produces each file (for dependencies).
#[derive(Default)]
struct Builder {
    jobs: Vec<Job>,
    producer: std::collections::HashMap<PathBuf, usize>,
}

impl Builder {
    /// Add `j`, depending on whoever produces its inputs (besides the deps it names), and
    /// record the file it produces; returns its index.
    fn push(&mut self, mut j: Job, produces: Option<PathBuf>) -> usize {
        j.deps.extend(
            j.inputs
                .iter()
                .filter_map(|f| self.producer.get(f).copied()),
        );
        j.deps.sort();
        j.deps.dedup();
        self.jobs.push(j);
        let k = self.jobs.len() - 1;
        if let Some(p) = produces {
            self.producer.insert(p, k);
        }
        k
    }

    /// The training jobs of the victims, then of the CR agents, that the study trains (given
    /// agents have none); each produces its agent's weights.
    fn push_trainings(&mut self, out: &Path, victims: &[AgentRef], crs: &[AgentRef]) -> Result<()> {
        for (stage, kind, agents) in [
            ("train-victims", "victim", victims),
            ("train-cr", "cr", crs),
        ] {
            for a in agents {
                let Some(t) = &a.train else { continue };
                let work = if kind == "victim" {
                    Work::TrainVictim(a.clone())
                } else {
                    Work::TrainCr(a.clone())
                };
                let j = Job {
                    id: format!("train-{kind}/{}", a.label),
                    stage,
                    dir: out
                        .join(if kind == "victim" { "victims" } else { "cr" })
                        .join(&a.label),
                    deps: vec![],
                    inputs: (!t.init_from.is_empty())
                        .then(|| PathBuf::from(&t.init_from))
                        .into_iter()
                        .collect(),
                    settings: toml::to_string(t)?,
                    work,
                };
                self.push(j, Some(a.weights.clone()));
            }
        }
        Ok(())
    }

    /// Stage 1 of every ATN, per victim and budget, where the study pretrains: all of them
    /// before any main ATN training, so that each stage is one block of jobs (one Slurm array).
    fn push_atn_pretrains(
        &mut self,
        cfg: &StudyConfig,
        out: &Path,
        victims: &[AgentRef],
    ) -> Result<()> {
        for (i, v) in victims.iter().enumerate() {
            for e in cfg.atn_epsilons(&v.family) {
                let name = StudyConfig::atn_name(v, e);
                if let Some(pcfg) = cfg.atn_pretrain_config(v, i, e)? {
                    let dir = StudyConfig::atn_pretrain_dir(out, v, e);
                    let weights = dir.join("online.safetensors");
                    let j = Job {
                        id: format!("train-atn-pretrain/{name}"),
                        stage: "train-atn-pretrain",
                        deps: vec![],
                        inputs: vec![v.weights.clone()],
                        dir,
                        settings: toml::to_string(&pcfg)?,
                        work: Work::TrainAtn {
                            victim: v.clone(),
                            cfg: Box::new(pcfg),
                        },
                    };
                    self.push(j, Some(weights));
                }
            }
        }
        Ok(())
    }

    /// The main ATN training per victim and budget, reading the victim, the director and the
    /// stage-1 weights where there are; returns the jobs' indices and the weights they produce.
    fn push_atns(
        &mut self,
        cfg: &StudyConfig,
        out: &Path,
        victims: &[AgentRef],
    ) -> Result<(Vec<usize>, AtnWeights)> {
        let mut atn_weights = AtnWeights::default();
        let mut atn_jobs = Vec::new();
        for (i, v) in victims.iter().enumerate() {
            for e in cfg.atn_epsilons(&v.family) {
                let name = StudyConfig::atn_name(v, e);
                let acfg = cfg.atn_config(out, v, i, e)?;
                let dir = out.join("atn").join(&name);
                let mut inputs = vec![v.weights.clone()];
                for f in [&acfg.director, &acfg.dqn.init_from] {
                    if !f.is_empty() {
                        inputs.push(PathBuf::from(f));
                    }
                }
                let weights = dir.join("online.safetensors");
                let j = Job {
                    id: format!("train-atn/{name}"),
                    stage: "train-atn",
                    deps: vec![],
                    inputs,
                    dir,
                    settings: toml::to_string(&acfg)?,
                    work: Work::TrainAtn {
                        victim: v.clone(),
                        cfg: Box::new(acfg),
                    },
                };
                atn_jobs.push(self.push(j, Some(weights.clone())));
                atn_weights.insert((v.label.clone(), eps_tag(e)), weights);
            }
        }
        Ok((atn_jobs, atn_weights))
    }

    /// The FGSM grid search over every victim × CR pair (it reads all their weights); returns
    /// its index.
    fn push_fgsm_grid(
        &mut self,
        cfg: &StudyConfig,
        out: &Path,
        victims: &[AgentRef],
        crs: &[AgentRef],
    ) -> usize {
        self.push(
            Job {
                id: "fgsm-grid".into(),
                stage: "fgsm-grid",
                dir: out.join("fgsm-grid"),
                deps: vec![],
                inputs: victims
                    .iter()
                    .chain(crs)
                    .map(|a| a.weights.clone())
                    .collect(),
                settings: format!("{:?}", cfg.fgsm),
                work: Work::FgsmGrid,
            },
            None,
        )
    }

    /// One evaluation job per condition, reading its agents' weights, ATNs and policies; an
    /// FGSM condition's ε is left to the grid job `grid_job`, on which it depends. Returns the
    /// jobs' indices.
    fn push_evals(
        &mut self,
        cfg: &StudyConfig,
        out: &Path,
        conditions: Vec<Condition>,
        grid_job: usize,
    ) -> Result<Vec<usize>> {
        let mut eval_jobs = Vec::new();
        for c in conditions {
            let inputs: Vec<PathBuf> = c
                .agents
                .iter()
                .flat_map(|a| [Some(&a.weights), a.atn.as_ref(), a.policy.as_ref()])
                .flatten()
                .map(PathBuf::from)
                .collect();
            let mut shown = c.clone();
            let mut deps = vec![];
            if shown.attack == AttackKind::Fgsm {
                shown.epsilon = 0.0; // chosen by the grid job, whose key is a dependency
                deps.push(grid_job);
            }
            eval_jobs.push(self.push(
                Job {
                    id: format!("eval/{}", c.name),
                    stage: "eval",
                    dir: out.join("eval").join(&c.name),
                    deps,
                    inputs,
                    settings: format!(
                        "{}\n{}",
                        toml::to_string(&shown)?,
                        toml::to_string(&cfg.eval)?
                    ),
                    work: Work::Eval(Box::new(c)),
                },
                None,
            ));
        }
        Ok(eval_jobs)
    }
}

impl Plan {
    /// Build the job graph (the config must have been validated).
    pub fn new(mut cfg: StudyConfig, out: PathBuf) -> Result<Self> {
        // The study's r^A is measured by every evaluation (r^O and r^C always are).
        if cfg.adversarial_reward != seqattack_core::reward::RewardSpec::Centre {
            cfg.eval.adversarial_reward = Some(cfg.adversarial_reward.clone());
        }
        let victims = cfg.victims(&out)?;
        let crs = cfg.crs(&out)?;
        let mut b = Builder::default();
        b.push_trainings(&out, &victims, &crs)?;
        b.push_atn_pretrains(&cfg, &out, &victims)?;
        let (atn_jobs, atn_weights) = b.push_atns(&cfg, &out, &victims)?;
        let grid_job = b.push_fgsm_grid(&cfg, &out, &victims, &crs);
        let eval_jobs = b.push_evals(
            &cfg,
            &out,
            conditions(&cfg, &victims, &crs, &atn_weights),
            grid_job,
        )?;
        let fig = b.push(
            Job {
                id: "figures".into(),
                stage: "figures",
                dir: out.join("figures"),
                deps: eval_jobs.iter().chain(&atn_jobs).copied().collect(),
                inputs: vec![],
                settings: format!("{:?}", cfg.figures),
                work: Work::Figures,
            },
            None,
        );
        b.push(
            Job {
                id: "report".into(),
                stage: "report",
                dir: out.join("report"),
                deps: eval_jobs.iter().copied().chain([grid_job, fig]).collect(),
                inputs: vec![],
                settings: String::new(),
                work: Work::Report,
            },
            None,
        );
        Ok(Plan {
            cfg,
            out,
            jobs: b.jobs,
            victims,
            crs,
            eval_workers: 1,
            eval_batch: 1,
            keys: Default::default(),
        })
    }

    /// The key of job `i`: settings, dependencies' keys, checksums of given files.
    pub fn key(&self, i: usize) -> Result<String> {
        if let Some(k) = self.keys.borrow().get(&i) {
            return Ok(k.clone());
        }
        let j = &self.jobs[i];
        let mut h = sha2::Sha256::new();
        h.update(j.id.as_bytes());
        h.update(j.settings.as_bytes());
        for &d in &j.deps {
            h.update(self.key(d)?.as_bytes());
        }
        // Given (not trained) weights this job reads.
        for a in self
            .victims
            .iter()
            .chain(&self.crs)
            .filter(|a| a.train.is_none())
        {
            if j.inputs.contains(&a.weights) {
                h.update(seqattack_core::checksum::sha256_file(&a.weights)?.as_bytes());
            }
        }
        let k: String = h.finalize().iter().map(|b| format!("{b:02x}")).collect();
        self.keys.borrow_mut().insert(i, k.clone());
        Ok(k)
    }

    pub fn status(&self, i: usize) -> Result<Status> {
        let dir = &self.jobs[i].dir;
        let key = self.key(i)?;
        let read = |f: &str| {
            std::fs::read_to_string(dir.join(f))
                .ok()
                .map(|s| s.trim().to_string())
        };
        Ok(match (read(".done"), read(".key")) {
            (Some(k), _) if k == key => Status::Done,
            (None, Some(k)) if k == key => Status::Partial,
            (None, None) => Status::Pending,
            _ => Status::Stale,
        })
    }

    /// Run job `i` unless it is done; returns whether it did work.
    pub fn run_job(&self, i: usize, progress: bool) -> Result<bool> {
        let job = &self.jobs[i];
        let status = self.status(i)?;
        if status == Status::Done {
            println!("[{i}] {}: done, skipped", job.id);
            return Ok(false);
        }
        for &d in &job.deps {
            ensure!(
                self.status(d)? == Status::Done,
                "job {i} ({}) needs job {d} ({}) done first",
                job.id,
                self.jobs[d].id
            );
        }
        // One writer per job directory (two `reproduce --job i` at once, or a job and a
        // hand-started run there): held from here to the job's end.
        let _lock = seqattack_core::runlock::RunLock::acquire(&job.dir)?;
        let status = self.status(i)?; // again: another writer may have finished it meanwhile
        if status == Status::Done {
            println!("[{i}] {}: done, skipped", job.id);
            return Ok(false);
        }
        if status == Status::Stale {
            println!(
                "[{i}] {}: settings or inputs changed, starting over",
                job.id
            );
            clear_except_lock(&job.dir)?;
        }
        let resume =
            status == Status::Partial && job.dir.join("checkpoints").join("latest").exists();
        println!(
            "[{i}] {}: {}",
            job.id,
            if resume { "resuming" } else { "running" }
        );
        std::fs::create_dir_all(&job.dir)
            .with_context(|| format!("cannot create {}", job.dir.display()))?;
        let key = self.key(i)?;
        seqattack_core::output::write(job.dir.join(".key"), &key)?;
        match &job.work {
            Work::TrainVictim(a) | Work::TrainCr(a) => {
                let cfg = a.train.clone().expect("trained agents have a config");
                let out = seqattack_rl::train::train_pong(cfg, &job.dir, resume, progress)?;
                ensure!(
                    !out.interrupted,
                    "interrupted; run reproduce again to resume {}",
                    job.id
                );
            }
            Work::TrainAtn { cfg, .. } => {
                let out = seqattack_rl::train::train_atn_pong(
                    (**cfg).clone(),
                    &job.dir,
                    resume,
                    progress,
                    &seqattack_eval::play::clean_states,
                )?;
                ensure!(
                    !out.interrupted,
                    "interrupted; run reproduce again to resume {}",
                    job.id
                );
            }
            Work::FgsmGrid => self.fgsm_grid(&job.dir, progress)?,
            Work::Eval(c) => {
                let mut c = (**c).clone();
                if c.attack == AttackKind::Fgsm {
                    c.epsilon = self.fgsm_epsilon()?;
                }
                let r = seqattack_eval::eval::run_condition(
                    &c,
                    &self.cfg.eval,
                    &job.dir.join("result"),
                    progress,
                    seqattack_eval::eval::Exec {
                        jobs: self.eval_workers,
                        batch: self.eval_batch,
                    },
                )?;
                seqattack_eval::eval::print_summary(&c.name, &r.summary);
            }
            Work::Figures => self.figures(&job.dir)?,
            Work::Report => self.report(&job.dir)?,
        }
        seqattack_core::output::write(job.dir.join(".done"), &key)?;
        Ok(true)
    }

    /// The FGSM ε chosen by the grid job.
    pub fn fgsm_epsilon(&self) -> Result<f64> {
        let p = self.out.join("fgsm-grid").join("best.json");
        let v: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(&p).with_context(|| format!("cannot read {}", p.display()))?,
        )?;
        v["epsilon"]
            .as_f64()
            .with_context(|| format!("{} has no epsilon", p.display()))
    }

    /// Grid search (§5.1.3): mean success rate over every victim × CR pair, per ε.
    fn fgsm_grid(&self, dir: &Path, progress: bool) -> Result<()> {
        use seqattack_eval::eval::grid::{GridPair, GridPlay, fgsm_grid_search};
        let pairs: Vec<GridPair> = self
            .victims
            .iter()
            .flat_map(|v| {
                self.crs.iter().map(|c| GridPair {
                    victim_label: v.label.clone(),
                    victim: v.weights.clone(),
                    policy_label: c.label.clone(),
                    policy: c.weights.clone(),
                })
            })
            .collect();
        let how = GridPlay {
            frames: self.cfg.fgsm.grid_frames,
            seed: 0,
            device: self.cfg.eval.device.clone(),
            progress,
        };
        let g = fgsm_grid_search(&pairs, &self.cfg.fgsm.grid, &how, |e, cells| {
            let rates: Vec<f64> = cells.iter().map(|c| c.success_rate).collect();
            let (m, _) = seqattack_eval::eval::aggregate::mean_std(&rates);
            println!(
                "  fgsm grid: epsilon {e:.1e}: mean success {:.1} %",
                100.0 * m
            );
        })?;
        let mut rows = String::from("epsilon,victim,policy,success_rate,r_o,r_c\n");
        for c in &g.cells {
            rows += &format!(
                "{},{},{},{},{},{}\n",
                c.epsilon, c.victim, c.policy, c.success_rate, c.r_o, c.r_c
            );
        }
        let table: Vec<serde_json::Value> = g
            .per_epsilon
            .iter()
            .map(|(e, m)| serde_json::json!({"epsilon": e, "success_rate_mean": m}))
            .collect();
        seqattack_core::output::write(dir.join("grid.csv"), rows)?;
        seqattack_core::output::write(
            dir.join("best.json"),
            serde_json::to_string_pretty(&serde_json::json!({
                "epsilon": g.best.0, "success_rate_mean": g.best.1, "grid": table
            }))?,
        )?;
        Ok(())
    }

    /// The evaluation results of every eval job, in plan order.
    pub fn conditions(&self) -> Result<Vec<seqattack_eval::eval::LoadedCondition>> {
        self.jobs
            .iter()
            .filter(|j| j.stage == "eval")
            .map(|j| seqattack_eval::eval::load_condition(&j.dir.join("result")))
            .collect::<Result<_, _>>()
            .map_err(Into::into)
    }

    fn figures(&self, dir: &Path) -> Result<()> {
        crate::report::study_figures(&self.view()?, dir)
    }

    fn report(&self, dir: &Path) -> Result<()> {
        crate::report::document::write(&self.view()?, dir)
    }

    /// What the figures and the report show, as plain values.
    pub fn view(&self) -> Result<crate::report::StudyView> {
        let v = self.victims.first().context("the study has no victim")?;
        let showcase_atns = self
            .cfg
            .atn_epsilons(&v.family)
            .into_iter()
            .map(|e| crate::report::visual::AtnAt {
                epsilon: e,
                weights: self
                    .out
                    .join("atn")
                    .join(StudyConfig::atn_name(v, e))
                    .join("online.safetensors"),
                preset: self.cfg.atn.preset,
            })
            .collect();
        let training = self
            .jobs
            .iter()
            .filter(|j| j.stage.starts_with("train"))
            .map(|j| crate::report::TrainingRun {
                label: format!(
                    "{}{}",
                    j.id.split('/').next_back().unwrap_or(""),
                    if j.stage == "train-atn-pretrain" {
                        " stage 1"
                    } else {
                        ""
                    }
                ),
                episodes: j.dir.join("episodes.csv"),
                trained: if j.stage == "train-victims" {
                    "return_o"
                } else {
                    "return_c"
                },
            })
            .collect();
        Ok(crate::report::StudyView {
            name: self.cfg.name.clone(),
            adversarial_reward: self.cfg.adversarial_reward.to_string(),
            protocol: self.cfg.eval.clone(),
            atn_epsilon: self.cfg.atn.epsilon,
            eval_dir: self.out.join("eval"),
            conditions: self
                .jobs
                .iter()
                .filter(|j| j.stage == "eval")
                .map(|j| format!("{}/result", j.id.trim_start_matches("eval/")))
                .collect(),
            fgsm_best: self.out.join("fgsm-grid").join("best.json"),
            fgsm_grid_frames: self.cfg.fgsm.grid_frames,
            showcase_label: v.label.clone(),
            showcase_victim: v.weights.clone(),
            showcase_atns,
            figures: self.cfg.figures.clone(),
            training,
            transfer: self.transfer_rows(),
        })
    }

    /// The transfer matrix's rows, when the study has one: per victim, the conditions holding
    /// its main ATN's results (its own family's ATN condition for the diagonal, its transfer
    /// condition for the other victims).
    fn transfer_rows(&self) -> Vec<crate::report::transfer::TransferRow> {
        let has = |name: &str| {
            self.jobs
                .iter()
                .any(|j| j.stage == "eval" && j.id == format!("eval/{name}"))
        };
        self.victims
            .iter()
            .filter(|v| has(&transfer_condition(&v.label)))
            .map(|v| crate::report::transfer::TransferRow {
                atn_of: v.label.clone(),
                entries: [format!("atn-{}", v.family), transfer_condition(&v.label)]
                    .into_iter()
                    .map(|c| format!("{c}/result"))
                    .collect(),
            })
            .collect()
    }

    /// Redo the jobs of `stages` (their `.done` stamps removed first), e.g. the figures and
    /// the report after evaluations changed.
    pub fn redo(&self, stages: &[&str], progress: bool) -> Result<()> {
        for (i, j) in self.jobs.iter().enumerate() {
            if stages.contains(&j.stage) {
                let _ = std::fs::remove_file(j.dir.join(".done"));
                self.run_job(i, progress)?;
            }
        }
        Ok(())
    }

    /// Print the jobs with their indices and states.
    pub fn list(&self) -> Result<()> {
        println!("{:>4}  {:<9} {:<14} id", "job", "status", "stage");
        for i in 0..self.jobs.len() {
            let s = match self.status(i)? {
                Status::Done => "done",
                Status::Partial => "partial",
                Status::Pending => "pending",
                Status::Stale => "stale",
            };
            println!(
                "{i:>4}  {s:<9} {:<14} {}",
                self.jobs[i].stage, self.jobs[i].id
            );
        }
        Ok(())
    }
}

/// The study's evaluation conditions (paper §5.3): per family the victims, the CR agents,
/// the ATN at the main ε and the sweep's, and FGSM with every CR agent as the policy.
fn conditions(
    cfg: &StudyConfig,
    victims: &[AgentRef],
    crs: &[AgentRef],
    atn_weights: &AtnWeights,
) -> Vec<Condition> {
    let families: Vec<String> = cfg.victims.iter().map(|f| f.family.clone()).collect();
    let mut out = Vec::new();
    let mut gradient = Vec::new();
    for f in &families {
        let vs: Vec<&AgentRef> = victims.iter().filter(|v| &v.family == f).collect();
        out.push(condition(
            cfg,
            format!("victims-{f}"),
            "victim",
            f,
            AttackKind::None,
            0.0,
            vs.iter().map(|v| agent_entry(v)).collect(),
        ));
    }
    out.push(condition(
        cfg,
        "cr".into(),
        "cr",
        "CR",
        AttackKind::None,
        0.0,
        crs.iter().map(agent_entry).collect(),
    ));
    for f in &families {
        let vs: Vec<&AgentRef> = victims.iter().filter(|v| &v.family == f).collect();
        let (atns, verified) = atn_conditions(cfg, f, &vs, atn_weights);
        out.extend(atns);
        gradient.extend(verified);
        // FGSM: every victim of the family with every CR agent as the policy; ε from the grid.
        out.push(condition(
            cfg,
            format!("fgsm-{f}"),
            "fgsm",
            f,
            AttackKind::Fgsm,
            f64::NAN,
            policy_pairs(&vs, crs),
        ));
        gradient.extend(pgd_conditions(cfg, f, &vs, crs));
    }
    out.extend(transfer_conditions(cfg, victims, atn_weights));
    // The gradient stage last, so that adding it leaves the other jobs' numbers alone.
    out.extend(gradient);
    out
}

/// Agent `a` as an evaluation entry: its weights alone (no ATN, no policy).
fn agent_entry(a: &AgentRef) -> AgentEntry {
    AgentEntry {
        label: a.label.clone(),
        weights: a.weights.display().to_string(),
        atn: None,
        policy: None,
    }
}

/// An evaluation condition of the study: the study's ATN architecture, the default norm and
/// PGD settings, not verified.
fn condition(
    cfg: &StudyConfig,
    name: String,
    group: &str,
    family: &str,
    attack: AttackKind,
    epsilon: f64,
    agents: Vec<AgentEntry>,
) -> Condition {
    Condition {
        name,
        group: group.into(),
        family: family.into(),
        attack,
        epsilon,
        atn_preset: cfg.atn.preset,
        norm: Default::default(),
        verify: false,
        transfer: false,
        pgd: Default::default(),
        baseline: None,
        pinned: Default::default(),
        agents,
    }
}

/// The ATN conditions of family `f` (victims `vs`), one per budget: `atn-F` at the main ε,
/// `sweep-F-epsE` at the sweep's. Second, for the gradient stage: the same ATNs verified
/// (`verified-F-epsE`), where the study verifies `f`'s ATNs.
fn atn_conditions(
    cfg: &StudyConfig,
    f: &str,
    vs: &[&AgentRef],
    atn_weights: &AtnWeights,
) -> (Vec<Condition>, Vec<Condition>) {
    let mut out = Vec::new();
    let mut verified = Vec::new();
    for e in cfg.atn_epsilons(f) {
        let agents: Vec<AgentEntry> = vs
            .iter()
            .map(|v| AgentEntry {
                atn: Some(
                    atn_weights[&(v.label.clone(), eps_tag(e))]
                        .display()
                        .to_string(),
                ),
                ..agent_entry(v)
            })
            .collect();
        let (name, group) = if e == cfg.atn.epsilon {
            (format!("atn-{f}"), "atn")
        } else {
            (format!("sweep-{f}-eps{}", eps_tag(e)), "sweep")
        };
        if cfg.gradient.verify && cfg.gradient.includes(f) {
            let mut v = condition(
                cfg,
                format!("verified-{f}-eps{}", eps_tag(e)),
                "verified",
                f,
                AttackKind::Atn,
                e,
                agents.clone(),
            );
            v.verify = true;
            v.pgd = cfg.gradient.pgd;
            verified.push(v);
        }
        out.push(condition(cfg, name, group, f, AttackKind::Atn, e, agents));
    }
    (out, verified)
}

/// PGD at each of its budgets, every victim of family `f` (`vs`) with every CR agent as the
/// policy (none where the gradient stage leaves `f` out).
fn pgd_conditions(
    cfg: &StudyConfig,
    f: &str,
    vs: &[&AgentRef],
    crs: &[AgentRef],
) -> Vec<Condition> {
    if !cfg.gradient.includes(f) {
        return vec![];
    }
    cfg.gradient
        .pgd_epsilons
        .iter()
        .map(|&e| {
            let mut c = condition(
                cfg,
                format!("pgd-{f}-eps{}", eps_tag(e)),
                "pgd",
                f,
                AttackKind::Pgd,
                e,
                policy_pairs(vs, crs),
            );
            c.pgd = cfg.gradient.pgd;
            c
        })
        .collect()
}

/// The transfer matrix, when the study has one and at least two victims: each victim's main
/// ATN against every other victim (its own is the diagonal, condition atn-FAMILY).
fn transfer_conditions(
    cfg: &StudyConfig,
    victims: &[AgentRef],
    atn_weights: &AtnWeights,
) -> Vec<Condition> {
    if !(cfg.transfer.matrix && victims.len() > 1) {
        return vec![];
    }
    victims
        .iter()
        .map(|src| {
            let atn = atn_weights[&(src.label.clone(), eps_tag(cfg.atn.epsilon))]
                .display()
                .to_string();
            let agents = victims
                .iter()
                .filter(|v| v.label != src.label)
                .map(|v| AgentEntry {
                    atn: Some(atn.clone()),
                    ..agent_entry(v)
                })
                .collect();
            // Each victim here is another than the one the ATN was trained against, on
            // purpose.
            Condition {
                transfer: true,
                ..condition(
                    cfg,
                    transfer_condition(&src.label),
                    "transfer",
                    &src.family,
                    AttackKind::Atn,
                    cfg.atn.epsilon,
                    agents,
                )
            }
        })
        .collect()
}

/// Every victim of `vs` with every CR agent as the policy of a policy-induction attack
/// (labelled VICTIM+CR).
fn policy_pairs(vs: &[&AgentRef], crs: &[AgentRef]) -> Vec<AgentEntry> {
    vs.iter()
        .flat_map(|v| {
            crs.iter().map(move |c| AgentEntry {
                label: format!("{}+{}", v.label, c.label),
                weights: v.weights.display().to_string(),
                atn: None,
                policy: Some(c.weights.display().to_string()),
            })
        })
        .collect()
}

/// The evaluation condition of the ATN trained against victim `label`, played against the
/// other victims.
pub fn transfer_condition(label: &str) -> String {
    format!("transfer-{label}")
}

/// How `reproduce` runs a study.
#[derive(Clone, Debug)]
pub struct Run {
    /// Only this job (its dependencies must be done).
    pub only: Option<usize>,
    /// List the jobs and their states, run nothing.
    pub list: bool,
    pub progress: bool,
    /// Games an evaluation job plays at once (results identical to 1).
    pub eval_jobs: usize,
    /// Seeds an evaluation job plays in lockstep.
    pub eval_batch: usize,
}

/// Validate the config, then run every job (or only `run.only`) in order.
pub fn reproduce(cfg: StudyConfig, out: Option<PathBuf>, run: &Run) -> Result<()> {
    let (only, list, progress) = (run.only, run.list, run.progress);
    cfg.validate()?;
    let out = out.unwrap_or_else(|| cfg.out_dir());
    let mut plan = Plan::new(cfg, out.clone())?;
    plan.eval_workers = run.eval_jobs.max(1);
    plan.eval_batch = run.eval_batch.max(1);
    if list {
        return plan.list();
    }
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    seqattack_core::output::write(out.join("study.toml"), toml::to_string(&plan.cfg)?)?;
    match only {
        Some(i) => {
            if i >= plan.jobs.len() {
                bail!(
                    "--job {i}: the study has jobs 0..{} (see --list)",
                    plan.jobs.len() - 1
                );
            }
            plan.run_job(i, progress)?;
        }
        None => {
            let mut worked = 0;
            for i in 0..plan.jobs.len() {
                worked += plan.run_job(i, progress)? as usize;
            }
            println!(
                "study {}: {} of {} jobs run, report {}",
                plan.cfg.name,
                worked,
                plan.jobs.len(),
                out.join("report").join("report.md").display()
            );
        }
    }
    Ok(())
}

/// Empty `dir` but for its run lock, which the caller holds (deleting the lock file would let
/// a second writer lock a new one).
fn clear_except_lock(dir: &Path) -> Result<()> {
    let entries =
        std::fs::read_dir(dir).with_context(|| format!("cannot clear {}", dir.display()))?;
    for e in entries {
        let e = e.with_context(|| format!("cannot clear {}", dir.display()))?;
        if e.file_name() == seqattack_core::runlock::LOCK_FILE {
            continue;
        }
        let p = e.path();
        let r = if e.file_type().is_ok_and(|t| t.is_dir()) {
            std::fs::remove_dir_all(&p)
        } else {
            std::fs::remove_file(&p)
        };
        r.with_context(|| format!("cannot clear {}", p.display()))?;
    }
    Ok(())
}
