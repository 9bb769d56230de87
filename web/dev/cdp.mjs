// Headless Chromium driven over the DevTools protocol on a pipe (`--remote-debugging-pipe`:
// Chromium reads commands on fd 3 and answers on fd 4, each message NUL-terminated): the one
// driver of the dev scripts, console_e2e.mjs (the browser half of tests/tests/console_browser.rs),
// smoke.mjs, live_check.mjs, two_robots.mjs and probe_labels.mjs. No debugging port, no
// WebSocket client and no npm package: works on Node 18 (Debian 12's), which has no WebSocket.
//
//   const page = await openPage({ width: 1366, height: 768 });
//   await page.navigate(url); await page.js('1 + 1'); await page.shot('/tmp/x.png'); await page.close();

import { spawn } from 'node:child_process';
import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';

export const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

/// Starts web/dev/fake_server.py ($PYTHON, default python3) on a free port with `args`; resolves
/// to `{ server, url, log }` once it serves, `log()` being everything it wrote to stderr so far
/// (it logs each POST with its body).
export async function startFakeServer(args) {
  const here = path.dirname(new URL(import.meta.url).pathname);
  const server = spawn(process.env.PYTHON || 'python3', [path.join(here, 'fake_server.py'), '--port', '0', ...args],
    { stdio: ['ignore', 'ignore', 'pipe'] });
  let log = '';
  const url = await new Promise((resolve, reject) => {
    server.stderr.setEncoding('utf8');
    server.stderr.on('data', (d) => {
      log += d;
      const m = /console on (http:\/\/[^ ]+\/)/.exec(log);
      if (m) resolve(m[1]);
    });
    server.once('exit', (code) => reject(new Error(`fake_server.py exited (${code}):\n${log}`)));
    setTimeout(() => reject(new Error(`fake_server.py did not start within 30 s:\n${log}`)), 30000);
  });
  return { server, url, log: () => log };
}

/// A tally of named checks, printed as they are made: `check(ok, what)`, and `until(expression,
/// what, ms)`, which polls `expression` in `page` until it is truthy (then returns its value) or
/// `ms` pass (a failure, null). `failures()` counts the failed ones.
export function checker(page) {
  let failures = 0;
  const check = (ok, what) => {
    console.log(`${ok ? 'ok  ' : 'FAIL'} ${what}`);
    if (!ok) failures++;
    return ok;
  };
  const until = async (expression, what, ms = 4000) => {
    const t0 = Date.now();
    while (Date.now() - t0 < ms) {
      const v = await page.js(expression);
      if (v) {
        check(true, what);
        return v;
      }
      await sleep(50);
    }
    check(false, what);
    return null;
  };
  return { check, until, failures: () => failures };
}

/// A check script's run and its end: `body` runs, then a check that the page logged no errors;
/// an exception fails a check (`what: message`) and leaves a 'failure' screenshot; the page and
/// the fake server are closed; the tally is printed and the process exits non-zero on a failure.
export async function runChecks({ what, page, server, check, failures, shot, shots }, body) {
  try {
    await body();
    check(page.errors.length === 0, `no page errors${page.errors.length ? `: ${page.errors.join(' | ')}` : ''}`);
  } catch (e) {
    check(false, `${what}: ${e.message}`);
    try { await shot('failure'); } catch { /* the browser may be gone */ }
  } finally {
    await page.close();
    server.kill();
  }
  console.log(failures() ? `${failures()} failure(s)` : 'all passed', `(screenshots in ${shots})`);
  process.exit(failures() ? 1 : 0);
}

/// The Chromium openPage starts: $CHROMIUM, default /usr/bin/chromium.
export const chromiumPath = () => process.env.CHROMIUM || '/usr/bin/chromium';

/// Starts Chromium (chromiumPath()) with one page of `width` x `height` px, its profile in a new
/// folder named `profilePrefix` and six random characters (removed by `close()`). `errors`
/// collects the page's exceptions and console errors, `exceptions` its exceptions only. If the
/// page cannot be set up, the browser is killed and its profile removed before the error is
/// thrown.
export async function openPage({ width = 1366, height = 768, profilePrefix = path.join(os.tmpdir(), 'tp-chrome-') } = {}) {
  const chromium = chromiumPath();
  if (!fs.existsSync(chromium)) throw new Error(`no Chromium at ${chromium} (apt-get install chromium, or set $CHROMIUM)`);
  const profile = fs.mkdtempSync(profilePrefix);
  const browser = spawn(chromium, ['--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
    '--disable-background-networking', '--disable-component-update', '--disable-sync', `--user-data-dir=${profile}`,
    `--window-size=${width},${height}`, '--remote-debugging-pipe', 'about:blank'], { stdio: ['ignore', 'ignore', 'pipe', 'pipe', 'pipe'] });
  let stderr = '';
  browser.stderr.on('data', (d) => { stderr = (stderr + d).slice(-4000); });
  let exited = false;
  const waiting = new Map();
  browser.once('exit', (code, signal) => {
    exited = true;
    for (const { reject } of waiting.values()) reject(new Error(`Chromium exited (${code ?? signal}):\n${stderr}`));
    waiting.clear();
  });
  const toBrowser = browser.stdio[3];
  const fromBrowser = browser.stdio[4];
  toBrowser.on('error', () => { /* Chromium gone: the calls report it */ });
  const errors = [];
  const exceptions = [];
  let nextId = 0;
  let session = null;
  let inbox = '';
  fromBrowser.setEncoding('utf8');
  fromBrowser.on('data', (chunk) => {
    inbox += chunk;
    let end;
    while ((end = inbox.indexOf('\0')) >= 0) {
      const m = JSON.parse(inbox.slice(0, end));
      inbox = inbox.slice(end + 1);
      if (m.id && waiting.has(m.id)) {
        const { resolve, reject } = waiting.get(m.id);
        waiting.delete(m.id);
        if (m.error) reject(new Error(m.error.message));
        else resolve(m.result);
      } else if (m.method === 'Runtime.exceptionThrown') {
        const text = m.params.exceptionDetails.exception?.description || m.params.exceptionDetails.text;
        errors.push(text);
        exceptions.push(text);
      } else if (m.method === 'Runtime.consoleAPICalled' && m.params.type === 'error') {
        errors.push(m.params.args.map((a) => a.value ?? a.description).join(' '));
      }
    }
  });
  const call = (method, params = {}, sessionId = undefined) => new Promise((resolve, reject) => {
    if (exited) {
      reject(new Error(`Chromium is not running:\n${stderr}`));
      return;
    }
    const id = ++nextId;
    waiting.set(id, { resolve, reject });
    toBrowser.write(`${JSON.stringify(sessionId ? { id, method, params, sessionId } : { id, method, params })}\0`);
  });
  const send = (method, params = {}) => call(method, params, session);

  /// Closes the browser (over the pipe, then by signal) and removes its profile.
  const close = async () => {
    const gone = new Promise((r) => (exited ? r() : browser.once('exit', r)));
    call('Browser.close').catch(() => { /* gone already */ });
    if (await Promise.race([gone.then(() => true), sleep(5000)]) !== true) {
      browser.kill('SIGKILL');
      await Promise.race([gone, sleep(2000)]);
    }
    try { fs.rmSync(profile, { recursive: true, force: true }); } catch { /* Chromium may still hold files */ }
  };

  try {
    const { targetId } = await Promise.race([call('Target.createTarget', { url: 'about:blank' }),
      sleep(20000).then(() => { throw new Error(`Chromium did not answer on its DevTools pipe within 20 s:\n${stderr}`); })]);
    session = (await call('Target.attachToTarget', { targetId, flatten: true })).sessionId;
    await send('Runtime.enable');
    await send('Page.enable');
    await send('Emulation.setDeviceMetricsOverride', { width, height, deviceScaleFactor: 1, mobile: false });
  } catch (e) {
    await close();
    throw e;
  }

  const js = async (expression) => {
    const r = await send('Runtime.evaluate', { expression, awaitPromise: true, returnByValue: true });
    if (r.exceptionDetails) throw new Error(`${expression}: ${r.exceptionDetails.exception?.description || r.exceptionDetails.text}`);
    return r.result.value;
  };
  const mouse = (type, x, y, extra = {}) => send('Input.dispatchMouseEvent', { type, x, y, button: 'left', clickCount: 1, ...extra });
  /// The centre of the element `selector` (scrolled into view), or null.
  const centreOf = (selector) => js(`(() => { const e = document.querySelector(${JSON.stringify(selector)}); if (!e) return null;
    e.scrollIntoView({ block: 'center' }); const r = e.getBoundingClientRect(); return [r.x + r.width / 2, r.y + r.height / 2]; })()`);
  /// A left click at (`x`, `y`) px in the viewport; `holdMs` between press and release (a
  /// person's click takes about 100 ms).
  const clickAt = async (x, y, holdMs = 0) => {
    await mouse('mouseMoved', x, y);
    await mouse('mousePressed', x, y, { buttons: 1 });
    if (holdMs) await sleep(holdMs);
    await mouse('mouseReleased', x, y);
  };
  return {
    send,
    js,
    errors,
    exceptions,
    mouse,
    centreOf,
    clickAt,
    close,
    navigate: (url) => send('Page.navigate', { url }),
    /// A click on the element `selector` (at its centre, scrolled into view), as clickAt.
    async click(selector, holdMs = 0) {
      const box = await centreOf(selector);
      if (!box) throw new Error(`no element ${selector} to click`);
      await clickAt(box[0], box[1], holdMs);
    },
    /// A key press (`key` as in KeyboardEvent.key, e.g. 'Tab', 'Enter', ' ').
    async key(key, code = key, keyCode = 0, shift = false) {
      const text = key.length === 1 ? key : key === 'Enter' ? '\r' : undefined;
      const modifiers = shift ? 8 : 0;
      await send('Input.dispatchKeyEvent', { type: 'keyDown', key, code, windowsVirtualKeyCode: keyCode, text, modifiers });
      await send('Input.dispatchKeyEvent', { type: 'keyUp', key, code, windowsVirtualKeyCode: keyCode, modifiers });
    },
    /// A PNG screenshot of the viewport into `file`.
    async shot(file) {
      const r = await send('Page.captureScreenshot', { format: 'png' });
      fs.writeFileSync(file, Buffer.from(r.data, 'base64'));
    },
  };
}
