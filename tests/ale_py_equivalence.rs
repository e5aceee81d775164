//! Our ALE 0.6.0 binding against ale-py 0.12.1 (pinned), frame for frame: screen, RAM and
//! reward over 5 000 steps of a fixed action sequence, with a forced reset (and on Pong a game
//! over), for Pong and Boxing at seed 0 and at nonzero seeds.
//!
//! What the seed does there: without sticky actions neither ALE draws a random number that
//! reaches these two games' frames, so every seed plays the same frames for the same actions.
//! [`the_emulator_seed_changes_no_frame_of_pong_or_boxing`] shows it on both sides, so that a
//! match at a nonzero seed is read for what it is (the seeded emulator is the same game), not
//! as two generators drawing alike (they do not: see `tests/sticky_actions.rs`).
//!
//! On Boxing the state `loadROM` leaves differs between the two versions (RAM byte 0 is one
//! apart, and the first 1 200 steps with it); from the first `reset_game` on, they are
//! identical. Every episode of ours begins with `reset_game` (`AtariEnv::reset`), so Boxing is
//! compared from a reset before step 0; Pong is identical from `loadROM` itself.

mod common;
use common::py as common_py;

use seqattack::env::Game;
use seqattack::env::emulator::{Console, Emulator, RAM_LEN, SCREEN_RGB_LEN};
use seqattack::npy::{get, read_npz};

/// ale-py's trajectory of `game` at emulator seed `seed` with the actions of `action_seed`.
fn reference(game: Game, seed: i32, action_seed: u64, steps: usize) -> Arrays {
    let reset_first = if game == Game::Pong {
        ""
    } else {
        "--reset-first"
    };
    let dir = common_py::tmp(&format!("ale-{game}-{seed}-{action_seed}"));
    let out = dir.join("ref.npz");
    let summary = common_py::run_script(
        "ale_reference.py",
        &[
            "--game",
            &game.to_string(),
            "--steps",
            &steps.to_string(),
            "--seed",
            &seed.to_string(),
            "--action-seed",
            &action_seed.to_string(),
            "--reset-at",
            "1200",
            "--out",
            out.to_str().unwrap(),
            reset_first,
        ]
        .into_iter()
        .filter(|a| !a.is_empty())
        .collect::<Vec<_>>(),
    );
    println!("ale-py reference ({game}, seed {seed}): {}", summary.trim());
    let m = read_npz(&out).unwrap();
    std::fs::remove_dir_all(dir).ok();
    m
}

type Arrays = std::collections::HashMap<String, seqattack::npy::Array>;

#[test]
fn emulator_matches_ale_py_frame_for_frame() {
    let resets = compare(Game::Pong, 0, 5000);
    assert!(
        resets >= 2,
        "the sequence should include a forced reset and a game over"
    );
}

#[test]
fn emulator_matches_ale_py_at_nonzero_seeds_on_pong_and_boxing() {
    compare(Game::Pong, 5, 3000);
    compare(Game::Pong, 1_000_003, 2000);
    compare(Game::Boxing, 0, 2000);
    compare(Game::Boxing, 7, 3000);
}

/// Both sides play the same frames at emulator seeds 5 and 6 for the same actions (so the
/// nonzero-seed match above is one game, not one draw).
#[test]
fn the_emulator_seed_changes_no_frame_of_pong_or_boxing() {
    for game in [Game::Pong, Game::Boxing] {
        let (a, b) = (reference(game, 5, 5, 2000), reference(game, 6, 5, 2000));
        assert_eq!(
            get::<u8>(&a, "ram").unwrap().0,
            get::<u8>(&b, "ram").unwrap().0,
            "ale-py: {game} at seed 5 and 6"
        );
        let (ours5, ours6) = (trajectory(game, 5, &a), trajectory(game, 6, &a));
        assert!(ours5 == ours6, "ours: {game} at seed 5 and 6");
    }
}

/// Our RAM after each step of `m`'s actions and resets, at emulator seed `seed`.
fn trajectory(game: Game, seed: i32, m: &Arrays) -> Vec<u8> {
    let (minimal, _) = get::<i64>(m, "minimal_actions").unwrap();
    let (actions, _) = get::<i64>(m, "actions").unwrap();
    let (reset, _) = get::<u8>(m, "reset").unwrap();
    let mut emu = Emulator::new(game, seed).unwrap();
    let mut r = [0u8; RAM_LEN];
    let mut all = Vec::with_capacity(actions.len() * RAM_LEN);
    for i in 0..actions.len() {
        if reset[i] == 1 {
            emu.reset_game();
        }
        emu.act(minimal[actions[i] as usize] as i32);
        emu.ram(&mut r);
        all.extend_from_slice(&r);
    }
    all
}

/// Play ale-py's trajectory of `game` at `seed` on our emulator and compare every step;
/// returns the number of resets.
fn compare(game: Game, seed: i32, steps: usize) -> usize {
    let m = reference(game, seed, seed as u64, steps);
    let (minimal, _) = get::<i64>(&m, "minimal_actions").unwrap();
    match game {
        Game::Pong => assert_eq!(minimal, vec![0, 1, 3, 4, 11, 12]),
        _ => assert_eq!(minimal, (0..18).collect::<Vec<i64>>()),
    }
    let (actions, _) = get::<i64>(&m, "actions").unwrap();
    let (reset, _) = get::<u8>(&m, "reset").unwrap();
    let (reward, _) = get::<i32>(&m, "reward").unwrap();
    let (ram, _) = get::<u8>(&m, "ram").unwrap();
    let (crc, _) = get::<u32>(&m, "screen_crc").unwrap();
    let (fno, _) = get::<i64>(&m, "frame_number").unwrap();
    let (screens, _) = get::<u8>(&m, "screens").unwrap();
    let (screen_steps, _) = get::<i64>(&m, "screen_steps").unwrap();
    let (screen0, _) = get::<u8>(&m, "screen0").unwrap();
    let (ram0, _) = get::<u8>(&m, "ram0").unwrap();

    let mut emu = Emulator::new(game, seed).unwrap();
    let mut screen = vec![0u8; SCREEN_RGB_LEN];
    let mut r = [0u8; RAM_LEN];
    emu.screen_rgb(&mut screen);
    emu.ram(&mut r);
    if game == Game::Pong {
        assert_eq!(screen, screen0, "{game} seed {seed}: screen after loadROM");
        assert_eq!(&r[..], &ram0[..], "{game} seed {seed}: RAM after loadROM");
    }
    let (mut resets, mut total) = (0, 0);
    for i in 0..actions.len() {
        if reset[i] == 1 {
            assert!(
                i == 1200 || emu.game_over() || (i == 0 && game != Game::Pong),
                "{game} seed {seed}: ale-py reset at {i} without game over here"
            );
            emu.reset_game();
            resets += 1;
        }
        let rew = emu.act(minimal[actions[i] as usize] as i32);
        total += rew;
        emu.screen_rgb(&mut screen);
        emu.ram(&mut r);
        assert_eq!(rew, reward[i], "{game} seed {seed}: reward at step {i}");
        assert_eq!(
            &r[..],
            &ram[i * RAM_LEN..(i + 1) * RAM_LEN],
            "{game} seed {seed}: RAM at step {i}"
        );
        assert_eq!(
            crc32fast::hash(&screen),
            crc[i],
            "{game} seed {seed}: screen CRC at step {i}"
        );
        assert_eq!(
            emu.episode_frame_number(),
            fno[i],
            "{game} seed {seed}: frame number at step {i}"
        );
        if let Some(k) = screen_steps.iter().position(|&s| s == i as i64) {
            assert_eq!(
                screen,
                screens[k * SCREEN_RGB_LEN..(k + 1) * SCREEN_RGB_LEN],
                "{game} seed {seed}: screen at step {i}"
            );
        }
    }
    println!(
        "{game} seed {seed}: identical over {} steps, {resets} resets, total reward {total}",
        actions.len()
    );
    assert!(
        resets >= if game == Game::Pong { 1 } else { 2 },
        "the forced resets are missing"
    );
    resets
}
