// The map's probe labels, in headless Chromium against fake_server.py --frozen --cluster (six
// more results of anymal, in threes 0.2-0.4 m apart at the edge of a region, as a robot probes):
// no two labels the map draws overlap (probes' labels, the robot's and the goal's tags), at the
// fitted view and zoomed out and in; no probe label covers the robot or the goal's flag; every
// marker is drawn even when its label had no room; the selected probe's label comes first; a
// result arriving over the WebSocket next to the others finds a place too; hovering a marker names
// its probe in the map's readout; and with 300 results in clumps of three the layout stays clear
// and quick. What is drawn is recorded from the map canvas's 2D context (the labels are its 20 px
// high rounded rectangles, the results its 7 px discs), so the check does not rely on the
// console's own account (`lastDrawStats().labels`, compared with it). No npm packages; Node 18
// or later. About 10 s.
//
//   node web/dev/probe_labels.mjs [/tmp/console-labels]     # screenshots there; exits non-zero on a failure
//
// $PYTHON chooses the Python (default python3), $CHROMIUM the browser.

import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';
import { checker, openPage, runChecks, sleep, startFakeServer } from './cdp.mjs';

const shots = process.argv[2] || path.join(os.tmpdir(), 'console-labels');
fs.mkdirSync(shots, { recursive: true });

const { server, url } = await startFakeServer(['--frozen', '--cluster']);
const page = await openPage({ width: 1366, height: 768 });
const { js, send } = page;
const { check, until, failures } = checker(page);
const shot = (name) => page.shot(path.join(shots, `${name}.png`));

// Records, for the #map canvas, each frame's labels (rounded rectangles 20 px high, with the
// text drawn next and the fill colour) and result discs (arcs of radius 7). A frame starts with
// the background's fillRect over the whole canvas. Installed before the console's script runs.
const SPY = `(() => {
  const P = CanvasRenderingContext2D.prototype;
  const o = { fillRect: P.fillRect, roundRect: P.roundRect, fillText: P.fillText, arc: P.arc };
  const spy = window.mapSpy = { frame: null, frames: 0 };
  let open = null;
  const mine = (c) => c.canvas && c.canvas.id === 'map';
  P.fillRect = function (x, y, w, h) {
    if (mine(this) && x === 0 && y === 0 && w === this.canvas.width && h === this.canvas.height) {
      spy.frame = { labels: [], discs: [] }; spy.frames++; open = null;
    }
    return o.fillRect.call(this, x, y, w, h);
  };
  P.roundRect = function (x, y, w, h, ...r) {
    if (mine(this) && spy.frame && h === 20) {
      open = { x0: x, y0: y, x1: x + w, y1: y + h, fill: String(this.fillStyle), text: null };
      spy.frame.labels.push(open);
    }
    return o.roundRect.call(this, x, y, w, h, ...r);
  };
  P.fillText = function (text, x, y, ...m) {
    if (mine(this) && open && open.text === null) { open.text = text; open = null; }
    return o.fillText.call(this, text, x, y, ...m);
  };
  P.arc = function (x, y, r, ...a) {
    if (mine(this) && spy.frame && r === 7) spy.frame.discs.push([x, y]);
    return o.arc.call(this, x, y, r, ...a);
  };
})();`;

/// The last frame drawn: its labels, the pairs of them that overlap, the probe labels over a
/// robot's body or a goal's flag, the results on the canvas and how many of their discs were
/// drawn, and the console's own account of its layout.
const FRAME = `(() => { const f = window.mapSpy.frame; if (!f) return null;
  const st = window.terraprobe.state; const s = window.terraprobe.lastDrawStats(); const v = s.view;
  const c = document.getElementById('map').getBoundingClientRect();
  const sx = (x) => c.width / 2 + (x - v.cx) * v.scale, sy = (y) => c.height / 2 - (y - v.cy) * v.scale;
  const meet = (a, b) => a.x0 < b.x1 && b.x0 < a.x1 && a.y0 < b.y1 && b.y0 < a.y1;
  const overlaps = [];
  for (let i = 0; i < f.labels.length; i++) for (let j = i + 1; j < f.labels.length; j++) {
    if (meet(f.labels[i], f.labels[j])) overlaps.push(f.labels[i].text + ' / ' + f.labels[j].text);
  }
  const probeLabels = f.labels.filter((l) => /^(#|probe )/.test(l.text || ''));
  const keepOut = [];
  for (const r of st.robots.values()) {
    if (r.pose) {
      const { x_m: x, y_m: y, heading_rad: th } = r.pose; const L = r.footprint.length_m, W = r.footprint.width_m;
      const pts = [[L / 2, W / 2], [-L / 2, W / 2], [-L / 2, -W / 2], [L / 2, -W / 2]]
        .map(([a, b]) => [sx(x + a * Math.cos(th) - b * Math.sin(th)), sy(y + a * Math.sin(th) + b * Math.cos(th))]);
      keepOut.push({ what: 'robot ' + r.id, x0: Math.min(...pts.map((p) => p[0])), x1: Math.max(...pts.map((p) => p[0])),
        y0: Math.min(...pts.map((p) => p[1])), y1: Math.max(...pts.map((p) => p[1])) });
    }
    if (r.goal) { const gx = sx(r.goal.x_m), gy = sy(r.goal.y_m); keepOut.push({ what: 'goal flag ' + r.id, x0: gx, x1: gx + 18, y0: gy - 30, y1: gy }); }
  }
  const covering = [];
  for (const l of probeLabels) for (const k of keepOut) if (meet(l, k)) covering.push(l.text + ' over ' + k.what);
  const on = (x, y) => x > 0 && y > 0 && x < c.width && y < c.height;
  const results = [...st.results.values()].filter((r) => on(sx(r.x_m), sy(r.y_m))).length;
  const L = s.labels || { placed: [], dropped: [], ms: NaN };
  return { labels: f.labels.length, probeLabels: probeLabels.map((l) => l.text), fills: Object.fromEntries(probeLabels.map((l) => [l.text, l.fill])),
    overlaps, covering, results, discs: f.discs.length, frames: window.mapSpy.frames,
    placed: L.placed.map((p) => p.key), placedTexts: L.placed.map((p) => p.text), leaders: L.placed.filter((p) => p.leader).length,
    dropped: L.dropped, ms: L.ms, scale: v.scale }; })()`;

/// Waits for a frame after `frames` (the spy's count), then checks it: no overlapping labels, no
/// probe label over a robot or a goal's flag, a disc for every result on the canvas, and the
/// console's account matching what it drew. Returns the frame.
const checkFrame = async (what, frames = 0) => {
  const f = await until(`(() => { const f = ${FRAME}; return f && f.frames > ${frames} ? f : null; })()`, `${what}: a frame drawn`, 3000);
  if (!f) return null;
  check(f.labels > 0 && !f.overlaps.length, `${what}: ${f.labels} labels (${f.probeLabels.length} of probes, ${f.leaders} with a leader line, ${f.dropped.length} left out${f.dropped.length && f.dropped.length < 6 ? `: ${f.dropped.join(', ')}` : ''}; laid out in ${Number(f.ms).toFixed(2)} ms), none overlapping${f.overlaps.length ? `: ${f.overlaps.slice(0, 6).join('; ')}` : ''}`);
  check(!f.covering.length, `${what}: no probe label over the robot or the goal's flag${f.covering.length ? `: ${f.covering.join('; ')}` : ''}`);
  check(f.discs >= f.results, `${what}: every result on the canvas has its marker (${f.discs} discs, ${f.results} results on the canvas)`);
  check(f.placedTexts.slice().sort().join('|') === f.probeLabels.slice().sort().join('|'), `${what}: lastDrawStats().labels names the labels drawn`);
  return f;
};
const frames = () => js('window.mapSpy.frames');
const wheel = async (x, y, deltaY) => {
  const n = await frames();
  await send('Input.dispatchMouseEvent', { type: 'mouseWheel', x, y, deltaX: 0, deltaY });
  return n;
};
/// The page position of world point (x, y), from the last draw's view.
const onPage = (x, y) => js(`(() => { const v = window.terraprobe.lastDrawStats().view; const r = document.getElementById('map').getBoundingClientRect();
  return [r.x + r.width / 2 + (${x} - v.cx) * v.scale, r.y + r.height / 2 - (${y} - v.cy) * v.scale]; })()`);

await runChecks({ what: 'labels run', page, server, check, failures, shot, shots }, async () => {
  await send('Page.addScriptToEvaluateOnNewDocument', { source: SPY });
  await page.navigate(url);
  await until('!!(window.terraprobe && window.terraprobe.ready)', 'the console loaded', 15000);
  await js('window.terraprobe.ready');
  await until(`window.terraprobe.state.results.size === 7 && window.terraprobe.state.pending.size === 2`, 'seven results (three and three 0.2-0.4 m apart) and two pending requests');

  // 1. The fitted view: the clusters' labels, the pending requests', the robot's and the goal's.
  const fitted = await checkFrame('fitted view');
  if (fitted) check(fitted.probeLabels.length === 9 && !fitted.dropped.length, `all 9 probes labelled at ${fitted.scale.toFixed(1)} px/m (${fitted.probeLabels.join(', ')})`);
  await shot('fitted');

  // 2. Selecting a result in the middle of a cluster: its label is placed first, highlighted.
  let n = await frames();
  await page.click('#result-list [data-probe-key="anymal/6"] .facts');
  await until(`window.terraprobe.state.selectedProbe === 'anymal/6'`, 'a click in the list selects anymal/6');
  const sel = await checkFrame('anymal/6 selected', n);
  if (sel) {
    const text = Object.keys(sel.fills).find((t) => t.startsWith('#6 '));
    check(sel.placed[0] === 'anymal/6' && text && sel.fills[text] === '#fff27a', `its label comes first, highlighted (${sel.placed[0]}, ${text && sel.fills[text]})`);
    check(sel.placed[1] === 'anymal/2' && sel.placed[2] === 'anymal/3' && sel.placed[3] === 'anymal/9',
      `then the pending requests, then the newest results (${sel.placed.slice(0, 5).join(', ')}, ...)`);
  }
  await shot('selected');

  // 3. Approve probe 3: its result (frozen: at once, over the WebSocket) lands 0.3 m from three others.
  n = await frames();
  await page.click('#pending-list [data-probe-key="anymal/3"] .approve');
  await until(`window.terraprobe.state.results.has('anymal/3')`, "probe 3's result arrives over the WebSocket");
  const third = await checkFrame('with the result of probe 3', n);
  if (third) check(third.probeLabels.some((t) => t.startsWith('#3 ')) && third.dropped.length === 0, `#3 is labelled too, none left out (${third.probeLabels.join(', ')})`);
  await shot('after-approve');

  // 4. Zoomed out, the markers crowd: still no overlap. Then zoomed in on the water's edge.
  const [ax, ay] = await onPage(15.15, 6.9);
  let worst = null;
  for (let k = 0; k < 4; k++) {
    n = await wheel(ax, ay, 250);
    const f = await checkFrame(`zoomed out x${k + 1}`, n);
    if (f && (!worst || f.scale < worst.scale)) worst = f;
  }
  if (worst) console.log(`     (at ${worst.scale.toFixed(1)} px/m: ${worst.probeLabels.length} labelled, ${worst.dropped.length} left out)`);
  await shot('zoomed-out');
  for (let k = 0; k < 9; k++) n = await wheel(ax, ay, -250);
  const near = await checkFrame('zoomed in on the water\'s edge', n);
  if (near) check(near.scale > 150 && ['#4 ', '#5 ', '#6 ', '#3 '].every((p) => near.probeLabels.some((t) => t.startsWith(p))), `#3 to #6 each labelled at ${near.scale.toFixed(0)} px/m`);
  await shot('zoomed-in');

  // 5. Hovering a marker names its probe in the readout (also for a probe whose label has no room).
  const [hx, hy] = await onPage(15.3, 6.75);
  await page.mouse('mouseMoved', hx, hy);
  await until(`/^#5 +F 2\\.7 N · C 0\\.97 · x 15\\.30/.test(document.getElementById('cursor-readout').textContent)`, 'hovering probe 5 names it in the readout');

  // 6. 300 results, in clumps of three 0.2-0.4 m apart all over the known area (set in the page's
  // state: the map draws them; the panels are not re-rendered): the labels stay clear of each
  // other, every marker is drawn, some labels are left out, and the layout takes little time.
  await js(`(() => { const res = window.terraprobe.state.results; let id = 100;
    for (let k = 0; k < 100; k++) {
      const x = 0.8 + ((k * 7.31) % 16.5), y = 0.8 + ((k * 3.77) % 10.4);
      for (const [dx, dy] of [[0, 0], [0.3, 0.05], [0.1, 0.3]]) {
        const c = (k % 3) / 3 + 0.1; id++;
        res.set(window.terraprobe.probeKey('anymal', id), { type: 'probe_result', robot: 'anymal', probe_id: id, region_id: 1, x_m: x + dx, y_m: y + dy,
          f_ext_n: 100 * (1 - c), f_hard_n: 100, collapsibility: c, verdict: c > 0.5 ? 'impassable' : 'traversable', override: null });
      }
    } })()`);
  await page.click('#fit');
  const times = [];
  let crowded = null;
  for (let k = 0; k < 6; k++) {
    n = await wheel(683, 400, k % 2 ? 1 : -1);
    const f = await checkFrame(`303 results, draw ${k + 1}`, n);
    if (!f) break;
    times.push(f.ms ?? NaN);
    crowded = f;
  }
  if (crowded) {
    times.sort((a, b) => a - b);
    const median = times[times.length >> 1];
    check(crowded.dropped.length > 0 && crowded.probeLabels.length > 20, `${crowded.probeLabels.length} labelled, ${crowded.dropped.length} left out (markers kept)`);
    check(median < 16, `the label layout takes ${median.toFixed(2)} ms a frame (median of ${times.length}; ${times.map((t) => t.toFixed(2)).join(', ')})`);
    const key = crowded.dropped[0];
    const p = await js(`(() => { const st = window.terraprobe.state; const p = st.results.get(${JSON.stringify(key)}) || st.pending.get(${JSON.stringify(key)});
      return { probe_id: p.probe_id, x_m: p.x_m, y_m: p.y_m, pending: st.pending.has(${JSON.stringify(key)}) }; })()`);
    const [dx, dy] = await onPage(p.x_m, p.y_m);
    await page.mouse('mouseMoved', dx, dy);
    await until(`document.getElementById('cursor-readout').textContent.startsWith('${p.pending ? `probe ${p.probe_id}?` : `#${p.probe_id} `}')`, `hovering ${key}, left out, names it in the readout`);
  }
  await shot('crowded');
});
