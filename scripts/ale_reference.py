#!/usr/bin/env python3
"""Record a raw ALE trajectory (Pong by default, or --game) with ale-py, for a bit-exact
comparison with the Rust ALE 0.6 binding.

Setup: ``ALEInterface`` with logger mode Error, ``random_seed`` = --seed,
``repeat_action_probability`` = 0 (set before ``loadROM``), the game's ROM shipped with ale-py.
Actions are indices into the minimal action set drawn from
``np.random.default_rng(action_seed).integers(0, len(minimal), steps)`` (``action_seed``
defaults to ``seed``; giving it apart shows what the emulator's seed alone changes).

For each step i: if ``i == reset_at``, ``ale.game_over()`` or (with --reset-first) ``i == 0``, call ``reset_game()`` and set
``reset[i] = 1``; then ``reward = ale.act(minimal_actions[actions[i]])`` and record the state
*after* the action.

Arrays written (np.savez, uncompressed):
    minimal_actions int64  (A,)          ALE action ids of the minimal set (Pong: 0 1 3 4 11 12)
    actions         int64  (steps,)      index into minimal_actions used at step i
    reset           uint8  (steps,)      1 where reset_game() was called before step i's act
    reward          int32  (steps,)      act() return value
    ram             uint8  (steps, 128)  getRAM() after step i
    screen_crc      uint32 (steps,)      zlib.crc32 of getScreenRGB() bytes (C-order HxWx3)
    frame_number    int64  (steps,)      getEpisodeFrameNumber() after step i
    screens         uint8  (K, 210, 160, 3)  full RGB screen after every 100th step
    screen_steps    int64  (K,)          the step indices of ``screens`` (0, 100, 200, ...)
    screen0         uint8  (210, 160, 3) RGB screen right after loadROM, before any step
    ram0            uint8  (128,)        RAM right after loadROM
    seed, reset_at  int64  (1,)          the arguments used
Prints a one-line JSON summary to stdout.
"""

import argparse
import json
import zlib

import numpy as np
from ale_py import ALEInterface, roms

try:
    from ale_py import LoggerMode
except ImportError:  # pragma: no cover
    LoggerMode = None


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--steps", type=int, default=2500, help="number of act() calls (default 2500)")
    p.add_argument("--seed", type=int, default=0, help="ALE random_seed and action RNG seed (default 0)")
    p.add_argument("--reset-at", type=int, default=1200,
                   help="step index at which reset_game() is forced (default 1200; -1 = never)")
    p.add_argument("--reset-first", action="store_true",
                   help="also call reset_game() before step 0 (where every episode of ours begins)")
    p.add_argument("--screen-every", type=int, default=100,
                   help="store the full RGB screen every this many steps (default 100)")
    p.add_argument("--action-seed", type=int, default=None,
                   help="seed of the action sequence (default: --seed)")
    p.add_argument("--game", default="pong", help="ROM name in ale-py's roms (default pong)")
    p.add_argument("--out", required=True, help="output .npz path")
    args = p.parse_args()

    if LoggerMode is not None and hasattr(ALEInterface, "setLoggerMode"):
        ALEInterface.setLoggerMode(LoggerMode.Error)
    ale = ALEInterface()
    ale.setInt("random_seed", args.seed)
    ale.setFloat("repeat_action_probability", 0.0)
    ale.loadROM(roms.get_rom_path(args.game))

    minimal = np.asarray([int(a.value) for a in ale.getMinimalActionSet()], dtype=np.int64)
    if args.game == "pong" and minimal.tolist() != [0, 1, 3, 4, 11, 12]:
        import sys
        print(f"warning: unexpected minimal action set {minimal.tolist()}", file=sys.stderr)
    screen0 = ale.getScreenRGB().copy()
    ram0 = ale.getRAM().copy()

    n = args.steps
    actions = np.random.default_rng(
        args.seed if args.action_seed is None else args.action_seed).integers(0, len(minimal), n).astype(np.int64)
    reset = np.zeros(n, dtype=np.uint8)
    reward = np.zeros(n, dtype=np.int32)
    ram = np.zeros((n, 128), dtype=np.uint8)
    crc = np.zeros(n, dtype=np.uint32)
    frame_number = np.zeros(n, dtype=np.int64)
    screens, screen_steps = [], []
    # The ALE Action enum is what act() takes in ale-py >= 0.9.
    action_objs = list(ale.getMinimalActionSet())

    for i in range(n):
        if i == args.reset_at or ale.game_over() or (i == 0 and args.reset_first):
            ale.reset_game()
            reset[i] = 1
        reward[i] = ale.act(action_objs[actions[i]])
        scr = ale.getScreenRGB()
        ram[i] = ale.getRAM()
        crc[i] = zlib.crc32(np.ascontiguousarray(scr).tobytes()) & 0xFFFFFFFF
        frame_number[i] = ale.getEpisodeFrameNumber()
        if i % args.screen_every == 0:
            screens.append(scr.copy())
            screen_steps.append(i)

    np.savez(args.out,
             minimal_actions=minimal, actions=actions, reset=reset, reward=reward, ram=ram,
             screen_crc=crc, frame_number=frame_number,
             screens=np.stack(screens).astype(np.uint8),
             screen_steps=np.asarray(screen_steps, dtype=np.int64),
             screen0=screen0.astype(np.uint8), ram0=ram0.astype(np.uint8),
             seed=np.asarray([args.seed], dtype=np.int64),
             reset_at=np.asarray([args.reset_at], dtype=np.int64))
    print(json.dumps({"steps": n, "total_reward": int(reward.sum()),
                      "resets": int(reset.sum()), "reset_steps": np.flatnonzero(reset).tolist(),
                      "minimal_actions": minimal.tolist(),
                      "points_agent": int((reward > 0).sum()), "points_enemy": int((reward < 0).sum())}))


if __name__ == "__main__":
    main()
