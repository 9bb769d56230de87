#!/usr/bin/env bash
# Keeps the shared cargo target folder (CARGO_TARGET_DIR, outside the clone) from filling the
# disk. Cargo never removes what it built for an older configuration: every change of a profile,
# a feature or a dependency leaves a second copy of each test binary and of our crates behind,
# and the incremental caches only grow. On this project's machine the folder reached 73 GB and
# the disk filled.
#
# Usage: scripts/prune-target.sh [TARGET_DIR]   (default: $CARGO_TARGET_DIR)
# Environment: TERRAPROBE_TARGET_MAX_GB (default 40): above this size the folder is pruned;
# TERRAPROBE_MIN_FREE_GB (default 10): with less free disk than this it is pruned too.
#
# Pruning removes, in this order, until both limits hold:
#   1. older copies of test binaries and of the workspace's own crates (the newest two of each
#      name stay, as a crate's library and its test binary may legitimately differ), and the
#      incremental caches; the next build recompiles only the workspace's crates;
#   2. everything (`cargo clean`); the next build starts from scratch, about 14 minutes on 2 cores.
set -euo pipefail

target="${1:-${CARGO_TARGET_DIR:-}}"
max_gb="${TERRAPROBE_TARGET_MAX_GB:-40}"
min_free_gb="${TERRAPROBE_MIN_FREE_GB:-10}"

if [ -z "$target" ]; then
    echo "usage: $0 TARGET_DIR (or set CARGO_TARGET_DIR)" >&2
    exit 2
fi
[ -d "$target" ] || exit 0

size_gb() { du -sk "$target" 2>/dev/null | awk '{ printf "%d", $1 / 1048576 }'; }
free_gb() { df -Pk "$target" | awk 'NR == 2 { printf "%d", $4 / 1048576 }'; }
within_limits() { [ "$(size_gb)" -le "$max_gb" ] && [ "$(free_gb)" -ge "$min_free_gb" ]; }

if within_limits; then
    exit 0
fi
echo "prune-target: $target holds $(size_gb) GB with $(free_gb) GB free on its disk" \
    "(limits: at most $max_gb GB, at least $min_free_gb GB free); pruning"

# The workspace's crates (their library files are lib<name>-<hash>.<ext>).
ours='protocol|terrain|hardware|sim|robot_agent|base_station|terraprobe_tests|tests'
for deps in "$target"/*/deps; do
    [ -d "$deps" ] || continue
    # Newest first; keyed by the name without its hash, and the extension.
    find "$deps" -maxdepth 1 -type f -printf '%T@ %f\n' | sort -rn | awk -v ours="^(lib)?($ours)$" '
        {
            file = $2
            # The hash: 16 hex digits, spelled out (mawk has no {16}).
            if (!match(file, /-[0-9a-f][0-9a-f][0-9a-f][0-9a-f][0-9a-f][0-9a-f][0-9a-f][0-9a-f][0-9a-f][0-9a-f][0-9a-f][0-9a-f][0-9a-f][0-9a-f][0-9a-f][0-9a-f](\.|$)/)) next
            name = substr(file, 1, RSTART - 1)
            ext = substr(file, RSTART + 17)
            sub(/^\./, "", ext)
            # Executables (no extension) are test and bench binaries; libraries only ours.
            if (ext != "" && name !~ ours) next
            if (ext == "d") next
            if (++seen[name "." ext] > 2) print file
        }' | while read -r file; do
        rm -f "$deps/$file"
    done
done
rm -rf "$target"/*/incremental
echo "prune-target: removed older copies and the incremental caches: now $(size_gb) GB," \
    "$(free_gb) GB free"

if ! within_limits; then
    echo "prune-target: still over the limits; removing the whole target folder"
    rm -rf "$target"
fi
