// Drives the console in headless Chromium over the DevTools protocol against fake_server.py:
// loads the page, checks the test hooks and ids, switches every layer (screenshots), clicks,
// drags and zooms the map, approves, denies and overrides probes, changes the policy, STOPs and
// RESUMEs, and checks that a failed write reaches the operator. No npm packages.
//
//   python3 web/dev/fake_server.py --port 8090 --frozen &
//   node --experimental-websocket web/dev/smoke.mjs http://127.0.0.1:8090/ /tmp/console-shots
//
// (Node 22 and later have WebSocket built in and need no flag.) Exits non-zero on a failure.

import { spawn } from 'node:child_process';
import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';

const url = process.argv[2] || 'http://127.0.0.1:8090/';
const shots = process.argv[3] || path.join(os.tmpdir(), 'console-shots');
const expectWs = !process.argv.includes('--no-ws');
fs.mkdirSync(shots, { recursive: true });
const chromium = process.env.CHROMIUM || '/usr/bin/chromium';
const port = 9300 + Math.floor(Math.random() * 500);
const profile = fs.mkdtempSync(path.join(os.tmpdir(), 'tp-chrome-'));
const browser = spawn(chromium, ['--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
  '--disable-background-networking', '--disable-component-update', '--disable-sync', `--user-data-dir=${profile}`,
  '--window-size=1366,768', `--remote-debugging-port=${port}`, 'about:blank'], { stdio: 'ignore' });

const sleep = (ms) => new Promise((r) => setTimeout(r, ms));
let failures = 0;
const check = (ok, what) => {
  console.log(`${ok ? 'ok  ' : 'FAIL'} ${what}`);
  if (!ok) failures++;
};

async function pageSocket() {
  for (let i = 0; i < 50; i++) {
    try {
      const list = await (await fetch(`http://127.0.0.1:${port}/json/list`)).json();
      const page = list.find((t) => t.type === 'page');
      if (page) return page.webSocketDebuggerUrl;
    } catch { /* not up yet */ }
    await sleep(200);
  }
  throw new Error('Chromium did not come up');
}

const ws = new WebSocket(await pageSocket());
await new Promise((r) => { ws.onopen = r; });
let nextId = 0;
const waiting = new Map();
const errors = [];
ws.onmessage = (ev) => {
  const m = JSON.parse(ev.data);
  if (m.id && waiting.has(m.id)) {
    const { resolve, reject } = waiting.get(m.id);
    waiting.delete(m.id);
    if (m.error) reject(new Error(m.error.message));
    else resolve(m.result);
  } else if (m.method === 'Runtime.exceptionThrown') {
    errors.push(m.params.exceptionDetails.exception?.description || m.params.exceptionDetails.text);
  } else if (m.method === 'Runtime.consoleAPICalled' && m.params.type === 'error') {
    errors.push(m.params.args.map((a) => a.value ?? a.description).join(' '));
  }
};
const send = (method, params = {}) => new Promise((resolve, reject) => {
  const id = ++nextId;
  waiting.set(id, { resolve, reject });
  ws.send(JSON.stringify({ id, method, params }));
});
const js = async (expression) => {
  const r = await send('Runtime.evaluate', { expression, awaitPromise: true, returnByValue: true });
  if (r.exceptionDetails) throw new Error(`${expression}: ${r.exceptionDetails.exception?.description}`);
  return r.result.value;
};
const until = async (expression, what, ms = 4000) => {
  const t0 = Date.now();
  while (Date.now() - t0 < ms) {
    if (await js(expression)) return check(true, what);
    await sleep(100);
  }
  return check(false, what);
};
const shot = async (name) => {
  const r = await send('Page.captureScreenshot', { format: 'png' });
  fs.writeFileSync(path.join(shots, `${name}.png`), Buffer.from(r.data, 'base64'));
};
const mouse = (type, x, y, extra = {}) => send('Input.dispatchMouseEvent', { type, x, y, button: 'left', clickCount: 1, ...extra });
const click = async (selector) => {
  const box = await js(`(() => { const e = document.querySelector(${JSON.stringify(selector)}); e.scrollIntoView({ block: 'center' }); const r = e.getBoundingClientRect(); return [r.x + r.width / 2, r.y + r.height / 2]; })()`);
  await mouse('mousePressed', box[0], box[1]);
  await mouse('mouseReleased', box[0], box[1]);
};

try {
  await send('Runtime.enable');
  await send('Page.enable');
  await send('Emulation.setDeviceMetricsOverride', { width: 1366, height: 768, deviceScaleFactor: 1, mobile: false });
  await send('Page.navigate', { url });
  await until('!!(window.terraprobe && window.terraprobe.ready)', 'window.terraprobe exists');
  await js('window.terraprobe.ready');
  const stats = await js('window.terraprobe.lastDrawStats()');
  check(stats.mapPixels > 100000 && stats.knownCells > 10000, `map drawn: ${stats.mapPixels} pixels, ${stats.knownCells} known cells`);
  for (const id of ['map', 'stop', 'resume', 'layer-select', 'policy-mode', 'probe-queue', 'status', 'force-plot']) {
    check(await js(`!!document.getElementById('${id}')`), `#${id} present`);
  }
  if (expectWs) await until(`document.getElementById('ws-state').dataset.state === 'open'`, 'WebSocket live');
  else await until(`/disconnected, retrying/.test(document.getElementById('ws-state').textContent)`, 'shows "disconnected, retrying" without a WebSocket');
  check(await js(`document.querySelectorAll('#probe-queue [data-probe-id] .approve').length`) === 2, 'two pending probes with approve');
  check(await js(`document.querySelectorAll('#probe-queue [data-probe-id] .override-impassable').length`) === 1, 'one result with override');
  await shot('console');
  // The format forbids bytes after the zlib stream; Chromium's DecompressionStream refuses them.
  check(await js(`(async () => { const b = await (await fetch('/api/v1/map?layer=traversability' + (location.search ? '&' + location.search.slice(1) : ''))).arrayBuffer();
    const c = new Uint8Array(b.byteLength + 3); c.set(new Uint8Array(b));
    try { await window.terraprobe.decodeMap(c.buffer); return false; } catch (e) { return e.name === 'MapFormatError'; } })()`), 'decodeMap refuses bytes after the zlib stream (in Chromium)');

  for (const layer of ['elevation', 'slope', 'roughness', 'semantics', 'collapsibility', 'variance', 'traversability']) {
    await js(`(() => { const s = document.getElementById('layer-select'); s.value = '${layer}'; s.dispatchEvent(new Event('change')); })()`);
    await until(`(() => { const s = window.terraprobe.lastDrawStats(); return s.layer === '${layer}' && s.knownCells > 0; })()`, `layer ${layer} drawn`);
    await shot(`layer-${layer}`);
  }

  const rect = await js(`(() => { const r = document.getElementById('map').getBoundingClientRect(); return [r.x, r.y, r.width, r.height]; })()`);
  const cx = rect[0] + rect[2] / 2;
  const cy = rect[1] + rect[3] / 2;
  // Drag: the view moves, no goal is sent.
  const goalBefore = await js(`JSON.stringify(window.terraprobe.state.robots.get('anymal').goal)`);
  const viewBefore = (await js('window.terraprobe.lastDrawStats()')).view;
  await mouse('mousePressed', cx, cy);
  for (let k = 1; k <= 5; k++) await mouse('mouseMoved', cx + 20 * k, cy + 10 * k);
  await mouse('mouseReleased', cx + 100, cy + 50);
  await sleep(200);
  const viewAfter = (await js('window.terraprobe.lastDrawStats()')).view;
  check(Math.abs(viewAfter.cx - viewBefore.cx) > 0.5, `drag pans (cx ${viewBefore.cx.toFixed(2)} -> ${viewAfter.cx.toFixed(2)})`);
  check(await js(`JSON.stringify(window.terraprobe.state.robots.get('anymal').goal)`) === goalBefore, 'drag sends no goal');
  // Wheel zoom about the cursor.
  await send('Input.dispatchMouseEvent', { type: 'mouseWheel', x: cx, y: cy, deltaX: 0, deltaY: -300 });
  await sleep(200);
  const zoomed = (await js('window.terraprobe.lastDrawStats()')).view;
  check(zoomed.scale > viewAfter.scale * 1.3, `wheel zooms in (${viewAfter.scale.toFixed(1)} -> ${zoomed.scale.toFixed(1)} px/m)`);
  await click('#fit');
  await sleep(200);
  // Click: a goal at the clicked point.
  const target = await js(`(() => { const v = window.terraprobe.lastDrawStats().view; const r = document.getElementById('map').getBoundingClientRect();
    return [r.x + r.width / 2 + (20 - v.cx) * v.scale, r.y + r.height / 2 - (3 - v.cy) * v.scale]; })()`);
  await mouse('mousePressed', target[0], target[1]);
  await mouse('mouseReleased', target[0], target[1]);
  await until(`(() => { const g = window.terraprobe.state.robots.get('anymal').goal; return g && Math.abs(g.x_m - 20) < 0.2 && Math.abs(g.y_m - 3) < 0.2; })()`, 'click sets the goal (20, 3)');
  // A write the base refuses reaches the operator: a goal outside the map (422).
  await mouse('mousePressed', rect[0] + 300, rect[1] + 90);
  await mouse('mouseReleased', rect[0] + 300, rect[1] + 90);
  await until(`[...document.querySelectorAll('.toast.error')].some((t) => /outside the map/.test(t.textContent))`, 'a 422 shows as an error toast');
  await until(`[...document.querySelectorAll('#log li.error')].some((t) => /422/.test(t.textContent))`, 'and as a log line');
  await shot('error-toast');

  await click('#probe-queue [data-probe-id="2"] .approve');
  await until(`!document.querySelector('#pending-list [data-probe-id="2"]') && window.terraprobe.state.results.has(2)`, 'approve: probe 2 leaves the queue, its result arrives');
  await click('#probe-queue [data-probe-id="3"] .deny');
  await until(`!document.querySelector('#pending-list [data-probe-id="3"]')`, 'deny: probe 3 leaves the queue');
  await click('#probe-queue .result[data-probe-id="1"] .override-impassable');
  await until(`window.terraprobe.state.results.get(1).override === 'impassable'`, 'override: probe 1 impassable');
  await js(`(() => { const s = document.getElementById('policy-mode'); s.value = 'auto'; s.dispatchEvent(new Event('change')); })()`);
  await until(`window.terraprobe.state.policy.mode === 'auto'`, 'policy switched to auto');
  await click('#stop');
  await until(`window.terraprobe.state.robots.get('anymal').stopped === true`, 'STOP stops the robot');
  await shot('stopped');
  await click('#resume');
  await until(`window.terraprobe.state.robots.get('anymal').stopped === false`, 'RESUME resumes it');
  await shot('after');
  check(errors.length === 0, `no page errors${errors.length ? `: ${errors.join(' | ')}` : ''}`);
} catch (e) {
  check(false, `smoke run: ${e.message}`);
} finally {
  ws.close();
  const exited = new Promise((r) => browser.once('exit', r));
  browser.kill();
  await Promise.race([exited, sleep(3000)]);
  try { fs.rmSync(profile, { recursive: true, force: true }); } catch { /* Chromium may still hold files */ }
}
console.log(failures ? `${failures} failure(s)` : 'all passed', `(screenshots in ${shots})`);
process.exit(failures ? 1 : 0);
