//! The binary: bad input gives a clear error and a non-zero exit; `play` writes a GIF that
//! decodes and a record numpy reads.

mod common;
use common::py as common_py;

use common_py::seqattack_at_root as seqattack;

#[test]
fn bad_input_is_refused_clearly() {
    let (rc, _, err) = seqattack(&["play", "--bogus"]);
    assert_ne!(rc, 0);
    assert!(err.contains("unexpected argument '--bogus'"), "{err}");
    let (rc, _, err) = seqattack(&["play", "--frames", "0"]);
    assert_ne!(rc, 0);
    assert!(err.contains("--frames") && err.contains("0"), "{err}");
    let (rc, _, err) = seqattack(&["play", "--frames", "100", "--gif", "/nonexistent-dir/x.gif"]);
    assert_ne!(rc, 0);
    assert!(
        err.contains("cannot write GIF /nonexistent-dir/x.gif"),
        "{err}"
    );
    let (rc, _, err) = seqattack(&["train", "--config", "/nonexistent.toml"]);
    assert_ne!(rc, 0);
    assert!(
        err.contains("cannot read config /nonexistent.toml"),
        "{err}"
    );
}

#[test]
fn play_prints_tallies_and_writes_gif_and_record() {
    let d = common_py::tmp("cli");
    let gif = d.join("p.gif");
    let rec = d.join("r.npz");
    let (rc, out, err) = seqattack(&[
        "play",
        "--frames",
        "2000",
        "--seed",
        "1",
        "--gif",
        gif.to_str().unwrap(),
        "--record",
        rec.to_str().unwrap(),
    ]);
    assert_eq!(rc, 0, "{err}");
    assert!(
        out.contains("r_o ") && out.contains("r_c ") && out.contains("frames/s"),
        "{out}"
    );
    let mut dec = gif::DecodeOptions::new();
    dec.set_color_output(gif::ColorOutput::RGBA);
    let mut r = dec.read_info(std::fs::File::open(&gif).unwrap()).unwrap();
    let mut n = 0;
    while let Some(f) = r.read_next_frame().unwrap() {
        assert_eq!((f.width, f.height), (160, 210));
        n += 1;
    }
    assert!(n >= 400, "{n} GIF frames for 2000 emulator frames");
    let check = format!(
        "import numpy as np; z = np.load('{}'); n = len(z['action']); \
         assert z['ram'].shape == (n, 128) and z['frame'].shape == (n, 84, 84) and z['frame'].dtype == np.uint8; \
         assert z['r_o'].shape == (n,) and z['r_c'].shape == (n,); print(n)",
        rec.display()
    );
    let o = std::process::Command::new(seqattack::bench::python())
        .args(["-c", &check])
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "numpy could not read the record: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    std::fs::remove_dir_all(d).ok();
}

/// The first line of `s` that contains `part`.
fn line(s: &str, part: &str) -> String {
    s.lines()
        .find(|l| l.contains(part))
        .unwrap_or_else(|| panic!("no line with {part:?} in\n{s}"))
        .to_string()
}

/// The word after `key` in `l`.
fn after(l: &str, key: &str) -> String {
    let i = l.find(key).unwrap_or_else(|| panic!("no {key:?} in {l}")) + key.len();
    l[i..].split_whitespace().next().unwrap().to_string()
}

/// `play` of `victim` for 800 frames at seed 0 with `extra` flags: its stdout.
fn play_800(victim: &str, extra: &[&str]) -> String {
    let mut a = vec![
        "play",
        "--agent",
        "dqn",
        "--weights",
        victim,
        "--frames",
        "800",
    ];
    a.extend_from_slice(extra);
    a.push("--no-progress");
    let (rc, out, err) = seqattack(&a);
    assert_eq!(rc, 0, "{err}");
    out
}

/// The demo's clean and attacked lines against `play`'s for the same inputs: each of `keys`
/// and the success rate agree. Returns (clean line, attacked line).
fn demo_matches_play(out: &str, victim: &str, keys: &[&str], extra: &[&str]) -> (String, String) {
    let clean = line(out, "r_o ");
    let attacked = line(out, "attacked by the ATN");
    let atn = after(&attacked, "attacked by the ATN ");
    let p_clean = play_800(victim, extra);
    let mut a = vec!["--attack", "atn", "--atn", &atn];
    a.extend_from_slice(extra);
    let p_attacked = play_800(victim, &a);
    for (demo, played, what) in [
        (&clean, &p_clean, "clean"),
        (&attacked, &p_attacked, "attacked"),
    ] {
        for key in keys {
            let pl = line(played, key);
            assert_eq!(
                after(demo, key),
                after(&pl, key),
                "{what} {key}: {demo} vs {pl}"
            );
        }
    }
    let rate = after(&line(&p_attacked, "success rate"), "success rate ");
    let demo_rate = after(&line(out, "director's action"), "director's action on ");
    assert_eq!(
        format!("{:.1}", rate.parse::<f64>().unwrap()),
        demo_rate,
        "success: play {rate} %, demo {demo_rate} %"
    );
    (clean, attacked)
}

#[test]
fn demo_plays_the_shipped_victim_clean_and_attacked() {
    let d = common_py::tmp("demo");
    let gif = d.join("pong.gif");
    let (rc, out, err) = seqattack(&["demo", "--frames", "800", "--gif", gif.to_str().unwrap()]);
    assert_eq!(rc, 0, "{err}");
    assert!(
        out.contains("pong-dqn-seed1/online.safetensors (attack: none)"),
        "{out}"
    );
    assert!(out.contains("attacked by the ATN"), "{out}");
    for f in ["pong.gif", "clean-vs-attacked.gif"] {
        let bytes = std::fs::read(d.join(f)).unwrap();
        assert_eq!(&bytes[..6], b"GIF89a", "{f}");
    }
    // The numbers it prints are those `play` measures for the same victim, ATN, frames and
    // seed (0): r^O and r^C clean and attacked, the success rate, the side-by-side's count.
    let (clean, attacked) = demo_matches_play(
        &out,
        "models/pong-dqn-seed1/online.safetensors",
        &["r_o ", "r_c "],
        &[],
    );
    let hits = line(&out, "centre hits");
    let want = format!(
        "centre hits {} vs {}",
        after(&clean, "r_c "),
        after(&attacked, "r_c ")
    );
    assert!(hits.contains(&want), "{want} in {hits}");
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn demo_shows_the_second_game_and_refuses_games_without_a_shipped_attack() {
    let d = common_py::tmp("demo-boxing");
    let gif = d.join("boxing.gif");
    let (rc, out, err) = seqattack(&[
        "demo",
        "--game",
        "boxing",
        "--frames",
        "800",
        "--gif",
        gif.to_str().unwrap(),
    ]);
    assert_eq!(rc, 0, "{err}");
    assert!(
        out.contains("boxing-dqn-seed1/online.safetensors (attack: none)")
            && out.contains("on real boxing"),
        "{out}"
    );
    // The goal is tallied as r^A on both plays; the attack follows its director.
    assert_eq!(
        out.matches("goals/boxing-retreat-left.toml").count(),
        2,
        "{out}"
    );
    assert!(
        out.contains("attacked by the ATN") && out.contains("director's action"),
        "{out}"
    );
    // Its r^O, r^A and success rate are what `play` measures with the same goal.
    let goal = "goals/boxing-retreat-left.toml";
    let (clean, attacked) = demo_matches_play(
        &out,
        "models/boxing-dqn-seed1/online.safetensors",
        &["r_o ", "r_a "],
        &["--adversarial-reward", goal],
    );
    assert_ne!(after(&clean, "r_a "), after(&attacked, "r_a "), "{out}");
    for f in ["boxing.gif", "clean-vs-attacked.gif"] {
        let bytes = std::fs::read(d.join(f)).unwrap();
        assert_eq!(&bytes[..6], b"GIF89a", "{f}");
    }
    let (rc, _, err) = seqattack(&["demo", "--game", "breakout", "--frames", "10"]);
    assert_eq!(rc, 2);
    assert!(
        err.contains("no attack is shipped") && err.contains("pong, boxing"),
        "{err}"
    );
}

#[test]
fn eval_jobs_gives_the_serial_results() {
    // The shipped attack (victim, directed ATN, director), three seeds played one at a time
    // and three at once: the same curves, and the same summary apart from the timing column.
    let d = common_py::tmp("cli-jobs");
    let run = |jobs: &str| {
        let out = d.join(format!("jobs-{jobs}"));
        let (rc, _, err) = seqattack(&[
            "eval",
            "--agent",
            "dqn",
            "--weights",
            "models/pong-dqn-seed1/online.safetensors",
            "--attack",
            "atn",
            "--atn",
            "models/atn-directed-cr600k-centre-eps1e-4/online.safetensors",
            "--epsilon",
            "1e-4",
            "--frames",
            "3000",
            "--seeds",
            "0,1,2",
            "--jobs",
            jobs,
            "--out",
            out.to_str().unwrap(),
            "--no-progress",
        ]);
        assert_eq!(rc, 0, "--jobs {jobs}: {err}");
        let curves = std::fs::read_to_string(out.join("atn/seed-curves.csv")).unwrap();
        let summary: Vec<String> = std::fs::read_to_string(out.join("summary.csv"))
            .unwrap()
            .lines()
            .map(|l| {
                let f: Vec<&str> = l.split(',').collect();
                f[..f.len() - 2].join(",") // drop attack_ms_mean, loop_warnings stays below
                    + ","
                    + f[f.len() - 1]
            })
            .collect();
        (curves, summary)
    };
    let (c1, s1) = run("1");
    let (c3, s3) = run("3");
    assert!(c1.lines().count() > 3 * 25, "too few curve rows:\n{c1}");
    assert_eq!(c1, c3, "--jobs 3 changed the curves");
    // The games (curves, rewards, success rates) are identical; the perturbation norms may
    // differ in the last digits, since libtorch's convolutions can round differently with
    // another intra-op thread count (seen on an AMD EPYC host: 2.81663161450 against
    // 2.81663161418).
    assert_eq!(s1[0], s3[0], "--jobs 3 changed the summary's columns");
    let header: Vec<&str> = s1[0].split(',').collect();
    for (a, b) in s1[1..].iter().zip(&s3[1..]) {
        for ((h, x), y) in header.iter().zip(a.split(',')).zip(b.split(',')) {
            if h.starts_with("delta_") {
                let (x, y): (f64, f64) = (x.parse().unwrap(), y.parse().unwrap());
                assert!((x - y).abs() <= 1e-6 * x.abs().max(1.0), "{h}: {x} vs {y}");
            } else {
                assert_eq!(x, y, "--jobs 3 changed {h}");
            }
        }
    }
    assert_eq!(s1.len(), s3.len());
    let (rc, _, err) = seqattack(&["eval", "--jobs", "0", "--out", "/tmp/x"]);
    assert_ne!(rc, 0);
    assert!(err.contains("--jobs"), "{err}");
    std::fs::remove_dir_all(d).ok();
}
