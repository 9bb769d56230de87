#!/usr/bin/env python3
"""Reference reader of terraprobe's binary map format (protocol/docs/map-format.md).

Needs only the standard library; uses numpy when it is installed. As a script it prints the
decoded map as JSON (unknown cells as null):

    python3 decode_map.py map.bin
"""

import json
import math
import struct
import sys
import zlib

try:
    import numpy as np
except ImportError:  # The reader works without numpy, only slower.
    np = None

HEADER = struct.Struct("<4sHHQddddIIddddHHI")  # 96 bytes
LAYER = struct.Struct("<BBfdd")  # after the name: kind, storage, parameter, offset, scale
STORAGE = {0: ("f", 4), 1: ("B", 1), 2: ("H", 2), 3: ("I", 4)}
SENTINEL = {1: 0xFF, 2: 0xFFFF, 3: 0xFFFFFFFF}


def decode(data):
    """Returns (header dict, {layer name: values}); values are row-major, index = y * width + x,
    NaN for unknown: a flat list of floats, or a (height, width) float32 array with numpy."""
    (magic, version, flags, seq, stamp_s, resolution_m, origin_x_m, origin_y_m, width, height,
     px, py, pz, pheading, layer_count, _reserved, payload_len) = HEADER.unpack_from(data, 0)
    if magic != b"TPMP" or version != 1:
        raise ValueError(f"not a version 1 terraprobe map: {magic!r} v{version}")
    header = dict(seq=seq, stamp_s=stamp_s, resolution_m=resolution_m, origin_x_m=origin_x_m,
                  origin_y_m=origin_y_m, width=width, height=height,
                  capture_pose=dict(x_m=px, y_m=py, z_m=pz, heading_rad=pheading) if flags & 1 else None)
    payload = zlib.decompress(data[HEADER.size:])
    if len(payload) != payload_len:
        raise ValueError("payload length does not match the header")
    cells = width * height
    layers = {}
    pos = 0
    for _ in range(layer_count):
        name_len = payload[pos]
        name = payload[pos + 1:pos + 1 + name_len].decode("utf-8")
        pos += 1 + name_len
        kind, storage, _parameter, offset, scale = LAYER.unpack_from(payload, pos)
        pos += LAYER.size
        code, size = STORAGE[storage]
        raw = payload[pos:pos + cells * size]
        pos += cells * size
        layers[name] = _values(raw, code, kind, storage, offset, scale, cells, width, height)
    return header, layers


def _values(raw, code, kind, storage, offset, scale, cells, width, height):
    if np is not None:
        q = np.frombuffer(raw, dtype="<" + code).astype(np.float64)
        if storage == 0:
            v = q
        elif kind == 1:
            v = offset + q * scale
        else:
            # The sentinel overflows exp(); it is replaced by NaN just below.
            with np.errstate(over="ignore"):
                v = np.where(q == 0, 0.0, np.exp(offset + (q - 1) * scale))
        if storage != 0:
            v[q == SENTINEL[storage]] = np.nan
        return v.astype(np.float32).reshape(height, width)
    qs = struct.unpack(f"<{cells}{code}", raw)
    if storage == 0:
        return list(qs)
    out = []
    for q in qs:
        if q == SENTINEL[storage]:
            out.append(math.nan)
        elif kind == 1:
            out.append(offset + q * scale)
        else:
            out.append(0.0 if q == 0 else math.exp(offset + (q - 1) * scale))
    return out


if __name__ == "__main__":
    with open(sys.argv[1], "rb") as f:
        header, layers = decode(f.read())
    flat = {name: [None if math.isnan(v) else float(v) for v in
                   (values.ravel().tolist() if np is not None else values)]
            for name, values in layers.items()}
    print(json.dumps(dict(header=header, layers=flat)))
