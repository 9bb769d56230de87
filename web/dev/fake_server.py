#!/usr/bin/env python3
"""A stand-in for the base station, so that the console can be developed and tested without it.

Standard library only. Serves `web/` and the console API of `docs/console-api.md` from the
fixture world of `fixture.py`: the snapshot, the binary map (all layers or `?layer=`), the health
route, every write (logged to stderr, answering `{"ok": true}` or the documented errors) and a
minimal WebSocket (text frames out, client frames read and ignored) that streams robot, map, probe
and event messages while a small simulation moves the robot along its path.

    python3 web/dev/fake_server.py --port 8090            # then open http://127.0.0.1:8090/
    python3 web/dev/fake_server.py --no-ws                # the WebSocket answers 404
    python3 web/dev/fake_server.py --frozen               # nothing moves (screenshots)
    python3 web/dev/fake_server.py --token s3cret         # every request needs the token
    python3 web/dev/fake_server.py --grow 20              # the known area grows over 20 s
    python3 web/dev/fake_server.py --probe-interval 4     # a new probe request within 4 s once none is pending
    python3 web/dev/fake_server.py --save-error 501       # POST /api/v1/map/save fails (as before the Rust side)
    python3 web/dev/fake_server.py --robots 2             # a second robot, "bravo", with the same probe ids
    python3 web/dev/fake_server.py --cluster              # six more results, in threes 0.2-0.4 m apart

Probe ids are per robot: approve / deny / override pick the probe by its id and the body's
"robot", and answer 409 when several robots use the id and "robot" does not choose (as the base
station does).
"""

import argparse
import base64
import copy
import hashlib
import json
import math
import os
import socket
import sys
import tempfile
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from urllib.parse import parse_qs, urlparse

sys.dont_write_bytecode = True  # keep web/ free of __pycache__ (it is embedded in the binary)
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import fixture  # noqa: E402

WEB_DIR = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
WS_GUID = "258EAFA5-E914-47DA-95CA-C5AB0DC85B11"
MAX_BODY = 16 * 1024
# --grow: the known area is a disc about the robot's start, clipped to the fixture's known cells,
# growing from GROW_R0_M to GROW_R1_M after nothing at all is known for GROW_DELAY_S.
GROW_CENTRE_M = (7.4, 6.0)
GROW_R0_M, GROW_R1_M = 3.0, 18.0
GROW_DELAY_S = 1.0
GROW_STEP_S = 0.5
# --cluster: more results of the first robot, probe ids 4 to 9, as a robot probes two or three
# spots 0.2-0.4 m apart at the edge of one region: three at the water's west edge by pending
# probe 3 (15.1, 6.5), three at the plants' edge by result 1 (8.2, 7.2), a metre from the robot.
# (probe_id, x_m, y_m, f_ext_n, collapsibility)
CLUSTER = [(4, 15.05, 6.85, 2.4, 0.98), (5, 15.3, 6.75, 2.7, 0.97), (6, 15.15, 7.15, 3.1, 0.96),
           (7, 8.5, 7.45, 55.8, 0.44), (8, 8.8, 7.25, 58.9, 0.41), (9, 8.45, 6.95, 54.6, 0.45)]
CONTENT_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
                 ".css": "text/css; charset=utf-8", ".json": "application/json", ".png": "image/png",
                 ".svg": "image/svg+xml"}


def log(*parts):
    print("[fake-server]", *parts, file=sys.stderr, flush=True)


class World:
    """The fake base station's state, guarded by one lock; `broadcast` fans messages out."""

    def __init__(self, frozen, grow_s=None, probe_interval_s=20, robots=1, cluster=False):
        self.lock = threading.Lock()
        self.start = time.monotonic()
        self.snap = fixture.snapshot(robots=robots)
        self.t0 = self.snap["time_s"]
        self.layers = fixture.build_world()
        self.map_seq = 1
        self.map_cache = {}
        self.clients = []
        self.frozen = frozen
        self.next_probe_id = 4
        if cluster:
            self.add_cluster()
        self.path_index = 1
        self.probe_interval_s = probe_interval_s
        # The known window: the whole grid, or with --grow the growing disc's bounding box
        # (None while nothing is known).
        self.grow_s = grow_s
        self.grow_r = None
        self.known_rect = {"x0": 0, "y0": 0, "width": fixture.WIDTH, "height": fixture.HEIGHT}
        self.fixture_known = [not math.isnan(v) for v in self.layers["elevation"]]
        self.grow_t0 = time.monotonic()  # after building the world, which takes a while
        if grow_s is not None:
            self.known_rect = None
            self.snap["map"]["known"] = {"x0": 0, "y0": 0, "width": 0, "height": 0}

    def add_cluster(self):
        """--cluster: the results of CLUSTER (robot "anymal", region 1 or 4 as the spots lie)."""
        for pid, x, y, f_ext, c in CLUSTER:
            self.snap["probes"]["results"].append({
                "type": "probe_result", "robot": "anymal", "probe_id": pid, "region_id": 4 if c > 0.5 else 1,
                "x_m": x, "y_m": y, "f_ext_n": f_ext, "f_hard_n": 100.0, "collapsibility": c,
                "verdict": "impassable" if c > 0.5 else "traversable", "sample_rate_hz": 100.0,
                "force_samples_n": fixture.force_profile(f_ext, seed=pid), "override": None})
            self.snap["log"].append({"type": "event", "time_s": self.t0 - 10.0 + pid, "level": "info",
                                     "text": f"probe {pid}: F_ext {f_ext} N, C {c}, {'impassable' if c > 0.5 else 'traversable'}"})
        self.snap["log"].sort(key=lambda e: e["time_s"])
        self.next_probe_id = max(pid for pid, *_ in CLUSTER) + 1

    def in_disc(self, i):
        if not self.fixture_known[i] or self.grow_r is None:
            return False
        cx, cy = i % fixture.WIDTH, i // fixture.WIDTH
        x = fixture.ORIGIN_X_M + (cx + 0.5) * fixture.RESOLUTION_M
        y = fixture.ORIGIN_Y_M + (cy + 0.5) * fixture.RESOLUTION_M
        return math.hypot(x - GROW_CENTRE_M[0], y - GROW_CENTRE_M[1]) <= self.grow_r

    def grow(self):
        """--grow: widens the known disc one step; a new map seq and a `map` message if it grew."""
        elapsed = time.monotonic() - self.grow_t0 - GROW_DELAY_S
        if elapsed < 0:
            return
        f = min(1.0, math.floor(elapsed / GROW_STEP_S) * GROW_STEP_S / self.grow_s)
        r = GROW_R0_M + (GROW_R1_M - GROW_R0_M) * f
        with self.lock:
            if r == self.grow_r:
                return
            self.grow_r = r
            cells = [i for i in range(len(self.fixture_known)) if self.in_disc(i)]
            xs = [i % fixture.WIDTH for i in cells]
            ys = [i // fixture.WIDTH for i in cells]
            self.known_rect = {"x0": min(xs), "y0": min(ys), "width": max(xs) - min(xs) + 1,
                               "height": max(ys) - min(ys) + 1}
            self.snap["map"]["known"] = dict(self.known_rect)
            self.map_seq += 1
            self.broadcast({"type": "map", "seq": self.map_seq, "bbox": dict(self.known_rect)})

    def now(self):
        return self.t0 + (0.0 if self.frozen else time.monotonic() - self.start)

    def snapshot(self):
        with self.lock:
            s = copy.deepcopy(self.snap)
            s["time_s"] = round(self.now(), 3)
            s["map"]["seq"] = self.map_seq
            return s

    def map_bytes(self, names):
        """The map window the base station sends: its known cells' bounding box (with --grow,
        NaN outside the disc; 1 x 1 unknown cell at the origin while nothing is known)."""
        key = (self.map_seq, tuple(names))
        with self.lock:
            if key not in self.map_cache:
                layers = {n: self.layers[n] for n in (names or self.layers)}
                if self.grow_s is None:
                    data = fixture.encode_map(layers, seq=self.map_seq, stamp_s=self.now())
                else:
                    rect = self.known_rect or {"x0": 0, "y0": 0, "width": 1, "height": 1}
                    r = fixture.RESOLUTION_M
                    data = fixture.encode_map(fixture.window(layers, rect, self.in_disc), seq=self.map_seq,
                                              stamp_s=self.now(), width=rect["width"], height=rect["height"],
                                              origin_x_m=fixture.ORIGIN_X_M + rect["x0"] * r,
                                              origin_y_m=fixture.ORIGIN_Y_M + rect["y0"] * r)
                self.map_cache = {key: data}
            return self.map_cache[key]

    def robot(self, robot_id):
        return next((r for r in self.snap["robots"] if r["id"] == robot_id), None)

    def broadcast(self, message):
        data = json.dumps(message)
        for client in list(self.clients):
            if not client.send_text(data):
                self.clients.remove(client)

    def event(self, level, text):
        e = {"type": "event", "time_s": round(self.now(), 3), "level": level, "text": text}
        self.snap["log"].append(e)
        self.broadcast(e)

    def robot_message(self, robot):
        r = {k: v for k, v in robot.items() if k != "trail"}
        self.broadcast({"type": "robot", "robot": r})

    # ---- writes: each returns (status, body) ----

    def goal(self, robot_id, body):
        robot = self.robot(robot_id)
        if robot is None:
            return 404, {"error": f"unknown robot {robot_id!r}"}
        for field in ("x_m", "y_m"):
            if not isinstance(body.get(field), (int, float)) or isinstance(body.get(field), bool):
                return 400, {"error": f"{field}: expected a number"}
        x, y = body["x_m"], body["y_m"]
        m = self.snap["map"]
        if not (m["origin_x_m"] <= x <= m["origin_x_m"] + m["width"] * m["resolution_m"]
                and m["origin_y_m"] <= y <= m["origin_y_m"] + m["height"] * m["resolution_m"]):
            return 422, {"error": f"x_m, y_m: goal ({x:.2f}, {y:.2f}) is outside the map"}
        tol = body.get("tolerance_m", 0.3)
        robot["goal"] = {"x_m": x, "y_m": y, "tolerance_m": tol}
        p = robot["pose"]
        wps = [[p["x_m"], p["y_m"]], [(p["x_m"] + x) / 2, (p["y_m"] + y) / 2 + 0.8], [x, y]]
        length = sum(math.dist(a, b) for a, b in zip(wps, wps[1:]))
        robot["path"] = {"waypoints": wps, "cost": round(1.3 * length, 2), "length_m": round(length, 2),
                         "seq": robot["path"]["seq"] + 1 if robot["path"] else 1}
        self.path_index = 1
        self.robot_message(robot)
        self.event("info", f"goal ({x:.2f}, {y:.2f}) set for {robot_id}")
        return 200, {"ok": True}

    def stop(self, robot_id, body):
        robot = self.robot(robot_id)
        if robot is None:
            return 404, {"error": f"unknown robot {robot_id!r}"}
        robot["stopped"], robot["mode"], robot["reason"] = True, "stopped", body.get("reason", "operator")
        self.robot_message(robot)
        self.event("warn", f"{robot_id} stopped by operator")
        return 200, {"ok": True}

    def resume(self, robot_id, _body):
        robot = self.robot(robot_id)
        if robot is None:
            return 404, {"error": f"unknown robot {robot_id!r}"}
        robot["stopped"], robot["mode"], robot["reason"] = False, "walking", ""
        self.robot_message(robot)
        self.event("info", f"{robot_id} resumed by operator")
        return 200, {"ok": True}

    def choose_probe(self, items, probe_id, body, allowed):
        """The item of `items` with `probe_id` and the body's "robot" (any robot if it names none):
        (item or None, None) or (None, (status, error)) for a bad body, an unknown robot or an id
        that several robots use."""
        unknown = sorted(set(body) - allowed)
        if unknown:
            return None, (400, {"error": f"{unknown[0]}: unknown field"})
        robot = body.get("robot")
        if robot is not None and not isinstance(robot, str):
            return None, (400, {"error": "robot: expected a string"})
        if robot is not None and self.robot(robot) is None:
            return None, (404, {"error": f"robot: unknown robot {robot!r}"})
        found = [p for p in items if p["probe_id"] == probe_id and (robot is None or p["robot"] == robot)]
        if robot is None and len({p["robot"] for p in found}) > 1:
            names = ", ".join(sorted({p["robot"] for p in found}))
            return None, (409, {"error": f"robot: probe {probe_id} is used by several robots ({names}); name one"})
        return (found[0] if found else None), None

    def decide(self, probe_id, decision, body):
        pending = self.snap["probes"]["pending"]
        req, refused = self.choose_probe(pending, probe_id, body, {"robot"})
        if refused:
            return refused
        if req is None:
            robot = body.get("robot")
            known = any(r["probe_id"] == probe_id and robot in (None, r["robot"]) for r in self.snap["probes"]["results"])
            return (409, {"error": f"probe_id: probe {probe_id} is no longer pending"}) if known or probe_id < self.next_probe_id \
                else (404, {"error": f"probe_id: unknown probe {probe_id}"})
        pending.remove(req)
        req = dict(req, state=decision)
        self.broadcast(req)
        self.event("info", f"probe {probe_id} of {req['robot']} {decision} by operator")
        if decision == "approved":
            threading.Timer(0.0 if self.frozen else 2.0, self.finish_probe, args=(req,)).start()
        return 200, {"ok": True}

    def finish_probe(self, req):
        with self.lock:
            c = 0.85 if req["class"] == "water" else 0.25
            f_ext = round(100.0 * (1.0 - c), 1)
            result = {"type": "probe_result", "robot": req["robot"], "probe_id": req["probe_id"],
                      "region_id": req["region_id"], "x_m": req["x_m"], "y_m": req["y_m"],
                      "f_ext_n": f_ext, "f_hard_n": 100.0, "collapsibility": c,
                      "verdict": "impassable" if c > 0.5 else "traversable", "sample_rate_hz": 100.0,
                      "force_samples_n": fixture.force_profile(f_ext, seed=req["probe_id"]), "override": None}
            self.snap["probes"]["results"].append(result)
            self.broadcast(result)
            self.event("info", f"probe {req['probe_id']}: F_ext {f_ext} N, C {c}, {result['verdict']}")

    def override(self, probe_id, body):
        verdict = body.get("verdict")
        if verdict not in ("traversable", "impassable"):
            return 400, {"error": "verdict: expected \"traversable\" or \"impassable\""}
        result, refused = self.choose_probe(self.snap["probes"]["results"], probe_id, body, {"verdict", "robot", "operator"})
        if refused:
            return refused
        if result is None:
            return 404, {"error": f"probe_id: no result for probe {probe_id}"}
        result["override"] = verdict
        o = {"type": "override", "robot": result["robot"], "region_id": result["region_id"],
             "probe_id": probe_id, "verdict": verdict, "time_s": round(self.now(), 3),
             "operator": body.get("operator") or "console"}
        self.snap["overrides"].append(o)
        self.broadcast(o)
        self.broadcast(result)
        self.event("warn", f"region {result['region_id']} of {result['robot']} overridden to {verdict}")
        return 200, {"ok": True}

    def policy(self, body):
        mode, timeout = body.get("mode"), body.get("timeout_s")
        if mode not in ("auto", "ask"):
            return 400, {"error": "mode: expected \"auto\" or \"ask\""}
        if not isinstance(timeout, (int, float)) or isinstance(timeout, bool):
            return 400, {"error": "timeout_s: expected a number"}
        if timeout < 0 or math.isnan(timeout):
            return 422, {"error": "timeout_s: must not be negative"}
        self.snap["policy"] = {"mode": mode, "timeout_s": timeout}
        self.event("info", f"approval policy: {mode}, timeout {timeout} s")
        return 200, {"ok": True}

    # ---- the simulation ----

    def tick(self, dt):
        with self.lock:
            now = self.now()
            for robot in self.snap["robots"]:
                robot["last_message_age_s"] = 0.05
                if robot["stopped"] or not robot["path"]:
                    continue
                wps = robot["path"]["waypoints"]
                if self.path_index >= len(wps):
                    continue
                p = robot["pose"]
                tx, ty = wps[self.path_index]
                d = math.hypot(tx - p["x_m"], ty - p["y_m"])
                step = 0.5 * dt
                if d <= step:
                    p["x_m"], p["y_m"] = tx, ty
                    self.path_index += 1
                else:
                    p["heading_rad"] = math.atan2(ty - p["y_m"], tx - p["x_m"])
                    p["x_m"] += step * (tx - p["x_m"]) / d
                    p["y_m"] += step * (ty - p["y_m"]) / d
                robot["mode"] = "walking"
                robot["trail"] = (robot["trail"] + [[round(p["x_m"], 3), round(p["y_m"], 3)]])[-500:]
                self.robot_message(robot)
            # Expired pending requests time out.
            for req in list(self.snap["probes"]["pending"]):
                if req["deadline_s"] is not None and now > req["deadline_s"]:
                    self.snap["probes"]["pending"].remove(req)
                    self.broadcast(dict(req, state="timed_out"))
                    self.event("warn", f"probe {req['probe_id']} timed out: denied")
            if int(now) % 5 == 0 and int(now - dt) % 5 != 0 and self.known_rect:
                self.map_seq += 1
                self.broadcast({"type": "map", "seq": self.map_seq, "bbox": dict(self.known_rect)})
            every = self.probe_interval_s
            if not self.snap["probes"]["pending"] and math.floor(now / every) != math.floor((now - dt) / every):
                pid = self.next_probe_id
                self.next_probe_id += 1
                # Each robot asks at once, with the same probe id (with --robots 2: ids are per robot).
                robots = self.snap["robots"]
                for k, robot in enumerate(robots):
                    dy = 5.0 * k
                    req = {"type": "probe_request", "robot": robot["id"], "probe_id": pid, "region_id": 10 + pid,
                           "class": "water", "area_m2": 4.0, "x_m": 17.2, "y_m": 4.0 + dy,
                           "outline": [[17.0, 3.0 + dy], [18.0, 3.0 + dy], [18.0, 7.0 + dy], [17.0, 7.0 + dy]],
                           "stamp_s": round(now, 3), "state": "pending",
                           "deadline_s": round(now + self.snap["policy"]["timeout_s"], 3)
                           if self.snap["policy"]["timeout_s"] else None}
                    self.snap["probes"]["pending"].append(req)
                    self.broadcast(req)
                    of = f" of {robot['id']}" if len(robots) > 1 else ""
                    self.event("warn", f"probe {pid}{of} requested: water, region {10 + pid}, awaiting operator")

    def run(self):
        while True:
            time.sleep(0.2)
            if self.grow_s is not None:
                self.grow()  # even when --frozen: growing is what --grow asks for
            if not self.frozen:
                self.tick(0.2)


class WsClient:
    """The server side of one WebSocket (RFC 6455): unmasked text frames out, reads ignored."""

    def __init__(self, sock):
        self.sock = sock
        self.lock = threading.Lock()

    def send_text(self, text):
        data = text.encode("utf-8")
        n = len(data)
        if n < 126:
            head = bytes([0x81, n])
        elif n < 65536:
            head = bytes([0x81, 126]) + n.to_bytes(2, "big")
        else:
            head = bytes([0x81, 127]) + n.to_bytes(8, "big")
        try:
            with self.lock:
                self.sock.sendall(head + data)
            return True
        except OSError:
            return False

    def read_until_closed(self):
        """Reads and drops client frames (pings, text) until the client closes or goes away."""
        try:
            while True:
                head = self._read(2)
                opcode, length = head[0] & 0x0F, head[1] & 0x7F
                if length == 126:
                    length = int.from_bytes(self._read(2), "big")
                elif length == 127:
                    length = int.from_bytes(self._read(8), "big")
                self._read((4 if head[1] & 0x80 else 0) + length)
                if opcode == 0x8:
                    with self.lock:
                        self.sock.sendall(bytes([0x88, 0]))
                    return
        except (OSError, ConnectionError):
            return

    def _read(self, n):
        buf = b""
        while len(buf) < n:
            chunk = self.sock.recv(n - len(buf))
            if not chunk:
                raise ConnectionError("closed")
            buf += chunk
        return buf


def make_handler(world, args):
    class Handler(BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.1"

        def log_message(self, fmt, *a):
            if args.verbose:
                log(self.address_string(), fmt % a)

        def authorised(self, query):
            if not args.token:
                return True
            header = self.headers.get("Authorization", "")
            return header == f"Bearer {args.token}" or query.get("token", [None])[0] == args.token

        def send_json(self, status, body):
            data = json.dumps(body).encode()
            self.send_response(status)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(data)))
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            self.wfile.write(data)

        def do_GET(self):
            url = urlparse(self.path)
            query = parse_qs(url.query)
            if url.path.startswith("/api/") and not self.authorised(query):
                return self.send_json(401, {"error": "Authorization: missing or wrong bearer token"})
            if url.path == "/api/v1/snapshot":
                return self.send_json(200, world.snapshot())
            if url.path == "/api/v1/health":
                return self.send_json(200, {"ok": True, "version": "fake-server", "protocol": 1})
            if url.path == "/api/v1/map":
                names = query.get("layer", [])
                unknown = [n for n in names if n not in world.layers]
                if unknown:
                    return self.send_json(404, {"error": f"layer: unknown layer {unknown[0]!r}"})
                data = world.map_bytes(names)
                self.send_response(200)
                self.send_header("Content-Type", "application/x-terraprobe-map")
                self.send_header("Content-Length", str(len(data)))
                self.send_header("Cache-Control", "no-store")
                self.end_headers()
                self.wfile.write(data)
                return None
            if url.path == "/api/v1/ws":
                return self.websocket()
            return self.static(url.path)

        def static(self, path):
            rel = "index.html" if path == "/" else path.lstrip("/")
            full = os.path.realpath(os.path.join(WEB_DIR, rel))
            if not full.startswith(WEB_DIR + os.sep) or not os.path.isfile(full):
                return self.send_json(404, {"error": f"no such file {path}"})
            with open(full, "rb") as f:
                data = f.read()
            self.send_response(200)
            self.send_header("Content-Type", CONTENT_TYPES.get(os.path.splitext(full)[1], "application/octet-stream"))
            self.send_header("Content-Length", str(len(data)))
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            self.wfile.write(data)
            return None

        def websocket(self):
            key = self.headers.get("Sec-WebSocket-Key")
            if args.no_ws or not key or self.headers.get("Upgrade", "").lower() != "websocket":
                return self.send_json(404, {"error": "no WebSocket here (--no-ws)" if args.no_ws else "expected a WebSocket upgrade"})
            origin = self.headers.get("Origin")
            if origin and origin != f"http://{self.headers.get('Host')}":
                return self.send_json(403, {"error": f"Origin {origin} is not the console's"})
            accept = base64.b64encode(hashlib.sha1((key + WS_GUID).encode()).digest()).decode()
            self.send_response(101, "Switching Protocols")
            self.send_header("Upgrade", "websocket")
            self.send_header("Connection", "Upgrade")
            self.send_header("Sec-WebSocket-Accept", accept)
            self.end_headers()
            self.wfile.flush()
            client = WsClient(self.connection)
            client.send_text(json.dumps(world.snapshot()))
            with world.lock:
                world.clients.append(client)
            log("websocket client connected")
            client.read_until_closed()
            with world.lock:
                if client in world.clients:
                    world.clients.remove(client)
            log("websocket client gone")
            self.close_connection = True
            return None

        def do_POST(self):
            url = urlparse(self.path)
            if not self.authorised({}):
                return self.send_json(401, {"error": "Authorization: missing or wrong bearer token"})
            length = int(self.headers.get("Content-Length") or 0)
            if length > MAX_BODY:
                return self.send_json(413, {"error": f"body: {length} bytes, at most {MAX_BODY}"})
            raw = self.rfile.read(length) if length else b"{}"
            try:
                body = json.loads(raw or b"{}")
                if not isinstance(body, dict):
                    raise ValueError("expected an object")
            except ValueError as e:
                return self.send_json(400, {"error": f"body: malformed JSON ({e})"})
            log("POST", url.path, json.dumps(body))
            parts = url.path.strip("/").split("/")
            if parts == ["api", "v1", "map", "save"]:
                status, answer = self.save_map()
                log(" ->", status, json.dumps(answer))
                return self.send_json(status, answer)
            with world.lock:
                status, answer = self.route(parts, body)
            log(" ->", status, json.dumps(answer))
            return self.send_json(status, answer)

        def route(self, parts, body):
            if parts[:3] == ["api", "v1", "robots"] and len(parts) == 5:
                action = {"goal": world.goal, "stop": world.stop, "resume": world.resume}.get(parts[4])
                if action:
                    return action(parts[3], body)
            if parts[:3] == ["api", "v1", "probes"] and len(parts) == 5:
                try:
                    probe_id = int(parts[3])
                except ValueError:
                    return 400, {"error": f"probe_id: {parts[3]!r} is not a number"}
                if parts[4] == "approve":
                    return world.decide(probe_id, "approved", body)
                if parts[4] == "deny":
                    return world.decide(probe_id, "denied", body)
                if parts[4] == "override":
                    return world.override(probe_id, body)
            if parts == ["api", "v1", "policy"]:
                return world.policy(body)
            return 404, {"error": f"no route POST /{'/'.join(parts)}"}

        def save_map(self):
            """POST /api/v1/map/save: answers as the base station will, after a short wait (so that
            the console's in-flight state shows); writes no file. --save-error STATUS fails it."""
            time.sleep(0.4)
            if args.save_error:
                return args.save_error, {"error": f"map/save: failed on purpose (fake server --save-error {args.save_error})"}
            with world.lock:
                seq = world.map_seq
            folder = os.path.join(tempfile.gettempdir(), "terraprobe-fake-save", f"seq-{seq}")
            log(f"map save: answering with paths in {folder} (the fake server writes no files)")
            return 200, {"ok": True, "seq": seq, "files": {ext: os.path.join(folder, f"global_map.{ext}")
                                                            for ext in ("npz", "yaml", "pgm")}}

    return Handler


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=8090)
    parser.add_argument("--no-ws", action="store_true", help="answer the WebSocket route with 404")
    parser.add_argument("--frozen", action="store_true", help="no simulation: nothing moves or times out")
    parser.add_argument("--token", help="require this bearer token, as the base station does off loopback")
    parser.add_argument("--grow", type=float, metavar="S",
                        help="the known area (the map window) grows from nothing to the whole fixture over S s")
    parser.add_argument("--probe-interval", type=float, default=20.0, metavar="S",
                        help="a new probe request every S s of mission time while none is pending (default 20)")
    parser.add_argument("--save-error", type=int, metavar="STATUS",
                        help="POST /api/v1/map/save answers this status with an error")
    parser.add_argument("--robots", type=int, default=1, choices=(1, 2),
                        help="2: a second robot, bravo, whose probes have the first robot's ids")
    parser.add_argument("--cluster", action="store_true",
                        help="six more results of the first robot (probes 4-9), in threes 0.2-0.4 m apart")
    parser.add_argument("--verbose", action="store_true", help="log every request")
    args = parser.parse_args()
    if args.grow is not None and args.grow <= 0:
        parser.error("--grow: S must be positive")
    if args.probe_interval <= 0:
        parser.error("--probe-interval: S must be positive")
    world = World(args.frozen, grow_s=args.grow, probe_interval_s=args.probe_interval, robots=args.robots,
                  cluster=args.cluster)
    threading.Thread(target=world.run, daemon=True).start()
    server = ThreadingHTTPServer((args.host, args.port), make_handler(world, args))
    server.daemon_threads = True
    log(f"console on http://{args.host}:{server.server_address[1]}/ (web files from {WEB_DIR})")
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass


if __name__ == "__main__":
    main()
