#!/usr/bin/env python3
"""Generate ``tests/fixtures/warp_frames.npz``: reference outputs of baselines' WarpFrame.

The Rust preprocessing (RGB -> gray with cv2's 0.299/0.587/0.114 weights, then an
INTER_AREA resize from 210x160 to 84x84) is tested bit-exactly against OpenCV on these frames.

Frames: real Pong screens captured with ``ale_py.ALEInterface`` (repeat_action_probability 0,
random_seed 0, random minimal-set actions from ``np.random.default_rng(0)``), taken right after
reset and at spread-out steps, followed by seeded uniform-noise RGB images and one smooth
gradient image (noise and gradients exercise rounding in both stages).

Arrays written (np.savez_compressed):
    rgb         uint8 (N, 210, 160, 3)  input screens, HxWx3 RGB
    gray        uint8 (N, 210, 160)     cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    gray84      uint8 (N, 84, 84)       cv2.resize(gray, (84, 84), interpolation=cv2.INTER_AREA)
    steps       int64 (N,)              emulator step at which each Pong screen was taken
                                        (-1 for the synthetic images)
    kind        str   (N,)              "pong", "noise" or "gradient"
    cv2_version str   (1,)              cv2.__version__ used
"""

import argparse
import os

import cv2
import numpy as np
from ale_py import ALEInterface, LoggerMode, roms

H, W = 210, 160


def capture_pong(seed, capture_steps):
    """Run Pong with random minimal actions; return screens at the requested step indices.

    Step 0 means the screen right after reset (before any action)."""
    ALEInterface.setLoggerMode(LoggerMode.Error)
    ale = ALEInterface()
    ale.setInt("random_seed", seed)
    ale.setFloat("repeat_action_probability", 0.0)
    ale.loadROM(roms.get_rom_path("pong"))
    actions = ale.getMinimalActionSet()
    rng = np.random.default_rng(seed)
    ale.reset_game()
    wanted = sorted(set(capture_steps))
    out = {}
    step = 0
    last = wanted[-1]
    while True:
        if step in wanted:
            out[step] = ale.getScreenRGB().copy()
        if step >= last:
            break
        ale.act(actions[rng.integers(0, len(actions))])
        step += 1
        if ale.game_over():
            ale.reset_game()
    return [out[s] for s in wanted], wanted


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", default=os.path.join(os.path.dirname(os.path.abspath(__file__)),
                                                 "..", "tests", "fixtures", "warp_frames.npz"),
                   help="output .npz path (default: tests/fixtures/warp_frames.npz)")
    p.add_argument("--seed", type=int, default=0,
                   help="ALE random_seed and numpy action/noise seed (default 0)")
    p.add_argument("--noise", type=int, default=3, help="number of uniform-noise images (default 3)")
    args = p.parse_args()

    # 0 = right after reset; 1, 2 = the first frames (different palette / blank); then spread out.
    capture_steps = [0, 1, 2, 60, 150, 300, 500, 800, 1200, 1700, 2300, 3000]
    pong, steps = capture_pong(args.seed, capture_steps)
    kinds = ["pong"] * len(pong)

    rng = np.random.default_rng(args.seed)
    noise = [rng.integers(0, 256, size=(H, W, 3), dtype=np.uint8) for _ in range(args.noise)]
    kinds += ["noise"] * len(noise)
    steps = list(steps) + [-1] * len(noise)

    yy, xx = np.mgrid[0:H, 0:W].astype(np.float64)
    grad = np.stack([
        255.0 * yy / (H - 1),
        255.0 * xx / (W - 1),
        127.5 + 127.5 * np.sin(2 * np.pi * (xx + yy) / 97.0),
    ], axis=-1)
    grad = np.clip(np.rint(grad), 0, 255).astype(np.uint8)
    kinds.append("gradient")
    steps.append(-1)

    rgb = np.ascontiguousarray(np.stack(pong + noise + [grad]), dtype=np.uint8)
    gray = np.stack([cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in rgb]).astype(np.uint8)
    gray84 = np.stack([cv2.resize(g, (84, 84), interpolation=cv2.INTER_AREA)
                       for g in gray]).astype(np.uint8)
    assert rgb.shape[1:] == (H, W, 3) and gray.shape[1:] == (H, W) and gray84.shape[1:] == (84, 84)

    out = os.path.normpath(args.out)
    os.makedirs(os.path.dirname(out), exist_ok=True)
    np.savez_compressed(out, rgb=rgb, gray=gray, gray84=gray84,
                        steps=np.asarray(steps, dtype=np.int64),
                        kind=np.asarray(kinds), cv2_version=np.asarray([cv2.__version__]))
    print(f"wrote {out}: {len(rgb)} frames, {os.path.getsize(out)} bytes, cv2 {cv2.__version__}")


if __name__ == "__main__":
    main()
