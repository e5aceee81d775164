//! The palette screen path (issue 12): ALE's palette-indexed screen through one table lookup
//! per pixel gives exactly the frames of the RGB path (getScreenRGB, RGB max-pool, OpenCV grey,
//! INTER_AREA), on real games, across resets and across snapshots written by either path (a
//! restored environment continues as the original that kept running).

mod common;

use rand::{RngExt, SeedableRng};
use seqattack::env::game::Game;
use seqattack::env::{AtariConfig, AtariEnv, OBS_LEN, STACK};

fn envs(game: Game, seed: u64) -> (AtariEnv, AtariEnv) {
    let cfg = AtariConfig {
        game,
        fire_reset: game.is_pong(),
        ..Default::default()
    };
    let fast = AtariEnv::real(cfg.clone(), seed, seqattack::reward::tallied(game)).unwrap();
    let rgb = AtariEnv::real(cfg, seed, seqattack::reward::tallied(game))
        .unwrap()
        .rgb_path();
    assert!(fast.palette_path() && !rgb.palette_path());
    (fast, rgb)
}

/// Play both with the same random actions; every observation, screen and reward equal.
fn lockstep(a: &mut AtariEnv, b: &mut AtariEnv, steps: usize, seed: u64) -> usize {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let (mut oa, mut ob) = (vec![0u8; STACK * OBS_LEN], vec![0u8; STACK * OBS_LEN]);
    let mut episodes = 0;
    for step in 0..steps {
        let act = rng.random_range(0..a.num_actions());
        let (sa, sb) = (a.step(act), b.step(act));
        assert_eq!(sa.rewards, sb.rewards, "step {step}");
        a.observation(&mut oa);
        b.observation(&mut ob);
        assert!(oa == ob, "observations differ at step {step}");
        if step % 97 == 0 {
            assert!(a.screen() == b.screen(), "screens differ at step {step}");
        }
        if sa.done() {
            assert!(sb.done());
            a.reset();
            b.reset();
            episodes += 1;
        }
    }
    episodes
}

#[test]
fn palette_path_equals_rgb_path_on_pong_and_breakout() {
    for (game, steps) in [(Game::Pong, 4000), (Game::Breakout, 1500)] {
        let (mut a, mut b) = envs(game, 7);
        a.reset();
        b.reset();
        let episodes = lockstep(&mut a, &mut b, steps, 1);
        println!("{game}: {steps} steps, {episodes} episodes, identical");
    }
}

#[test]
fn snapshots_cross_between_the_paths() {
    let d = common::temp::TempDir::new("screen");
    let (mut a, mut b) = envs(Game::Pong, 3);
    a.reset();
    b.reset();
    lockstep(&mut a, &mut b, 500, 2);
    // A snapshot from each path, restored into the other path's fresh environment.
    a.save_snapshot(&d.join("fast.npz")).unwrap();
    b.save_snapshot(&d.join("rgb.npz")).unwrap();
    let (mut fa, _) = envs(Game::Pong, 99);
    let (_, mut rb) = envs(Game::Pong, 98);
    fa.load_snapshot(&d.join("rgb.npz")).unwrap();
    rb.load_snapshot(&d.join("fast.npz")).unwrap();
    // Each restored environment goes on exactly as the original that kept running: the
    // originals and the restored ones, the same 800 actions, every step compared.
    let mut originals = (a, b);
    lockstep(&mut originals.0, &mut fa, 800, 5);
    lockstep(&mut originals.1, &mut rb, 800, 5);
    std::fs::remove_dir_all(d).ok();
}
