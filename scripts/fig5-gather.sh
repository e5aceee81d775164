#!/usr/bin/env bash
# Copy the finished evaluations that experiments/evals/fig5-attacks.toml shares with earlier
# specs (hourglass-small-eps, hourglass-eps3e-5, eps-table, small-budgets-eps1e-5) into its
# results directory, so that `seqattack sweep` keeps them (a copy counts as up to date only if
# its condition, protocol and input SHA-256 all equal the spec's; anything else is replayed).
#
#   scripts/fig5-gather.sh OUT_DIR
set -euo pipefail
[ $# -eq 1 ] || { echo "usage: $0 OUT_DIR" >&2; exit 2; }
out=$1
cd "$(dirname "$0")/.."
mkdir -p "$out"
names=$(sed -n 's/^name = "\(.*\)"$/\1/p' experiments/evals/fig5-attacks.toml)
for n in $names; do
  [ -f "$out/$n/condition.json" ] && continue
  for src in hourglass-small-eps hourglass-eps3e-5 eps-table small-budgets-eps1e-5; do
    d=docs/results/$src/$n
    if [ -f "$d/condition.json" ]; then
      cp -r "$d" "$out/$n"
      echo "$n: from $d"
      break
    fi
  done
done
