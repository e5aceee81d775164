//! Experiment (docs/small-budgets.md §12, "A random search around the pick"): a copy of a
//! network's weights with Gaussian noise added, each tensor's noise scaled to ALPHA times that
//! tensor's own standard deviation (one-element tensors: times its absolute value). The
//! candidates of a (1 + λ) random search, the simplest evolution strategy (Salimans et al. 2017,
//! "Evolution strategies as a scalable alternative to reinforcement learning"), each scored by
//! its exact expectation (`seqattack starts`). The noise is drawn from libtorch's generator
//! seeded with SEED, so a candidate is reproduced by its three arguments; OUT records them and
//! IN's SHA-256 in its safetensors metadata.
//!
//! ```text
//! cargo run --release -p seqattack-eval --example weight_noise -- IN OUT ALPHA SEED
//! ```
use anyhow::{Context, Result, bail};
use std::collections::BTreeMap;
use std::path::Path;
use tch::{Kind, Tensor};

const USAGE: &str = "usage: IN OUT ALPHA SEED";

fn main() -> Result<()> {
    let a: Vec<String> = std::env::args().collect();
    if a.len() != 5 {
        bail!("expected 4 arguments, got {} ({USAGE})", a.len() - 1);
    }
    let (input, out) = (Path::new(&a[1]), Path::new(&a[2]));
    let alpha: f64 = a[3]
        .parse()
        .with_context(|| format!("ALPHA '{}' ({USAGE})", a[3]))?;
    if !(alpha.is_finite() && alpha >= 0.0) {
        bail!("ALPHA must be a finite number >= 0, got {alpha}");
    }
    let seed: i64 = a[4]
        .parse()
        .with_context(|| format!("SEED '{}' ({USAGE})", a[4]))?;
    seqattack_nets::weights::check_file(input)?;
    let mut tensors =
        Tensor::read_safetensors(input).with_context(|| format!("reading {}", input.display()))?;
    tensors.sort_by(|x, y| x.0.cmp(&y.0));
    tch::manual_seed(seed);
    let noisy: Vec<(String, Tensor)> = tensors
        .into_iter()
        .map(|(name, t)| {
            let t = t.to_kind(Kind::Float);
            let scale = if t.numel() > 1 {
                t.std(true).double_value(&[])
            } else {
                t.abs().sum(Kind::Float).double_value(&[])
            };
            let n = t.randn_like() * (alpha * scale);
            (name, t + n)
        })
        .collect();
    let sha = seqattack_core::checksum::sha256_file(input)
        .with_context(|| format!("hashing {}", input.display()))?;
    let meta = BTreeMap::from([
        ("perturbed_from".to_string(), a[1].clone()),
        ("perturbed_from_sha256".to_string(), sha),
        ("noise_alpha".to_string(), a[3].clone()),
        ("noise_seed".to_string(), a[4].clone()),
    ]);
    seqattack_nets::weights::save_with_metadata(&noisy, &meta, out)?;
    println!(
        "{}: {} + noise (alpha {alpha}, seed {seed})",
        out.display(),
        input.display()
    );
    Ok(())
}
