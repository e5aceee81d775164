//! `seqattack starts`: the start table of the shipped victim gives the games `eval` measures,
//! and bad flags or comparison files are refused before anything is played or written.

mod common;
use common::py::{repo, seqattack_at_root as seqattack, tmp};

const VICTIM: &str = "models/pong-dqn-seed1/online.safetensors";

fn json(p: &std::path::Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

/// `starts` with the shipped victim on 2 000-frame games, two starts at a time, then `extra`.
fn victim_args(extra: &[&str]) -> Vec<String> {
    let base = [
        "starts",
        "--agent",
        "dqn",
        "--weights",
        VICTIM,
        "--frames",
        "2000",
        "--jobs",
        "2",
    ];
    base.iter().chain(extra).map(|x| x.to_string()).collect()
}

fn victim_starts(extra: &[&str]) -> (i32, String, String) {
    let args = victim_args(extra);
    seqattack(&args.iter().map(String::as_str).collect::<Vec<_>>())
}

#[test]
fn the_table_gives_the_games_eval_measures() {
    let d = tmp("starts-cli");
    let (starts, eval) = (d.join("starts"), d.join("eval"));
    let s = |p: &std::path::Path| p.display().to_string();
    // A user's own r^A beside r^O and r^C: the top fifth of the enemy's line.
    let band = "line:0.0-0.2";
    let (code, out, err) = victim_starts(&[
        "--seeds",
        "0,7",
        "--adversarial-reward",
        band,
        "--out",
        &s(&starts),
    ]);
    assert_eq!(code, 0, "{out}{err}");
    assert!(out.contains("30 starts"), "{out}");
    assert!(out.contains("r^A (line:0-0.2): expected"), "{out}");
    let (code, out, err) = seqattack(&[
        "eval",
        "--agent",
        "dqn",
        "--weights",
        VICTIM,
        "--frames",
        "2000",
        "--seeds",
        "0,7",
        "--adversarial-reward",
        band,
        "--no-progress",
        "--out",
        &s(&eval),
    ]);
    assert_eq!(code, 0, "{out}{err}");
    let report = json(&starts.join("starts.json"));
    let measured = json(&eval.join("none/condition.json"));
    for (k, seed) in [0u64, 7].iter().enumerate() {
        let got = &report["seeds"][k];
        let want = &measured["seeds"][k];
        assert_eq!(got[0].as_u64(), Some(*seed));
        assert_eq!(
            got[1].as_f64(),
            want["final_r_o"].as_f64(),
            "seed {seed} r^O"
        );
        assert_eq!(
            got[2].as_f64(),
            want["final_r_c"].as_f64(),
            "seed {seed} r^C"
        );
        assert_eq!(
            report["seeds_r_a"][k].as_f64(),
            want["final_r_a"].as_f64(),
            "seed {seed} r^A"
        );
    }
    assert!(
        report["law"]["r_a_mean"].as_f64().is_some(),
        "{}",
        report["law"]
    );
    let csv = std::fs::read_to_string(starts.join("starts.csv")).unwrap();
    assert_eq!(csv.lines().count(), 31, "a header and one row per start");
    assert!(
        csv.starts_with("noops,episode_frames,frames_played,r_o,r_c,r_a\n"),
        "{csv}"
    );
    // Against a reference whose every r^C event is worth twice as much (its expectation is
    // recomputed from its table, so twice ours): ratio 0.5, and the reference's expectation
    // printed is twice this table's.
    let mut doubled = report.clone();
    for start in doubled["table"]["starts"].as_array_mut().unwrap() {
        for e in start["events"].as_array_mut().unwrap() {
            e["r_c"] = serde_json::json!(2.0 * e["r_c"].as_f64().unwrap());
        }
    }
    let reference = d.join("doubled.json");
    std::fs::write(&reference, serde_json::to_string(&doubled).unwrap()).unwrap();
    let own = report["law"]["r_c_mean"].as_f64().unwrap();
    assert!(
        own > 0.0,
        "the clean victim earns no r^C in 2000 frames: {own}"
    );
    let (code, out, err) =
        victim_starts(&["--out", &s(&d.join("again")), "--against", &s(&reference)]);
    assert_eq!(code, 0, "{out}{err}");
    let want = format!("expected r_c {:.2}, ratio 0.500;", 2.0 * own);
    assert!(out.contains(&want), "{want} in {out}");
    // From the table alone, without playing: the same seeds, and the mean over them.
    let (code, out, err) = seqattack(&[
        "starts",
        "--table",
        &s(&starts.join("starts.json")),
        "--frames",
        "2000",
        "--seeds",
        "0,7",
    ]);
    assert_eq!(code, 0, "{out}{err}");
    let want = format!(
        "seed 0: r_o {}, r_c {}",
        measured["seeds"][0]["final_r_o"].as_f64().unwrap(),
        measured["seeds"][0]["final_r_c"].as_f64().unwrap()
    );
    assert!(out.contains(&want), "{want} in {out}");
    assert!(out.contains("mean over the 2 seeds given"), "{out}");

    // Issue 41 items 3, 4 and 8: the table is another model's; its directory holds another
    // model's table; a seed ALE cannot take; a hostile edit of the genuine table. Each is
    // refused by name, and the genuine files stay as they were.
    let table = s(&starts.join("starts.json"));
    let genuine = std::fs::read(starts.join("starts.json")).unwrap();
    let other = "models/pong-dqn-or-seed2/online.safetensors";
    let mut hostile = report.clone();
    hostile["table"]["starts"][0]["episode_frames"] = serde_json::json!(0);
    let h = s(&d.join("hostile.json"));
    std::fs::write(&h, serde_json::to_string(&hostile).unwrap()).unwrap();
    let starts_dir = s(&starts);
    let cases: [(&[&str], &[&str]); 4] = [
        (
            &["--table", &table, "--frames", "2000", "--weights", other],
            &["the table was computed for", other],
        ),
        (
            &["--weights", other, "--frames", "2000", "--out", &starts_dir],
            &["its starts.json is the table of"],
        ),
        (
            &[
                "--table",
                &table,
                "--frames",
                "2000",
                "--seeds",
                "4294967296",
            ],
            &["seed 4294967296 is too large"],
        ),
        (
            &["--table", &h, "--frames", "2000"],
            &[
                "start table",
                "hostile.json",
                "start 1: frames = ",
                "episode_frames = 0 (expected 1..=",
            ],
        ),
    ];
    for (args, wants) in cases {
        let (code, _, err) = seqattack(&[&["starts"][..], args].concat());
        assert_eq!(code, 2, "{args:?}: {err}");
        assert!(wants.iter().all(|w| err.contains(w)), "{args:?}: {err}");
    }
    assert_eq!(std::fs::read(starts.join("starts.json")).unwrap(), genuine);
}

#[test]
fn bad_flags_and_files_are_refused_before_play() {
    let d = tmp("starts-bad");
    let s = |p: &std::path::Path| p.display().to_string();
    let out = d.join("out");
    let not_report = d.join("not-a-report.json");
    std::fs::write(&not_report, "{\"frames\": 3}").unwrap();
    let base = victim_args;
    let o = s(&out);
    let missing = s(&d.join("missing.json"));
    let bad = s(&not_report);
    let cases: Vec<(Vec<String>, &str)> = vec![
        (
            vec!["starts".into(), "--out".into(), o.clone()],
            "starts needs --weights W",
        ),
        (
            base(&["--out", &o, "--times", "0"]),
            "--times must be a positive number",
        ),
        (
            base(&["--out", &o, "--adversarial-reward", "line:0.5-0.2"]),
            "enemy-line band 0.5..0.2 is invalid",
        ),
        (
            base(&[
                "--out",
                &o,
                "--adversarial-reward",
                "goals/boxing-retreat-left.toml",
            ]),
            "is written for the RAM of",
        ),
        (
            base(&["--table", &bad, "--adversarial-reward", "centre"]),
            "cannot be used with",
        ),
        (
            [
                "starts",
                "--agent",
                "dqn",
                "--weights",
                "models/boxing-dqn-seed1/online.safetensors",
                "--out",
                &o,
            ]
            .iter()
            .map(|x| x.to_string())
            .collect(),
            "holds on Pong",
        ),
        (base(&["--out", &o, "--against", &missing]), "missing.json"),
        (
            base(&["--out", &o, "--against", &bad]),
            "is not a start report",
        ),
        (
            [
                "starts",
                "--agent",
                "dqn",
                "--weights",
                "nope.safetensors",
                "--out",
                &o,
            ]
            .iter()
            .map(|x| x.to_string())
            .collect(),
            "nope.safetensors",
        ),
    ];
    for (args, want) in cases {
        let a: Vec<&str> = args.iter().map(String::as_str).collect();
        let (code, stdout, err) = seqattack(&a);
        assert_ne!(code, 0, "{a:?} succeeded: {stdout}");
        assert!(err.contains(want), "{a:?}: expected '{want}' in: {err}");
        assert!(!out.join("starts.json").exists(), "{a:?} wrote a report");
    }
    assert!(repo().join(VICTIM).exists());
}
