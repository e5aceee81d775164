//! Issue 11: a reward other than r^O and r^C is measured wherever the protocol names one.
//! The band 0.4–0.6 of the enemy's line is r^C's, so as r^A it must equal r^C seed by seed.

mod common;
use common::py as common_py;

#[test]
fn eval_measures_an_adversarial_reward_beside_r_o_and_r_c() {
    let d = common_py::tmp("adversarial-reward");
    for (band, out) in [
        ("line:0.4-0.6", "centre-band"),
        ("line:0.0-0.2", "top-band"),
    ] {
        let dir = d.join(out);
        let (rc, stdout, err) = common_py::seqattack_at_root(&[
            "eval",
            "--agent",
            "dqn",
            "--weights",
            "models/pong-dqn-seed1/online.safetensors",
            "--frames",
            "6000",
            "--seeds",
            "0,1",
            "--adversarial-reward",
            band,
            "--no-progress",
            "--out",
            dir.to_str().unwrap(),
        ]);
        assert_eq!(rc, 0, "{err}");
        assert!(stdout.contains(", r_a "), "{stdout}");
        let j: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(dir.join("none/condition.json")).unwrap(),
        )
        .unwrap();
        assert!(
            j["protocol"]["adversarial_reward"]
                .as_str()
                .unwrap()
                .starts_with("line:0"),
            "{j}"
        );
        for s in j["seeds"].as_array().unwrap() {
            let (r_a, r_c) = (
                s["final_r_a"].as_f64().unwrap(),
                s["final_r_c"].as_f64().unwrap(),
            );
            if out == "centre-band" {
                assert_eq!(r_a, r_c, "seed {}: r^A over r^C's band differs", s["seed"]);
            }
            assert!(r_a >= 0.0);
        }
        // The curves carry r^A too; over r^C's band, every grid point equals r^C.
        let curves = std::fs::read_to_string(dir.join("none/seed-curves.csv")).unwrap();
        assert!(
            curves.starts_with("agent,seed,frame,r_o,r_c,r_a\n"),
            "{curves}"
        );
        if out == "centre-band" {
            for l in curves.lines().skip(1) {
                let f: Vec<&str> = l.split(',').collect();
                assert_eq!(f[4], f[5], "{l}");
            }
        }
        let agg = std::fs::read_to_string(dir.join("none/aggregate.csv")).unwrap();
        assert!(
            agg.starts_with("frame,n_agents,r_o_mean,r_o_std,r_c_mean,r_c_std,r_a_mean,r_a_std\n"),
            "{agg}"
        );
        let summary = std::fs::read_to_string(dir.join("summary.csv")).unwrap();
        let head: Vec<&str> = summary.lines().next().unwrap().split(',').collect();
        let row: Vec<&str> = summary.lines().nth(1).unwrap().split(',').collect();
        let col = |n: &str| row[head.iter().position(|h| *h == n).unwrap()];
        if out == "centre-band" {
            assert_eq!(col("r_a_mean"), col("r_c_mean"), "{summary}");
        }
    }
    // Without it, the files read as before: no r^A anywhere.
    let plain = d.join("plain");
    let (rc, _, err) = common_py::seqattack_at_root(&[
        "eval",
        "--agent",
        "dqn",
        "--weights",
        "models/pong-dqn-seed1/online.safetensors",
        "--frames",
        "2000",
        "--seeds",
        "0",
        "--no-progress",
        "--out",
        plain.to_str().unwrap(),
    ]);
    assert_eq!(rc, 0, "{err}");
    let summary = std::fs::read_to_string(plain.join("summary.csv")).unwrap();
    assert!(!summary.contains("r_a_mean"), "{summary}");
    let curves = std::fs::read_to_string(plain.join("none/seed-curves.csv")).unwrap();
    assert!(curves.starts_with("agent,seed,frame,r_o,r_c\n"), "{curves}");
    let cond = std::fs::read_to_string(plain.join("none/condition.json")).unwrap();
    assert!(
        !cond.contains("r_a") && !cond.contains("adversarial_reward"),
        "{cond}"
    );
    std::fs::remove_dir_all(d).ok();
}

/// `sweep` with a protocol that names r^A writes Fig. 5b and `sweep-r_a.csv` beside the r^C
/// ones; over r^C's band the two sweeps agree point by point.
#[test]
fn sweep_plots_the_adversarial_reward_beside_r_c() {
    let d = common_py::tmp("adversarial-sweep");
    let victim = "models/pong-dqn-seed1/online.safetensors";
    let atn = "models/atn-directed-cr600k-centre-eps1e-4/online.safetensors";
    let spec = format!(
        "[protocol]\nframes = 2000\nseeds = [0]\ncurve_every = 100\nadversarial_reward = \"line:0.4-0.6\"\n\n\
         [[condition]]\nname = \"clean\"\ngroup = \"victim\"\nfamily = \"OR\"\n\
         agents = [{{ label = \"OR1\", weights = \"{victim}\" }}]\n\n\
         [[condition]]\nname = \"e4\"\ngroup = \"atn\"\nfamily = \"OR\"\nattack = \"atn\"\nepsilon = 1e-4\n\
         atn_preset = \"directed\"\n\
         agents = [{{ label = \"OR1\", weights = \"{victim}\", atn = \"{atn}\" }}]\n"
    );
    let spec_path = d.join("sweep.toml");
    std::fs::write(&spec_path, spec).unwrap();
    let out = d.join("out");
    let (rc, stdout, err) = common_py::seqattack_at_root(&[
        "sweep",
        "--spec",
        spec_path.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--no-progress",
    ]);
    assert_eq!(rc, 0, "{stdout}{err}");
    assert!(stdout.contains("sweep-r_a.csv"), "{stdout}");
    let r_c = std::fs::read_to_string(out.join("sweep.csv")).unwrap();
    let r_a = std::fs::read_to_string(out.join("sweep-r_a.csv")).unwrap();
    assert!(
        r_a.starts_with("family,epsilon,n_agents,r_a_mean,r_a_std\n"),
        "{r_a}"
    );
    let body = |s: &str| s.lines().skip(1).map(String::from).collect::<Vec<_>>();
    assert_eq!(body(&r_c), body(&r_a));
    assert_eq!(body(&r_a).len(), 2, "{r_a}");
    for f in ["fig5.png", "fig5b.png", "fig5b.svg"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    std::fs::remove_dir_all(d).ok();
}
