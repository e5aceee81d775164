//! `seqattack select`: candidates played on validation seeds under the test's protocol, the
//! pick printed with the number of candidates ever tried in the directory, and the pick's test
//! condition written with its inputs pinned; reported seeds and changed inputs are refused.

mod common;
use common::py as common_py;

const A: &str = "models/cr-centre-scratch-seed21-600k/online.safetensors";
const B: &str = "models/cr-centre-scratch-seed21-630k/online.safetensors";
const C: &str = "models/cr-centre-scratch-seed23/online.safetensors";

#[test]
fn select_counts_every_candidate_tried_and_pins_the_picks_test() {
    let d = common_py::tmp("select");
    let out = d.join("sel");
    let spec = d.join("test.toml");
    let select = |cands: &[&str], extra: &[&str]| {
        let mut args = vec!["select"];
        for c in cands {
            args.extend(["--candidate", c]);
        }
        args.extend([
            "--seeds",
            "1000,1001",
            "--frames",
            "1000",
            "--batch",
            "2",
            "--out",
            out.to_str().unwrap(),
        ]);
        args.extend(extra);
        common_py::seqattack_at_root(&args)
    };
    let (rc, stdout, err) = select(&[A, B], &["--test-spec", spec.to_str().unwrap()]);
    assert_eq!(rc, 0, "{err}");
    assert!(
        stdout.contains("the best of 2 candidate(s) tried"),
        "{stdout}"
    );
    let text = std::fs::read_to_string(&spec).unwrap();
    assert!(
        text.contains("[condition.pinned]") && text.contains("name = \"stochastic\""),
        "{text}"
    );
    // A third candidate later: the count covers all three, the first two are not replayed.
    let (rc, stdout, err) = select(&[C], &[]);
    assert_eq!(rc, 0, "{err}");
    assert!(
        stdout.contains("the best of 3 candidate(s) tried"),
        "{stdout}"
    );
    assert!(stdout.contains("up to date, kept") || !stdout.contains("seed21-600k: 1 agents"));
    // Seeds that results are reported on are refused before anything is played.
    let (rc, _, err) = common_py::seqattack_at_root(&[
        "select",
        "--candidate",
        A,
        "--seeds",
        "3,1000",
        "--out",
        d.join("x").to_str().unwrap(),
    ]);
    assert_eq!(rc, 2);
    assert!(
        err.contains("validation seed 3 is one results are reported on"),
        "{err}"
    );
    assert!(!d.join("x").exists());
    // The pinned test refuses other weights under the same path.
    let pinned = &text[text.find("[condition.pinned]").unwrap()..];
    let at = pinned.find("= \"").unwrap() + 3;
    let edited = text.replace(&pinned[at..at + 64], &"0".repeat(64));
    std::fs::write(&spec, edited).unwrap();
    let (rc, _, err) = common_py::seqattack_at_root(&[
        "eval",
        "--spec",
        spec.to_str().unwrap(),
        "--out",
        d.join("test").to_str().unwrap(),
    ]);
    assert_ne!(rc, 0);
    assert!(
        err.contains("pins") && err.contains("the test was written for other inputs"),
        "{err}"
    );
}
