// The console's behaviour over time, in headless Chromium against its own fake_server.py (a
// growing known area, probe requests arriving over the WebSocket): the view keeps fitting the
// known area as it grows, with the robot and a goal set far outside it, a pan by hand stops that
// and Fit brings it back; a "needs a decision" toast goes as soon as its probe is decided
// (approved or denied), not seconds later, and a person's slow click on Approve or Deny is not
// lost to the panels' re-rendering; the Save map button reports its files. No npm packages;
// Node 18 or later. About 20 s.
//
//   node web/dev/live_check.mjs [/tmp/console-live]     # screenshots there; exits non-zero on a failure
//
// $PYTHON chooses the Python (default python3), $CHROMIUM the browser.

import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';
import { checker, openPage, runChecks, sleep, startFakeServer } from './cdp.mjs';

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

// A goal the operator sets far outside the known area at the start (the robot starts in an
// unknown world): the top-left corner of the global map, 8.8 m from the robot, while the known
// disc about it starts at 3 m.
const GOAL = { x_m: 0.6, y_m: 11.4 };

/// Where the map window the console holds (the known area), the robots and their goals lie on
/// the canvas, and the view: `inside` (the known area on the canvas), `goalsInside`,
/// `robotsInside`, and `fills` (the bounding box of all of them fills the canvas's width, or its
/// height but for the room a goal's flag takes above it, clear of the map tools).
/// Null between a map's arrival and the draw that shows it (the view is the last draw's).
const FIT = `(() => { const s = window.terraprobe.lastDrawStats(); const st = window.terraprobe.state; const h = st.map.header;
  if (s.seq !== h.seq) return null;
  const c = document.getElementById('map').getBoundingClientRect(); const v = s.view;
  const sx = (x) => c.width / 2 + (x - v.cx) * v.scale, sy = (y) => c.height / 2 - (y - v.cy) * v.scale;
  const on = ([x, y]) => x > -1 && y > -1 && x < c.width + 1 && y < c.height + 1;
  const kx0 = h.origin_x_m, kx1 = h.origin_x_m + h.width * h.resolution_m, ky0 = h.origin_y_m, ky1 = h.origin_y_m + h.height * h.resolution_m;
  const x0 = sx(kx0), x1 = sx(kx1), y1 = sy(ky0), y0 = sy(ky1);
  const robots = [...st.robots.values()].filter((r) => r.pose).map((r) => [sx(r.pose.x_m), sy(r.pose.y_m)]);
  const goalsM = [...st.robots.values()].filter((r) => r.goal).map((r) => [r.goal.x_m, r.goal.y_m]);
  const goals = goalsM.map(([x, y]) => [sx(x), sy(y)]);
  const all = [[x0, y0], [x1, y1], ...robots, ...goals];
  const ux = all.map((p) => p[0]), uy = all.map((p) => p[1]);
  return { seq: h.seq, cells: [h.width, h.height], view: v, inside: on([x0, y0]) && on([x1, y1]),
    goalsInside: goals.every(on), robotsInside: robots.every(on),
    goalOutsideKnown: goalsM.some(([x, y]) => x < kx0 || x > kx1 || y < ky0 || y > ky1),
    fills: (Math.max(...ux) - Math.min(...ux)) > 0.88 * c.width ||
      (Math.max(...uy) - Math.min(...uy)) > 0.88 * c.height - (goals.length ? 36 + document.getElementById('map-tools').getBoundingClientRect().bottom - c.top : 0),
    px: [x0, y0, x1, y1].map(Math.round), goals: goals.map((g) => g.map(Math.round)) }; })()`;
const fitted = (f) => f.inside && f.goalsInside && f.robotsInside && f.fills;
/// FIT once the console has drawn the map it holds.
const fitNow = async () => {
  for (let k = 0; k < 40; k++) {
    const f = await js(FIT);
    if (f) return f;
    await sleep(25);
  }
  throw new Error('the console did not draw the map it holds within 1 s');
};

await runChecks({ what: 'live run', page, server, check, failures, shot, shots }, async () => {
  await page.navigate(url);
  await until('!!(window.terraprobe && window.terraprobe.ready)', 'the console loaded', 15000);
  await js('window.terraprobe.ready');
  await until(`document.getElementById('ws-state').dataset.state === 'open'`, 'WebSocket live');
  check(await js(`(() => { const b = document.getElementById('save-map'); return !!b && !b.disabled && b.textContent === 'Save map'; })()`),
    'a Save map button beside Fit and Follow');

  // 1. The view follows the growing known area, and keeps the robot and its goal in view: the
  // operator sets a goal far outside what is known yet.
  const goalSet = await js(`fetch('/api/v1/robots/anymal/goal', { method: 'POST', headers: { 'Content-Type': 'application/json' },
    body: JSON.stringify(${JSON.stringify(GOAL)}) }).then((r) => r.status)`);
  check(goalSet === 200, `a goal at (${GOAL.x_m}, ${GOAL.y_m}) set for anymal (${goalSet})`);
  await until(`(() => { const g = window.terraprobe.state.robots.get('anymal').goal; return !!g && g.x_m === ${GOAL.x_m} && g.y_m === ${GOAL.y_m}; })()`,
    'the console has the goal');
  const fits = [];
  const t0 = Date.now();
  while (Date.now() - t0 < (GROW_S / 3) * 1000) {
    const f = await fitNow();
    if (f.cells[0] > 1 && !fits.some((g) => g.seq === f.seq)) {
      fits.push(f);
      if (fits.length === 1 || fits.length === 4) await shot(`grow-${fits.length}`);
    }
    await sleep(250);
  }
  check(fits.length >= 4, `the known area grew over ${fits.length} map seqs (${fits.map((f) => f.cells.join('x')).join(', ')} cells)`);
  const bad = fits.filter((f) => !fitted(f));
  check(fits.length > 0 && !bad.length, `the view fits the known area, the robot and its goal at each of them${bad.length ? `: not at ${JSON.stringify(bad)}` : ''}`);
  const outside = fits.filter((f) => f.goalOutsideKnown && f.goalsInside).length;
  check(outside >= 1, `the goal lay outside the known area and on the canvas at ${outside} of them`);
  check(new Set(fits.map((f) => f.view.scale.toFixed(3))).size >= 3, `and re-fits as it grows (px/m ${fits.map((f) => f.view.scale.toFixed(1)).join(', ')})`);

  // 2. A pan by hand: the view stays put while the known area keeps growing.
  const rect = await js(`(() => { const r = document.getElementById('map').getBoundingClientRect(); return [r.x + r.width / 2, r.y + r.height / 2]; })()`);
  await page.mouse('mouseMoved', rect[0], rect[1]);
  await page.mouse('mousePressed', rect[0], rect[1], { buttons: 1 });
  for (let k = 1; k <= 5; k++) await page.mouse('mouseMoved', rect[0] - 16 * k, rect[1] + 6 * k, { buttons: 1 });
  await page.mouse('mouseReleased', rect[0] - 80, rect[1] + 30);
  await sleep(150);
  const panned = await fitNow();
  check(panned.view.autoFit === false, 'a pan by hand turns auto-fit off');
  await until(`window.terraprobe.state.map.header.seq >= ${panned.seq + 2}`, 'the known area grows on', 4000);
  const later = await fitNow();
  check(['cx', 'cy', 'scale'].every((k) => later.view[k] === panned.view[k]), `the panned view stays put (seq ${panned.seq} -> ${later.seq})`);
  await shot('panned');

  // 3. Fit: fits again, and follows again.
  await page.click('#fit');
  await sleep(300);
  const refit = await fitNow();
  check(refit.view.autoFit === true && fitted(refit), 'Fit fits the known area, the robot and its goal again');
  await until(`window.terraprobe.state.map.header.seq >= ${refit.seq + 2}`, 'the known area grows on', 4000);
  const refit2 = await fitNow();
  check(fitted(refit2) && refit2.cells.join() !== refit.cells.join() && refit2.view.scale !== refit.view.scale,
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
});
