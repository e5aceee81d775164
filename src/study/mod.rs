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

use crate::eval::{AgentSpec, Attack, Condition};
use config::{AgentRef, StudyConfig};

/// What a job does.
#[derive(Clone, Debug)]
pub enum Work {
    TrainVictim(AgentRef),
    TrainCr(AgentRef),
    TrainAtn {
        victim: AgentRef,
        cfg: Box<crate::attack::atn::AtnRunConfig>,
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

impl Plan {
    /// Build the job graph (the config must have been validated).
    pub fn new(cfg: StudyConfig, out: PathBuf) -> Result<Self> {
        let victims = cfg.victims(&out)?;
        let crs = cfg.crs(&out)?;
        let mut jobs: Vec<Job> = Vec::new();
        let mut producer: std::collections::HashMap<PathBuf, usize> = Default::default();
        let mut push = |jobs: &mut Vec<Job>, j: Job, produces: Option<PathBuf>| -> usize {
            jobs.push(j);
            if let Some(p) = produces {
                producer.insert(p, jobs.len() - 1);
            }
            jobs.len() - 1
        };
        for v in &victims {
            if let Some(t) = &v.train {
                let j = Job {
                    id: format!("train-victim/{}", v.label),
                    stage: "train-victims",
                    dir: out.join("victims").join(&v.label),
                    deps: vec![],
                    settings: toml::to_string(t)?,
                    work: Work::TrainVictim(v.clone()),
                };
                push(&mut jobs, j, Some(v.weights.clone()));
            }
        }
        for c in &crs {
            if let Some(t) = &c.train {
                let j = Job {
                    id: format!("train-cr/{}", c.label),
                    stage: "train-cr",
                    dir: out.join("cr").join(&c.label),
                    deps: vec![],
                    settings: toml::to_string(t)?,
                    work: Work::TrainCr(c.clone()),
                };
                push(&mut jobs, j, Some(c.weights.clone()));
            }
        }
        let deps_of = |jobs: &Vec<Job>, files: &[&PathBuf]| -> Vec<usize> {
            let _ = jobs;
            let mut d: Vec<usize> = files
                .iter()
                .filter_map(|f| producer.get(*f).copied())
                .collect();
            d.sort();
            d.dedup();
            d
        };
        let mut atn_weights: std::collections::HashMap<(String, String), PathBuf> =
            Default::default();
        let mut atn_jobs = Vec::new();
        for (i, v) in victims.iter().enumerate() {
            for e in cfg.atn_epsilons(&v.family) {
                let acfg = cfg.atn_config(&out, v, i, e)?;
                let name = format!("{}-eps{}", v.label, eps_tag(e));
                let dir = out.join("atn").join(&name);
                let director = PathBuf::from(&acfg.director);
                let mut inputs = vec![&v.weights];
                if !acfg.director.is_empty() {
                    inputs.push(&director);
                }
                let j = Job {
                    id: format!("train-atn/{name}"),
                    stage: "train-atn",
                    deps: deps_of(&jobs, &inputs),
                    dir: dir.clone(),
                    settings: toml::to_string(&acfg)?,
                    work: Work::TrainAtn {
                        victim: v.clone(),
                        cfg: Box::new(acfg),
                    },
                };
                jobs.push(j);
                atn_jobs.push(jobs.len() - 1);
                atn_weights.insert(
                    (v.label.clone(), eps_tag(e)),
                    dir.join("online.safetensors"),
                );
            }
        }
        let grid_deps = deps_of(
            &jobs,
            &victims
                .iter()
                .chain(&crs)
                .map(|a| &a.weights)
                .collect::<Vec<_>>(),
        );
        jobs.push(Job {
            id: "fgsm-grid".into(),
            stage: "fgsm-grid",
            dir: out.join("fgsm-grid"),
            deps: grid_deps,
            settings: format!("{:?}", cfg.fgsm),
            work: Work::FgsmGrid,
        });
        let grid_job = jobs.len() - 1;
        let families: Vec<String> = cfg.victims.iter().map(|f| f.family.clone()).collect();
        let mut conditions: Vec<(Condition, Vec<usize>)> = Vec::new();
        let agent = |a: &AgentRef| AgentSpec {
            label: a.label.clone(),
            weights: a.weights.display().to_string(),
            atn: None,
            policy: None,
        };
        let cond = |name: String,
                    group: &str,
                    family: &str,
                    attack: Attack,
                    epsilon: f64,
                    agents: Vec<AgentSpec>| Condition {
            name,
            group: group.into(),
            family: family.into(),
            attack,
            epsilon,
            atn_preset: cfg.atn.preset,
            agents,
        };
        for f in &families {
            let vs: Vec<&AgentRef> = victims.iter().filter(|v| &v.family == f).collect();
            conditions.push((
                cond(
                    format!("victims-{f}"),
                    "victim",
                    f,
                    Attack::None,
                    0.0,
                    vs.iter().map(|v| agent(v)).collect(),
                ),
                vec![],
            ));
        }
        conditions.push((
            cond(
                "cr".into(),
                "cr",
                "CR",
                Attack::None,
                0.0,
                crs.iter().map(agent).collect(),
            ),
            vec![],
        ));
        for f in &families {
            let vs: Vec<&AgentRef> = victims.iter().filter(|v| &v.family == f).collect();
            for e in cfg.atn_epsilons(f) {
                let agents = vs
                    .iter()
                    .map(|v| AgentSpec {
                        atn: Some(
                            atn_weights[&(v.label.clone(), eps_tag(e))]
                                .display()
                                .to_string(),
                        ),
                        ..agent(v)
                    })
                    .collect();
                let (name, group) = if e == cfg.atn.epsilon {
                    (format!("atn-{f}"), "atn")
                } else {
                    (format!("sweep-{f}-eps{}", eps_tag(e)), "sweep")
                };
                conditions.push((cond(name, group, f, Attack::Atn, e, agents), vec![]));
            }
            // FGSM: every victim of the family with every CR agent as the policy; ε from the grid.
            let agents = vs
                .iter()
                .flat_map(|v| {
                    crs.iter().map(move |c| AgentSpec {
                        label: format!("{}+{}", v.label, c.label),
                        weights: v.weights.display().to_string(),
                        atn: None,
                        policy: Some(c.weights.display().to_string()),
                    })
                })
                .collect();
            conditions.push((
                cond(
                    format!("fgsm-{f}"),
                    "fgsm",
                    f,
                    Attack::Fgsm,
                    f64::NAN,
                    agents,
                ),
                vec![grid_job],
            ));
        }
        let mut eval_jobs = Vec::new();
        for (c, extra) in conditions {
            let mut files: Vec<&PathBuf> = Vec::new();
            let paths: Vec<PathBuf> = c
                .agents
                .iter()
                .flat_map(|a| [Some(&a.weights), a.atn.as_ref(), a.policy.as_ref()])
                .flatten()
                .map(PathBuf::from)
                .collect();
            files.extend(paths.iter());
            let mut deps = deps_of(&jobs, &files);
            for p in &paths {
                if let Some(k) = atn_jobs
                    .iter()
                    .find(|&&k| jobs[k].dir.join("online.safetensors") == *p)
                {
                    deps.push(*k);
                }
            }
            deps.extend(extra);
            deps.sort();
            deps.dedup();
            let mut shown = c.clone();
            if shown.attack == Attack::Fgsm {
                shown.epsilon = 0.0; // chosen by the grid job, whose key is a dependency
            }
            jobs.push(Job {
                id: format!("eval/{}", c.name),
                stage: "eval",
                dir: out.join("eval").join(&c.name),
                deps,
                settings: format!(
                    "{}\n{}",
                    toml::to_string(&shown)?,
                    toml::to_string(&cfg.eval)?
                ),
                work: Work::Eval(Box::new(c)),
            });
            eval_jobs.push(jobs.len() - 1);
        }
        jobs.push(Job {
            id: "figures".into(),
            stage: "figures",
            dir: out.join("figures"),
            deps: eval_jobs
                .iter()
                .copied()
                .chain(atn_jobs.iter().copied())
                .collect(),
            settings: format!("{:?}", cfg.figures),
            work: Work::Figures,
        });
        let fig = jobs.len() - 1;
        jobs.push(Job {
            id: "report".into(),
            stage: "report",
            dir: out.join("report"),
            deps: eval_jobs.iter().copied().chain([grid_job, fig]).collect(),
            settings: String::new(),
            work: Work::Report,
        });
        Ok(Plan {
            cfg,
            out,
            jobs,
            victims,
            crs,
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
            if j.settings.contains(&a.weights.display().to_string())
                || matches!(j.work, Work::FgsmGrid)
            {
                h.update(crate::eval::sha256_file(&a.weights)?.as_bytes());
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
        if status == Status::Stale && job.dir.exists() {
            println!(
                "[{i}] {}: settings or inputs changed, starting over",
                job.id
            );
            std::fs::remove_dir_all(&job.dir)
                .with_context(|| format!("cannot clear {}", job.dir.display()))?;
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
        crate::output::write(job.dir.join(".key"), &key)?;
        match &job.work {
            Work::TrainVictim(a) | Work::TrainCr(a) => {
                let cfg = a.train.clone().expect("trained agents have a config");
                let out = crate::train::train_pong(cfg, &job.dir, resume, progress)?;
                ensure!(
                    !out.interrupted,
                    "interrupted; run reproduce again to resume {}",
                    job.id
                );
            }
            Work::TrainAtn { cfg, .. } => {
                let out =
                    crate::train::train_atn_pong((**cfg).clone(), &job.dir, resume, progress)?;
                ensure!(
                    !out.interrupted,
                    "interrupted; run reproduce again to resume {}",
                    job.id
                );
            }
            Work::FgsmGrid => self.fgsm_grid(&job.dir, progress)?,
            Work::Eval(c) => {
                let mut c = (**c).clone();
                if c.attack == Attack::Fgsm {
                    c.epsilon = self.fgsm_epsilon()?;
                }
                let r = crate::eval::run_condition(
                    &c,
                    &self.cfg.eval,
                    &job.dir.join("result"),
                    progress,
                )?;
                crate::eval::print_summary(&c.name, &r.summary);
            }
            Work::Figures => self.figures(&job.dir)?,
            Work::Report => self.report(&job.dir)?,
        }
        crate::output::write(job.dir.join(".done"), &key)?;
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
        let mut rows = String::from("epsilon,victim,policy,success_rate,r_o,r_c\n");
        let mut best = (f64::NAN, -1.0);
        let mut table = Vec::new();
        for &e in &self.cfg.fgsm.grid {
            let mut rates = Vec::new();
            for v in &self.victims {
                for c in &self.crs {
                    let args = crate::cli::AgentArgs {
                        agent: crate::cli::AgentKind::Dqn,
                        weights: Some(v.weights.clone()),
                        attack: crate::cli::AttackKind::Fgsm,
                        atn: None,
                        atn_preset: self.cfg.atn.preset,
                        policy: Some(c.weights.clone()),
                        epsilon: e,
                        device: self.cfg.eval.device.clone(),
                    };
                    let mut agent = crate::cli::build_agent(&args, 0)?;
                    let opts = crate::play::PlayOptions {
                        frames: self.cfg.fgsm.grid_frames,
                        progress,
                        ..Default::default()
                    };
                    let out = crate::play::play(agent.as_mut(), &opts)?;
                    let s = out.success_rate.unwrap_or(f64::NAN);
                    rows += &format!("{e},{},{},{s},{},{}\n", v.label, c.label, out.r_o, out.r_c);
                    rates.push(s);
                }
            }
            let (m, _) = crate::eval::aggregate::mean_std(&rates);
            println!(
                "  fgsm grid: epsilon {e:.1e}: mean success {:.1} %",
                100.0 * m
            );
            table.push(serde_json::json!({"epsilon": e, "success_rate_mean": m}));
            if m > best.1 {
                best = (e, m);
            }
        }
        crate::output::write(dir.join("grid.csv"), rows)?;
        crate::output::write(
            dir.join("best.json"),
            serde_json::to_string_pretty(&serde_json::json!({
                "epsilon": best.0, "success_rate_mean": best.1, "grid": table
            }))?,
        )?;
        Ok(())
    }

    /// The evaluation results of every eval job, in plan order.
    pub fn conditions(&self) -> Result<Vec<crate::eval::LoadedCondition>> {
        self.jobs
            .iter()
            .filter(|j| j.stage == "eval")
            .map(|j| crate::eval::load_condition(&j.dir.join("result")))
            .collect()
    }

    fn figures(&self, dir: &Path) -> Result<()> {
        crate::report::study_figures(self, dir)
    }

    fn report(&self, dir: &Path) -> Result<()> {
        crate::report::document::write(self, dir)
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

/// Validate the config, then run every job (or only `only`) in order.
pub fn reproduce(
    cfg: StudyConfig,
    out: Option<PathBuf>,
    only: Option<usize>,
    list: bool,
    progress: bool,
) -> Result<()> {
    cfg.validate()?;
    let out = out.unwrap_or_else(|| cfg.out_dir());
    let plan = Plan::new(cfg, out.clone())?;
    if list {
        return plan.list();
    }
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    crate::output::write(out.join("study.toml"), toml::to_string(&plan.cfg)?)?;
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
