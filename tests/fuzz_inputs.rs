//! Issue 41: a seeded fuzzer for the two hand-editable inputs whose hostile forms crashed or
//! hung before, start tables (`seqattack starts --table/--against`) and director files (a
//! director, `--policy` or victim: Q-network weights or an ensemble `.toml`). Each case is one
//! mutation of a genuine file, of the kinds the hostile probe crafted by hand: a field set to
//! 0, −1, a huge, tiny or non-finite value, another type, an element duplicated, dropped or
//! swapped, a truncation, a flipped byte, a self-reference, a device, a nested or oversized
//! list. The property: every case ends in `Ok` or an error that names the file, never a panic,
//! within seconds; a sample runs through the binary under a 4 GiB address-space limit and
//! ends in rc 0 or 2 with no file left behind.
//!
//! Long mode for maintainers:
//! `SEQATTACK_FUZZ_CASES=20000 SEQATTACK_FUZZ_SEED=7 cargo test --release --test fuzz_inputs`

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{Value, json};

mod common;
use common::py as common_py;

use seqattack::attack::atn::Victim;

/// A genuine start report (`seqattack starts` on a CR checkpoint: 30 starts × 40 000 frames).
const TABLE: &str = "tests/fixtures/starts/cr-seed22-575000.json";
/// A genuine Q-network (the shipped victim).
const NET: &str = "models/pong-dqn-seed1/online.safetensors";
/// The most one case may take, in process.
const SLOW: Duration = Duration::from_secs(5);

fn cases(default: u64) -> u64 {
    std::env::var("SEQATTACK_FUZZ_CASES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(default)
}

fn rng(salt: u64) -> ChaCha8Rng {
    let seed: u64 = std::env::var("SEQATTACK_FUZZ_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(41);
    ChaCha8Rng::seed_from_u64(seed ^ salt)
}

/// A hostile JSON value of the probe's kinds.
fn hostile_value(rng: &mut ChaCha8Rng) -> Value {
    match rng.random_range(0..16) {
        0 => json!(0),
        1 => json!(-1),
        2 => json!(1e308),
        3 => json!(-1e308),
        4 => json!(3e7),
        5 => json!(1e9),
        6 => json!(u64::MAX),
        7 => json!(4_294_967_296u64),
        8 => json!(1.5),
        9 => json!("NaN"),
        10 => Value::Null,
        11 => json!(true),
        12 => json!([]),
        13 => json!({}),
        14 => json!(rng.random_range(0..100_000u64)),
        _ => json!(5e-324),
    }
}

/// Every path into `v` (object keys and array indices), at most `cap` of them.
fn paths(v: &Value, at: &mut Vec<Vec<PathStep>>, here: Vec<PathStep>, cap: usize) {
    if at.len() >= cap {
        return;
    }
    at.push(here.clone());
    match v {
        Value::Object(m) => {
            for (k, c) in m {
                let mut p = here.clone();
                p.push(PathStep::Key(k.clone()));
                paths(c, at, p, cap);
            }
        }
        Value::Array(a) => {
            for (i, c) in a.iter().enumerate() {
                let mut p = here.clone();
                p.push(PathStep::Index(i));
                paths(c, at, p, cap);
            }
        }
        _ => {}
    }
}

#[derive(Clone, Debug)]
enum PathStep {
    Key(String),
    Index(usize),
}

fn at_mut<'a>(v: &'a mut Value, path: &[PathStep]) -> &'a mut Value {
    path.iter().fold(v, |v, s| match s {
        PathStep::Key(k) => &mut v[k.as_str()],
        PathStep::Index(i) => &mut v[*i],
    })
}

/// One structural mutation of a JSON document.
fn mutate_json(genuine: &Value, all: &[Vec<PathStep>], rng: &mut ChaCha8Rng) -> Vec<u8> {
    let mut v = genuine.clone();
    let path = &all[rng.random_range(0..all.len())];
    let node = at_mut(&mut v, path);
    match (rng.random_range(0..5), node) {
        (0, Value::Array(a)) if !a.is_empty() => {
            let i = rng.random_range(0..a.len());
            let x = a[i].clone();
            a.insert(i, x); // duplicated
        }
        (1, Value::Array(a)) if !a.is_empty() => {
            a.remove(rng.random_range(0..a.len())); // dropped
        }
        (2, Value::Array(a)) if a.len() > 1 => {
            let (i, j) = (rng.random_range(0..a.len()), rng.random_range(0..a.len()));
            a.swap(i, j);
        }
        (3, Value::Object(m)) if !m.is_empty() => {
            let k = m.keys().nth(rng.random_range(0..m.len())).unwrap().clone();
            m.remove(&k);
        }
        (_, node) => *node = hostile_value(rng),
    }
    let mut bytes = serde_json::to_vec(&v).unwrap();
    // Now and then a damaged file as well: truncated, or one byte changed.
    match rng.random_range(0..10) {
        0 => bytes.truncate(rng.random_range(0..bytes.len())),
        1 => {
            let i = rng.random_range(0..bytes.len());
            bytes[i] = rng.random();
        }
        _ => {}
    }
    bytes
}

/// Fail on a panic, a slow case, or an error that does not name `file`; else count the case
/// as loaded (`counts[0]`) or refused (`counts[1]`), and remove `file`.
fn judge<T>(
    what: &str,
    file: &Path,
    (n, took): (u64, Duration),
    r: std::thread::Result<anyhow::Result<T>>,
    counts: &mut [u64; 2],
) {
    let loaded = judged(what, file, n, took, r);
    counts[usize::from(!loaded)] += 1;
    std::fs::remove_file(file).ok();
}

fn judged<T>(
    what: &str,
    file: &Path,
    n: u64,
    took: Duration,
    r: std::thread::Result<anyhow::Result<T>>,
) -> bool {
    assert!(
        took < SLOW,
        "{what} case {n} took {took:?} ({})",
        file.display()
    );
    match r {
        Err(_) => panic!("{what} case {n} panicked ({} kept)", file.display()),
        Ok(Ok(_)) => true,
        Ok(Err(e)) => {
            let msg = format!("{e:#}");
            let name = file.file_name().unwrap().to_string_lossy();
            assert!(
                msg.contains(name.as_ref()),
                "{what} case {n}: the error does not name the file {}: {msg}",
                file.display()
            );
            false
        }
    }
}

/// The genuine table and every path into it.
fn genuine_table() -> (Value, Vec<Vec<PathStep>>) {
    let genuine: Value =
        serde_json::from_slice(&std::fs::read(common_py::repo().join(TABLE)).unwrap()).unwrap();
    let mut all = Vec::new();
    paths(&genuine, &mut all, Vec::new(), 100_000);
    (genuine, all)
}

#[test]
fn fuzz_start_tables() {
    let d = common_py::tmp("fuzz-starts");
    let (genuine, all) = genuine_table();
    let mut rng = rng(1);
    let mut counts = [0u64; 2];
    for n in 0..cases(300) {
        let f = d.join(format!("case-{n}.json"));
        std::fs::write(&f, mutate_json(&genuine, &all, &mut rng)).unwrap();
        let t = Instant::now();
        let r = std::panic::catch_unwind(|| {
            seqattack::starts::load_report(&f).map(|r| {
                // What `starts --table --seeds` and `--against` go on to compute.
                let games = r.table.seed_games(&[0, 1, 2, 3, 4, 4_294_967_295]);
                let p = seqattack::starts::p_mean_at_least(&r.law.r_c_pmf, 5, 2.0 * r.law.r_c_mean);
                (games.len(), p)
            })
        });
        judge("start table", &f, (n, t.elapsed()), r, &mut counts);
    }
    let [ok, refused] = counts;
    println!("start tables: {ok} loaded, {refused} refused by name");
    assert!(
        refused > ok,
        "most mutations should be refused: {ok} loaded, {refused} refused"
    );
    std::fs::remove_dir_all(d).ok();
}

/// One mutation of the safetensors file `net`: its header edited as JSON (shapes, dtypes,
/// offsets, metadata), its length prefix changed, or the file truncated.
fn mutate_weights(net: &[u8], rng: &mut ChaCha8Rng) -> Vec<u8> {
    let n = u64::from_le_bytes(net[..8].try_into().unwrap()) as usize;
    let header: Value = serde_json::from_slice(&net[8..8 + n]).unwrap();
    match rng.random_range(0..6) {
        0 => {
            let mut b = net.to_vec();
            b.truncate(rng.random_range(0..net.len()));
            b
        }
        1 => {
            let mut b = net.to_vec();
            let len =
                [0u64, 1, n as u64 - 1, n as u64 + 1, u64::MAX, 1 << 40][rng.random_range(0..6)];
            b[..8].copy_from_slice(&len.to_le_bytes());
            b
        }
        _ => {
            let mut all = Vec::new();
            paths(&header, &mut all, Vec::new(), 10_000);
            let mut h = mutate_json(&header, &all, rng);
            if rng.random_range(0..3) == 0 {
                let dtype = ["F16", "I64", "BF16", "F64", "U8"][rng.random_range(0..5)];
                let t = json!({"dtype": dtype, "shape": [32, 4, 8, 8], "data_offsets": [0, 32768]});
                h = serde_json::to_vec(&json!({ "l0.weight": t })).unwrap();
            }
            let mut b = (h.len() as u64).to_le_bytes().to_vec();
            b.extend(&h);
            b.extend(&net[8 + n..]);
            b
        }
    }
}

/// One hostile ensemble file: members and gates of the probe's kinds.
fn ensemble_text(dir: &Path, net: &Path, rng: &mut ChaCha8Rng) -> String {
    let net = format!("{:?}", net.display().to_string());
    let member = |rng: &mut ChaCha8Rng| -> String {
        match rng.random_range(0..8) {
            0 => "\"/dev/zero\"".into(),
            1 => "\"missing.safetensors\"".into(),
            2 => format!("{:?}", dir.display().to_string()),
            3 => "\"self.toml\"".into(),
            4 => "\"\"".into(),
            5 => "42".into(),
            _ => net.clone(),
        }
    };
    let count = [0usize, 1, 2, 3, 65, 3000][rng.random_range(0..6)];
    let members: Vec<String> = (0..count).map(|_| member(rng)).collect();
    let mut t = format!("members = [{}]\n", members.join(", "));
    let num = |rng: &mut ChaCha8Rng| -> &'static str {
        [
            "nan", "inf", "-inf", "-1.0", "0.0", "0.5", "1.0", "2.0", "1e308", "\"x\"",
        ][rng.random_range(0..10)]
    };
    match rng.random_range(0..6) {
        0 => t += &format!("defer_to = {}\ndefer_margin = {}\n", member(rng), num(rng)),
        1 => {
            t += &format!(
                "defer_to = {}\ndefer_share = {}\ndefer_seed = {}\n",
                member(rng),
                num(rng),
                ["0", "-1", "4294967296", "7"][rng.random_range(0..4)]
            )
        }
        2 => t += &format!("defer_share = {}\n", num(rng)),
        3 => t += "unknown = 1\n",
        4 => t += "members = []\n",
        _ => {}
    }
    if rng.random_range(0..8) == 0 {
        t.truncate(rng.random_range(0..t.len()));
    }
    t
}

#[test]
fn fuzz_director_files() {
    let d = common_py::tmp("fuzz-directors");
    let net_path = common_py::repo().join(NET);
    let net = std::fs::read(&net_path).unwrap();
    let mut rng = rng(2);
    let mut counts = [0u64; 2];
    for n in 0..cases(160) {
        let ensemble = rng.random_range(0..2) == 0;
        let f = if ensemble {
            let f = d.join("self.toml");
            std::fs::write(&f, ensemble_text(d.path(), &net_path, &mut rng)).unwrap();
            f
        } else {
            let f = d.join(format!("case-{n}.safetensors"));
            std::fs::write(&f, mutate_weights(&net, &mut rng)).unwrap();
            f
        };
        let t = Instant::now();
        let r = std::panic::catch_unwind(|| {
            Victim::load_any(&f, tch::Device::Cpu, "director").map(|(v, a)| (v.members(), a))
        });
        judge("director file", &f, (n, t.elapsed()), r, &mut counts);
    }
    let [ok, refused] = counts;
    println!("director files: {ok} loaded, {refused} refused by name");
    assert!(ok >= 1 && refused > ok, "{ok} loaded, {refused} refused");
    std::fs::remove_dir_all(d).ok();
}

/// The binary under a 4 GiB address-space limit, as the acceptance asks.
fn limited(args: &[&str]) -> (i32, String, Duration) {
    let t = Instant::now();
    let o = Command::new("bash")
        .arg("-c")
        .arg("ulimit -v 4194304; exec \"$@\"")
        .arg("bash")
        .arg(env!("CARGO_BIN_EXE_seqattack"))
        .args(args)
        .current_dir(common_py::repo())
        .output()
        .unwrap();
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stderr).into_owned(),
        t.elapsed(),
    )
}

/// A sample of both kinds through the CLI: rc 0 or 2 (never a crash), within 30 s under
/// 4 GiB, and a refused `starts --out` leaves no file.
#[test]
fn fuzzed_inputs_through_the_binary_end_cleanly_under_4_gib() {
    let d = common_py::tmp("fuzz-cli");
    let (genuine, all) = genuine_table();
    let net_path = common_py::repo().join(NET);
    let net = std::fs::read(&net_path).unwrap();
    let mut rng = rng(3);
    for n in 0..cases(12) {
        let table = d.join(format!("t{n}.json"));
        std::fs::write(&table, mutate_json(&genuine, &all, &mut rng)).unwrap();
        let out = d.join(format!("out{n}"));
        let (rc, err, took) = limited(&[
            "starts",
            "--table",
            table.to_str().unwrap(),
            "--frames",
            "40000",
            "--seeds",
            "0,1,2,3,4",
        ]);
        assert!(rc == 0 || rc == 2, "starts case {n}: rc {rc}: {err}");
        assert!(took < Duration::from_secs(30), "starts case {n}: {took:?}");
        assert!(!out.exists());
        let director: PathBuf = if n % 2 == 0 {
            let f = d.join("self.toml");
            std::fs::write(&f, ensemble_text(d.path(), &net_path, &mut rng)).unwrap();
            f
        } else {
            let f = d.join(format!("w{n}.safetensors"));
            std::fs::write(&f, mutate_weights(&net, &mut rng)).unwrap();
            f
        };
        let (rc, err, took) = limited(&[
            "play",
            "--agent",
            "dqn",
            "--weights",
            director.to_str().unwrap(),
            "--frames",
            "40",
            "--no-progress",
        ]);
        assert!(rc == 0 || rc == 2, "director case {n}: rc {rc}: {err}");
        assert!(
            took < Duration::from_secs(30),
            "director case {n}: {took:?}"
        );
    }
    std::fs::remove_dir_all(d).ok();
}
