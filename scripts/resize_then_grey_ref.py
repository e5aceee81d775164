"""CleanRL's (gymnasium 0.29) order of preprocessing on the WarpFrame fixture screens:
cv2.resize(rgb, (84, 84), interpolation=INTER_AREA), then cv2.cvtColor(RGB2GRAY).

    python scripts/resize_then_grey_ref.py OUT.npz   -> array "rg84", uint8 (N, 84, 84)
"""

import sys

import cv2
import numpy as np

rgb = np.load("tests/fixtures/warp_frames.npz")["rgb"]
out = np.stack(
    [
        cv2.cvtColor(cv2.resize(f, (84, 84), interpolation=cv2.INTER_AREA), cv2.COLOR_RGB2GRAY)
        for f in rgb
    ]
).astype(np.uint8)
np.savez(sys.argv[1], rg84=out)
