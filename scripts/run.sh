#!/usr/bin/env bash
# Builds the system and runs it on a simulated scenario (default: the seed simulation): the base
# station with its console on http://127.0.0.1:8080 and a simulated robot agent as a separate
# process, connected over local Zenoh. The scenario's goal is set through the console's API.
#
#   ./scripts/run.sh [SCENARIO.toml] [--auto-approve]
#
# Until `base-station demo` lands (it will do the same in one binary), this script is the
# orchestration. Ctrl-C stops both processes.
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-/var/tmp/terraprobe-target}"

scenario="scenarios/seed-simulation.toml"
policy="ask"
for arg in "$@"; do
    case "$arg" in
        --auto-approve) policy="auto" ;;
        -h|--help) sed -n '2,9p' "$0" | cut -c3-; exit 0 ;;
        *) scenario="$arg" ;;
    esac
done
[ -f "$scenario" ] || { echo "error: no scenario file $scenario" >&2; exit 1; }

# What the script itself needs besides cargo: curl (to talk to the console's API) and Python
# 3.11+ (its TOML reader gives the scenario's goal).
if ! command -v curl >/dev/null 2>&1; then
    echo "==> installing curl"
    if [ "$(id -u)" = 0 ]; then apt-get update -qq && apt-get install -y -qq curl; else sudo apt-get update -qq && sudo apt-get install -y -qq curl; fi
fi
python3 -c 'import tomllib' 2>/dev/null || { echo "error: needs Python 3.11 or newer (python3 with tomllib)" >&2; exit 1; }

echo "==> building (release; the first build compiles Zenoh and Rerun, about 15 minutes)"
cargo build --release --locked -p base-station -p robot-agent
bin="$CARGO_TARGET_DIR/release"

# The goal is the scenario's: read it with Python's TOML reader (the agent reads the whole file).
read -r gx gy < <(python3 -c 'import sys, tomllib; g = tomllib.load(open(sys.argv[1], "rb"))["robot"]["goal_m"]; print(g[0], g[1])' "$scenario")

work="$(mktemp -d)"
cat > "$work/base.toml" <<EOF
[mission]
approval = "$policy"

[zenoh]
listen = ["tcp/127.0.0.1:7447"]
EOF

pids=()
cleanup() { kill "${pids[@]}" 2>/dev/null || true; wait 2>/dev/null || true; }
trap cleanup EXIT INT TERM

"$bin/base-station" serve --config "$work/base.toml" --bind 127.0.0.1:8080 &
pids+=($!)
for _ in $(seq 1 50); do
    curl -sf http://127.0.0.1:8080/api/v1/health >/dev/null 2>&1 && break
    sleep 0.2
done
"$bin/robot-agent" --sim "$scenario" --connect tcp/127.0.0.1:7447 &
pids+=($!)
sleep 2
curl -sf -X POST -H 'content-type: application/json' \
    -d "{\"x_m\": $gx, \"y_m\": $gy}" http://127.0.0.1:8080/api/v1/robots/robot-1/goal >/dev/null \
    || echo "warning: could not set the goal; set it by clicking on the map" >&2
echo
echo "==> console: http://127.0.0.1:8080   (scenario $scenario, goal ($gx, $gy), probe approvals: $policy)"
echo "    Ctrl-C to stop."
wait "${pids[1]}"
