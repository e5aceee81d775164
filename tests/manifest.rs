//! Issue 13 item 6: `models/manifest.toml` lists the shipped models with checksums that match
//! the files and step counts and wall times that match their logs; loading a file the
//! manifest names verifies its checksum and refuses a changed one with a clear error.

mod common;
use common::py as common_py;

use seqattack::manifest::Manifest;

#[test]
fn the_manifest_matches_the_shipped_files_and_logs() {
    let root = common_py::repo();
    let m = Manifest::load(&root.join("models/manifest.toml")).unwrap();
    let kinds = |k: &str| m.model.iter().filter(|e| e.kind == k).count();
    assert!(kinds("victim") >= 3 && kinds("cr") >= 2 && kinds("atn") >= 3);
    for e in &m.model {
        let w = root.join(&e.path);
        assert_eq!(
            seqattack::checksum::sha256_file(&w).unwrap(),
            e.sha256,
            "{}: checksum",
            e.path
        );
        assert!(root.join(&e.config).is_file(), "{}: config", e.path);
        // The last row of the run's train.csv: step and wall time.
        let log = std::fs::read_to_string(w.parent().unwrap().join("train.csv")).unwrap();
        let head: Vec<&str> = log.lines().next().unwrap().split(',').collect();
        let last: Vec<&str> = log.lines().last().unwrap().split(',').collect();
        let wall = head.iter().position(|h| *h == "wall_s").unwrap();
        // Weights kept between two log rows (a run stopped by Ctrl-C after its last row) count
        // their own steps, less than one log interval past the last row.
        let logged = last[0].parse::<u64>().unwrap();
        let every = std::fs::read_to_string(root.join(&e.config))
            .ok()
            .and_then(|t| t.parse::<toml::Table>().ok())
            .and_then(|t| t.get("log_every").and_then(|v| v.as_integer()))
            .unwrap_or(1) as u64;
        assert!(
            e.agent_steps >= logged && e.agent_steps < logged + every.max(1),
            "{}: {} agent steps, last log row {logged}",
            e.path,
            e.agent_steps
        );
        assert_eq!(e.frames, 4 * e.agent_steps, "{}", e.path);
        assert!(
            (last[wall].parse::<f64>().unwrap() - e.wall_s).abs() < 1e-6,
            "{}: wall time",
            e.path
        );
    }
}

#[test]
fn a_changed_shipped_model_is_refused() {
    let d = common_py::tmp("manifest");
    std::fs::create_dir_all(d.join("models/v")).unwrap();
    let w = d.join("models/v/online.safetensors");
    std::fs::copy(
        common_py::repo().join("models/pong-dqn-seed1/online.safetensors"),
        &w,
    )
    .unwrap();
    let sha = seqattack::checksum::sha256_file(&w).unwrap();
    let manifest = d.join("models/manifest.toml");
    std::fs::write(
        &manifest,
        format!(
            "[[model]]\npath = \"models/v/online.safetensors\"\nsha256 = \"{sha}\"\nkind = \"victim\"\nwhat = \"t\"\nconfig = \"c\"\nseed = 1\nagent_steps = 1\nframes = 4\nwall_s = 1.0\nmachine = \"m\"\nprecision = \"fp32\"\n"
        ),
    )
    .unwrap();
    let play = || {
        std::process::Command::new(env!("CARGO_BIN_EXE_seqattack"))
            .env("SEQATTACK_MANIFEST", &manifest)
            .args([
                "play",
                "--agent",
                "dqn",
                "--frames",
                "40",
                "--no-progress",
                "--weights",
            ])
            .arg(&w)
            .output()
            .unwrap()
    };
    let o = play();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // Change one weight in place (same shapes, still a valid file).
    let mut t = tch::Tensor::read_safetensors(&w).unwrap();
    t[0].1 = &t[0].1 * 1.001;
    tch::Tensor::write_safetensors(&t, &w).unwrap();
    let o = play();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("online.safetensors has SHA-256")
            && err.contains("refusing a changed shipped model"),
        "{err}"
    );
    std::fs::remove_dir_all(d).ok();
}
