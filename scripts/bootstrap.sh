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
pipi() { "$VPY" -m pip install -q --disable-pip-version-check "$@"; }
mode=${SEQATTACK_TORCH:-lean}
stamp=".venv/.seqattack-torch-$mode"
if [ ! -f "$stamp" ]; then
  if [ "$mode" = full ]; then
    log "pip install torch==2.13.0 (full wheel, CUDA capable)"
    pipi torch==2.13.0
  else
    log "pip install torch==2.13.0 (lean CPU route, see DESIGN.md)"
    pipi --no-deps torch==2.13.0 nvidia-cuda-runtime==13.0.96 nvidia-cuda-cupti==13.0.85
  fi
  touch "$stamp"
fi
if [ ! -f .venv/.seqattack-pydeps-1 ]; then
  log "pip install test/benchmark dependencies (pinned)"
  pipi -r scripts/requirements-test.txt
  touch .venv/.seqattack-pydeps-1
fi

# 3. Release build
SITE=$("$VPY" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
# .cargo/config.toml points LIBTORCH at .libtorch, so plain `cargo build/test` work too.
ln -sfn "$SITE/torch" .libtorch
if [ "${SEQATTACK_SKIP_BUILD:-0}" != 1 ]; then
  log "cargo build --release"
  cargo build --release --quiet
fi
