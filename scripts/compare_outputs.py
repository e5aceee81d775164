#!/usr/bin/env python3
"""Compare two output trees file by file: CSV and JSON with timing fields left out, every
other file (weights, npz, TOML) byte for byte, after each tree's own path is replaced by
<OUT> in text files (outputs record the paths of their inputs). A study job's `.key` and
`.done` hash those paths, so they are left out. Exit 1 on any difference, naming the files.

    python3 scripts/compare_outputs.py OLD_DIR NEW_DIR
"""
import csv
import io
import json
import sys
from pathlib import Path

# Fields that measure time or the machine, not results: any field whose name has one of
# these words between underscores (wall_s, attack_ms_mean, steps_per_s, seconds, machine, …).
TIMING = {"wall", "ms", "per_s", "seconds", "elapsed", "machine", "started", "finished"}


def timing(name: str) -> bool:
    n = name.lower()
    return n.endswith("per_s") or any(w in TIMING for w in n.split("_"))


def text(p: Path, root: Path) -> str:
    return p.read_text().replace(str(root), "<OUT>")


def csv_rows(p: Path, root: Path):
    rows = list(csv.reader(io.StringIO(text(p, root))))
    if not rows:
        return rows
    keep = [i for i, h in enumerate(rows[0]) if not timing(h)]
    return [[r[i] for i in keep if i < len(r)] for r in rows]


def strip_json(v):
    if isinstance(v, dict):
        return {k: strip_json(x) for k, x in v.items() if not timing(k)}
    if isinstance(v, list):
        return [strip_json(x) for x in v]
    return v


def main(a: Path, b: Path) -> int:
    fa = {p.relative_to(a) for p in a.rglob("*") if p.is_file()}
    fb = {p.relative_to(b) for p in b.rglob("*") if p.is_file()}
    def skip(r: Path) -> bool:
        return (r.suffix in (".log", ".lock") or "tfevents" in r.name
                or r.name in (".seqattack.lock", ".key", ".done"))
    bad = [f"only in {a}: {r}" for r in sorted(fa - fb) if not skip(r)]
    bad += [f"only in {b}: {r}" for r in sorted(fb - fa) if not skip(r)]
    same = 0
    for r in sorted(fa & fb):
        if skip(r):
            continue
        pa, pb = a / r, b / r
        if r.suffix == ".csv":
            eq = csv_rows(pa, a) == csv_rows(pb, b)
        elif r.suffix == ".json":
            eq = strip_json(json.loads(text(pa, a))) == strip_json(json.loads(text(pb, b)))
        elif r.suffix in (".md", ".html", ".svg", ".png", ".gif", ".sh"):
            continue  # reports and figures carry timings and paths; their inputs are compared
        elif r.suffix in (".toml", ".txt"):
            eq = text(pa, a) == text(pb, b)
        else:
            eq = pa.read_bytes() == pb.read_bytes()
        if eq:
            same += 1
        else:
            bad.append(f"differs: {r}")
    print(f"{same} files equal")
    for line in bad:
        print(line)
    return 1 if bad else 0


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    sys.exit(main(Path(sys.argv[1]), Path(sys.argv[2])))
