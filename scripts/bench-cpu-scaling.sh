#!/usr/bin/env bash
# How this machine's cores scale for the evaluation's work (issue 12, `eval --jobs`): the
# shipped attacked play (ATN + victim, 20 000 frames) on 1 libtorch thread alone, the same two
# at once in separate processes, and one on 2 libtorch threads. Three runs of each; needs the
# release binary (cargo build --release). Usage: scripts/bench-cpu-scaling.sh [RUNS]
set -euo pipefail
cd "$(dirname "$0")/.."
bin=target/release/seqattack
[[ -x $bin ]] || { echo "error: $bin missing: run cargo build --release first" >&2; exit 1; }
play() {
  OMP_NUM_THREADS=$2 "$bin" play --agent dqn --weights models/pong-dqn-seed1/online.safetensors \
    --attack atn --atn models/atn-directed-cr600k-centre-eps1e-4/online.safetensors \
    --epsilon 1e-4 --frames 20000 --seed "$1" --no-progress >/dev/null 2>&1
}
now() { date +%s.%N; }
for r in $(seq 1 "${1:-3}"); do
  t0=$(now); play 0 1; t1=$(now)
  play 0 1 & play 1 1 & wait; t2=$(now)
  play 0 2; t3=$(now)
  python3 -c "
a, b, c = $t1 - $t0, $t2 - $t1, $t3 - $t2
print(f'run $r: 1 thread {a:.1f} s; two 1-thread processes at once {b:.1f} s '
      f'(throughput {2 * a / b:.2f}x one); 2 threads {c:.1f} s ({a / c:.2f}x one thread)')"
done
