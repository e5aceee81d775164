//! Loading and saving network weights as safetensors, with errors that name the tensor and
//! the expected shape (a victim trained elsewhere, e.g. in PyTorch, loads the same way).

use std::path::Path;

use tch::{Tensor, nn};

#[derive(Debug, thiserror::Error)]
pub enum WeightsError {
    #[error("weights file {path} does not exist")]
    Missing { path: String },
    #[error("cannot read weights {path}: {msg} (expected a safetensors file)")]
    Read { path: String, msg: String },
    #[error(
        "weights {path}: tensor '{name}' has shape {found:?}, the network expects {expected:?}"
    )]
    Shape {
        path: String,
        name: String,
        found: Vec<i64>,
        expected: Vec<i64>,
    },
    #[error(
        "weights {path}: no tensor '{name}' (the network expects {expected:?}); file has: {have}"
    )]
    Absent {
        path: String,
        name: String,
        expected: Vec<i64>,
        have: String,
    },
    #[error("cannot write weights {path}: {msg}")]
    Write { path: String, msg: String },
}

/// Copy every variable of `vs` from a safetensors file, checking names and shapes first so a
/// mismatch changes nothing.
pub fn load_into(vs: &mut nn::VarStore, path: &Path) -> Result<(), WeightsError> {
    let p = path.display().to_string();
    if !path.exists() {
        return Err(WeightsError::Missing { path: p });
    }
    let tensors = Tensor::read_safetensors(path).map_err(|e| WeightsError::Read {
        path: p.clone(),
        msg: e.to_string(),
    })?;
    let by_name: std::collections::HashMap<String, Tensor> = tensors.into_iter().collect();
    let vars = vs.variables();
    let mut names: Vec<&String> = vars.keys().collect();
    names.sort();
    for name in &names {
        let expected = vars[*name].size();
        match by_name.get(*name) {
            None => {
                let mut have: Vec<&String> = by_name.keys().collect();
                have.sort();
                return Err(WeightsError::Absent {
                    path: p,
                    name: (*name).clone(),
                    expected,
                    have: have
                        .iter()
                        .map(|s| s.as_str())
                        .collect::<Vec<_>>()
                        .join(", "),
                });
            }
            Some(t) if t.size() != expected => {
                return Err(WeightsError::Shape {
                    path: p,
                    name: (*name).clone(),
                    found: t.size(),
                    expected,
                });
            }
            _ => {}
        }
    }
    tch::no_grad(|| {
        for name in names {
            let mut v = vars[name].shallow_clone();
            let src = by_name[name].to_kind(v.kind()).to_device(v.device());
            v.copy_(&src);
        }
    });
    Ok(())
}

/// A checksum of every variable's bytes, in name order (to prove weights unchanged, and to
/// record which weights an experiment used).
pub fn checksum(vs: &nn::VarStore) -> u32 {
    let mut vars: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    let mut h = crc32fast::Hasher::new();
    for (name, t) in vars {
        h.update(name.as_bytes());
        let v = Vec::<f32>::try_from(
            t.to_device(tch::Device::Cpu)
                .to_kind(tch::Kind::Float)
                .flatten(0, -1),
        )
        .unwrap_or_default();
        for x in v {
            h.update(&x.to_le_bytes());
        }
    }
    h.finalize()
}

/// Save all variables of `vs` to `path` atomically (temp file, then rename).
pub fn save_atomic(vs: &nn::VarStore, path: &Path) -> Result<(), WeightsError> {
    let mut vars: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    save_tensors_atomic(&vars, path)
}

/// Save named tensors to `path` atomically.
pub fn save_tensors_atomic(tensors: &[(String, Tensor)], path: &Path) -> Result<(), WeightsError> {
    let p = path.display().to_string();
    let tmp = path.with_extension("safetensors.tmp");
    let cpu: Vec<(String, Tensor)> = tensors
        .iter()
        .map(|(n, t)| (n.clone(), t.to_device(tch::Device::Cpu)))
        .collect();
    Tensor::write_safetensors(&cpu, &tmp).map_err(|e| WeightsError::Write {
        path: p.clone(),
        msg: e.to_string(),
    })?;
    std::fs::rename(&tmp, path).map_err(|e| WeightsError::Write {
        path: p,
        msg: e.to_string(),
    })
}
