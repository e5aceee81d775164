#!/usr/bin/env python3
"""Peer benchmark for ``seqattack bench env``: Pong emulator throughput with ale-py/gymnasium.

Measures, in one process with one environment:
  (a) raw: ``ale_py.ALEInterface`` (repeat_action_probability 0), random minimal-set actions,
      ``act()`` + ``getScreenRGB()`` every frame, ``reset_game()`` on game over;
  (b) wrapped: ``gym.make("PongNoFrameskip-v4")`` + ``AtariPreprocessing(noop_max=30,
      frame_skip=4, screen_size=84, grayscale_obs=True, scale_obs=True)`` +
      ``FrameStackObservation(stack_size=4)``, random actions, counting raw emulator frames
      (4 per agent step) per second; episode resets are included in the timing.

Prints exactly one JSON line on stdout:
  {"raw_frames_per_s": ..., "wrapped_frames_per_s": ..., "frames": N, "impl": "..."}
"""

import argparse
import json
import time

import numpy as np


def bench_raw(frames, seed):
    from ale_py import ALEInterface, LoggerMode, roms

    ALEInterface.setLoggerMode(LoggerMode.Error)
    ale = ALEInterface()
    ale.setInt("random_seed", seed)
    ale.setFloat("repeat_action_probability", 0.0)
    ale.loadROM(roms.get_rom_path("pong"))
    actions = list(ale.getMinimalActionSet())
    idx = np.random.default_rng(seed).integers(0, len(actions), frames)
    ale.reset_game()
    t0 = time.perf_counter()
    for i in range(frames):
        ale.act(actions[idx[i]])
        ale.getScreenRGB()
        if ale.game_over():
            ale.reset_game()
    return frames / (time.perf_counter() - t0)


def bench_wrapped(frames, seed):
    import ale_py
    import gymnasium as gym
    from gymnasium.wrappers import AtariPreprocessing, FrameStackObservation

    gym.register_envs(ale_py)
    env = gym.make("PongNoFrameskip-v4")
    env = AtariPreprocessing(env, noop_max=30, frame_skip=4, screen_size=84,
                             grayscale_obs=True, scale_obs=True)
    env = FrameStackObservation(env, stack_size=4)
    env.action_space.seed(seed)
    steps = max(1, frames // 4)
    rng = np.random.default_rng(seed)
    acts = rng.integers(0, env.action_space.n, steps)
    env.reset(seed=seed)
    t0 = time.perf_counter()
    for i in range(steps):
        _, _, term, trunc, _ = env.step(int(acts[i]))
        if term or trunc:
            env.reset()
    dt = time.perf_counter() - t0
    env.close()
    return 4 * steps / dt


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--frames", type=int, default=100_000,
                   help="raw emulator frames for each measurement (default 100000)")
    p.add_argument("--seed", type=int, default=0, help="ALE / action seed (default 0)")
    args = p.parse_args()

    import ale_py


    raw = bench_raw(args.frames, args.seed)
    wrapped = bench_wrapped(args.frames, args.seed)
    print(json.dumps({"raw_frames_per_s": round(raw, 1), "wrapped_frames_per_s": round(wrapped, 1),
                      "frames": args.frames,
                      "impl": f"gymnasium+ale-py {ale_py.__version__}"}))


if __name__ == "__main__":
    main()
