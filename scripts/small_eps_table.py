#!/usr/bin/env python3
"""The table of docs/small-budgets.md from the holdout.csv files of scripts/small-eps-study.sh.

    python3 scripts/small_eps_table.py RUNS [VARIANT...]

For each variant: the held-out induced-target rates (the director's action; every action) at
fixed agent-step counts, and at the same training time T for all variants (T = the shortest
run's training wall time, linearly interpolated between measurements), with the time per 1 000
steps. Rates are shares of the 300 held-out states (director) or state-action pairs (all).
"""
import csv
import os
import sys


def rows(path):
    with open(path) as f:
        return [{k: float(v) for k, v in r.items()} for r in csv.DictReader(f)]


def at(rs, key, x, col):
    """col interpolated at rs[key] == x (None beyond the last row)."""
    for a, b in zip(rs, rs[1:]):
        if a[key] <= x <= b[key]:
            t = 0.0 if b[key] == a[key] else (x - a[key]) / (b[key] - a[key])
            return a[col] + t * (b[col] - a[col])
    return rs[-1][col] if rs and abs(rs[-1][key] - x) < 1e-9 else None


def main():
    runs = sys.argv[1]
    names = sys.argv[2:] or sorted(
        d for d in os.listdir(runs) if os.path.isfile(os.path.join(runs, d, "holdout.csv")))
    data = {n: rows(os.path.join(runs, n, "holdout.csv")) for n in names}
    data = {n: r for n, r in data.items() if len(r) > 1}
    t_common = min(r[-1]["train_wall_s"] for r in data.values())
    steps = [1000, 2000, 3000]
    f = lambda v: "–" if v is None else f"{100 * v:.1f} %"
    print(f"| variant | steps | train s per 1 000 steps | " +
          " | ".join(f"director / all at {s}" for s in steps) +
          f" | director / all at {t_common:.0f} s |")
    print("|---" * (4 + len(steps)) + "|")
    for n, r in data.items():
        last = r[-1]
        per_k = 1000 * (last["train_wall_s"] - r[0]["train_wall_s"]) / max(last["step"] - r[0]["step"], 1)
        cells = [f"{f(at(r, 'step', s, 'induced_director'))} / {f(at(r, 'step', s, 'induced_all'))}"
                 for s in steps]
        tc = f"{f(at(r, 'train_wall_s', t_common, 'induced_director'))} / " \
             f"{f(at(r, 'train_wall_s', t_common, 'induced_all'))}"
        print(f"| {n} | {int(last['step'])} | {per_k:.0f} | " + " | ".join(cells) + f" | {tc} |")


if __name__ == "__main__":
    main()
