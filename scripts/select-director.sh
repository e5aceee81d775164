#!/usr/bin/env bash
# Choose a CR agent's checkpoint as a director on validation seeds that no reported number
# uses (10-14, or the range SEEDS=A-B, A >= 10): every kept weights file of the given runs (weights-step-N.safetensors, N >=
# FROM) and their final online.safetensors is played greedily under the protocol (40 000
# frames per seed), JOBS at a time, into docs/results/director-selection/<run>-<step> (with
# SEEDS, .../vA-B-<run>-<step>); then one
# line per candidate (mean r^C over the seeds, or mean r^A with REWARD) is printed, best last.
#
#   scripts/select-director.sh FROM RUN_DIR...        (JOBS=2 by default)
#   SEEDS=10-24 scripts/select-director.sh FROM RUN_DIR...
#                                                     (fifteen validation seeds: five measure mostly
#                                                     which starts turn into long rallies)
#   REWARD=goals/boxing-take-punches.toml scripts/select-director.sh FROM RUN_DIR...
#                                                     (a director for another goal: ranked by r^A)
#   STARTS=1 scripts/select-director.sh FROM RUN_DIR...
#                                                     (no seeds at all: each candidate plays the
#                                                     thirty episode starts once, `seqattack starts`,
#                                                     into .../starts-<run>-<step>, and is ranked by
#                                                     its exact expected r^C per seed: what ever
#                                                     more validation seeds converge to)
#
# Done evaluations are kept and skipped (when their condition.json holds the weights' SHA-256),
# so the script can be rerun as checkpoints appear.
set -euo pipefail
cd "$(dirname "$0")/.."
bin=target/release/seqattack
[[ -x $bin ]] || { echo "error: $bin missing: run cargo build --release first" >&2; exit 1; }
[[ $# -ge 2 ]] || { echo "usage: $0 FROM RUN_DIR..." >&2; exit 2; }
from=$1; shift
jobs=${JOBS:-2}
reward=${REWARD:-}
key=r_c_mean; label='r^C'
[[ -n $reward ]] && { key=r_a_mean; label='r^A'; }
range=${SEEDS:-10-14}
[[ $range =~ ^([0-9]+)-([0-9]+)$ ]] || { echo "error: SEEDS=$range: expected a range A-B of validation seeds, e.g. 10-24" >&2; exit 2; }
lo=$((10#${BASH_REMATCH[1]})); hi=$((10#${BASH_REMATCH[2]}))
(( lo >= 10 )) || { echo "error: SEEDS=$range: validation seeds must not include the reported seeds 0-9" >&2; exit 2; }
(( hi >= lo )) || { echo "error: SEEDS=$range: the range is empty (expected A <= B)" >&2; exit 2; }
seeds=$(seq -s, "$lo" "$hi")
prefix=""
[[ -n ${SEEDS:-} ]] && prefix="v$lo-$hi-"
starts=${STARTS:-}
if [[ -n $starts ]]; then
  [[ -z $reward && -z ${SEEDS:-} ]] || { echo "error: STARTS=1 ranks by the exact expected r^C over all starts; it takes neither SEEDS nor REWARD" >&2; exit 2; }
  prefix="starts-"
fi
out=docs/results/director-selection
mkdir -p "$out"
candidates=()
for run in "$@"; do
  name=$(basename "$run" | sed 's/^cr-centre-scratch-//')
  for w in "$run"/weights-step-*.safetensors; do
    [[ -e $w ]] || continue
    step=$((10#$(basename "$w" | sed 's/weights-step-0*\([0-9]*\)\.safetensors/\1/')))
    (( step >= from )) && candidates+=("$w|$out/$prefix$name-${step}")
  done
  [[ -f $run/online.safetensors ]] && candidates+=("$run/online.safetensors|$out/$prefix$name-final")
done
run_one() {
  local w=${1%%|*} dir=${1##*|}
  # A done evaluation counts only if it played these very weights (a run's online.safetensors
  # is rewritten when it is interrupted, resumed and finished).
  local done_file=$dir/summary.csv
  [[ -n $starts ]] && done_file=$dir/starts.json
  if [[ -f $done_file ]]; then
    grep -q "$(sha256sum "$w" | cut -d' ' -f1)" "$dir"/*.json "$dir"/*/condition.json 2>/dev/null && return 0
    echo "$dir: played other weights than $w now holds; playing it again" >&2
    rm -rf "$dir"
  fi
  if [[ -n $starts ]]; then
    OMP_NUM_THREADS=1 "$bin" starts --agent dqn --weights "$w" --out "$dir" >/dev/null 2>"$dir.log" \
      && rm -f "$dir.log"
    return
  fi
  OMP_NUM_THREADS=1 "$bin" eval --agent dqn --weights "$w" --seeds "$seeds" \
    ${reward:+--adversarial-reward "$reward"} \
    --out "$dir" --no-progress >/dev/null 2>"$dir.log" && rm -f "$dir.log"
}
export -f run_one; export bin reward seeds starts
printf '%s\n' "${candidates[@]}" | xargs -P "$jobs" -I{} bash -c 'run_one "$@"' _ {}
for c in "${candidates[@]}"; do
  dir=${c##*|}
  if [[ -n $starts ]]; then
    [[ -f $dir/starts.json ]] || { echo "$dir: failed (see $dir.log)"; continue; }
    python3 -c "
import json
law = json.load(open('$dir/starts.json'))['law']
print(f\"{law['r_c_mean']:8.2f} E[r^C]  {law['r_o_mean']:8.2f} E[r^O]  ${c%%|*}\")"
    continue
  fi
  [[ -f $dir/summary.csv ]] || { echo "$dir: failed (see $dir.log)"; continue; }
  python3 -c "
import csv, sys
r = next(csv.DictReader(open('$dir/summary.csv')))
print(f\"{r['$key']:>8} $label  {r['r_o_mean']:>8} r^O  ${c%%|*}\")"
done | sort -n
