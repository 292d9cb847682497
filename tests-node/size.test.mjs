// The page's size budget: the whole built page (dist/: wasm, JS, HTML, CSS, the three decoders'
// weights) gzipped, at most the lab's limit of 4 MB.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { readdirSync, readFileSync, statSync } from 'node:fs';
import { join } from 'node:path';
import { gzipSync } from 'node:zlib';
import { fileURLToPath } from 'node:url';

const DIST = fileURLToPath(new URL('../dist/', import.meta.url));
export const PAGE_BUDGET = 4e6; // bytes, gzipped: the lab's whole budget, now that the three decoders' weights (f32) ship with it

function files(dir) {
  return readdirSync(dir).flatMap((f) => (statSync(join(dir, f)).isDirectory() ? files(join(dir, f)) : [join(dir, f)]));
}

test(`the built page is at most ${PAGE_BUDGET / 1e6} MB gzipped`, () => {
  let raw = 0;
  let gz = 0;
  for (const f of files(DIST)) {
    const b = readFileSync(f);
    raw += b.length;
    gz += gzipSync(b, { level: 9 }).length;
  }
  console.log(`page: ${(raw / 1e6).toFixed(2)} MB raw, ${(gz / 1e6).toFixed(2)} MB gzipped (budget ${PAGE_BUDGET / 1e6} MB)`);
  assert.ok(raw > 0, 'dist/ is empty: run trunk build --release first');
  assert.ok(gz <= PAGE_BUDGET, `the page is ${gz} bytes gzipped, over the ${PAGE_BUDGET} budget`);
});
