// Two robots on one base station, in headless Chromium against fake_server.py --robots 2: each
// robot numbers its probes from 1, so "anymal" and "bravo" both have probe 1 (a result) and
// probes 2 and 3 (pending). The console must keep them apart: one queue entry each (keyed
// data-probe-key="robot/id"), labels naming the robot, approve / deny / override sent with the
// right "robot" in the body (read back from the fake server's log), a result or a decision of
// one robot's probe leaving the other's alone, the force plot's selection and its curves (one
// colour per robot and probe id, kept as results arrive, the legend clear of the F_hard label),
// and the "needs a decision" toasts of two requests with the same id (they arrive together over
// the WebSocket). No npm packages; Node 18 or later. About 15 s.
//
//   node web/dev/two_robots.mjs [/tmp/console-two]     # screenshots there; exits non-zero on a failure
//
// $PYTHON chooses the Python (default python3), $CHROMIUM the browser.

import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';
import { checker, openPage, runChecks, sleep, startFakeServer } from './cdp.mjs';

const shots = process.argv[2] || path.join(os.tmpdir(), 'console-two');
fs.mkdirSync(shots, { recursive: true });


// A new request (one per robot, same id) 2 s after none is pending.
const { server, url, log: serverLog } = await startFakeServer(['--robots', '2', '--probe-interval', '2']);
/// The bodies the fake server logged for POST `route`, parsed.
const posted = (route) => [...serverLog().matchAll(/POST (\S+) (\{.*\})\n/g)].filter((m) => m[1] === route).map((m) => JSON.parse(m[2]));

const page = await openPage({ width: 1366, height: 900 });
const { js } = page;
const { check, until, failures } = checker(page);
const untilNode = async (test, what, ms = 4000) => {
  const t0 = Date.now();
  while (Date.now() - t0 < ms) {
    if (test()) return check(true, what);
    await sleep(50);
  }
  return check(false, what);
};
const shot = (name) => page.shot(path.join(shots, `${name}.png`));
const keys = (list) => js(`[...document.querySelectorAll('#${list} [data-probe-key]')].map((e) => e.dataset.probeKey).sort().join(' ')`);
const head = (key) => js(`document.querySelector('#probe-queue [data-probe-key="${key}"] .head').textContent`);
const pending = (key) => `window.terraprobe.state.pending.has(${JSON.stringify(key)})`;

// What the force plot draws, recorded from its canvas's 2D context (each frame starts with the
// white background): the legend's swatches (14 x 4 px) and texts with their boxes, and the
// colours of the curves (the strokes of more than 20 points).
const FORCE_SPY = `(() => { if (window.forceSpy) return true;
  const ctx = document.getElementById('force-plot').getContext('2d');
  const spy = { frame: null }; let points = 0;
  const o = { fillRect: ctx.fillRect, fillText: ctx.fillText, beginPath: ctx.beginPath, lineTo: ctx.lineTo, stroke: ctx.stroke };
  ctx.fillRect = function (x, y, w, h) {
    if (x === 0 && y === 0) spy.frame = { swatches: [], texts: [], curves: [] };
    else if (spy.frame && w === 14 && h === 4) spy.frame.swatches.push({ x0: x, x1: x + w, y0: y, y1: y + h, colour: this.fillStyle });
    return o.fillRect.call(this, x, y, w, h);
  };
  ctx.fillText = function (text, x, y) {
    if (spy.frame) {
      const m = this.measureText(text);
      const x0 = this.textAlign === 'right' ? x - m.width : this.textAlign === 'center' ? x - m.width / 2 : x;
      spy.frame.texts.push({ text, x0, x1: x0 + m.width, y0: y - m.actualBoundingBoxAscent, y1: y + m.actualBoundingBoxDescent });
    }
    return o.fillText.call(this, text, x, y);
  };
  ctx.beginPath = function () { points = 0; return o.beginPath.call(this); };
  ctx.lineTo = function (...a) { points++; return o.lineTo.apply(this, a); };
  ctx.stroke = function (...a) { if (spy.frame && points > 20) spy.frame.curves.push(this.strokeStyle); return o.stroke.apply(this, a); };
  window.forceSpy = spy; return true; })()`;
/// The force plot's last frame: `legend` maps each legend label ("bravo #1") to its swatch's
/// colour, `curves` lists the curves' colours, `clash` the legend items the F_hard label overlaps.
const FORCE = `(() => { const f = window.forceSpy.frame; if (!f) return null;
  const meet = (a, b) => a.x0 < b.x1 && b.x0 < a.x1 && a.y0 < b.y1 && b.y0 < a.y1;
  const items = f.texts.filter((t) => /^\\S+ #\\d+$/.test(t.text));
  const legend = {}; const clash = [];
  const fHard = f.texts.find((t) => /^F_hard /.test(t.text));
  for (const t of items) {
    const sw = f.swatches.find((s) => Math.abs(s.x1 + 4 - t.x0) < 0.5 && s.y0 < t.y1 && t.y0 < s.y1);
    legend[t.text] = sw ? sw.colour : null;
    if (fHard && (meet(t, fHard) || (sw && meet(sw, fHard)))) clash.push(t.text);
  }
  return { legend, curves: f.curves, clash, fHard: !!fHard }; })()`;
/// Checks the force plot shows `labels`, each in a colour of its own (its curve's and its
/// swatch's), keeping the colours of `before` (an earlier FORCE), clear of the F_hard label.
const forceColours = async (labels, before) => {
  const want = labels.slice().sort().join();
  const f = await until(`(() => { const f = ${FORCE}; return f && Object.keys(f.legend).sort().join() === ${JSON.stringify(want)} && f.curves.length === ${labels.length} ? f : null; })()`,
    `the force plot shows ${labels.join(', ')}`);
  if (!f) return null;
  const colours = labels.map((l) => f.legend[l]);
  check(colours.every(Boolean) && new Set(colours).size === labels.length,
    `each in a colour of its own (${labels.map((l, i) => `${l} ${colours[i]}`).join(', ')})`);
  check(f.curves.slice().sort().join() === colours.slice().sort().join(), `the curves in their legend's colours (${f.curves.join(', ')})`);
  if (before) {
    const kept = Object.keys(before.legend).filter((l) => before.legend[l] === f.legend[l]);
    check(kept.length === Object.keys(before.legend).length, `the earlier curves keep their colours (${Object.keys(before.legend).join(', ')})`);
  }
  check(f.fHard && !f.clash.length, `the legend clear of the F_hard label${f.clash.length ? ` (it overlaps ${f.clash.join(', ')})` : ''}`);
  return f;
};

await runChecks({ what: 'two-robot run', page, server, check, failures, shot, shots }, async () => {
  await page.navigate(url);
  await until('!!(window.terraprobe && window.terraprobe.ready)', 'the console loaded', 15000);
  await js('window.terraprobe.ready');
  await js(FORCE_SPY);
  await until(`document.getElementById('ws-state').dataset.state === 'open'`, 'WebSocket live');
  check(await js(`window.terraprobe.probeKey('bravo', 2)`) === 'bravo/2', 'probeKey(robot, id) is "robot/id"');

  // 1. Both robots' probes, one entry each.
  const p = await keys('pending-list');
  check(p === 'anymal/2 anymal/3 bravo/2 bravo/3', `four pending entries, two robots' probes 2 and 3 (${p})`);
  const r = await keys('result-list');
  check(r === 'anymal/1 bravo/1', `both robots' probe 1 in the results (${r})`);
  check(await js(`window.terraprobe.state.pending.size === 4 && window.terraprobe.state.results.size === 2`), 'state.pending holds 4, state.results 2');
  const heads = [await head('anymal/2'), await head('bravo/2'), await head('anymal/1'), await head('bravo/1')];
  check(/Probe anymal #2 ·/.test(heads[0]) && /Probe bravo #2 ·/.test(heads[1]) && /Probe anymal #1 ·/.test(heads[2]) && /Probe bravo #1 ·/.test(heads[3]),
    `labels name the robot: ${heads.map((h) => JSON.stringify(h.trim())).join(', ')}`);
  await shot('two-robots');
  // The force plot: both robots' probe 1, in two colours.
  const force1 = await forceColours(['anymal #1', 'bravo #1']);

  // 2. The force plot's selection: bravo's probe 1, not anymal's.
  await page.click('#result-list [data-probe-key="bravo/1"] .facts');
  await until(`window.terraprobe.state.selectedProbe === 'bravo/1'`, 'a click selects bravo/1 for the force plot');
  check(await js(`[...document.querySelectorAll('#result-list .result.selected')].map((e) => e.dataset.probeKey).join()`) === 'bravo/1', 'only bravo/1 shows selected');
  const caption = await js(`document.getElementById('force-caption').textContent`);
  check(/^probe bravo #1:/.test(caption), `the force caption names it (${JSON.stringify(caption)})`);

  // 3. The fake refuses a decision that names no robot when the id is ambiguous, as the base does.
  const status = await js(`fetch('/api/v1/probes/3/deny', { method: 'POST', headers: { 'Content-Type': 'application/json' }, body: '{}' }).then((r) => r.status)`);
  check(status === 409, `POST /probes/3/deny {} answers 409 with two robots' probe 3 (${status})`);

  // 4. Approve bravo's probe 2: the body names bravo; anymal's probe 2 stays pending, also after
  // bravo's result arrives.
  await page.click('#pending-list [data-probe-key="bravo/2"] .approve');
  await untilNode(() => posted('/api/v1/probes/2/approve').some((b) => b.robot === 'bravo'), 'approve bravo/2 sends {"robot": "bravo"}');
  check(posted('/api/v1/probes/2/approve').every((b) => b.robot === 'bravo'), `and only that (${JSON.stringify(posted('/api/v1/probes/2/approve'))})`);
  await until(`!${pending('bravo/2')} && !document.querySelector('#pending-list [data-probe-key="bravo/2"]')`, 'bravo/2 leaves the queue');
  await until(`window.terraprobe.state.results.has('bravo/2')`, "bravo/2's result arrives", 5000);
  check(await js(`${pending('anymal/2')} && !!document.querySelector('#pending-list [data-probe-key="anymal/2"] .approve')`), 'anymal/2 is still pending, with its entry');
  const force2 = await forceColours(['anymal #1', 'bravo #1', 'bravo #2'], force1);

  // 5. Deny anymal's probe 3: bravo's stays.
  await page.click('#pending-list [data-probe-key="anymal/3"] .deny');
  await untilNode(() => posted('/api/v1/probes/3/deny').some((b) => b.robot === 'anymal'), 'deny anymal/3 sends {"robot": "anymal"}');
  await until(`!${pending('anymal/3')}`, 'anymal/3 leaves the queue');
  check(await js(pending('bravo/3')), 'bravo/3 is still pending');

  // 6. Override bravo's probe 1: anymal's probe 1 keeps the robot's verdict.
  await page.click('#result-list [data-probe-key="bravo/1"] .override-impassable');
  await untilNode(() => posted('/api/v1/probes/1/override').some((b) => b.robot === 'bravo' && b.verdict === 'impassable'),
    'override bravo/1 sends {"verdict": "impassable", "robot": "bravo"}');
  await until(`window.terraprobe.state.results.get('bravo/1').override === 'impassable'`, 'bravo/1 overridden');
  check(await js(`window.terraprobe.state.results.get('anymal/1').override === null`), 'anymal/1 not overridden');
  await shot('decided');

  // 7. The rest denied; the next requests come for both robots with one id, each with its toast;
  // deciding one robot's takes its toast away and leaves the other's.
  await page.click('#pending-list [data-probe-key="anymal/2"] .deny');
  await until(`!${pending('anymal/2')}`, 'anymal/2 denied');
  await page.click('#pending-list [data-probe-key="bravo/3"] .deny');
  await until(`!${pending('bravo/3')}`, 'bravo/3 denied');
  const toasts = `[...document.querySelectorAll('.toast.warn')].map((e) => e.textContent).filter((t) => /needs a decision/.test(t))`;
  const both = await until(`(() => { const t = ${toasts}; const a = t.map((x) => /Probe anymal #(\\d+) requested/.exec(x)).find(Boolean);
      const b = t.map((x) => /Probe bravo #(\\d+) requested/.exec(x)).find(Boolean); return a && b && a[1] === b[1] ? Number(a[1]) : null; })()`,
  'new requests of both robots, same id, one toast each', 6000);
  if (both) {
    await shot('two-toasts');
    await page.click(`#pending-list [data-probe-key="bravo/${both}"] .approve`, 120);
    await until(`!${pending(`bravo/${both}`)}`, `bravo/${both} approved`);
    await until(`!${toasts}.some((t) => /Probe bravo #${both} requested/.test(t))`, `bravo/${both}'s toast goes`, 1000);
    check(await js(`${toasts}.some((t) => /Probe anymal #${both} requested/.test(t))`), `anymal/${both}'s toast stays`);
    check(await js(pending(`anymal/${both}`)), `anymal/${both} still pending`);
    check(posted(`/api/v1/probes/${both}/approve`).map((b) => b.robot).join() === 'bravo', `only bravo's probe ${both} approved`);
    await page.click(`#pending-list [data-probe-key="anymal/${both}"] .deny`, 120);
    await until(`!${pending(`anymal/${both}`)} && !${toasts}.some((t) => /Probe anymal #${both} requested/.test(t))`, `anymal/${both} denied, its toast gone`, 2000);
    await until(`window.terraprobe.state.results.has('bravo/${both}')`, `bravo/${both}'s result arrives`, 5000);
    await forceColours(['anymal #1', 'bravo #1', 'bravo #2', `bravo #${both}`], force2);
  }
  await shot('end');
  // Every probe write but the bare one of step 3 (made by this script, not by the console).
  const noRobot = [...serverLog().matchAll(/POST (\/api\/v1\/probes\/\S+) (\{.*\})\n/g)].filter((m) => !JSON.parse(m[2]).robot).map((m) => `${m[1]} ${m[2]}`);
  check(noRobot.join() === '/api/v1/probes/3/deny {}', `every probe write of the console named its robot (bare: ${JSON.stringify(noRobot)})`);
});
