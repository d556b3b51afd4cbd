#!/usr/bin/env bash
# Runs the main job: `dataflow run dataflow.yml` (set-up included). Extra arguments go to
# `dataflow run`, e.g. `bash scripts/run.sh --record out/run.mcap --seed 7`.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
bash scripts/setup-system.sh
bash scripts/setup-python.sh
cargo build --release --locked --bin dataflow
exec target/release/dataflow run dataflow.yml "$@"
