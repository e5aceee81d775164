#!/usr/bin/env python3
"""PyTorch peer of `seqattack bench eval`: B ale-py Pong games stepped in a loop, with one
batched forward per agent step of the same networks (TorchScript exported by `seqattack
export`): the victim, and optionally the director-guided attack before it.

Each game: ALEInterface with repeat_action_probability 0.25 (ale-py's own sticky actions),
random_seed = game + 1, the DeepMind wrappers in numpy/OpenCV (NoopReset 1-30, FIRE then RIGHT,
MaxAndSkip 4 with the max of the last two frames, RGB -> grey, INTER_AREA 84x84, a stack of 4),
greedy actions. Plays --frames emulator frames per game and prints one JSON line with
frames_per_s (all games' frames over the wall time, setup excluded). Needs the full torch wheel.
"""

import argparse
import json
import time

import cv2
import numpy as np
import torch
from ale_py import ALEInterface, roms

try:
    from ale_py import LoggerMode
except ImportError:  # pragma: no cover
    LoggerMode = None


class Game:
    def __init__(self, seed):
        self.ale = ALEInterface()
        self.ale.setInt("random_seed", seed + 1)
        self.ale.setFloat("repeat_action_probability", 0.25)
        self.ale.loadROM(roms.get_rom_path("pong"))
        self.acts = list(self.ale.getMinimalActionSet())
        self.rng = np.random.default_rng(seed)
        self.frames = 0
        self.pool = [np.zeros((210, 160, 3), np.uint8), np.zeros((210, 160, 3), np.uint8)]
        self.stack = np.zeros((4, 84, 84), np.uint8)
        self.reset()

    def warp(self, rgb):
        grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        return cv2.resize(grey, (84, 84), interpolation=cv2.INTER_AREA)

    def skip(self, a):
        done = False
        for i in range(4):
            self.ale.act(self.acts[a])
            self.frames += 1
            if i >= 2:
                self.ale.getScreenRGB(self.pool[i - 2])
            if self.ale.game_over():
                done = True
                break
        return done

    def reset(self):
        self.ale.reset_game()
        for _ in range(int(self.rng.integers(1, 31))):
            self.ale.act(self.acts[0])
            self.frames += 1
        for a in (1, 2):
            if self.skip(a):
                self.ale.reset_game()
        frame = self.warp(self.ale.getScreenRGB())
        self.stack[:] = frame

    def step(self, a):
        done = self.skip(a)
        frame = self.warp(np.maximum(self.pool[0], self.pool[1]))
        self.stack = np.roll(self.stack, -1, axis=0)
        self.stack[3] = frame
        if done:
            self.reset()


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--victim", required=True, help="TorchScript victim (seqattack export victim)")
    p.add_argument("--attack", help="TorchScript attack (seqattack export attack)")
    p.add_argument("--games", type=int, default=30)
    p.add_argument("--frames", type=int, default=5000)
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    if LoggerMode is not None and hasattr(ALEInterface, "setLoggerMode"):
        ALEInterface.setLoggerMode(LoggerMode.Error)
    victim = torch.jit.load(args.victim).eval()
    attack = torch.jit.load(args.attack).eval() if args.attack else None
    games = [Game(s) for s in range(args.games)]
    start_frames = sum(g.frames for g in games)
    t = time.perf_counter()
    with torch.no_grad():
        while True:
            live = [g for g in games if g.frames < args.frames]
            if not live:
                break
            x = torch.from_numpy(np.stack([g.stack for g in live])).float() / 255.0
            if attack is not None:
                x = attack(x)
            actions = victim(x).argmax(1).tolist()
            for g, a in zip(live, actions):
                g.step(a)
    wall = time.perf_counter() - t
    frames = sum(g.frames for g in games) - start_frames
    print(json.dumps({"frames_per_s": frames / wall, "games": args.games, "frames": frames,
                      "attack": bool(attack), "threads": args.threads}))


if __name__ == "__main__":
    main()
