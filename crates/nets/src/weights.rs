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
    #[error("weights {path}: {msg} (expected a safetensors file of 32-bit float tensors)")]
    Invalid { path: String, msg: String },
    #[error(
        "weights {path}: tensor '{name}' is not used by the network (it expects only: {expected}); refusing a file that may be another network's"
    )]
    Unexpected {
        path: String,
        name: String,
        expected: String,
    },
    #[error("weights {path}: tensor '{name}' holds non-finite values (NaN or infinity)")]
    NonFinite { path: String, name: String },
    #[error("weights {path}: {msg}")]
    Mismatch { path: String, msg: String },
    #[error(transparent)]
    Manifest(#[from] seqattack_core::manifest::ManifestError),
}

/// Check, before reading any tensor, that `path` is a regular safetensors file whose header
/// is consistent with its size and declares only F32 tensors: a device, a truncated file or a
/// header claiming more data than the file holds is refused without allocating for it.
/// Returns the parsed header (tensors and `__metadata__`).
pub fn check_file(path: &Path) -> Result<serde_json::Map<String, serde_json::Value>, WeightsError> {
    use std::io::Read;
    let p = path.display().to_string();
    let invalid = |msg: String| WeightsError::Invalid {
        path: p.clone(),
        msg,
    };
    let meta = std::fs::metadata(path).map_err(|_| WeightsError::Missing { path: p.clone() })?;
    if !meta.is_file() {
        return Err(invalid("not a regular file".into()));
    }
    let len = meta.len();
    let mut f = std::fs::File::open(path).map_err(|e| WeightsError::Read {
        path: p.clone(),
        msg: e.to_string(),
    })?;
    let mut n8 = [0u8; 8];
    f.read_exact(&mut n8)
        .map_err(|_| invalid(format!("file of {len} bytes is too short for a header")))?;
    let n = u64::from_le_bytes(n8);
    if n > len.saturating_sub(8) || n > 100_000_000 {
        return Err(invalid(format!(
            "header declares {n} bytes but the file has {len}"
        )));
    }
    let mut header = vec![0u8; n as usize];
    f.read_exact(&mut header)
        .map_err(|e| invalid(format!("cannot read the header: {e}")))?;
    let json: serde_json::Value =
        serde_json::from_slice(&header).map_err(|e| invalid(format!("header is not JSON: {e}")))?;
    let data = len - 8 - n;
    let serde_json::Value::Object(obj) = json else {
        return Err(invalid("header is not a JSON object".into()));
    };
    for (name, t) in obj.iter().filter(|(k, _)| k.as_str() != "__metadata__") {
        let dtype = t.get("dtype").and_then(|d| d.as_str()).unwrap_or("?");
        if dtype != "F32" {
            return Err(invalid(format!(
                "tensor '{name}' has dtype {dtype}; convert it to F32 first"
            )));
        }
        let off: Vec<u64> = t
            .get("data_offsets")
            .and_then(|o| o.as_array())
            .map(|a| a.iter().filter_map(|x| x.as_u64()).collect())
            .unwrap_or_default();
        let numel: Option<u64> = t
            .get("shape")
            .and_then(|s| s.as_array())
            .map(|a| a.iter().map(|x| x.as_u64().unwrap_or(u64::MAX)).product());
        match (off.as_slice(), numel) {
            ([s, e], Some(k)) if s <= e && *e <= data && e - s == k.saturating_mul(4) => {}
            _ => {
                return Err(invalid(format!(
                    "tensor '{name}' declares a shape or data range that does not fit the file"
                )));
            }
        }
    }
    Ok(obj)
}

/// Copy every variable of `vs` from a safetensors file, checking the file ([`check_file`]),
/// names, shapes and values first so a mismatch changes nothing. A tensor the network does
/// not have is refused.
pub fn load_into(vs: &mut nn::VarStore, path: &Path) -> Result<(), WeightsError> {
    load_into_allowing(vs, path, &|_| false)
}

/// [`load_into`], accepting extra tensors whose names `extra_ok` allows (e.g. the
/// calibration head a `td-calibrated` ATN file carries beside θ).
pub fn load_into_allowing(
    vs: &mut nn::VarStore,
    path: &Path,
    extra_ok: &dyn Fn(&str) -> bool,
) -> Result<(), WeightsError> {
    let p = path.display().to_string();
    check_file(path)?;
    seqattack_core::manifest::verify(path)?;
    let tensors = Tensor::read_safetensors(path).map_err(|e| WeightsError::Read {
        path: p.clone(),
        msg: e.to_string(),
    })?;
    let by_name: std::collections::HashMap<String, Tensor> = tensors.into_iter().collect();
    let vars = vs.variables();
    let mut names: Vec<&String> = vars.keys().collect();
    names.sort();
    let mut extra: Vec<&String> = by_name
        .keys()
        .filter(|k| !vars.contains_key(*k) && !extra_ok(k))
        .collect();
    extra.sort();
    if let Some(name) = extra.first() {
        return Err(WeightsError::Unexpected {
            path: p,
            name: (*name).clone(),
            expected: names
                .iter()
                .map(|s| s.as_str())
                .collect::<Vec<_>>()
                .join(", "),
        });
    }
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
            Some(t) if !bool::try_from(t.isfinite().all()).unwrap_or(false) => {
                return Err(WeightsError::NonFinite {
                    path: p,
                    name: (*name).clone(),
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

/// The `__metadata__` strings of a safetensors file (empty when it has none).
pub fn metadata(path: &Path) -> Result<std::collections::BTreeMap<String, String>, WeightsError> {
    let header = check_file(path)?;
    Ok(header
        .get("__metadata__")
        .and_then(|m| m.as_object())
        .map(|m| {
            m.iter()
                .filter_map(|(k, v)| v.as_str().map(|s| (k.clone(), s.to_string())))
                .collect()
        })
        .unwrap_or_default())
}

/// Write f32 `tensors` with `meta` as the safetensors `__metadata__`, atomically.
pub fn save_with_metadata(
    tensors: &[(String, Tensor)],
    meta: &std::collections::BTreeMap<String, String>,
    path: &Path,
) -> Result<(), WeightsError> {
    let p = path.display().to_string();
    let mut header = serde_json::Map::new();
    header.insert(
        "__metadata__".into(),
        serde_json::to_value(meta).unwrap_or_default(),
    );
    let mut data: Vec<u8> = Vec::new();
    let mut sorted: Vec<&(String, Tensor)> = tensors.iter().collect();
    sorted.sort_by(|a, b| a.0.cmp(&b.0));
    for (name, t) in sorted {
        let v = Vec::<f32>::try_from(
            t.to_device(tch::Device::Cpu)
                .to_kind(tch::Kind::Float)
                .flatten(0, -1),
        )
        .map_err(|e| WeightsError::Write {
            path: p.clone(),
            msg: format!("tensor '{name}': {e}"),
        })?;
        let start = data.len();
        for x in v {
            data.extend_from_slice(&x.to_le_bytes());
        }
        header.insert(
            name.clone(),
            serde_json::json!({"dtype": "F32", "shape": t.size(), "data_offsets": [start, data.len()]}),
        );
    }
    let mut h = serde_json::to_vec(&header).map_err(|e| WeightsError::Write {
        path: p.clone(),
        msg: e.to_string(),
    })?;
    while h.len() % 8 != 0 {
        h.push(b' ');
    }
    let mut bytes = (h.len() as u64).to_le_bytes().to_vec();
    bytes.extend_from_slice(&h);
    bytes.extend_from_slice(&data);
    seqattack_core::output::write(path, bytes).map_err(|e| WeightsError::Write {
        path: p,
        msg: e.to_string(),
    })
}

/// The element-wise mean of networks with identical tensors (names and shapes), e.g. several
/// checkpoints of one training run: stochastic weight averaging (Izmailov et al. 2018, "Averaging
/// weights leads to wider optima"), computed in f64. Returns the tensors and the metadata to
/// record (`averaged_from`: each input's path and SHA-256).
#[allow(clippy::type_complexity)]
pub fn average(
    paths: &[std::path::PathBuf],
) -> Result<
    (
        Vec<(String, Tensor)>,
        std::collections::BTreeMap<String, String>,
    ),
    WeightsError,
> {
    let first = paths.first().ok_or_else(|| WeightsError::Mismatch {
        path: String::new(),
        msg: "nothing to average: give at least one weights file".into(),
    })?;
    let read = |p: &Path| -> Result<Vec<(String, Tensor)>, WeightsError> {
        check_file(p)?;
        let mut t = Tensor::read_safetensors(p).map_err(|e| WeightsError::Read {
            path: p.display().to_string(),
            msg: e.to_string(),
        })?;
        t.sort_by(|a, b| a.0.cmp(&b.0));
        for (name, x) in &t {
            if !bool::try_from(x.isfinite().all()).unwrap_or(false) {
                return Err(WeightsError::NonFinite {
                    path: p.display().to_string(),
                    name: name.clone(),
                });
            }
        }
        Ok(t)
    };
    // Where an input came from: its path and SHA-256, recorded in the output's metadata.
    let source = |p: &Path| -> Result<serde_json::Value, WeightsError> {
        let sha = seqattack_core::checksum::sha256_file(p).map_err(|e| WeightsError::Read {
            path: p.display().to_string(),
            msg: e.to_string(),
        })?;
        Ok(serde_json::json!({"path": p.display().to_string(), "sha256": sha}))
    };
    let base = read(first)?;
    let mut sum: Vec<(String, Tensor)> = base
        .iter()
        .map(|(n, t)| (n.clone(), t.to_kind(tch::Kind::Double)))
        .collect();
    let mut sources = vec![source(first)?];
    for p in &paths[1..] {
        let t = read(p)?;
        let names = |v: &[(String, Tensor)]| v.iter().map(|x| x.0.clone()).collect::<Vec<_>>();
        if names(&t) != names(&base) {
            return Err(WeightsError::Mismatch {
                path: p.display().to_string(),
                msg: format!(
                    "tensors {:?} differ from {}'s {:?}: only networks of one architecture average",
                    names(&t),
                    first.display(),
                    names(&base)
                ),
            });
        }
        for ((name, acc), (_, x)) in sum.iter_mut().zip(&t) {
            if acc.size() != x.size() {
                return Err(WeightsError::Shape {
                    path: p.display().to_string(),
                    name: name.clone(),
                    found: x.size(),
                    expected: acc.size(),
                });
            }
            *acc = &*acc + x.to_kind(tch::Kind::Double);
        }
        sources.push(source(p)?);
    }
    let n = paths.len() as f64;
    let mean = sum
        .into_iter()
        .map(|(name, t)| (name, (t / n).to_kind(tch::Kind::Float)))
        .collect();
    let mut meta = std::collections::BTreeMap::new();
    meta.insert(
        "averaged_from".to_string(),
        serde_json::Value::Array(sources).to_string(),
    );
    Ok((mean, meta))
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
    let staged = seqattack_core::output::Staged::new(path);
    let cpu: Vec<(String, Tensor)> = tensors
        .iter()
        .map(|(n, t)| (n.clone(), t.to_device(tch::Device::Cpu)))
        .collect();
    Tensor::write_safetensors(&cpu, staged.tmp()).map_err(|e| WeightsError::Write {
        path: p.clone(),
        msg: e.to_string(),
    })?;
    staged.commit().map_err(|e| WeightsError::Write {
        path: p,
        msg: e.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn average_is_the_elementwise_mean_and_refuses_other_architectures() {
        let d = std::env::temp_dir().join(format!("seqattack-avg-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        let write = |name: &str, t: Vec<(&str, Tensor)>| {
            let p = d.join(name);
            Tensor::write_safetensors(&t, &p).unwrap();
            p
        };
        let t = |v: &[f32]| Tensor::from_slice(v);
        let a = write(
            "a.safetensors",
            vec![("w", t(&[1., 2., 3.])), ("b", t(&[0.]))],
        );
        let b = write(
            "b.safetensors",
            vec![("w", t(&[3., 2., -3.])), ("b", t(&[1.]))],
        );
        let (mean, meta) = average(&[a.clone(), b.clone()]).unwrap();
        let get =
            |n: &str| Vec::<f32>::try_from(&mean.iter().find(|x| x.0 == n).unwrap().1).unwrap();
        assert_eq!(get("w"), vec![2.0, 2.0, 0.0]);
        assert_eq!(get("b"), vec![0.5]);
        assert!(meta["averaged_from"].contains("a.safetensors"));
        assert!(
            meta["averaged_from"].contains(&seqattack_core::checksum::sha256_file(&b).unwrap())
        );
        let c = write("c.safetensors", vec![("w", t(&[1., 2.])), ("b", t(&[0.]))]);
        let e = average(&[a.clone(), c]).unwrap_err().to_string();
        assert!(e.contains("tensor 'w' has shape [2]"), "{e}");
        let other = write("e.safetensors", vec![("v", t(&[1., 2., 3.]))]);
        let e = average(&[a, other]).unwrap_err().to_string();
        assert!(
            e.contains("only networks of one architecture average"),
            "{e}"
        );
        assert!(average(&[]).is_err());
        std::fs::remove_dir_all(d).ok();
    }
}
