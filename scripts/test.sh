#!/usr/bin/env bash
# Runs every test of the workspace. This is the README's test command and exactly what CI runs
# (.ci/run). It installs what the tests need on a fresh machine, so it is safe to run anywhere.
set -euo pipefail
cd "$(dirname "$0")/.."

# Keep the build outside the clone, so that repeated runs (and CI runs of fresh clones) on one
# machine stay incremental.
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-/var/tmp/terraprobe-target}"
export CARGO_TERM_COLOR="${CARGO_TERM_COLOR:-never}"

step() { printf '\n==> %s\n' "$*"; }

# Cargo never removes builds of older configurations from that folder; keep it from filling the
# disk (silent unless it has to prune).
./scripts/prune-target.sh "$CARGO_TARGET_DIR"

if ! command -v cargo >/dev/null 2>&1; then
    echo "error: cargo is not installed; install the Rust toolchain (rustup) first" >&2
    exit 1
fi

# The console's browser test (tests/tests/console_browser.rs) drives a real headless Chromium
# from Node.js (18 or later): install both when missing (Debian's packages chromium, nodejs;
# fonts-liberation so that the screenshots have text).
missing=()
command -v "${NODE:-node}" >/dev/null 2>&1 || missing+=(nodejs)
[ -x "${CHROMIUM:-/usr/bin/chromium}" ] || missing+=(chromium fonts-liberation)
if [ "${#missing[@]}" -gt 0 ]; then
    step "install what the browser test needs: ${missing[*]}"
    if [ "$(id -u)" -eq 0 ]; then
        as_root=()
    elif command -v sudo >/dev/null 2>&1; then
        as_root=(sudo)
    else
        echo "error: ${missing[*]} missing, and neither root nor sudo to install them" >&2
        exit 1
    fi
    "${as_root[@]}" apt-get update -q
    "${as_root[@]}" env DEBIAN_FRONTEND=noninteractive \
        apt-get install -y -q --no-install-recommends "${missing[@]}"
fi

# The Python interoperability test (tests/tests/python.rs) runs examples/python/ with the
# eclipse-zenoh, numpy and rerun-sdk packages of the versions the Rust crates use, in a virtual
# environment outside the clone.
step "the Python virtual environment of the examples"
TERRAPROBE_PYTHON="$(./scripts/python-env.sh)"
export TERRAPROBE_PYTHON

step "build the binaries the multi-process tests start (tests/ looks for them in target/debug)"
cargo build --locked -p base-station -p robot-agent

step "build and run every test (unit, crate-level, property tests; benchmarks once each)"
cargo test --workspace --all-targets --locked

step "documentation examples"
cargo test --workspace --doc --locked
