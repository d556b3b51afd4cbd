#!/usr/bin/env bash
# Runs every test: the Rust workspace (unit, integration, whole-graph runs) and the Python
# suites (sim bridge, node library). One build profile (release) for tests and the main job,
# so a fresh machine compiles zenoh and iceoryx2 once.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
bash scripts/setup-system.sh
bash scripts/setup-python.sh
export PATH="$root/.venv/bin:$PATH"
# The workspace's one style (rustfmt.toml): an unformatted file fails here, before the build.
cargo fmt --all --check
# Lints as errors, tests and examples included.
cargo clippy --workspace --release --locked --all-targets -- -D warnings
cargo build --release --locked --bin dataflow
cargo test --release --locked --workspace
status=0
# A hung test fails after 5 minutes with its stack (pytest-timeout) instead of holding CI.
.venv/bin/python -m pytest -q --timeout=300 python/tests sim_bridge/tests || status=$?
# pytest exits 5 when it collects nothing: that is a failure here, not a pass.
exit $status
