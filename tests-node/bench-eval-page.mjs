// The page's evaluation speed beside the CLI's, in one run: one task's EPISODES episodes of the
// hybrid policy (Full CoT) in the page's worker in Debian's headless Chromium (the CPU engine),
// then the same evaluation by the native release CLI on one thread. Checks that both give the
// same episodes (outcomes and hashes) and prints, last:
//   page_eval_s=<p> native_eval_s=<n> page_over_native=<r> episodes=<k>
// Needs `trunk build --release` (dist/) and the release CLI: `bash .ci/bench-eval` does both.
//   node tests-node/bench-eval-page.mjs [SUITE] [TASK] [EPISODES]
import { execFileSync } from 'node:child_process';
import { readFileSync, mkdtempSync } from 'node:fs';
import { tmpdir, homedir } from 'node:os';
import { join } from 'node:path';
import { fileURLToPath } from 'node:url';
import { chromium } from 'playwright-core';
import { serveDir } from './static-server.mjs';
import { DEFAULTS } from '../web/params.js';

const [suite = 'goal', task = '2', episodes = '50'] = process.argv.slice(2);
const DIST = fileURLToPath(new URL('../dist/', import.meta.url));
const bin = process.env.VLA_RELEASE_BIN || join(process.env.CARGO_TARGET_DIR || join(homedir(), '.cache/vla-lab/target'), 'release/vla-lab');

const { server, url } = await serveDir(DIST);
const browser = await chromium.launch({ executablePath: '/usr/bin/chromium', args: ['--no-sandbox', '--disable-dev-shm-usage'] });
let web;
try {
  const page = await browser.newPage();
  await page.goto(`${url}?paused=1&eval=1&esuite=${suite}&etasks=${task}&ek=${episodes}`);
  await page.waitForFunction(() => document.body.dataset.evaluating === '1', null, { timeout: 600000 });
  await page.waitForFunction(() => document.body.dataset.evaluating === '' && window.vlaLab.evaluation.lastReport, null, { timeout: 3600000, polling: 1000 });
  web = JSON.parse(await page.evaluate(() => window.vlaLab.evaluation.lastReport));
} finally {
  await browser.close();
  server.close();
}
const out = join(mkdtempSync(join(tmpdir(), 'vla-bench-')), 'r.json');
// The page decodes by its own default (DEFAULTS.decode), the CLI by argmax unless told.
execFileSync(bin, ['eval', '--policy', 'hybrid', '--action-decode', DEFAULTS.decode, '--suite', suite, '--task', task, '--episodes-per-task', episodes, '--seed', '0', '--threads', '1', '--json', out], { stdio: 'pipe' });
const native = JSON.parse(readFileSync(out, 'utf8'));
const key = (r) => JSON.stringify(r.per_episode.map((e) => [e.init, e.success, e.steps, e.hash]));
if (key(web) !== key(native)) throw new Error('the page and the CLI ran different episodes');
const [p, n] = [web.aggregated.eval_s, native.aggregated.eval_s];
console.log(`${suite} task ${task}: ${web.per_episode.length} episodes, success ${web.aggregated.pc_success.toFixed(1)} % in both`);
console.log(`page_eval_s=${p.toFixed(1)} native_eval_s=${n.toFixed(1)} page_over_native=${(p / n).toFixed(2)} episodes=${web.per_episode.length}`);
