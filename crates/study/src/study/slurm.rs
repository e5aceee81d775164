//! The study as Slurm batch jobs ("beyond one machine"): one array job per stage
//! (`--array` over the stage's jobs, each task running `reproduce --job N`), each stage
//! submitted with `--dependency=afterok:` on the stages its jobs need, all sharing the study's
//! output directory (a shared filesystem on a cluster). `submit.sh` submits them in order.
//!
//! Resumable: Slurm sends SIGTERM at preemption and at the time limit; `seqattack` checkpoints
//! a training on SIGTERM and exits 130, and `#SBATCH --requeue` puts a preempted task back in
//! the queue, where `reproduce --job N` resumes it from its checkpoint. A task that ran out of
//! time is not requeued by Slurm: submit its stage again (done jobs are skipped, partial ones
//! resume), or `submit.sh` again for the rest of the study.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

use super::Plan;

/// Settings of the generated scripts.
#[derive(Clone, Debug)]
pub struct SlurmOptions {
    /// `--cpus-per-task` of every task.
    pub cpus: u32,
    /// Extra `#SBATCH` lines, e.g. `--partition=gpu` or `--time=24:00:00`.
    pub extra: Vec<String>,
}

/// One stage's array job.
pub struct StageScript {
    pub stage: &'static str,
    pub path: PathBuf,
    pub jobs: Vec<usize>,
    /// Indices (into the returned list) of the stages it waits for.
    pub after: Vec<usize>,
}

fn abs(p: &Path) -> Result<PathBuf> {
    if p.is_absolute() {
        return Ok(p.to_path_buf());
    }
    Ok(std::env::current_dir()?.join(p))
}

/// `s` single-quoted for bash: nothing inside can end the word or the line.
fn quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', r"'\''"))
}

/// The script-quoting rule: a value written into an `#SBATCH` directive must stay on its
/// line and be read by sbatch as one value. Control characters (a newline would end the
/// directive and make the rest a shell command), `"` and `\\` are refused, and so is `%` where
/// sbatch would expand it as a file-name pattern (`file_name`); a value with a space is
/// double-quoted ([`wrap`]). `what` names the value in the error.
fn directive(what: &str, s: &str, file_name: bool) -> Result<String> {
    let bad = s
        .chars()
        .find(|&c| c.is_control() || c == '"' || c == '\\' || (file_name && c == '%'));
    if let Some(c) = bad {
        anyhow::bail!(
            "{what} {:?} contains {:?}, which cannot be written safely into a Slurm #SBATCH line; use a path without control characters, quotes, backslashes{}",
            s,
            c,
            if file_name { " or %" } else { "" }
        );
    }
    Ok(s.to_string())
}

/// A checked directive value, double-quoted when it holds a space.
fn wrap(s: &str) -> String {
    if s.contains(' ') {
        format!("\"{s}\"")
    } else {
        s.to_string()
    }
}

/// A path as UTF-8, or an error naming it (a script cannot hold other bytes safely).
fn utf8<'p>(what: &str, p: &'p Path) -> Result<&'p str> {
    p.to_str().with_context(|| {
        format!(
            "{what} {} is not valid UTF-8; a Slurm script cannot hold it safely",
            p.display()
        )
    })
}

/// The values every script holds, each checked before anything is written: absolute paths of
/// the binary, the study config and output, the `--slurm` directory, and the directive values
/// of the working directory and the log directory.
struct ScriptValues {
    exe: PathBuf,
    config: PathBuf,
    out: PathBuf,
    dir: PathBuf,
    /// `--chdir`: the working directory.
    cwd_line: String,
    /// The log directory of `--output`.
    logs_line: String,
}

/// Refuse options that cannot make a script: fewer than one CPU, or an extra `#SBATCH` line
/// that is not one option or holds a control character.
fn check_options(opts: &SlurmOptions) -> Result<()> {
    anyhow::ensure!(opts.cpus >= 1, "--slurm-cpus must be at least 1");
    for x in &opts.extra {
        anyhow::ensure!(
            x.starts_with("--") && !x.chars().any(char::is_control),
            "--slurm-sbatch {x:?}: give one sbatch option per flag, without control characters, e.g. --slurm-sbatch=--time=24:00:00"
        );
    }
    Ok(())
}

/// Resolve and check every path that reaches a script ([`ScriptValues`]); `config` and `dir`
/// are made absolute, as is the plan's output.
fn script_values(plan: &Plan, config: &Path, dir: &Path) -> Result<ScriptValues> {
    let exe = std::env::current_exe().context("cannot find the seqattack binary")?;
    let (config, out, dir) = (abs(config)?, abs(&plan.out)?, abs(dir)?);
    let cwd = std::env::current_dir()?;
    let cwd_line = directive(
        "the working directory",
        utf8("the working directory", &cwd)?,
        false,
    )?;
    let logs_line = directive(
        "the --slurm directory",
        utf8("the --slurm directory", &dir.join("logs"))?,
        true,
    )?;
    for (what, p) in [
        ("the seqattack binary", exe.as_path()),
        ("the study config", config.as_path()),
        ("the study output", out.as_path()),
    ] {
        let v = utf8(what, p)?;
        anyhow::ensure!(
            !v.chars().any(char::is_control),
            "{what} {v:?} contains a control character, which would start a new line in a Slurm script; use a path without one"
        );
    }
    Ok(ScriptValues {
        exe,
        config,
        out,
        dir,
        cwd_line,
        logs_line,
    })
}

/// The plan's stages in running order, each with its jobs (a stage's jobs are consecutive).
fn stages(plan: &Plan) -> Vec<(&'static str, Vec<usize>)> {
    let mut stages: Vec<(&'static str, Vec<usize>)> = Vec::new();
    for (i, j) in plan.jobs.iter().enumerate() {
        match stages.last_mut() {
            Some((s, v)) if *s == j.stage => v.push(i),
            _ => stages.push((j.stage, vec![i])),
        }
    }
    stages
}

/// The array job of `stage` (its jobs `jobs`): one task per job, each running
/// `reproduce --job N` under `exec`, so that Slurm's SIGTERM reaches it.
fn stage_script(
    plan: &Plan,
    opts: &SlurmOptions,
    values: &ScriptValues,
    stage: &str,
    jobs: &[usize],
) -> String {
    let list: Vec<String> = jobs.iter().map(|j| j.to_string()).collect();
    let mut s = format!(
        "#!/bin/bash\n\
         # seqattack study '{name}', stage {stage}: jobs {ids} (see `reproduce --list`).\n\
         #SBATCH --job-name=seqattack-{name}-{stage}\n\
         #SBATCH --array=0-{last}\n\
         #SBATCH --cpus-per-task={cpus}\n\
         #SBATCH --output={output}\n\
         #SBATCH --chdir={cwd}\n\
         #SBATCH --requeue\n",
        name = plan.cfg.name,
        ids = list.join(" "),
        last = jobs.len() - 1,
        cpus = opts.cpus,
        output = wrap(&format!("{}/{stage}-%A_%a.out", values.logs_line)),
        cwd = wrap(&values.cwd_line),
    );
    for x in &opts.extra {
        s += &format!("#SBATCH {x}\n");
    }
    s += &format!(
        "JOBS=({})\n\
         # exec: Slurm's SIGTERM (preemption, time limit) reaches seqattack, which checkpoints.\n\
         exec {} reproduce --config {} --out {} --job \"${{JOBS[$SLURM_ARRAY_TASK_ID]}}\" --no-progress\n",
        list.join(" "),
        quote(&values.exe.display().to_string()),
        quote(&values.config.display().to_string()),
        quote(&values.out.display().to_string()),
    );
    s
}

/// `submit.sh`: `sbatch` every stage's script in order, each with `--dependency=afterok:` on
/// the stages it waits for.
fn submit_script(scripts: &[StageScript]) -> String {
    let mut sub = String::from(
        "#!/bin/bash\n\
         # Submit the study's stages in order, each after the stages it needs (afterok).\n\
         set -euo pipefail\n",
    );
    for (k, st) in scripts.iter().enumerate() {
        let dep = if st.after.is_empty() {
            String::new()
        } else {
            let ids: Vec<String> = st.after.iter().map(|a| format!("$S{a}")).collect();
            format!("--dependency=afterok:{} ", ids.join(":"))
        };
        sub += &format!(
            "S{k}=$(sbatch --parsable {dep}{})\necho \"{} -> $S{k}\"\n",
            quote(&st.path.display().to_string()),
            st.stage
        );
    }
    sub
}

/// Write `dir/NN-<stage>.sbatch` per stage and `dir/submit.sh`; `config` is the study config
/// the tasks re-read (its path is made absolute). Tasks run in the current directory
/// (`--chdir`), against which the config's relative paths resolve.
pub fn write_scripts(
    plan: &Plan,
    config: &Path,
    dir: &Path,
    opts: &SlurmOptions,
) -> Result<Vec<StageScript>> {
    check_options(opts)?;
    // Every value that reaches a script is checked before anything is written.
    let values = script_values(plan, config, dir)?;
    let dir = &values.dir;
    std::fs::create_dir_all(dir.join("logs"))
        .with_context(|| format!("cannot create {}", dir.display()))?;
    let stages = stages(plan);
    let stage_of = |job: usize| stages.iter().position(|(_, v)| v.contains(&job));
    let mut scripts = Vec::new();
    for (k, (stage, jobs)) in stages.iter().enumerate() {
        let mut after: Vec<usize> = jobs
            .iter()
            .flat_map(|&j| plan.jobs[j].deps.iter().filter_map(|&d| stage_of(d)))
            .filter(|&s| s != k)
            .collect();
        after.sort();
        after.dedup();
        let path = dir.join(format!("{k:02}-{stage}.sbatch"));
        seqattack_core::output::write_named(&path, stage_script(plan, opts, &values, stage, jobs))?;
        scripts.push(StageScript {
            stage,
            path,
            jobs: jobs.clone(),
            after,
        });
    }
    seqattack_core::output::write_named(dir.join("submit.sh"), submit_script(&scripts))?;
    for p in scripts
        .iter()
        .map(|s| s.path.clone())
        .chain([dir.join("submit.sh")])
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o755))?;
    }
    Ok(scripts)
}
