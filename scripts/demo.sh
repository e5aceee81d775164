#!/usr/bin/env bash
# README command 1: install what is missing (scripts/bootstrap.sh), build, and run the main job.
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/bootstrap.sh
exec target/release/seqattack demo "$@"
