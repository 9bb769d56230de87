// The console's behaviour over time, in headless Chromium against its own fake_server.py (a
// growing known area, probe requests arriving over the WebSocket): the view keeps fitting the
// known area as it grows, a pan by hand stops that and Fit brings it back; a "needs a decision"
// toast goes as soon as its probe is decided (approved or denied), not seconds later, and a
// person's slow click on Approve or Deny is not lost to the panels' re-rendering; the Save map
// button reports its files. No npm packages; Node 18 or later. About 20 s.
//
//   node web/dev/live_check.mjs [/tmp/console-live]     # screenshots there; exits non-zero on a failure
//
// $PYTHON chooses the Python (default python3), $CHROMIUM the browser.

import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';
import { checker, openPage, sleep, startFakeServer } from './cdp.mjs';

const shots = process.argv[2] || path.join(os.tmpdir(), 'console-live');
fs.mkdirSync(shots, { recursive: true });
const GROW_S = 16;


// The fake base station: the known area grows over GROW_S s (after 1 s of nothing known); a new
// probe request comes 2 s after none is pending.
const { server, url } = await startFakeServer(['--grow', String(GROW_S), '--probe-interval', '2']);

const page = await openPage({ width: 1366, height: 768 });
const { js } = page;
const { check, until, failures } = checker(page);
const shot = (name) => page.shot(path.join(shots, `${name}.png`));

/// Where the map window the console holds (the known area) lies on the canvas, and the view.
const FIT = `(() => { const s = window.terraprobe.lastDrawStats(); const h = window.terraprobe.state.map.header;
  const c = document.getElementById('map').getBoundingClientRect(); const v = s.view;
  const sx = (x) => c.width / 2 + (x - v.cx) * v.scale, sy = (y) => c.height / 2 - (y - v.cy) * v.scale;
  const x0 = sx(h.origin_x_m), x1 = sx(h.origin_x_m + h.width * h.resolution_m);
  const y1 = sy(h.origin_y_m), y0 = sy(h.origin_y_m + h.height * h.resolution_m);
  return { seq: h.seq, cells: [h.width, h.height], view: v, inside: x0 > -1 && y0 > -1 && x1 < c.width + 1 && y1 < c.height + 1,
    fills: (x1 - x0) > 0.88 * c.width || (y1 - y0) > 0.88 * c.height, px: [x0, y0, x1, y1].map(Math.round) }; })()`;

try {
  await page.navigate(url);
  await until('!!(window.terraprobe && window.terraprobe.ready)', 'the console loaded', 15000);
  await js('window.terraprobe.ready');
  await until(`document.getElementById('ws-state').dataset.state === 'open'`, 'WebSocket live');
  check(await js(`(() => { const b = document.getElementById('save-map'); return !!b && !b.disabled && b.textContent === 'Save map'; })()`),
    'a Save map button beside Fit and Follow');

  // 1. The view follows the growing known area.
  const fits = [];
  const t0 = Date.now();
  while (Date.now() - t0 < (GROW_S / 3) * 1000) {
    const f = await js(FIT);
    if (f.cells[0] > 1 && !fits.some((g) => g.seq === f.seq)) {
      fits.push(f);
      if (fits.length === 1 || fits.length === 4) await shot(`grow-${fits.length}`);
    }
    await sleep(250);
  }
  check(fits.length >= 4, `the known area grew over ${fits.length} map seqs (${fits.map((f) => f.cells.join('x')).join(', ')} cells)`);
  const bad = fits.filter((f) => !(f.inside && f.fills));
  check(fits.length > 0 && !bad.length, `the view fits the known area at each of them${bad.length ? `: not at ${JSON.stringify(bad)}` : ''}`);
  check(new Set(fits.map((f) => f.view.scale.toFixed(3))).size >= 3, `and re-fits as it grows (px/m ${fits.map((f) => f.view.scale.toFixed(1)).join(', ')})`);

  // 2. A pan by hand: the view stays put while the known area keeps growing.
  const rect = await js(`(() => { const r = document.getElementById('map').getBoundingClientRect(); return [r.x + r.width / 2, r.y + r.height / 2]; })()`);
  await page.mouse('mouseMoved', rect[0], rect[1]);
  await page.mouse('mousePressed', rect[0], rect[1], { buttons: 1 });
  for (let k = 1; k <= 5; k++) await page.mouse('mouseMoved', rect[0] - 16 * k, rect[1] + 6 * k, { buttons: 1 });
  await page.mouse('mouseReleased', rect[0] - 80, rect[1] + 30);
  await sleep(150);
  const panned = await js(FIT);
  check(panned.view.autoFit === false, 'a pan by hand turns auto-fit off');
  await until(`window.terraprobe.state.map.header.seq >= ${panned.seq + 2}`, 'the known area grows on', 4000);
  const later = await js(FIT);
  check(['cx', 'cy', 'scale'].every((k) => later.view[k] === panned.view[k]), `the panned view stays put (seq ${panned.seq} -> ${later.seq})`);
  await shot('panned');

  // 3. Fit: fits again, and follows again.
  await page.click('#fit');
  await sleep(300);
  const refit = await js(FIT);
  check(refit.view.autoFit === true && refit.inside && refit.fills, 'Fit fits the known area again');
  await until(`window.terraprobe.state.map.header.seq >= ${refit.seq + 2}`, 'the known area grows on', 4000);
  const refit2 = await js(FIT);
  check(refit2.inside && refit2.fills && refit2.cells.join() !== refit.cells.join() && refit2.view.scale !== refit.view.scale,
    `and the view follows it again (${refit.cells.join('x')} -> ${refit2.cells.join('x')} cells, px/m ${refit.view.scale.toFixed(1)} -> ${refit2.view.scale.toFixed(1)})`);
  await shot('refit');

  // 4. The "needs a decision" toast goes as soon as its probe is decided. Deny what the snapshot
  // brought (no toast for those), then decide each probe that arrives over the WebSocket.
  // (state.pending is keyed by probeKey(robot, probe id), as the entries' data-probe-key.)
  for (const key of await js(`[...window.terraprobe.state.pending.keys()]`)) {
    await page.click(`#pending-list [data-probe-key="${key}"] .deny`);
    await until(`!window.terraprobe.state.pending.has(${JSON.stringify(key)})`, `probe ${key} (from the snapshot) denied`);
  }
  for (const action of ['approve', 'deny']) {
    const id = await until(`(() => { const t = [...document.querySelectorAll('.toast.warn')].find((e) => /needs a decision/.test(e.textContent));
      return t ? Number(/Probe (\\d+)/.exec(t.textContent)[1]) : null; })()`, `a new probe request arrives with its "needs a decision" toast`, 6000);
    if (!id) break;
    await shot(`toast-before-${action}`);
    // Pressed for 150 ms, as a person clicks, while robot messages re-render the panels.
    await page.click(`#pending-list [data-robot="anymal"][data-probe-id="${id}"] .${action}`, 150);
    const tClick = Date.now();
    await until(`!window.terraprobe.state.pending.has(window.terraprobe.probeKey('anymal', ${id}))`, `probe ${id}: ${action} reaches the base station`);
    const tDecided = Date.now();
    const gone = await until(`![...document.querySelectorAll('.toast')].some((e) => new RegExp('Probe ${id} requested').test(e.textContent))`,
      `probe ${id}'s toast goes once it is no longer pending`, 1000);
    if (gone) console.log(`     (${Date.now() - tDecided} ms after the console saw the decision, ${Date.now() - tClick} ms after the click)`);
    await shot(`toast-after-${action}`);
  }

  // 5. Save map: the files it names.
  await page.click('#save-map');
  await until(`document.getElementById('save-map').disabled`, 'Save map is disabled while in flight', 1000);
  await until(`[...document.querySelectorAll('.toast.info')].some((t) => /Map saved/.test(t.textContent) && /global_map\\.pgm/.test(t.textContent))`, 'the save shows its files');
  await until(`!document.getElementById('save-map').disabled`, 'Save map enabled again');
  await shot('saved');
  check(page.errors.length === 0, `no page errors${page.errors.length ? `: ${page.errors.join(' | ')}` : ''}`);
} catch (e) {
  check(false, `live run: ${e.message}`);
  try { await shot('failure'); } catch { /* the browser may be gone */ }
} finally {
  await page.close();
  server.kill();
}
console.log(failures() ? `${failures()} failure(s)` : 'all passed', `(screenshots in ${shots})`);
process.exit(failures() ? 1 : 0);
