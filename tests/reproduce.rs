//! `seqattack reproduce --config experiments/quick.toml` end to end on real Pong: every
//! artefact is produced, the figures decode at their sizes, the report references them; a
//! second run does no work; deleting one stage's output redoes only that stage; bad configs
//! fail up front, before any training.

mod common;
use common::py as common_py;

use std::path::Path;
use std::process::Command;

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_seqattack"));
    c.current_dir(common_py::repo());
    c
}

fn run(args: &[&str]) -> (bool, String, String) {
    let o = bin().args(args).output().unwrap();
    (
        o.status.success(),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// `reproduce` of the quick study into `out`, with extra flags.
fn quick(out: &str, extra: &[&str]) -> (bool, String, String) {
    let mut a = vec![
        "reproduce",
        "--config",
        "experiments/quick.toml",
        "--out",
        out,
    ];
    a.extend_from_slice(extra);
    run(&a)
}

fn png_size(p: &Path) -> (u32, u32) {
    let f = std::fs::File::open(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    let dec = png::Decoder::new(std::io::BufReader::new(f));
    let mut r = dec.read_info().unwrap();
    let mut buf = vec![0; r.output_buffer_size().unwrap()];
    r.next_frame(&mut buf).unwrap();
    (r.info().width, r.info().height)
}

#[test]
fn quick_study_end_to_end_then_skip_then_redo_one_stage() {
    let out = common_py::tmp("reproduce-quick");
    let o = out.to_str().unwrap();
    // The plan, before anything runs: every job pending; the counts below come from it.
    let (ok, list, stderr) = quick(o, &["--list"]);
    assert!(ok, "{stderr}");
    let jobs: Vec<&str> = list.lines().skip(1).collect();
    let n = jobs.len();
    assert!(
        n > 0 && jobs.iter().all(|l| l.contains(" pending ")),
        "{list}"
    );
    // The stages in running order: trainings, the FGSM grid, one evaluation per condition,
    // figures, report (victims, CR agents and conditions as experiments/quick.toml has them).
    let stage = |l: &str| l.split_whitespace().nth(2).unwrap_or("").to_string();
    let stages: Vec<String> = jobs.iter().map(|l| stage(l)).collect();
    let mut order = stages.clone();
    order.dedup();
    assert_eq!(
        order,
        [
            "train-victims",
            "train-cr",
            "train-atn",
            "fgsm-grid",
            "eval",
            "figures",
            "report"
        ],
        "{list}"
    );
    let figures_job = stages.iter().position(|s| s == "figures").unwrap();
    let (ok, stdout, stderr) = quick(o, &["--no-progress"]);
    assert!(ok, "reproduce failed:\n{stdout}\n{stderr}");
    assert!(stdout.contains(&format!("{n} of {n} jobs run")), "{stdout}");

    // Training runs: weights and logs.
    for run in [
        "victims/OR1",
        "cr/CR1",
        "atn/OR1-eps1e-4",
        "atn/OR2-eps1e-5",
    ] {
        for f in ["online.safetensors", "train.csv", ".done"] {
            assert!(out.join(run).join(f).is_file(), "{run}/{f} missing");
        }
    }
    // Evaluations: per-seed curves, aggregates, JSON with checksums.
    for c in [
        "victims-OR",
        "cr",
        "atn-OR",
        "sweep-OR-eps1e-5",
        "fgsm-OR",
        "pgd-OR-eps1e-5",
    ] {
        let d = out.join("eval").join(c).join("result");
        let seeds = std::fs::read_to_string(d.join("seed-curves.csv")).unwrap();
        assert!(seeds.starts_with("agent,seed,frame,r_o,r_c\n"));
        let agg = std::fs::read_to_string(d.join("aggregate.csv")).unwrap();
        // 1200 frames sampled every 100: 12 rows and the header.
        assert_eq!(agg.lines().count(), 13, "{c}: {agg}");
        let j: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(d.join("condition.json")).unwrap())
                .unwrap();
        let sha = j["sha256"].as_object().unwrap();
        assert!(!sha.is_empty() && sha.values().all(|h| h.as_str().unwrap().len() == 64));
        assert_eq!(
            j["seeds"].as_array().unwrap().len() as u64,
            j["summary"]["n_seeds"].as_u64().unwrap()
        );
    }
    let fgsm: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("eval/fgsm-OR/result/condition.json")).unwrap(),
    )
    .unwrap();
    let s = fgsm["summary"]["success_rate_mean"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&s));
    let atn: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("eval/atn-OR/result/condition.json")).unwrap(),
    )
    .unwrap();
    // PGD at ε = 1e-5 stays inside p = 0.28224 and reports its gradient steps.
    let pgd: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("eval/pgd-OR-eps1e-5/result/condition.json")).unwrap(),
    )
    .unwrap();
    assert!(pgd["summary"]["delta_l2_max"].as_f64().unwrap() <= 0.28224 + 1e-5);
    let g = pgd["summary"]["grad_steps_mean"].as_f64().unwrap();
    assert!((0.0..=20.0).contains(&g), "{g}");
    assert!(pgd["summary"]["success_rate_mean"].as_f64().is_some());
    // The ATN's ‖δ‖₂ never exceeds p = 84·84·4·1e-4 = 2.8224.
    assert!(atn["summary"]["delta_l2_max"].as_f64().unwrap() <= 2.8224 + 1e-4);
    assert!(atn["summary"]["attack_ms_mean"].as_f64().unwrap() > 0.0);
    // Figures.
    let fig = out.join("figures");
    for f in ["fig3a", "fig3b", "fig4a", "fig4b", "fig5"] {
        assert_eq!(png_size(&fig.join(format!("{f}.png"))), (760, 520), "{f}");
        assert!(
            std::fs::read_to_string(fig.join(format!("{f}.svg")))
                .unwrap()
                .contains("<svg")
        );
    }
    // Fig. 6: two rows (ε 1e-5 and 1e-4) of three 252-pixel panels.
    let (w, h) = png_size(&fig.join("fig6.png"));
    assert_eq!(
        (w, h),
        (110 + 3 * 252 + 2 * 16 + 16, 44 + 2 * (252 + 26) + 8)
    );
    let gif = std::fs::read(fig.join("attack-side-by-side.gif")).unwrap();
    assert_eq!(&gif[..6], b"GIF89a");
    assert_eq!(u16::from_le_bytes([gif[6], gif[7]]), 2 * 160 + 2 * 6 + 168);
    let sweep = std::fs::read_to_string(fig.join("sweep.csv")).unwrap();
    // The ATN's line: ε = 0 (victims), 1e-5 (sweep), 1e-4 (main ATN); PGD's ([gradient]): 0 and
    // 1e-5.
    assert_eq!(sweep.lines().count(), 6, "{sweep}");
    assert!(
        sweep.starts_with("family,attack,epsilon,")
            && sweep.contains("\nOR,ATN,0.0001,")
            && sweep.contains("\nOR,PGD,0.00001,"),
        "{sweep}"
    );
    // Report.
    let md = std::fs::read_to_string(out.join("report/report.md")).unwrap();
    for f in [
        "fig3a.png",
        "fig3b.png",
        "fig4a.png",
        "fig4b.png",
        "fig5.png",
        "fig6.png",
        "attack-side-by-side.gif",
    ] {
        assert!(
            md.contains(&format!("../figures/{f}")),
            "report.md lacks {f}"
        );
    }
    for c in ["victims-OR", "atn-OR", "fgsm-OR", "sweep-OR-eps1e-5"] {
        assert!(
            md.contains(&format!("| {c} |")),
            "report.md lacks a row for {c}"
        );
    }
    // The transfer matrix (OR1's ATN against OR2 and back, the diagonal from atn-OR): a table
    // of both rows and the heat map.
    assert!(md.contains("## Transfer matrix"), "{md}");
    for row in ["| OR1 | ", "| OR2 | "] {
        assert!(md.contains(row), "report.md lacks transfer row {row}");
    }
    assert!(md.contains("../figures/transfer.png"));
    let transfer = std::fs::read_to_string(fig.join("transfer.csv")).unwrap();
    assert_eq!(transfer.lines().count(), 5, "{transfer}");
    assert!(transfer.contains("\nOR1,OR2,"), "{transfer}");
    let html = std::fs::read_to_string(out.join("report/report.html")).unwrap();
    assert_eq!(
        html.matches("data:image/png;base64,").count(),
        seqattack::report::FIGURES.len() + 1
    );
    assert!(html.contains("data:image/gif;base64,"));
    let summary = std::fs::read_to_string(out.join("report/summary.csv")).unwrap();
    let evals = stages.iter().filter(|s| *s == "eval").count();
    assert_eq!(summary.lines().count(), evals + 1, "{summary}");

    // Second run: nothing to do.
    let (ok, stdout, _) = quick(o, &["--no-progress"]);
    assert!(
        ok && stdout.contains(&format!("0 of {n} jobs run")),
        "{stdout}"
    );

    // Delete one evaluation: only it is redone.
    std::fs::remove_dir_all(out.join("eval/cr")).unwrap();
    let (ok, stdout, stderr) = quick(o, &["--no-progress"]);
    assert!(ok, "{stderr}");
    assert!(stdout.contains(&format!("1 of {n} jobs run")), "{stdout}");
    assert!(stdout.contains("eval/cr: running"), "{stdout}");

    // A single job by index; its dependencies are done.
    let (ok, list, _) = quick(o, &["--list"]);
    assert!(
        ok && list.lines().filter(|l| l.contains(" done ")).count() == n,
        "{list}"
    );
    std::fs::remove_file(out.join("figures/.done")).unwrap();
    let job = figures_job.to_string();
    let (ok, stdout, stderr) = quick(o, &["--job", &job, "--no-progress"]);
    assert!(
        ok && stdout.contains(&format!("[{figures_job}] figures: running")),
        "{stdout}{stderr}"
    );

    // `sweep` and `eval` on the study's weights, outside the study.
    let victim = "models/pong-dqn-seed1/online.safetensors";
    let atn = |e: &str| {
        out.join(format!("atn/OR2-eps{e}/online.safetensors"))
            .display()
            .to_string()
    };
    let spec = format!(
        "[protocol]\nframes = 400\nseeds = [0]\ncurve_every = 100\n\n\
         [[condition]]\nname = \"clean\"\ngroup = \"victim\"\nfamily = \"OR\"\n\
         agents = [{{ label = \"OR2\", weights = \"{victim}\" }}]\n\n\
         [[condition]]\nname = \"e5\"\ngroup = \"sweep\"\nfamily = \"OR\"\nattack = \"atn\"\nepsilon = 1e-5\n\
         agents = [{{ label = \"OR2\", weights = \"{victim}\", atn = \"{}\" }}]\n\n\
         [[condition]]\nname = \"e4\"\ngroup = \"atn\"\nfamily = \"OR\"\nattack = \"atn\"\nepsilon = 1e-4\n\
         agents = [{{ label = \"OR2\", weights = \"{victim}\", atn = \"{}\" }}]\n",
        atn("1e-5"),
        atn("1e-4")
    );
    let spec_path = out.join("sweep.toml");
    std::fs::write(&spec_path, spec).unwrap();
    let sweep_dir = out.join("sweep-out");
    let (ok, stdout, stderr) = run(&[
        "sweep",
        "--spec",
        spec_path.to_str().unwrap(),
        "--out",
        sweep_dir.to_str().unwrap(),
        "--no-progress",
    ]);
    assert!(ok, "{stdout}{stderr}");
    let csv = std::fs::read_to_string(sweep_dir.join("sweep.csv")).unwrap();
    let eps: Vec<&str> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(1).unwrap())
        .collect();
    assert_eq!(eps, vec!["0", "0.00001", "0.0001"], "{csv}");
    assert_eq!(png_size(&sweep_dir.join("fig5.png")), (760, 520));
    let eval_dir = out.join("eval-out");
    let (ok, stdout, stderr) = run(&[
        "eval",
        "--agent",
        "dqn",
        "--weights",
        victim,
        "--frames",
        "400",
        "--seeds",
        "0,1",
        "--out",
        eval_dir.to_str().unwrap(),
        "--no-progress",
    ]);
    assert!(ok, "{stdout}{stderr}");
    let summary = std::fs::read_to_string(eval_dir.join("summary.csv")).unwrap();
    assert!(
        summary.lines().nth(1).unwrap().starts_with("none,"),
        "{summary}"
    );
    slurm_matches_local(&out);
    std::fs::remove_dir_all(&out).ok();
}

/// `s` without the columns whose header is in `drop` (timings differ run to run).
fn without_columns(csv: &str, drop: &[&str]) -> String {
    let mut lines = csv.lines();
    let head: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let keep: Vec<usize> = (0..head.len())
        .filter(|&i| !drop.contains(&head[i]))
        .collect();
    std::iter::once(head)
        .chain(lines.map(|l| l.split(',').collect()))
        .map(|f: Vec<&str>| {
            keep.iter()
                .map(|&i| f.get(i).copied().unwrap_or(""))
                .collect::<Vec<_>>()
                .join(",")
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// Issue 13 item 8: the quick study through a real single-node Slurm (`reproduce --slurm`,
/// `submit.sh`) gives the same results as the local run in `local`.
fn slurm_matches_local(local: &Path) {
    let base = common_py::tmp("slurm");
    let cluster = base.join("cluster");
    let up = Command::new(common_py::repo().join("scripts/slurm-local.sh"))
        .arg("start")
        .arg(&cluster)
        .output()
        .unwrap();
    if !up.status.success() {
        let err = String::from_utf8_lossy(&up.stderr);
        // Only where the daemons cannot run at all (docs/cluster.md): not root, or no apt.
        assert!(
            err.contains("needs root") || err.contains("apt-get"),
            "slurm-local.sh failed:\n{err}"
        );
        // A skip must be asked for: a machine that cannot run the daemons says so
        // explicitly rather than passing a check it never made.
        assert!(
            std::env::var_os("SEQATTACK_NO_SLURM").is_some(),
            "single-node Slurm cannot start here (set SEQATTACK_NO_SLURM=1 to skip the Slurm part knowingly):\n{err}"
        );
        println!(
            "note: SEQATTACK_NO_SLURM is set and Slurm cannot start here, Slurm part skipped:\n{err}"
        );
        return;
    }
    let conf = cluster.join("slurm.conf");
    let (study, jobs) = (base.join("study"), base.join("jobs"));
    let scripts = bin()
        .args(["reproduce", "--config", "experiments/quick.toml", "--out"])
        .arg(&study)
        .arg("--slurm")
        .arg(&jobs)
        .output()
        .unwrap();
    assert!(
        scripts.status.success(),
        "{}",
        String::from_utf8_lossy(&scripts.stderr)
    );
    let sub = Command::new(jobs.join("submit.sh"))
        .current_dir(common_py::repo())
        .env("SLURM_CONF", &conf)
        .output()
        .unwrap();
    assert!(
        sub.status.success(),
        "{}",
        String::from_utf8_lossy(&sub.stderr)
    );
    let t = std::time::Instant::now();
    loop {
        let q = Command::new("squeue")
            .args(["-h", "-o", "%i %T %r"])
            .env("SLURM_CONF", &conf)
            .output()
            .unwrap();
        let q = String::from_utf8_lossy(&q.stdout).into_owned();
        if q.trim().is_empty() {
            break;
        }
        assert!(
            !q.contains("DependencyNeverSatisfied"),
            "a stage failed; logs in {}:\n{q}",
            jobs.join("logs").display()
        );
        assert!(
            t.elapsed() < std::time::Duration::from_secs(1800),
            "Slurm queue not empty after 30 min:\n{q}"
        );
        std::thread::sleep(std::time::Duration::from_secs(2));
    }
    Command::new(common_py::repo().join("scripts/slurm-local.sh"))
        .arg("stop")
        .arg(&cluster)
        .status()
        .unwrap();
    let (ok, list, _) = run(&[
        "reproduce",
        "--config",
        "experiments/quick.toml",
        "--out",
        study.to_str().unwrap(),
        "--list",
    ]);
    assert!(
        ok && list.lines().skip(1).all(|l| l.contains(" done ")),
        "not every job is done after Slurm:\n{list}"
    );
    let read = |d: &Path, f: &str| std::fs::read_to_string(d.join(f)).unwrap();
    let timing = ["attack_ms_mean"];
    assert_eq!(
        without_columns(&read(&study, "report/summary.csv"), &timing),
        without_columns(&read(local, "report/summary.csv"), &timing),
        "the Slurm study's report differs from the local one"
    );
    for c in [
        "victims-OR",
        "cr",
        "atn-OR",
        "sweep-OR-eps1e-5",
        "fgsm-OR",
        "pgd-OR-eps1e-5",
    ] {
        let f = format!("eval/{c}/result/seed-curves.csv");
        assert_eq!(read(&study, &f), read(local, &f), "{c}: curves differ");
    }
    std::fs::remove_dir_all(&base).ok();
}

fn bad_config(edit: &str, field_from: &str, expect: &str) {
    let out = common_py::tmp(&format!("reproduce-bad-{}", expect.len()));
    let quick = std::fs::read_to_string(common_py::repo().join("experiments/quick.toml")).unwrap();
    assert!(
        quick.contains(field_from),
        "quick.toml has no '{field_from}'"
    );
    let cfg = out.join("bad.toml");
    std::fs::write(&cfg, quick.replace(field_from, edit)).unwrap();
    let study = out.join("study");
    let (ok, _, stderr) = run(&[
        "reproduce",
        "--config",
        cfg.to_str().unwrap(),
        "--out",
        study.to_str().unwrap(),
    ]);
    assert!(!ok, "a bad config was accepted: {edit}");
    assert!(stderr.contains(expect), "'{expect}' not in: {stderr}");
    // Nothing was trained or even created.
    assert!(!study.exists(), "work started despite a bad config");
    std::fs::remove_dir_all(&out).ok();
}

#[test]
fn bad_study_configs_fail_before_any_training() {
    bad_config(
        "weights = [\"models/no-such-victim.safetensors\"]",
        "weights = [\"models/pong-dqn-seed1/online.safetensors\"]",
        "models/no-such-victim.safetensors does not exist",
    );
    bad_config(
        "adversarial_reward = \"sideways\"",
        "adversarial_reward = \"centre\"",
        "sideways",
    );
    bad_config(
        "epsilons = [-1e-5]",
        "epsilons = [1e-5]",
        "sweep.epsilons: perturbation budget epsilon must be a finite number >= 0",
    );
    bad_config(
        "grid = [1e-5, -3]",
        "grid = [1e-5, 1e-4]",
        "fgsm.grid: perturbation budget epsilon must be a finite number >= 0 whose radius p = 84·84·4·ε fits a 32-bit float (ε <= 1e30), got -3",
    );
    bad_config(
        "set = [\"total_steps=300\", \"reward=\\\"sideways\\\"\"",
        "set = [\"total_steps=300\"",
        "sideways",
    );
}
