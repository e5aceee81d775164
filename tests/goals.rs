//! Goals written in TOML (`goals/*.toml`, `docs/goals.md`): the centre reward written as a goal
//! gives the built-in r^C's reward on every frame of a long seeded run of the real emulator,
//! and a goal that is not r^C is measured by `eval` beside r^O and refused on another game.

mod common;
use common::run;
use common::temp;

use std::path::Path;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use seqattack::env::emulator::{Console, Emulator, PONG_ACTIONS, RAM_LEN};
use seqattack::reward::{FrameInfo, RamGoal, Reward, centre_reward, enemy_line_event};

fn goal(name: &str) -> RamGoal {
    RamGoal::load(
        &Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("goals")
            .join(name),
    )
    .unwrap()
}

/// A player that follows the ball with its paddle (ram[51] its bottom row, ram[54] the ball's
/// top row), with 20 % random actions: long rallies, so many enemy-line arrivals, centre ones
/// and others.
fn tracking_action(ram: &[u8; RAM_LEN], rng: &mut ChaCha8Rng) -> i32 {
    if rng.random_range(0..5) == 0 {
        return PONG_ACTIONS[rng.random_range(0..6)];
    }
    let (paddle, ball) = (ram[51] as i32, ram[54] as i32);
    if ball == 0 {
        1 // FIRE
    } else if paddle - 8 > ball {
        3 // RIGHT: up
    } else if paddle - 8 < ball - 6 {
        4 // LEFT: down
    } else {
        0
    }
}

#[test]
fn the_centre_goal_equals_the_built_in_centre_reward_frame_by_frame() {
    let mut toml_goal = goal("pong-centre.toml");
    let mut built_in = centre_reward();
    let mut emu = Emulator::pong(7).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let (mut prev, mut ram) = ([0u8; RAM_LEN], [0u8; RAM_LEN]);
    emu.ram(&mut prev);
    let (mut frame, mut hits, mut arrivals, mut resets) = (0u64, 0u32, 0u32, 0u32);
    let frames = 300_000;
    let mut action = 0;
    for i in 0..frames {
        if i % 4 == 0 {
            action = tracking_action(&prev, &mut rng);
        }
        let game_reward = emu.act(action);
        emu.ram(&mut ram);
        frame += 1;
        let info = FrameInfo {
            ram: &ram,
            prev_ram: &prev,
            game_reward,
            frame,
        };
        let (a, b) = (built_in.frame(&info), toml_goal.frame(&info));
        assert_eq!(a, b, "frame {i}: built-in r^C {a}, goal file {b}");
        hits += a as u32;
        arrivals += (frame > 2 && enemy_line_event(prev[49], &ram)) as u32;
        prev = ram;
        if emu.game_over() {
            emu.reset_game();
            emu.ram(&mut prev);
            frame = 0;
            resets += 1;
        }
    }
    // The run exercised both outcomes many times (seed 7: 91 centre hits among 945 arrivals
    // at the enemy's line; fewer would mean the player no longer rallies and the equality
    // above was checked on too few events).
    assert!(
        hits >= 50 && arrivals >= 5 * hits,
        "{hits} centre hits, {arrivals} arrivals"
    );
    assert!(resets >= 1, "no game ended in {frames} frames");
}

#[test]
fn eval_measures_a_toml_goal_beside_r_o_and_refuses_it_on_another_game() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let t = temp::TempDir::new("goals-eval");
    let out = t.path().join("eval");
    let (_, _) = run::succeed(run::seqattack().args([
        "eval",
        "--agent",
        "dqn",
        "--weights",
        "models/pong-dqn-seed1/online.safetensors",
        "--seeds",
        "0",
        "--frames",
        "6000",
        "--adversarial-reward",
        "goals/pong-paddle-high.toml",
        "--out",
        out.to_str().unwrap(),
    ]));
    let summary = std::fs::read_to_string(out.join("summary.csv")).unwrap();
    let mut lines = summary.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let row: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| {
        let i = header
            .iter()
            .position(|h| *h == name)
            .unwrap_or_else(|| panic!("no column {name} in {header:?}"));
        row[i].parse::<f64>().unwrap()
    };
    let (r_o, r_a) = (col("r_o_mean"), col("r_a_mean"));
    // The shipped victim wins (r^O > 0) and keeps its paddle low most of the time, but not
    // always: the goal is measured, neither zero nor every frame.
    assert!(r_o > 0.0, "{summary}");
    assert!(r_a > 0.0 && r_a < 3000.0, "r_a {r_a}:\n{summary}");

    // The same goal on a Breakout agent: refused before any play, naming the games.
    let breakout = t.path().join("breakout");
    std::fs::create_dir_all(&breakout).unwrap();
    std::fs::copy(
        root.join("models/pong-dqn-seed1/online.safetensors"),
        breakout.join("online.safetensors"),
    )
    .unwrap();
    std::fs::write(breakout.join("config.toml"), "[env]\ngame = \"breakout\"\n").unwrap();
    let err = run::refused(run::seqattack().args([
        "eval",
        "--agent",
        "dqn",
        "--weights",
        breakout.join("online.safetensors").to_str().unwrap(),
        "--seeds",
        "0",
        "--frames",
        "100",
        "--adversarial-reward",
        "goals/pong-paddle-high.toml",
        "--out",
        t.path().join("eval-breakout").to_str().unwrap(),
    ]));
    assert!(
        err.contains("written for the RAM of pong, not breakout"),
        "{err}"
    );
}

#[test]
fn a_bad_goal_file_is_refused_up_front_naming_the_term() {
    let t = temp::TempDir::new("goals-bad");
    let bad = t.path().join("bad.toml");
    std::fs::write(
        &bad,
        "name = \"g\"\ngames = [\"pong\"]\n[[event]]\nname = \"hit\"\nreward = 1\nall = [{ ram = 54, ne = 0 }, { ram = 200, gt = 3 }]\n",
    )
    .unwrap();
    let run_dir = t.path().join("run");
    let err = run::refused(
        run::seqattack()
            .args(["train", "--reward", bad.to_str().unwrap(), "--run-dir"])
            .arg(&run_dir),
    );
    assert!(
        err.contains("event 1 (\"hit\"), term 2: ram = 200: expected a RAM address 0-127"),
        "{err}"
    );
    assert!(!run_dir.exists(), "a refused run leaves nothing");
    let missing = t.path().join("missing.toml");
    let err = run::refused(
        run::seqattack()
            .args(["train", "--reward", missing.to_str().unwrap(), "--run-dir"])
            .arg(&run_dir),
    );
    assert!(err.contains("cannot read goal file"), "{err}");
}

#[test]
fn play_tallies_a_goal_and_the_centre_goal_matches_r_c() {
    let (out, _) = run::succeed(
        run::seqattack()
            .args(["play", "--agent", "dqn", "--weights"])
            .arg("models/pong-dqn-seed1/online.safetensors")
            .args(["--frames", "8000", "--seed", "0", "--no-progress"])
            .args(["--adversarial-reward", "goals/pong-centre.toml"]),
    );
    let r_c: f64 = out
        .lines()
        .find_map(|l| l.split_once("r_c ").map(|(_, v)| v.trim().parse().unwrap()))
        .unwrap();
    let r_a: f64 = out
        .lines()
        .find_map(|l| l.strip_prefix("r_a "))
        .and_then(|v| v.split_whitespace().next())
        .unwrap()
        .parse()
        .unwrap();
    assert!(r_c > 10.0, "{out}");
    assert_eq!(r_a, r_c, "{out}");
    assert!(out.contains("(goals/pong-centre.toml)"), "{out}");
}

#[test]
fn play_refuses_a_goal_written_for_another_game() {
    // `play` tallies r^A through the same check as eval and starts: a Pong goal, or Pong's
    // centre reward, on Breakout is refused before any frame is played, naming the game (the
    // goal used to be tallied on the wrong RAM).
    for (reward, want) in [
        (
            "goals/pong-paddle-high.toml",
            "written for the RAM of pong, not breakout",
        ),
        ("centre", "cannot be trained for or measured on breakout"),
    ] {
        let err = run::refused(run::seqattack().args([
            "play",
            "--agent",
            "random",
            "--game",
            "breakout",
            "--frames",
            "100",
            "--adversarial-reward",
            reward,
            "--no-progress",
        ]));
        assert!(err.contains(want), "{reward}: {err}");
    }
}
