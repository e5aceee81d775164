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
