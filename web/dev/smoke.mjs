// Drives the console in headless Chromium over the DevTools protocol against fake_server.py:
// loads the page, checks the test hooks and ids, switches every layer (screenshots), clicks,
// drags and zooms the map, approves, denies and overrides probes, changes the policy, saves the
// map, STOPs and RESUMEs, and checks that a failed write reaches the operator. No npm packages;
// Node 18 or later (Chromium over a pipe, see cdp.mjs: no WebSocket needed).
//
//   python3 web/dev/fake_server.py --port 8090 --frozen &
//   node web/dev/smoke.mjs http://127.0.0.1:8090/ /tmp/console-shots
//
// Flags after the folder: --no-ws (the server runs with --no-ws), --save-fails (it runs with
// --save-error STATUS). Exits non-zero on a failure.

import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';
import { openPage, sleep } from './cdp.mjs';

const url = process.argv[2] || 'http://127.0.0.1:8090/';
const shots = process.argv[3] || path.join(os.tmpdir(), 'console-shots');
const expectWs = !process.argv.includes('--no-ws');
const saveFails = process.argv.includes('--save-fails');
fs.mkdirSync(shots, { recursive: true });

let failures = 0;
const check = (ok, what) => {
  console.log(`${ok ? 'ok  ' : 'FAIL'} ${what}`);
  if (!ok) failures++;
};

const page = await openPage({ width: 1366, height: 768 });
const { send, js, mouse, errors } = page;
const until = async (expression, what, ms = 4000) => {
  const t0 = Date.now();
  while (Date.now() - t0 < ms) {
    if (await js(expression)) return check(true, what);
    await sleep(100);
  }
  return check(false, what);
};
const shot = (name) => page.shot(path.join(shots, `${name}.png`));
const click = (selector) => page.click(selector);

try {
  await page.navigate(url);
  await until('!!(window.terraprobe && window.terraprobe.ready)', 'window.terraprobe exists');
  await js('window.terraprobe.ready');
  const stats = await js('window.terraprobe.lastDrawStats()');
  check(stats.mapPixels > 100000 && stats.knownCells > 10000, `map drawn: ${stats.mapPixels} pixels, ${stats.knownCells} known cells`);
  for (const id of ['map', 'stop', 'resume', 'layer-select', 'policy-mode', 'probe-queue', 'status', 'force-plot', 'fit', 'save-map']) {
    check(await js(`!!document.getElementById('${id}')`), `#${id} present`);
  }
  if (expectWs) await until(`document.getElementById('ws-state').dataset.state === 'open'`, 'WebSocket live');
  else await until(`/disconnected, retrying/.test(document.getElementById('ws-state').textContent)`, 'shows "disconnected, retrying" without a WebSocket');
  check(await js(`document.querySelectorAll('#probe-queue [data-probe-id] .approve').length`) === 2, 'two pending probes with approve');
  check(await js(`document.querySelectorAll('#probe-queue [data-probe-id] .override-impassable').length`) === 1, 'one result with override');
  const heads = await js(`['anymal/2', 'anymal/1'].map((k) => document.querySelector('#probe-queue [data-probe-key="' + k + '"] .head').textContent.trim())`);
  check(/^PLANTS Probe 2 · region 2 /.test(heads[0]) && /^TRAVERSABLE Probe 1 · region 1$/.test(heads[1]), `one robot: labels without its name (${heads.join(' / ')})`);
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
  check(viewBefore.autoFit === true && viewAfter.autoFit === false, 'auto-fit on at load, off after a pan by hand');
  // Wheel zoom about the cursor.
  await send('Input.dispatchMouseEvent', { type: 'mouseWheel', x: cx, y: cy, deltaX: 0, deltaY: -300 });
  await sleep(200);
  const zoomed = (await js('window.terraprobe.lastDrawStats()')).view;
  check(zoomed.scale > viewAfter.scale * 1.3, `wheel zooms in (${viewAfter.scale.toFixed(1)} -> ${zoomed.scale.toFixed(1)} px/m)`);
  await click('#fit');
  await sleep(200);
  const refitted = (await js('window.terraprobe.lastDrawStats()')).view;
  check(refitted.autoFit === true && Math.abs(refitted.scale - viewBefore.scale) < 1e-6 && Math.abs(refitted.cx - viewBefore.cx) < 1e-6,
    'Fit restores the fitted view and auto-fit');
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

  // Entries are keyed by (robot, probe id): data-probe-key "anymal/2", as state.pending's keys.
  await click('#probe-queue [data-probe-key="anymal/2"] .approve');
  await until(`!document.querySelector('#pending-list [data-probe-key="anymal/2"]') && window.terraprobe.state.results.has(window.terraprobe.probeKey('anymal', 2))`, 'approve: probe 2 leaves the queue, its result arrives');
  await click('#probe-queue [data-probe-key="anymal/3"] .deny');
  await until(`!document.querySelector('#pending-list [data-probe-key="anymal/3"]')`, 'deny: probe 3 leaves the queue');
  await click('#probe-queue .result[data-probe-key="anymal/1"] .override-impassable');
  await until(`window.terraprobe.state.results.get(window.terraprobe.probeKey('anymal', 1)).override === 'impassable'`, 'override: probe 1 impassable');
  await js(`(() => { const s = document.getElementById('policy-mode'); s.value = 'auto'; s.dispatchEvent(new Event('change')); })()`);
  await until(`window.terraprobe.state.policy.mode === 'auto'`, 'policy switched to auto');
  // Save map, from the keyboard: focus, Enter; the button is disabled while the save is in flight
  // (the fake answers after 0.4 s); the outcome shows as a toast and a log line.
  await js(`document.getElementById('save-map').focus()`);
  await page.key('Enter', 'Enter', 13);
  await until(`document.getElementById('save-map').disabled`, 'Save map (Enter): disabled while in flight', 1000);
  if (saveFails) {
    await until(`[...document.querySelectorAll('.toast.error')].some((t) => /save map failed: \\d{3} /.test(t.textContent))`, 'a failed save shows as an error toast with its status');
    await until(`[...document.querySelectorAll('#log li.error')].some((t) => /save map failed/.test(t.textContent))`, 'and as a log line');
  } else {
    await until(`[...document.querySelectorAll('.toast.info')].some((t) => /Map saved/.test(t.textContent) && /global_map\\.npz/.test(t.textContent) && /global_map\\.yaml/.test(t.textContent) && /global_map\\.pgm/.test(t.textContent))`,
      'a save shows its files in a toast');
    await until(`[...document.querySelectorAll('#log li')].some((t) => /save map: saved .*global_map\\.npz/.test(t.textContent))`, 'and in the log');
  }
  await until(`!document.getElementById('save-map').disabled && document.activeElement === document.getElementById('save-map')`, 'Save map enabled again, focus kept', 2000);
  await shot('save-map');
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
  await page.close();
}
console.log(failures ? `${failures} failure(s)` : 'all passed', `(screenshots in ${shots})`);
process.exit(failures ? 1 : 0);
