//! The shape a maintainer can take over: no function in the library and binary sources
//! (`src/`, `crates/*/src/`) is longer than 120 lines, the pickle opcode interpreter (one
//! `match` arm per opcode) excepted. Integration tests (`tests/`) are scenarios told step by
//! step and are not held to it.

use std::path::{Path, PathBuf};

const MAX_LINES: usize = 120;
/// Functions allowed to be longer, with the reason.
const EXEMPT: &[(&str, &str)] = &[(
    "crates/nets/src/import/pickle.rs::run",
    "the pickle opcode loop: one match arm per opcode",
)];

fn sources(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            sources(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// `(name, first line, length in lines)` of every `fn` with a body in `text`: from its `fn`
/// line to the first later line holding only `}` at the same indentation.
fn functions(text: &str) -> Vec<(String, usize, usize)> {
    let lines: Vec<&str> = text.lines().collect();
    let mut out = Vec::new();
    for (i, line) in lines.iter().enumerate() {
        let t = line.trim_start();
        let indent = line.len() - t.len();
        let rest = t
            .trim_start_matches("pub(crate) ")
            .trim_start_matches("pub(super) ")
            .trim_start_matches("pub(self) ")
            .trim_start_matches("pub ")
            .trim_start_matches("async ")
            .trim_start_matches("const ")
            .trim_start_matches("unsafe ");
        let Some(sig) = rest.strip_prefix("fn ") else {
            continue;
        };
        let name: String = sig
            .chars()
            .take_while(|c| c.is_alphanumeric() || *c == '_')
            .collect();
        let close = format!("{}}}", " ".repeat(indent));
        // A declaration without a body (a trait method) ends with `;` before any `{`.
        let header_end = lines[i..]
            .iter()
            .position(|l| l.contains('{') || l.trim_end().ends_with(';'));
        if header_end.is_some_and(|k| !lines[i + k].contains('{')) {
            continue;
        }
        if let Some(len) = lines[i + 1..].iter().position(|l| *l == close) {
            out.push((name, i + 1, len + 2));
        }
    }
    out
}

#[test]
fn no_function_is_longer_than_120_lines() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files = Vec::new();
    sources(&root.join("src"), &mut files);
    for e in std::fs::read_dir(root.join("crates")).unwrap().flatten() {
        sources(&e.path().join("src"), &mut files);
    }
    files.sort();
    let mut long = Vec::new();
    for f in &files {
        let rel = f.strip_prefix(root).unwrap().display().to_string();
        let text = std::fs::read_to_string(f).unwrap();
        for (name, line, len) in functions(&text) {
            let key = format!("{rel}::{name}");
            if len > MAX_LINES && !EXEMPT.iter().any(|(k, _)| *k == key) {
                long.push(format!("{rel}:{line} {name}: {len} lines"));
            }
        }
    }
    assert!(
        long.is_empty(),
        "functions over {MAX_LINES} lines (split them):\n{}",
        long.join("\n")
    );
}

#[test]
fn the_scanner_measures_a_function_from_its_signature_to_its_closing_brace() {
    let text = "fn a() {\n    1;\n}\n\n    pub fn b(\n        x: u8,\n    ) -> u8 {\n        x\n    }\ntrait T {\n    fn c(&self);\n}\npub(super) fn d() {\n}\n";
    let f = functions(text);
    assert_eq!(
        f,
        vec![
            ("a".to_string(), 1, 3),
            ("b".to_string(), 5, 5),
            ("d".to_string(), 13, 2)
        ],
        "a trait method without a body is no function; pub(super) ones are"
    );
}
