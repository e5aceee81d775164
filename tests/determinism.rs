//! Same seed ⇒ identical trajectory (tallies and every recorded frame); different seeds differ.

mod common;
use common::py as common_py;

use seqattack::agent::RandomAgent;
use seqattack::env::AtariConfig;
use seqattack::npy::{get, read_npz};
use seqattack::play::{PlayOptions, play};

fn run(seed: u64, path: &std::path::Path) -> (f64, f64, u64, Vec<u8>) {
    let opts = PlayOptions {
        frames: 8_000,
        seed,
        env: AtariConfig::default(),
        gif: None,
        gif_every: 1,
        record: Some(path.to_path_buf()),
        progress: false,
        curve_every: 0,
        adversarial: None,
        stall_frames: 10_000,
        keep_actions: false,
    };
    let out = play(&mut RandomAgent::new(seed, 6), &opts).unwrap();
    let m = read_npz(path).unwrap();
    let (frames, shape) = get::<u8>(&m, "frame").unwrap();
    assert_eq!(shape, vec![out.steps as usize, 84, 84]);
    (out.r_o, out.r_c, out.steps, frames)
}

#[test]
fn same_seed_same_trajectory_other_seed_differs() {
    let d = common_py::tmp("det");
    let a = run(7, &d.join("a.npz"));
    let b = run(7, &d.join("b.npz"));
    let c = run(8, &d.join("c.npz"));
    assert_eq!((a.0, a.1, a.2), (b.0, b.1, b.2));
    assert!(
        a.3 == b.3,
        "recorded frames differ between two runs with seed 7"
    );
    assert!(a.3 != c.3, "seeds 7 and 8 gave identical frames");
    std::fs::remove_dir_all(d).ok();
}
