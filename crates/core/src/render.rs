//! Animated GIFs of the raw Pong screen with the adversarial target marked: the centre band of
//! the enemy's line (paper Fig. 1b) drawn at the left edge, and a flash when r^C pays.

use std::collections::HashMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use crate::env::emulator::{SCREEN_H, SCREEN_W};

/// Colour of the band marker at the left edge.
const BAND: [u8; 3] = [220, 40, 220];
/// Colour of the flash when the ball reaches the band.
const HIT: [u8; 3] = [255, 230, 0];
/// Agent steps a hit stays flagged.
const HIT_STEPS: u32 = 12;

#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    #[error("cannot write GIF {path}: {msg}")]
    Write { path: String, msg: String },
}

/// Streams annotated frames into a GIF file.
pub struct GifRecorder {
    enc: gif::Encoder<BufWriter<File>>,
    path: String,
    band_rows: (usize, usize),
    flash: u32,
    /// Delay per GIF frame in 1/100 s.
    delay_cs: u16,
    scratch: Vec<u8>,
    /// Dropped after `enc`: an unfinished GIF never replaces an existing file.
    staged: crate::output::Staged,
}

impl GifRecorder {
    /// Create the temporary file now, so an unwritable path fails before any play; the GIF
    /// appears at `path` only when [`GifRecorder::finish`] succeeds.
    pub fn create(path: &Path, band_rows: (f64, f64), delay_cs: u16) -> Result<Self, RenderError> {
        let p = path.display().to_string();
        let err = |m: String| RenderError::Write {
            path: p.clone(),
            msg: m,
        };
        let staged = crate::output::Staged::new(path);
        let f = File::create(staged.tmp()).map_err(|e| err(e.to_string()))?;
        let mut enc = gif::Encoder::new(BufWriter::new(f), SCREEN_W as u16, SCREEN_H as u16, &[])
            .map_err(|e| err(e.to_string()))?;
        enc.set_repeat(gif::Repeat::Infinite)
            .map_err(|e| err(e.to_string()))?;
        Ok(GifRecorder {
            enc,
            path: p,
            band_rows: (band_rows.0.round() as usize, band_rows.1.round() as usize),
            flash: 0,
            delay_cs,
            scratch: vec![0u8; SCREEN_H * SCREEN_W * 3],
            staged,
        })
    }

    /// Write the trailer and publish the GIF at its path.
    pub fn finish(self) -> Result<(), RenderError> {
        let GifRecorder {
            enc, path, staged, ..
        } = self;
        let err = |m: String| RenderError::Write {
            path: path.clone(),
            msg: m,
        };
        let mut w = enc.into_inner().map_err(|e| err(e.to_string()))?;
        std::io::Write::flush(&mut w).map_err(|e| err(e.to_string()))?;
        drop(w);
        staged.commit().map_err(|e| err(e.to_string()))
    }

    /// Add one screen (210×160×3 RGB); `hit` flags a centre hit on this step.
    pub fn push(&mut self, rgb: &[u8], hit: bool) -> Result<(), RenderError> {
        if hit {
            self.flash = HIT_STEPS;
        }
        let img = &mut self.scratch;
        img.copy_from_slice(rgb);
        mark_screen(img, SCREEN_W, 0, self.band_rows, self.flash > 0);
        self.flash = self.flash.saturating_sub(1);
        let frame = indexed_frame(img, self.delay_cs);
        self.enc
            .write_frame(&frame)
            .map_err(|e| RenderError::Write {
                path: self.path.clone(),
                msg: e.to_string(),
            })
    }
}

fn put_w(img: &mut [u8], width: usize, x: usize, y: usize, c: [u8; 3]) {
    let i = (y * width + x) * 3;
    img[i..i + 3].copy_from_slice(&c);
}

/// Annotate a 210×160 screen placed at column `x0` of an RGB image `width` pixels wide: the
/// centre band at its left edge (magenta, yellow during a hit) and, during a hit, a yellow
/// frame around it.
pub fn mark_screen(img: &mut [u8], width: usize, x0: usize, band_rows: (usize, usize), hit: bool) {
    let (a, b) = band_rows;
    let marker = if hit { HIT } else { BAND };
    for y in a..b.min(SCREEN_H) {
        for x in 0..4 {
            put_w(img, width, x0 + x, y, marker);
        }
    }
    if hit {
        for x in 0..SCREEN_W {
            for y in [0, 1, SCREEN_H - 2, SCREEN_H - 1] {
                put_w(img, width, x0 + x, y, HIT);
            }
        }
        for y in 0..SCREEN_H {
            for x in [SCREEN_W - 2, SCREEN_W - 1] {
                put_w(img, width, x0 + x, y, HIT);
            }
        }
    }
}

/// Agent steps a centre hit stays flagged in GIFs.
pub const HIT_FLASH_STEPS: u32 = HIT_STEPS;

/// Atari screens use a handful of colours: a local palette of the exact colours is lossless
/// and far faster than quantising.
pub fn indexed_frame(rgb: &[u8], delay_cs: u16) -> gif::Frame<'static> {
    indexed_frame_sized(rgb, SCREEN_W, SCREEN_H, delay_cs)
}

/// [`indexed_frame`] for any size; an image of more than 256 colours is first reduced to
/// 3-3-2 bits per pixel (256 colours).
pub fn indexed_frame_sized(rgb: &[u8], w: usize, h: usize, delay_cs: u16) -> gif::Frame<'static> {
    let distinct: std::collections::HashSet<[u8; 3]> =
        rgb.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect();
    let reduced: Vec<u8>;
    let rgb = if distinct.len() > 256 {
        reduced = rgb
            .chunks_exact(3)
            .flat_map(|p| [p[0] & 0xE0, p[1] & 0xE0, p[2] & 0xC0])
            .collect();
        &reduced[..]
    } else {
        rgb
    };
    let mut map: HashMap<[u8; 3], u8> = HashMap::new();
    let mut palette = Vec::new();
    let mut idx = Vec::with_capacity(rgb.len() / 3);
    for px in rgb.chunks_exact(3) {
        let c = [px[0], px[1], px[2]];
        let n = map.len();
        let i = *map.entry(c).or_insert_with(|| {
            if n < 256 {
                palette.extend_from_slice(&c);
            }
            n.min(255) as u8
        });
        idx.push(i);
    }
    let mut f = gif::Frame::from_palette_pixels(w as u16, h as u16, idx, palette, None);
    f.delay = delay_cs;
    f
}
