//! Q-ensembles: several frozen Q-networks that act as one, on the mean of their Q-values.
//!
//! The paper's director (§4, §5.1.3) is one DQN trained for r^A. Independent CR agents, and
//! the checkpoints of one run, differ a lot in r^C from one to the next, and a greedy policy
//! on the averaged Q-values of several of them is a standard way to reduce that variance
//! (bootstrapped/ensemble DQN). An ensemble is written as a small TOML file,
//!
//! ```toml
//! # a Q-ensemble: greedy on the mean of the members' Q-values
//! members = ["../cr-a/online.safetensors", "../cr-b/online.safetensors"]
//! ```
//!
//! and can stand wherever a Q-network's weights are read ([`super::atn::Victim::load_any`]):
//! a director or `--policy`, a victim played clean, or a victim attacked (its gradient is the
//! mean's). Relative member paths are taken from the TOML file's directory. Members are
//! Nature DQNs with the same number of actions; an ensemble does not nest.
//!
//! The same file makes a *deferring* director with `defer_to = "victim.safetensors"` and one
//! gate: `defer_margin = m` (the victim acts where it prefers its own action by more than m,
//! [`deferring_q`]) or `defer_share = s` with `defer_seed = k` (the victim acts on a fixed
//! pseudo-random share s of observations, [`share_gate`]).

use std::path::{Path, PathBuf};

use serde::Deserialize;

/// Errors of an ensemble file, each naming the file.
#[derive(Debug, thiserror::Error)]
pub enum EnsembleError {
    #[error("ensemble {path}: cannot read it: {msg}")]
    Read { path: String, msg: String },
    #[error("ensemble {path}: {msg} (expected a TOML file with members = [\"a.safetensors\", …])")]
    Parse { path: String, msg: String },
    #[error("ensemble {path}: it lists no members (expected at least one .safetensors file)")]
    Empty { path: String },
    #[error(
        "ensemble {path}: it lists {members} members, more than the limit of {MAX_MEMBERS} (each is a whole Q-network in memory and a forward per step)"
    )]
    TooMany { path: String, members: usize },
    #[error("ensemble {path}: cannot checksum {member}: {msg}")]
    Checksum {
        path: String,
        member: String,
        msg: String,
    },
    #[error(
        "ensemble {path}: member {member} is itself an ensemble; list its .safetensors files instead"
    )]
    Nested { path: String, member: String },
    #[error(
        "ensemble {path}: member {member} scores {actions} actions but the first member scores {expected}; members must play the same game"
    )]
    Actions {
        path: String,
        member: String,
        actions: usize,
        expected: usize,
    },
}

/// The most members an ensemble may list: every member is a Nature DQN held in memory
/// (≈ 6.7 MB) and run on every step, so a file of thousands would take gigabytes and minutes
/// before the first frame. The ensembles of this project have 2–5.
pub const MAX_MEMBERS: usize = 64;

/// The largest ensemble file read (a list of at most [`MAX_MEMBERS`] paths is a few KB).
const MAX_FILE_BYTES: u64 = 1 << 20;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct EnsembleFile {
    members: Vec<PathBuf>,
    defer_to: Option<PathBuf>,
    defer_margin: Option<f64>,
    defer_share: Option<f64>,
    defer_seed: Option<u32>,
}

/// A director that defers to another Q-network (the victim's) on some observations.
#[derive(Clone, Debug, PartialEq)]
pub struct Defer {
    /// The Q-network deferred to (the victim's weights).
    pub to: PathBuf,
    /// Where it is deferred to.
    pub gate: Gate,
}

/// Which observations a deferring director hands to the network it defers to.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Gate {
    /// Where the victim cares: wherever its own greedy action beats the members' choice by
    /// more than this margin (≥ 0) in its Q-values ([`deferring_q`]); `defer_margin` in the file.
    Margin(f64),
    /// On a fixed pseudo-random share of observations, whichever the victim prefers: an
    /// observation is deferred where its hash with `seed` falls below `share` ∈ [0, 1]
    /// ([`share_gate`]); `defer_share` and `defer_seed` in the file. A deterministic policy
    /// (the same observation is always handed to the same network), the mixture of two
    /// policies that DAgger-style β-mixtures draw at random.
    Share { share: f64, seed: u32 },
}

/// An ensemble file read: its members and, optionally, whom it defers to.
#[derive(Clone, Debug, PartialEq)]
pub struct EnsembleSpec {
    pub members: Vec<PathBuf>,
    pub defer: Option<Defer>,
}

impl EnsembleSpec {
    /// Every network the file loads: the members, then the one deferred to.
    pub fn networks(&self) -> Vec<PathBuf> {
        let deferred = self.defer.as_ref().map(|d| d.to.clone());
        self.members.iter().cloned().chain(deferred).collect()
    }
}

/// Whether `path` names an ensemble file (rather than safetensors weights): its extension is
/// `.toml`.
pub fn is_ensemble(path: &Path) -> bool {
    path.extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("toml"))
}

/// An ensemble file: members and the optional `defer_to` / `defer_margin`, relative paths
/// resolved against the file's directory.
pub fn read(path: &Path) -> Result<EnsembleSpec, EnsembleError> {
    let p = path.display().to_string();
    let read_error = |msg: String| EnsembleError::Read {
        path: p.clone(),
        msg,
    };
    let len = std::fs::metadata(path)
        .map_err(|e| read_error(e.to_string()))?
        .len();
    if len > MAX_FILE_BYTES {
        return Err(read_error(format!(
            "it is {len} bytes, more than the {MAX_FILE_BYTES} an ensemble file may be"
        )));
    }
    let text = std::fs::read_to_string(path).map_err(|e| read_error(e.to_string()))?;
    let file: EnsembleFile = toml::from_str(&text).map_err(|e| EnsembleError::Parse {
        path: p.clone(),
        msg: e.to_string(),
    })?;
    if file.members.is_empty() {
        return Err(EnsembleError::Empty { path: p });
    }
    if file.members.len() > MAX_MEMBERS {
        return Err(EnsembleError::TooMany {
            path: p,
            members: file.members.len(),
        });
    }
    let dir = path.parent().unwrap_or(Path::new(""));
    let resolve = |m: PathBuf| {
        if is_ensemble(&m) {
            return Err(EnsembleError::Nested {
                path: p.clone(),
                member: m.display().to_string(),
            });
        }
        Ok(if m.is_relative() { dir.join(m) } else { m })
    };
    let parse = |msg: String| EnsembleError::Parse {
        path: p.clone(),
        msg,
    };
    let gate = match (file.defer_margin, file.defer_share, file.defer_seed) {
        (None, None, None) => None,
        (Some(m), None, None) if m.is_finite() && m >= 0.0 => Some(Gate::Margin(m)),
        (Some(m), None, None) => {
            return Err(parse(format!(
                "defer_margin = {m}: it must be a finite number ≥ 0"
            )));
        }
        (None, Some(share), seed) if (0.0..=1.0).contains(&share) => Some(Gate::Share {
            share,
            seed: seed.unwrap_or(0),
        }),
        (None, Some(share), _) => {
            return Err(parse(format!(
                "defer_share = {share}: it must be a share in [0, 1]"
            )));
        }
        (None, None, Some(_)) => {
            return Err(parse(
                "defer_seed without defer_share: give the share of observations to defer".into(),
            ));
        }
        (Some(_), Some(_), _) | (Some(_), None, Some(_)) => {
            return Err(parse(
                "defer_margin and defer_share/defer_seed together: a director defers by one gate"
                    .into(),
            ));
        }
    };
    let defer = match (file.defer_to, gate) {
        (None, None) => None,
        (Some(to), gate) => Some(Defer {
            to: resolve(to)?,
            gate: gate.unwrap_or(Gate::Margin(0.0)),
        }),
        (None, Some(_)) => {
            return Err(parse(
                "defer_margin or defer_share without defer_to: name the Q-network to defer to"
                    .into(),
            ));
        }
    };
    Ok(EnsembleSpec {
        members: file
            .members
            .into_iter()
            .map(resolve)
            .collect::<Result<_, _>>()?,
        defer,
    })
}

/// The weight files behind `path`: an ensemble file and its networks, else `path` alone (what an
/// evaluation records checksums of). An unreadable ensemble gives just `path`; loading it
/// reports the error.
pub fn weight_files(path: &Path) -> Vec<PathBuf> {
    let mut files = vec![path.to_path_buf()];
    if is_ensemble(path)
        && let Ok(spec) = read(path)
    {
        files.extend(spec.networks());
    }
    files
}

/// The SHA-256 that pairs a director (or any Q-network file) with what was trained against
/// it: a `.safetensors` file's own; for an ensemble, the SHA-256 of a text listing the
/// SHA-256 of the TOML file and then of every network it loads, in order, so that swapping a
/// member's weights, not only editing the list, changes it.
pub fn sha256_with_members(path: &Path) -> Result<String, EnsembleError> {
    let sha = |f: &Path| {
        seqattack_core::checksum::sha256_file(f).map_err(|e| EnsembleError::Checksum {
            path: path.display().to_string(),
            member: f.display().to_string(),
            msg: e.to_string(),
        })
    };
    if !is_ensemble(path) {
        return sha(path);
    }
    let spec = read(path)?;
    let mut text = format!("ensemble {}\n", sha(path)?);
    for n in spec.networks() {
        text += &format!("member {}\n", sha(&n)?);
    }
    Ok(seqattack_core::checksum::sha256_hex(text.as_bytes()))
}

/// Q̄(x) = (1/M) Σ_m Q_m(x): the ensemble's Q-values from its members' `[M][B, A]`.
pub fn mean_q(member_q: &[tch::Tensor]) -> tch::Tensor {
    let kind = member_q[0].kind();
    tch::Tensor::stack(member_q, 0).mean_dim(0, false, kind)
}

/// The deferring policy's scores: per sample, the victim's Q-values `q_victim` where the
/// victim's greedy action beats the director's choice argmax `q_director` by more than
/// `margin` in them (max_a Q_v(a) − Q_v(a_d) > margin), else `q_director`. Their argmax is
/// the action taken: the victim's own where it cares, the director's elsewhere.
pub fn deferring_q(q_director: &tch::Tensor, q_victim: &tch::Tensor, margin: f64) -> tch::Tensor {
    let chosen = q_director.argmax(1, true);
    let gap = q_victim.amax(1, true) - q_victim.gather(1, &chosen, false);
    let defer = gap.gt(margin);
    q_victim.where_self(&defer, q_director)
}

/// Which samples of `xs` (`[B, …]`) a [`Gate::Share`] defers: sample b where
/// hash(seed, its f32 values) / 2⁶⁴ < `share`, the hash FNV-1a over the values' bits with
/// the seed as its start, finished by SplitMix64's mixer (so nearby seeds and nearby
/// observations give unrelated gates). A function of the observation alone: the same
/// observation is always handed to the same network, whatever came before it.
pub fn share_gate(xs: &tch::Tensor, share: f64, seed: u32) -> Vec<bool> {
    let xs = xs
        .to_device(tch::Device::Cpu)
        .to_kind(tch::Kind::Float)
        .contiguous();
    let b = xs.size()[0].max(0) as usize;
    let values = Vec::<f32>::try_from(xs.flatten(0, -1)).unwrap_or_default();
    let per = values.len().checked_div(b).unwrap_or(0);
    (0..b)
        .map(|i| {
            let mut h = 0xcbf2_9ce4_8422_2325u64 ^ splitmix64(u64::from(seed));
            for v in &values[i * per..(i + 1) * per] {
                h = (h ^ u64::from(v.to_bits())).wrapping_mul(0x0000_0100_0000_01b3);
            }
            (splitmix64(h) as f64) / 18_446_744_073_709_551_616.0 < share
        })
        .collect()
}

/// SplitMix64's output function (Steele, Lea, Flood 2014): a bijective mixer of 64 bits.
fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// The share-gated policy's scores: `q_victim` on the samples [`share_gate`] defers, else
/// `q_director`.
pub fn sharing_q(
    q_director: &tch::Tensor,
    q_victim: &tch::Tensor,
    xs: &tch::Tensor,
    share: f64,
    seed: u32,
) -> tch::Tensor {
    let gate: Vec<bool> = share_gate(xs, share, seed);
    let defer = tch::Tensor::from_slice(&gate)
        .to_device(q_director.device())
        .view([-1, 1]);
    q_victim.where_self(&defer, q_director)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn members_resolve_against_the_file_and_refuse_what_is_wrong() {
        let dir = tempfile::tempdir().unwrap();
        let members = |p: &Path| read(p).map(|s| s.members);
        let ok = write(
            dir.path(),
            "e.toml",
            "members = [\"a.safetensors\", \"/abs/b.safetensors\"]",
        );
        assert_eq!(
            members(&ok).unwrap(),
            vec![
                dir.path().join("a.safetensors"),
                "/abs/b.safetensors".into()
            ]
        );
        assert_eq!(weight_files(&ok).len(), 3);
        let empty = write(dir.path(), "empty.toml", "members = []");
        assert!(matches!(members(&empty), Err(EnsembleError::Empty { .. })));
        let nested = write(dir.path(), "n.toml", "members = [\"e.toml\"]");
        let e = members(&nested).unwrap_err().to_string();
        assert!(e.contains("itself an ensemble"), "{e}");
        let typo = write(dir.path(), "t.toml", "member = [\"a.safetensors\"]");
        let e = members(&typo).unwrap_err().to_string();
        assert!(
            e.contains("t.toml") && e.contains("expected a TOML file"),
            "{e}"
        );
        let e = members(&dir.path().join("missing.toml"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("missing.toml") && e.contains("cannot read"),
            "{e}"
        );
        assert!(is_ensemble(Path::new("x.TOML")) && !is_ensemble(Path::new("x.safetensors")));
    }

    /// An ensemble's checksum covers its members' weights: swapping one changes it, while a
    /// plain weight file's is its own SHA-256; a file listing more than the member limit is
    /// refused before anything is loaded.
    #[test]
    fn the_checksum_covers_members_and_the_member_count_is_bounded() {
        let dir = std::env::temp_dir().join(format!("ens-sha-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let a = write(&dir, "a.safetensors", "weights a");
        write(&dir, "b.safetensors", "weights b");
        let e = write(
            &dir,
            "e.toml",
            "members = [\"a.safetensors\", \"b.safetensors\"]",
        );
        assert_eq!(
            sha256_with_members(&a).unwrap(),
            seqattack_core::checksum::sha256_file(&a).unwrap()
        );
        let before = sha256_with_members(&e).unwrap();
        assert_eq!(before, sha256_with_members(&e).unwrap());
        write(&dir, "b.safetensors", "weights b, retrained");
        let after = sha256_with_members(&e).unwrap();
        assert_ne!(
            before, after,
            "swapping a member's weights must change the checksum"
        );
        std::fs::remove_file(dir.join("b.safetensors")).unwrap();
        let err = sha256_with_members(&e).unwrap_err().to_string();
        assert!(err.contains("b.safetensors"), "{err}");
        let many: Vec<String> = (0..=MAX_MEMBERS)
            .map(|i| format!("\"m{i}.safetensors\""))
            .collect();
        let big = write(
            &dir,
            "big.toml",
            &format!("members = [{}]", many.join(", ")),
        );
        let err = read(&big).unwrap_err().to_string();
        assert!(err.contains("more than the limit of 64"), "{err}");
        std::fs::write(dir.join("huge.toml"), vec![b'#'; 2 << 20]).unwrap();
        let err = read(&dir.join("huge.toml")).unwrap_err().to_string();
        assert!(err.contains("bytes, more than"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn defer_reads_and_refuses_a_bad_margin() {
        let dir = tempfile::tempdir().unwrap();
        let ok = write(
            dir.path(),
            "d.toml",
            "members = [\"cr.safetensors\"]\ndefer_to = \"v.safetensors\"\ndefer_margin = 0.05",
        );
        let spec = read(&ok).unwrap();
        assert_eq!(
            spec.defer,
            Some(Defer {
                to: dir.path().join("v.safetensors"),
                gate: Gate::Margin(0.05)
            })
        );
        assert_eq!(weight_files(&ok).len(), 3);
        for (name, text, want) in [
            (
                "neg.toml",
                "members = [\"a.safetensors\"]\ndefer_to = \"v.safetensors\"\ndefer_margin = -1",
                "finite number",
            ),
            (
                "lone.toml",
                "members = [\"a.safetensors\"]\ndefer_margin = 0.1",
                "without defer_to",
            ),
            (
                "big.toml",
                "members = [\"a.safetensors\"]\ndefer_to = \"v.safetensors\"\ndefer_share = 1.5",
                "share in [0, 1]",
            ),
            (
                "both.toml",
                "members = [\"a.safetensors\"]\ndefer_to = \"v.safetensors\"\ndefer_margin = 0.1\ndefer_share = 0.1",
                "one gate",
            ),
            (
                "seed.toml",
                "members = [\"a.safetensors\"]\ndefer_to = \"v.safetensors\"\ndefer_seed = 3",
                "without defer_share",
            ),
        ] {
            let e = read(&write(dir.path(), name, text))
                .unwrap_err()
                .to_string();
            assert!(e.contains(name) && e.contains(want), "{e}");
        }
    }

    #[test]
    fn a_share_gate_reads_and_is_a_function_of_the_observation() {
        let dir = tempfile::tempdir().unwrap();
        let ok = write(
            dir.path(),
            "s.toml",
            "members = [\"cr.safetensors\"]\ndefer_to = \"v.safetensors\"\ndefer_share = 0.25\ndefer_seed = 7",
        );
        assert_eq!(
            read(&ok).unwrap().defer.map(|d| d.gate),
            Some(Gate::Share {
                share: 0.25,
                seed: 7
            })
        );
        // 4 000 distinct observations: about a quarter deferred, the same ones every time and
        // whatever batch they arrive in; another seed defers others; shares 0 and 1 none / all.
        let xs =
            tch::Tensor::arange(4000 * 6, (tch::Kind::Float, tch::Device::Cpu)).view([4000, 6]);
        let g = share_gate(&xs, 0.25, 7);
        let n = g.iter().filter(|d| **d).count();
        assert!(
            (900..1100).contains(&n),
            "{n} of 4000 deferred at share 0.25"
        );
        assert_eq!(g, share_gate(&xs, 0.25, 7));
        assert_eq!(share_gate(&xs.narrow(0, 10, 1), 0.25, 7), vec![g[10]]);
        assert_ne!(g, share_gate(&xs, 0.25, 8));
        assert!(share_gate(&xs, 0.0, 7).iter().all(|d| !d));
        assert!(share_gate(&xs, 1.0, 7).iter().all(|d| *d));
        // The scores: the victim's on deferred samples, the director's elsewhere.
        let qd = tch::Tensor::zeros([4000, 2], (tch::Kind::Float, tch::Device::Cpu));
        let qv = tch::Tensor::ones([4000, 2], (tch::Kind::Float, tch::Device::Cpu));
        let q = Vec::<f32>::try_from(sharing_q(&qd, &qv, &xs, 0.25, 7).select(1, 0)).unwrap();
        assert!(q.iter().zip(&g).all(|(v, d)| (*v == 1.0) == *d));
    }

    #[test]
    fn deferring_takes_the_victims_action_only_where_it_cares() {
        // Sample 0: the victim prefers action 1 over the director's 0 by 0.5 > 0.1: defer.
        // Sample 1: the victim prefers 1 by 0.05 ≤ 0.1: the director's 0 stands.
        let qd = tch::Tensor::from_slice(&[1.0f32, 0.0, 1.0, 0.0]).view([2, 2]);
        let qv = tch::Tensor::from_slice(&[0.0f32, 0.5, 0.0, 0.05]).view([2, 2]);
        let a = deferring_q(&qd, &qv, 0.1).argmax(1, false);
        assert_eq!(Vec::<i64>::try_from(a).unwrap(), vec![1, 0]);
        // Margin 0: the victim's action wherever it differs.
        let a = deferring_q(&qd, &qv, 0.0).argmax(1, false);
        assert_eq!(Vec::<i64>::try_from(a).unwrap(), vec![1, 1]);
    }

    #[test]
    fn mean_q_is_the_members_average() {
        let a = tch::Tensor::from_slice(&[1.0f32, 4.0, 0.0]).view([1, 3]);
        let b = tch::Tensor::from_slice(&[3.0f32, 0.0, 0.0]).view([1, 3]);
        let m = mean_q(&[a, b]);
        assert_eq!(
            Vec::<f32>::try_from(m.flatten(0, -1)).unwrap(),
            vec![2.0, 2.0, 0.0]
        );
    }
}
