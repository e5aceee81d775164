//! Link fixes the dependencies do not do themselves (docs/design.md):
//! - ale-sys builds ALE's C++ statically but never links libstdc++.
//! - torch-sys links libtorch dynamically without an RPATH; embed one so the binary runs
//!   without LD_LIBRARY_PATH (torch/lib and the CUDA runtime libs the lean wheel needs).
use std::path::PathBuf;

fn main() {
    println!("cargo:rustc-link-lib=dylib=stdc++");
    println!("cargo:rerun-if-env-changed=LIBTORCH");
    let Ok(libtorch) = std::env::var("LIBTORCH") else {
        return;
    };
    let torch = PathBuf::from(&libtorch);
    let torch = torch.canonicalize().unwrap_or(torch);
    // The libtorch version, for `bench` and run logs (a wheel's version.py, a libtorch
    // archive's build-version).
    for (file, key) in [("version.py", "__version__ = '"), ("build-version", "")] {
        let path = torch.join(file);
        println!("cargo:rerun-if-changed={}", path.display());
        let Ok(text) = std::fs::read_to_string(&path) else {
            continue;
        };
        let version = text
            .lines()
            .find_map(|l| l.strip_prefix(key))
            .map(|v| v.trim().trim_end_matches('\'').to_string());
        if let Some(v) = version.filter(|v| !v.is_empty()) {
            println!("cargo:rustc-env=SEQATTACK_LIBTORCH_VERSION={v}");
            break;
        }
    }
    let mut dirs = vec![torch.join("lib")];
    if let Some(site) = torch.parent() {
        // Switching between the lean and the full wheel adds or removes CUDA libraries here.
        println!("cargo:rerun-if-changed={}", site.join("nvidia").display());
        for sub in [
            "nvidia/cu13/lib",
            "nvidia/cuda_runtime/lib",
            "nvidia/cuda_cupti/lib",
        ] {
            let d = site.join(sub);
            if d.is_dir() {
                dirs.push(d);
            }
        }
    }
    // The full CUDA wheel brings cuBLAS & co.; the lean CPU route (docs/design.md) does not, and
    // then libtorch_cuda must stay out of the link (its dependencies are absent).
    let full_cuda = dirs.iter().any(|d| {
        std::fs::read_dir(d)
            .map(|rd| {
                rd.flatten()
                    .any(|e| e.file_name().to_string_lossy().starts_with("libcublas"))
            })
            .unwrap_or(false)
    });
    for d in &dirs {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{}", d.display());
    }
    // Keep libtorch_cuda in the link with the full wheel, so CUDA is usable from tch.
    if full_cuda && torch.join("lib/libtorch_cuda.so").exists() {
        println!("cargo:rustc-link-arg=-Wl,--no-as-needed,-ltorch_cuda,--as-needed");
    }
}
