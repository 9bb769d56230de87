// Checks app.js's decodeMap against the reference reader (protocol/docs/decode_map.py) on the
// fixture map, and that hostile inputs are refused with a MapFormatError instead of crashing:
//
//   node web/dev/decode_test.mjs
//
// Needs python3 (standard library) for the fixture and the reference; no npm packages.

import { execFileSync } from 'node:child_process';
import fs from 'node:fs';
import path from 'node:path';
import { fileURLToPath } from 'node:url';

const here = path.dirname(fileURLToPath(import.meta.url));
const root = path.resolve(here, '..', '..');
// The decoder is the first section of app.js and touches no DOM: load only that part.
const src = fs.readFileSync(path.join(root, 'web', 'app.js'), 'utf8');
const cut = src.indexOf('// Colour maps and layers');
const { decodeMap, MapFormatError } = await import(`data:text/javascript;base64,${Buffer.from(src.slice(0, cut)).toString('base64')}`);

const tmp = fs.mkdtempSync(path.join(fs.realpathSync('/tmp'), 'tp-decode-'));
const mapPath = path.join(tmp, 'map.bin');
execFileSync('python3', ['-c', `import sys; sys.dont_write_bytecode = True; sys.path.insert(0, ${JSON.stringify(here)}); import fixture
open(${JSON.stringify(mapPath)}, 'wb').write(fixture.encode_map(fixture.build_world(), seq=7, stamp_s=12.5))`]);
const bytes = fs.readFileSync(mapPath);
const reference = JSON.parse(execFileSync('python3', [path.join(root, 'protocol', 'docs', 'decode_map.py'), mapPath], { maxBuffer: 1 << 28 }));
fs.rmSync(tmp, { recursive: true, force: true });

let failures = 0;
const check = (ok, what) => {
  console.log(`${ok ? 'ok  ' : 'FAIL'} ${what}`);
  if (!ok) failures++;
};
const ab = (u8) => u8.buffer.slice(u8.byteOffset, u8.byteOffset + u8.byteLength);

const { header, layers } = await decodeMap(ab(bytes));
for (const k of ['seq', 'stamp_s', 'resolution_m', 'origin_x_m', 'origin_y_m', 'width', 'height']) {
  check(header[k] === reference.header[k], `header.${k} = ${header[k]}`);
}
check([...layers.keys()].join() === Object.keys(reference.layers).join(), `layer names: ${[...layers.keys()].join(', ')}`);
for (const [name, values] of layers) {
  const ref = reference.layers[name];
  let bad = 0;
  for (let i = 0; i < values.length; i++) {
    const r = ref[i] === null ? NaN : Math.fround(ref[i]);
    if (!(Number.isNaN(r) ? Number.isNaN(values[i]) : values[i] === r)) bad++;
  }
  check(bad === 0 && values.length === ref.length, `${name}: ${values.length} values equal to the reference${bad ? ` (${bad} differ)` : ''}`);
}

async function refuses(what, mutate) {
  const copy = new Uint8Array(bytes);
  const data = mutate(copy) || copy;
  try {
    await decodeMap(ab(data));
    check(false, `refuses ${what}`);
  } catch (e) {
    check(e instanceof MapFormatError, `refuses ${what}: ${e.message}`);
  }
}
const dv = (u8) => new DataView(u8.buffer, u8.byteOffset, u8.byteLength);
await refuses('a short buffer', (b) => b.subarray(0, 50));
await refuses('a bad magic', (b) => { b[0] = 0x58; });
await refuses('version 2', (b) => { dv(b).setUint16(4, 2, true); });
await refuses('unknown flags', (b) => { dv(b).setUint16(6, 4, true); });
await refuses('width 0', (b) => { dv(b).setUint32(48, 0, true); });
await refuses('width 5000', (b) => { dv(b).setUint32(48, 5000, true); });
await refuses('33 layers', (b) => { dv(b).setUint16(88, 33, true); });
await refuses('payload_len one short', (b) => { dv(b).setUint32(92, dv(b).getUint32(92, true) - 1, true); });
await refuses('payload_len one long', (b) => { dv(b).setUint32(92, dv(b).getUint32(92, true) + 1, true); });
await refuses('a truncated zlib stream', (b) => b.subarray(0, b.length - 100));
// Bytes after the zlib stream: Chromium's DecompressionStream refuses them, Node's accepts them,
// so smoke.mjs checks that case in the browser.
await refuses('a corrupt zlib stream', (b) => { for (let i = 200; i < 260; i++) b[i] ^= 0x5a; });

console.log(failures ? `${failures} failure(s)` : 'all passed');
process.exit(failures ? 1 : 0);
