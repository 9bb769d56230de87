// Drives the real console in headless Chromium over the DevTools protocol, against a real base
// station with a simulated robot: the browser half of `tests/tests/console_browser.rs`, which
// starts the processes and checks the other side through the API. No npm packages.
//
//   node web/dev/console_e2e.mjs --url http://127.0.0.1:8080/ \
//       --out DIR --goal 9.3,2.0 [--robot robot-1] [--ready-file FILE] [--timeout-s 100]
//
// Steps: load the console and see its WebSocket open, its map canvas drawn and its Save map
// button; pan the map by hand,
// so that the view stops fitting the known area as the robot's maps grow it and the click below
// lands where it was aimed; write --ready-file (the test starts the robot then); when the robot
// comes online, click the map at
// --goal and see the base station echo the goal; see the robot's map drawn (known cells, not
// blank); wait for a pending probe request of --robot in the queue and click its Approve; see
// it leave the queue and the robot's probe result arrive; click Save map and see the console name
// the saved files (the Rust side checks they exist). Screenshots (PNG) go to DIR: console-loaded.png,
// probe-pending.png, console.png (the end), failure.png (on a failure); a summary goes to
// DIR/console_e2e.json. Exits non-zero with a message naming the failed step: 1 a failed step,
// 2 no Chromium, 3 the whole run over --timeout-s. Node 18 or later (it talks to Chromium over a
// pipe through cdp.mjs, no WebSocket needed); $CHROMIUM chooses the browser (default
// /usr/bin/chromium).

import fs from 'node:fs';
import path from 'node:path';
import { chromiumPath, openPage, sleep } from './cdp.mjs';

function args() {
  const out = { robot: 'robot-1', timeoutS: 100 };
  const argv = process.argv.slice(2);
  for (let i = 0; i < argv.length; i++) {
    const a = argv[i];
    const v = () => {
      if (i + 1 >= argv.length) throw new Error(`${a} needs a value`);
      return argv[++i];
    };
    if (a === '--url') out.url = v();
    else if (a === '--out') out.dir = v();
    else if (a === '--goal') out.goal = v().split(',').map(Number);
    else if (a === '--robot') out.robot = v();
    else if (a === '--ready-file') out.readyFile = v();
    else if (a === '--timeout-s') out.timeoutS = Number(v());
    else throw new Error(`unknown argument ${a}`);
  }
  if (!out.url || !out.dir || !out.goal || out.goal.length !== 2 || !out.goal.every(Number.isFinite)) {
    throw new Error('usage: console_e2e.mjs --url URL --out DIR --goal X,Y [--robot ID] [--ready-file FILE] [--timeout-s S]');
  }
  return out;
}

const opt = args();
fs.mkdirSync(opt.dir, { recursive: true });
const t0 = Date.now();
const log = (text) => console.log(`[${((Date.now() - t0) / 1000).toFixed(1)} s] ${text}`);
// Exit whatever happens: a hung browser must not hang the test.
const watchdog = setTimeout(() => {
  console.error(`FAIL: the whole run took longer than ${opt.timeoutS} s`);
  process.exit(3);
}, opt.timeoutS * 1000);
watchdog.unref();

if (!fs.existsSync(chromiumPath())) {
  console.error(`FAIL: no Chromium at ${chromiumPath()} (scripts/test.sh installs it: apt-get install chromium; or set $CHROMIUM)`);
  process.exit(2);
}
let page = null; // set once Chromium is up with the page (cdp.mjs)
const js = (expression) => page.js(expression);
/// Polls `expression` until it is truthy (returns its value), or fails the step `what`.
const until = async (expression, what, ms, every = 100) => {
  const start = Date.now();
  for (;;) {
    const v = await js(expression);
    if (v) {
      log(`ok   ${what}`);
      return v;
    }
    if (Date.now() - start > ms) throw new Error(`${what}: not within ${ms / 1000} s`);
    await sleep(every);
  }
};
const shot = async (name) => {
  const file = path.join(opt.dir, `${name}.png`);
  await page.shot(file);
  log(`     screenshot ${file}`);
};
const robot = JSON.stringify(opt.robot);
const summary = { url: opt.url, robot: opt.robot, goal_target: { x_m: opt.goal[0], y_m: opt.goal[1] } };

let failure = null;
try {
  // The browser's profile lives in DIR, so that a run killed midway leaves nothing elsewhere.
  page = await openPage({ width: 1366, height: 768, profilePrefix: path.join(opt.dir, 'chrome-profile-') });
  const { send, mouse } = page;
  log(`Chromium up; loading ${opt.url}`);
  await page.navigate(opt.url);

  // 1. The console loads, its WebSocket opens, its map canvas is drawn.
  await until('!!(window.terraprobe && window.terraprobe.ready)', 'the console loaded (window.terraprobe)', 15000);
  await js('window.terraprobe.ready');
  await until(`document.getElementById('ws-state').dataset.state === 'open'`, 'WebSocket to the base station open', 10000);
  const loaded = await js('window.terraprobe.lastDrawStats()');
  if (!(loaded.mapPixels > 1000)) throw new Error(`the map canvas is blank after loading (${loaded.mapPixels} non-background pixels)`);
  log(`ok   map canvas drawn at load (${loaded.mapPixels} non-background pixels)`);
  const save = await js(`(() => { const b = document.getElementById('save-map');
    return b ? { tag: b.tagName, disabled: b.disabled, text: b.textContent.trim() } : null; })()`);
  if (!save || save.tag !== 'BUTTON' || save.disabled || !/save map/i.test(save.text)) {
    throw new Error(`no enabled Save map button beside the map (${JSON.stringify(save)})`);
  }
  log('ok   the Save map button is there');
  await shot('console-loaded');

  // Pan by hand (a drag of 40 px): the console stops fitting the view to the known area, which
  // the robot's first maps are about to grow, so the view the goal click is aimed with holds.
  const centre = await js(`(() => { const r = document.getElementById('map').getBoundingClientRect(); return [r.x + r.width / 2, r.y + r.height / 2]; })()`);
  await mouse('mouseMoved', centre[0], centre[1]);
  await mouse('mousePressed', centre[0], centre[1], { buttons: 1 });
  for (let k = 1; k <= 4; k++) await send('Input.dispatchMouseEvent', { type: 'mouseMoved', x: centre[0] - 10 * k, y: centre[1], button: 'left', buttons: 1 });
  await mouse('mouseReleased', centre[0] - 40, centre[1]);
  await until(`window.terraprobe.lastDrawStats().view.autoFit === false`, 'a pan by hand holds the view (auto-fit off)', 3000);

  // Where the goal is on screen, through the view the console draws with (world y up).
  const target = await js(`(() => { const v = window.terraprobe.lastDrawStats().view; const r = document.getElementById('map').getBoundingClientRect();
    const x = r.x + r.width / 2 + (${opt.goal[0]} - v.cx) * v.scale, y = r.y + r.height / 2 - (${opt.goal[1]} - v.cy) * v.scale;
    return { x, y, inside: x > r.x + 2 && x < r.right - 2 && y > r.y + 2 && y < r.bottom - 2, scale: v.scale }; })()`);
  if (!target.inside) throw new Error(`the goal (${opt.goal}) is not on the map's screen (${JSON.stringify(target)})`);
  if (opt.readyFile) fs.writeFileSync(opt.readyFile, 'ready\n');

  // 2. The robot comes online; a click on the map sets its goal, which the base echoes.
  await until(`(() => { const r = window.terraprobe.state.robots.get(${robot}); return !!(r && r.online); })()`,
    `robot ${opt.robot} online in the console`, 45000, 20);
  await js(`(() => { const s = document.getElementById('robot-select'); if (s.value !== ${robot}) { s.value = ${robot}; s.dispatchEvent(new Event('change')); } })()`);
  await page.clickAt(target.x, target.y);
  log(`     clicked the map at (${target.x.toFixed(1)}, ${target.y.toFixed(1)}) px for the goal (${opt.goal}) at ${target.scale.toFixed(1)} px/m`);
  const goal = await until(`(() => { const g = window.terraprobe.state.robots.get(${robot}).goal;
      return g && Math.hypot(g.x_m - ${opt.goal[0]}, g.y_m - ${opt.goal[1]}) < 0.15 ? g : null; })()`,
    'the base station echoes the clicked goal', 5000, 20);
  summary.goal_console = goal;
  log(`     goal (${goal.x_m}, ${goal.y_m}) m, id ${goal.goal_id}`);
  // Zoom in on the course with the wheel, about the point halfway from the robot to its goal
  // (the view is fitted to the whole global map), so that the screenshots show it.
  const mid = await js(`(() => { const v = window.terraprobe.lastDrawStats().view; const r = document.getElementById('map').getBoundingClientRect();
    const p = window.terraprobe.state.robots.get(${robot}).pose || { x_m: ${opt.goal[0]}, y_m: ${opt.goal[1]} };
    const wx = (p.x_m + ${opt.goal[0]}) / 2, wy = (p.y_m + ${opt.goal[1]}) / 2;
    return { x: r.x + r.width / 2 + (wx - v.cx) * v.scale, y: r.y + r.height / 2 - (wy - v.cy) * v.scale, scale: v.scale }; })()`);
  await send('Input.dispatchMouseEvent', { type: 'mouseWheel', x: mid.x, y: mid.y, deltaX: 0, deltaY: -900 });
  await until(`window.terraprobe.lastDrawStats().view.scale > ${mid.scale * 2}`, 'the wheel zooms in on the course', 3000);

  // 3. The robot's maps reach the canvas: known cells, drawn in more than one colour.
  const drawn = await until(`(() => { const s = window.terraprobe.lastDrawStats(); return s.knownCells > 500 && s.mapPixels > 5000 ? s : null; })()`,
    'the robot\'s map is drawn on the canvas', 30000);
  const colours = await js(`(() => { const c = document.getElementById('map'); const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
    const seen = new Set(); for (let i = 0; i < d.length; i += 4 * 7) seen.add((d[i] >> 3) << 10 | (d[i + 1] >> 3) << 5 | (d[i + 2] >> 3)); return seen.size; })()`);
  if (colours < 4) throw new Error(`the map canvas shows only ${colours} colours: blank`);
  summary.map = { known_cells: drawn.knownCells, map_pixels: drawn.mapPixels, colours, layer: drawn.layer };
  log(`     ${drawn.knownCells} known cells, ${drawn.mapPixels} pixels, ${colours} colours`);
  // The height step has a layer of its own (fused from the robot's maps like slope and
  // roughness); then back to traversability for the rest.
  const pick = (layer) => js(`(() => { const s = document.getElementById('layer-select'); s.value = '${layer}'; s.dispatchEvent(new Event('change')); })()`);
  await pick('step');
  const stepDrawn = await until(`(() => { const s = window.terraprobe.lastDrawStats(); return s.layer === 'step' && s.knownCells > 500 && !s.missingLayer ? s : null; })()`,
    'the height step layer is drawn', 15000);
  summary.step_layer = { known_cells: stepDrawn.knownCells, layers: stepDrawn.layerNames };
  await shot('layer-step');
  await pick('traversability');
  await until(`window.terraprobe.lastDrawStats().layer === 'traversability'`, 'back on the traversability layer', 5000);

  // 4. A probe request of the robot shows in the queue; Approve; it leaves the queue, the robot's
  // result comes. Probe ids are per robot: the console keys its entries by (robot, probe id),
  // data-probe-key, with data-robot and data-probe-id beside it.
  const probeKey = await until(`(() => { const e = document.querySelector('#pending-list .pending[data-robot=' + CSS.escape(${robot}) + '] .approve');
      return e ? e.closest('[data-probe-key]').dataset.probeKey : null; })()`,
    `a pending probe request of ${opt.robot} in the queue`, 60000);
  const byKey = (sel) => `${sel}[data-probe-key=${JSON.stringify(probeKey)}]`;
  const probeId = Number(await js(`document.querySelector(${JSON.stringify(byKey('#pending-list .pending'))}).dataset.probeId`));
  summary.probe_id = probeId;
  summary.probe_robot = opt.robot;
  summary.probe_key = probeKey;
  summary.probe_request = await js(`(() => { const p = window.terraprobe.state.pending.get(${JSON.stringify(probeKey)});
    return { robot: p.robot, probe_id: p.probe_id, region_id: p.region_id, class: p.class, x_m: p.x_m, y_m: p.y_m, stamp_s: p.stamp_s, deadline_s: p.deadline_s }; })()`);
  if (summary.probe_request.robot !== opt.robot || summary.probe_request.probe_id !== probeId) {
    throw new Error(`the queue entry ${probeKey} holds another probe: ${JSON.stringify(summary.probe_request)}`);
  }
  await shot('probe-pending');
  await page.click(`${byKey('#pending-list .pending')} .approve`);
  log(`     clicked Approve of probe ${probeId} of ${opt.robot}`);
  await until(`!document.querySelector(${JSON.stringify(byKey('#pending-list '))})`, `probe ${probeId} leaves the queue (approved)`, 10000);
  const result = await until(`window.terraprobe.state.results.get(${JSON.stringify(probeKey)}) || null`, `the robot's result of probe ${probeId}`, 30000);
  summary.probe_result = { collapsibility: result.collapsibility, f_ext_n: result.f_ext_n, verdict: result.verdict };
  log(`     probe ${probeId}: C = ${result.collapsibility.toFixed(2)}, ${result.verdict}`);
  await until(`!!document.querySelector(${JSON.stringify(byKey('#result-list .result'))})`, 'the result shows in the console', 5000);

  // 4. Save map: the base station writes the map files and the console names them.
  await page.click('#save-map');
  log('     clicked Save map');
  const saved = await until(`(() => { const t = [...document.querySelectorAll('#toasts .toast')].map((e) => e.textContent).find((x) => /global_map\.npz/.test(x)); return t || null; })()`,
    'the console names the saved map files', 15000);
  summary.saved_toast = saved;
  await sleep(300);
  await shot('console');
  // Uncaught exceptions only (console.error calls do not fail the run).
  if (page.exceptions.length) throw new Error(`page errors: ${page.exceptions.join(' | ')}`);
} catch (e) {
  failure = e;
  if (page) {
    try { await shot('failure'); } catch { /* the browser may be gone */ }
  }
}
summary.ok = !failure;
summary.error = failure ? failure.message : null;
summary.page_errors = page ? page.exceptions : [];
summary.elapsed_s = (Date.now() - t0) / 1000;
fs.writeFileSync(path.join(opt.dir, 'console_e2e.json'), `${JSON.stringify(summary, null, 2)}\n`);
// Close the browser, so that its profile can be removed (openPage did so if it failed).
if (page) await page.close();
if (failure) {
  console.error(`FAIL: ${failure.message}`);
  process.exit(1);
}
log(`all passed (screenshots in ${opt.dir})`);
process.exit(0);
