//! The machine at hand: which CPU this is, whether it has bfloat16 matrix units, and so which
//! arithmetic `precision = "auto"` trains in.
//!
//! bf16 pays only where oneDNN has hardware for it: AMX-BF16 tiles (Sapphire Rapids and later)
//! or the AVX512-BF16 dot-product instructions (Cooper Lake, Zen 4 and later). On a CPU with
//! AVX-512 but neither, libtorch still runs bf16, by converting to f32 around every kernel,
//! and training is slower than plain fp32 — measured 0.39–0.49× (`docs/speed.md`). So `auto`
//! picks bf16 only on such a CPU (or on CUDA), and an explicit `bf16` elsewhere runs but warns.
//!
//! oneDNN's own cap, `ONEDNN_MAX_CPU_ISA` (or the older `DNNL_MAX_CPU_ISA`), is honoured: capped
//! at an ISA without bf16 instructions (e.g. `AVX512_CORE`), oneDNN emulates bf16 exactly as on
//! a CPU without the units, so the CPU counts as one without them. This also makes the host
//! class without bf16 units reproducible on a machine that has them.

use std::sync::OnceLock;
use std::sync::atomic::{AtomicBool, Ordering};

use crate::{Precision, PrecisionSetting};

/// Measured cost of bf16 on a CPU without bf16 units, for the warning (docs/speed.md).
pub const EMULATED_BF16_COST: &str = "0.39-0.49x the fp32 training speed";

/// oneDNN ISA names (`ONEDNN_MAX_CPU_ISA`) that stop below the bf16 instructions.
const ISAS_WITHOUT_BF16: &[&str] = &[
    "SSE41",
    "AVX",
    "AVX2",
    "AVX2_VNNI",
    "AVX2_VNNI_2",
    "AVX512_CORE",
    "AVX512_CORE_VNNI",
];

/// What the arithmetic depends on, read once from the CPU and the environment.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Cpu {
    /// The model name (`/proc/cpuinfo`), or the architecture where it cannot be read.
    pub model: String,
    pub avx2: bool,
    pub avx512f: bool,
    /// AVX512-BF16 (`vdpbf16ps`), enabled by the OS.
    pub avx512_bf16: bool,
    /// AMX-BF16 tiles, enabled by the OS.
    pub amx_bf16: bool,
    /// `ONEDNN_MAX_CPU_ISA` / `DNNL_MAX_CPU_ISA` as set, if any.
    pub onednn_cap: Option<String>,
}

impl Cpu {
    /// This machine's CPU (read once per process).
    pub fn here() -> &'static Cpu {
        static CPU: OnceLock<Cpu> = OnceLock::new();
        CPU.get_or_init(Cpu::detect)
    }

    fn detect() -> Cpu {
        let flags = x86::flags();
        let cap = ["ONEDNN_MAX_CPU_ISA", "DNNL_MAX_CPU_ISA"]
            .iter()
            .find_map(|v| std::env::var(v).ok())
            .map(|s| s.trim().to_ascii_uppercase())
            .filter(|s| !s.is_empty());
        Cpu {
            model: model_name().unwrap_or_else(|| std::env::consts::ARCH.to_string()),
            avx2: flags.avx2,
            avx512f: flags.avx512f,
            avx512_bf16: flags.avx512_bf16,
            amx_bf16: flags.amx_bf16,
            onednn_cap: cap,
        }
    }

    /// The bf16 unit oneDNN will use, or why there is none.
    pub fn bf16_unit(&self) -> Result<&'static str, String> {
        if let Some(cap) = &self.onednn_cap
            && ISAS_WITHOUT_BF16.contains(&cap.as_str())
        {
            return Err(format!(
                "oneDNN is capped at {cap} (ONEDNN_MAX_CPU_ISA), below the bf16 instructions"
            ));
        }
        if self.amx_bf16 {
            Ok("AMX-BF16")
        } else if self.avx512_bf16 {
            Ok("AVX512-BF16")
        } else {
            Err(format!(
                "{} has neither AMX-BF16 nor AVX512-BF16",
                self.model
            ))
        }
    }

    /// The flags that matter here, as `/proc/cpuinfo` names them.
    pub fn flag_names(&self) -> Vec<&'static str> {
        [
            (self.avx2, "avx2"),
            (self.avx512f, "avx512f"),
            (self.avx512_bf16, "avx512_bf16"),
            (self.amx_bf16, "amx_bf16"),
        ]
        .into_iter()
        .filter_map(|(on, name)| on.then_some(name))
        .collect()
    }
}

/// The libtorch this binary was built against (read from the wheel by build.rs).
pub fn libtorch_version() -> &'static str {
    option_env!("SEQATTACK_LIBTORCH_VERSION").unwrap_or("unknown")
}

/// One line naming the machine, for benchmarks and run logs: CPU, relevant flags, libtorch
/// threads, libtorch version and any oneDNN cap.
pub fn describe(threads: i64) -> String {
    let cpu = Cpu::here();
    let flags = cpu.flag_names();
    let mut s = format!(
        "CPU {} | flags: {} | {} libtorch threads ({} cores online) | libtorch {}",
        cpu.model,
        if flags.is_empty() {
            "none of avx2/avx512f/avx512_bf16/amx_bf16".to_string()
        } else {
            flags.join(" ")
        },
        threads,
        std::thread::available_parallelism().map_or(0, |n| n.get()),
        libtorch_version()
    );
    if let Some(cap) = &cpu.onednn_cap {
        s.push_str(&format!(" | ONEDNN_MAX_CPU_ISA={cap}"));
    }
    s
}

/// A setting resolved for a device: the precision and why.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Resolved {
    pub precision: Precision,
    /// e.g. "auto: Intel Xeon has AMX-BF16".
    pub reason: String,
    /// Set for an explicit bf16 on a CPU without bf16 units: the warning to print.
    pub warning: Option<String>,
}

/// Resolve `setting` for a run on `cuda` (true) or the CPU `cpu`: `auto` is bf16 on CUDA and
/// on a CPU with bf16 units, fp32 elsewhere; explicit settings stay, with a warning for bf16
/// on a CPU without the units.
pub fn resolve_on(setting: PrecisionSetting, cuda: bool, cpu: &Cpu) -> Resolved {
    let unit = if cuda { Ok("CUDA") } else { cpu.bf16_unit() };
    match (setting, unit) {
        (PrecisionSetting::Auto, Ok(u)) => Resolved {
            precision: Precision::Bf16,
            reason: format!("auto: bf16 on {u}"),
            warning: None,
        },
        (PrecisionSetting::Auto, Err(why)) => Resolved {
            precision: Precision::Fp32,
            reason: format!("auto: fp32, as {why}"),
            warning: None,
        },
        (PrecisionSetting::Fp32, _) => Resolved {
            precision: Precision::Fp32,
            reason: "fp32 as configured".into(),
            warning: None,
        },
        (PrecisionSetting::Bf16, Ok(u)) => Resolved {
            precision: Precision::Bf16,
            reason: format!("bf16 as configured, on {u}"),
            warning: None,
        },
        (PrecisionSetting::Bf16, Err(why)) => Resolved {
            precision: Precision::Bf16,
            reason: "bf16 as configured, emulated".into(),
            warning: Some(format!(
                "warning: precision = \"bf16\" on a CPU without bf16 matrix units ({why}); \
                 libtorch emulates bf16 there, measured at {EMULATED_BF16_COST} \
                 (docs/speed.md). precision = \"auto\" trains in fp32 on this CPU."
            )),
        },
    }
}

/// [`resolve_on`] for this machine; an explicit bf16 without units warns on stderr, once per
/// process.
pub fn resolve(setting: PrecisionSetting, device: tch::Device) -> Resolved {
    let r = resolve_on(setting, device.is_cuda(), Cpu::here());
    if let Some(w) = &r.warning {
        static WARNED: AtomicBool = AtomicBool::new(false);
        if !WARNED.swap(true, Ordering::Relaxed) {
            eprintln!("{w}");
        }
    }
    r
}

/// The CPU's model name from `/proc/cpuinfo` (Linux).
fn model_name() -> Option<String> {
    let text = std::fs::read_to_string("/proc/cpuinfo").ok()?;
    text.lines()
        .find(|l| l.starts_with("model name"))
        .and_then(|l| l.split_once(':'))
        .map(|(_, v)| v.trim().to_string())
        .filter(|v| !v.is_empty())
}

/// Feature bits as the OS enables them.
#[derive(Default)]
struct Flags {
    avx2: bool,
    avx512f: bool,
    avx512_bf16: bool,
    amx_bf16: bool,
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::{__cpuid, __cpuid_count, _xgetbv};

    pub(super) fn flags() -> super::Flags {
        super::Flags {
            avx2: std::arch::is_x86_feature_detected!("avx2"),
            avx512f: std::arch::is_x86_feature_detected!("avx512f"),
            avx512_bf16: std::arch::is_x86_feature_detected!("avx512bf16"),
            amx_bf16: amx_bf16(),
        }
    }

    /// CPUID.(7,0):EDX bit 22 (AMX-BF16) and bit 24 (AMX-TILE), with the OS saving the tile
    /// state (XCR0 bits 17 and 18). Linux also wants a per-process permission request, which
    /// oneDNN makes itself.
    fn amx_bf16() -> bool {
        if !std::arch::is_x86_feature_detected!("xsave") {
            return false;
        }
        // SAFETY: cpuid is available on every x86_64 CPU; leaf 7 is read only when the
        // maximum leaf allows it.
        let max_leaf = __cpuid(0).eax;
        if max_leaf < 7 {
            return false;
        }
        let edx = __cpuid_count(7, 0).edx;
        let cpu_has = edx & (1 << 22) != 0 && edx & (1 << 24) != 0;
        if !cpu_has {
            return false;
        }
        // SAFETY: xgetbv is executable once the OS has enabled XSAVE (checked above, which
        // includes OSXSAVE).
        let xcr0 = unsafe { xcr0() };
        xcr0 & (0b11 << 17) == (0b11 << 17)
    }

    #[target_feature(enable = "xsave")]
    unsafe fn xcr0() -> u64 {
        // SAFETY: the caller checked that XSAVE is enabled.
        unsafe { _xgetbv(0) }
    }
}

#[cfg(not(target_arch = "x86_64"))]
mod x86 {
    pub(super) fn flags() -> super::Flags {
        super::Flags::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cpu(avx512_bf16: bool, amx_bf16: bool, cap: Option<&str>) -> Cpu {
        Cpu {
            model: "Test CPU".into(),
            avx2: true,
            avx512f: true,
            avx512_bf16,
            amx_bf16,
            onednn_cap: cap.map(str::to_string),
        }
    }

    #[test]
    fn auto_is_bf16_only_with_units_or_cuda() {
        let with = cpu(true, true, None);
        let avx = cpu(true, false, None);
        let without = cpu(false, false, None);
        let r = resolve_on(PrecisionSetting::Auto, false, &with);
        assert_eq!(r.precision, Precision::Bf16);
        assert!(r.reason.contains("AMX-BF16"), "{}", r.reason);
        let r = resolve_on(PrecisionSetting::Auto, false, &avx);
        assert_eq!(r.precision, Precision::Bf16);
        assert!(r.reason.contains("AVX512-BF16"), "{}", r.reason);
        let r = resolve_on(PrecisionSetting::Auto, false, &without);
        assert_eq!(r.precision, Precision::Fp32);
        assert!(r.reason.contains("neither AMX-BF16 nor AVX512-BF16"));
        assert!(r.warning.is_none());
        let r = resolve_on(PrecisionSetting::Auto, true, &without);
        assert_eq!(r.precision, Precision::Bf16);
    }

    #[test]
    fn explicit_settings_stay_and_bf16_without_units_warns() {
        let without = cpu(false, false, None);
        let r = resolve_on(PrecisionSetting::Bf16, false, &without);
        assert_eq!(r.precision, Precision::Bf16);
        let w = r.warning.expect("bf16 without units warns");
        assert!(
            w.contains("Test CPU has neither AMX-BF16 nor AVX512-BF16"),
            "{w}"
        );
        assert!(w.contains(EMULATED_BF16_COST), "{w}");
        let r = resolve_on(PrecisionSetting::Fp32, false, &cpu(true, true, None));
        assert_eq!(r.precision, Precision::Fp32);
        assert!(r.warning.is_none());
        assert!(
            resolve_on(PrecisionSetting::Bf16, false, &cpu(true, false, None))
                .warning
                .is_none()
        );
    }

    #[test]
    fn a_onednn_cap_below_bf16_counts_as_no_units() {
        let capped = cpu(true, true, Some("AVX512_CORE"));
        let r = resolve_on(PrecisionSetting::Auto, false, &capped);
        assert_eq!(r.precision, Precision::Fp32);
        assert!(r.reason.contains("capped at AVX512_CORE"), "{}", r.reason);
        // Caps at or above the bf16 ISA leave the units in use.
        for cap in ["AVX512_CORE_BF16", "AVX512_CORE_AMX", "DEFAULT"] {
            let r = resolve_on(PrecisionSetting::Auto, false, &cpu(true, true, Some(cap)));
            assert_eq!(r.precision, Precision::Bf16, "{cap}");
        }
    }

    #[test]
    fn the_description_names_cpu_flags_threads_and_libtorch() {
        let d = describe(3);
        assert!(d.starts_with("CPU "), "{d}");
        assert!(d.contains("3 libtorch threads"), "{d}");
        assert!(
            d.contains(&format!("libtorch {}", libtorch_version())),
            "{d}"
        );
    }
}
