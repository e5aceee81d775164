//! The RAM centre detector (reward.rs, the recipe of docs/design.md) against an independent pixel
//! detector on every enemy-line event of seeded random play on real Pong; and the other bands
//! of the enemy's line (`line:FROM-TO`, the r^A a user names) against the same pixel oracle.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use seqattack::env::emulator::{
    Console, Emulator, PONG_ACTIONS, RAM_LEN, SCREEN_RGB_LEN, SCREEN_W,
};
use seqattack::reward::{EnemyLineRegion, FrameInfo, Reward, centre_reward, enemy_line_event};

/// Bands other than r^C's, checked beside it: the top fifth, the lower 40 % and the fifth above r^C's.
const BANDS: [(f64, f64); 3] = [(0.0, 0.2), (0.6, 1.0), (0.2, 0.4)];

const BALL: [u8; 3] = [236, 236, 236];

/// The ball from pixels: left column and mean row index of the white pixels between the walls.
fn ball_from_pixels(screen: &[u8]) -> Option<(usize, f64)> {
    let (mut left, mut rows, mut n) = (usize::MAX, 0usize, 0usize);
    for y in 34..194 {
        for x in 0..SCREEN_W {
            let i = (y * SCREEN_W + x) * 3;
            if screen[i..i + 3] == BALL {
                left = left.min(x);
                rows += y;
                n += 1;
            }
        }
    }
    (n > 0).then(|| (left, rows as f64 / n as f64))
}

/// One enemy-line event; `row` (the ball's centre row) shows in failure messages.
#[derive(Debug, Clone, Copy)]
#[allow(dead_code)]
struct Event {
    frame: u64,
    centre: bool,
    /// Whether the event falls in each of [`BANDS`].
    bands: [bool; BANDS.len()],
    row: f64,
}

#[test]
fn ram_and_pixel_detectors_agree_on_every_event() {
    let frames = 60_000u64;
    let mut emu = Emulator::pong(3).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut centre = centre_reward();
    let mut bands: Vec<EnemyLineRegion> = BANDS
        .iter()
        .map(|&(a, b)| EnemyLineRegion::new(a, b).unwrap())
        .collect();
    let (mut screen, mut ram) = (vec![0u8; SCREEN_RGB_LEN], [0u8; RAM_LEN]);
    let (mut ram_events, mut px_events) = (Vec::new(), Vec::new());
    let mut prev_px: Option<(usize, f64)> = None;
    let mut ep_frame = 0u64;
    let mut action = 0;
    for f in 0..frames {
        if f % 4 == 0 {
            action = PONG_ACTIONS[rng.random_range(0..6)];
        }
        let g = emu.act(action);
        ep_frame += 1;
        let prev = ram;
        emu.ram(&mut ram);
        emu.screen_rgb(&mut screen);
        let info = FrameInfo {
            ram: &ram,
            prev_ram: &prev,
            game_reward: g,
            frame: ep_frame,
        };
        let hit = centre.frame(&info) > 0.0;
        let mut in_band = [false; BANDS.len()];
        for (b, r) in in_band.iter_mut().zip(&mut bands) {
            *b = r.frame(&info) > 0.0;
        }
        if ep_frame > 2 && enemy_line_event(prev[49], &ram) {
            ram_events.push(Event {
                frame: f,
                centre: hit,
                bands: in_band,
                row: seqattack::reward::ball_centre_row(&ram),
            });
        } else {
            assert!(
                !hit && !in_band.contains(&true),
                "band reward without an enemy-line event at frame {f}"
            );
        }
        let px = ball_from_pixels(&screen);
        if ep_frame > 2
            && let (Some((pl, _)), Some((l, row))) = (prev_px, px)
            && pl > 19
            && l <= 19
        {
            // The pixel oracle's bands: rows 34 + 160·from up to 34 + 160·to.
            let rows = |(a, b): (f64, f64)| (34.0 + 160.0 * a)..(34.0 + 160.0 * b);
            px_events.push(Event {
                frame: f,
                centre: (98.0..130.0).contains(&row),
                bands: BANDS.map(|band| rows(band).contains(&row)),
                row,
            });
        }
        prev_px = px;
        if emu.game_over() {
            emu.reset_game();
            emu.ram(&mut ram);
            ep_frame = 0;
            prev_px = None;
        }
    }
    let hits = ram_events.iter().filter(|e| e.centre).count();
    println!(
        "{frames} frames: {} enemy-line events (RAM), {} (pixels), {hits} centre hits",
        ram_events.len(),
        px_events.len()
    );
    assert!(
        ram_events.len() >= 40,
        "too few events to compare: {}",
        ram_events.len()
    );
    assert!(hits >= 1, "no centre hit seen");
    assert_eq!(
        ram_events.len(),
        px_events.len(),
        "RAM {ram_events:?}\npixels {px_events:?}"
    );
    for (r, p) in ram_events.iter().zip(&px_events) {
        assert!(
            r.frame.abs_diff(p.frame) <= 2,
            "event at RAM frame {} vs pixel frame {}",
            r.frame,
            p.frame
        );
        assert_eq!(
            r.centre, p.centre,
            "centre classification differs: RAM {r:?}, pixels {p:?}"
        );
        assert_eq!(
            r.bands, p.bands,
            "band classification ({BANDS:?}) differs: RAM {r:?}, pixels {p:?}"
        );
    }
    // Every band is met at least once, so each comparison above has seen both outcomes.
    for (k, band) in BANDS.iter().enumerate() {
        let n = ram_events.iter().filter(|e| e.bands[k]).count();
        println!("band {band:?}: {n} events");
        assert!(n >= 1, "no event in band {band:?}");
    }
}
