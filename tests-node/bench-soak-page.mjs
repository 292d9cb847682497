// The soak in the page (issue 16, part 2): EPISODES episodes of the page's default policy stack
// (hybrid, Full CoT) in the evaluation worker in headless Chromium, the worker's wasm memory read
// after every episode and the page's JS heap sampled every 10 s, each sample taken right after a
// full garbage collection (DevTools' HeapProfiler.collectGarbage, then Runtime.getHeapUsage), so
// that it is what the page keeps alive, not where the collector's sawtooth happened to be. The
// heap growth is the run's, from the end of the first tenth to the last sample taken while it was
// in flight; the finished report (every episode's record, kept by the page to table, plot and
// download) is the run's product, and its heap is printed on a line of its own.
// Prints per tenth: episodes/s,
// control ticks/s, wasm memory, JS heap; last line:
//   wasm_growth=<g> heap_growth=<h> slowdown=<s> episodes=<n> recorded=<k>
// (growth from the end of the first tenth, the warm-up, to the end; the last tenth's ticks/s over
// the second tenth's: ticks, as the tenths hold different tasks, whose episodes differ in
// length). Needs `trunk build --release` (dist/).
//   node tests-node/bench-soak-page.mjs [EPISODES]    (default 2000: all 40 tasks × 50 states)
import { fileURLToPath } from 'node:url';
import { chromium } from 'playwright-core';
import { serveDir } from './static-server.mjs';

const n = Number(process.argv[2] ?? 2000);
if (!Number.isInteger(n) || n < 10 || n > 2000) throw new Error(`EPISODES must be a whole number from 10 to 2000 (one evaluation of all 40 tasks × up to 50 states), not ${process.argv[2]}`);
const k = Math.ceil(n / 40);
const { server, url } = await serveDir(fileURLToPath(new URL('../dist/', import.meta.url)));
const browser = await chromium.launch({ executablePath: '/usr/bin/chromium', args: ['--no-sandbox', '--disable-dev-shm-usage', '--enable-precise-memory-info'] });
try {
  const page = await browser.newPage();
  await page.goto(`${url}?paused=1&eval=1&esuite=all&ek=${k}`);
  await page.waitForFunction(() => document.body.dataset.evaluating === '1', null, { timeout: 600000 });
  const cdp = await page.context().newCDPSession(page);
  const heap = [];
  for (;;) {
    await cdp.send('HeapProfiler.collectGarbage');
    const { usedSize } = await cdp.send('Runtime.getHeapUsage');
    const s = await page.evaluate(() => ({ done: window.vlaLab.evaluation.memorySampleCount, running: document.body.dataset.evaluating === '1' }));
    s.heap = usedSize;
    heap.push(s);
    if (!s.running) break;
    await new Promise((r) => setTimeout(r, 10000));
  }
  const samples = await page.evaluate(() => window.vlaLab.evaluation.memorySamples);
  const report = JSON.parse(await page.evaluate(() => window.vlaLab.evaluation.lastReport));
  const total = samples.length;
  const tenth = Math.floor(total / 10);
  const rows = [];
  for (let t = 1; t <= 10; t++) {
    const end = samples[t * tenth - 1];
    const start = t === 1 ? { seconds: 0 } : samples[(t - 1) * tenth - 1];
    const h = heap.filter((x) => x.running && x.done <= t * tenth).pop() || heap[0];
    const ticks = report.per_episode.slice((t - 1) * tenth, t * tenth).reduce((a, e) => a + e.steps, 0);
    const s = end.seconds - start.seconds;
    rows.push({ t, done: end.done, eps: tenth / s, rate: ticks / s, wasm: end.wasmBytes, heap: h.heap });
  }
  console.log(`soak in the page: ${total} episodes of ${report.settings.policy} in the worker`);
  console.log('tenth  episodes  episodes/s  ticks/s  wasm_MB  heap_MB');
  for (const r of rows) console.log(`${String(r.t).padStart(5)} ${String(r.done).padStart(9)} ${r.eps.toFixed(2).padStart(11)} ${r.rate.toFixed(0).padStart(8)} ${(r.wasm / 1e6).toFixed(1).padStart(8)} ${(r.heap / 1e6).toFixed(1).padStart(8)}`);
  const last = heap[heap.length - 1];
  console.log(`JS heap with the finished report (${total} episodes' records) kept: ${(last.heap / 1e6).toFixed(1)} MB, ${((last.heap - rows[9].heap) / total).toFixed(0)} bytes an episode over the last in-flight sample`);
  const recorded = report.per_episode.filter((e) => typeof e.hash === 'string' && e.hash.length === 16).length;
  console.log(`wasm_growth=${((rows[9].wasm - rows[0].wasm) / rows[0].wasm).toFixed(4)} heap_growth=${rows[0].heap ? ((rows[9].heap - rows[0].heap) / rows[0].heap).toFixed(4) : 'n/a'} slowdown=${(rows[9].rate / rows[1].rate).toFixed(3)} episodes=${total} recorded=${recorded}`);
} finally {
  await browser.close();
  server.close();
}
