//! Bring your own victim: convert a DQN trained with CleanRL (`dqn_atari.py`) or
//! Stable-Baselines3 (`DQN("CnnPolicy")`) into our safetensors, so every command attacks it.
//!
//! Both save the Nature DQN of Mnih et al. (2015) with PyTorch's `torch.save` (a zip archive
//! whose `data.pkl` names the tensors and `data/<key>` holds their bytes); SB3 wraps it in
//! its own zip as `policy.pth`. The pickle is read by [`pickle`], a restricted reader that
//! accepts only tensors and dicts and never runs anything (what `weights_only=True` promises
//! in PyTorch). Each tensor is mapped by name onto our [`crate::QNet`]; a missing
//! tensor, one left over, another number of actions, a dueling head or another torso is an
//! error naming the tensor.
//!
//! The converted file records in its safetensors metadata where each tensor came from and
//! the preprocessing its codebase trained with ([`Preprocess`]); `play`, `eval`, `sweep` and
//! `train-atn` read it and play the victim with those wrappers ([`preprocess_of`]).
//!
//! | | CleanRL `dqn_atari.py` | SB3 `AtariWrapper` + `VecFrameStack` | ours |
//! |---|---|---|---|
//! | env | `*NoFrameskip-v4` | `*NoFrameskip-v4` | `PongNoFrameskip-v4` |
//! | NoopReset / MaxAndSkip / FireReset | 30 / 4, max of last two / yes | same | same |
//! | grey + resize | `ResizeObservation(84)` (cv2 INTER_AREA on RGB), then `GrayScaleObservation` (cv2) | `WarpFrame`: cv2 grey, then INTER_AREA | both orders, bit-exact to cv2 |
//! | EpisodicLife | yes | yes (`terminal_on_life_loss`) | no: Pong has no lives, so it never fires |
//! | stack | 4, oldest first, channels first | 4, channels last, transposed to first | 4, oldest first |
//! | scaling | x / 255 in `forward` | x / 255 (`normalize_images`) | x / 255 |
//!
//! Not reproduced, and refused rather than imitated: `ALE/*-v5` environments (sticky actions
//! with p = 0.25, ALE-internal frame skip without max-pooling, full action space option).

pub mod pickle;

use std::collections::{BTreeMap, HashMap, HashSet};
use std::io::Read;
use std::path::Path;

use serde::{Deserialize, Serialize};
use tch::Tensor;

pub use seqattack_core::env::Preprocess;

#[derive(Debug, thiserror::Error)]
pub enum ImportError {
    #[error("cannot read checkpoint {path}: {msg}")]
    Read { path: String, msg: String },
    #[error(
        "{path} is not a torch.save zip archive ({msg}); expected a checkpoint saved by PyTorch >= 1.6 (CleanRL: the .cleanrl_model file; SB3: the model .zip)"
    )]
    NotTorchZip { path: String, msg: String },
    #[error("{path}")]
    Pickle {
        path: String,
        #[source]
        source: pickle::PickleError,
    },
    #[error("{path}: tensor '{name}': {msg}")]
    Tensor {
        path: String,
        name: String,
        msg: String,
    },
    #[error("{path}: {msg}")]
    Architecture { path: String, msg: String },
    #[error("environment {0}: {1}")]
    Env(String, String),
}

/// Which codebase saved the checkpoint.
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Source {
    /// CleanRL `dqn_atari.py` (`torch.save(q_network.state_dict())`).
    Cleanrl,
    /// Stable-Baselines3 `DQN` saved with `model.save()` (a zip with `policy.pth`).
    Sb3,
}

impl std::fmt::Display for Source {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Source::Cleanrl => "cleanrl",
            Source::Sb3 => "sb3",
        })
    }
}

impl Source {
    /// Their tensor name prefix for each of our layers (weights and biases follow).
    fn layers(self) -> [(&'static str, &'static str); 5] {
        match self {
            Source::Cleanrl => [
                ("c1", "network.0"),
                ("c2", "network.2"),
                ("c3", "network.4"),
                ("fc", "network.7"),
                ("out", "network.9"),
            ],
            Source::Sb3 => [
                ("c1", "q_net.features_extractor.cnn.0"),
                ("c2", "q_net.features_extractor.cnn.2"),
                ("c3", "q_net.features_extractor.cnn.4"),
                ("fc", "q_net.features_extractor.linear.0"),
                ("out", "q_net.q_net.0"),
            ],
        }
    }

    /// The preprocessing the codebase's Atari setup applies.
    pub fn preprocess(self) -> Preprocess {
        match self {
            Source::Cleanrl => Preprocess::ResizeThenGrey,
            Source::Sb3 => Preprocess::GreyThenResize,
        }
    }

    /// Tensors the file may hold that the victim does not need (SB3's target network).
    fn ignorable(self, name: &str) -> bool {
        matches!(self, Source::Sb3) && name.starts_with("q_net_target.")
    }
}

/// What `import` did: for each of our tensors, where it came from.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Manifest {
    pub source: Source,
    pub checkpoint: String,
    pub checkpoint_sha256: String,
    pub env_id: String,
    pub preprocess: Preprocess,
    /// Ours ← theirs, with the shape.
    pub tensors: Vec<(String, String, Vec<i64>)>,
    /// Tensors of the file left out on purpose (e.g. SB3's target network).
    pub ignored: Vec<String>,
}

/// Metadata keys of a converted file.
pub const META_MANIFEST: &str = "seqattack.import";
pub const META_PREPROCESS: &str = "seqattack.preprocess";

/// Our shapes for the Nature DQN with `actions` outputs (non-dueling).
fn our_shapes(actions: i64) -> BTreeMap<&'static str, Vec<i64>> {
    BTreeMap::from([
        ("c1.weight", vec![32, 4, 8, 8]),
        ("c1.bias", vec![32]),
        ("c2.weight", vec![64, 32, 4, 4]),
        ("c2.bias", vec![64]),
        ("c3.weight", vec![64, 64, 3, 3]),
        ("c3.bias", vec![64]),
        ("fc.weight", vec![512, 3136]),
        ("fc.bias", vec![512]),
        ("out.weight", vec![actions, 512]),
        ("out.bias", vec![actions]),
    ])
}

/// Check that `env_id` is one whose wrappers we reproduce.
fn check_env(env_id: &str) -> Result<(), ImportError> {
    if env_id == "PongNoFrameskip-v4" {
        return Ok(());
    }
    let why = if env_id.contains("-v5") || env_id.starts_with("ALE/") {
        "ALE v5 environments use sticky actions (repeat_action_probability = 0.25) and frame skipping inside ALE without max-pooling, which seqattack does not reproduce; attack a victim trained on PongNoFrameskip-v4"
    } else {
        "seqattack plays Pong only (PongNoFrameskip-v4)"
    };
    Err(ImportError::Env(env_id.into(), why.into()))
}

/// Largest checkpoint file `import` reads (a Nature DQN's is about 7 MB, an SB3 zip 30 MB).
pub const MAX_CHECKPOINT_BYTES: u64 = 512 << 20;
/// Largest uncompressed entry of a zip archive read (`data.pkl`, a tensor's storage,
/// SB3's `policy.pth`), whatever size the archive declares.
pub const MAX_ENTRY_BYTES: u64 = 256 << 20;
/// Most bytes read out of one archive's entries together.
pub const MAX_ARCHIVE_BYTES: u64 = 512 << 20;
/// Most elements of one tensor (the Nature DQN's largest has 1 605 632).
pub const MAX_TENSOR_ELEMENTS: u64 = 64 << 20;
/// Most elements of all tensors of a state dict together.
pub const MAX_TOTAL_ELEMENTS: u64 = 128 << 20;
/// Most tensors in a state dict.
pub const MAX_TENSORS: usize = 10_000;

/// Read the entry `name` of `z` whole, refusing one larger than [`MAX_ENTRY_BYTES`] or than
/// what is left of `budget` (both checked while reading, not trusted from the archive).
fn read_entry<R: std::io::Read + std::io::Seek>(
    z: &mut zip::ZipArchive<R>,
    name: &str,
    budget: &mut u64,
    path: &str,
) -> Result<Vec<u8>, ImportError> {
    let err = |msg: String| ImportError::Read {
        path: path.into(),
        msg: format!("{}: {msg}", pickle::shown(name)),
    };
    let f = z.by_name(name).map_err(|e| err(e.to_string()))?;
    let cap = MAX_ENTRY_BYTES.min(*budget);
    if f.size() > cap {
        return Err(err(format!(
            "declares {} bytes uncompressed, over the limit of {cap} bytes (MAX_ENTRY_BYTES {MAX_ENTRY_BYTES}, MAX_ARCHIVE_BYTES {MAX_ARCHIVE_BYTES} for all entries)",
            f.size()
        )));
    }
    let mut b = Vec::new();
    f.take(cap + 1)
        .read_to_end(&mut b)
        .map_err(|e| err(e.to_string()))?;
    if b.len() as u64 > cap {
        return Err(err(format!(
            "holds more than {cap} bytes uncompressed (MAX_ENTRY_BYTES {MAX_ENTRY_BYTES}, MAX_ARCHIVE_BYTES {MAX_ARCHIVE_BYTES} for all entries)"
        )));
    }
    *budget -= b.len() as u64;
    Ok(b)
}

/// The number of elements of a tensor of `size`, checked against overflow and
/// [`MAX_TENSOR_ELEMENTS`].
fn element_count(size: &[i64]) -> Result<u64, String> {
    let mut n: u64 = 1;
    for &d in size {
        let d = u64::try_from(d).map_err(|_| format!("negative size {size:?}"))?;
        n = n
            .checked_mul(d)
            .filter(|&n| n <= MAX_TENSOR_ELEMENTS)
            .ok_or_else(|| {
                format!(
                    "size {size:?} has more than MAX_TENSOR_ELEMENTS = {MAX_TENSOR_ELEMENTS} elements"
                )
            })?;
    }
    Ok(n)
}

/// Check that a tensor of `size` and `stride` at `offset` lies inside a storage of `len`
/// elements, as `torch.load` does: strides and offset non-negative, the last element
/// addressed (with checked arithmetic) inside the storage.
fn check_layout(size: &[i64], stride: &[i64], offset: i64, len: usize) -> Result<(), String> {
    if size.len() != stride.len() {
        return Err(format!(
            "size {size:?} and stride {stride:?} have different lengths"
        ));
    }
    if offset < 0 || stride.iter().any(|&s| s < 0) {
        return Err(format!(
            "negative offset or stride (offset {offset}, stride {stride:?}); PyTorch refuses such tensors"
        ));
    }
    if size.contains(&0) {
        return Ok(());
    }
    let last = size
        .iter()
        .zip(stride)
        .try_fold(offset, |acc, (&n, &s)| {
            (n - 1).checked_mul(s)?.checked_add(acc)
        })
        .ok_or_else(|| format!("size {size:?} with stride {stride:?} overflows"))?;
    if usize::try_from(last).map_or(true, |l| l >= len) {
        return Err(format!(
            "size {size:?}, stride {stride:?} and offset {offset} address element {last}, but the storage holds {len}"
        ));
    }
    Ok(())
}

/// The elements of a tensor of `size` and `stride` at `offset` in `storage`, in row-major
/// order (saved tensors are usually contiguous, but need not be). The layout must have
/// passed [`check_layout`].
fn gather(storage: &[f32], size: &[i64], stride: &[i64], offset: i64, numel: u64) -> Vec<f32> {
    let mut vals = Vec::with_capacity(numel as usize);
    let mut idx = vec![0i64; size.len()];
    for _ in 0..numel {
        let at = offset + idx.iter().zip(stride).map(|(i, s)| i * s).sum::<i64>();
        vals.push(storage[at as usize]);
        for d in (0..idx.len()).rev() {
            idx[d] += 1;
            if idx[d] < size[d] {
                break;
            }
            idx[d] = 0;
        }
    }
    vals
}

/// The tensors of a `torch.save` zip archive held in `bytes`, as f32 tensors by name.
fn read_torch_zip(bytes: &[u8], path: &str) -> Result<Vec<(String, Tensor)>, ImportError> {
    let not_zip = |m: String| ImportError::NotTorchZip {
        path: path.into(),
        msg: m,
    };
    let mut z = zip::ZipArchive::new(std::io::Cursor::new(bytes))
        .map_err(|e| not_zip(format!("not a zip archive: {e}")))?;
    let pkl = z
        .file_names()
        .filter_map(|n| n.ok().map(|n| n.to_string()))
        .find(|n| n.ends_with("/data.pkl") && n.matches('/').count() == 1)
        .ok_or_else(|| {
            let sb3 = z.file_names().any(|n| n.is_ok_and(|n| n == "policy.pth"));
            not_zip(if sb3 {
                "it holds policy.pth: an SB3 model zip? use --from sb3".into()
            } else {
                "no <archive>/data.pkl inside".into()
            })
        })?;
    let prefix = pkl.trim_end_matches("data.pkl").to_string();
    let mut budget = MAX_ARCHIVE_BYTES;
    let order_name = format!("{prefix}byteorder");
    if z.file_names().any(|n| n.is_ok_and(|n| n == order_name)) {
        // "little" or "big": anything longer is refused without reading (or echoing) it whole.
        let mut tiny = 16;
        let order = read_entry(&mut z, &order_name, &mut tiny, path)?;
        if order != b"little" {
            return Err(not_zip(format!(
                "byte order '{}', only little-endian is supported",
                pickle::shown(&String::from_utf8_lossy(&order))
            )));
        }
    }
    let sd = pickle::state_dict(&read_entry(&mut z, &pkl, &mut budget, path)?).map_err(|e| {
        ImportError::Pickle {
            path: path.into(),
            source: e,
        }
    })?;
    if sd.len() > MAX_TENSORS {
        return Err(not_zip(format!(
            "the state dict holds {} tensors, over MAX_TENSORS = {MAX_TENSORS}",
            sd.len()
        )));
    }
    let mut storages: HashMap<String, Vec<f32>> = HashMap::new();
    let mut seen = HashSet::new();
    let mut total: u64 = 0;
    let mut out = Vec::new();
    for (name, t) in sd {
        let bad = |m: String| ImportError::Tensor {
            path: path.into(),
            name: pickle::shown(&name),
            msg: m,
        };
        if !seen.insert(name.clone()) {
            return Err(bad(
                "appears twice in the state dict (PyTorch would keep the last, silently); refusing an ambiguous file".into(),
            ));
        }
        if t.dtype != "FloatStorage" {
            return Err(bad(format!(
                "storage type {}; only float32 weights are accepted",
                t.dtype
            )));
        }
        let numel = element_count(&t.size).map_err(&bad)?;
        total += numel;
        if total > MAX_TOTAL_ELEMENTS {
            return Err(bad(format!(
                "the tensors so far hold more than MAX_TOTAL_ELEMENTS = {MAX_TOTAL_ELEMENTS} elements"
            )));
        }
        if !storages.contains_key(&t.key) {
            let data = read_entry(
                &mut z,
                &format!("{prefix}data/{}", t.key),
                &mut budget,
                path,
            )?;
            if data.len() % 4 != 0 {
                return Err(bad(format!(
                    "its storage holds {} bytes, not a whole number of float32 values",
                    data.len()
                )));
            }
            let storage = data
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect();
            storages.insert(t.key.clone(), storage);
        }
        let storage = &storages[&t.key];
        check_layout(&t.size, &t.stride, t.offset, storage.len()).map_err(&bad)?;
        let vals = gather(storage, &t.size, &t.stride, t.offset, numel);
        if vals.iter().any(|v| !v.is_finite()) {
            return Err(bad("holds non-finite values (NaN or infinity)".into()));
        }
        let x = Tensor::from_slice(&vals)
            .f_view(t.size.as_slice())
            .map_err(|e| bad(format!("cannot take shape {:?}: {e}", t.size)))?;
        out.push((name, x));
    }
    Ok(out)
}

/// The `torch.save` archive inside a checkpoint of `source`.
fn torch_archive(source: Source, bytes: Vec<u8>, path: &str) -> Result<Vec<u8>, ImportError> {
    match source {
        Source::Cleanrl => Ok(bytes),
        Source::Sb3 => {
            let mut z = zip::ZipArchive::new(std::io::Cursor::new(bytes)).map_err(|e| {
                ImportError::NotTorchZip {
                    path: path.into(),
                    msg: format!("not an SB3 model zip: {e}"),
                }
            })?;
            if !z.file_names().any(|n| n.is_ok_and(|n| n == "policy.pth")) {
                return Err(ImportError::NotTorchZip {
                    path: path.into(),
                    msg: "an SB3 model zip holds policy.pth, this one does not; a CleanRL checkpoint? use --from cleanrl".into(),
                });
            }
            let mut budget = MAX_ENTRY_BYTES;
            read_entry(&mut z, "policy.pth", &mut budget, path)
        }
    }
}

/// Convert `checkpoint` (saved by `source`, trained on `env_id`) into our named tensors and
/// the manifest saying where each came from. Nothing is written.
pub fn convert(
    source: Source,
    checkpoint: &Path,
    env_id: &str,
) -> Result<(Vec<(String, Tensor)>, Manifest), ImportError> {
    let path = checkpoint.display().to_string();
    check_env(env_id)?;
    let meta = std::fs::metadata(checkpoint).map_err(|e| ImportError::Read {
        path: path.clone(),
        msg: e.to_string(),
    })?;
    if !meta.is_file() {
        return Err(ImportError::Read {
            path,
            msg: "not a regular file".into(),
        });
    }
    if meta.len() > MAX_CHECKPOINT_BYTES {
        return Err(ImportError::Read {
            path,
            msg: format!(
                "{} bytes, over the limit of MAX_CHECKPOINT_BYTES = {MAX_CHECKPOINT_BYTES}",
                meta.len()
            ),
        });
    }
    let bytes = std::fs::read(checkpoint).map_err(|e| ImportError::Read {
        path: path.clone(),
        msg: e.to_string(),
    })?;
    let sha = seqattack_core::checksum::sha256_hex(&bytes);
    let theirs = read_torch_zip(&torch_archive(source, bytes, &path)?, &path)?;
    let arch = |m: String| ImportError::Architecture {
        path: path.clone(),
        msg: m,
    };
    let find = |n: &str| theirs.iter().find(|(k, _)| k == n).map(|(_, t)| t);
    let out_name = format!("{}.weight", source.layers()[4].1);
    let actions = find(&out_name).map(|t| t.size()[0]).ok_or_else(|| {
        arch(format!(
            "no tensor '{out_name}': not a {source} DQN checkpoint"
        ))
    })?;
    if actions != seqattack_core::env::PONG_NUM_ACTIONS {
        return Err(arch(format!(
            "tensor '{out_name}' gives {actions} actions; Pong's minimal action set has {}",
            seqattack_core::env::PONG_NUM_ACTIONS
        )));
    }
    let shapes = our_shapes(actions);
    let mut ours = Vec::new();
    let mut manifest = Vec::new();
    let mut used = std::collections::HashSet::new();
    for (our, their) in source.layers() {
        for part in ["weight", "bias"] {
            let (o, t) = (format!("{our}.{part}"), format!("{their}.{part}"));
            let want = &shapes[o.as_str()];
            let x = find(&t).ok_or_else(|| {
                arch(format!(
                    "no tensor '{t}' (our {o}, shape {want:?}); the file has: {}",
                    theirs
                        .iter()
                        .map(|(k, _)| pickle::shown(k))
                        .collect::<Vec<_>>()
                        .join(", ")
                ))
            })?;
            if &x.size() != want {
                return Err(arch(format!(
                    "tensor '{t}' has shape {:?}; the Nature DQN's {o} has {want:?} (another torso?)",
                    x.size()
                )));
            }
            used.insert(t.clone());
            manifest.push((o.clone(), t, want.clone()));
            ours.push((o, x.shallow_clone()));
        }
    }
    let mut ignored = Vec::new();
    for (k, _) in &theirs {
        if used.contains(k) {
            continue;
        }
        if source.ignorable(k) {
            ignored.push(k.clone());
            continue;
        }
        let hint = if k.contains("value") || k.contains("advantage") {
            " (a dueling head? only the plain Nature DQN is supported)"
        } else {
            ""
        };
        return Err(arch(format!(
            "tensor '{}' has no place in the Nature DQN{hint}; refusing a file that is another network",
            pickle::shown(k)
        )));
    }
    Ok((
        ours,
        Manifest {
            source,
            checkpoint: path,
            checkpoint_sha256: sha,
            env_id: env_id.into(),
            preprocess: source.preprocess(),
            tensors: manifest,
            ignored,
        },
    ))
}

/// Convert and write `out` (safetensors with the manifest and preprocessing as metadata,
/// atomically).
pub fn import(
    source: Source,
    checkpoint: &Path,
    env_id: &str,
    out: &Path,
) -> anyhow::Result<Manifest> {
    seqattack_core::output::check_output(out, &[checkpoint])?;
    let (tensors, m) = convert(source, checkpoint, env_id)?;
    let meta = BTreeMap::from([
        (META_MANIFEST.to_string(), serde_json::to_string(&m)?),
        (
            META_PREPROCESS.to_string(),
            serde_json::to_string(&m.preprocess)?
                .trim_matches('"')
                .to_string(),
        ),
    ]);
    crate::weights::save_with_metadata(&tensors, &meta, out)?;
    Ok(m)
}

/// The preprocessing a weights file asks for: the one recorded by `import`, else ours
/// (`GreyThenResize`, the DeepMind `WarpFrame`).
pub fn preprocess_of(weights: &Path) -> anyhow::Result<Preprocess> {
    let meta = crate::weights::metadata(weights)?;
    match meta.get(META_PREPROCESS) {
        None => Ok(Preprocess::default()),
        Some(s) => serde_json::from_str(&format!("\"{s}\"")).map_err(|_| {
            anyhow::anyhow!(
                "weights {}: metadata {META_PREPROCESS} = '{s}' is not a known preprocessing (expected grey-then-resize or resize-then-grey)",
                weights.display()
            )
        }),
    }
}
