// terraprobe operator console: one ES module, no framework, no build step, works offline.
//
// The contract with the base station is docs/console-api.md; the binary map format is
// protocol/docs/map-format.md. Sections, in order: map decoding (pure, no DOM), colour maps and
// layers (pure), access and writes, state and messages, the map view, the panels, start-up.
//
// Times: `*_s` fields from the base station are mission time in seconds. The console estimates
// the base's clock as (last time_s received) + (local time elapsed since), so countdowns and ages
// tick locally between messages.

// ============================================================================================
// Map decoding (protocol/docs/map-format.md). Self-contained: no DOM, no state.
// ============================================================================================

const MAP_HEADER_LEN = 96;
const MAP_MAX_SIDE = 4096;
const MAP_MAX_LAYERS = 32;
const MAP_MAX_VALUES = 2 ** 26;
const LAYER_HEAD_LEN = 22; // kind u8, storage u8, parameter f32, offset f64, scale f64
const STORAGE_SIZE = [4, 1, 2, 4]; // f32, u8, u16, u32
const STORAGE_SENTINEL = [null, 0xff, 0xffff, 0xffffffff];

export class MapFormatError extends Error {
  constructor(message) {
    super(message);
    this.name = 'MapFormatError';
  }
}

/// Inflates a zlib stream (RFC 1950) into exactly `expectedLen` bytes, stopping as soon as it
/// would produce more (a hostile stream cannot make the console allocate beyond the header's word).
async function inflateExactly(compressed, expectedLen) {
  const stream = new DecompressionStream('deflate');
  const writer = stream.writable.getWriter();
  // Errors surface through the reader below; these promises only must not go unhandled.
  writer.write(compressed).catch(() => {});
  writer.close().catch(() => {});
  const reader = stream.readable.getReader();
  const out = new Uint8Array(expectedLen);
  let length = 0;
  try {
    for (;;) {
      const { done, value } = await reader.read();
      if (done) break;
      if (length + value.length > expectedLen) {
        reader.cancel().catch(() => {});
        throw new MapFormatError(`payload inflates to more than payload_len ${expectedLen}`);
      }
      out.set(value, length);
      length += value.length;
    }
  } catch (e) {
    if (e instanceof MapFormatError) throw e;
    throw new MapFormatError(`payload is not a valid zlib stream (${e.message})`);
  }
  if (length !== expectedLen) {
    throw new MapFormatError(`payload inflates to ${length} bytes, payload_len says ${expectedLen}`);
  }
  return out;
}

/// Decodes one map in the binary map format.
/// Returns `{header, layers}`: `header` has seq, stamp_s, resolution_m, origin_x_m, origin_y_m,
/// width, height and capture_pose (or null); `layers` is a Map from name to a row-major
/// Float32Array (index = y * width + x, row 0 at the lowest y), NaN where unknown.
/// Throws MapFormatError on anything the format's reader limits reject.
export async function decodeMap(arrayBuffer) {
  if (!(arrayBuffer instanceof ArrayBuffer)) throw new MapFormatError('expected an ArrayBuffer');
  if (arrayBuffer.byteLength < MAP_HEADER_LEN) {
    throw new MapFormatError(`${arrayBuffer.byteLength} bytes, shorter than the 96-byte header`);
  }
  const h = new DataView(arrayBuffer, 0, MAP_HEADER_LEN);
  const magic = String.fromCharCode(h.getUint8(0), h.getUint8(1), h.getUint8(2), h.getUint8(3));
  if (magic !== 'TPMP') throw new MapFormatError(`bad magic ${JSON.stringify(magic)}`);
  const version = h.getUint16(4, true);
  if (version !== 1) throw new MapFormatError(`format version ${version}, this console reads 1`);
  const flags = h.getUint16(6, true);
  if (flags & ~1) throw new MapFormatError(`unknown flags 0x${flags.toString(16)}`);
  const width = h.getUint32(48, true);
  const height = h.getUint32(52, true);
  if (width < 1 || width > MAP_MAX_SIDE || height < 1 || height > MAP_MAX_SIDE) {
    throw new MapFormatError(`size ${width} x ${height} outside 1..=${MAP_MAX_SIDE}`);
  }
  const layerCount = h.getUint16(88, true);
  if (layerCount > MAP_MAX_LAYERS) throw new MapFormatError(`${layerCount} layers, at most ${MAP_MAX_LAYERS}`);
  const cells = width * height;
  if (cells * layerCount > MAP_MAX_VALUES) throw new MapFormatError('more than 2^26 values');
  const payloadLen = h.getUint32(92, true);
  const minLen = layerCount * (1 + 1 + LAYER_HEAD_LEN + cells * 1);
  const maxLen = layerCount * (1 + 64 + LAYER_HEAD_LEN + cells * 4);
  if (payloadLen < minLen || payloadLen > maxLen) {
    throw new MapFormatError(`payload_len ${payloadLen} cannot hold these layers (${minLen}..=${maxLen})`);
  }
  const header = {
    seq: Number(h.getBigUint64(8, true)),
    stamp_s: h.getFloat64(16, true),
    resolution_m: h.getFloat64(24, true),
    origin_x_m: h.getFloat64(32, true),
    origin_y_m: h.getFloat64(40, true),
    width,
    height,
    capture_pose: flags & 1
      ? { x_m: h.getFloat64(56, true), y_m: h.getFloat64(64, true), z_m: h.getFloat64(72, true), heading_rad: h.getFloat64(80, true) }
      : null,
  };
  if (!(header.resolution_m > 0) || !Number.isFinite(header.resolution_m) ||
      !Number.isFinite(header.origin_x_m) || !Number.isFinite(header.origin_y_m)) {
    throw new MapFormatError('resolution_m must be positive and the origin finite');
  }
  const payload = await inflateExactly(new Uint8Array(arrayBuffer, MAP_HEADER_LEN), payloadLen);
  const p = new DataView(payload.buffer, payload.byteOffset, payload.byteLength);
  const names = new TextDecoder('utf-8', { fatal: true });
  const layers = new Map();
  let pos = 0;
  const need = (n, what) => {
    if (pos + n > payload.length) throw new MapFormatError(`payload ends inside ${what}`);
  };
  for (let index = 0; index < layerCount; index++) {
    need(1, `layer ${index}'s name length`);
    const nameLen = p.getUint8(pos);
    if (nameLen < 1 || nameLen > 64) throw new MapFormatError(`layer ${index}: name length ${nameLen} outside 1..=64`);
    need(1 + nameLen + LAYER_HEAD_LEN, `layer ${index}'s header`);
    let name;
    try {
      name = names.decode(payload.subarray(pos + 1, pos + 1 + nameLen));
    } catch {
      throw new MapFormatError(`layer ${index}: name is not UTF-8`);
    }
    if (layers.has(name)) throw new MapFormatError(`layer ${index}: name ${JSON.stringify(name)} appears twice`);
    pos += 1 + nameLen;
    const kind = p.getUint8(pos);
    const storage = p.getUint8(pos + 1);
    const offset = p.getFloat64(pos + 6, true);
    const scale = p.getFloat64(pos + 14, true);
    pos += LAYER_HEAD_LEN;
    if (kind > 2) throw new MapFormatError(`layer ${index}: unknown quantisation kind ${kind}`);
    if (storage > 3) throw new MapFormatError(`layer ${index}: unknown storage ${storage}`);
    if (kind === 0 && storage !== 0) throw new MapFormatError(`layer ${index}: a raw layer must be stored as f32`);
    if (storage !== 0 && !(Number.isFinite(offset) && Number.isFinite(scale) && scale > 0)) {
      throw new MapFormatError(`layer ${index}: offset ${offset} and scale ${scale} must be finite, scale positive`);
    }
    const size = STORAGE_SIZE[storage];
    need(cells * size, `layer ${index}'s values`);
    const values = new Float32Array(cells); // Float32Array rounds each f64 result to f32.
    const sentinel = STORAGE_SENTINEL[storage];
    for (let i = 0, at = pos; i < cells; i++, at += size) {
      let v;
      if (storage === 0) {
        v = p.getFloat32(at, true);
      } else {
        const q = storage === 1 ? p.getUint8(at) : storage === 2 ? p.getUint16(at, true) : p.getUint32(at, true);
        if (q === sentinel) v = NaN;
        else if (kind === 1) v = offset + q * scale;
        else v = q === 0 ? 0 : Math.exp(offset + (q - 1) * scale);
      }
      if (!Number.isNaN(v) && (!Number.isFinite(v) || (kind === 2 && v < 0))) {
        throw new MapFormatError(`layer ${index} (${name}): value ${v} at cell ${i} is ${kind === 2 ? 'infinite or negative in a log layer' : 'infinite'}`);
      }
      values[i] = v;
    }
    pos += cells * size;
    layers.set(name, values);
  }
  if (pos !== payload.length) throw new MapFormatError(`${payload.length - pos} payload bytes follow the last layer`);
  return { header, layers };
}

// ============================================================================================
// Colour maps and layers (pure)
// ============================================================================================

const UNKNOWN_RGB = [150, 155, 160];
const MAP_BG = [47, 53, 59]; // --map-bg in style.css: what the canvas shows outside the map.

/// The paper's traversability bands (method.md 3). Quantised values within half a step (0.0005)
/// of 0 or 1 count as exactly 0 or 1.
const T_BANDS = [
  { label: 'T = 1 traversable', rgb: [60, 205, 60] },
  { label: '0.5 < T < 1 semi-traversable', rgb: [22, 100, 30] },
  { label: '0 < T ≤ 0.5 semi-untraversable', rgb: [139, 90, 43] },
  { label: 'T = 0 untraversable', rgb: [215, 25, 28] },
];
function traversabilityRgb(t) {
  if (t >= 0.9995) return T_BANDS[0].rgb;
  if (t > 0.5) return T_BANDS[1].rgb;
  if (t > 0.0005) return T_BANDS[2].rgb;
  return T_BANDS[3].rgb;
}

/// Piecewise-linear ramps as 256-entry lookup tables.
function makeRamp(stops) {
  const lut = new Uint8Array(256 * 3);
  for (let i = 0; i < 256; i++) {
    const u = (i / 255) * (stops.length - 1);
    const k = Math.min(stops.length - 2, Math.floor(u));
    const f = u - k;
    for (let c = 0; c < 3; c++) lut[i * 3 + c] = Math.round(stops[k][c] * (1 - f) + stops[k + 1][c] * f);
  }
  return { stops, lut };
}
const RAMPS = {
  // Perceptually ordered ramps (after matplotlib's viridis, YlOrRd, magma and plasma).
  viridis: makeRamp([[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]]),
  ylorrd: makeRamp([[255, 255, 204], [254, 204, 92], [253, 141, 60], [227, 26, 28], [128, 0, 38]]),
  magma: makeRamp([[252, 253, 191], [252, 137, 97], [183, 55, 121], [81, 18, 124], [0, 0, 4]]),
  plasma: makeRamp([[13, 8, 135], [126, 3, 168], [204, 71, 120], [248, 149, 64], [240, 249, 33]]),
};
function rampCss(ramp) {
  const n = ramp.stops.length;
  return `linear-gradient(to right, ${ramp.stops.map((c, i) => `rgb(${c}) ${(100 * i) / (n - 1)}%`).join(', ')})`;
}

const SEMANTIC = {
  plants: [35, 150, 40],
  water: [25, 95, 220],
  other: [222, 214, 196],
  known: 0.7, // SemanticConfig::known_probability: a class is known from this probability on.
};

/// The layer switch. `sources` lists, per input, the layer names the base station may use (the
/// terrain crate and the protocol name semantics differently); the first present one is used.
const LAYER_VIEWS = {
  traversability: { label: 'Traversability', sources: [['traversability']], kind: 'bands', unit: 'T, unitless' },
  elevation: { label: 'Elevation', sources: [['elevation']], kind: 'ramp', ramp: 'viridis', unit: 'm', range: 'auto', digits: 2 },
  slope: { label: 'Slope', sources: [['slope']], kind: 'ramp', ramp: 'ylorrd', unit: '°', range: [0, 45], toDisplay: (v) => (v * 180) / Math.PI, digits: 0, note: 'c2 = 30° (untraversable above)' },
  roughness: { label: 'Roughness', sources: [['roughness']], kind: 'ramp', ramp: 'ylorrd', unit: 'cm', range: [0, 10], toDisplay: (v) => v * 100, digits: 1, note: 'c1 = 5 cm (untraversable above)' },
  step: { label: 'Height step', sources: [['step']], kind: 'ramp', ramp: 'ylorrd', unit: 'cm', range: [0, 30], toDisplay: (v) => v * 100, digits: 1, note: 'c3 = 8 cm (untraversable above)' },
  semantics: { label: 'Semantics', sources: [['semantic_plants', 'plants'], ['semantic_water', 'water']], kind: 'semantic', unit: 'class' },
  collapsibility: { label: 'Collapsibility', sources: [['collapsibility']], kind: 'ramp', ramp: 'magma', unit: 'C, unitless', range: [0, 1], digits: 2, note: 'grey: not probed · C_max = 0.5' },
  variance: { label: 'Variance', sources: [null], kind: 'ramp', ramp: 'plasma', unit: 'log10', range: 'auto-log', digits: 1 },
};

/// Resolves a view's sources against the names the map offers: an array of layer names (or
/// undefined where none is present).
function resolveSources(viewId, available, varianceName) {
  const view = LAYER_VIEWS[viewId];
  return view.sources.map((choices) => {
    if (choices === null) return varianceName && available.includes(varianceName) ? varianceName : available.find((n) => n.endsWith('variance'));
    return choices.find((n) => available.includes(n));
  });
}

/// The display range of a ramp layer over its known values.
function layerRange(view, values) {
  if (Array.isArray(view.range)) return view.range;
  let lo = Infinity;
  let hi = -Infinity;
  const log = view.range === 'auto-log';
  for (let i = 0; i < values.length; i++) {
    let v = values[i];
    if (Number.isNaN(v)) continue;
    if (log) {
      if (!(v > 0)) continue;
      v = Math.log10(v);
    }
    if (v < lo) lo = v;
    if (v > hi) hi = v;
  }
  if (lo === Infinity) return [0, 1];
  if (hi - lo < 1e-6) return [lo - 0.5, hi + 0.5];
  return [lo, hi];
}

/// Paints a layer into RGBA pixels, flipping rows so that world y points up. Returns the number
/// of known cells.
function paintLayer(viewId, inputs, width, height, rgba, range) {
  const view = LAYER_VIEWS[viewId];
  const cells = width * height;
  let known = 0;
  const put = (i, rgb) => {
    const x = i % width;
    const y = (i - x) / width;
    const o = ((height - 1 - y) * width + x) * 4;
    rgba[o] = rgb[0];
    rgba[o + 1] = rgb[1];
    rgba[o + 2] = rgb[2];
    rgba[o + 3] = 255;
  };
  const scratch = [0, 0, 0];
  for (let i = 0; i < cells; i++) {
    if (view.kind === 'bands') {
      const t = inputs[0] ? inputs[0][i] : NaN;
      if (Number.isNaN(t)) { put(i, UNKNOWN_RGB); continue; }
      known++;
      put(i, traversabilityRgb(t));
    } else if (view.kind === 'semantic') {
      const pp = inputs[0] ? inputs[0][i] : NaN;
      const pw = inputs[1] ? inputs[1][i] : NaN;
      if (Number.isNaN(pp) && Number.isNaN(pw)) { put(i, UNKNOWN_RGB); continue; }
      known++;
      const plants = Number.isNaN(pp) ? 0 : pp;
      const water = Number.isNaN(pw) ? 0 : pw;
      const p = Math.max(plants, water);
      const cls = water > plants ? SEMANTIC.water : SEMANTIC.plants;
      if (p >= SEMANTIC.known) { put(i, cls); continue; }
      // Evidence below "known" shows as a tint of the class towards the neutral ground.
      const f = Math.max(0, (p - 0.3) / (SEMANTIC.known - 0.3)) * 0.6;
      for (let c = 0; c < 3; c++) scratch[c] = Math.round(SEMANTIC.other[c] * (1 - f) + cls[c] * f);
      put(i, scratch);
    } else {
      let v = inputs[0] ? inputs[0][i] : NaN;
      if (Number.isNaN(v)) { put(i, UNKNOWN_RGB); continue; }
      known++;
      if (view.range === 'auto-log') v = v > 0 ? Math.log10(v) : range[0];
      else if (view.toDisplay) v = view.toDisplay(v);
      const u = Math.min(1, Math.max(0, (v - range[0]) / (range[1] - range[0])));
      const k = Math.round(u * 255) * 3;
      const lut = RAMPS[view.ramp].lut;
      scratch[0] = lut[k]; scratch[1] = lut[k + 1]; scratch[2] = lut[k + 2];
      put(i, scratch);
    }
  }
  return known;
}

// ============================================================================================
// Access and writes
// ============================================================================================

const TOKEN = new URLSearchParams(location.search).get('token');

class ApiError extends Error {
  constructor(status, message) {
    super(message);
    this.status = status;
  }
}

/// Every request of the console goes through here: it adds the bearer token, and turns a non-2xx
/// answer into an ApiError carrying the base station's `{"error": ...}` text.
async function api(method, path, body) {
  const headers = {};
  if (TOKEN) headers.Authorization = `Bearer ${TOKEN}`;
  const init = { method, headers, cache: 'no-store' };
  if (body !== undefined) {
    headers['Content-Type'] = 'application/json';
    init.body = JSON.stringify(body);
  }
  let res;
  try {
    res = await fetch(path, init);
  } catch (e) {
    throw new ApiError(0, `no answer from the base station (${e.message})`);
  }
  if (!res.ok) {
    let text = res.statusText || 'error';
    try {
      const j = await res.json();
      if (j && typeof j.error === 'string') text = j.error;
    } catch { /* not JSON: keep the status text */ }
    throw new ApiError(res.status, text);
  }
  return res;
}

/// A write: POSTs `body`, and on failure tells the operator (toast and log line); never silent.
/// Returns the answer's JSON, or null when the write failed. `detail(answer)`, if given, says
/// what the log line shows instead of "ok".
async function write(path, body, what, detail) {
  try {
    const res = await api('POST', path, body);
    const answer = await res.json().catch(() => ({}));
    logLocal('info', `${what}: ${(detail && detail(answer)) || 'ok'}`);
    // Without the WebSocket nothing else tells the console what changed.
    if (state.conn !== 'open') refreshSnapshot();
    return answer;
  } catch (e) {
    const status = e.status ? `${e.status} ` : '';
    toast('error', `${what} failed: ${status}${e.message}`);
    logLocal('error', `${what} failed: ${status}${e.message}`);
    return null;
  }
}

// ============================================================================================
// State and messages
// ============================================================================================

const TRAIL_MAX = 500;
const SNAPSHOT_POLL_MS = 2000;

const state = {
  conn: 'connecting', // 'connecting' | 'open' | 'retrying'
  retryAtMs: 0,
  clock: { time_s: null, atMs: 0 }, // the base's mission time at local time atMs
  policy: { mode: 'ask', timeout_s: 30 },
  mapMeta: null, // the snapshot's "map"
  mapLatestSeq: 0,
  map: { header: null, layers: new Map(), seq: new Map() }, // decoded layers with the seq they came in
  mapError: null,
  snapshotError: null,
  robots: new Map(), // id -> robot, with `receivedAtMs` added
  selectedRobot: null,
  // Probe and region ids are per robot (several robots share a base station, each numbers its
  // probes from 1): these maps are keyed by probeKey() / regionKey(), never by the bare id.
  pending: new Map(), // probeKey -> probe_request
  results: new Map(), // probeKey -> probe_result
  outlines: new Map(), // regionKey -> outline, remembered from requests
  overrides: [],
  log: [], // {time_s, level, text, local}
  layer: 'traversability',
  varianceLayer: null,
  selectedProbe: null, // probeKey of the probe the force plot and the map highlight
  follow: false,
};

function nowS() {
  if (state.clock.time_s === null) return null;
  return state.clock.time_s + (performance.now() - state.clock.atMs) / 1000;
}
function setClock(timeS) {
  if (typeof timeS === 'number' && Number.isFinite(timeS)) state.clock = { time_s: timeS, atMs: performance.now() };
}

/// A probe's key in the console: (robot, probe_id), as a string such as "alpha/3" (probe ids are
/// numbers, so the last "/" splits it). Every map, toast and DOM entry about a probe uses it.
function probeKey(robot, probeId) {
  return `${robot ?? ''}/${probeId}`;
}
const keyOf = (p) => probeKey(p.robot, p.probe_id);
/// A region's key: region ids are per robot too (the outlines come from its requests).
const regionKey = (robot, regionId) => `${robot ?? ''}/${regionId}`;

/// Whether the console knows more than one robot (from robot messages or from probes).
function severalRobots() {
  const ids = new Set(state.robots.keys());
  for (const m of [state.pending, state.results]) {
    for (const p of m.values()) {
      if (p.robot !== null && p.robot !== undefined) ids.add(p.robot);
      if (ids.size > 1) return true;
    }
  }
  return ids.size > 1;
}
/// How a probe is named to the operator: "#3" (or `prefix` + 3) with a single robot, "alpha #3"
/// when several robots are known, whose probe 3 would otherwise look the same. (`several`: what
/// severalRobots() says, for callers that name many probes at once.)
function probeLabel(p, prefix = '#', several = severalRobots()) {
  return several && p.robot ? `${p.robot} #${p.probe_id}` : `${prefix}${p.probe_id}`;
}
/// The body of an approve / deny / override: the probe's robot chooses among robots' same ids.
function probeBody(p, extra = {}) {
  return p.robot !== null && p.robot !== undefined ? { ...extra, robot: p.robot } : { ...extra };
}
/// Probes in id order, then by robot (so that two robots' probe 1 keep a stable order).
const byProbeId = (a, b) => (a.probe_id - b.probe_id) || String(a.robot ?? '').localeCompare(String(b.robot ?? ''));

function applySnapshot(s) {
  setClock(s.time_s);
  if (s.policy) state.policy = { ...s.policy };
  if (s.map) {
    state.mapMeta = s.map;
    if (typeof s.map.seq === 'number' && s.map.seq !== state.mapLatestSeq) {
      state.mapLatestSeq = s.map.seq;
    }
  }
  state.robots.clear();
  for (const r of s.robots || []) upsertRobot(r, true);
  if (!state.robots.has(state.selectedRobot)) state.selectedRobot = state.robots.size ? state.robots.keys().next().value : null;
  state.pending.clear();
  for (const p of (s.probes && s.probes.pending) || []) onProbeRequest(p, true);
  state.results.clear();
  for (const r of (s.probes && s.probes.results) || []) state.results.set(keyOf(r), r);
  state.overrides = (s.overrides || []).slice();
  // The server's log replaces ours; the console's own lines (write errors) are kept.
  const local = state.log.filter((e) => e.local);
  const log = (s.log || []).map((e) => ({ time_s: e.time_s, level: e.level, text: e.text, local: false }))
    .concat(local).sort((a, b) => (a.time_s ?? 0) - (b.time_s ?? 0));
  const signature = (l) => `${l.length}|${l.map((e) => e.text).join('\u0001')}`;
  if (signature(log) !== signature(state.log)) {
    state.log = log;
    logRendered = -1; // rebuild the list: entries may have been inserted, not only appended
  }
  ensureMap();
  renderAll();
}

function upsertRobot(r, fromSnapshot) {
  const old = state.robots.get(r.id);
  const robot = { ...r, receivedAtMs: performance.now() };
  if (Array.isArray(r.trail) && (fromSnapshot || r.trail.length)) {
    robot.trail = r.trail.slice(-TRAIL_MAX);
  } else {
    robot.trail = old ? old.trail : [];
    if (r.pose) {
      const last = robot.trail[robot.trail.length - 1];
      if (!last || Math.hypot(last[0] - r.pose.x_m, last[1] - r.pose.y_m) > 0.02) {
        robot.trail = robot.trail.concat([[r.pose.x_m, r.pose.y_m]]).slice(-TRAIL_MAX);
      }
    }
  }
  if (old && old.online !== r.online && !fromSnapshot) {
    // The base logs this too; the status row shows it at once.
  }
  state.robots.set(r.id, robot);
}

/// The "needs a decision" toasts, by probeKey: each goes as soon as its request is no longer
/// pending (decided, timed out, or gone from a snapshot), not only when its timer runs out.
const probeToasts = new Map(); // probeKey -> toast element

function sweepProbeToasts() {
  for (const [key, t] of probeToasts) {
    if (!t.isConnected || !state.pending.has(key)) {
      t.remove();
      probeToasts.delete(key);
    }
  }
}

function onProbeRequest(p, fromSnapshot) {
  if (Array.isArray(p.outline) && p.outline.length) state.outlines.set(regionKey(p.robot, p.region_id), p.outline);
  const st = p.state || 'pending';
  if (st === 'pending') state.pending.set(keyOf(p), p);
  else {
    state.pending.delete(keyOf(p));
    if (!fromSnapshot && st === 'timed_out') toast('warn', `Probe ${probeLabel(p, '')} timed out (no decision in time)`);
  }
}

function handleMessage(m) {
  switch (m.type) {
    case 'snapshot':
      applySnapshot(m);
      return;
    case 'robot':
      if (m.robot && m.robot.id) {
        upsertRobot(m.robot, false);
        if (!state.selectedRobot) state.selectedRobot = m.robot.id;
      }
      break;
    case 'map':
      if (typeof m.seq === 'number') state.mapLatestSeq = Math.max(state.mapLatestSeq, m.seq);
      ensureMap();
      return;
    case 'probe_request':
      onProbeRequest(m, false);
      if ((m.state || 'pending') === 'pending') {
        const key = keyOf(m);
        const old = probeToasts.get(key);
        if (old) old.remove();
        const t = toast('warn', `Probe ${probeLabel(m, '')} requested: ${m.class}, ${fmt(m.area_m2, 1)} m², needs a decision`);
        probeToasts.set(key, t);
      }
      break;
    case 'probe_result': {
      const key = keyOf(m);
      state.results.set(key, m);
      state.pending.delete(key);
      if (state.selectedProbe === null || !state.results.has(state.selectedProbe)) state.selectedProbe = key;
      break;
    }
    case 'override': {
      state.overrides.push(m);
      const r = m.probe_id !== null && m.probe_id !== undefined ? state.results.get(keyOf(m)) : null;
      if (r) r.override = m.verdict;
      else {
        // No probe named: the region's results, of the override's robot (region ids are per robot).
        for (const res of state.results.values()) {
          if (res.region_id === m.region_id && (m.robot === null || m.robot === undefined || res.robot === m.robot)) res.override = m.verdict;
        }
      }
      break;
    }
    case 'event':
      setClock(m.time_s);
      pushLog({ time_s: m.time_s, level: m.level, text: m.text, local: false });
      return;
    default:
      console.debug('terraprobe: ignoring message of type', m.type);
      return;
  }
  renderAll();
}

function pushLog(entry) {
  state.log.push(entry);
  if (state.log.length > 1000) state.log.splice(0, state.log.length - 1000);
  renderLog();
}
function logLocal(level, text) {
  pushLog({ time_s: nowS(), level, text, local: true });
}

// ---- connection: HTTP snapshot first, then the WebSocket; reconnect with backoff ----

let ws = null;
let wsAttempt = 0;
let wsTimer = null;
let snapshotInFlight = null;

function refreshSnapshot() {
  if (!snapshotInFlight) {
    snapshotInFlight = api('GET', '/api/v1/snapshot')
      .then((res) => res.json())
      .then((s) => { applySnapshot(s); return true; })
      .then((ok) => { state.snapshotError = null; return ok; })
      .catch((e) => {
        const text = `snapshot: ${e.status ? `${e.status} ` : ''}${e.message}`;
        // Said once per distinct failure, not on every poll.
        if (state.snapshotError !== text) {
          logLocal('error', text);
          toast('error', text);
        }
        state.snapshotError = text;
        return false;
      })
      .finally(() => { snapshotInFlight = null; });
  }
  return snapshotInFlight;
}

function wsUrl() {
  const url = new URL('/api/v1/ws', location.href);
  url.protocol = location.protocol === 'https:' ? 'wss:' : 'ws:';
  if (TOKEN) url.searchParams.set('token', TOKEN);
  return url.href;
}

function connect() {
  clearTimeout(wsTimer);
  state.conn = 'connecting';
  renderConn();
  let socket;
  try {
    socket = new WebSocket(wsUrl());
  } catch (e) {
    scheduleReconnect();
    return;
  }
  ws = socket;
  socket.onmessage = (ev) => {
    if (state.conn !== 'open') {
      state.conn = 'open';
      wsAttempt = 0;
      renderConn();
    }
    let m;
    try {
      m = JSON.parse(ev.data);
    } catch {
      logLocal('error', 'WebSocket: a message that is not JSON was dropped');
      return;
    }
    handleMessage(m);
  };
  socket.onopen = () => {
    state.conn = 'open';
    renderConn();
  };
  socket.onclose = (ev) => {
    console.warn(`terraprobe: WebSocket closed (code ${ev.code}${ev.reason ? `, ${ev.reason}` : ''})`);
    if (ws !== socket) return;
    ws = null;
    if (state.conn === 'open') logLocal('warn', 'WebSocket closed; retrying');
    scheduleReconnect();
  };
  socket.onerror = () => { /* onclose follows and reconnects */ };
}

function scheduleReconnect() {
  wsAttempt++;
  const delayMs = Math.min(10000, 500 * 2 ** Math.min(wsAttempt - 1, 5)) * (0.8 + 0.4 * Math.random());
  state.conn = 'retrying';
  state.retryAtMs = performance.now() + delayMs;
  renderConn();
  wsTimer = setTimeout(async () => {
    // Re-fetch the snapshot so that the view stays current even while the WebSocket is down.
    await refreshSnapshot();
    connect();
  }, delayMs);
}

// ---- map fetching: one request in flight, the layers on show, refetched on each `map` seq ----

let mapInFlight = false;
let mapAgain = false;

function neededLayers() {
  const available = (state.mapMeta && state.mapMeta.layers) || [...state.map.layers.keys()];
  return resolveSources(state.layer, available, state.varianceLayer).filter(Boolean);
}

function ensureMap() {
  const names = neededLayers();
  const fresh = names.length > 0 && names.every((n) => state.map.layers.has(n) && state.map.seq.get(n) >= state.mapLatestSeq);
  if (fresh) { mapView.invalidate(); return; }
  if (mapInFlight) { mapAgain = true; return; }
  fetchMap(names);
}

async function fetchMap(names) {
  mapInFlight = true;
  mapAgain = false;
  const query = names.map((n) => `layer=${encodeURIComponent(n)}`).join('&');
  try {
    const res = await api('GET', `/api/v1/map${query ? `?${query}` : ''}`);
    const decoded = await decodeMap(await res.arrayBuffer());
    const h = decoded.header;
    const old = state.map.header;
    if (!old || old.width !== h.width || old.height !== h.height || old.origin_x_m !== h.origin_x_m ||
        old.origin_y_m !== h.origin_y_m || old.resolution_m !== h.resolution_m) {
      state.map.layers = new Map(); // the grid moved: layers of the old grid no longer line up
      state.map.seq = new Map();
    }
    state.map.header = h;
    for (const [name, values] of decoded.layers) {
      state.map.layers.set(name, values);
      state.map.seq.set(name, Math.max(h.seq, state.mapLatestSeq));
    }
    if (!state.mapMeta) state.mapLatestSeq = h.seq;
    if (state.mapError) logLocal('info', 'map: fetched again');
    state.mapError = null;
  } catch (e) {
    const text = `map: ${e.status ? `${e.status} ` : ''}${e.message}`;
    if (state.mapError !== text) {
      logLocal('error', text);
      if (!(e instanceof ApiError && e.status === 0)) toast('error', text);
    }
    state.mapError = text;
  } finally {
    mapInFlight = false;
  }
  mapView.invalidate(true);
  renderLegend();
  if (mapAgain) ensureMap();
  resolveMapSettled();
}

let resolveMapSettled = () => {};

// ============================================================================================
// The map view: offscreen layer image + view transform + overlays
// ============================================================================================

const ROBOT_COLOURS = ['#00e5ff', '#ff4fd8', '#ffd400', '#ffffff'];

const mapView = (() => {
  const canvas = document.getElementById('map');
  const ctx = canvas.getContext('2d');
  const off = document.createElement('canvas');
  const offCtx = off.getContext('2d');
  // px per m, world centre. While `autoFit` is on (from the start, and again after the Fit
  // button) every frame fits the known area, the robots and their goals (fitExtent), so the view
  // follows them as the area grows; a pan or zoom by hand, Follow, or centring on a probe turns
  // it off.
  const view = { scale: 30, cx: 12, cy: 6, fitted: false, autoFit: true };
  let layerDirty = true;
  let frameQueued = false;
  let range = [0, 1];
  let stats = { layer: null, seq: null, cells: 0, knownCells: 0, robots: 0, pendingProbes: 0, results: 0, drawnAtMs: 0 };
  let cssW = 0;
  let cssH = 0;

  function resize() {
    const r = canvas.getBoundingClientRect();
    const dpr = window.devicePixelRatio || 1;
    cssW = Math.max(1, r.width);
    cssH = Math.max(1, r.height);
    canvas.width = Math.round(cssW * dpr);
    canvas.height = Math.round(cssH * dpr);
    invalidate();
  }

  const toScreen = (x, y) => [cssW / 2 + (x - view.cx) * view.scale, cssH / 2 - (y - view.cy) * view.scale];
  const toWorld = (sx, sy) => [view.cx + (sx - cssW / 2) / view.scale, view.cy - (sy - cssH / 2) / view.scale];

  function mapExtent() {
    const h = state.map.header || (state.mapMeta && {
      resolution_m: state.mapMeta.resolution_m, origin_x_m: state.mapMeta.origin_x_m,
      origin_y_m: state.mapMeta.origin_y_m, width: state.mapMeta.width, height: state.mapMeta.height,
    });
    if (!h) return null;
    return { x0: h.origin_x_m, y0: h.origin_y_m, x1: h.origin_x_m + h.width * h.resolution_m, y1: h.origin_y_m + h.height * h.resolution_m };
  }

  /// The known area, in metres: the map window the base station sent (the bounding box of its
  /// known cells, console-api.md), or, while nothing is known (its 1 x 1 window of an unknown
  /// cell) or before the first map, the snapshot's `known` box, else the whole global map.
  function knownExtent() {
    const h = state.map.header;
    const placeholder = h && h.width === 1 && h.height === 1 &&
      [...state.map.layers.values()].every((v) => Number.isNaN(v[0]));
    if (h && !placeholder) return mapExtent();
    const m = state.mapMeta;
    if (!m) return h ? mapExtent() : null;
    const k = m.known;
    if (k && k.width > 0 && k.height > 0) {
      const r = m.resolution_m;
      return { x0: m.origin_x_m + k.x0 * r, y0: m.origin_y_m + k.y0 * r, x1: m.origin_x_m + (k.x0 + k.width) * r, y1: m.origin_y_m + (k.y0 + k.height) * r };
    }
    return { x0: m.origin_x_m, y0: m.origin_y_m, x1: m.origin_x_m + m.width * m.resolution_m, y1: m.origin_y_m + m.height * m.resolution_m };
  }

  const FIT_MIN_SPAN_M = 4; // a first small known patch is not blown up to fill the screen

  /// How far the map tools (Fit, Follow, Save map) reach down over the canvas, in px.
  function toolsBand() {
    const tools = overlayBox('map-tools');
    return tools ? Math.max(0, tools.y1) : 0;
  }

  /// What the fit keeps in view, in metres: the known area, every robot (its footprint) and every
  /// robot's goal (its tolerance circle), so that a goal set outside the known area (the usual
  /// case: the robot starts in an unknown world) stays on screen. At `pxPerM`, also room for the
  /// markers drawn about them (the goal's flag above it, the robot's name below it), clear of the
  /// map tools over the canvas's top. Null when there is nothing to fit.
  function fitExtent(pxPerM) {
    const known = knownExtent();
    let box = known ? { ...known } : null;
    const add = (x0, y0, x1, y1) => {
      if (![x0, y0, x1, y1].every(Number.isFinite)) return;
      if (!box) { box = { x0, y0, x1, y1 }; return; }
      box.x0 = Math.min(box.x0, x0);
      box.y0 = Math.min(box.y0, y0);
      box.x1 = Math.max(box.x1, x1);
      box.y1 = Math.max(box.y1, y1);
    };
    const px = (n) => (pxPerM ? n / pxPerM : 0);
    const band = pxPerM ? toolsBand() : 0;
    for (const r of state.robots.values()) {
      if (r.pose) {
        const { x_m: x, y_m: y } = r.pose;
        const half = Math.hypot((r.footprint && r.footprint.length_m) || 0.8, (r.footprint && r.footprint.width_m) || 0.5) / 2;
        add(x - half, y - half - px(32), x + half, y + half + px(band)); // the name's tag below it
      }
      if (r.goal) {
        const { x_m: x, y_m: y } = r.goal;
        const tol = Math.max(r.goal.tolerance_m || 0, px(6));
        add(x - tol, y - tol, Math.max(x + tol, x + px(20)), Math.max(y + tol, y + px(36)) + px(band)); // the flag
      }
    }
    return box;
  }

  /// Fits the view to the known area, the robots and their goals (with a small margin), if there
  /// is any of them.
  function applyFit() {
    let scale = null;
    // Twice: the markers' room in metres depends on the scale the first pass finds.
    for (let pass = 0; pass < 2; pass++) {
      const e = fitExtent(scale);
      if (!e) return;
      const w = Math.max(FIT_MIN_SPAN_M, e.x1 - e.x0);
      const h = Math.max(FIT_MIN_SPAN_M, e.y1 - e.y0);
      view.cx = (e.x0 + e.x1) / 2;
      view.cy = (e.y0 + e.y1) / 2;
      view.scale = scale = Math.max(1e-3, 0.94 * Math.min(cssW / w, cssH / h));
    }
    view.fitted = true;
  }

  function setAutoFit(on) {
    view.autoFit = on;
    const button = document.getElementById('fit');
    if (button) {
      button.dataset.auto = String(on);
      button.title = on ? 'Fitting the known area, the robots and their goals as they change (a pan or zoom by hand stops it)'
        : 'Fit the known area, the robots and their goals, and keep fitting them as they change';
    }
  }

  /// The Fit button: fit now, and keep fitting as the known area grows and the robots move.
  function fit() {
    setAutoFit(true);
    invalidate();
  }

  /// The operator moved the view by hand: leave it where it is from now on.
  function handMoved() {
    if (view.autoFit) setAutoFit(false);
  }

  function invalidate(layerToo) {
    if (layerToo) layerDirty = true;
    if (!frameQueued) {
      frameQueued = true;
      // requestAnimationFrame normally; a timer as well, because rAF stalls in hidden tabs and
      // in headless runs with virtual time, and an operator's second screen may be either.
      const raf = requestAnimationFrame(() => { clearTimeout(timer); draw(); });
      const timer = setTimeout(() => { cancelAnimationFrame(raf); draw(); }, 200);
    }
  }

  /// Repaints the offscreen image of the layer on show: once per map update or layer switch.
  function paintOffscreen() {
    layerDirty = false;
    const h = state.map.header;
    if (!h) return;
    const available = [...state.map.layers.keys()];
    const names = resolveSources(state.layer, available, state.varianceLayer);
    const inputs = names.map((n) => (n ? state.map.layers.get(n) : undefined));
    if (off.width !== h.width || off.height !== h.height) {
      off.width = h.width;
      off.height = h.height;
    }
    const img = offCtx.createImageData(h.width, h.height);
    const view0 = LAYER_VIEWS[state.layer];
    range = view0.kind === 'ramp' ? layerRange(view0, inputs[0] || new Float32Array(0)) : [0, 1];
    if (view0.kind === 'ramp' && view0.range === 'auto' && view0.toDisplay) range = range.map(view0.toDisplay);
    const known = paintLayer(state.layer, inputs, h.width, h.height, img.data, range);
    offCtx.putImageData(img, 0, 0);
    stats.layer = state.layer;
    stats.layerNames = names.filter(Boolean);
    stats.seq = h.seq;
    stats.cells = h.width * h.height;
    stats.knownCells = known;
    stats.missingLayer = names.some((n) => !n) || inputs.some((v) => !v);
    renderLegend();
  }

  function draw() {
    frameQueued = false;
    if (layerDirty) paintOffscreen();
    if (state.follow) {
      const r = state.robots.get(state.selectedRobot);
      if (r && r.pose) { view.cx = r.pose.x_m; view.cy = r.pose.y_m; }
    } else if (view.autoFit && !press) {
      applyFit(); // not while a press is down: the click's goal lands where the operator aimed
    }
    const dpr = canvas.width / cssW;
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.fillStyle = `rgb(${MAP_BG})`;
    ctx.fillRect(0, 0, canvas.width, canvas.height);
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    const e = mapExtent();
    if (state.map.header && e) {
      const [sx0, sy1] = toScreen(e.x0, e.y1);
      ctx.imageSmoothingEnabled = false;
      ctx.drawImage(off, sx0, sy1, (e.x1 - e.x0) * view.scale, (e.y1 - e.y0) * view.scale);
      ctx.strokeStyle = '#000';
      ctx.lineWidth = 2;
      ctx.strokeRect(sx0, sy1, (e.x1 - e.x0) * view.scale, (e.y1 - e.y0) * view.scale);
    } else if (e) {
      const [sx0, sy1] = toScreen(e.x0, e.y1);
      ctx.fillStyle = `rgb(${UNKNOWN_RGB})`;
      ctx.fillRect(sx0, sy1, (e.x1 - e.x0) * view.scale, (e.y1 - e.y0) * view.scale);
    }
    drawGrid(e);
    clearBoxes = [];
    drawResults();
    drawPending();
    let robots = 0;
    for (const r of state.robots.values()) { drawRobotPlan(r); robots++; }
    let k = 0;
    for (const r of state.robots.values()) drawRobot(r, ROBOT_COLOURS[k++ % ROBOT_COLOURS.length]);
    drawProbeLabels();
    drawScaleBar();
    if (!state.map.header) {
      ctx.fillStyle = '#fff';
      ctx.font = '600 16px system-ui, sans-serif';
      ctx.textAlign = 'center';
      ctx.fillText(state.mapError ? `No map: ${state.mapError}` : 'Waiting for the map…', cssW / 2, cssH / 2);
      ctx.textAlign = 'left';
    }
    stats.robots = robots;
    stats.pendingProbes = state.pending.size;
    stats.results = state.results.size;
    stats.drawnAtMs = performance.now();
    stats.view = { ...view };
    stats.labels = lastLayout;
  }

  function drawGrid(e) {
    if (!e) return;
    // A metre grid once zoomed in enough for it to help judge distances; 5 m grid otherwise.
    const stepM = view.scale > 25 ? 1 : 5;
    ctx.strokeStyle = 'rgba(0,0,0,0.18)';
    ctx.lineWidth = 1;
    ctx.beginPath();
    for (let x = Math.ceil(e.x0 / stepM) * stepM; x <= e.x1; x += stepM) {
      const [sx, sy0] = toScreen(x, e.y0);
      const [, sy1] = toScreen(x, e.y1);
      ctx.moveTo(Math.round(sx) + 0.5, sy0);
      ctx.lineTo(Math.round(sx) + 0.5, sy1);
    }
    for (let y = Math.ceil(e.y0 / stepM) * stepM; y <= e.y1; y += stepM) {
      const [sx0, sy] = toScreen(e.x0, y);
      const [sx1] = toScreen(e.x1, y);
      ctx.moveTo(sx0, Math.round(sy) + 0.5);
      ctx.lineTo(sx1, Math.round(sy) + 0.5);
    }
    ctx.stroke();
  }

  /// A polyline with a dark halo, readable over every layer's colours.
  function haloLine(points, colour, width, dash) {
    if (points.length < 2) return;
    ctx.lineJoin = 'round';
    ctx.lineCap = 'round';
    for (const [c, w] of [['rgba(0,0,0,0.85)', width + 3], [colour, width]]) {
      ctx.setLineDash(dash || []);
      ctx.strokeStyle = c;
      ctx.lineWidth = w;
      ctx.beginPath();
      points.forEach(([x, y], i) => {
        const [sx, sy] = toScreen(x, y);
        if (i === 0) ctx.moveTo(sx, sy);
        else ctx.lineTo(sx, sy);
      });
      ctx.stroke();
    }
    ctx.setLineDash([]);
  }

  function polygon(points, fill, stroke, width, dash) {
    if (!points || points.length < 3) return;
    ctx.beginPath();
    points.forEach(([x, y], i) => {
      const [sx, sy] = toScreen(x, y);
      if (i === 0) ctx.moveTo(sx, sy);
      else ctx.lineTo(sx, sy);
    });
    ctx.closePath();
    if (fill) { ctx.fillStyle = fill; ctx.fill(); }
    ctx.setLineDash(dash || []);
    ctx.strokeStyle = 'rgba(0,0,0,0.8)';
    ctx.lineWidth = width + 3;
    ctx.stroke();
    ctx.strokeStyle = stroke;
    ctx.lineWidth = width;
    ctx.stroke();
    ctx.setLineDash([]);
  }

  const LABEL_FONT = '700 13px system-ui, sans-serif';
  const LABEL_H = 20;
  const labelWidths = new Map(); // text -> px: measured once, not every frame
  function labelWidth(text) {
    let w = labelWidths.get(text);
    if (w === undefined) {
      if (labelWidths.size > 4000) labelWidths.clear();
      ctx.font = LABEL_FONT;
      w = Math.ceil(ctx.measureText(text).width) + 10;
      labelWidths.set(text, w);
    }
    return w;
  }

  /// The box of a robot's or a goal's tag (`align` 'center': centred on sx; else from sx, or to
  /// the left of its anchor near the canvas's right edge), as `{x0, y0, x1, y1}`.
  function tagBox(text, sx, sy, align) {
    const w = labelWidth(text);
    let x = align === 'center' ? sx - w / 2 : sx;
    if (align !== 'center' && x + w > cssW - 4) x = sx - w - 22;
    return { x0: x, y0: sy - LABEL_H / 2, x1: x + w, y1: sy + LABEL_H / 2 };
  }

  /// Draws a text label in the box `b` (from tagBox or the probe label layout).
  function drawLabel(text, b, bg, fg) {
    ctx.font = LABEL_FONT;
    ctx.fillStyle = bg;
    ctx.strokeStyle = '#000';
    ctx.lineWidth = 1.5;
    ctx.beginPath();
    ctx.roundRect(b.x0, b.y0, b.x1 - b.x0, LABEL_H, 4);
    ctx.fill();
    ctx.stroke();
    ctx.fillStyle = fg;
    ctx.textBaseline = 'middle';
    ctx.fillText(text, b.x0 + 5, b.y0 + LABEL_H / 2 + 0.5);
    ctx.textBaseline = 'alphabetic';
  }

  /// A robot's or a goal's tag: drawn at once, and kept clear by the probe labels.
  function tag(text, sx, sy, bg, fg, align) {
    const b = tagBox(text, sx, sy, align);
    drawLabel(text, b, bg, fg);
    keepClear(b, text);
  }

  function effectiveVerdict(r) {
    return r.override || r.verdict;
  }

  /// A result's label on the map (and in the map's hover readout).
  const resultText = (r, several) => `${probeLabel(r, '#', several)}  F ${fmt(r.f_ext_n, 1)} N · C ${fmt(r.collapsibility, 2)}${r.override ? ' · overridden' : ''}`;
  /// A pending request's label.
  const pendingText = (p, several) => `probe ${probeLabel(p, '', several)}? ${p.class}`;
  const RESULT_R = 7; // a result's disc, px
  const PENDING_R = 11; // a pending request's diamond, px (centre to corner)

  function drawResults() {
    for (const r of state.results.values()) {
      const verdict = effectiveVerdict(r);
      const colour = verdict === 'traversable' ? '#5cff5c' : '#ff3b3b';
      const outline = state.outlines.get(regionKey(r.robot, r.region_id));
      if (outline) polygon(outline, null, colour, 2);
    }
    for (const r of state.results.values()) {
      const colour = effectiveVerdict(r) === 'traversable' ? '#5cff5c' : '#ff3b3b';
      const [sx, sy] = toScreen(r.x_m, r.y_m);
      if (sx < -20 || sy < -20 || sx > cssW + 20 || sy > cssH + 20) continue;
      ctx.beginPath();
      ctx.arc(sx, sy, RESULT_R, 0, 2 * Math.PI);
      ctx.fillStyle = colour;
      ctx.fill();
      ctx.lineWidth = 2.5;
      ctx.strokeStyle = '#000';
      ctx.stroke();
    }
  }

  function drawPending() {
    for (const p of state.pending.values()) {
      polygon(p.outline, 'rgba(255,152,0,0.18)', '#ff9800', 2.5, [8, 5]);
      const [sx, sy] = toScreen(p.x_m, p.y_m);
      ctx.beginPath();
      ctx.moveTo(sx, sy - PENDING_R);
      ctx.lineTo(sx + PENDING_R, sy);
      ctx.lineTo(sx, sy + PENDING_R);
      ctx.lineTo(sx - PENDING_R, sy);
      ctx.closePath();
      ctx.fillStyle = '#ff9800';
      ctx.fill();
      ctx.lineWidth = 2.5;
      ctx.strokeStyle = '#000';
      ctx.stroke();
      ctx.fillStyle = '#000';
      ctx.font = '900 13px system-ui, sans-serif';
      ctx.textAlign = 'center';
      ctx.textBaseline = 'middle';
      ctx.fillText('?', sx, sy + 1);
      ctx.textAlign = 'left';
      ctx.textBaseline = 'alphabetic';
    }
  }

  // ---- probe labels: placed anew each frame so that no two overlap ----
  //
  // Greedy, in a stable order of importance: the selected result, then the pending requests
  // (soonest deadline first), then the results, newest (highest probe id) first. Each label takes
  // the first free one of LABEL_SPOTS about its marker: beside it (right, left, above, below, the
  // four corners), then farther out (with a thin leader line to the marker). "Free" means inside
  // the canvas and clear of the labels placed before it, of every probe's marker, of the robots
  // (body, heading, name tag) and their goals (circle, flag, tag), of the scale bar and of what
  // lies over the canvas (the map's buttons, hint, banner and legend). A label with no free spot
  // is left out (its marker stays; the probe list and the map's hover readout still name it),
  // except that the selected result's and the pending requests' labels may, as a last resort,
  // lie over other probes' markers. Boxes are kept in a grid of LABEL_CELL px
  // buckets: 300 results crowded on the canvas (most of them left out, so trying every spot)
  // take 2 to 5 ms a frame in headless Chromium on a small machine (web/dev/probe_labels.mjs
  // prints it); the nine probes of `fake_server.py --cluster`, under 1 ms.
  const LABEL_GAP = 3; // px between a label and its marker, and at least between two labels
  const LABEL_CELL = 32;
  // The directions from the marker, in the order tried; LABEL_SPOTS adds how far beyond the
  // marker's edge (px): next to it, then farther out with a leader line.
  const LABEL_DIRS = [[1, 0], [-1, 0], [0, -1], [0, 1], [0.7, -0.7], [0.7, 0.7], [-0.7, -0.7], [-0.7, 0.7]];
  const LABEL_SPOTS = [0, 22, 50, 80].flatMap((d) => LABEL_DIRS.map(([dx, dy]) => [dx, dy, d]));
  let clearBoxes = []; // this frame's boxes that probe labels keep clear of ({x0, y0, x1, y1, what})
  let lastLayout = { placed: [], dropped: [], clear: [], ms: 0 };

  /// Registers a box (a robot, a goal, their tags, an overlay) for the probe labels to keep clear of.
  function keepClear(b, what) {
    clearBoxes.push({ x0: b.x0, y0: b.y0, x1: b.x1, y1: b.y1, what });
  }

  /// Boxes on the canvas in buckets of LABEL_CELL px: `add(box)`, and `hits(x0, y0, x1, y1,
  /// owner, labelsOnly)`: whether that box grown by LABEL_GAP meets one, other than the marker of
  /// `owner` (its own), and other than any marker if `labelsOnly`. No allocation per query.
  function boxGrid() {
    const cols = Math.max(1, Math.ceil(cssW / LABEL_CELL));
    const rows = Math.max(1, Math.ceil(cssH / LABEL_CELL));
    const buckets = new Array(cols * rows);
    const col = (x) => Math.min(cols - 1, Math.max(-1, Math.floor(x / LABEL_CELL)));
    const row = (y) => Math.min(rows - 1, Math.max(-1, Math.floor(y / LABEL_CELL)));
    return {
      add(b) {
        const i0 = Math.max(0, col(b.x0)), i1 = col(b.x1), j0 = Math.max(0, row(b.y0)), j1 = row(b.y1);
        for (let j = j0; j <= j1; j++) {
          for (let i = i0; i <= i1; i++) (buckets[j * cols + i] ||= []).push(b);
        }
      },
      hits(bx0, by0, bx1, by1, owner, labelsOnly) {
        const x0 = bx0 - LABEL_GAP, y0 = by0 - LABEL_GAP, x1 = bx1 + LABEL_GAP, y1 = by1 + LABEL_GAP;
        const i0 = Math.max(0, col(x0)), i1 = col(x1), j0 = Math.max(0, row(y0)), j1 = row(y1);
        for (let j = j0; j <= j1; j++) {
          for (let i = i0; i <= i1; i++) {
            const bucket = buckets[j * cols + i];
            if (bucket === undefined) continue;
            for (let k = 0; k < bucket.length; k++) {
              const o = bucket[k];
              if (o.x0 < x1 && x0 < o.x1 && o.y0 < y1 && y0 < o.y1 && !(o.owner !== undefined && (labelsOnly || o.owner === owner))) return true;
            }
          }
        }
        return false;
      },
    };
  }

  /// The box of a DOM element over the canvas (the map's buttons, the legend), or null.
  function overlayBox(id) {
    const e = document.getElementById(id);
    if (!e || e.hidden) return null;
    const r = e.getBoundingClientRect();
    if (!r.width || !r.height) return null;
    const c = canvas.getBoundingClientRect();
    return { x0: r.left - c.left, y0: r.top - c.top, x1: r.right - c.left, y1: r.bottom - c.top };
  }

  /// Places and draws the probes' labels (see above); runs after every marker is drawn, so that
  /// labels and their leader lines lie over the paths and trails but never over a marker.
  function drawProbeLabels() {
    const t0 = performance.now();
    for (const id of ['map-tools', 'map-hint', 'map-banner', 'legend']) {
      const b = overlayBox(id);
      if (b) keepClear(b, `#${id}`);
    }
    keepClear(scaleBarBox(), 'scale bar');
    const grid = boxGrid();
    for (const b of clearBoxes) grid.add(b);
    // The probes on the canvas, in their order of importance, each with its marker's box.
    const items = [];
    const onCanvas = (sx, sy, m) => sx + m > 0 && sy + m > 0 && sx - m < cssW && sy - m < cssH;
    const pending = [...state.pending.values()].sort((a, b) =>
      ((a.deadline_s ?? Infinity) - (b.deadline_s ?? Infinity)) || byProbeId(a, b));
    for (const p of pending) {
      const [sx, sy] = toScreen(p.x_m, p.y_m);
      const m = PENDING_R + 1.5;
      if (onCanvas(sx, sy, m)) items.push({ key: keyOf(p), kind: 'pending', p, sx, sy, m, rank: 1 });
    }
    for (const r of state.results.values()) {
      const [sx, sy] = toScreen(r.x_m, r.y_m);
      const m = RESULT_R + 1.5;
      const key = keyOf(r);
      if (onCanvas(sx, sy, m)) items.push({ key, kind: 'result', p: r, sx, sy, m, rank: key === state.selectedProbe ? 0 : 2 });
    }
    items.sort((a, b) => (a.rank - b.rank) || (a.rank === 2 ? byProbeId(b.p, a.p) : 0));
    for (const it of items) grid.add({ x0: it.sx - it.m, y0: it.sy - it.m, x1: it.sx + it.m, y1: it.sy + it.m, owner: it.key });
    const placed = [];
    const dropped = [];
    const several = severalRobots();
    const xMax = cssW - 2;
    const yMax = cssH - 2;
    for (const it of items) {
      const text = it.kind === 'pending' ? pendingText(it.p, several) : resultText(it.p, several);
      const w = labelWidth(text);
      let box = null;
      let far = 0;
      // The selected probe's and the pending requests' labels may, as a last resort, lie over
      // other probes' markers (never over a label, a robot or a goal).
      for (const labelsOnly of it.rank <= 1 ? [false, true] : [false]) {
        for (const [dx, dy, d] of LABEL_SPOTS) {
          const reach = it.m + LABEL_GAP + d;
          const ax = it.sx + dx * reach;
          const ay = it.sy + dy * reach;
          const x0 = dx > 0 ? ax : dx < 0 ? ax - w : ax - w / 2;
          const y0 = dy > 0 ? ay : dy < 0 ? ay - LABEL_H : ay - LABEL_H / 2;
          const x1 = x0 + w;
          const y1 = y0 + LABEL_H;
          if (x0 < 2 || y0 < 2 || x1 > xMax || y1 > yMax || grid.hits(x0, y0, x1, y1, it.key, labelsOnly)) continue;
          box = { x0, y0, x1, y1 };
          far = d;
          break;
        }
        if (box) break;
      }
      if (!box) {
        dropped.push(it.key);
        continue;
      }
      grid.add(box);
      placed.push({ key: it.key, kind: it.kind, text, x0: box.x0, y0: box.y0, x1: box.x1, y1: box.y1, anchor: [it.sx, it.sy], leader: far > 0, it });
    }
    // Leader lines first, then the labels over them.
    for (const l of placed) {
      if (!l.leader) continue;
      const tx = Math.min(Math.max(l.anchor[0], l.x0), l.x1);
      const ty = Math.min(Math.max(l.anchor[1], l.y0), l.y1);
      const len = Math.hypot(tx - l.anchor[0], ty - l.anchor[1]) || 1;
      const fx = l.anchor[0] + ((tx - l.anchor[0]) * l.it.m) / len;
      const fy = l.anchor[1] + ((ty - l.anchor[1]) * l.it.m) / len;
      for (const [c, lw] of [['rgba(0,0,0,0.85)', 3.5], ['#ffffff', 1.5]]) {
        ctx.strokeStyle = c;
        ctx.lineWidth = lw;
        ctx.beginPath();
        ctx.moveTo(fx, fy);
        ctx.lineTo(tx, ty);
        ctx.stroke();
      }
    }
    for (const l of placed) {
      const bg = l.kind === 'pending' ? '#ffcf7a' : l.key === state.selectedProbe ? '#fff27a' : '#ffffff';
      drawLabel(l.text, l, bg, '#000');
      delete l.it;
    }
    lastLayout = { placed, dropped, clear: clearBoxes, ms: performance.now() - t0 };
  }

  /// The probe nearest to the canvas point (sx, sy) whose marker lies within `px`, or null.
  function probeAt(sx, sy, px = 12) {
    let best = null;
    let bestD = px;
    for (const [kind, m] of [['pending', state.pending], ['result', state.results]]) {
      for (const p of m.values()) {
        const [x, y] = toScreen(p.x_m, p.y_m);
        const d = Math.hypot(x - sx, y - sy);
        if (d <= bestD) { best = { kind, p }; bestD = d; }
      }
    }
    return best;
  }

  function drawRobotPlan(r) {
    // The trail over the path: where the robot went matters more than where it meant to go.
    if (r.path && Array.isArray(r.path.waypoints)) haloLine(r.path.waypoints, '#ff5cf0', 3.5);
    if (r.trail && r.trail.length > 1) haloLine(r.trail, '#7fd7ff', 2, [2, 4]);
    if (r.goal) {
      const [gx, gy] = toScreen(r.goal.x_m, r.goal.y_m);
      const tolPx = Math.max(6, (r.goal.tolerance_m || 0) * view.scale);
      ctx.beginPath();
      ctx.arc(gx, gy, tolPx, 0, 2 * Math.PI);
      ctx.fillStyle = 'rgba(255,92,240,0.25)';
      ctx.fill();
      ctx.lineWidth = 4.5;
      ctx.strokeStyle = '#000';
      ctx.stroke();
      ctx.lineWidth = 2.5;
      ctx.strokeStyle = '#ff5cf0';
      ctx.stroke();
      // A flag on a pole, planted at the goal.
      ctx.lineWidth = 3;
      ctx.strokeStyle = '#000';
      ctx.beginPath();
      ctx.moveTo(gx, gy);
      ctx.lineTo(gx, gy - 30);
      ctx.stroke();
      ctx.fillStyle = '#ff5cf0';
      ctx.beginPath();
      ctx.moveTo(gx, gy - 30);
      ctx.lineTo(gx + 18, gy - 24);
      ctx.lineTo(gx, gy - 18);
      ctx.closePath();
      ctx.fill();
      ctx.lineWidth = 1.5;
      ctx.stroke();
      keepClear({ x0: gx - tolPx - 2, y0: gy - tolPx - 2, x1: gx + tolPx + 2, y1: gy + tolPx + 2 }, `goal ${r.id}: circle`);
      keepClear({ x0: gx - 2, y0: gy - 32, x1: gx + 20, y1: gy }, `goal ${r.id}: flag`);
      tag(`goal ${r.id}`, gx + 20, gy - 24, '#ffffff', '#000');
    }
  }

  function drawRobot(r, colour) {
    if (!r.pose) return;
    const { x_m: x, y_m: y, heading_rad: th } = r.pose;
    const L = (r.footprint && r.footprint.length_m) || 0.8;
    const W = (r.footprint && r.footprint.width_m) || 0.5;
    const c = Math.cos(th);
    const s = Math.sin(th);
    const corner = (a, b) => [x + a * c - b * s, y + a * s + b * c];
    const body = [corner(L / 2, W / 2), corner(-L / 2, W / 2), corner(-L / 2, -W / 2), corner(L / 2, -W / 2)];
    const live = r.online && !r.stopped;
    const fill = !r.online ? 'rgba(120,120,120,0.6)' : r.stopped ? 'rgba(211,0,26,0.55)' : 'rgba(255,255,255,0.35)';
    polygon(body, fill, r.online ? colour : '#bbbbbb', r.id === state.selectedRobot ? 3.5 : 2.5, r.online ? null : [5, 4]);
    // Heading: an arrow from the centre past the front edge, at least 18 px long.
    const lenM = Math.max(L * 0.75, 18 / view.scale);
    const tip = [x + c * lenM, y + s * lenM];
    haloLine([[x, y], tip], live ? colour : '#dddddd', 3);
    const [tx, ty] = toScreen(tip[0], tip[1]);
    const ang = Math.atan2(-s, c);
    ctx.beginPath();
    ctx.moveTo(tx + 9 * Math.cos(ang), ty + 9 * Math.sin(ang));
    ctx.lineTo(tx + 7 * Math.cos(ang + 2.3), ty + 7 * Math.sin(ang + 2.3));
    ctx.lineTo(tx + 7 * Math.cos(ang - 2.3), ty + 7 * Math.sin(ang - 2.3));
    ctx.closePath();
    ctx.fillStyle = live ? colour : '#dddddd';
    ctx.fill();
    ctx.lineWidth = 1.5;
    ctx.strokeStyle = '#000';
    ctx.stroke();
    const [sx, sy] = toScreen(x, y);
    // The body and the heading arrow, for the probe labels to keep clear of.
    const pts = body.map(([bx, by]) => toScreen(bx, by)).concat([[tx, ty]]);
    const xs = pts.map((q) => q[0]);
    const ys = pts.map((q) => q[1]);
    keepClear({ x0: Math.min(...xs) - 9, y0: Math.min(...ys) - 9, x1: Math.max(...xs) + 9, y1: Math.max(...ys) + 9 }, `robot ${r.id}`);
    const name = !r.online ? `${r.id} · OFFLINE` : r.stopped ? `${r.id} · STOPPED` : r.id;
    tag(name, sx, sy + Math.max(L, W) * view.scale / 2 + 18, !r.online ? '#dddddd' : r.stopped ? '#ffd9dc' : '#ffffff', r.stopped ? '#b00014' : '#000', 'center');
  }

  /// The scale bar's length (m, px) and place.
  function scaleBar() {
    const targetPx = 120;
    const raw = targetPx / view.scale;
    const pow = 10 ** Math.floor(Math.log10(raw));
    const m = [1, 2, 5, 10].map((k) => k * pow).find((v) => v * view.scale >= targetPx * 0.6) || pow;
    const px = m * view.scale;
    return { m, px, x0: cssW - 20 - px, y0: cssH - 52 };
  }
  function scaleBarBox() {
    const { px, x0, y0 } = scaleBar();
    return { x0: x0 - 9, y0: y0 - 21, x1: x0 + px + 9, y1: y0 + 11 };
  }

  function drawScaleBar() {
    const { m, px, x0, y0 } = scaleBar();
    ctx.fillStyle = 'rgba(255,255,255,0.94)';
    ctx.strokeStyle = '#000';
    ctx.lineWidth = 1.5;
    ctx.beginPath();
    ctx.roundRect(x0 - 8, y0 - 20, px + 16, 30, 4);
    ctx.fill();
    ctx.stroke();
    ctx.fillStyle = '#000';
    ctx.fillRect(x0, y0, px, 4);
    ctx.fillRect(x0, y0 - 5, 2, 9);
    ctx.fillRect(x0 + px - 2, y0 - 5, 2, 9);
    ctx.font = '700 12px system-ui, sans-serif';
    ctx.textAlign = 'center';
    ctx.fillText(`${m >= 1 ? m : m.toFixed(2)} m`, x0 + px / 2, y0 - 6);
    ctx.textAlign = 'left';
  }

  /// Counts the canvas pixels that are not the background colour (for tests: "did a map draw?").
  function countPixels() {
    const data = ctx.getImageData(0, 0, canvas.width, canvas.height).data;
    let n = 0;
    for (let i = 0; i < data.length; i += 4) {
      if (Math.abs(data[i] - MAP_BG[0]) > 3 || Math.abs(data[i + 1] - MAP_BG[1]) > 3 || Math.abs(data[i + 2] - MAP_BG[2]) > 3) n++;
    }
    return n;
  }

  function cellAt(x, y) {
    const h = state.map.header;
    if (!h) return null;
    const cx = Math.floor((x - h.origin_x_m) / h.resolution_m);
    const cy = Math.floor((y - h.origin_y_m) / h.resolution_m);
    if (cx < 0 || cy < 0 || cx >= h.width || cy >= h.height) return null;
    return cy * h.width + cx;
  }

  // ---- pointer: drag pans, a click (moving less than 6 px) sets the goal; wheel zooms ----
  let press = null;
  canvas.addEventListener('pointerdown', (ev) => {
    if (ev.button !== 0) return;
    canvas.setPointerCapture(ev.pointerId);
    press = { x: ev.clientX, y: ev.clientY, cx: view.cx, cy: view.cy, moved: false };
  });
  canvas.addEventListener('pointermove', (ev) => {
    updateReadout(ev);
    if (!press) return;
    const dx = ev.clientX - press.x;
    const dy = ev.clientY - press.y;
    if (!press.moved && Math.hypot(dx, dy) < 6) return;
    if (!press.moved) {
      press.moved = true;
      canvas.classList.add('panning');
      if (state.follow) setFollow(false);
      handMoved();
    }
    view.cx = press.cx - dx / view.scale;
    view.cy = press.cy + dy / view.scale;
    invalidate();
  });
  const endPress = (ev, cancelled) => {
    if (!press) return;
    const wasClick = !press.moved && !cancelled;
    press = null;
    canvas.classList.remove('panning');
    if (wasClick) {
      const r = canvas.getBoundingClientRect();
      const [x, y] = toWorld(ev.clientX - r.left, ev.clientY - r.top);
      setGoal(x, y);
    }
  };
  canvas.addEventListener('pointerup', (ev) => endPress(ev, false));
  canvas.addEventListener('pointercancel', (ev) => endPress(ev, true));
  canvas.addEventListener('pointerleave', () => { readout.textContent = ''; });
  canvas.addEventListener('wheel', (ev) => {
    ev.preventDefault();
    const r = canvas.getBoundingClientRect();
    const sx = ev.clientX - r.left;
    const sy = ev.clientY - r.top;
    const [wx, wy] = toWorld(sx, sy);
    const k = Math.exp(-ev.deltaY * (ev.deltaMode === 1 ? 0.05 : 0.0015));
    view.scale = Math.min(2000, Math.max(0.5, view.scale * k));
    // Keep the world point under the cursor where it was.
    view.cx = wx - (sx - cssW / 2) / view.scale;
    view.cy = wy + (sy - cssH / 2) / view.scale;
    if (state.follow) setFollow(false);
    handMoved();
    invalidate();
  }, { passive: false });

  const readout = document.getElementById('cursor-readout');
  function updateReadout(ev) {
    const r = canvas.getBoundingClientRect();
    const [x, y] = toWorld(ev.clientX - r.left, ev.clientY - r.top);
    const i = cellAt(x, y);
    let value = '';
    if (i !== null) {
      const v0 = LAYER_VIEWS[state.layer];
      const names = resolveSources(state.layer, [...state.map.layers.keys()], state.varianceLayer);
      const vals = names.map((n) => (n ? state.map.layers.get(n)[i] : NaN));
      if (v0.kind === 'semantic') {
        value = vals.every(Number.isNaN) ? 'unknown' : `plants ${fmt(vals[0], 2)} · water ${fmt(vals[1], 2)}`;
      } else if (Number.isNaN(vals[0])) {
        value = 'unknown';
      } else if (v0.kind === 'bands') {
        value = `T ${fmt(vals[0], 3)}`;
      } else if (v0.range === 'auto-log') {
        value = `${names[0]} ${vals[0].toExponential(2)}`;
      } else {
        const d = v0.toDisplay ? v0.toDisplay(vals[0]) : vals[0];
        value = `${v0.label.toLowerCase()} ${fmt(d, (v0.digits ?? 2) + 1)} ${v0.unit.split(',')[0]}`;
      }
      value = ` · ${value}`;
    }
    // Over a probe's marker: its label too (the map may have had no room to draw it).
    const hit = probeAt(ev.clientX - r.left, ev.clientY - r.top);
    const name = hit ? (hit.kind === 'pending' ? pendingText(hit.p) : resultText(hit.p)) : '';
    readout.textContent = `${name ? `${name} · ` : ''}x ${fmt(x, 2)}  y ${fmt(y, 2)} m${value}`;
    if (name) canvas.title = name;
    else if (canvas.hasAttribute('title')) canvas.removeAttribute('title');
  }

  // A resize redraws; while auto-fitting, the draw fits the new size.
  new ResizeObserver(() => resize()).observe(canvas);
  resize();
  setAutoFit(view.autoFit);

  return {
    invalidate,
    fit,
    handMoved,
    centreOn(x, y) { handMoved(); view.cx = x; view.cy = y; invalidate(); },
    range: () => range,
    stats: () => ({ ...stats, mapPixels: countPixels(), canvas: { width: canvas.width, height: canvas.height } }),
    view,
    toScreen,
  };
})();

function setGoal(x, y) {
  const id = state.selectedRobot;
  if (!id) {
    toast('error', 'No robot to send a goal to');
    logLocal('error', 'goal not sent: no robot');
    return;
  }
  write(`/api/v1/robots/${encodeURIComponent(id)}/goal`, { x_m: round3(x), y_m: round3(y) }, `goal (${fmt(x, 2)}, ${fmt(y, 2)}) for ${id}`);
}

// ============================================================================================
// Panels
// ============================================================================================

const $ = (id) => document.getElementById(id);

function el(tag, attrs, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === undefined || v === null) continue;
    if (k === 'class') e.className = v;
    else if (k.startsWith('on')) e.addEventListener(k.slice(2), v);
    else e.setAttribute(k, v);
  }
  for (const c of children) if (c !== null && c !== undefined) e.append(c);
  return e;
}

/// Makes `nodes` the children of `parent`, touching the DOM only if they differ: replacing a
/// button with itself still detaches it for a moment, and a click whose press and release
/// straddle that is lost (robot messages re-render the panels up to 10 times a second).
function setChildren(parent, nodes) {
  const kids = parent.children;
  if (kids.length === nodes.length && nodes.every((n, i) => kids[i] === n)) return;
  parent.replaceChildren(...nodes);
}

function fmt(v, digits) {
  return typeof v === 'number' && Number.isFinite(v) ? v.toFixed(digits) : '–';
}
function round3(v) {
  return Math.round(v * 1000) / 1000;
}
function fmtTime(t) {
  if (typeof t !== 'number' || !Number.isFinite(t)) return '--:--';
  const s = Math.max(0, Math.floor(t));
  const hh = Math.floor(s / 3600);
  const mm = String(Math.floor((s % 3600) / 60)).padStart(2, '0');
  const ss = String(s % 60).padStart(2, '0');
  return hh ? `${hh}:${mm}:${ss}` : `${mm}:${ss}`;
}

function renderAll() {
  renderRobotSelect();
  renderVarianceSelect();
  renderStatus();
  renderProbes();
  renderPolicy();
  renderForce();
  renderLog();
  renderBanner();
  renderConn();
  sweepProbeToasts();
  mapView.invalidate();
}

// ---- connection pill ----
function renderConn() {
  const pill = $('ws-state');
  let cls;
  let text;
  if (state.conn === 'open') { cls = 'pill-ok'; text = 'live'; }
  else if (state.conn === 'connecting') { cls = 'pill-warn'; text = 'connecting…'; }
  else {
    cls = 'pill-bad';
    const secs = Math.max(0, Math.ceil((state.retryAtMs - performance.now()) / 1000));
    text = `disconnected, retrying${secs ? ` in ${secs} s` : '…'}`;
  }
  pill.className = `pill ${cls}`;
  if (pill.textContent !== text) pill.textContent = text;
  pill.dataset.state = state.conn;
}

// ---- robot selector ----
function renderRobotSelect() {
  const sel = $('robot-select');
  const ids = [...state.robots.keys()];
  const have = [...sel.options].map((o) => o.value);
  const want = ids.length ? ids : [''];
  if (want.join('\n') !== have.join('\n')) {
    sel.replaceChildren(...want.map((id) => el('option', { value: id }, id || 'none')));
  }
  sel.value = state.selectedRobot || '';
  const r = state.robots.get(state.selectedRobot);
  const resume = $('resume');
  resume.textContent = r ? `RESUME ${r.id}` : 'RESUME';
  resume.disabled = !r;
}

// ---- status: one row per robot; ages tick every 250 ms ----
function renderStatus() {
  const box = $('robot-status');
  if (!state.robots.size) {
    if (!box.querySelector('p')) box.replaceChildren(el('p', { class: 'muted' }, 'no robot yet'));
  } else {
    const rows = [];
    let k = 0;
    for (const r of state.robots.values()) {
      let row = box.querySelector(`[data-robot-id="${CSS.escape(r.id)}"]`);
      if (!row) {
        row = el('div', { class: 'robot-row', 'data-robot-id': r.id, onclick: () => selectRobot(r.id) },
          el('div', { class: 'name' }, el('span', { class: 'dot' }), el('span', { class: 'id' })),
          el('span', { class: 'online pill' }),
          el('div', { class: 'mode' }),
          el('div', { class: 'facts' },
            el('span', {}, 'map ', el('b', { class: 'rate' })),
            el('span', {}, 'last msg ', el('b', { class: 'age' })),
            el('span', { class: 'pos' })));
      }
      row.classList.toggle('selected', r.id === state.selectedRobot);
      row.querySelector('.dot').style.background = ROBOT_COLOURS[k++ % ROBOT_COLOURS.length];
      row.querySelector('.id').textContent = r.id;
      const stuck = r.mode === 'stuck';
      const mode = r.stopped ? `STOPPED${r.reason ? ` (${r.reason})` : ''}`
        : stuck ? `STUCK${r.reason ? ` · ${r.reason}` : ''}`
        : `${r.mode || '?'}${r.reason ? ` · ${r.reason}` : ''}`;
      const modeEl = row.querySelector('.mode');
      modeEl.textContent = mode;
      modeEl.title = mode;
      modeEl.classList.toggle('dead', !!r.stopped);
      modeEl.classList.toggle('stuck', stuck);
      const online = row.querySelector('.online');
      online.textContent = r.online ? 'online' : 'OFFLINE';
      online.className = `online pill ${r.online ? 'pill-ok' : 'pill-bad'}`;
      row.querySelector('.rate').textContent = `${fmt(r.map_rate_hz, 1)} Hz`;
      row.querySelector('.pos').textContent = r.pose ? `(${fmt(r.pose.x_m, 1)}, ${fmt(r.pose.y_m, 1)}) m` : 'no pose';
      rows.push(row);
    }
    setChildren(box, rows);
  }
  tickStatus();
}

function tickStatus() {
  const t = nowS();
  $('mission-time').textContent = t === null ? '' : `mission ${fmtTime(t)}`;
  for (const r of state.robots.values()) {
    const row = $('robot-status').querySelector(`[data-robot-id="${CSS.escape(r.id)}"]`);
    if (!row) continue;
    const age = typeof r.last_message_age_s === 'number' ? r.last_message_age_s + (performance.now() - r.receivedAtMs) / 1000 : NaN;
    const ageEl = row.querySelector('.age');
    ageEl.textContent = Number.isFinite(age) ? `${age < 10 ? age.toFixed(1) : age.toFixed(0)} s` : '–';
    ageEl.className = `age ${age > 5 ? 'dead' : age > 1.5 ? 'stale' : ''}`;
    const rateEl = row.querySelector('.rate');
    rateEl.className = `rate ${!(r.map_rate_hz > 0) ? 'dead' : r.map_rate_hz < 2 ? 'stale' : ''}`;
  }
}

function selectRobot(id) {
  if (!state.robots.has(id)) return;
  state.selectedRobot = id;
  renderRobotSelect();
  renderStatus();
  renderBanner();
  mapView.invalidate();
}

function renderBanner() {
  const banner = $('map-banner');
  const msgs = [];
  for (const r of state.robots.values()) {
    if (r.no_path) msgs.push(`No path for ${r.id}: ${r.no_path}`);
    if (!r.online) msgs.push(`${r.id} is OFFLINE`);
  }
  banner.hidden = !msgs.length;
  banner.textContent = msgs.join(' · ');
}

// ---- probes: keyed entries, so that countdown updates never rebuild a button under a finger ----
function renderProbes() {
  const pendingList = $('pending-list');
  const want = [...state.pending.values()].sort((a, b) => (a.deadline_s ?? Infinity) - (b.deadline_s ?? Infinity));
  const keep = [];
  for (const p of want) {
    let e = pendingList.querySelector(`[data-probe-key="${CSS.escape(keyOf(p))}"]`);
    if (!e) e = pendingEntry(p);
    // The name changes when a second robot becomes known ("Probe 3" -> "Probe alpha #3").
    const title = e.querySelector('.head .title');
    const text = pendingTitle(p);
    if (title.textContent !== text) title.textContent = text;
    keep.push(e);
  }
  setChildren(pendingList, keep);
  const count = $('pending-count');
  count.textContent = state.pending.size ? String(state.pending.size) : '';

  const resultList = $('result-list');
  const results = [...state.results.values()].sort((a, b) => byProbeId(b, a));
  const rows = results.map((r) => {
    let e = resultList.querySelector(`[data-probe-key="${CSS.escape(keyOf(r))}"]`);
    if (!e) e = resultEntry(r);
    updateResultEntry(e, r);
    return e;
  });
  setChildren(resultList, rows);
  tickProbes();
}

/// The attributes naming a probe's entry: data-probe-key (what the console looks entries up by),
/// and its robot and probe id apart, for tests and scripts.
function probeAttrs(p) {
  return { 'data-probe-key': keyOf(p), 'data-robot': String(p.robot ?? ''), 'data-probe-id': String(p.probe_id) };
}

const pendingTitle = (p) => ` Probe ${probeLabel(p, '')} · region ${p.region_id} · ${fmt(p.area_m2, 1)} m²`;

function pendingEntry(p) {
  const e = el('div', { class: 'probe pending', ...probeAttrs(p), 'data-region-id': String(p.region_id) },
    el('div', { class: 'head' }, el('span', { class: `badge ${p.class}` }, String(p.class).toUpperCase()), el('span', { class: 'title' }, pendingTitle(p))),
    el('div', { class: 'where', title: 'Show on the map', style: 'cursor:pointer', onclick: () => mapView.centreOn(p.x_m, p.y_m) },
      `at (${fmt(p.x_m, 2)}, ${fmt(p.y_m, 2)}) m · ${p.robot || ''} · requested ${fmtTime(p.stamp_s)}`),
    el('div', { class: 'countdown' }, el('div', { class: 'bar' }, el('i')), el('span', { class: 'secs' })),
    el('div', { class: 'actions' },
      el('button', { type: 'button', class: 'approve', onclick: () => decide(p, 'approve', e) }, 'Approve'),
      el('button', { type: 'button', class: 'deny', onclick: () => decide(p, 'deny', e) }, 'Deny')),
    el('div', { class: 'note' }));
  return e;
}

async function decide(p, action, entry) {
  const buttons = entry.querySelectorAll('button');
  buttons.forEach((b) => { b.disabled = true; });
  entry.classList.add('busy');
  const ok = await write(`/api/v1/probes/${encodeURIComponent(p.probe_id)}/${action}`, probeBody(p), `${action} probe ${probeLabel(p, '')}`);
  entry.classList.remove('busy');
  if (ok) {
    // The base's probe_request message (state approved/denied) removes the entry.
    entry.querySelector('.note').textContent = action === 'approve' ? 'approved, waiting for the robot…' : 'denied';
  } else {
    buttons.forEach((b) => { b.disabled = false; });
  }
}

function tickProbes() {
  const t = nowS();
  for (const e of $('pending-list').children) {
    const p = state.pending.get(e.dataset.probeKey);
    if (!p) continue;
    const cd = e.querySelector('.countdown');
    const secs = cd.querySelector('.secs');
    const bar = cd.querySelector('.bar i');
    if (p.deadline_s === null || p.deadline_s === undefined || t === null) {
      secs.textContent = 'no deadline';
      bar.style.width = '100%';
      cd.classList.remove('urgent');
      continue;
    }
    const left = Math.max(0, p.deadline_s - t);
    const total = Math.max(1, p.deadline_s - (p.stamp_s ?? p.deadline_s - (state.policy.timeout_s || 30)));
    secs.textContent = `${Math.ceil(left)} s left`;
    bar.style.width = `${Math.min(100, (100 * left) / total)}%`;
    cd.classList.toggle('urgent', left <= 10);
  }
}

function resultEntry(r) {
  const key = keyOf(r);
  const e = el('div', { class: 'probe result', ...probeAttrs(r), onclick: (ev) => {
    if (ev.target.closest('button')) return;
    state.selectedProbe = key;
    renderProbes();
    renderForce();
    mapView.invalidate();
  } },
  el('div', { class: 'head' }),
  el('div', { class: 'where facts' }),
  el('div', { class: 'where pos' }),
  el('div', { class: 'actions override' },
    el('button', { type: 'button', class: 'override-traversable', title: 'Override: the region is traversable', onclick: () => override(key, 'traversable', e) }, 'Traversable'),
    el('button', { type: 'button', class: 'override-impassable', title: 'Override: the region is impassable', onclick: () => override(key, 'impassable', e) }, 'Impassable')));
  return e;
}

function updateResultEntry(e, r) {
  const verdict = r.override || r.verdict;
  const head = e.querySelector('.head');
  head.replaceChildren(...[
    el('span', { class: `badge ${verdict}` }, String(verdict).toUpperCase()),
    r.override ? el('span', { class: 'badge overridden', title: `the robot said ${r.verdict}` }, 'OVERRIDE') : null,
    ` Probe ${probeLabel(r, '')} · region ${r.region_id}`].filter(Boolean));
  e.querySelector('.facts').textContent = `F_ext ${fmt(r.f_ext_n, 1)} N · F_hard ${fmt(r.f_hard_n, 0)} N · C ${fmt(r.collapsibility, 2)}`;
  e.querySelector('.pos').textContent = `at (${fmt(r.x_m, 2)}, ${fmt(r.y_m, 2)}) m · ${r.robot || ''}${r.override ? ` · robot said ${r.verdict}` : ''}`;
  e.querySelector('.override-traversable').setAttribute('aria-pressed', String(r.override === 'traversable'));
  e.querySelector('.override-impassable').setAttribute('aria-pressed', String(r.override === 'impassable'));
  e.classList.toggle('selected', state.selectedProbe === keyOf(r));
}

async function override(key, verdict, entry) {
  // The result as it is now (a re-sent probe_result replaces the object the entry was made from).
  const r = state.results.get(key);
  if (!r) return;
  const buttons = entry.querySelectorAll('button');
  buttons.forEach((b) => { b.disabled = true; });
  await write(`/api/v1/probes/${encodeURIComponent(r.probe_id)}/override`, probeBody(r, { verdict }), `override probe ${probeLabel(r, '')} to ${verdict}`);
  buttons.forEach((b) => { b.disabled = false; });
}

// ---- policy ----
function renderPolicy() {
  const mode = $('policy-mode');
  const timeout = $('policy-timeout');
  if (document.activeElement !== mode) mode.value = state.policy.mode;
  if (document.activeElement !== timeout) timeout.value = String(state.policy.timeout_s ?? '');
}

async function sendPolicy() {
  const mode = $('policy-mode').value;
  const timeoutS = Number($('policy-timeout').value);
  if ($('policy-timeout').value.trim() === '' || !Number.isFinite(timeoutS) || timeoutS < 0) {
    toast('error', 'Policy timeout must be a number of seconds, 0 or more');
    renderPolicy();
    return;
  }
  const ok = await write('/api/v1/policy', { mode, timeout_s: timeoutS }, `policy ${mode}, timeout ${timeoutS} s`);
  // No WebSocket message carries the policy (console-api.md), so a successful write is the news.
  if (ok) state.policy = { mode, timeout_s: timeoutS };
  renderPolicy();
}

// ---- force plot (the paper's figure 8): force over time, F_hard dashed ----
const FORCE_COLOURS = ['#0b4fb3', '#c2410c', '#15803d', '#7e22ce', '#be123c', '#0e7490', '#854d0e', '#475569'];

/// The colour of colour slot `i`: the palette's, then hues a golden angle apart.
const forceColour = (i) => (i < FORCE_COLOURS.length ? FORCE_COLOURS[i] : `hsl(${Math.round((i * 137.508) % 360)}, 70%, 35%)`);

/// The colour slot of each curve on show, by probeKey (two robots' probe 1 are two curves). A
/// curve takes the lowest slot that no other curve on show holds when it first shows, and keeps
/// it while it shows: no two curves share a colour, and none changes colour as results arrive.
const forceSlots = new Map();
function assignForceColours(results) {
  const shown = new Set(results.map(keyOf));
  for (const key of [...forceSlots.keys()]) if (!shown.has(key)) forceSlots.delete(key);
  const taken = new Set(forceSlots.values());
  for (const x of results) {
    const key = keyOf(x);
    if (forceSlots.has(key)) continue;
    let slot = 0;
    while (taken.has(slot)) slot++;
    forceSlots.set(key, slot);
    taken.add(slot);
  }
  return (x) => forceColour(forceSlots.get(keyOf(x)));
}

/// Lays out legend items `widths` wide in rows starting at `x0`, `gap` apart, row `r` ending at
/// `rowRight(r)` (short of `fullRight` where the F_hard label is); an item wider than a whole
/// full row has one to itself. The items' `[x, row]`, or null when they need more than `maxRows`.
function layoutLegend(widths, x0, gap, rowRight, fullRight, maxRows) {
  const out = [];
  let row = 0;
  let x = x0;
  for (const w of widths) {
    while (x + w > rowRight(row) && !(x === x0 && rowRight(row) >= fullRight)) {
      row++;
      x = x0;
      if (row >= maxRows) return null;
    }
    out.push([x, row]);
    x += w + gap;
  }
  return out;
}

function renderForce() {
  const canvas = $('force-plot');
  const r = canvas.getBoundingClientRect();
  const dpr = window.devicePixelRatio || 1;
  const W = Math.max(10, r.width);
  const H = Math.max(10, r.height);
  if (canvas.width !== Math.round(W * dpr) || canvas.height !== Math.round(H * dpr)) {
    canvas.width = Math.round(W * dpr);
    canvas.height = Math.round(H * dpr);
  }
  const ctx = canvas.getContext('2d');
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  ctx.fillStyle = '#fff';
  ctx.fillRect(0, 0, W, H);
  const results = [...state.results.values()].filter((x) => Array.isArray(x.force_samples_n) && x.force_samples_n.length && x.sample_rate_hz > 0)
    .sort(byProbeId);
  const sel = state.results.get(state.selectedProbe) || results[results.length - 1];
  const caption = $('force-caption');
  if (!results.length) {
    caption.textContent = '';
    ctx.fillStyle = '#4a4f55';
    ctx.font = '600 14px system-ui, sans-serif';
    ctx.fillText('No probe yet: each probe\'s force appears here.', 12, H / 2);
    return;
  }
  caption.textContent = sel ? `probe ${probeLabel(sel, '')}: F_ext ${fmt(sel.f_ext_n, 1)} N, C ${fmt(sel.collapsibility, 2)}` : '';
  const fHard = sel && Number.isFinite(sel.f_hard_n) ? sel.f_hard_n : 100;
  const colourOf = assignForceColours(results);
  let tMax = 0;
  let fMax = fHard;
  for (const x of results) {
    tMax = Math.max(tMax, (x.force_samples_n.length - 1) / x.sample_rate_hz);
    for (const f of x.force_samples_n) if (f > fMax) fMax = f;
  }
  tMax = Math.max(tMax, 0.1);
  fMax = niceCeil(fMax * 1.08);
  const pad = { l: 46, r: 10, t: 8, b: 30 };
  const pw = W - pad.l - pad.r;
  const ph = H - pad.t - pad.b;
  const X = (t) => pad.l + (t / tMax) * pw;
  const Y = (f) => pad.t + ph - (f / fMax) * ph;
  // Axes and ticks.
  ctx.strokeStyle = '#d4d6d8';
  ctx.lineWidth = 1;
  ctx.fillStyle = '#101214';
  ctx.font = '600 11px system-ui, sans-serif';
  const fStep = niceStep(fMax / 4);
  ctx.textAlign = 'right';
  for (let f = 0; f <= fMax + 1e-9; f += fStep) {
    ctx.beginPath();
    ctx.moveTo(pad.l, Math.round(Y(f)) + 0.5);
    ctx.lineTo(pad.l + pw, Math.round(Y(f)) + 0.5);
    ctx.stroke();
    ctx.fillText(String(Math.round(f)), pad.l - 5, Y(f) + 4);
  }
  ctx.textAlign = 'center';
  const tStep = niceStep(tMax / 5);
  for (let t = 0; t <= tMax + 1e-9; t += tStep) {
    ctx.fillText(tStep < 1 ? t.toFixed(1) : String(Math.round(t)), X(t), pad.t + ph + 14);
  }
  ctx.fillText('time (s)', pad.l + pw / 2, H - 3);
  ctx.save();
  ctx.translate(11, pad.t + ph / 2);
  ctx.rotate(-Math.PI / 2);
  ctx.fillText('force (N)', 0, 0);
  ctx.restore();
  ctx.strokeStyle = '#101214';
  ctx.lineWidth = 1.5;
  ctx.strokeRect(pad.l, pad.t, pw, ph);
  // F_hard reference, dashed.
  ctx.setLineDash([7, 5]);
  ctx.strokeStyle = '#b00014';
  ctx.lineWidth = 2;
  ctx.beginPath();
  ctx.moveTo(pad.l, Y(fHard));
  ctx.lineTo(pad.l + pw, Y(fHard));
  ctx.stroke();
  ctx.setLineDash([]);
  ctx.fillStyle = '#b00014';
  ctx.textAlign = 'right';
  ctx.font = '700 12px system-ui, sans-serif';
  const fHardText = `F_hard ${fmt(fHard, 0)} N`;
  const fHardAt = [pad.l + pw - 4, Y(fHard) - 5];
  ctx.fillText(fHardText, fHardAt[0], fHardAt[1]);
  const fHardBox = { x0: fHardAt[0] - ctx.measureText(fHardText).width, y0: fHardAt[1] - 10, y1: fHardAt[1] + 3 };
  // Each probe's curve; the selected one on top, thicker.
  const ordered = results.filter((x) => x !== sel).concat(sel ? [sel] : []);
  ctx.textAlign = 'left';
  for (const x of ordered) {
    const isSel = x === sel;
    ctx.strokeStyle = colourOf(x);
    ctx.globalAlpha = isSel ? 1 : 0.45;
    ctx.lineWidth = isSel ? 2.5 : 1.5;
    ctx.beginPath();
    x.force_samples_n.forEach((f, i) => {
      const px = X(i / x.sample_rate_hz);
      const py = Y(f);
      if (i === 0) ctx.moveTo(px, py);
      else ctx.lineTo(px, py);
    });
    ctx.stroke();
    ctx.globalAlpha = 1;
  }
  // The legend, one item per curve: in rows from the top left, wrapped at the plot's right edge
  // and short of the F_hard label; "+N more" ends it when it would take over half the plot.
  const ROW_H = 16;
  const GAP = 12;
  const x0 = pad.l + 6;
  const fullRight = pad.l + pw - 6;
  const rowTop = (row) => pad.t + 2 + row * ROW_H;
  const rowRight = (row) => (rowTop(row) < fHardBox.y1 && fHardBox.y0 < rowTop(row) + ROW_H ? Math.min(fullRight, fHardBox.x0 - GAP) : fullRight);
  const maxRows = Math.max(1, Math.floor(ph / 2 / ROW_H));
  const fontOf = (x) => (x === sel ? '800 12px system-ui, sans-serif' : '600 12px system-ui, sans-serif');
  const items = results.map((x) => {
    const text = probeLabel(x);
    ctx.font = fontOf(x);
    return { x, text, w: 18 + ctx.measureText(text).width };
  });
  let shown = items;
  let at = layoutLegend(items.map((i) => i.w), x0, GAP, rowRight, fullRight, maxRows);
  ctx.font = fontOf(null);
  for (let k = items.length - 1; !at && k >= 0; k--) {
    const text = `+${items.length - k} more`;
    shown = items.slice(0, k).concat([{ x: null, text, w: ctx.measureText(text).width }]);
    at = layoutLegend(shown.map((i) => i.w), x0, GAP, rowRight, fullRight, maxRows);
  }
  if (!at) return;
  shown.forEach((item, i) => {
    const [lx, row] = at[i];
    const base = rowTop(row) + 11;
    ctx.fillStyle = 'rgba(255,255,255,0.85)'; // readable over the curves
    ctx.fillRect(lx - 3, rowTop(row), item.w + 6, ROW_H - 1);
    if (item.x) {
      ctx.fillStyle = colourOf(item.x);
      ctx.fillRect(lx, base - 6, 14, 4);
    }
    ctx.fillStyle = '#101214';
    ctx.font = fontOf(item.x);
    ctx.fillText(item.text, item.x ? lx + 18 : lx, base);
  });
}
function niceStep(raw) {
  const p = 10 ** Math.floor(Math.log10(raw));
  return [1, 2, 2.5, 5, 10].map((k) => k * p).find((v) => v >= raw) || 10 * p;
}
function niceCeil(v) {
  const s = niceStep(v / 5);
  return Math.ceil(v / s) * s;
}

// ---- legend ----
function renderLegend() {
  const box = $('legend');
  const view = LAYER_VIEWS[state.layer];
  const names = resolveSources(state.layer, (state.mapMeta && state.mapMeta.layers) || [...state.map.layers.keys()], state.varianceLayer);
  const parts = [];
  const title = view.kind === 'ramp' && view.range === 'auto-log'
    ? `${names[0] || 'variance'} (log10, unit²)`
    : `${view.label} (${view.unit})`;
  parts.push(el('div', { class: 'legend-title' }, title));
  if (view.kind === 'bands') {
    const sw = el('div', { class: 'swatches' });
    for (const b of T_BANDS) sw.append(el('span', { class: 'swatch', style: `background: rgb(${b.rgb})` }), el('span', {}, b.label));
    sw.append(el('span', { class: 'swatch', style: `background: rgb(${UNKNOWN_RGB})` }), el('span', {}, 'unknown'));
    parts.push(sw);
  } else if (view.kind === 'semantic') {
    const sw = el('div', { class: 'swatches' });
    sw.append(el('span', { class: 'swatch', style: `background: rgb(${SEMANTIC.plants})` }), el('span', {}, `plants (p ≥ ${SEMANTIC.known})`));
    sw.append(el('span', { class: 'swatch', style: `background: rgb(${SEMANTIC.water})` }), el('span', {}, `water (p ≥ ${SEMANTIC.known})`));
    sw.append(el('span', { class: 'swatch', style: `background: rgb(${SEMANTIC.other})` }), el('span', {}, 'other ground (tint: weak evidence)'));
    sw.append(el('span', { class: 'swatch', style: `background: rgb(${UNKNOWN_RGB})` }), el('span', {}, 'unknown'));
    parts.push(sw);
  } else {
    const [lo, hi] = mapView.range();
    const d = view.digits ?? 2;
    const tick = (v) => (view.range === 'auto-log' ? `1e${v.toFixed(d)}` : `${v.toFixed(d)}`);
    parts.push(el('div', { class: 'ramp', style: `background: ${rampCss(RAMPS[view.ramp])}` }));
    parts.push(el('div', { class: 'ticks' }, el('span', {}, tick(lo)), el('span', {}, tick((lo + hi) / 2)),
      el('span', {}, `${tick(hi)}${Array.isArray(view.range) ? '+' : ''} ${view.range === 'auto-log' ? '' : view.unit.split(',')[0]}`)));
    const unknown = el('div', { class: 'swatches', style: 'margin-top:4px' },
      el('span', { class: 'swatch', style: `background: rgb(${UNKNOWN_RGB})` }), el('span', {}, view.note || 'unknown'));
    parts.push(unknown);
  }
  if (names.some((n) => !n) && state.mapMeta) parts.push(el('div', { class: 'note' }, 'this layer is not in the map'));
  box.replaceChildren(...parts);
}

function renderVarianceSelect() {
  const available = (state.mapMeta && state.mapMeta.layers) || [...state.map.layers.keys()];
  const variances = available.filter((n) => n.endsWith('variance'));
  const sel = $('variance-select');
  if ([...sel.options].map((o) => o.value).join() !== variances.join()) {
    sel.replaceChildren(...variances.map((n) => el('option', { value: n }, n.replace(/_variance$/, '') || n)));
  }
  if (!state.varianceLayer || !variances.includes(state.varianceLayer)) {
    state.varianceLayer = variances.includes('traversability_variance') ? 'traversability_variance' : variances[0] || null;
  }
  sel.value = state.varianceLayer || '';
  $('variance-field').hidden = state.layer !== 'variance';
}

// ---- log ----
let logRendered = 0;
function renderLog() {
  const list = $('log');
  const atBottom = list.scrollHeight - list.scrollTop - list.clientHeight < 30;
  if (logRendered > state.log.length || list.children.length !== logRendered) {
    list.replaceChildren();
    logRendered = 0;
  }
  for (let i = logRendered; i < state.log.length; i++) {
    const e = state.log[i];
    list.append(el('li', { class: `${e.level || 'info'}${e.local ? ' console' : ''}` }, el('time', {}, fmtTime(e.time_s)), el('span', {}, e.text)));
  }
  logRendered = state.log.length;
  while (list.children.length > 500) { list.firstChild.remove(); }
  if (list.children.length !== logRendered) logRendered = list.children.length;
  if (atBottom) list.scrollTop = list.scrollHeight;
}

// ---- toasts ----
/// Shows a toast for `ms` (errors 10 s, others 5 s by default); `text` is a string, or an array
/// of lines (the first one the title). Returns the toast's element.
function toast(level, text, ms) {
  const box = $('toasts');
  const body = Array.isArray(text)
    ? text.map((line, i) => el('div', { class: i ? 'line' : 'title' }, line))
    : [text];
  const t = el('div', { class: `toast ${level}`, role: level === 'error' ? 'alert' : 'status', title: 'click to dismiss' }, ...body);
  t.addEventListener('click', () => t.remove());
  box.append(t);
  while (box.children.length > 4) box.firstChild.remove();
  setTimeout(() => t.remove(), ms || (level === 'error' ? 10000 : 5000));
  return t;
}

// ---- save map: POST /api/v1/map/save; the saved files' paths, or the error, to the operator ----
const SAVED_FILE_ORDER = ['npz', 'yaml', 'pgm'];
let saveInFlight = false;

/// The saved files of a save's answer, as [[kind, path], ...] (npz, yaml, pgm first).
function savedFiles(answer) {
  const files = answer && typeof answer.files === 'object' && answer.files !== null ? answer.files : {};
  const kinds = SAVED_FILE_ORDER.filter((k) => k in files).concat(Object.keys(files).filter((k) => !SAVED_FILE_ORDER.includes(k)));
  return kinds.filter((k) => typeof files[k] === 'string').map((k) => [k, files[k]]);
}

async function saveMap() {
  if (saveInFlight) return;
  saveInFlight = true;
  const button = $('save-map');
  const hadFocus = document.activeElement === button;
  button.disabled = true;
  button.setAttribute('aria-busy', 'true');
  button.textContent = 'Saving…';
  try {
    const seqText = (a) => (typeof a.seq === 'number' ? ` (map seq ${a.seq})` : '');
    const answer = await write('/api/v1/map/save', {}, 'save map', (a) => {
      const files = savedFiles(a);
      return `saved${seqText(a)}${files.length ? `: ${files.map(([k, p]) => `${k} ${p}`).join(', ')}` : ''}`;
    });
    if (answer) {
      const files = savedFiles(answer);
      toast('info', [`Map saved${seqText(answer)}${files.length ? '' : ' (the base station named no files)'}`,
        ...files.map(([k, p]) => `${k}: ${p}`)], 20000);
    }
  } finally {
    saveInFlight = false;
    button.disabled = false;
    button.removeAttribute('aria-busy');
    button.textContent = 'Save map';
    // Disabling a focused button drops its focus: give it back to a keyboard user.
    if (hadFocus && (document.activeElement === document.body || document.activeElement === null)) button.focus();
  }
}

// ---- STOP / RESUME ----
async function stopAll() {
  const ids = [...state.robots.keys()];
  if (!ids.length) {
    toast('error', 'STOP: no robot known to the console');
    logLocal('error', 'STOP: no robot known to the console');
    return;
  }
  const button = $('stop');
  button.classList.add('sent');
  await Promise.all(ids.map((id) => write(`/api/v1/robots/${encodeURIComponent(id)}/stop`, { reason: 'operator' }, `STOP ${id}`)));
  button.classList.remove('sent');
}

function resumeSelected() {
  const id = state.selectedRobot;
  if (!id) return;
  write(`/api/v1/robots/${encodeURIComponent(id)}/resume`, {}, `resume ${id}`);
}

function setFollow(on) {
  state.follow = on;
  $('follow').setAttribute('aria-pressed', String(on));
  if (on) mapView.handMoved(); // following the robot replaces fitting the known area and goals
  mapView.invalidate();
}

// ============================================================================================
// Start-up
// ============================================================================================

function wire() {
  $('stop').addEventListener('click', stopAll);
  $('resume').addEventListener('click', resumeSelected);
  $('robot-select').addEventListener('change', (ev) => selectRobot(ev.target.value));
  $('layer-select').addEventListener('change', (ev) => {
    state.layer = ev.target.value;
    renderVarianceSelect();
    mapView.invalidate(true);
    renderLegend();
    ensureMap();
  });
  $('variance-select').addEventListener('change', (ev) => {
    state.varianceLayer = ev.target.value;
    mapView.invalidate(true);
    renderLegend();
    ensureMap();
  });
  $('policy-mode').addEventListener('change', sendPolicy);
  $('policy-timeout').addEventListener('change', sendPolicy);
  $('fit').addEventListener('click', () => { setFollow(false); mapView.fit(); });
  $('save-map').addEventListener('click', saveMap);
  $('follow').addEventListener('click', () => setFollow(!state.follow));
  new ResizeObserver(() => renderForce()).observe($('force-plot'));
  // Countdowns, ages and the retry countdown tick locally.
  setInterval(() => {
    tickStatus();
    tickProbes();
    renderConn();
  }, 250);
  // While the WebSocket is down, poll the snapshot, so that the console stays useful (and the
  // map follows: a newer map seq in the snapshot fetches the map).
  setInterval(() => {
    if (state.conn !== 'open') refreshSnapshot();
  }, SNAPSHOT_POLL_MS);
}

const ready = (async () => {
  wire();
  $('layer-select').value = state.layer;
  const mapSettled = new Promise((resolve) => { resolveMapSettled = resolve; });
  const ok = await refreshSnapshot();
  renderVarianceSelect();
  if (!ok) {
    // No snapshot: still try the map so that the operator sees something.
    ensureMap();
  }
  connect();
  // Ready once the first map fetch has settled (drawn or failed), bounded so tests never hang.
  await Promise.race([mapSettled, new Promise((r) => setTimeout(r, 5000))]);
  await new Promise((r) => { requestAnimationFrame(() => r()); setTimeout(r, 250); });
  return true;
})();

window.terraprobe = {
  state,
  ready,
  decodeMap,
  probeKey, // (robot, probe_id) -> the key of state.pending / state.results and of data-probe-key
  lastDrawStats: () => mapView.stats(),
};
