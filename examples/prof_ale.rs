use seqattack::env::emulator::{Console, Emulator, PONG_ACTIONS, SCREEN_RGB_LEN};
use std::time::Instant;
fn main() {
    let mut e = Emulator::pong(0).unwrap();
    let mut s = vec![0u8; SCREEN_RGB_LEN];
    let n = 30000;
    let t = Instant::now();
    for i in 0..n {
        e.act(PONG_ACTIONS[i % 6]);
        if e.game_over() {
            e.reset_game();
        }
    }
    println!(
        "act only: {:.0} frames/s",
        n as f64 / t.elapsed().as_secs_f64()
    );
    let t = Instant::now();
    for _ in 0..n {
        e.screen_rgb(&mut s);
    }
    println!(
        "getScreenRGB only: {:.0} calls/s",
        n as f64 / t.elapsed().as_secs_f64()
    );
    let mut r = [0u8; 128];
    let t = Instant::now();
    for _ in 0..n {
        e.ram(&mut r);
    }
    println!(
        "getRAM only: {:.0} calls/s",
        n as f64 / t.elapsed().as_secs_f64()
    );
}
