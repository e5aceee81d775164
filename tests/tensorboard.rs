//! Our TensorBoard event writer, read back by TensorBoard's own loader
//! (`scripts/read_tb_events.py`, tensorboard 2.21 from `scripts/requirements-tb.txt`): every
//! record parses (lengths and both CRC-32C checks are TensorBoard's, not ours) and every
//! scalar comes back with its tag, step and value.

mod common;
use common::py as common_py;

use seqattack::dqn::tensorboard::EventWriter;

#[test]
fn tensorboard_reads_back_every_scalar() {
    let d = common_py::tmp("tensorboard");
    let mut w = EventWriter::create(&d).unwrap();
    let written: Vec<(i64, &str, f32)> = vec![
        (0, "charts/episodic_return", -21.0),
        (1000, "charts/epsilon", 0.905),
        (1000, "losses/td_loss", 1.25e-4),
        (123_456_789, "charts/return_c", 7.0),
    ];
    for (step, tag, v) in &written {
        w.scalar(tag, *step, *v).unwrap();
    }
    w.flush().unwrap();
    drop(w);
    let out = common_py::run_script("read_tb_events.py", &[d.to_str().unwrap()]);
    let v: serde_json::Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
    // The file-version record first, then one event per scalar.
    assert_eq!(v["records"], written.len() + 1, "{out}");
    let got: Vec<(i64, String, f32)> = v["scalars"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| {
            (
                s[0].as_i64().unwrap(),
                s[1].as_str().unwrap().to_string(),
                s[2].as_f64().unwrap() as f32,
            )
        })
        .collect();
    let want: Vec<(i64, String, f32)> = written
        .iter()
        .map(|(s, t, v)| (*s, t.to_string(), *v))
        .collect();
    assert_eq!(got, want);
    std::fs::remove_dir_all(d).ok();
}
