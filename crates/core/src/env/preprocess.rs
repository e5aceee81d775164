//! baselines' `WarpFrame`: RGB → grey with OpenCV's weights, then an `INTER_AREA` resize
//! of 210×160 to 84×84 (paper §5.1, step 2 of the pre-processing).
//!
//! Both follow OpenCV's integer and float arithmetic so that the golden fixtures made with
//! opencv-python (`scripts/make_warp_fixtures.py`) match to the grey level.

use std::sync::OnceLock;

use super::emulator::{SCREEN_H, SCREEN_W};

/// Side of the square network input.
pub const OBS_SIDE: usize = 84;
/// Pixels of one preprocessed frame.
pub const OBS_LEN: usize = OBS_SIDE * OBS_SIDE;

/// `cv2.cvtColor(rgb, COLOR_RGB2GRAY)` for 8-bit input: Y = 0.299 R + 0.587 G + 0.114 B in
/// the 15-bit fixed point of OpenCV 5 (the pinned opencv-python-headless 5.1), rounded half
/// up. (OpenCV 4's 14-bit weights 4899/9617/1868 differ on about 0.3 % of random colours and
/// on none of Pong's.)
#[inline]
pub fn gray_pixel(r: u8, g: u8, b: u8) -> u8 {
    const R2Y: u32 = 9798;
    const G2Y: u32 = 19235;
    const B2Y: u32 = 3735;
    ((r as u32 * R2Y + g as u32 * G2Y + b as u32 * B2Y + (1 << 14)) >> 15) as u8
}

/// Grey conversion of a whole H×W×3 RGB buffer into H×W.
pub fn rgb_to_gray(rgb: &[u8], out: &mut [u8]) {
    assert_eq!(rgb.len(), out.len() * 3);
    for (o, px) in out.iter_mut().zip(rgb.chunks_exact(3)) {
        *o = gray_pixel(px[0], px[1], px[2]);
    }
}

/// One source contribution of OpenCV's area interpolation: source index, destination index,
/// weight.
#[derive(Clone, Copy, Debug)]
struct Tap {
    src: usize,
    dst: usize,
    w: f32,
}

/// OpenCV's `computeResizeAreaTab` for a non-integer scale: each destination cell averages
/// the source cells it covers, partial cells weighted by the covered fraction.
fn area_taps(ssize: usize, dsize: usize) -> Vec<Tap> {
    let scale = ssize as f64 / dsize as f64;
    let mut taps = Vec::new();
    for dx in 0..dsize {
        let fsx1 = dx as f64 * scale;
        let fsx2 = fsx1 + scale;
        let cell = scale.min(ssize as f64 - fsx1);
        let sx1 = fsx1.ceil() as usize;
        let sx2 = fsx2.floor() as usize;
        let sx2 = sx2.min(ssize - 1);
        if sx1 as f64 - fsx1 > 1e-3 {
            taps.push(Tap {
                src: sx1 - 1,
                dst: dx,
                w: ((sx1 as f64 - fsx1) / cell) as f32,
            });
        }
        for sx in sx1..sx2 {
            taps.push(Tap {
                src: sx,
                dst: dx,
                w: (1.0 / cell) as f32,
            });
        }
        if fsx2 - sx2 as f64 > 1e-3 {
            let w = (fsx2 - sx2 as f64).min(1.0).min(cell) / cell;
            taps.push(Tap {
                src: sx2,
                dst: dx,
                w: w as f32,
            });
        }
    }
    taps
}

struct AreaTables {
    x: Vec<Tap>,
    y: Vec<Tap>,
}

fn tables() -> &'static AreaTables {
    static T: OnceLock<AreaTables> = OnceLock::new();
    T.get_or_init(|| AreaTables {
        x: area_taps(SCREEN_W, OBS_SIDE),
        y: area_taps(SCREEN_H, OBS_SIDE),
    })
}

/// `cv2.resize(gray, (84, 84), interpolation=INTER_AREA)` from 210×160, in f32 like OpenCV's
/// `resizeArea_`, rounded to nearest-even like `saturate_cast<uchar>`.
pub fn resize_area(gray: &[u8], out: &mut [u8]) {
    assert_eq!(gray.len(), SCREEN_H * SCREEN_W);
    assert_eq!(out.len(), OBS_LEN);
    let t = tables();
    let mut row = [0f32; OBS_SIDE];
    let mut sum = [0f32; OBS_SIDE];
    let mut prev_dy = 0usize;
    let mut first = true;
    for ty in &t.y {
        if !first && ty.dst != prev_dy {
            emit(&sum, &mut out[prev_dy * OBS_SIDE..(prev_dy + 1) * OBS_SIDE]);
            sum = [0.0; OBS_SIDE];
        }
        first = false;
        prev_dy = ty.dst;
        row.fill(0.0);
        let src = &gray[ty.src * SCREEN_W..(ty.src + 1) * SCREEN_W];
        for tx in &t.x {
            row[tx.dst] += src[tx.src] as f32 * tx.w;
        }
        for (s, r) in sum.iter_mut().zip(row.iter()) {
            *s += r * ty.w;
        }
    }
    emit(&sum, &mut out[prev_dy * OBS_SIDE..(prev_dy + 1) * OBS_SIDE]);
}

fn emit(sum: &[f32; OBS_SIDE], out: &mut [u8]) {
    for (o, s) in out.iter_mut().zip(sum.iter()) {
        *o = s.round_ties_even().clamp(0.0, 255.0) as u8;
    }
}

/// baselines' `WarpFrame` on one RGB screen: grey, then area resize to 84×84.
pub fn warp_frame(rgb: &[u8], scratch: &mut Vec<u8>, out: &mut [u8]) {
    scratch.resize(SCREEN_H * SCREEN_W, 0);
    rgb_to_gray(rgb, scratch);
    resize_area(scratch, out);
}

/// The order of grey conversion and resize a victim was trained with.
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Preprocess {
    /// baselines' / SB3's `WarpFrame` (the paper's): cv2 grey, then INTER_AREA to 84×84.
    #[default]
    GreyThenResize,
    /// CleanRL's gymnasium 0.29 stack: `ResizeObservation` (cv2 INTER_AREA on the RGB
    /// screen), then `GrayScaleObservation` (cv2 grey).
    ResizeThenGrey,
}

impl Preprocess {
    /// One RGB screen (210×160×3) to an 84×84 grey frame.
    pub fn apply(self, rgb: &[u8], scratch: &mut Vec<u8>, out: &mut [u8]) {
        match self {
            Preprocess::GreyThenResize => warp_frame(rgb, scratch, out),
            Preprocess::ResizeThenGrey => resize_then_grey(rgb, scratch, out),
        }
    }
}

/// `cv2.cvtColor(cv2.resize(rgb, (84, 84), interpolation=INTER_AREA), COLOR_RGB2GRAY)`:
/// OpenCV resizes each channel with the same taps, so this is [`resize_area`] per plane, then
/// [`gray_pixel`].
pub fn resize_then_grey(rgb: &[u8], scratch: &mut Vec<u8>, out: &mut [u8]) {
    let n = SCREEN_H * SCREEN_W;
    assert_eq!(rgb.len(), 3 * n);
    scratch.resize(n + 3 * OBS_LEN, 0);
    let (plane, small) = scratch.split_at_mut(n);
    for c in 0..3 {
        for (p, px) in plane.iter_mut().zip(rgb.chunks_exact(3)) {
            *p = px[c];
        }
        resize_area(plane, &mut small[c * OBS_LEN..(c + 1) * OBS_LEN]);
    }
    for (i, o) in out.iter_mut().enumerate() {
        *o = gray_pixel(small[i], small[OBS_LEN + i], small[2 * OBS_LEN + i]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gray_weights_match_opencv_on_primaries() {
        // cv2.cvtColor(np.uint8([[[255,0,0],[0,255,0],[0,0,255],[255,255,255]]]), COLOR_RGB2GRAY)
        // -> [[76, 150, 29, 255]]
        assert_eq!(gray_pixel(255, 0, 0), 76);
        assert_eq!(gray_pixel(0, 255, 0), 150);
        assert_eq!(gray_pixel(0, 0, 255), 29);
        assert_eq!(gray_pixel(255, 255, 255), 255);
    }

    #[test]
    fn area_weights_sum_to_one_per_cell() {
        for (s, d) in [(160, 84), (210, 84)] {
            let taps = area_taps(s, d);
            for dx in 0..d {
                let w: f32 = taps.iter().filter(|t| t.dst == dx).map(|t| t.w).sum();
                assert!((w - 1.0).abs() < 1e-5, "cell {dx} of {s}->{d} sums to {w}");
            }
        }
    }

    #[test]
    fn constant_image_stays_constant() {
        let g = vec![123u8; SCREEN_H * SCREEN_W];
        let mut out = vec![0u8; OBS_LEN];
        resize_area(&g, &mut out);
        assert!(out.iter().all(|&v| v == 123));
    }
}
