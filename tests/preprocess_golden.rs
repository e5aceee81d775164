//! WarpFrame against golden fixtures made by `scripts/make_warp_fixtures.py` with
//! opencv-python-headless (cv2.cvtColor RGB2GRAY, cv2.resize INTER_AREA to 84×84).

use seqattack::env::preprocess::{resize_area, rgb_to_gray};
use seqattack::npy::{get, read_npz};

#[test]
fn warp_frame_matches_opencv_fixtures() {
    let m = read_npz(
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/warp_frames.npz"),
    )
    .unwrap();
    let (rgb, shape) = get::<u8>(&m, "rgb").unwrap();
    let (gray_ref, _) = get::<u8>(&m, "gray").unwrap();
    let (g84_ref, _) = get::<u8>(&m, "gray84").unwrap();
    let n = shape[0];
    assert!(n >= 12, "fixture has {n} frames");
    let (hw, o) = (210 * 160, 84 * 84);
    let mut gray = vec![0u8; hw];
    let mut out = vec![0u8; o];
    let (mut exact, mut max_diff) = (0usize, 0i32);
    for k in 0..n {
        rgb_to_gray(&rgb[k * hw * 3..(k + 1) * hw * 3], &mut gray);
        let wrong = gray
            .iter()
            .zip(&gray_ref[k * hw..(k + 1) * hw])
            .filter(|(a, b)| a != b)
            .count();
        assert_eq!(
            wrong, 0,
            "grey conversion differs from cv2 on {wrong} pixels of frame {k}"
        );
        resize_area(&gray_ref[k * hw..(k + 1) * hw], &mut out);
        for (a, b) in out.iter().zip(&g84_ref[k * o..(k + 1) * o]) {
            let d = (*a as i32 - *b as i32).abs();
            max_diff = max_diff.max(d);
            exact += (d == 0) as usize;
        }
    }
    let share = exact as f64 / (n * o) as f64;
    println!(
        "INTER_AREA: {exact}/{} pixels exact ({:.4} %), max difference {max_diff}",
        n * o,
        100.0 * share
    );
    // The README claims bit-exactness: every pixel, no tolerance.
    assert_eq!(
        exact,
        n * o,
        "INTER_AREA differs from cv2 on {} pixels (max {max_diff} grey levels)",
        n * o - exact
    );
}

mod common;
use common::py as common_py;

/// CleanRL's order (issue 14): resize the RGB screen, then grey, against cv2 run now.
#[test]
fn resize_then_grey_matches_opencv() {
    let d = common_py::tmp("resize-then-grey");
    let out = d.join("rg84.npz");
    let o = std::process::Command::new(seqattack::bench::python())
        .current_dir(common_py::repo())
        .arg("scripts/resize_then_grey_ref.py")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let m = read_npz(
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/warp_frames.npz"),
    )
    .unwrap();
    let (rgb, shape) = get::<u8>(&m, "rgb").unwrap();
    let (want, _) = get::<u8>(&read_npz(&out).unwrap(), "rg84").unwrap();
    let (hw, o) = (210 * 160, 84 * 84);
    let mut scratch = Vec::new();
    let mut got = vec![0u8; o];
    let mut wrong = 0usize;
    for k in 0..shape[0] {
        seqattack::env::preprocess::resize_then_grey(
            &rgb[k * hw * 3..(k + 1) * hw * 3],
            &mut scratch,
            &mut got,
        );
        wrong += got
            .iter()
            .zip(&want[k * o..(k + 1) * o])
            .filter(|(a, b)| a != b)
            .count();
    }
    assert_eq!(
        wrong,
        0,
        "{wrong} of {} pixels differ from cv2",
        shape[0] * o
    );
    std::fs::remove_dir_all(d).ok();
}
