// The decoding benchmark on the page's WebGPU kernels (issue 16 part 5): `vla-lab bench decode`'s
// observations, decoders, modes and greedy decisions, run by `web::benchDecodeGpu` in headless
// Chromium on whatever WebGPU adapter it offers (on a machine without a GPU, SwiftShader: a CPU
// emulating one, so its figures are a software adapter's, not a GPU's), with the committed
// weights the page serves. Prints the same lines as the native and the Node runs, the first naming
// the adapter; last line: mask_cot_over_ar=<r> full_cot_over_ar_cot=<r>. Needs `trunk build --release`.
//   node tests-node/bench-decode-gpu.mjs [DECISIONS]    (default 10)
import { existsSync } from 'node:fs';
import { fileURLToPath } from 'node:url';
import { chromium } from 'playwright-core';
import { serveDir } from './static-server.mjs';

const n = Number(process.argv[2] ?? 10);
if (!Number.isInteger(n) || n < 1 || n > 10000) throw new Error(`DECISIONS must be a whole number from 1 to 10000, not ${process.argv[2]}`);
const dist = fileURLToPath(new URL('../dist/', import.meta.url));
if (!existsSync(`${dist}index.html`)) throw new Error('dist/index.html is missing: run `trunk build --release` first');
const { server, url } = await serveDir(dist);
const browser = await chromium.launch({ executablePath: '/usr/bin/chromium', args: ['--no-sandbox', '--disable-dev-shm-usage', '--enable-unsafe-webgpu'] });
try {
  const page = await browser.newPage();
  await page.goto(`${url}?paused=1`);
  await page.waitForFunction(() => window.vlaLab !== undefined, null, { timeout: 600000 });
  const out = await page.evaluate(async (k) => {
    // The page's own module, already initialised by the page.
    const m = await import('/vla-lab.js');
    const bytes = async (name) => new Uint8Array(await (await fetch(`policy/${name}/weights.bin`)).arrayBuffer());
    try {
      return { lines: await m.benchDecodeGpu(await bytes('hybrid'), await bytes('ar'), await bytes('ar-cot'), k) };
    } catch (e) {
      return { error: String(e && e.message ? e.message : e) };
    }
  }, n);
  if (out.error) throw new Error(`the WebGPU benchmark failed: ${out.error}`);
  for (const line of out.lines.split('\n')) console.log(line);
} finally {
  await browser.close();
  server.close();
}
