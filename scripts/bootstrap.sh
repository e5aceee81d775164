#!/usr/bin/env bash
# Idempotent fresh-machine install for seqattack (issue 2).
#  - Debian packages needed to build ALE (cmake, zlib) and bindgen (clang/libclang)
#  - a project-local venv (.venv) with libtorch from PyPI torch==2.13.0
#    (lean CPU route by default; SEQATTACK_TORCH=full for CUDA / the PyTorch peer benchmarks)
#  - the pinned Python packages the tests and peer benchmarks use
#  - the release build of the seqattack binary (rpath embedded; no env vars at run time)
# Only package registries are contacted.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)
log() { printf '[bootstrap] %s\n' "$*" >&2; }

# 1. Debian packages
need=()
for p in cmake zlib1g-dev pkg-config libfontconfig1-dev libfreetype-dev fonts-dejavu-core; do
  dpkg -s "$p" >/dev/null 2>&1 || need+=("$p")
done
if [ ${#need[@]} -gt 0 ]; then
  log "apt-get install ${need[*]}"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO=sudo
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need[@]}" >/dev/null
fi

# 2. Python venv with libtorch
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  log "creating .venv"
  "$PY" -m venv .venv
fi
VPY="$ROOT/.venv/bin/python"
# pip, quiet. The lean route installs torch without its CUDA dependencies on purpose, so pip's
# resolver later prints a block of "torch requires X, which is not installed" under an ERROR
# header although nothing failed: that expected block is replaced by one line. Anything else
# pip prints is shown, and a real failure (non-zero exit) shows pip's whole output.
pipi() {
  local out rc=0
  out=$(mktemp)
  "$VPY" -m pip install -q --disable-pip-version-check "$@" >"$out" 2>&1 || rc=$?
  if [ "$rc" -ne 0 ]; then
    cat "$out" >&2; rm -f "$out"; return "$rc"
  fi
  local resolver="^ERROR: pip's dependency resolver does not currently take into account"
  local missing="^torch [0-9.]+ requires .*, (which is not installed|but you have .* which is incompatible)\\.\$"
  if grep -Eq "$resolver" "$out"; then
    log "note: the lean libtorch route skips torch's CUDA/Python dependencies on purpose; pip's warning about them is expected (hidden)"
  fi
  grep -Ev -e "$resolver" -e "$missing" "$out" >&2 || true
  rm -f "$out"
}
mode=${SEQATTACK_TORCH:-lean}
stamp=".venv/.seqattack-torch-$mode"
if [ ! -f "$stamp" ]; then
  if [ "$mode" = full ]; then
    log "pip install torch==2.13.0 (full wheel, CUDA capable)"
    pipi torch==2.13.0
  else
    log "pip install torch==2.13.0 (lean CPU route, see docs/design.md)"
    pipi --no-deps torch==2.13.0 nvidia-cuda-runtime==13.0.96 nvidia-cuda-cupti==13.0.85
  fi
  touch "$stamp"
fi
if [ ! -f .venv/.seqattack-pydeps-1 ]; then
  log "pip install test/benchmark dependencies (pinned)"
  pipi -r scripts/requirements-test.txt
  touch .venv/.seqattack-pydeps-1
fi
if [ ! -f .venv/.seqattack-tb-1 ]; then
  log "pip install TensorBoard's event reader (pinned, no dependencies beyond it)"
  pipi --no-deps -r scripts/requirements-tb.txt
  touch .venv/.seqattack-tb-1
fi

# 3. Release build
SITE=$("$VPY" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
# .cargo/config.toml points LIBTORCH at .libtorch, so plain `cargo build/test` work too.
ln -sfn "$SITE/torch" .libtorch
if [ "${SEQATTACK_SKIP_BUILD:-0}" != 1 ]; then
  log "cargo build --release"
  cargo build --release --quiet
fi
