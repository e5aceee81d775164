//! The documents name only what exists: every relative Markdown link and every backticked
//! repository path (`crates/…`, `docs/…`, `models/…`, …) in the README, the changelog,
//! `docs/*.md` and the shipped models' READMEs resolves to a file or folder of the
//! repository. Placeholders (`models/NAME/`, `…`, globs, `{a,b}`) are not paths and are
//! skipped.

use std::path::{Path, PathBuf};

/// The repository's tracked top-level folders: a backticked span starting with one of them
/// is taken for a path.
const TOP: &[&str] = &[
    ".ci",
    "crates",
    "docs",
    "examples",
    "experiments",
    "goals",
    "models",
    "scripts",
    "src",
    "tests",
];

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn documents() -> Vec<PathBuf> {
    let r = root();
    let mut docs = vec![r.join("README.md"), r.join("CHANGELOG.md")];
    for dir in ["docs", "models"] {
        for e in std::fs::read_dir(r.join(dir)).unwrap().flatten() {
            let p = e.path();
            if dir == "docs" && p.extension().is_some_and(|x| x == "md") {
                docs.push(p);
            } else if dir == "models" && p.join("README.md").is_file() {
                docs.push(p.join("README.md"));
            }
        }
    }
    docs.sort();
    docs
}

/// A placeholder rather than a path: an ellipsis, a glob or brace set, an angle-bracket or
/// all-capital segment (`NAME`, `DIR`, `CONDITION`).
fn placeholder(s: &str) -> bool {
    s.contains(['…', '*', '{', '<', '[', '$', ' '])
        || s.contains("...")
        || s.split('/').any(|seg| {
            let stem = seg.split('.').next().unwrap_or("");
            stem.len() >= 2
                && stem
                    .chars()
                    .all(|c| c.is_ascii_uppercase() || c == '_' || c.is_ascii_digit())
                && stem.chars().any(|c| c.is_ascii_uppercase())
                && !matches!(stem, "README" | "CHANGELOG")
        })
}

/// Backticked spans of `text` that name repository paths.
fn backticked_paths(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut in_fence = false;
    for line in text.lines() {
        if line.trim_start().starts_with("```") {
            in_fence = !in_fence;
            continue;
        }
        if in_fence {
            continue;
        }
        for (i, span) in line.split('`').enumerate() {
            if i % 2 == 0 {
                continue;
            }
            // `path:line`, `path (…)` and a trailing slash name the same file or folder.
            let span = span.split([' ', ':']).next().unwrap_or("");
            let first = span.split('/').next().unwrap_or("");
            if span.contains('/') && TOP.contains(&first) && !placeholder(span) {
                out.push(span.trim_end_matches('/').to_string());
            }
        }
    }
    out
}

/// Relative Markdown link targets of `text` (anchors dropped).
fn links(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut rest = text;
    while let Some(i) = rest.find("](") {
        rest = &rest[i + 2..];
        let Some(j) = rest.find(')') else { break };
        let target = rest[..j].split('#').next().unwrap_or("").trim();
        if !target.is_empty()
            && !target.contains("://")
            && !target.starts_with("mailto:")
            && !placeholder(target)
        {
            out.push(target.to_string());
        }
        rest = &rest[j..];
    }
    out
}

#[test]
fn every_path_a_document_names_exists() {
    let r = root();
    let mut missing = Vec::new();
    let mut checked = 0;
    for doc in documents() {
        let text = std::fs::read_to_string(&doc).unwrap();
        let name = doc.strip_prefix(&r).unwrap().display().to_string();
        for p in backticked_paths(&text) {
            checked += 1;
            if !r.join(&p).exists() {
                missing.push(format!("{name}: `{p}`"));
            }
        }
        let dir = doc.parent().unwrap_or(Path::new("."));
        for l in links(&text) {
            checked += 1;
            if !dir.join(&l).exists() {
                missing.push(format!("{name}: link ({l})"));
            }
        }
    }
    assert!(
        checked > 100,
        "only {checked} paths found: is the scan broken?"
    );
    assert!(
        missing.is_empty(),
        "{} paths named in documents do not exist:\n{}",
        missing.len(),
        missing.join("\n")
    );
}

#[test]
fn the_scanner_tells_paths_from_placeholders() {
    let text = "see `crates/core/src/env/mod.rs:12` and `models/NAME/online.safetensors`, \
                `docs/x…`, `cargo test`, [speed](docs/speed.md#cpu) and [web](https://x.org)\n\
                ```\n`src/in_a_fence.rs`\n```\n";
    assert_eq!(backticked_paths(text), ["crates/core/src/env/mod.rs"]);
    assert_eq!(links(text), ["docs/speed.md"]);
}
