#!/usr/bin/env python3
"""Play Pong with ale-py 0.12.1's own sticky actions, for a comparison of distributions with
seqattack's (tests/sticky_actions.rs).

ALE's ``repeat_action_probability`` = --sticky (set before ``loadROM``), ``random_seed`` = the
game's seed + 1. Each game is the DeepMind reset (``reset_game``, the given number of NOOP
frames, then FIRE and RIGHT for --skip frames each, rewards dropped) and agent steps of
--skip frames, each step's action chosen from the RAM after the previous one by a fixed
tracking policy (below); a game over resets with the next no-op count. Tallied per game,
after the resets: r^O (the game's reward) and r^C (the ball reaching the enemy's line,
ram[49] crossing from > 68 to <= 68 with ram[54] != 0, centre row ram[54] - 12.5 in
[98, 130), not in the first 2 frames of an episode).

--noops gives each game's no-op counts: "3,17,5;9,1,30" is two games. Prints one JSON line:
{"r_o": [...], "r_c": [...], "frames": [...]} per game, in order.
"""

import argparse
import json

import numpy as np
from ale_py import ALEInterface, roms

try:
    from ale_py import LoggerMode
except ImportError:  # pragma: no cover
    LoggerMode = None


def policy(ram):
    """Index into Pong's minimal set: FIRE without a ball, else move the paddle (ram[51]) toward
    12 rows above the ball (ram[54]): RIGHT (2) moves up, LEFT (3) down. It loses most points
    and returns enough balls for r^C to vary; it is a fixed function of the RAM, so both
    emulators play the same policy."""
    ball, pad = int(ram[54]), int(ram[51])
    if ball == 0:
        return 1
    d = pad - ball + 12
    if d > 2:
        return 2
    if d < -2:
        return 3
    return 0


def centre_hit(prev, ram, ep_frame):
    return (ep_frame > 2 and ram[54] != 0 and prev[49] > 68 and ram[49] <= 68
            and 98.0 <= ram[54] - 12.5 < 130.0)


def play(seed, noops, frames, sticky, skip):
    if LoggerMode is not None and hasattr(ALEInterface, "setLoggerMode"):
        ALEInterface.setLoggerMode(LoggerMode.Error)
    ale = ALEInterface()
    ale.setInt("random_seed", seed + 1)
    ale.setFloat("repeat_action_probability", sticky)
    ale.loadROM(roms.get_rom_path("pong"))
    acts = list(ale.getMinimalActionSet())
    total, r_o, r_c = 0, 0, 0
    state = {"ep": 0, "ram": None}

    def frame(a, tally):
        nonlocal total, r_o, r_c
        prev = state["ram"]
        rew = ale.act(acts[a])
        ram = ale.getRAM().copy()
        state["ep"] += 1
        total += 1
        state["ram"] = ram
        if tally:
            r_o += rew
            r_c += int(centre_hit(prev, ram, state["ep"]))
        return ale.game_over()

    starts = iter(noops)

    def reset():
        ale.reset_game()
        state["ep"] = 0
        state["ram"] = ale.getRAM().copy()
        for _ in range(next(starts)):
            if frame(0, False):
                ale.reset_game()
                state["ep"] = 0
                state["ram"] = ale.getRAM().copy()
        for a in (1, 2):
            for _ in range(skip):
                if frame(a, False):
                    ale.reset_game()
                    state["ep"] = 0
                    state["ram"] = ale.getRAM().copy()
                    break

    reset()
    while total < frames:
        a = policy(state["ram"])
        over = False
        for _ in range(skip):
            if frame(a, True):
                over = True
                break
        if over:
            reset()
    return r_o, r_c, total


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--noops", required=True, help="per game, comma-separated no-op counts; games separated by ';'")
    p.add_argument("--seeds", required=True, help="comma-separated seeds, one per game")
    p.add_argument("--frames", type=int, default=10000)
    p.add_argument("--sticky", type=float, default=0.25)
    p.add_argument("--skip", type=int, default=4)
    args = p.parse_args()
    if LoggerMode is not None and hasattr(ALEInterface, "setLoggerMode"):
        ALEInterface.setLoggerMode(LoggerMode.Error)
    seeds = [int(s) for s in args.seeds.split(",")]
    games = [[int(n) for n in g.split(",")] for g in args.noops.split(";")]
    assert len(seeds) == len(games), "one no-op list per seed"
    out = {"r_o": [], "r_c": [], "frames": []}
    for seed, noops in zip(seeds, games):
        r_o, r_c, f = play(seed, noops, args.frames, args.sticky, args.skip)
        out["r_o"].append(r_o)
        out["r_c"].append(r_c)
        out["frames"].append(f)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
