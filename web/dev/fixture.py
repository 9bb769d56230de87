"""A seed-simulation-like world for the console's fake server (standard library only).

`build_world()` returns the global map's layers as row-major lists (index = y * width + x, row 0
at the lowest y, NaN = unknown), `encode_map()` writes them in the binary map format of
`protocol/docs/map-format.md`, and `snapshot()` is the console's first message. The world follows
`scenarios/seed-simulation.toml` (24 x 12 m, 0.1 m cells): two gate obstacles, a rocky area, a
plants patch on soft soil, a boulder, a strip of deep water and a crate; the robot has explored up
to x = 18 m, so the rest of the map is unknown.
"""

import math
import random
import struct
import zlib

NAN = float("nan")
RESOLUTION_M = 0.1
WIDTH, HEIGHT = 240, 120
ORIGIN_X_M, ORIGIN_Y_M = 0.0, 0.0

HEADER = struct.Struct("<4sHHQddddIIddddHHI")
LAYER = struct.Struct("<BBfdd")

# Quantisations, as protocol/src/map.rs declares them.
LINEAR_MM = ("linear", 0.001)
UNIT = ("linear", 0.001)
VARIANCE = ("log", 0.01)
RAW = ("raw", 0.0)

# Layer name -> quantisation. Semantics travel as class probabilities under the protocol's names.
LAYERS = {
    "traversability": UNIT,
    "traversability_variance": VARIANCE,
    "elevation": LINEAR_MM,
    "elevation_variance": VARIANCE,
    "slope": RAW,
    "roughness": LINEAR_MM,
    "semantic_plants": UNIT,
    "semantic_water": UNIT,
    "collapsibility": UNIT,
}

# The probed region (plants, north half): C = 0.42, so T = 0.58.
PROBED_C = 0.42


def _rect(x, y, x0, y0, x1, y1):
    return x0 <= x < x1 and y0 <= y < y1


def build_world(seed=1):
    rng = random.Random(seed)
    n = WIDTH * HEIGHT
    elevation = [NAN] * n
    plants = [NAN] * n
    water = [NAN] * n
    collapsibility = [NAN] * n
    known = [False] * n
    for cy in range(HEIGHT):
        for cx in range(WIDTH):
            x = ORIGIN_X_M + (cx + 0.5) * RESOLUTION_M
            y = ORIGIN_Y_M + (cy + 0.5) * RESOLUTION_M
            i = cy * WIDTH + cx
            # Explored: everything up to x = 18 m, minus the shadows behind the gates and a few
            # patches the camera never saw.
            seen = x < 18.0 or (x < 20.0 and 3.0 < y < 9.0)
            if _rect(x, y, 5.0, 0.0, 5.8, 1.6) or _rect(x, y, 5.0, 10.4, 5.8, 12.0):
                seen = False
            if (x - 11.5) ** 2 + (y - 0.6) ** 2 < 0.5 or (x - 2.0) ** 2 + (y - 11.3) ** 2 < 0.6:
                seen = False
            if not seen:
                continue
            known[i] = True
            z = 0.02 * math.sin(x * 0.7) + 0.015 * math.cos(y * 0.9) + rng.gauss(0.0, 0.003)
            if _rect(x, y, 4.0, 0.0, 5.0, 2.0) or _rect(x, y, 4.0, 10.0, 5.0, 12.0):
                z = 1.0
            elif _rect(x, y, 5.5, 8.8, 7.5, 12.0):
                z += rng.gauss(0.0, 0.09)
            elif (x - 13.0) ** 2 + (y - 9.0) ** 2 < 0.8 ** 2:
                z = 0.8
            elif _rect(x, y, 19.5, 0.0, 20.5, 1.2):
                z = 0.6
            elif _rect(x, y, 1.0, 0.5, 3.5, 2.5):  # a gentle ramp
                z += 0.15 * (x - 1.0)
            elevation[i] = z
            p = 0.02
            w = 0.02
            if _rect(x, y, 8.0, 2.5, 11.0, 9.5):
                p = 0.93 + rng.uniform(-0.05, 0.05)
                elevation[i] = z + 0.2 + rng.gauss(0.0, 0.01)
            if _rect(x, y, 15.0, 2.0, 17.0, 12.0):
                w = 0.96
                elevation[i] = -0.05
            plants[i] = p
            water[i] = w
            if _rect(x, y, 8.0, 6.0, 11.0, 9.5):
                collapsibility[i] = PROBED_C
    slope, roughness = _slope_roughness(elevation)
    traversability, t_variance, e_variance = [NAN] * n, [NAN] * n, [NAN] * n
    for i in range(n):
        if not known[i]:
            continue
        e_variance[i] = 1e-4 * (1.0 + (i % WIDTH) / 20.0)
        if not math.isnan(collapsibility[i]):
            c = collapsibility[i]
            t = 0.0 if c > 0.5 else 1.0 - c
            v = 1e-4
        elif plants[i] >= 0.7:
            t, v = 0.8, 0.05
        elif water[i] >= 0.7:
            t, v = 0.3, 0.05
        elif math.isnan(slope[i]):
            continue
        else:
            g1, g2 = roughness[i], slope[i]
            c1, c2 = 0.05, math.radians(30.0)
            t = 0.0 if g1 > c1 or g2 > c2 else 1.0 - (0.5 * g1 / c1 + 0.5 * g2 / c2)
            t = 1.0 if t > 0.9 else t  # smooth ground reads as fully traversable
            v = 0.002 + 0.01 * g1
        traversability[i] = max(0.0, min(1.0, t))
        t_variance[i] = v
    return {
        "traversability": traversability,
        "traversability_variance": t_variance,
        "elevation": elevation,
        "elevation_variance": e_variance,
        "slope": slope,
        "roughness": roughness,
        "semantic_plants": plants,
        "semantic_water": water,
        "collapsibility": collapsibility,
    }


def _slope_roughness(elevation, radius=2):
    """Slope (rad) and roughness (m) from a least-squares plane over a (2r+1)^2 window."""
    n = WIDTH * HEIGHT
    slope, roughness = [NAN] * n, [NAN] * n
    for cy in range(HEIGHT):
        for cx in range(WIDTH):
            if math.isnan(elevation[cy * WIDTH + cx]):
                continue
            pts = []
            for dy in range(-radius, radius + 1):
                for dx in range(-radius, radius + 1):
                    x, y = cx + dx, cy + dy
                    if 0 <= x < WIDTH and 0 <= y < HEIGHT:
                        z = elevation[y * WIDTH + x]
                        if not math.isnan(z):
                            pts.append((dx * RESOLUTION_M, dy * RESOLUTION_M, z))
            if len(pts) < 6:
                continue
            k = len(pts)
            mx = sum(p[0] for p in pts) / k
            my = sum(p[1] for p in pts) / k
            mz = sum(p[2] for p in pts) / k
            sxx = sum((p[0] - mx) ** 2 for p in pts)
            syy = sum((p[1] - my) ** 2 for p in pts)
            sxy = sum((p[0] - mx) * (p[1] - my) for p in pts)
            sxz = sum((p[0] - mx) * (p[2] - mz) for p in pts)
            syz = sum((p[1] - my) * (p[2] - mz) for p in pts)
            det = sxx * syy - sxy * sxy
            if abs(det) < 1e-12:
                continue
            b = (sxz * syy - syz * sxy) / det
            c = (syz * sxx - sxz * sxy) / det
            rss = sum((p[2] - mz - b * (p[0] - mx) - c * (p[1] - my)) ** 2 for p in pts)
            i = cy * WIDTH + cx
            slope[i] = math.atan(math.hypot(b, c))
            roughness[i] = math.sqrt(rss / (k - 3))
    return slope, roughness


def _quantise(values, quantisation):
    """(kind byte, storage byte, parameter, offset, scale, packed values) per map-format.md."""
    kind, parameter = quantisation
    finite = [v for v in values if not math.isnan(v)]
    if kind == "raw" or not finite:
        return 0, 0, 0.0, 0.0, 1.0, struct.pack(f"<{len(values)}f", *values)
    if kind == "linear":
        step = parameter
        offset = math.floor(min(finite) / step) * step
        scale = step
        qs = [None if math.isnan(v) else round((v - offset) / step) for v in values]
        kind_byte = 1
    else:
        scale = 2.0 * math.log1p(parameter)
        positive = [v for v in finite if v > 0.0]
        offset = math.log(min(positive)) if positive else 0.0
        qs = [None if math.isnan(v) else (0 if v == 0.0 else round((math.log(v) - offset) / scale) + 1)
              for v in values]
        kind_byte = 2
    top = max(q for q in qs if q is not None)
    for storage, code, sentinel in ((1, "B", 0xFF), (2, "H", 0xFFFF), (3, "I", 0xFFFFFFFF)):
        if top < sentinel:
            packed = struct.pack(f"<{len(qs)}{code}", *(sentinel if q is None else q for q in qs))
            return kind_byte, storage, parameter, offset, scale, packed
    return 0, 0, 0.0, 0.0, 1.0, struct.pack(f"<{len(values)}f", *values)


def encode_map(layers, seq=1, stamp_s=0.0, quantisations=LAYERS, width=WIDTH, height=HEIGHT,
               origin_x_m=ORIGIN_X_M, origin_y_m=ORIGIN_Y_M):
    """The binary map format of `layers` ({name: row-major values}) on the fixture's grid, or on
    a window of it (`width` x `height` cells from `origin_*_m`, as `window()` cuts)."""
    payload = bytearray()
    for name, values in layers.items():
        kind, storage, parameter, offset, scale, packed = _quantise(values, quantisations.get(name, RAW))
        encoded = name.encode("utf-8")
        payload += bytes([len(encoded)]) + encoded
        payload += LAYER.pack(kind, storage, parameter, offset, scale) + packed
    header = HEADER.pack(b"TPMP", 1, 0, seq, stamp_s, RESOLUTION_M, origin_x_m, origin_y_m,
                         width, height, 0.0, 0.0, 0.0, 0.0, len(layers), 0, len(payload))
    return header + zlib.compress(bytes(payload), 6)


def window(layers, rect, keep=None):
    """`layers` cut to `rect` ({x0, y0, width, height} in cells), NaN where `keep(cell index)` is
    false: what the base station sends for its known window."""
    x0, y0, w, h = rect["x0"], rect["y0"], rect["width"], rect["height"]
    out = {}
    for name, values in layers.items():
        cut = []
        for cy in range(y0, y0 + h):
            row = cy * WIDTH
            for cx in range(x0, x0 + w):
                i = row + cx
                cut.append(values[i] if keep is None or keep(i) else NAN)
        out[name] = cut
    return out


def force_profile(f_ext_n, rate_hz=100.0, duration_s=2.5, seed=0):
    """A push as in the paper's figure 8: a ramp, a plateau at f_ext_n, and sensor noise."""
    rng = random.Random(seed)
    samples = []
    for k in range(int(duration_s * rate_hz)):
        t = k / rate_hz
        ramp = min(1.0, t / 0.8)
        f = f_ext_n * (ramp * ramp * (3.0 - 2.0 * ramp)) + rng.gauss(0.0, 1.2)
        samples.append(round(max(0.0, f), 2))
    return samples


def snapshot(time_s=120.0, robots=1):
    """The whole state, as `GET /api/v1/snapshot` answers (docs/console-api.md). With `robots=2`
    a second robot, "bravo", shares the base station and numbers its probes as "anymal" does
    (result 1, pending 2 and 3, elsewhere on the map): probe ids are per robot."""
    trail = [[round(1.5 + 0.05 * k, 3), round(6.0 + 0.15 * math.sin(k / 15.0), 3)] for k in range(119)]
    path = [[7.4, 6.0], [8.6, 7.6], [11.4, 7.6], [13.4, 4.2], [14.6, 1.0], [17.6, 1.0],
            [18.6, 1.6], [21.2, 2.2], [22.5, 6.0]]
    length = sum(math.dist(a, b) for a, b in zip(path, path[1:]))
    robot = {
        "id": "anymal", "online": True, "mode": "probing", "reason": "waiting for probe 2",
        "pose": {"x_m": 7.4, "y_m": 6.0, "heading_rad": 0.25},
        "trail": trail,
        "goal": {"x_m": 22.5, "y_m": 6.0, "tolerance_m": 0.3},
        "path": {"waypoints": path, "cost": round(length * 1.4, 2), "length_m": round(length, 2), "seq": 14},
        "no_path": None, "stopped": False, "last_message_age_s": 0.08, "map_rate_hz": 4.9,
        "footprint": {"length_m": 0.9, "width_m": 0.55},
    }
    pending = [
        {"type": "probe_request", "robot": "anymal", "probe_id": 2, "region_id": 2, "class": "plants",
         "area_m2": 10.5, "x_m": 8.2, "y_m": 4.4,
         "outline": [[8.0, 2.5], [11.0, 2.5], [11.0, 6.0], [8.0, 6.0]],
         "stamp_s": time_s - 4.0, "state": "pending", "deadline_s": time_s + 26.0},
        {"type": "probe_request", "robot": "anymal", "probe_id": 3, "region_id": 4, "class": "water",
         "area_m2": 20.0, "x_m": 15.1, "y_m": 6.5,
         "outline": [[15.0, 2.0], [17.0, 2.0], [17.0, 12.0], [15.0, 12.0]],
         "stamp_s": time_s - 1.0, "state": "pending", "deadline_s": time_s + 59.0},
    ]
    f_ext = round(100.0 * (1.0 - PROBED_C), 1)
    results = [
        {"type": "probe_result", "robot": "anymal", "probe_id": 1, "region_id": 1, "x_m": 8.2, "y_m": 7.2,
         "f_ext_n": f_ext, "f_hard_n": 100.0, "collapsibility": PROBED_C, "verdict": "traversable",
         "sample_rate_hz": 100.0, "force_samples_n": force_profile(f_ext, seed=1), "override": None},
    ]
    log = [
        {"type": "event", "time_s": 2.0, "level": "info", "text": "robot anymal online"},
        {"type": "event", "time_s": 3.1, "level": "info", "text": "goal (22.50, 6.00) set for anymal"},
        {"type": "event", "time_s": 88.0, "level": "info", "text": "probe 1 requested: plants, region 1, 10.5 m²"},
        {"type": "event", "time_s": 90.5, "level": "info", "text": "probe 1 approved by operator"},
        {"type": "event", "time_s": 97.0, "level": "info", "text": f"probe 1: F_ext {f_ext} N, C {PROBED_C}, traversable"},
        {"type": "event", "time_s": time_s - 4.0, "level": "warn", "text": "probe 2 requested: plants, region 2, awaiting operator"},
        {"type": "event", "time_s": time_s - 1.0, "level": "warn", "text": "probe 3 requested: water, region 4, awaiting operator"},
    ]
    robots_out = [robot]
    if robots >= 2:
        bravo, b_pending, b_results, b_log = _bravo(time_s)
        robots_out.append(bravo)
        pending += b_pending
        results += b_results
        log += b_log
        log.sort(key=lambda e: e["time_s"])
    return {
        "type": "snapshot", "time_s": time_s,
        "policy": {"mode": "ask", "timeout_s": 30},
        "map": {"resolution_m": RESOLUTION_M, "origin_x_m": ORIGIN_X_M, "origin_y_m": ORIGIN_Y_M,
                "width": WIDTH, "height": HEIGHT, "layers": list(LAYERS), "seq": 1,
                "known": {"x0": 0, "y0": 0, "width": WIDTH, "height": HEIGHT}},
        "robots": robots_out,
        "probes": {"pending": pending, "results": results},
        "overrides": [],
        "log": log,
    }


def _bravo(time_s):
    """The second robot of `snapshot(robots=2)`: standing in the map's top half, with probes
    numbered 1, 2, 3 as the first robot's are (a result and two pending requests)."""
    robot = {
        "id": "bravo", "online": True, "mode": "probing", "reason": "waiting for probe 2",
        "pose": {"x_m": 4.0, "y_m": 10.0, "heading_rad": 0.0},
        "trail": [[round(2.0 + 0.05 * k, 3), 10.0] for k in range(40)],
        "goal": None, "path": None, "no_path": None, "stopped": False, "last_message_age_s": 0.1,
        "map_rate_hz": 4.8, "footprint": {"length_m": 0.9, "width_m": 0.55},
    }
    pending = [
        {"type": "probe_request", "robot": "bravo", "probe_id": 2, "region_id": 2, "class": "water",
         "area_m2": 3.0, "x_m": 12.5, "y_m": 10.5,
         "outline": [[12.0, 10.0], [13.5, 10.0], [13.5, 11.5], [12.0, 11.5]],
         "stamp_s": time_s - 3.0, "state": "pending", "deadline_s": time_s + 27.0},
        {"type": "probe_request", "robot": "bravo", "probe_id": 3, "region_id": 3, "class": "plants",
         "area_m2": 2.0, "x_m": 20.5, "y_m": 10.5,
         "outline": [[20.0, 10.0], [21.0, 10.0], [21.0, 11.0], [20.0, 11.0]],
         "stamp_s": time_s - 2.0, "state": "pending", "deadline_s": time_s + 58.0},
    ]
    results = [
        {"type": "probe_result", "robot": "bravo", "probe_id": 1, "region_id": 1, "x_m": 6.0, "y_m": 10.5,
         "f_ext_n": 80.0, "f_hard_n": 100.0, "collapsibility": 0.2, "verdict": "traversable",
         "sample_rate_hz": 100.0, "force_samples_n": force_profile(80.0, seed=11), "override": None},
    ]
    log = [
        {"type": "event", "time_s": 2.5, "level": "info", "text": "robot bravo online"},
        {"type": "event", "time_s": 99.0, "level": "info", "text": "probe 1 of bravo: F_ext 80.0 N, C 0.2, traversable"},
    ]
    return robot, pending, results, log
