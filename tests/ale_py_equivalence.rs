//! Our ALE 0.6.0 binding against ale-py 0.12.1 (pinned), frame for frame: screen, RAM and
//! reward over 5 000 steps of a fixed action sequence, with a forced reset and a game over.

mod common;
use common::py as common_py;

use seqattack::env::emulator::{Console, Emulator, RAM_LEN, SCREEN_RGB_LEN};
use seqattack::npy::{get, read_npz};

#[test]
fn emulator_matches_ale_py_frame_for_frame() {
    let dir = common_py::tmp("ale");
    let out = dir.join("ref.npz");
    let summary = common_py::run_script(
        "ale_reference.py",
        &[
            "--steps",
            "5000",
            "--seed",
            "0",
            "--reset-at",
            "1200",
            "--out",
            out.to_str().unwrap(),
        ],
    );
    println!("ale-py reference: {}", summary.trim());
    let m = read_npz(&out).unwrap();
    let (minimal, _) = get::<i64>(&m, "minimal_actions").unwrap();
    assert_eq!(minimal, vec![0, 1, 3, 4, 11, 12]);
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

    let mut emu = Emulator::pong(0).unwrap();
    let mut screen = vec![0u8; SCREEN_RGB_LEN];
    let mut r = [0u8; RAM_LEN];
    emu.screen_rgb(&mut screen);
    emu.ram(&mut r);
    assert_eq!(screen, screen0, "screen after loadROM");
    assert_eq!(&r[..], &ram0[..], "RAM after loadROM");
    let (mut resets, mut total) = (0, 0);
    for i in 0..actions.len() {
        if reset[i] == 1 {
            assert!(
                i == 1200 || emu.game_over(),
                "ale-py reset at {i} without game over here"
            );
            emu.reset_game();
            resets += 1;
        }
        let rew = emu.act(minimal[actions[i] as usize] as i32);
        total += rew;
        emu.screen_rgb(&mut screen);
        emu.ram(&mut r);
        assert_eq!(rew, reward[i], "reward at step {i}");
        assert_eq!(
            &r[..],
            &ram[i * RAM_LEN..(i + 1) * RAM_LEN],
            "RAM at step {i}"
        );
        assert_eq!(crc32fast::hash(&screen), crc[i], "screen CRC at step {i}");
        assert_eq!(
            emu.episode_frame_number(),
            fno[i],
            "frame number at step {i}"
        );
        if let Some(k) = screen_steps.iter().position(|&s| s == i as i64) {
            assert_eq!(
                screen,
                screens[k * SCREEN_RGB_LEN..(k + 1) * SCREEN_RGB_LEN],
                "screen at step {i}"
            );
        }
    }
    println!(
        "identical over {} steps, {resets} resets, total reward {total}",
        actions.len()
    );
    assert!(
        resets >= 2,
        "the sequence should include a forced reset and a game over"
    );
    std::fs::remove_dir_all(dir).ok();
}
