// Runs a benchmark in the built page (dist/) in headless Chromium with its WebGPU adapter (on a
// machine without a GPU, SwiftShader): the page's own module, already initialised by the page,
// with the committed files it serves. Shared by bench-decode-gpu.mjs and bench-reasoner-gpu.mjs.
import { existsSync } from 'node:fs';
import { fileURLToPath } from 'node:url';
import { chromium } from 'playwright-core';
import { serveDir } from './static-server.mjs';

/**
 * The whole number of decisions from the command line (`argv[2]`, else `fallback`), refused by
 * name out of 1–10000.
 */
export function decisionsArg(fallback) {
  const n = Number(process.argv[2] ?? fallback);
  if (!Number.isInteger(n) || n < 1 || n > 10000) throw new Error(`DECISIONS must be a whole number from 1 to 10000, not ${process.argv[2]}`);
  return n;
}

/**
 * Opens the page paused, runs `run(arg)` in it (an async function evaluated in the page; it
 * returns `{ lines }` or `{ error }`), prints every line and closes. `onConsole(text)` sees the
 * page's console messages.
 */
export async function printInPage(run, arg, onConsole = () => {}) {
  const dist = fileURLToPath(new URL('../dist/', import.meta.url));
  if (!existsSync(`${dist}index.html`)) throw new Error('dist/index.html is missing: run `trunk build --release` first');
  const { server, url } = await serveDir(dist);
  const browser = await chromium.launch({ executablePath: '/usr/bin/chromium', args: ['--no-sandbox', '--disable-dev-shm-usage', '--enable-unsafe-webgpu'] });
  try {
    const page = await browser.newPage();
    page.on('console', (m) => onConsole(m.text()));
    await page.goto(`${url}?paused=1`);
    await page.waitForFunction(() => window.vlaLab !== undefined, null, { timeout: 600000 });
    const out = await page.evaluate(run, arg);
    if (out.error) throw new Error(`the WebGPU benchmark failed: ${out.error}`);
    for (const line of out.lines.split('\n')) console.log(line);
  } finally {
    await browser.close();
    server.close();
  }
}
