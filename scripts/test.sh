#!/usr/bin/env bash
# README command 2: install what is missing (scripts/bootstrap.sh), then run the whole test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/bootstrap.sh
cargo test --release --workspace "$@"
