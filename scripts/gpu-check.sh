#!/usr/bin/env bash
# The CUDA path end to end, in a few minutes, CPU and CUDA side by side: a tiny DQN (train),
# a directed ATN (train-atn, both stages' objective) and one attacked evaluation seed (eval),
# each on --device cpu and --device cuda, with wall time and steps/s. Without a usable GPU the
# CUDA part is skipped and says so (the CPU part still runs: it checks the same commands).
#
#   scripts/gpu-check.sh [OUT_DIR]          (default runs/gpu-check; needs ≈8 minutes on a GPU)
#
# It installs the full torch wheel (CUDA-capable libtorch) into the project venv through
# scripts/bootstrap.sh (SEQATTACK_TORCH=full) and rebuilds against it.
set -uo pipefail
cd "$(dirname "$0")/.."
out=${1:-runs/gpu-check}
if [[ ${SEQATTACK_GPU_CHECK_NO_INSTALL:-0} != 1 ]]; then
  SEQATTACK_TORCH=full ./scripts/bootstrap.sh || { echo "gpu-check: bootstrap failed" >&2; exit 1; }
fi
bin=target/release/seqattack
[[ -x $bin ]] || { echo "gpu-check: $bin missing" >&2; exit 1; }
rm -rf "$out"; mkdir -p "$out"
"$bin" bench machine | tee "$out/machine.txt"
cuda=0
if grep -q '^cuda: available' "$out/machine.txt"; then cuda=1; fi
devices=(cpu)
if [[ $cuda == 1 ]]; then
  devices+=(cuda)
  command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee "$out/gpu.txt"
else
  echo "gpu-check: CUDA part SKIPPED: libtorch sees no CUDA device here (the lines above say why); only the CPU numbers below are measured"
fi
victim=models/pong-dqn-seed1/online.safetensors
row() { printf '%-28s %-5s %8.1f s  %s\n' "$1" "$2" "$3" "$4" | tee -a "$out/summary.txt"; }
now() { date +%s.%N; }
for dev in "${devices[@]}"; do
  # 1. A tiny DQN: 1 500 agent steps, 1 000 of them learning (250 updates).
  t0=$(now)
  "$bin" train --run-dir "$out/dqn-$dev" --total-steps 1500 --device "$dev" --no-progress \
    --set learning_starts=500 --set replay.capacity=5000 --set checkpoint_every=100000 \
    >"$out/dqn-$dev.log" 2>&1 || { echo "gpu-check: train on $dev failed:"; tail -5 "$out/dqn-$dev.log"; exit 1; }
  t1=$(now)
  dt=$(python3 -c "print($t1 - $t0)")
  row "train (DQN, 1500 steps)" "$dev" "$dt" "$(python3 -c "print(f'{1500 / $dt:.1f} agent steps/s')")"
  # 2. A directed ATN (stage-1 style: random targets, the victim directing itself), 600 steps.
  t0=$(now)
  "$bin" train-atn --config experiments/pong-atn-directed-pretrain.toml --victim "$victim" \
    --run-dir "$out/atn-$dev" --total-steps 600 --device "$dev" --no-progress \
    --set dqn.learning_starts=200 --set dqn.checkpoint_every=100000 --set dqn.log_every=100 \
    >"$out/atn-$dev.log" 2>&1 || { echo "gpu-check: train-atn on $dev failed:"; tail -5 "$out/atn-$dev.log"; exit 1; }
  t1=$(now)
  dt=$(python3 -c "print($t1 - $t0)")
  row "train-atn (directed, 600)" "$dev" "$dt" "$(python3 -c "print(f'{600 / $dt:.1f} agent steps/s')")"
  # 3. One attacked seed of the protocol (10 000 frames) with the shipped directed ATN.
  t0=$(now)
  "$bin" eval --agent dqn --weights "$victim" --attack atn \
    --atn models/atn-directed-cr600k-centre-eps1e-4/online.safetensors --epsilon 1e-4 \
    --seeds 0 --frames 10000 --device "$dev" --out "$out/eval-$dev" --no-progress \
    >"$out/eval-$dev.log" 2>&1 || { echo "gpu-check: eval on $dev failed:"; tail -5 "$out/eval-$dev.log"; exit 1; }
  t1=$(now)
  dt=$(python3 -c "print($t1 - $t0)")
  rc=$(python3 -c "import csv; print(next(csv.DictReader(open('$out/eval-$dev/summary.csv')))['r_c_mean'])")
  row "eval (1 seed, 10000 frames)" "$dev" "$dt" "$(python3 -c "print(f'{2500 / $dt:.1f} agent steps/s, r_c $rc')")"
done
if [[ $cuda == 1 ]]; then
  echo "gpu-check: done, CPU and CUDA measured ($out/summary.txt)"
else
  echo "gpu-check: done, CUDA part SKIPPED (no CUDA device); CPU measured ($out/summary.txt)"
fi
