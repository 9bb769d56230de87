#!/usr/bin/env bash
# Builds the system and runs it on its built-in simulated scenario: the base station with its
# console on http://127.0.0.1:8080 and a simulated robot agent as a separate process.
# Extra arguments go to `base-station demo` (for example a scenario file).
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-/var/tmp/terraprobe-target}"
cargo build --release --locked -p base-station -p robot-agent
exec "$CARGO_TARGET_DIR/release/base-station" demo "$@"
