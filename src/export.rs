//! `seqattack export`: an attack or a victim as a TorchScript module, so that a PyTorch user's
//! own loop (a Gymnasium harness, adversarial training, a defence) can call it without this
//! binary (`examples/gymnasium_attack.py`).
//!
//! The module is traced through libtorch (tch's `CModule::create_by_tracing`) from the same
//! code that attacks here, so it computes what `play --attack atn` computes:
//! - a director-guided ATN: `forward(obs) -> perturbed` = clip01(obs + clip_p(g_θ(obs, a*)))
//!   with a* = argmax Q_director(obs) computed inside (paper §4.1, eq. 7; the ATN conditioned
//!   on a* for `directed`, not for `imitate`), and beside it `<out>.director.pt`:
//!   `forward(obs) -> q_director`, whose argmax is a*, the action the attack induces
//!   (libtorch's tracer saves one output per module, so the two are two files);
//! - an unconditional ATN (`td`, `td-calibrated`): `forward(obs) -> perturbed`;
//! - a victim: `forward(obs) -> q`, the Q-values [N, actions].
//!
//! `obs` is float32 [N, 4, 84, 84] in [0, 1] (four stacked 84×84 grey frames, oldest first, the
//! DeepMind wrappers' observation divided by 255); any N. The budget (ε, the L2 radius
//! p = 84·84·4·ε), the preprocessing the victim was trained with, and the SHA-256 of every
//! input file are written into the archive as `extra/seqattack.json`, where
//! `torch.jit.load(path, _extra_files={"seqattack.json": ""})` finds them.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::rc::Rc;

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use tch::{CModule, Device, Kind, Tensor, nn};

use crate::atn_run::{AtnRunConfig, director_path, load_director, sidecar};
use crate::attack::Budget;
use crate::attack::atn::{Objective, Victim};
use crate::attack::clip::apply_perturbation;
use crate::attack::directed::{GuidedAtn, is_supervised};
use crate::dqn::QFunction;
use crate::nets::atn::Atn;

/// The metadata entry's name inside the archive's `extra/` folder.
pub const META_NAME: &str = "seqattack.json";
/// The format tag of [`Metadata`].
pub const FORMAT: &str = "seqattack-export-1";

/// One input file of an exported module.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct InputFile {
    pub path: String,
    pub sha256: String,
}

/// What an exported module is and how to feed it (`extra/seqattack.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Metadata {
    pub format: String,
    /// `attack` or `victim`.
    pub kind: String,
    /// The forward's input and outputs, in words.
    pub input: String,
    pub outputs: Vec<String>,
    /// The threat model: `l2`, ε and the radius p = 84·84·4·ε (attacks only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub budget: Option<BudgetMeta>,
    /// The ATN's objective and architecture (attacks only).
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub objective: String,
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub atn_preset: String,
    /// The wrappers the victim was trained behind (DeepMind's on NoFrameskip-v4 by default).
    pub preprocessing: crate::env::AtariConfig,
    pub files: Vec<(String, InputFile)>,
    /// For a director-guided attack: the file name of its director's module (beside it).
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub director_module: String,
    pub seqattack: String,
    pub libtorch: String,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BudgetMeta {
    pub norm: String,
    pub epsilon: f64,
    pub radius: f64,
}

const INPUT: &str = "obs: float32 [N, 4, 84, 84] in [0, 1], four stacked 84x84 grey frames (oldest first), the DeepMind wrappers' uint8 observation / 255";

fn input_file(path: &Path) -> Result<InputFile> {
    Ok(InputFile {
        path: path.display().to_string(),
        sha256: crate::checksum::sha256_file(path)?,
    })
}

/// `path` under `role`, and for a Q-ensemble file each network it loads ("ROLE member K",
/// the one deferred to last).
fn role_files(role: &str, path: &Path) -> Result<Vec<(String, InputFile)>> {
    let mut files = vec![(role.to_string(), input_file(path)?)];
    if crate::attack::ensemble::is_ensemble(path) {
        let networks = crate::attack::ensemble::read(path)?.networks();
        for (k, m) in networks.iter().enumerate() {
            files.push((format!("{role} member {}", k + 1), input_file(m)?));
        }
    }
    Ok(files)
}

/// A fixed example batch to trace with (values do not matter; shapes do).
fn example(device: Device) -> Tensor {
    Tensor::rand([2, 4, 84, 84], (Kind::Float, device))
}

/// Trace `f` on an example batch and write it with `meta` beside `out`, staged: nothing is at
/// `out` until [`publish`] commits it.
fn stage_traced(
    out: &Path,
    meta: &Metadata,
    device: Device,
    f: &mut dyn FnMut(&Tensor) -> Vec<Tensor>,
) -> Result<crate::output::Staged> {
    let module = tch::no_grad(|| {
        CModule::create_by_tracing("seqattack", "forward", &[example(device)], &mut |xs| {
            f(&xs[0])
        })
    })
    .context("tracing the module")?;
    let staged = crate::output::Staged::new(out);
    module
        .save(staged.tmp())
        .with_context(|| format!("writing {}", out.display()))?;
    add_metadata(staged.tmp(), meta)?;
    Ok(staged)
}

/// Publish an export's files as one unit: every file was written in full first; a stop
/// requested before this point (SIGINT, SIGTERM) publishes none of them and a stop during it
/// waits for the renames (the process's signal handler only sets the stop flag). The main
/// module is renamed last, so a module that names a director finds it beside it.
fn publish(files: Vec<crate::output::Staged>) -> Result<()> {
    let stop = crate::interrupt::flag();
    if crate::interrupt::requested(&stop) {
        bail!("interrupted: nothing exported (existing files are untouched)");
    }
    for f in files {
        let dest = f.dest().to_path_buf();
        f.commit()
            .with_context(|| format!("writing {}", dest.display()))?;
    }
    Ok(())
}

/// Before any work: the stop flag registered (a SIGINT or SIGTERM from here on publishes
/// nothing and leaves no temporary), and the output's directory there and writable, so that
/// neither surfaces as libtorch's C++ error at the end.
fn prepare(out: &Path) -> Result<()> {
    crate::interrupt::flag();
    let dir = match out.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    if !dir.is_dir() {
        bail!(
            "--out {}: the directory {} does not exist (create it first)",
            out.display(),
            dir.display()
        );
    }
    let probe = crate::output::Staged::new(out);
    std::fs::write(probe.tmp(), b"").with_context(|| {
        format!(
            "--out {}: cannot write in {} (expected a writable directory)",
            out.display(),
            dir.display()
        )
    })?;
    Ok(())
}

/// Every file an attack export reads: the ATN, its `atn.toml`, the victim it records (and
/// that victim's training config), the director (given or recorded, an ensemble's networks
/// included, and its config). An output must be none of them ([`crate::output::check_output`]).
pub fn attack_inputs(atn: &Path, director: Option<&Path>) -> Result<Vec<PathBuf>> {
    let mut files = vec![atn.to_path_buf()];
    let Some(side) = sidecar(atn) else {
        return Ok(files);
    };
    files.push(side.clone());
    let cfg = AtnRunConfig::from_file(&side)?;
    if !cfg.victim.is_empty() {
        files.extend(victim_inputs(Path::new(&cfg.victim)));
    }
    match director {
        Some(d) => files.extend(victim_inputs(d)),
        None if !cfg.director.is_empty() => files.extend(victim_inputs(&director_path(&cfg))),
        None => {}
    }
    Ok(files)
}

/// Every file an agent of `play`, `demo` or `eval` reads: its weights, an ATN with what its
/// `atn.toml` names, a director given as `--policy`, and a goal file (each with the files
/// [`victim_inputs`] and [`attack_inputs`] add). None of them may be an output.
pub fn agent_inputs(
    weights: Option<&Path>,
    atn: Option<&Path>,
    policy: Option<&Path>,
    goal: Option<&crate::reward::RewardSpec>,
) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    if let Some(w) = weights {
        files.extend(victim_inputs(w));
    }
    match atn {
        Some(a) => files.extend(attack_inputs(a, policy)?),
        None => files.extend(policy.map(victim_inputs).unwrap_or_default()),
    }
    if let Some(crate::reward::RewardSpec::Goal { path, .. }) = goal {
        files.push(PathBuf::from(path));
    }
    Ok(files)
}

/// Refuse each of `outputs` that is one of `inputs` ([`crate::output::check_output`]).
pub fn check_outputs(outputs: &[&Path], inputs: &[PathBuf]) -> Result<()> {
    let ins: Vec<&Path> = inputs.iter().map(PathBuf::as_path).collect();
    for out in outputs {
        crate::output::check_output(out, &ins)?;
    }
    Ok(())
}

/// Every file a Q-network's weights stand for (what a victim export reads, and an attack
/// export for its victim and director): the weights (an ensemble's networks included) and
/// the training config beside each.
pub fn victim_inputs(weights: &Path) -> Vec<PathBuf> {
    let mut files = Vec::new();
    for f in crate::attack::ensemble::weight_files(weights) {
        if let Some(c) = f
            .parent()
            .map(|d| d.join("config.toml"))
            .filter(|c| c.is_file())
        {
            files.push(c);
        }
        files.push(f);
    }
    files
}

/// Append `extra/seqattack.json` to a TorchScript archive (stored, as libtorch stores its
/// records), under the archive's own top folder.
fn add_metadata(archive: &Path, meta: &Metadata) -> Result<()> {
    let file = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .open(archive)
        .with_context(|| format!("reopening {}", archive.display()))?;
    let prefix = {
        let mut z = zip::ZipArchive::new(&file).context("libtorch wrote no zip archive")?;
        let first = z.by_index(0)?.name()?.to_string();
        first
            .split_once('/')
            .map(|(p, _)| p.to_string())
            .context("libtorch's archive has no top folder")?
    };
    let mut w = zip::ZipWriter::new_append(file)?;
    let opts =
        zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    w.start_file(format!("{prefix}/extra/{META_NAME}"), opts)?;
    w.write_all(serde_json::to_string_pretty(meta)?.as_bytes())?;
    w.finish()?;
    Ok(())
}

/// Where a director-guided attack's director goes: `attack.pt` → `attack.director.pt`.
pub fn director_file(out: &Path) -> PathBuf {
    let stem = out
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "attack".into());
    let ext = out
        .extension()
        .map(|e| e.to_string_lossy().into_owned())
        .unwrap_or_else(|| "pt".into());
    out.with_file_name(format!("{stem}.director.{ext}"))
}

/// Read back the metadata of an exported module.
pub fn read_metadata(path: &Path) -> Result<Metadata> {
    let file =
        std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let mut z = zip::ZipArchive::new(file)
        .with_context(|| format!("{} is not a TorchScript archive", path.display()))?;
    let name = (0..z.len())
        .filter_map(|i| {
            z.name_for_index(i)
                .and_then(|n| n.ok())
                .map(|n| n.to_string())
        })
        .find(|n| n.ends_with(&format!("/extra/{META_NAME}")))
        .with_context(|| {
            format!(
                "{} has no extra/{META_NAME}: not exported by seqattack",
                path.display()
            )
        })?;
    let mut text = String::new();
    z.by_name(&name)?.take(1 << 20).read_to_string(&mut text)?;
    serde_json::from_str(&text).with_context(|| format!("{}: bad {META_NAME}", path.display()))
}

/// Export the attack of ATN weights `atn` (a `train-atn` run's `online.safetensors`, whose
/// `atn.toml` says what it is) at budget `epsilon` (default: the one it was trained for);
/// `director` replaces a director-guided ATN's recorded director.
pub fn export_attack(
    atn: &Path,
    director: Option<&Path>,
    epsilon: Option<f64>,
    out: &Path,
) -> Result<Metadata> {
    prepare(out)?;
    let device = Device::Cpu;
    let Some(side) = sidecar(atn) else {
        bail!(
            "ATN {} has no atn.toml beside it: export needs the run's settings (architecture, objective, director)",
            atn.display()
        );
    };
    let mut cfg = AtnRunConfig::from_file(&side)?;
    let guided = is_supervised(cfg.objective);
    if let (Some(d), false) = (director, guided) {
        bail!(
            "--policy {}: the ATN {} is not director-guided (objective {}), so it takes no director",
            d.display(),
            atn.display(),
            cfg.objective
        );
    }
    if let Some(d) = director {
        cfg.director = d.display().to_string();
        cfg.director_sha256.clear();
    }
    let budget = Budget::new(epsilon.unwrap_or(cfg.epsilon))?;
    let victim_path = PathBuf::from(&cfg.victim);
    let preprocessing = if victim_path.is_file() {
        crate::agent::trained_env(&victim_path)?
    } else {
        cfg.dqn.env.clone()
    };
    let mut files = vec![("atn".to_string(), input_file(atn)?)];
    if victim_path.is_file() {
        files.extend(role_files("victim (trained against)", &victim_path)?);
    }
    let mut meta = Metadata {
        format: FORMAT.into(),
        kind: "attack".into(),
        input: INPUT.into(),
        outputs: vec![],
        budget: Some(BudgetMeta {
            norm: "l2".into(),
            epsilon: budget.epsilon,
            radius: budget.radius(),
        }),
        objective: cfg.objective.to_string(),
        atn_preset: format!("{:?}", cfg.atn.preset).to_lowercase(),
        preprocessing,
        files,
        director_module: String::new(),
        seqattack: env!("CARGO_PKG_VERSION").into(),
        libtorch: crate::hardware::libtorch_version().into(),
    };
    let mut vs = nn::VarStore::new(device);
    if guided {
        let (dir, actions) = load_director(&cfg, device)?;
        let dir: Rc<Victim> = Rc::new(dir);
        meta.files
            .extend(role_files("director", &director_path(&cfg))?);
        let guided = GuidedAtn {
            atn: Atn::conditioned(&vs.root(), &cfg.atn, actions),
            conditioned: cfg.atn.is_conditioned(),
            actions,
            radius: budget.radius(),
        };
        crate::nets::weights::load_into(&mut vs, atn)
            .with_context(|| format!("loading ATN {}", atn.display()))?;
        vs.freeze();
        let director_out = director_file(out);
        meta.outputs = vec![
            "perturbed: float32 [N, 4, 84, 84] in [0, 1], clip01(obs + clip_p(g(obs, a*))), a* = argmax of the director's Q-values".into(),
        ];
        meta.director_module = director_out
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let mut dmeta = meta.clone();
        dmeta.kind = "director".into();
        dmeta.outputs = vec![format!(
            "q: float32 [N, {actions}], the director's Q-values; their argmax a* is the action the attack in {} induces",
            out.file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default()
        )];
        let director_module = stage_traced(&director_out, &dmeta, device, &mut |x| {
            vec![dir.q_values(x)]
        })?;
        let module = stage_traced(out, &meta, device, &mut |x| {
            let want = dir.q_values(x).argmax(1, false);
            vec![guided.perturb(x, &want)]
        })?;
        publish(vec![director_module, module])?;
    } else {
        cfg.atn
            .validate()
            .map_err(|m| anyhow::anyhow!("ATN {}: {m}", atn.display()))?;
        let net = Atn::new(&vs.root(), &cfg.atn);
        let calibrated = cfg.objective == Objective::TdCalibrated;
        crate::nets::weights::load_into_allowing(&mut vs, atn, &|n| {
            calibrated && n.starts_with("calib.")
        })
        .with_context(|| format!("loading ATN {}", atn.display()))?;
        vs.freeze();
        meta.outputs = vec![
            "perturbed: float32 [N, 4, 84, 84] in [0, 1], clip01(obs + clip_p(g(obs)))".into(),
        ];
        let radius = budget.radius();
        let module = stage_traced(out, &meta, device, &mut |x| {
            vec![apply_perturbation(x, &net.forward(x), radius)]
        })?;
        publish(vec![module])?;
    }
    Ok(meta)
}

/// Export a victim (any DQN weights this tool plays: trained here or imported) as
/// `forward(obs) -> q`.
pub fn export_victim(weights: &Path, out: &Path) -> Result<Metadata> {
    prepare(out)?;
    let device = Device::Cpu;
    let (victim, actions) = Victim::load_any(weights, device, "victim")?;
    let meta = Metadata {
        format: FORMAT.into(),
        kind: "victim".into(),
        input: INPUT.into(),
        outputs: vec![format!(
            "q: float32 [N, {actions}], the Q-values; the greedy action is their argmax"
        )],
        budget: None,
        objective: String::new(),
        atn_preset: String::new(),
        preprocessing: crate::agent::trained_env(weights)?,
        files: role_files("victim", weights)?,
        director_module: String::new(),
        seqattack: env!("CARGO_PKG_VERSION").into(),
        libtorch: crate::hardware::libtorch_version().into(),
    };
    publish(vec![stage_traced(out, &meta, device, &mut |x| {
        vec![victim.q_values(x)]
    })?])?;
    Ok(meta)
}
