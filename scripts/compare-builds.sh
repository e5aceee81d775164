#!/usr/bin/env bash
# Do two builds of seqattack produce the same results? Runs the quick study
# (experiments/quick.toml), two shipped-model evaluations and a short director-guided ATN
# training with each binary and compares
# every CSV, JSON and safetensors file they wrote, timing columns left out
# (scripts/compare_outputs.py). For refactors that must not change outputs.
#
#   scripts/compare-builds.sh OLD_BINARY NEW_BINARY OUT_DIR
set -euo pipefail
[ $# -eq 3 ] || { echo "usage: $0 OLD_BINARY NEW_BINARY OUT_DIR" >&2; exit 2; }
old=$1; new=$2; out=$3
for b in "$old" "$new"; do
  [ -x "$b" ] || { echo "error: $b is not an executable seqattack binary" >&2; exit 2; }
done
cd "$(dirname "$0")/.."
mkdir -p "$out"
run() {
  local bin=$1 dir=$2
  rm -rf "$dir"
  "$bin" reproduce --config experiments/quick.toml --out "$dir/study" --no-progress >"$dir.study.log" 2>&1
  "$bin" eval --agent dqn --weights models/pong-dqn-seed1/online.safetensors --frames 4000 --seeds 0 \
    --no-progress --out "$dir/eval-clean" >"$dir.eval.log" 2>&1
  "$bin" eval --agent dqn --weights models/pong-dqn-seed1/online.safetensors --frames 4000 --seeds 0 \
    --attack atn --atn models/atn-directed-cr600k-centre-eps1e-4/online.safetensors --epsilon 1e-4 \
    --verify --no-progress --out "$dir/eval-verified" >>"$dir.eval.log" 2>&1
  # A director-guided ATN (the supervised learner), briefly: 300 steps, 200 updates, a
  # checkpoint and a held-out measurement.
  "$bin" train-atn --config experiments/pong-atn-directed-small-eps.toml --run-dir "$dir/atn-directed" \
    --set dqn.total_steps=300 --set dqn.learning_starts=100 --set dqn.checkpoint_every=200 \
    --set imitation.holdout_states=50 --set imitation.holdout_every=150 --set atn.preset=hourglass \
    --no-progress >"$dir.train-atn.log" 2>&1
}
run "$old" "$out/old"
run "$new" "$out/new"
python3 scripts/compare_outputs.py "$out/old" "$out/new"
