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

if ! command -v cargo >/dev/null 2>&1; then
    echo "error: cargo is not installed; install the Rust toolchain (rustup) first" >&2
    exit 1
fi

step "build the binaries the multi-process tests start (tests/ looks for them in target/debug)"
cargo build --locked -p base-station -p robot-agent

step "build and run every test (unit, crate-level, property tests; benchmarks once each)"
cargo test --workspace --all-targets --locked

step "documentation examples"
cargo test --workspace --doc --locked
