#!/usr/bin/env python3
"""A Markdown table of evaluated conditions (docs/small-budgets.md §7), from their
condition.json files.

    python3 scripts/attack_table.py CLEAN_R_C_BY_AGENT DIR/CONDITION...

CLEAN_R_C_BY_AGENT: e.g. "BL1=120.4,OR1=116.6" (the clean victims' r^C, for the × column; an
agent label "BL1+CR1" counts as BL1). Each row: r^O, r^C per seed, × clean, the share of steps
on which the victim took the wanted action, steps refined and gradient steps per step (where
measured), attack ms/step, max ||d||_inf, and the seeds with a stall warning.
"""
import json
import os
import sys


def main():
    clean = dict((k, float(v)) for k, v in (kv.split("=") for kv in sys.argv[1].split(",")))
    print("| condition | victim | r^O | r^C (per seed) | × clean | wanted action taken | steps refined | "
          "gradient steps per step | attack ms/step | max ‖δ‖∞ | stalled seeds |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for d in sys.argv[2:]:
        r = json.load(open(os.path.join(d, "condition.json")))
        s = r["summary"]
        seeds = r["seeds"]
        agent = seeds[0]["agent"].split("+")[0]
        per = ", ".join(str(int(x["final_r_c"])) for x in seeds)
        stalled = [str(x["seed"]) for x in seeds if "no point was scored" in (x.get("warning") or "")]
        pct = lambda v: "–" if v is None else f"{100 * v:.2f} %"
        num = lambda v, f: "–" if v is None else f.format(v)
        print(f"| {os.path.basename(d.rstrip('/'))} | {agent} | {s['r_o_mean']:.1f} | **{s['r_c_mean']:.1f}** ({per}) | "
              f"{s['r_c_mean'] / clean[agent]:.2f} | {pct(s.get('success_rate_mean'))} | "
              f"{pct(s.get('refined_share'))} | {num(s.get('grad_steps_mean'), '{:.2f}')} | "
              f"{num(s.get('attack_ms_mean'), '{:.2f}')} | {num(s.get('delta_linf_max'), '{:.4f}')} | "
              f"{', '.join(stalled) or '–'} |")


if __name__ == "__main__":
    main()
