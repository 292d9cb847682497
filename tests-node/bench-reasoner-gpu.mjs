// The reasoner benchmark on the page's WebGPU kernels (issue 13 part 7): `vla-lab bench
// reasoner`'s scenes and search, run by `web::benchReasonerGpu` in headless Chromium on whatever
// WebGPU adapter it offers (on a machine without a GPU, SwiftShader: a CPU emulating one, so its
// figures are a software adapter's, not a GPU's), with the committed files the page serves: the
// policy's decisions on its kernels, the search's leaf evaluations batched on the reasoner's, and
// the same searches on the CPU's leaves beside them. Prints the same lines as the native and the
// Node runs, the first naming the adapter; last line:
// reasoner_over_policy=<r> batched_speedup=<s> sims_per_s=<n>. Needs `trunk build --release`.
//   node tests-node/bench-reasoner-gpu.mjs [DECISIONS]    (default 20)
import { existsSync } from 'node:fs';
import { fileURLToPath } from 'node:url';
import { chromium } from 'playwright-core';
import { serveDir } from './static-server.mjs';

const n = Number(process.argv[2] ?? 20);
if (!Number.isInteger(n) || n < 1 || n > 10000) throw new Error(`DECISIONS must be a whole number from 1 to 10000, not ${process.argv[2]}`);
const dist = fileURLToPath(new URL('../dist/', import.meta.url));
if (!existsSync(`${dist}index.html`)) throw new Error('dist/index.html is missing: run `trunk build --release` first');
const { server, url } = await serveDir(dist);
const browser = await chromium.launch({ executablePath: '/usr/bin/chromium', args: ['--no-sandbox', '--disable-dev-shm-usage', '--enable-unsafe-webgpu'] });
try {
  const page = await browser.newPage();
  // A search whose WebGPU leaves chose otherwise than the CPU's is warned of by the benchmark.
  page.on('console', (m) => { if (m.text().startsWith('bench reasoner:')) console.log(`page: ${m.text()}`); });
  await page.goto(`${url}?paused=1`);
  await page.waitForFunction(() => window.vlaLab !== undefined, null, { timeout: 600000 });
  const out = await page.evaluate(async (k) => {
    // The page's own module, already initialised by the page.
    const m = await import('/vla-lab.js');
    const bytes = async (p) => new Uint8Array(await (await fetch(p)).arrayBuffer());
    try {
      return { lines: await m.benchReasonerGpu(await bytes('policy/hybrid/weights.bin'), await bytes('reasoner/world_model.bin'), await bytes('reasoner/value.bin'), await bytes('reasoner/kde.bin'), k) };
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
