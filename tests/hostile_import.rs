//! Hostile checkpoints given to `seqattack import`: every one ends in a clear error (exit 2,
//! naming the limit or the fault), within seconds and 1 GiB of address space, and leaves no
//! output. Plus a seeded, structure-aware fuzzer of the pickle reader whose property is that
//! every input ends in `Ok` or a typed error, never a panic, quickly.
//!
//! Long mode for maintainers (not run by the suite's default case count):
//! `SEQATTACK_FUZZ_CASES=1000000 SEQATTACK_FUZZ_SEED=7 cargo test --release --test hostile_import fuzz`

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use seqattack::import::pickle;

mod common;
use common::py as common_py;
use common::temp as common_temp;
use common_temp::TempDir;

// ---- building pickles and archives by hand ------------------------------------------------

/// An int as LONG1 with 8 bytes (any i64).
fn int(b: &mut Vec<u8>, v: i64) {
    b.push(0x8a);
    b.push(8);
    b.extend(v.to_le_bytes());
}

fn text(b: &mut Vec<u8>, s: &str) {
    b.push(b'X');
    b.extend((s.len() as u32).to_le_bytes());
    b.extend(s.as_bytes());
}

fn int_tuple(b: &mut Vec<u8>, xs: &[i64]) {
    b.push(b'(');
    for &x in xs {
        int(b, x);
    }
    b.push(b't');
}

/// One tensor as `torch.save` pickles it: `name: _rebuild_tensor_v2(storage, offset, size,
/// stride, False, OrderedDict())`, its storage the persistent id `('storage', FloatStorage,
/// key, 'cpu', numel)`.
struct T<'a> {
    name: &'a str,
    key: &'a str,
    offset: i64,
    size: Vec<i64>,
    stride: Vec<i64>,
}

fn tensor(b: &mut Vec<u8>, t: &T) {
    text(b, t.name);
    b.extend(b"ctorch._utils\n_rebuild_tensor_v2\n(");
    b.extend(b"(X\x07\x00\x00\x00storagectorch\nFloatStorage\n");
    text(b, t.key);
    text(b, "cpu");
    int(b, 1);
    b.extend(b"tQ");
    int(b, t.offset);
    int_tuple(b, &t.size);
    int_tuple(b, &t.stride);
    b.extend(b"\x89ccollections\nOrderedDict\n)RtR");
}

fn state_dict(ts: &[T]) -> Vec<u8> {
    let mut b = vec![0x80, 2];
    b.extend(b"ccollections\nOrderedDict\n)R(");
    for t in ts {
        tensor(&mut b, t);
    }
    b.extend(b"u.");
    b
}

/// A `torch.save` zip: `archive/data.pkl`, `archive/byteorder`, then `entries` (name under
/// `archive/`, bytes, deflated).
fn torch_zip(pkl: &[u8], entries: &[(&str, Vec<u8>, bool)]) -> Vec<u8> {
    let mut z = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let stored =
        zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    let deflated = zip::write::SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Deflated)
        .large_file(true);
    z.start_file("archive/data.pkl", stored).unwrap();
    z.write_all(pkl).unwrap();
    if !entries.iter().any(|(n, _, _)| *n == "byteorder") {
        z.start_file("archive/byteorder", stored).unwrap();
        z.write_all(b"little").unwrap();
    }
    for (name, bytes, deflate) in entries {
        z.start_file(
            format!("archive/{name}"),
            if *deflate { deflated } else { stored },
        )
        .unwrap();
        z.write_all(bytes).unwrap();
    }
    z.finish().unwrap().into_inner()
}

/// A deflated zip entry of `n` zero bytes, written in chunks.
fn zero_entry_zip(entry: &str, n: u64, pkl: &[u8]) -> Vec<u8> {
    let mut z = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let stored =
        zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    let deflated = zip::write::SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Deflated)
        .compression_level(Some(1))
        .large_file(true);
    if entry != "data.pkl" {
        z.start_file("archive/data.pkl", stored).unwrap();
        z.write_all(pkl).unwrap();
    }
    z.start_file(format!("archive/{entry}"), deflated).unwrap();
    let chunk = vec![0u8; 1 << 20];
    for _ in 0..n >> 20 {
        z.write_all(&chunk).unwrap();
    }
    z.finish().unwrap().into_inner()
}

fn floats(n: usize) -> Vec<u8> {
    (0..n)
        .flat_map(|i| (i as f32 * 0.01).to_le_bytes())
        .collect()
}

// ---- running import ------------------------------------------------------------------------

/// The binary under a 1 GiB address-space limit (`ulimit -v`): an unbounded allocation fails
/// instead of swapping the machine.
fn limited() -> Command {
    let mut c = Command::new("bash");
    c.arg("-c")
        .arg("ulimit -v 1048576; exec \"$@\"")
        .arg("bash")
        .arg(env!("CARGO_BIN_EXE_seqattack"));
    c
}

/// `seqattack import` of `bytes` (as `--from cleanrl`, or `sb3` when `sb3`), under a 1 GiB
/// address-space limit: (exit code, stderr, seconds, the output path).
fn import(dir: &Path, name: &str, bytes: &[u8], sb3: bool) -> (i32, String, f64, PathBuf) {
    let input = dir.join(name);
    std::fs::write(&input, bytes).unwrap();
    let out = dir.join(format!("{name}.safetensors"));
    let t = Instant::now();
    let o = limited()
        .args([
            "import",
            "--from",
            if sb3 { "sb3" } else { "cleanrl" },
            "--out",
        ])
        .arg(&out)
        .arg(&input)
        .output()
        .unwrap();
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stderr).into_owned(),
        t.elapsed().as_secs_f64(),
        out,
    )
}

/// Each hostile file: exit 2, the expected words in the message, no output, under 30 s.
fn refused(dir: &Path, name: &str, bytes: &[u8], sb3: bool, want: &[&str]) {
    let (code, err, secs, out) = import(dir, name, bytes, sb3);
    assert_eq!(code, 2, "{name}: exit {code}, stderr:\n{err}");
    for w in want {
        assert!(err.contains(w), "{name}: stderr lacks '{w}':\n{err}");
    }
    assert!(!out.exists(), "{name}: an output was written");
    assert!(secs < 30.0, "{name}: took {secs:.1} s");
    assert!(err.len() < 4000, "{name}: a {}-byte message", err.len());
    let left: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains(".partial"))
        .collect();
    assert!(left.is_empty(), "{name}: temporaries left: {left:?}");
}

fn one(name: &str, size: Vec<i64>, stride: Vec<i64>, offset: i64) -> Vec<u8> {
    state_dict(&[T {
        name,
        key: "0",
        offset,
        size,
        stride,
    }])
}

/// A state dict naming the tensor `name` twice.
fn twice(name: &str) -> Vec<u8> {
    let t = || T {
        name,
        key: "0",
        offset: 0,
        size: vec![4],
        stride: vec![1],
    };
    state_dict(&[t(), t()])
}

#[test]
fn declared_sizes_are_checked_against_limits_and_the_storage() {
    let d = TempDir::new("hostile-sizes");
    let data = vec![("data/0", floats(16), false)];
    let cases: Vec<(&str, Vec<u8>, Vec<&str>)> = vec![
        (
            "overflowing-size",
            one("w", vec![1 << 32, 1 << 32], vec![1, 1], 0),
            vec!["MAX_TENSOR_ELEMENTS"],
        ),
        (
            "tera-elements",
            one("w", vec![1_000_000, 1_000_000], vec![1_000_000, 1], 0),
            vec!["MAX_TENSOR_ELEMENTS"],
        ),
        (
            "stride-0-giga",
            one("w", vec![1_000_000_000], vec![0], 0),
            vec!["MAX_TENSOR_ELEMENTS"],
        ),
        (
            "past-the-storage",
            one("w", vec![4, 5], vec![5, 1], 0),
            vec!["storage holds 16"],
        ),
        (
            "negative-stride",
            one("w", vec![4], vec![-1], 3),
            vec!["negative offset or stride", "PyTorch refuses"],
        ),
        (
            "negative-size",
            one("w", vec![-4], vec![1], 0),
            vec!["negative size"],
        ),
        (
            "stride-overflow",
            one("w", vec![3], vec![i64::MAX], 0),
            vec!["overflows"],
        ),
        (
            "duplicate-key",
            state_dict(&[
                T {
                    name: "network.0.bias",
                    key: "0",
                    offset: 0,
                    size: vec![4],
                    stride: vec![1],
                },
                T {
                    name: "network.0.bias",
                    key: "0",
                    offset: 4,
                    size: vec![4],
                    stride: vec![1],
                },
            ]),
            vec!["appears twice", "ambiguous"],
        ),
        (
            "control-characters",
            twice("w\u{1b}[2J\u{7}"),
            vec!["w\\u{1b}[2J\\u{7}"],
        ),
    ];
    for (name, pkl, want) in cases {
        refused(d.path(), name, &torch_zip(&pkl, &data), false, &want);
    }
    // A terminal escape is never printed raw.
    let (_, err, _, _) = import(
        d.path(),
        "escape",
        &torch_zip(&twice("x\u{1b}]0;t\u{7}"), &data),
        false,
    );
    assert!(!err.contains('\u{1b}'), "{err}");
}

#[test]
fn pickles_that_explode_are_refused_at_the_stated_limits() {
    let d = TempDir::new("hostile-pickle");
    // 200 000 nested lists in a 400 KB pickle: the depth limit, not a stack overflow.
    let mut deep = vec![0x80, 2];
    deep.extend(std::iter::repeat_n(b"]]", 1).flatten());
    for _ in 0..200_000 {
        deep.extend(b"]");
    }
    for _ in 0..199_999 {
        deep.extend(b"a");
    }
    deep.push(b'.');
    // Billion laughs through the memo: a list of 2 copies of the previous one, 60 levels.
    let mut laughs = vec![0x80, 2, b']', b'q', 0];
    for i in 0..60u8 {
        laughs.extend([b']', b'h', i, b'a', b'h', i, b'a', b'q', i + 1]);
    }
    laughs.push(b'.');
    // A tuple nested inside itself through the memo at every level, 200 deep.
    let mut tuples = vec![0x80, 2, b')', b'q', 0];
    for i in 0..200u8 {
        tuples.extend([b'h', i, 0x85, b'q', i.wrapping_add(1)]);
    }
    tuples.push(b'.');
    let cases: Vec<(&str, Vec<u8>, &str)> = vec![
        ("deep-lists", deep, "nesting depth exceeds the limit of 64"),
        ("billion-laughs", laughs, "copied through the memo"),
        ("deep-tuples", tuples, "nesting depth"),
    ];
    for (name, pkl, want) in cases {
        assert!(pkl.len() < 500_000);
        let e = pickle::state_dict(&pkl).unwrap_err().to_string();
        assert!(e.contains(want), "{name}: {e}");
        refused(d.path(), name, &torch_zip(&pkl, &[]), false, &[want]);
    }
}

#[test]
fn zip_entries_are_read_within_their_limits() {
    let d = TempDir::new("hostile-zip");
    let good = one("w", vec![4], vec![1], 0);
    // 300 MiB of zeros compress to a few hundred KB; each entry is refused past
    // MAX_ENTRY_BYTES (256 MiB) without being read whole, and a long byte order is not echoed.
    let n = 300 << 20;
    for entry in ["data/0", "data.pkl"] {
        let z = zero_entry_zip(entry, n, &good);
        assert!(z.len() < 4 << 20);
        refused(
            d.path(),
            entry.replace('/', "-").as_str(),
            &z,
            false,
            &["MAX_ENTRY_BYTES"],
        );
    }
    let z = zero_entry_zip("byteorder", 64 << 20, &good);
    refused(d.path(), "byteorder", &z, false, &["byteorder"]);
    // SB3's outer zip: a 300 MiB policy.pth.
    let mut outer = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let deflated = zip::write::SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Deflated)
        .compression_level(Some(1))
        .large_file(true);
    outer.start_file("policy.pth", deflated).unwrap();
    let chunk = vec![0u8; 1 << 20];
    for _ in 0..300 {
        outer.write_all(&chunk).unwrap();
    }
    let outer = outer.finish().unwrap().into_inner();
    refused(
        d.path(),
        "sb3-policy",
        &outer,
        true,
        &["policy.pth", "MAX_ENTRY_BYTES"],
    );
    // A storage whose length is no whole number of floats.
    let z = torch_zip(&good, &[("data/0", vec![0u8; 17], false)]);
    refused(
        d.path(),
        "ragged-storage",
        &z,
        false,
        &["not a whole number"],
    );
}

#[test]
fn special_and_oversized_files_are_refused_before_reading() {
    let d = TempDir::new("hostile-files");
    let o = Command::new(env!("CARGO_BIN_EXE_seqattack"))
        .args(["import", "--from", "cleanrl", "--out"])
        .arg(d.path().join("o.safetensors"))
        .arg("/dev/zero")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("not a regular file"), "{err}");
    // A config that never ends is refused at MAX_CONFIG_BYTES, not read until memory runs out.
    let t = Instant::now();
    let o = limited()
        .args(["reproduce", "--config", "/dev/zero", "--list"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("MAX_CONFIG_BYTES"), "{err}");
    assert!(t.elapsed() < Duration::from_secs(20));
    // A sparse file over MAX_CHECKPOINT_BYTES is refused by its size.
    let big = d.path().join("big.cleanrl_model");
    let f = std::fs::File::create(&big).unwrap();
    f.set_len(seqattack::import::MAX_CHECKPOINT_BYTES + 1)
        .unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_seqattack"))
        .args(["import", "--from", "cleanrl", "--out"])
        .arg(d.path().join("big.safetensors"))
        .arg(&big)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("MAX_CHECKPOINT_BYTES"), "{err}");
}

#[test]
fn a_real_checkpoint_still_imports() {
    let d = TempDir::new("hostile-real");
    let bytes =
        std::fs::read(common_py::repo().join("tests/fixtures/import/cleanrl.cleanrl_model"))
            .unwrap();
    let (code, err, _, out) = import(d.path(), "real", &bytes, false);
    assert_eq!(code, 0, "{err}");
    assert!(out.is_file());
}

// ---- the fuzzer ----------------------------------------------------------------------------

/// Opcodes the reader knows, with their argument lengths (None: a line-terminated pair).
const OPS: &[(u8, usize)] = &[
    (0x80, 1),
    (0x95, 8),
    (b'.', 0),
    (b'}', 0),
    (b']', 0),
    (b')', 0),
    (b'(', 0),
    (b'N', 0),
    (0x88, 0),
    (0x89, 0),
    (b'K', 1),
    (b'M', 2),
    (b'J', 4),
    (b'G', 8),
    (b'q', 1),
    (b'h', 1),
    (0x94, 0),
    (b't', 0),
    (0x85, 0),
    (0x86, 0),
    (0x87, 0),
    (b'a', 0),
    (b'e', 0),
    (b's', 0),
    (b'u', 0),
    (b'Q', 0),
    (b'R', 0),
    (b'b', 0),
];

/// One fuzz case: a valid state dict mutated (bytes flipped, spans duplicated, cut), or a
/// random opcode stream with well-formed arguments, globals and strings.
fn case(rng: &mut ChaCha8Rng) -> Vec<u8> {
    match rng.random_range(0..3) {
        0 => {
            let n = rng.random_range(1..4);
            let ts: Vec<T> = (0..n)
                .map(|_| T {
                    name: "w",
                    key: "0",
                    offset: rng.random_range(-2..4),
                    size: (0..rng.random_range(0..4))
                        .map(|_| rng.random_range(-1..5))
                        .collect(),
                    stride: (0..rng.random_range(0..4))
                        .map(|_| rng.random_range(-1..5))
                        .collect(),
                })
                .collect();
            let mut b = state_dict(&ts);
            for _ in 0..rng.random_range(0..6) {
                if b.is_empty() {
                    break;
                }
                let i = rng.random_range(0..b.len());
                match rng.random_range(0..3) {
                    0 => b[i] = rng.random(),
                    1 => {
                        let j = rng.random_range(i..b.len().min(i + 64));
                        let span = b[i..j].to_vec();
                        for _ in 0..rng.random_range(1..50) {
                            b.splice(i..i, span.iter().copied());
                        }
                    }
                    _ => b.truncate(i),
                }
            }
            b
        }
        _ => {
            let mut b = vec![0x80, 2];
            for _ in 0..rng.random_range(1..400) {
                match rng.random_range(0..10) {
                    0 => b.extend(b"ccollections\nOrderedDict\n"),
                    1 => b.extend(b"ctorch._utils\n_rebuild_tensor_v2\n"),
                    2 => b.extend(b"ctorch\nFloatStorage\n"),
                    3 => text(&mut b, ["storage", "0", "cpu", "w"][rng.random_range(0..4)]),
                    4 => int(&mut b, rng.random_range(-3..1 << 40)),
                    _ => {
                        let (op, n) = OPS[rng.random_range(0..OPS.len())];
                        if op == b'.' && rng.random_range(0..4) != 0 {
                            continue;
                        }
                        b.push(op);
                        for _ in 0..n {
                            b.push(if op == b'q' || op == b'h' {
                                rng.random_range(0..8)
                            } else {
                                rng.random()
                            });
                        }
                    }
                }
            }
            b.push(b'.');
            b
        }
    }
}

#[test]
fn fuzz_the_pickle_reader_never_panics() {
    let cases: u64 = std::env::var("SEQATTACK_FUZZ_CASES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(20_000);
    let seed: u64 = std::env::var("SEQATTACK_FUZZ_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(99);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut ok, mut refused) = (0u64, 0u64);
    let mut slowest = Duration::ZERO;
    for n in 0..cases {
        let b = case(&mut rng);
        let t = Instant::now();
        let r = std::panic::catch_unwind(|| pickle::state_dict(&b).map(|sd| sd.len()));
        let took = t.elapsed();
        slowest = slowest.max(took);
        match r {
            Ok(Ok(_)) => ok += 1,
            Ok(Err(e)) => {
                refused += 1;
                assert!(!e.to_string().is_empty());
            }
            Err(_) => panic!(
                "case {n} (seed {seed}) panicked; input ({} bytes): {:02x?}",
                b.len(),
                &b[..b.len().min(512)]
            ),
        }
        assert!(
            took < Duration::from_secs(2),
            "case {n} (seed {seed}) took {took:?}"
        );
    }
    // The generator reaches both outcomes (it is not only producing garbage).
    assert!(ok > 0 && refused > 0, "ok {ok}, refused {refused}");
    eprintln!("fuzz: {cases} cases, {ok} read, {refused} refused, slowest {slowest:?}");
}
