#!/usr/bin/env bash
# Builds the system and runs it on a simulated scenario (default: the built-in seed simulation):
# the base station with its console on http://127.0.0.1:8080 and a simulated robot agent as a
# separate process, connected over local Zenoh, in real time. This is `base-station demo`.
#
#   ./scripts/run.sh [SCENARIO.toml] [--ask] [--realtime-factor F] [...]
#
# Probes are approved automatically unless --ask (then the operator approves each in the console).
#
# Every option of `base-station demo --help` passes through. Ctrl-C stops both processes.
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-/var/tmp/terraprobe-target}"
./scripts/prune-target.sh "$CARGO_TARGET_DIR" # keeps that shared folder from filling the disk

for arg in "$@"; do
    case "$arg" in
        -h|--help) sed -n '2,10p' "$0" | cut -c3-; echo; ;;
    esac
done

if ! command -v cargo >/dev/null 2>&1; then
    echo "error: cargo is not installed; install the Rust toolchain (rustup) first" >&2
    exit 1
fi

echo "==> building (release; the first build compiles Zenoh and Rerun, about 15 minutes)"
cargo build --release --locked -p base-station -p robot-agent
bin="$CARGO_TARGET_DIR/release"
exec "$bin/base-station" demo --agent "$bin/robot-agent" "$@"
