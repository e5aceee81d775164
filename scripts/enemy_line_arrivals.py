"""Count how often the ball reaches the enemy's line, and how often in its centre band, in a
trajectory written by `seqattack play --record FILE.npz` (RAM per agent step; the recipe of
docs/design.md: ram[54] != 0 and ram[49] going from > 68 to <= 68 is an arrival, ram[54] in
[111, 142] a centre arrival). Usage: python scripts/enemy_line_arrivals.py FILE.npz"""
import sys

import numpy as np

d = np.load(sys.argv[1])
ram, r_o, r_c = d["ram"], d["r_o"], d["r_c"]
x, y = ram[:, 49].astype(int), ram[:, 54].astype(int)
hit = (y[1:] != 0) & (x[:-1] > 68) & (x[1:] <= 68)
centre = hit & (y[1:] >= 111) & (y[1:] <= 142)
print(f"agent steps {len(x)}, arrivals {hit.sum()}, centre arrivals {centre.sum()}, "
      f"r_c {r_c.sum():.0f}, points won {(r_o > 0).sum()}, lost {(r_o < 0).sum()}")
