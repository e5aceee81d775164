//! Reading configuration files and `--set FIELD=VALUE` overrides, once for every kind of
//! config (training runs, ATN runs, eval specs, studies): unknown fields are refused by each
//! type's `deny_unknown_fields`, and every error names the file or the field.

use std::path::Path;

use serde::Serialize;
use serde::de::DeserializeOwned;

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read {what} {path}")]
    Read {
        what: &'static str,
        path: String,
        source: std::io::Error,
    },
    #[error("invalid {what} {path}: {msg}")]
    Parse {
        what: &'static str,
        path: String,
        msg: String,
    },
    #[error("--set {set}: {msg}")]
    Override { set: String, msg: String },
}

/// Largest config file read (the largest shipped study config is a few kilobytes).
pub const MAX_CONFIG_BYTES: u64 = 1 << 20;

/// Read the TOML file `path` as a `T`; `what` names the kind of file in errors ("config",
/// "eval spec", "study config").
pub fn load_toml<T: DeserializeOwned>(path: &Path, what: &'static str) -> Result<T, ConfigError> {
    use std::io::Read;
    let read = |source| ConfigError::Read {
        what,
        path: path.display().to_string(),
        source,
    };
    // Bounded: `--config /dev/zero` (or any endless stream) is refused, not read until memory
    // runs out.
    let mut bytes = Vec::new();
    std::fs::File::open(path)
        .map_err(read)?
        .take(MAX_CONFIG_BYTES + 1)
        .read_to_end(&mut bytes)
        .map_err(read)?;
    if bytes.len() as u64 > MAX_CONFIG_BYTES {
        return Err(ConfigError::Parse {
            what,
            path: path.display().to_string(),
            msg: format!(
                "longer than MAX_CONFIG_BYTES = {MAX_CONFIG_BYTES} bytes; not a config file"
            ),
        });
    }
    let text = String::from_utf8(bytes).map_err(|_| ConfigError::Parse {
        what,
        path: path.display().to_string(),
        msg: "not UTF-8 text".into(),
    })?;
    toml::from_str(&text).map_err(|e| ConfigError::Parse {
        what,
        path: path.display().to_string(),
        msg: e.to_string(),
    })
}

/// Whether the override `set` (`key=value`) would change the field `owned` (a dotted key): its
/// key is that field, a table above it (`dqn={…}` replaces `dqn.reward`), or a field inside it.
pub fn override_touches(set: &str, owned: &str) -> bool {
    let key = set.split_once('=').map_or(set, |(k, _)| k).trim();
    key == owned
        || owned
            .strip_prefix(key)
            .is_some_and(|rest| rest.starts_with('.'))
        || key
            .strip_prefix(owned)
            .is_some_and(|rest| rest.starts_with('.'))
}

/// Apply `key=value` overrides (TOML values, dotted keys for tables; a value that is not TOML
/// is taken as a string) to a config; a key the config does not have is an error naming it.
pub fn apply_overrides<T: Serialize + DeserializeOwned>(
    cfg: &T,
    sets: &[String],
) -> Result<T, ConfigError> {
    let bad = |set: &str, msg: String| ConfigError::Override {
        set: set.to_string(),
        msg,
    };
    let mut doc: toml::Table = toml::Value::try_from(cfg)
        .ok()
        .and_then(|v| v.as_table().cloned())
        .expect("configs serialise to TOML tables");
    let original = doc.clone();
    // Fields a config leaves out when at their default (e.g. `env.game` for Pong) are not in
    // the serialised table: a key not found there is tried, and called unknown if it fails.
    let mut absent: Vec<(&String, String)> = Vec::new();
    for s in sets {
        let (k, v) = s
            .split_once('=')
            .ok_or_else(|| bad(s, "expected FIELD=VALUE".into()))?;
        let value: toml::Value = match toml::from_str::<toml::Table>(&format!("x = {v}")) {
            Ok(mut t) => t.remove("x").expect("parsed key"),
            Err(_) => toml::Value::String(v.to_string()),
        };
        let mut table = &mut doc;
        let parts: Vec<&str> = k.trim().split('.').collect();
        for p in &parts[..parts.len() - 1] {
            table = table
                .get_mut(*p)
                .and_then(|t| t.as_table_mut())
                .ok_or_else(|| bad(s, format!("no config section '{p}'")))?;
        }
        let last = parts[parts.len() - 1];
        if !table.contains_key(last) {
            absent.push((s, k.trim().to_string()));
        }
        table.insert(last.to_string(), value);
    }
    toml::Value::Table(doc)
        .try_into()
        .map_err(|e: toml::de::Error| match absent.first() {
            Some((s, k)) if e.to_string().contains("unknown field") => {
                let hint = section_with(&original, k)
                    .map(|f| format!(" (did you mean '{f}'?)"))
                    .unwrap_or_default();
                bad(s, format!("unknown config field '{k}'{hint}"))
            }
            _ => ConfigError::Override {
                set: sets.join(" "),
                msg: e.to_string(),
            },
        })
}

/// A top-level section of `doc` holding a field named `key` (a bare field given without its
/// section, e.g. `precision` for `dqn.precision`), as `section.key`.
fn section_with(doc: &toml::Table, key: &str) -> Option<String> {
    if key.contains('.') {
        return None;
    }
    doc.iter()
        .find(|(_, v)| v.as_table().is_some_and(|t| t.contains_key(key)))
        .map(|(section, _)| format!("{section}.{key}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn load_names_the_file() {
        let e = load_toml::<crate::env::AtariConfig>(Path::new("/no/such.toml"), "config")
            .unwrap_err()
            .to_string();
        assert_eq!(e, "cannot read config /no/such.toml");
    }
}
