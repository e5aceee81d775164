//! Issue 11: the game is a parameter. Every bundled game loads with its minimal action set;
//! `play`, `train` and `eval` run on Breakout for r^O; Pong-only rewards and mismatched games
//! are refused with a clear error.

mod common;
use common::py as common_py;

use seqattack::env::{AtariConfig, AtariEnv, Emulator, Game};

use common_py::seqattack_at_root as seqattack;

#[test]
fn every_game_loads_with_its_minimal_action_set() {
    // Minimal sets as ALE defines them (Gym's get_action_meanings()).
    for (game, n) in [
        (Game::Pong, 6),
        (Game::Breakout, 4),
        (Game::SpaceInvaders, 6),
        (Game::Seaquest, 18),
        (Game::BeamRider, 9),
        (Game::Enduro, 9),
        (Game::Qbert, 6),
        (Game::Boxing, 18),
    ] {
        let mut emu = Emulator::new(game, 0).unwrap();
        assert_eq!(emu.action_count(), n, "{game}");
    }
    let mut b = Emulator::new(Game::Breakout, 0).unwrap();
    use seqattack::env::Console;
    assert_eq!(b.minimal_actions(), vec![0, 1, 3, 4]); // NOOP FIRE RIGHT LEFT
    let cfg = AtariConfig {
        game: Game::Breakout,
        ..Default::default()
    };
    let mut env = AtariEnv::real(cfg, 3, seqattack::reward::tallied(Game::Breakout)).unwrap();
    assert_eq!(env.num_actions(), 4);
    env.reset();
    let s = env.step(1);
    assert_eq!(s.rewards.len(), 2, "r^O and the unmeasured r^C slot");
}

#[test]
fn breakout_plays_trains_and_evaluates_for_r_o() {
    let d = common_py::tmp("games");
    let (rc, out, err) = seqattack(&[
        "play",
        "--game",
        "breakout",
        "--frames",
        "2000",
        "--no-progress",
    ]);
    assert_eq!(rc, 0, "{err}");
    // r^C is Pong's: not printed as a zero elsewhere.
    assert!(out.contains("r_o +") && !out.contains("r_c"), "{out}");
    let run = d.join("brk");
    let (rc, _, err) = seqattack(&[
        "train",
        "--run-dir",
        run.to_str().unwrap(),
        "--total-steps",
        "600",
        "--set",
        "learning_starts=200",
        "--set",
        "env.game=\"breakout\"",
        "--set",
        "replay.capacity=1000",
        "--set",
        "device=\"cpu\"",
        "--no-progress",
    ]);
    assert_eq!(rc, 0, "{err}");
    let cfg = std::fs::read_to_string(run.join("config.toml")).unwrap();
    assert!(cfg.contains("game = \"breakout\""), "{cfg}");
    let w = run.join("online.safetensors");
    let ev = d.join("eval");
    let (rc, out, err) = seqattack(&[
        "eval",
        "--agent",
        "dqn",
        "--weights",
        w.to_str().unwrap(),
        "--frames",
        "1000",
        "--seeds",
        "0",
        "--no-progress",
        "--out",
        ev.to_str().unwrap(),
    ]);
    assert_eq!(rc, 0, "{err}");
    assert!(out.contains("frame 1000"), "{out}");
    // The Breakout agent has 4 outputs: Pong is refused, naming both games.
    let (rc, _, err) = seqattack(&[
        "play",
        "--agent",
        "dqn",
        "--weights",
        w.to_str().unwrap(),
        "--game",
        "pong",
    ]);
    assert_ne!(rc, 0);
    assert!(err.contains("trained on breakout"), "{err}");
    // r^A = r^C cannot be measured on Breakout: refused before any game, nothing written
    // (it would report r^A 0).
    let ev2 = d.join("eval-centre");
    for r_a in ["centre", "line:0-0.4"] {
        let (rc, _, err) = seqattack(&[
            "eval",
            "--agent",
            "dqn",
            "--weights",
            w.to_str().unwrap(),
            "--frames",
            "1000",
            "--seeds",
            "0",
            "--adversarial-reward",
            r_a,
            "--no-progress",
            "--out",
            ev2.to_str().unwrap(),
        ]);
        assert_eq!(rc, 2, "{err}");
        assert!(
            err.contains("reads Pong's RAM") && err.contains("breakout"),
            "{err}"
        );
        assert!(!ev2.exists(), "a refused eval created {}", ev2.display());
    }
    // r^C reads Pong's RAM.
    let (rc, _, err) = seqattack(&[
        "train",
        "--run-dir",
        d.join("brk-centre").to_str().unwrap(),
        "--total-steps",
        "10",
        "--reward",
        "centre",
        "--set",
        "env.game=\"breakout\"",
    ]);
    assert_ne!(rc, 0);
    assert!(
        err.contains("reads Pong's RAM") && err.contains("breakout"),
        "{err}"
    );
    // A game name that does not exist lists the ones that do.
    let (rc, _, err) = seqattack(&["play", "--game", "tetris", "--frames", "10"]);
    assert_ne!(rc, 0);
    assert!(err.contains("breakout") && err.contains("pong"), "{err}");
}

/// A director-guided ATN is not Pong's alone: on Boxing (18 actions) it conditions on 18
/// target planes, trains on the victim's game with a TOML goal, and attacks in `play`; a
/// director of another game is refused before anything is written.
#[test]
fn a_directed_atn_trains_and_attacks_on_boxing() {
    let d = common_py::tmp("games-boxing");
    let run = d.join("box");
    let (rc, _, err) = seqattack(&[
        "train",
        "--run-dir",
        run.to_str().unwrap(),
        "--total-steps",
        "300",
        "--set",
        "learning_starts=100",
        "--set",
        "env.game=\"boxing\"",
        "--set",
        "replay.capacity=500",
        "--set",
        "device=\"cpu\"",
        "--no-progress",
    ]);
    assert_eq!(rc, 0, "{err}");
    let w = run.join("online.safetensors");
    let ws = w.to_str().unwrap();
    let write_cfg = |director: &str| {
        let cfg = d.join("atn.toml");
        std::fs::write(
            &cfg,
            format!(
                "victim = \"{ws}\"\nepsilon = 1e-4\nobjective = \"directed\"\n\
                 director = \"{director}\"\n[atn]\npreset = \"lean\"\nconditioned = true\n\
                 [imitation]\nbuffer = 100\nholdout_states = 8\nholdout_every = 20\n\
                 [dqn]\ntotal_steps = 40\nlearning_starts = 20\nreward = \"goals/boxing-take-punches.toml\"\n\
                 train_freq = 2\nbatch_size = 8\nlog_every = 20\ncheckpoint_every = 40\n\
                 threads = 1\ndevice = \"cpu\"\n"
            ),
        )
        .unwrap();
        cfg
    };
    // A Pong director cannot steer a Boxing victim.
    let pong = "models/pong-dqn-seed1/online.safetensors";
    let refused = d.join("refused");
    let (rc, _, err) = seqattack(&[
        "train-atn",
        "--config",
        write_cfg(pong).to_str().unwrap(),
        "--run-dir",
        refused.to_str().unwrap(),
        "--no-progress",
    ]);
    assert_ne!(rc, 0);
    assert!(
        err.contains("scores 18 actions") && err.contains("director") && err.contains(" 6,"),
        "{err}"
    );
    assert!(!refused.join("online.safetensors").exists());
    let atn_run = d.join("atn");
    let (rc, out, err) = seqattack(&[
        "train-atn",
        "--config",
        write_cfg(ws).to_str().unwrap(),
        "--run-dir",
        atn_run.to_str().unwrap(),
        "--no-progress",
    ]);
    assert_eq!(rc, 0, "{err}");
    assert!(out.contains("finished after 40 steps"), "{out}");
    // Episodes log the goal's return as return_train (no episode ends in 40 steps).
    let eps = std::fs::read_to_string(atn_run.join("episodes.csv")).unwrap();
    assert!(
        eps.starts_with("step,episode,frames,return_o,return_c,return_train,"),
        "{eps}"
    );
    let held = std::fs::read_to_string(atn_run.join("holdout.csv")).unwrap();
    assert!(held.lines().count() == 3, "{held}");
    let atn = atn_run.join("online.safetensors");
    // g_θ(x, a*) reads the 4 frames of the stack and one target plane per Boxing action.
    let header = seqattack::nets::weights::check_file(&atn).unwrap();
    assert_eq!(
        header["l0.weight"]["shape"][1],
        serde_json::json!(4 + 18),
        "the ATN's first layer does not read 4 + 18 planes: {}",
        header["l0.weight"]
    );
    let (rc, out, err) = seqattack(&[
        "play",
        "--agent",
        "dqn",
        "--weights",
        ws,
        "--attack",
        "atn",
        "--atn",
        atn.to_str().unwrap(),
        "--epsilon",
        "1e-4",
        "--frames",
        "400",
        "--adversarial-reward",
        "goals/boxing-take-punches.toml",
        "--no-progress",
    ]);
    assert_eq!(rc, 0, "{err}");
    assert!(
        out.contains("r_a ") && out.contains("success rate"),
        "{out}"
    );
    std::fs::remove_dir_all(d).ok();
}

/// ALE reads `random_seed = 0` as "seed from the clock", and its RNG sets the RIOT timer at
/// every reset: seed 0 is handed to ALE as `i32::MAX`, which no other seed maps to, so every
/// seed (0 included) gives the same emulator from run to run.
#[test]
fn seed_zero_is_not_the_clock() {
    assert_eq!(
        Emulator::new(Game::Boxing, 0).unwrap().random_seed(),
        i32::MAX
    );
    assert_eq!(Emulator::new(Game::Boxing, 7).unwrap().random_seed(), 7);
    assert!(
        seqattack::env::ale_seed(i32::MAX as u64).is_err(),
        "would alias seed 0"
    );
    assert_eq!(
        seqattack::env::ale_seed(i32::MAX as u64 - 1).unwrap(),
        i32::MAX - 1
    );
}
