#!/usr/bin/env bash
# What limits the directed ATN at ε = 1e-5 (docs/small-budgets.md): each variant trains from
# experiments/pong-atn-directed-small-eps.toml with one change, logging the induced-target rate
# on 300 held-out clean-play states to RUNS/<variant>/holdout.csv. Usage:
#   scripts/small-eps-study.sh RUNS VARIANT...     (variants: see the case below; all if none)
set -euo pipefail
cd "$(dirname "$0")/.."
runs=${1:?usage: scripts/small-eps-study.sh RUNS [VARIANT...]}
shift
variants=("$@")
[ ${#variants[@]} -eq 0 ] && variants=(bf16 fp32 margin init1e4 wide mixed distill hourglass hourglass-mixed)
B=${SEQATTACK_BIN:-target/release/seqattack}
for v in "${variants[@]}"; do
  case "$v" in
    bf16) set=(--set 'dqn.precision="bf16"') ;;                     # the study's recipe
    fp32) set=() ;;                                                 # exact arithmetic
    margin) set=(--set 'imitation.loss="margin"' --set imitation.margin=0.01) ;;
    init1e4) set=(--set dqn.init_from=models/atn-directed-cr600k-centre-eps1e-4/online.safetensors) ;;  # from the 1e-4 ATN
    wide) set=(--set 'atn.preset="custom"' --set 'atn.conditioned=true' --set 'atn.layers=[{kind="conv",out=32,kernel=3},{kind="dilated",out=32,kernel=3,dilation=2},{kind="dilated",out=32,kernel=3,dilation=4},{kind="dilated",out=4,kernel=3,dilation=2}]') ;;
    mixed) set=(--set imitation.random_targets=0.5) ;;              # half director targets
    distill) set=(--set 'imitation.loss="distill"') ;;              # PGD's directions as targets
    hourglass) set=(--set 'atn.preset="hourglass"') ;;              # victim-shaped, global receptive field
    hourglass-mixed) set=(--set 'atn.preset="hourglass"' --set imitation.random_targets=0.5) ;;
    *) echo "unknown variant $v" >&2; exit 2 ;;
  esac
  if [ -f "$runs/$v/checkpoints/latest" ]; then
    $B train-atn --resume "$runs/$v" --no-progress
  else
    $B train-atn --config experiments/pong-atn-directed-small-eps.toml "${set[@]}" --run-dir "$runs/$v" --no-progress
  fi
done
