#!/usr/bin/env bash
# The speed claims of docs/speed.md per CPU class: end-to-end ATN training (fp32, bf16, auto)
# and DQN training against the CleanRL-style PyTorch peer, RUNS times each, on this CPU as it
# is and with oneDNN capped below the bf16 instructions (ONEDNN_MAX_CPU_ISA=AVX512_CORE: the
# class without bf16 units). Every run prints the `machine:` line first.
#
#   scripts/bench-precision.sh [RUNS] [LOG]        (default 3 runs, log docs/results/bench-precision-DATE.log)
#
# Other seqattack processes (background trainings, evaluations) are paused with SIGSTOP while
# it measures and continued afterwards, also when it is interrupted. The peer needs a Python
# with the full torch wheel: SEQATTACK_PYTHON=/path/to/python (or SEQATTACK_TORCH=full
# ./scripts/bootstrap.sh); without one the peer rows fail and say so, ours are still printed.
set -uo pipefail
cd "$(dirname "$0")/.."
bin=target/release/seqattack
[[ -x $bin ]] || { echo "error: $bin missing: run cargo build --release first" >&2; exit 1; }
runs=${1:-3}
log=${2:-docs/results/bench-precision-$(date +%F).log}
paused=$(pgrep -f "seqattack (train|eval|sweep|reproduce)" | tr "\n" " " || true)
resume() { [[ -n $paused ]] && kill -CONT $paused 2>/dev/null; }
trap resume EXIT
[[ -n $paused ]] && kill -STOP $paused
{
  echo "# scripts/bench-precision.sh $runs, $(date -u +%FT%TZ); paused: ${paused:-none}"
  for r in $(seq 1 "$runs"); do
    for cap in "" AVX512_CORE; do
      echo "## run $r, ONEDNN_MAX_CPU_ISA=${cap:-unset}"
      env ${cap:+ONEDNN_MAX_CPU_ISA=$cap} "$bin" bench atn-train --steps 2000 --learning-starts 500 \
        --threads 2 --precisions fp32,bf16,auto 2>&1 | grep -v '^\s*$'
      # Uncapped: fp32 then bf16, each beside its peer; capped: fp32 beside the fp32 peer.
      env ${cap:+ONEDNN_MAX_CPU_ISA=$cap} "$bin" bench dqn --steps 6000 --learning-starts 2000 \
        --threads 2 ${cap:+--precision fp32} 2>&1 | grep -v '^\s*$'
    done
  done
} 2>&1 | tee "$log"
