#!/usr/bin/env python3
"""Summarise start tables (`seqattack starts` output directories) as a Markdown table.

    python3 scripts/screen_summary.py CLEAN_STARTS_JSON DIR [DIR ...]

For each DIR/starts.json: the exact E[r^C] per seed, its ratio to the clean table's, the
starts whose episode never ends within the table's frames (never-ending rallies), and the
SHA-256 of the weights it played. Reads only the tables' own fields; no seed's game.
Used for docs/small-budgets.md §12 (screens 4 and 5).
"""
import json
import pathlib
import sys


def main() -> int:
    if len(sys.argv) < 3:
        print(__doc__.strip(), file=sys.stderr)
        return 2
    clean = json.loads(pathlib.Path(sys.argv[1]).read_text())["law"]["r_c_mean"]
    print("| table | E[r^C] per seed ± std | × clean | starts that never end | weights (SHA-256, first 12) |")
    print("|---|---|---|---|---|")
    for d in sys.argv[2:]:
        p = pathlib.Path(d) / "starts.json"
        if not p.is_file():
            continue
        t = json.loads(p.read_text())
        law = t["law"]
        frames = t["table"]["frames"]
        never = [
            s["noops"]
            for s in t["table"]["starts"]
            if s.get("episode_frames") is None
        ]
        def label(k: str) -> str:
            f = pathlib.Path(k)
            return f.parent.name if f.name == "online.safetensors" else f.name

        shas = ", ".join(
            f"`{label(k)}` {v[:12]}"
            for k, v in sorted(t["sha256"].items())
            if k.startswith("runs/")
        )
        print(
            f"| `{pathlib.Path(d).name}` | {law['r_c_mean']:.2f} ± {law['r_c_std']:.2f} "
            f"| {law['r_c_mean'] / clean:.3f} | {', '.join(map(str, never)) or 'none'} "
            f"(of {len(t['table']['starts'])}, {frames} frames) | {shas} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
