//! `precision = "auto"` follows the hardware: bf16 only where the CPU has bf16 matrix units
//! (AMX-BF16, AVX512-BF16), fp32 elsewhere; an explicit bf16 without them warns once; the run
//! records what it resolved to and the machine. The host class without bf16 units is made
//! here by capping oneDNN below the bf16 instructions (`ONEDNN_MAX_CPU_ISA=AVX512_CORE`),
//! which is also what libtorch's kernels then see.

mod common;
use common::run;
use common::temp;

use run::{seqattack as bin, succeed};

/// Whether this CPU has bf16 units, read independently of the binary: `/proc/cpuinfo`.
fn cpuinfo_has_bf16_units() -> bool {
    let text = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let flags = text
        .lines()
        .find(|l| l.starts_with("flags"))
        .unwrap_or_default();
    flags
        .split_whitespace()
        .any(|f| f == "amx_bf16" || f == "avx512_bf16")
}

/// A few hundred steps of `train` (updates included) in `dir`, `extra` flags, `cap` as
/// oneDNN's ISA cap.
fn tiny_train(dir: &std::path::Path, extra: &[&str], cap: Option<&str>) -> (String, String) {
    let mut c = bin();
    c.args(["train", "--run-dir", dir.to_str().unwrap(), "--no-progress"])
        .args(["--total-steps", "240", "--seed", "3"])
        .args([
            "--set",
            "learning_starts=200",
            "--set",
            "replay.capacity=1000",
        ])
        .args(["--set", "checkpoint_every=1000", "--set", "threads=1"])
        .args(["--set", "device=\"cpu\""])
        .args(extra)
        .env_remove("ONEDNN_MAX_CPU_ISA")
        .env_remove("DNNL_MAX_CPU_ISA");
    if let Some(cap) = cap {
        c.env("ONEDNN_MAX_CPU_ISA", cap);
    }
    succeed(&mut c)
}

fn recorded(dir: &std::path::Path, file: &str) -> toml::Value {
    let text = std::fs::read_to_string(dir.join(file)).unwrap();
    toml::from_str(&text).unwrap()
}

#[test]
fn auto_trains_in_fp32_without_bf16_units_and_records_it() {
    let t = temp::TempDir::new("precision-auto-capped");
    let run = t.path().join("run");
    let (_, err) = tiny_train(&run, &[], Some("AVX512_CORE"));
    assert!(
        err.contains("precision: fp32 (auto: fp32, as oneDNN is capped at AVX512_CORE"),
        "{err}"
    );
    assert!(!err.contains("warning"), "auto never warns:\n{err}");
    let cfg = recorded(&run, "config.toml");
    assert_eq!(cfg["precision"].as_str(), Some("fp32"));
    let machine = cfg["machine"].as_str().unwrap();
    assert!(machine.starts_with("CPU "), "{machine}");
    assert!(
        machine.contains("ONEDNN_MAX_CPU_ISA=AVX512_CORE"),
        "{machine}"
    );
    assert!(machine.contains("libtorch "), "{machine}");
    // The resumed run keeps the recorded precision (and says so), whatever auto would pick.
    let (_, err) = succeed(
        bin()
            .args(["train", "--resume", run.to_str().unwrap(), "--no-progress"])
            .args(["--total-steps", "260"])
            .env_remove("ONEDNN_MAX_CPU_ISA"),
    );
    assert!(
        err.contains("precision: fp32 (fp32 as configured)"),
        "{err}"
    );
}

#[test]
fn explicit_bf16_without_units_runs_and_warns_once() {
    let t = temp::TempDir::new("precision-bf16-capped");
    let run = t.path().join("run");
    let (_, err) = tiny_train(&run, &["--precision", "bf16"], Some("AVX512_CORE"));
    let warnings: Vec<&str> = err.lines().filter(|l| l.starts_with("warning:")).collect();
    assert_eq!(warnings.len(), 1, "one warning:\n{err}");
    let w = warnings[0];
    assert!(
        w.contains("precision = \"bf16\" on a CPU without bf16 matrix units"),
        "{w}"
    );
    assert!(w.contains("capped at AVX512_CORE"), "{w}");
    assert!(w.contains("0.39-0.49x the fp32 training speed"), "{w}");
    assert_eq!(
        recorded(&run, "config.toml")["precision"].as_str(),
        Some("bf16")
    );
}

#[test]
fn auto_follows_this_cpu() {
    let t = temp::TempDir::new("precision-auto-here");
    let run = t.path().join("run");
    let (_, err) = tiny_train(&run, &[], None);
    let cfg = recorded(&run, "config.toml");
    if cpuinfo_has_bf16_units() {
        assert_eq!(cfg["precision"].as_str(), Some("bf16"), "{err}");
        assert!(err.contains("precision: bf16 (auto: bf16 on "), "{err}");
    } else {
        assert_eq!(cfg["precision"].as_str(), Some("fp32"), "{err}");
        assert!(err.contains("precision: fp32 (auto: fp32, as "), "{err}");
    }
    let (out, _) = succeed(bin().args(["bench", "machine"]));
    let model = std::fs::read_to_string("/proc/cpuinfo")
        .unwrap_or_default()
        .lines()
        .find(|l| l.starts_with("model name"))
        .and_then(|l| l.split_once(':'))
        .map(|(_, v)| v.trim().to_string());
    if let Some(model) = model {
        assert!(out.contains(&format!("machine: CPU {model} |")), "{out}");
    }
    let want = if cpuinfo_has_bf16_units() {
        "bf16"
    } else {
        "fp32"
    };
    assert!(
        out.contains(&format!("precision auto on cpu: {want} (")),
        "{out}"
    );
}

#[test]
fn train_atn_records_the_resolved_precision() {
    let t = temp::TempDir::new("precision-atn");
    let run = t.path().join("atn");
    let victim = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/models/pong-dqn-seed1/online.safetensors"
    );
    let (_, err) = succeed(
        bin()
            .args(["train-atn", "--victim", victim, "--epsilon", "1e-4"])
            .args(["--run-dir", run.to_str().unwrap(), "--no-progress"])
            .args(["--total-steps", "120"])
            .args(["--set", "dqn.learning_starts=100", "--set", "dqn.threads=1"])
            .args([
                "--set",
                "dqn.replay.capacity=500",
                "--set",
                "dqn.device=\"cpu\"",
            ])
            .env("ONEDNN_MAX_CPU_ISA", "AVX512_CORE"),
    );
    assert!(err.contains("precision: fp32 (auto: fp32"), "{err}");
    let atn = recorded(&run, "atn.toml");
    assert_eq!(atn["dqn"]["precision"].as_str(), Some("fp32"));
    assert!(
        atn["dqn"]["machine"]
            .as_str()
            .unwrap()
            .contains("precision auto: fp32")
    );
}

#[test]
fn bench_dqn_prints_every_row_when_the_peer_fails() {
    // A "Python" that fails at once: our row is printed, the peer's says it failed, and the
    // command exits non-zero after the rows, naming the failure.
    let o = bin()
        .args(["bench", "dqn", "--steps", "240", "--learning-starts", "200"])
        .args(["--threads", "1", "--precision", "fp32"])
        .env("SEQATTACK_PYTHON", "/bin/false")
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{out}\n{err}");
    assert!(out.starts_with("machine: CPU "), "{out}");
    assert!(out.contains("seqattack (tch) fp32"), "{out}");
    assert!(
        out.contains("pytorch fp32") && out.contains("failed ("),
        "{out}"
    );
    assert!(err.contains("the PyTorch peer failed for fp32"), "{err}");
}
