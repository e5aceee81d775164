"""Refresh sha256, agent_steps, frames and wall_s of every entry in models/manifest.toml from
the files and their train.csv (after a shipped model was retrained or continued). Eval numbers
and descriptions are left as they are: re-measure and edit them by hand.

    python3 scripts/update_manifest.py
"""

import csv
import hashlib
import os
import re

PATH = "models/manifest.toml"
text = open(PATH).read()
blocks = text.split("[[model]]")
out = [blocks[0]]
for b in blocks[1:]:
    w = re.search(r'^path = "([^"]+)"', b, re.M).group(1)
    sha = hashlib.sha256(open(w, "rb").read()).hexdigest()
    rows = list(csv.reader(open(os.path.join(os.path.dirname(w), "train.csv"))))
    step, wall = int(rows[-1][0]), float(rows[-1][rows[0].index("wall_s")])
    b = re.sub(r'^sha256 = ".*"$', f'sha256 = "{sha}"', b, flags=re.M)
    b = re.sub(r"^agent_steps = .*$", f"agent_steps = {step}", b, flags=re.M)
    b = re.sub(r"^frames = \d+$", f"frames = {4 * step}", b, flags=re.M)
    b = re.sub(r"^wall_s = .*$", f"wall_s = {wall}", b, flags=re.M)
    out.append(b)
open(PATH, "w").write("[[model]]".join(out))
print(f"updated {len(blocks) - 1} entries of {PATH}")
