#!/usr/bin/env python3
"""For every fall in suite outputs: was the foot between touches that held?

Usage: scripts/fall-cover.py SUITE_OUT_DIR... (the folders `base-station suite --out` writes;
each run's result JSON lists its probes and, for a fall, the foot in its reason).

For each fall it prints the foot, its distance to the nearest touch that held (collapsibility
<= 0.5), and whether it lies inside a triangle of three such touches whose sides are all at
most 0.45 m (and 0.6 m): the test a cover of feet "only between touches" would make.
Standard library only.
"""
import glob
import itertools
import json
import math
import re
import sys


def inside(p, a, b, c):
    def side(p1, p2, p3):
        return (p1[0] - p3[0]) * (p2[1] - p3[1]) - (p2[0] - p3[0]) * (p1[1] - p3[1])

    d = (side(p, a, b), side(p, b, c), side(p, c, a))
    return not (any(x < 0 for x in d) and any(x > 0 for x in d))


def between(foot, held, edge):
    return any(
        inside(foot, *t)
        for t in itertools.combinations(held, 3)
        if all(math.dist(x, y) <= edge for x, y in itertools.combinations(t, 2))
    )


def main(dirs):
    if not dirs:
        sys.exit(__doc__)
    seen, falls = set(), []
    for d in dirs:
        for path in sorted(glob.glob(f"{d}/*.json")):
            if path.endswith("summary.json"):
                continue
            with open(path) as f:
                run = json.load(f)
            m = re.search(r"foot at \(([-\d.]+), ([-\d.]+)\)", run.get("reason", ""))
            if run.get("outcome") != "fell" or not m:
                continue
            foot = (float(m.group(1)), float(m.group(2)))
            key = (run.get("scenario"), run.get("seed"), foot)
            if key in seen:
                continue
            seen.add(key)
            held = [(p["x_m"], p["y_m"]) for p in run["probes"] if p["collapsibility"] <= 0.5]
            near = min((math.dist(foot, h) for h in held), default=float("nan"))
            falls.append((path, foot, near, between(foot, held, 0.45), between(foot, held, 0.6)))
    for path, foot, near, in45, in60 in falls:
        print(f"{path}: foot {foot}, {near:.3f} m from a touch that held, "
              f"between touches: {in45} (sides <= 0.45 m), {in60} (<= 0.6 m)")
    outside = sum(1 for f in falls if not f[3])
    print(f"{len(falls)} falls, {outside} with the foot outside every triangle of touches that held")


if __name__ == "__main__":
    main(sys.argv[1:])
