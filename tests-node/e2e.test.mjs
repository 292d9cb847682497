// The page end to end in Debian's headless Chromium (playwright-core drives /usr/bin/chromium; no
// browser is downloaded): it loads, the 3D canvas is not blank, teleop keys move the arm, the
// scripted pick lifts the cube, and the console stays free of errors. Needs `trunk build` first
// (.ci/test does it); set VLA_SCREENSHOT=path.png to keep a screenshot.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { existsSync, readFileSync, mkdtempSync } from 'node:fs';
import { execFileSync } from 'node:child_process';
import { tmpdir, homedir } from 'node:os';
import { join } from 'node:path';
import { fileURLToPath } from 'node:url';
import { gzipSync } from 'node:zlib';
import { chromium } from 'playwright-core';
import { serveDir, CSP } from './static-server.mjs';
import { DEMO, DEFAULTS } from '../web/params.js';

// The first visit's demo episode (web/params.js DEMO): the CLI's flags and the page's query for it,
// so that the tests which play it follow DEMO when the committed policy moves it.
const DEMO_EPISODE = ['--suite', DEMO.suite, '--task', String(DEMO.task), '--init', String(DEMO.init), '--seed', '0'];
const DEMO_QUERY = `?suite=${DEMO.suite}&task=${DEMO.task}&init=${DEMO.init}`;
// The page decodes actions by its own default (web/params.js DEFAULTS.decode, mean-bin), the CLI
// by argmax unless told: the CLI runs that stand for the page's default name it.
const PAGE_DECODE = ['--action-decode', DEFAULTS.decode];
const PAGE_DECODE_FLAG = PAGE_DECODE.join(' ');

const DIST = fileURLToPath(new URL('../dist/', import.meta.url));
// The repository root: the CLI's --weights paths are relative to it, as the page's reports name them.
const ROOT = fileURLToPath(new URL('..', import.meta.url));
const ARGS = ['--no-sandbox', '--disable-dev-shm-usage', '--disable-quic', '--no-first-run', '--disable-background-networking',
  '--disable-component-update', '--disable-sync'];
// With this flag headless Chromium offers WebGPU (SwiftShader); without it, only WebGL2. Headless
// screenshots do not capture WebGPU canvases (measured: a canvas cleared to red reads back blank),
// so pixels are checked on the WebGL2 path and the WebGPU path is checked for start-up and errors
// here, and for its pixels by the browser wasm test (an offscreen render read back).
const WEBGPU = '--enable-unsafe-webgpu';
// Every wait below waits for an event (a tick count, a flag, a decision count), never for a span of
// time; LIMIT only bounds how long an event may take to come, far above what a busy fresh machine
// needs (issue 11: a fixed wait or a tight limit passes or fails with the machine's load).
const LIMIT = 240000;
// Waits until the scene has stepped `n` more ticks than it had at the call.
async function ticks(page, n) {
  const t0 = await page.evaluate(() => window.vlaLab.lab.tick);
  await page.waitForFunction(([t, k]) => window.vlaLab.lab.tick >= t + k, [t0, n], { timeout: LIMIT });
}

async function openPage(query = '', extraArgs = [], extra = undefined) {
  assert.ok(existsSync(`${DIST}index.html`), 'dist/index.html is missing: run `trunk build --release` first');
  const { server, url } = await serveDir(DIST, extra);
  const browser = await chromium.launch({ executablePath: '/usr/bin/chromium', args: [...ARGS, ...extraArgs] });
  const page = await browser.newPage({ viewport: { width: 1100, height: 760 } });
  const problems = [];
  page.on('console', (m) => {
    if (m.type() === 'error') problems.push(`console error: ${m.text()}`);
    if (m.type() === 'warning' && process.env.VLA_E2E_WARNINGS) console.log(`console warning: ${m.text()}`);
  });
  page.on('pageerror', (e) => problems.push(`page error: ${e.message}`));
  // The page asks nothing of another origin (no CDN): every request stays on the server's.
  const origin = new URL(url).origin;
  page.on('request', (r) => {
    const u = r.url();
    if (!u.startsWith(origin) && !u.startsWith('data:') && !u.startsWith('blob:') && !u.startsWith(url.replace('127.0.0.1', 'localhost'))) problems.push(`request outside the page's origin: ${u}`);
  });
  // Every Content-Security-Policy violation, from the page and its worker, is a problem.
  await page.addInitScript(() => {
    window.__cspViolations = [];
    document.addEventListener('securitypolicyviolation', (e) => window.__cspViolations.push(`${e.violatedDirective} ${e.blockedURI}`));
  });
  const response = await page.goto(url + query);
  page.__csp = response.headers()['content-security-policy'];
  await page.waitForFunction(() => document.body.dataset.ready, null, { timeout: LIMIT });
  const close = async () => { await browser.close(); server.close(); };
  return { page, problems, close, url };
}

test('the page loads, draws, obeys teleop keys, and logs no errors', async () => {
  const { page, problems, close } = await openPage('?seed=3');
  try {
    assert.equal(await page.evaluate(() => document.body.dataset.ready), '1', await page.textContent('#errors'));
    const backend = await page.textContent('#backend');
    assert.equal(backend, 'WebGL2', `no 3D view: ${await page.textContent('#errors')}`);
    await ticks(page, 10);
    if (process.env.VLA_SCREENSHOT) await page.screenshot({ path: process.env.VLA_SCREENSHOT });
    // The 3D canvas is not blank: many distinct colours.
    const png = await page.locator('#view').screenshot();
    const viewColours = await page.evaluate(async (b64) => {
      // Decoded here, not fetched from a data: URL: the page's policy allows no such request.
      const img = await createImageBitmap(new Blob([Uint8Array.from(atob(b64), (c) => c.charCodeAt(0))], { type: 'image/png' }));
      const c = new OffscreenCanvas(img.width, img.height).getContext('2d');
      c.drawImage(img, 0, 0);
      const d = c.getImageData(0, 0, img.width, img.height).data;
      const s = new Set();
      for (let i = 0; i < d.length; i += 4) s.add((d[i] << 16) | (d[i + 1] << 8) | d[i + 2]);
      return s.size;
    }, png.toString('base64'));
    assert.ok(viewColours > 30, `the 3D view shows only ${viewColours} colours: blank?`);
    // Distinct colours of a canvas the policy's view is drawn on.
    const canvasColours = (id) => page.evaluate((el) => {
      const cv = document.getElementById(el);
      const c = cv.getContext('2d').getImageData(0, 0, cv.width, cv.height).data;
      const s = new Set();
      for (let i = 0; i < c.length; i += 4) s.add((c[i] << 16) | (c[i + 1] << 8) | c[i + 2]);
      return s.size;
    }, id);
    const obsColours = await canvasColours('obs');
    assert.ok(obsColours > 8, `the policy image has only ${obsColours} colours`);
    const wristColours = await canvasColours('wrist');
    assert.ok(wristColours > 3, `the wrist view has only ${wristColours} colours`);

    // Hold W (forward, +x) and R (up, +z) for 20 ticks (a second of simulated time, however long
    // the machine takes for it): the TCP moves that way.
    const before = await page.evaluate(() => Array.from(window.vlaLab.lab.proprio()));
    await page.focus('#view');
    await page.keyboard.down('KeyW');
    await page.keyboard.down('KeyR');
    await ticks(page, 20);
    await page.keyboard.up('KeyW');
    await page.keyboard.up('KeyR');
    const after = await page.evaluate(() => Array.from(window.vlaLab.lab.proprio()));
    assert.ok(after[0] - before[0] > 0.05, `x moved only ${after[0] - before[0]} m`);
    assert.ok(after[2] - before[2] > 0.05, `z moved only ${after[2] - before[2]} m`);
    assert.deepEqual(problems, []);
    assert.equal(await page.isHidden('#errors'), true, await page.textContent('#errors'));
  } finally {
    await close();
  }
});

test('with WebGPU the page draws through WebGPU, steps, and logs no errors', async () => {
  const { page, problems, close } = await openPage('', [WEBGPU]);
  try {
    assert.equal(await page.evaluate(() => document.body.dataset.ready), '1', await page.textContent('#errors'));
    assert.equal(await page.textContent('#backend'), 'WebGPU');
    await ticks(page, 3); // the scene keeps stepping (fails at LIMIT otherwise)
    assert.deepEqual(problems, []);
    assert.equal(await page.isHidden('#errors'), true, await page.textContent('#errors'));
  } finally {
    await close();
  }
});

test('the scripted pick button lifts the red cube in the page', async () => {
  const { page, problems, close } = await openPage('?seed=2');
  try {
    await page.click('#pick');
    await page.waitForFunction(() => window.vlaLab.lab.objectHeight('red_cube') > 0.12, null, { timeout: LIMIT });
    assert.deepEqual(problems, []);
  } finally {
    await close();
  }
});

test('a task from the URL loads, the expert plays it with its chain of thought, and succeeds', async () => {
  const { page, problems, close } = await openPage('?suite=goal&task=1&init=2');
  try {
    assert.equal(await page.evaluate(() => document.body.dataset.ready), '1', await page.textContent('#errors'));
    assert.equal(await page.textContent('#instruction'), 'press the button');
    await page.click('#expert');
    await page.waitForFunction(() => document.getElementById('subtask').textContent.length > 0, null, { timeout: LIMIT });
    assert.match(await page.textContent('#think'), /button \(left-front\)/);
    await page.waitForFunction(() => JSON.parse(window.vlaLab.lab.taskState()).success, null, { timeout: LIMIT });
    assert.match(await page.textContent('#verdict'), /success at tick \d+/);
    assert.match(await page.textContent('#goals'), /✓ button pressed/);
    assert.match(page.url(), /suite=goal&task=1&init=2/);
    assert.deepEqual(problems, []);
    assert.equal(await page.isHidden('#errors'), true, await page.textContent('#errors'));
  } finally {
    await close();
  }
});

for (const [kernels, args] of [['webgpu', [WEBGPU]], ['cpu', []]]) {
  test(`the trained policy plays a task in the page on the ${kernels} kernels, switchable live, with no errors`, async () => {
    const { page, problems, close } = await openPage('?suite=goal&task=8&init=0', args);
    try {
      assert.equal(await page.evaluate(() => document.body.dataset.ready), '1', await page.textContent('#errors'));
      // The weights load asynchronously, the selected decoder's first; the others when selected.
      await page.waitForFunction(() => document.body.dataset.policy === 'ready', null, { timeout: LIMIT });
      assert.deepEqual(JSON.parse(await page.evaluate(() => window.vlaLab.lab.policyState())).loaded, ['hybrid']);
      if (kernels === 'cpu') assert.equal(await page.inputValue('#kernels'), 'cpu', 'without an adapter the page falls back to the CPU kernels');
      await page.click('#play-policy');
      await page.waitForFunction(() => JSON.parse(window.vlaLab.lab.policyState()).decisions >= 2, null, { timeout: LIMIT });
      let state = JSON.parse(await page.evaluate(() => window.vlaLab.lab.policyState()));
      assert.equal(state.backend, kernels, `${await page.textContent('#policy-info')} ${await page.textContent('#errors')} gpus=${await page.evaluate(() => [...window.vlaLab.gpus.keys()].join())} kernels=${await page.inputValue('#kernels')}`);
      assert.match(state.cot, /^<think>/);
      assert.ok((await page.textContent('#think')).length > 0, 'the CoT is shown');
      assert.match(await page.textContent('#policy-info'), /ms per decision/);
      // Live switch mid-episode: Mask CoT, then the AR decoder.
      await page.selectOption('#cotmode', 'mask');
      const d0 = state.decisions;
      await page.waitForFunction((n) => JSON.parse(window.vlaLab.lab.policyState()).decisions > n + 1, d0, { timeout: LIMIT });
      state = JSON.parse(await page.evaluate(() => window.vlaLab.lab.policyState()));
      assert.equal(state.cot, '<think></think>');
      await page.selectOption('#decoder', 'ar');
      await page.waitForFunction(() => JSON.parse(window.vlaLab.lab.policyState()).cot === null, null, { timeout: LIMIT });
      assert.equal(JSON.parse(await page.evaluate(() => window.vlaLab.lab.policyState())).decoder, 'ar');
      assert.deepEqual(problems, []);
      assert.equal(await page.isHidden('#errors'), true, await page.textContent('#errors'));
      // Receding horizon, live; a bad value is reported and changes nothing.
      await page.fill('#execute', '3');
      await page.dispatchEvent('#execute', 'change');
      assert.equal(JSON.parse(await page.evaluate(() => window.vlaLab.lab.policyState())).execute, 3);
      await page.fill('#execute', '99');
      await page.dispatchEvent('#execute', 'change');
      assert.match(await page.textContent('#errors'), /invalid execute `99`/);
      assert.equal(JSON.parse(await page.evaluate(() => window.vlaLab.lab.policyState())).execute, 3);
    } finally {
      await close();
    }
  });
}

test('the reasoner searches around the playing policy live: tree, ghost, latency split, bad values refused', async () => {
  // A task the committed policy does not solve (280 ticks natively): the episode, which ends at
  // success as the CLI's does, outlasts the test's searches.
  const { page, problems, close } = await openPage('?suite=object&task=0&init=0');
  try {
    // The reasoner's files are fetched when it is first switched on, not before.
    assert.equal(await page.evaluate(() => document.body.dataset.reasoner), undefined);
    await page.waitForFunction(() => document.body.dataset.policy === 'ready', null, { timeout: LIMIT });
    await page.check('#r-on');
    await page.waitForFunction(() => document.body.dataset.reasoner === 'ready', null, { timeout: LIMIT });
    await page.click('#play-policy');
    await page.waitForFunction(() => JSON.parse(window.vlaLab.lab.reasonerState()).searches >= 2, null, { timeout: LIMIT });
    let st = JSON.parse(await page.evaluate(() => window.vlaLab.lab.reasonerState()));
    // The defaults (the search measured to help): depth 1, 4 samples of the policy's own
    // distribution and its proposal as the root's children, the gate at 0.
    assert.deepEqual([st.settings.search.expansion, st.settings.search.depth, st.settings.search.n], ['policy', 1, 4]);
    assert.equal(st.tree.parent.length, 1 + 4 + 1, 'depth 1, k 4 and the gate: the root, 4 samples and the proposal');
    assert.ok(st.tree.proposal_child != null && st.tree.chosen >= 1 && st.tree.chosen <= 5, 'the chosen child is a child of the root');
    assert.match(await page.textContent('#reasoner-info'), /policy [\d.]+ \+ world [\d.]+ \+ value [\d.]+ \+ search [\d.]+ ms/);
    assert.equal(await page.locator('#tree circle').count(), 6);
    assert.equal(await page.locator('#tree circle.chosen').count(), 1);
    // The gate: the proposal's node is marked in the tree and the verdict shown.
    await page.waitForFunction(() => document.querySelectorAll('#tree circle.proposal').length === 1 && /gate 0: the (blend ran|proposal kept)/.test(document.getElementById('reasoner-info').textContent), null, { timeout: LIMIT });
    // Clicking a node shows its imagined future.
    // (Dispatched in the page: the tree is redrawn after every search, so a located circle can be
    // replaced between locating and clicking it.)
    await page.evaluate(() => document.querySelectorAll('#tree circle')[3].dispatchEvent(new MouseEvent('click')));
    await page.waitForFunction(() => /node \d+ \(depth 1\)/.test(document.getElementById('ghost-caption').textContent), null, { timeout: LIMIT });
    // Live: depth changes mid-episode, the oracle world model too (below the root, where the
    // policy was never asked, residuals around the chosen child).
    await page.fill('#r-depth', '3');
    await page.dispatchEvent('#r-depth', 'change');
    await page.selectOption('#r-world', 'oracle');
    const n0 = st.searches;
    await page.waitForFunction((n) => { const s = JSON.parse(window.vlaLab.lab.reasonerState()); return s.searches > n + 1 && s.tree.parent.length === 1 + 3 * 4 + 1; }, n0, { timeout: LIMIT });
    st = JSON.parse(await page.evaluate(() => window.vlaLab.lab.reasonerState()));
    assert.equal(st.settings.world, 'oracle');
    assert.equal(st.error, null);
    // The gate off, live: Algorithm 1's pass, the root's children candidates only.
    await page.selectOption('#r-gate', 'off');
    await page.waitForFunction(() => { const t = JSON.parse(window.vlaLab.lab.reasonerState()).tree; return t.proposal_child == null && t.parent.length === 1 + 3 * 4; }, null, { timeout: LIMIT });
    // The iterated search, live: 8 simulations, each through the root; the tree view draws every
    // node, and the link carries the setting.
    await page.selectOption('#r-sims', '8');
    await page.waitForFunction(() => { const t = JSON.parse(window.vlaLab.lab.reasonerState()).tree; return t.sims && t.sims[0] === 8 && t.parent.length > 14; }, null, { timeout: LIMIT });
    await page.waitForFunction(() => document.querySelectorAll('#tree circle').length === JSON.parse(window.vlaLab.lab.reasonerState()).tree.parent.length, null, { timeout: LIMIT });
    assert.match(page.url(), /[?&]sims=8(&|$)/);
    assert.equal(await page.isHidden('#errors'), true, await page.textContent('#errors'));
    // A bad value is reported and changes nothing.
    await page.fill('#r-k', '0');
    await page.dispatchEvent('#r-k', 'change');
    assert.match(await page.textContent('#errors'), /k "0" is not a whole number from 1 to 16/);
    assert.equal(JSON.parse(await page.evaluate(() => window.vlaLab.lab.reasonerState())).settings.search.k, 4);
    // The Lab refuses a bad value too, naming it.
    const refused = await page.evaluate(() => { try { window.vlaLab.lab.setReasoner('{"alpha": 7}'); return ''; } catch (e) { return e.message; } });
    assert.match(refused, /invalid alpha `7`/);
    assert.deepEqual(problems, []);
  } finally {
    await close();
  }
});

test('a link carries the policy stack and the reasoner controls: the page applies them, plays, and keeps them in its URL', async () => {
  // (A task the policy does not solve in these settings: the episode is still playing when read.)
  const query = '?suite=object&task=0&init=3&cot=mask&execute=4&ensemble=0.5&kernels=cpu&play=policy&reasoner=on&alpha=0.4&depth=3&k=3&n=32&world=oracle';
  const { page, problems, close } = await openPage(query);
  try {
    await page.waitForFunction(() => document.body.dataset.policy === 'ready' && document.body.dataset.reasoner === 'ready', null, { timeout: LIMIT });
    assert.equal(await page.inputValue('#cotmode'), 'mask');
    assert.equal(await page.inputValue('#kernels'), 'cpu');
    assert.equal(await page.isChecked('#r-on'), true);
    // play=policy starts the policy once its weights are in, with the link's settings.
    await page.waitForFunction(() => JSON.parse(window.vlaLab.lab.reasonerState()).searches >= 1, null, { timeout: LIMIT });
    const ps = JSON.parse(await page.evaluate(() => window.vlaLab.lab.policyState()));
    assert.equal(ps.playing, true);
    assert.equal(ps.cot_mode, 'mask');
    assert.equal(ps.execute, 4);
    assert.equal(ps.ensemble, 0.5);
    const rs = JSON.parse(await page.evaluate(() => window.vlaLab.lab.reasonerState()));
    assert.equal(rs.settings.world, 'oracle');
    assert.equal(rs.settings.search.k, 3);
    assert.equal(rs.tree.parent.length, 1 + 3 * 3 + 1, 'depth 3, k 3 and the gate at 0 (the default): the root, k children at each of 3 levels and the proposal');
    // The URL still holds every setting (the page rewrites it from its controls).
    const search = new URLSearchParams(await page.evaluate(() => location.search));
    for (const [k, v] of new URLSearchParams(query)) assert.equal(search.get(k), v, `URL parameter ${k}`);
    // A control changed in the page is written back into the link.
    await page.selectOption('#r-expansion', 'noise');
    assert.equal(new URLSearchParams(await page.evaluate(() => location.search)).get('expansion'), 'noise');
    assert.equal(await page.isHidden('#errors'), true, await page.textContent('#errors'));
    assert.deepEqual(problems, []);
  } finally {
    await close();
  }
});

test('temporal ensembling in the page plays the episode vla-lab plays with --execute 2 --ensemble 0, hash for hash', async () => {
  const line = execFileSync(cli(), ['episode', '--policy', 'hybrid', ...DEMO_EPISODE, ...PAGE_DECODE, '--execute', '2', '--ensemble', '0'], { encoding: 'utf8' });
  const m = line.match(/success=true steps=(\d+) hash=([0-9a-f]{16})/);
  assert.ok(m, `the ensembled demo episode no longer succeeds natively: ${line}`);
  const { page, problems, close } = await openPage(`${DEMO_QUERY}&execute=2&ensemble=0&kernels=cpu&play=policy`);
  try {
    await page.waitForFunction(() => JSON.parse(window.vlaLab.lab.taskState() || 'null')?.success_at != null, null, { timeout: LIMIT });
    const ts = JSON.parse(await page.evaluate(() => window.vlaLab.lab.taskState()));
    assert.deepEqual([ts.success_at, ts.success_hash], [Number(m[1]), m[2]], 'the page\'s ensembled episode is not the CLI\'s');
    const ps = JSON.parse(await page.evaluate(() => window.vlaLab.lab.policyState()));
    assert.deepEqual([ps.execute, ps.ensemble], [2, 0]);
    assert.deepEqual(problems, []);
  } finally {
    await close();
  }
});

test('mean decoding in the page plays the episode vla-lab plays with --action-decode mean, hash for hash, on the CPU engine', async () => {
  const line = execFileSync(cli(), ['episode', '--policy', 'hybrid', ...DEMO_EPISODE, '--action-decode', 'mean'], { encoding: 'utf8' });
  const m = line.match(/success=true steps=(\d+) hash=([0-9a-f]{16})/);
  assert.ok(m, `the mean-decoded demo episode no longer succeeds natively: ${line}`);
  // No kernels parameter: where the browser has an adapter the Lab still decides on the CPU
  // engine (a mean of the kernels' logits would not be the CPU's to the bit).
  const { page, problems, close } = await openPage(`${DEMO_QUERY}&decode=mean&play=policy`);
  try {
    await page.waitForFunction(() => JSON.parse(window.vlaLab.lab.taskState() || 'null')?.success_at != null, null, { timeout: LIMIT });
    const ts = JSON.parse(await page.evaluate(() => window.vlaLab.lab.taskState()));
    assert.deepEqual([ts.success_at, ts.success_hash], [Number(m[1]), m[2]], 'the page\'s mean-decoded episode is not the CLI\'s');
    const ps = JSON.parse(await page.evaluate(() => window.vlaLab.lab.policyState()));
    assert.deepEqual([ps.action_decode, ps.backend], ['mean', 'cpu']);
    assert.match(await page.textContent('#policy-info'), /mean actions/);
    assert.equal(new URLSearchParams(await page.evaluate(() => location.search)).get('decode'), 'mean');
    assert.deepEqual(problems, []);
  } finally {
    await close();
  }
});

test('the RL-aligned weights: from the link and switched live, the page plays vla-lab\'s episode with --weights, hash for hash, and its evaluation records the file', async () => {
  const RL = 'assets/policy/hybrid-rl/weights.bin';
  const episode = (extra) => {
    const line = execFileSync(cli(), ['episode', '--policy', 'hybrid', ...extra, ...DEMO_EPISODE, ...PAGE_DECODE], { encoding: 'utf8', cwd: ROOT });
    const m = line.match(/success=true steps=(\d+) hash=([0-9a-f]{16})/);
    assert.ok(m, `the demo episode no longer succeeds natively with ${extra.join(' ') || 'the SFT weights'}: ${line}`);
    return [Number(m[1]), m[2]];
  };
  const [rl, sft] = [episode(['--weights', RL]), episode([])];
  assert.notDeepEqual(rl, sft, 'the two weight files play the demo identically: the test would not tell them apart');
  const { page, problems, close, url } = await openPage(`${DEMO_QUERY}&weights=rl&kernels=cpu&play=policy`);
  const played = async () => {
    await page.waitForFunction(() => JSON.parse(window.vlaLab.lab.taskState() || 'null')?.success_at != null, null, { timeout: LIMIT });
    const ts = JSON.parse(await page.evaluate(() => window.vlaLab.lab.taskState()));
    return [ts.success_at, ts.success_hash];
  };
  try {
    assert.deepEqual(await played(), rl, 'the page\'s episode with the RL-aligned weights is not the CLI\'s');
    assert.equal(await page.inputValue('#weights'), 'rl');
    assert.match(await page.textContent('#policy-info'), /hybrid \(RL-aligned\)/);
    assert.match(page.url(), /weights=rl/, 'the link keeps the weights');
    assert.ok(await page.evaluate(() => performance.getEntriesByType('resource').some((e) => e.name.endsWith('/policy/hybrid-rl/weights.bin'))));
    // Live back to SFT, then the same task from its initial state: the SFT episode.
    await page.selectOption('#weights', 'sft');
    await page.waitForFunction(() => performance.getEntriesByType('resource').some((e) => e.name.endsWith('/policy/hybrid/weights.bin')), null, { timeout: LIMIT });
    await page.waitForFunction(() => !new URL(location.href).searchParams.has('weights'), null, { timeout: LIMIT });
    await page.goto(`${url}${DEMO_QUERY}&kernels=cpu&play=policy`);
    await page.waitForFunction(() => document.body.dataset.ready, null, { timeout: LIMIT });
    assert.deepEqual(await played(), sft, 'the SFT episode after the switch is not the CLI\'s');
    // The weights select applies to the hybrid only.
    await page.selectOption('#decoder', 'ar');
    await page.waitForFunction(() => document.getElementById('weights').disabled, null, { timeout: LIMIT });
    // An evaluation with the RL-aligned weights: the command names the file, the report records it
    // as vla-lab eval's does, episode for episode.
    await page.goto(`${url}?weights=rl&eval=1&esuite=goal&etasks=2&ek=2&eseed=0&kernels=cpu`);
    await page.waitForFunction(() => document.body.dataset.ready, null, { timeout: LIMIT });
    await page.waitForFunction(() => window.vlaLab.evaluation.lastReport, null, { timeout: LIMIT });
    assert.match(await page.textContent('#e-cli'), new RegExp(`--policy hybrid --weights assets/policy/hybrid-rl/weights\\.bin --cot full ${PAGE_DECODE_FLAG} --suite goal --task 2 --episodes-per-task 2 --seed 0`));
    const web = JSON.parse(await page.evaluate(() => window.vlaLab.evaluation.lastReport));
    assert.equal(web.settings.extra.weights, RL);
    assertCliReport(web, ['--policy', 'hybrid', '--weights', RL, '--cot', 'full', ...PAGE_DECODE, '--suite', 'goal', '--task', '2', '--episodes-per-task', '2', '--seed', '0'], 'RL-aligned');
    assert.deepEqual(problems, []);
  } finally {
    await close();
  }
});

test('a bad URL parameter is reported in the page, which keeps running', async () => {
  const { page, problems, close } = await openPage('?seed=banana');
  try {
    assert.equal(await page.evaluate(() => document.body.dataset.ready), '1');
    const msg = await page.textContent('#errors');
    assert.match(msg, /seed="banana" is not a whole number/);
    await ticks(page, 3); // the scene keeps stepping (fails at LIMIT otherwise)
    assert.deepEqual(problems, []);
  } finally {
    await close();
  }
});

// The native CLI (the debug build `cargo test` leaves; .ci/test sets VLA_BIN to it).
function cli() {
  const bin = process.env.VLA_BIN || join(process.env.CARGO_TARGET_DIR || join(homedir(), '.cache/vla-lab/target'), 'debug/vla-lab');
  assert.ok(existsSync(bin), `the native CLI is missing at ${bin}: run cargo build (or set VLA_BIN)`);
  return bin;
}

// Runs `vla-lab eval ARGS --threads 1 --json …` and checks that the page's report `web` has its
// episodes (outcomes, steps, hashes) and its settings (the thread count aside).
function assertCliReport(web, args, what) {
  const out = join(mkdtempSync(join(tmpdir(), 'vla-eval-')), 'report.json');
  execFileSync(cli(), ['eval', ...args, '--threads', '1', '--json', out], { stdio: 'pipe', cwd: ROOT });
  const native = JSON.parse(readFileSync(out, 'utf8'));
  const strip = (r) => r.per_episode.map(({ seconds, ...rest }) => rest);
  assert.deepEqual(strip(web), strip(native), `${what}: the page's episodes differ from vla-lab eval's`);
  assert.deepEqual({ ...web.settings, threads: 1 }, { ...native.settings, threads: 1 }, `${what}: the settings differ`);
  return native;
}

test('the page runs under a strict Content-Security-Policy: header set, no violation, nothing from another origin', async () => {
  const { page, problems, close } = await openPage('?suite=goal&task=1&init=0');
  try {
    assert.equal(page.__csp, CSP);
    assert.doesNotMatch(CSP, /'unsafe-eval'|'unsafe-inline'/, 'only wasm-unsafe-eval is allowed');
    await page.waitForFunction(() => document.body.dataset.policy === 'ready', null, { timeout: LIMIT });
    await page.check('#r-on');
    await page.waitForFunction(() => document.body.dataset.reasoner === 'ready', null, { timeout: LIMIT });
    await ticks(page, 5);
    assert.deepEqual(await page.evaluate(() => window.__cspViolations), []);
    assert.equal(await page.isHidden('#errors'), true, await page.textContent('#errors'));
    assert.deepEqual(problems, []);
  } finally {
    await close();
  }
});

test('an evaluation in the worker: progress, a responsive page, cancel, and a report equal to the CLI\'s', async () => {
  // eval=1 in the link starts it once the weights are in: goal tasks 0 and 1, 3 episodes each.
  const { page, problems, close } = await openPage('?eval=1&esuite=goal&etasks=0,1&ek=3&eseed=0&kernels=cpu');
  try {
    await page.waitForFunction(() => document.body.dataset.evaluating === '1', null, { timeout: LIMIT });
    // The page stays responsive while the worker runs: the scene steps and a control responds.
    await ticks(page, 3);
    const before = await page.textContent('#pause');
    await page.click('#pause');
    assert.notEqual(await page.textContent('#pause'), before, 'the pause button did not respond during the evaluation');
    await page.waitForFunction(() => document.body.dataset.evaluating === '' && window.vlaLab.evaluation.lastReport, null, { timeout: LIMIT });
    const web = JSON.parse(await page.evaluate(() => window.vlaLab.evaluation.lastReport));
    assert.equal(web.per_episode.length, 6);
    assert.match(await page.textContent('#e-progress-text'), /6 episodes in/);
    assert.equal(await page.locator('#e-table tbody tr').count(), 2 + 1 + 1, 'two task rows, the suite row, the average');
    // The same run natively: the command the panel shows.
    const cmd = await page.textContent('#e-cli');
    assert.match(cmd, new RegExp(`--policy hybrid --cot full ${PAGE_DECODE_FLAG} --suite goal --task 0,1 --episodes-per-task 3 --seed 0`));
    const out = join(mkdtempSync(join(tmpdir(), 'vla-eval-')), 'report.json');
    execFileSync(cli(), ['eval', '--policy', 'hybrid', '--cot', 'full', ...PAGE_DECODE, '--suite', 'goal', '--task', '0,1', '--episodes-per-task', '3', '--seed', '0', '--threads', '1', '--json', out], { stdio: 'pipe' });
    const native = JSON.parse(readFileSync(out, 'utf8'));
    const strip = (r) => r.per_episode.map(({ seconds, ...rest }) => rest);
    assert.deepEqual(strip(web), strip(native), 'the worker\'s episodes differ from vla-lab eval\'s');
    const settings = (r) => ({ ...r.settings, threads: 1 });
    assert.deepEqual(settings(web), settings(native));
    assert.deepEqual(web.per_task, native.per_task);
    assert.deepEqual(web.per_suite, native.per_suite);
    // The finished run is drawn: one bar per suite plus the average.
    assert.equal(await page.locator('#e-plot rect').count(), 2);
    // Watch: a task row replays its first episode of the run live, hash for hash.
    // The report's first episode of task 1, whatever order the workers finished their episodes in.
    const ep = web.per_episode.find((e) => e.task === 1);
    const watchTitle = await page.getAttribute('#e-table tbody tr:nth-child(2) button.watch', 'title');
    assert.match(watchTitle, new RegExp(`initial state ${ep.init}, seed 0\\)`), 'the watch button does not play the report\'s first episode of the task');
    await page.click('#e-table tbody tr:nth-child(2) button.watch');
    await page.waitForFunction((t) => JSON.parse(window.vlaLab.lab.taskState() || 'null')?.task === t, `goal 1 init ${ep.init}`, { timeout: LIMIT });
    if (ep.success) {
      await page.waitForFunction(() => JSON.parse(window.vlaLab.lab.taskState()).success_at != null, null, { timeout: LIMIT });
      const ts = JSON.parse(await page.evaluate(() => window.vlaLab.lab.taskState()));
      assert.deepEqual([ts.success_at, ts.success_hash], [ep.steps, ep.hash], 'the watched episode is not the report\'s');
    }
    // Cancel: a longer run stops between episodes and keeps what it finished.
    await page.fill('#e-tasks', '');
    await page.click('#e-run');
    await page.waitForFunction(() => Number(document.getElementById('e-progress').value) >= 1, null, { timeout: LIMIT });
    await page.click('#e-cancel');
    await page.waitForFunction(() => document.body.dataset.evaluating === '', null, { timeout: LIMIT });
    assert.match(await page.textContent('#e-progress-text'), /cancelled after \d+ episodes/);
    assert.equal(await page.isHidden('#errors'), true, await page.textContent('#errors'));
    assert.deepEqual(problems, []);
  } finally {
    await close();
  }
});

test('with a WebGPU adapter the evaluation worker decides on the WebGPU kernels, says so, and writes the CLI\'s report', async () => {
  const { page, problems, close } = await openPage('?eval=1&esuite=goal&etasks=1&ek=2&eseed=0&cot=mask', [WEBGPU]);
  try {
    await page.waitForFunction(() => window.vlaLab.evaluation.lastReport, null, { timeout: LIMIT });
    assert.equal(await page.inputValue('#kernels'), 'webgpu', 'the page itself has no adapter: the test would not reach the worker\'s GPU path');
    assert.match(await page.textContent('#e-progress-text'), /2 episodes in .* the WebGPU kernels/);
    const web = JSON.parse(await page.evaluate(() => window.vlaLab.evaluation.lastReport));
    assertCliReport(web, ['--policy', 'hybrid', '--cot', 'mask', ...PAGE_DECODE, '--suite', 'goal', '--task', '1', '--episodes-per-task', '2', '--seed', '0'], 'the GPU worker');
    assert.equal(await page.isHidden('#errors'), true, await page.textContent('#errors'));
    assert.deepEqual(problems, []);
  } finally {
    await close();
  }
});

test('an evaluation under a perturbation from the link: the worker\'s report is vla-lab eval\'s with the same flag, and the link keeps it', async () => {
  const { page, problems, close } = await openPage('?eval=1&esuite=goal&etasks=1&ek=2&eseed=0&joint_limit_scale=0.7&kernels=cpu');
  try {
    await page.waitForFunction(() => window.vlaLab.evaluation.lastReport, null, { timeout: LIMIT });
    assert.match(await page.textContent('#e-cli'), /--episodes-per-task 2 --seed 0 --joint-limit-scale 0\.7 /);
    assert.equal(await page.inputValue('#e-joint_limit_scale'), '0.7');
    assert.equal(await page.evaluate(() => document.getElementById('e-perturb').open), true, 'the link\'s perturbation is shown');
    assert.match(page.url(), /joint_limit_scale=0\.7/);
    const web = JSON.parse(await page.evaluate(() => window.vlaLab.evaluation.lastReport));
    assert.equal(web.settings.perturbation.joint_limit_scale, 0.7);
    assertCliReport(web, ['--policy', 'hybrid', '--cot', 'full', ...PAGE_DECODE, '--suite', 'goal', '--task', '1', '--episodes-per-task', '2', '--seed', '0', '--joint-limit-scale', '0.7'], 'perturbed');
    // A value out of range is named and nothing runs.
    await page.fill('#e-joint_limit_scale', '0.05');
    await page.click('#e-run');
    assert.match(await page.textContent('#errors'), /joint limit scale "0\.05" is not a number from 0\.2 to 1/);
    assert.equal(await page.evaluate(() => document.body.dataset.evaluating), '');
    assert.deepEqual(problems, []);
  } finally {
    await close();
  }
});

test('loaded reports are plotted and compared; a malformed or foreign file is reported and nothing is lost', async () => {
  const { page, problems, close } = await openPage('');
  try {
    const ep = (task, init, success) => ({ suite: 'goal', task, init, seed: 1, success, steps: 10, seconds: 0.1, hash: '00' });
    const report = (name, wins) => ({ per_episode: [0, 1, 2, 3].map((i) => ep(1, i, i < wins)), settings: { policy: name, extra: {} } });
    await page.setInputFiles('#e-load', [
      { name: 'a.json', mimeType: 'application/json', buffer: Buffer.from(JSON.stringify(report('hybrid-full', 1))) },
      { name: 'b.json', mimeType: 'application/json', buffer: Buffer.from(JSON.stringify(report('hybrid-mask', 3))) },
    ]);
    await page.waitForFunction(() => document.querySelectorAll('#e-plot rect').length === 4, null, { timeout: LIMIT });
    assert.match(await page.textContent('#e-compare'), /b\.json − a\.json: \+50\.0 points .* over 4 shared episodes; 2 won, 0 lost/);
    await page.setInputFiles('#e-load', [
      { name: 'broken.json', mimeType: 'application/json', buffer: Buffer.from('{"per_episode": [') },
      { name: 'foreign.json', mimeType: 'application/json', buffer: Buffer.from('{"hello": "world"}') },
    ]);
    await page.waitForFunction(() => document.getElementById('errors').textContent.includes('foreign.json'), null, { timeout: LIMIT });
    const errors = await page.textContent('#errors');
    assert.match(errors, /broken\.json is not JSON/);
    assert.match(errors, /foreign\.json is not an evaluation report: no per_episode list/);
    assert.equal(await page.locator('#e-plot rect').count(), 4, 'the loaded reports stay');
    // A committed report from the menu (results/page/): all four suites and the average.
    await page.evaluate(() => { document.getElementById('evaluate').open = true; });
    await page.waitForFunction(() => document.getElementById('e-committed').options.length > 1, null, { timeout: LIMIT });
    await page.selectOption('#e-committed', '0');
    await page.click('#e-committed-load');
    await page.waitForFunction(() => document.querySelectorAll('#e-plot rect').length === 4 + 5, null, { timeout: LIMIT });
    assert.match(await page.textContent('#e-legend'), /eval_hybrid_full_mean-bin-decode\.json: hybrid-full · full CoT · mean-bin actions · 400 ep/);
    assert.deepEqual(problems, []);
  } finally {
    await close();
  }
});

test('embedded: the host drives the page by postMessage and hears its events; other origins are ignored and said so', async () => {
  // The host is another origin of the same server (localhost vs 127.0.0.1), framing the lab.
  let hostOrigin = null;
  const extra = (path) => (path === '/host.html'
    ? { type: 'text/html', body: `<!doctype html><title>host</title><link rel="icon" href="data:,"><iframe id="lab" width="900" height="700" src="${hostOrigin.lab}?embed=1&host=${encodeURIComponent(hostOrigin.host)}"></iframe>` }
    : null);
  const { page, problems, close, url } = await openPage('?embed=1', [], extra);
  try {
    const port = new URL(url).port;
    hostOrigin = { lab: url, host: `http://localhost:${port}` };
    // A message from an origin the page was not told to trust: ignored, said so, nothing changes.
    const paused = await page.textContent('#pause');
    await page.evaluate(() => window.postMessage({ vla: 1, type: 'pause' }, '*'));
    await page.waitForFunction(() => document.getElementById('errors').textContent.includes('ignored a message'), null, { timeout: LIMIT });
    assert.match(await page.textContent('#errors'), /ignored a message from http:\/\/127\.0\.0\.1:\d+: this page trusts no host/);
    assert.equal(await page.textContent('#pause'), paused);
    // Embedded: only the view and the compact strip show.
    assert.equal(await page.isVisible('#view'), true);
    assert.equal(await page.isVisible('#evaluate'), false);
    assert.equal(await page.isVisible('.reasoner'), false);

    await page.goto(`${hostOrigin.host}/host.html`);
    await page.evaluate(() => {
      window.events = [];
      addEventListener('message', (e) => window.events.push({ origin: e.origin, ...e.data }));
    });
    const frame = await (await page.waitForSelector('#lab')).contentFrame();
    await frame.waitForFunction(() => document.body.dataset.ready === '1' && document.body.dataset.policy === 'ready', null, { timeout: LIMIT });
    const send = (m) => page.evaluate((msg) => document.getElementById('lab').contentWindow.postMessage({ vla: 1, ...msg }, '*'), m);
    const waitEvent = (pred) => page.waitForFunction(pred, null, { timeout: LIMIT });
    await send({ type: 'loadTask', suite: 'goal', task: 1, init: 2, id: 1 });
    await waitEvent(() => window.events.some((e) => e.type === 'ack' && e.id === 1));
    await send({ type: 'settings', settings: { cot: 'mask', execute: 4 }, id: 2 });
    await waitEvent(() => window.events.some((e) => e.type === 'ack' && e.id === 2));
    await send({ type: 'settings', settings: { alpha: 7 }, id: 3 });
    await waitEvent(() => window.events.some((e) => e.type === 'refused' && e.id === 3));
    await send({ type: 'state', id: 4 });
    await waitEvent(() => window.events.some((e) => e.type === 'state' && e.id === 4));
    const state = await page.evaluate(() => window.events.find((e) => e.type === 'state').state);
    assert.deepEqual(state.task, { suite: 'goal', task: 1, init: 2 });
    assert.equal(state.cot, 'mask');
    assert.equal(state.execute, 4);
    assert.equal(state.alpha, 0.6, 'the refused α changed nothing');
    // Play the expert: the episode's end comes to the host with its outcome and hash.
    await send({ type: 'play', who: 'expert', id: 5 });
    await waitEvent(() => window.events.some((e) => e.type === 'episodeEnd'));
    const end = await page.evaluate(() => window.events.find((e) => e.type === 'episodeEnd'));
    assert.equal(end.success, true);
    assert.match(end.hash, /^[0-9a-f]{16}$/);
    const origins = await page.evaluate(() => [...new Set(window.events.map((e) => e.origin))]);
    assert.deepEqual(origins, [new URL(url).origin], 'events come from the lab, to this host only');
    assert.match(await frame.textContent('#errors'), /alpha="7"/);
    assert.deepEqual(problems, []);
  } finally {
    await close();
  }
});

test('the first download is the module and its shell (at most 2 MB gzipped); the weights and the reasoner come when needed', async () => {
  const { page, problems, close } = await openPage('');
  try {
    await page.waitForFunction(() => document.body.dataset.policy === 'ready', null, { timeout: LIMIT });
    const { entries, readyMs } = await page.evaluate(() => ({
      entries: performance.getEntriesByType('resource').map((e) => ({ path: new URL(e.name).pathname, start: e.startTime })),
      readyMs: Number(document.body.dataset.readyMs),
    }));
    // gzipped as the size budget counts it (tests-node/size.test.mjs); the page itself is fetched first.
    const gz = (path) => gzipSync(readFileSync(join(DIST, path === '/' ? 'index.html' : path.slice(1))), { level: 9 }).length;
    const initial = [{ path: '/', start: 0 }, ...entries.filter((e) => e.start < readyMs)];
    const initialBytes = initial.reduce((a, e) => a + gz(e.path), 0);
    assert.ok(initial.every((e) => !/^\/(policy|reasoner)\//.test(e.path)), `weights fetched before the page was interactive: ${initial.map((e) => e.path)}`);
    const later = entries.filter((e) => e.start >= readyMs).map((e) => e.path);
    assert.ok(later.includes('/policy/hybrid/weights.bin'), `the demo's decoder was not fetched: ${later}`);
    assert.ok(!later.some((p) => /^\/policy\/(ar|ar-cot|hybrid-rl)\/|^\/reasoner\//.test(p)), `fetched before it was needed: ${later}`);
    const weights = gz('/policy/hybrid/weights.bin');
    console.log(`page load: interactive at ${readyMs} ms; initial download ${(initialBytes / 1e6).toFixed(2)} MB gzipped in ${initial.length} files; then the hybrid weights ${(weights / 1e6).toFixed(2)} MB`);
    assert.ok(initialBytes <= 2e6, `the initial download is ${initialBytes} bytes gzipped, over 2 MB: ${initial.map((e) => e.path)}`);
    // Another decoder is fetched when selected.
    await page.selectOption('#decoder', 'ar');
    await page.waitForFunction(() => performance.getEntriesByType('resource').some((e) => e.name.endsWith('/policy/ar/weights.bin')), null, { timeout: LIMIT });
    await page.waitForFunction(() => JSON.parse(window.vlaLab.lab.policyState()).decoder === 'ar', null, { timeout: LIMIT });
    assert.deepEqual(problems, []);
  } finally {
    await close();
  }
});

test('a first visit shows the lab working: the committed policy solves the demo task as vla-lab does, framed at laptop and desktop sizes', async () => {
  // The demo episode natively: its success tick and hash.
  const line = execFileSync(cli(), ['episode', '--policy', 'hybrid', ...DEMO_EPISODE, ...PAGE_DECODE], { encoding: 'utf8' });
  const m = line.match(/success=true steps=(\d+) hash=([0-9a-f]{16})/);
  assert.ok(m, `the demo episode no longer succeeds natively (pick another in web/params.js DEMO): ${line}`);
  for (const [width, height] of [[1366, 768], [1920, 1080]]) {
    const { page, problems, close } = await openPage('');
    try {
      await page.setViewportSize({ width, height });
      await page.waitForFunction(() => JSON.parse(window.vlaLab.lab.taskState() || 'null')?.success_at != null, null, { timeout: LIMIT });
      const ts = JSON.parse(await page.evaluate(() => window.vlaLab.lab.taskState()));
      assert.equal(ts.task, `${DEMO.suite} ${DEMO.task} init ${DEMO.init}`);
      assert.deepEqual([ts.success_at, ts.success_hash], [Number(m[1]), m[2]], 'the page\'s episode is not the CLI\'s');
      assert.match(await page.textContent('#verdict'), /success at tick/);
      // The view, the instruction, the chain of thought and the play controls fit the window.
      for (const sel of ['#view', '#instruction', '#think', '#play-policy', '#pause', '.about']) {
        const b = await page.locator(sel).boundingBox();
        assert.ok(b && b.y >= 0 && b.y + b.height <= height + 1 && b.x + b.width <= width + 1, `${sel} is outside the ${width}×${height} window: ${JSON.stringify(b)}`);
      }
      // The task's objects are in the view's pixels: the red cube, the bowl's cream and the table.
      const png = await page.locator('#view').screenshot();
      if (process.env.VLA_SCREENSHOT_DIR) await page.screenshot({ path: join(process.env.VLA_SCREENSHOT_DIR, `first-visit-${width}x${height}.png`) });
      const counts = await page.evaluate(async (b64) => {
        const img = await createImageBitmap(new Blob([Uint8Array.from(atob(b64), (c) => c.charCodeAt(0))], { type: 'image/png' }));
        const c = new OffscreenCanvas(img.width, img.height).getContext('2d');
        c.drawImage(img, 0, 0);
        const d = c.getImageData(0, 0, img.width, img.height).data;
        let red = 0, table = 0;
        for (let i = 0; i < d.length; i += 4) {
          const [r, g, b] = [d[i], d[i + 1], d[i + 2]];
          if (r > 140 && g < 60 && b < 60) red++;
          if (r > 100 && r < 170 && g > 70 && g < 120 && b > 40 && b < 90 && r - b > 40) table++;
        }
        return { red, table, total: d.length / 4 };
      }, png.toString('base64'));
      assert.ok(counts.red > 40, `the red cube is not in the view (${counts.red} red pixels)`);
      // The share depends on where the episode leaves the arm, which hides some of the table: at
      // least 20 % with the earlier default, 19.7 % at 1366×768 with the 9-epoch one, whose
      // screenshots show the workspace framed as before (the framing code is unchanged).
      assert.ok(counts.table > 0.15 * counts.total, `the table fills only ${counts.table} of ${counts.total} pixels: the workspace is not framed`);
      assert.match(await page.textContent('#policy-info'), /CPU engine|ms per decision/);
      assert.doesNotMatch(await page.textContent('#policy-info'), /not requested/, 'the raw adapter error belongs behind the toggle');
      assert.deepEqual(problems, []);
    } finally {
      await close();
    }
  }
});

test('an α sweep in the page: the policy alone and the reasoner at α = 1 and 0.2 on the same episodes; α = 1 is the policy alone, hash for hash', async () => {
  const { page, problems, close } = await openPage('?suite=goal&task=1&init=0&kernels=cpu&paused=1');
  try {
    // The reasoner is off: the sweep fetches its files itself before its reasoner runs.
    await page.waitForFunction(() => document.body.dataset.policy === 'ready', null, { timeout: LIMIT });
    await page.evaluate(() => { document.getElementById('evaluate').open = true; });
    await page.selectOption('#e-suite', 'goal');
    await page.fill('#e-tasks', '1');
    await page.fill('#e-k', '2');
    await page.fill('#e-alphas', '1, 0.2');
    await page.click('#e-sweep-run');
    await page.waitForFunction(() => document.getElementById('e-progress-text').textContent.startsWith('α sweep done'), null, { timeout: LIMIT });
    const { alone, runs } = await page.evaluate(() => window.vlaLab.evaluation.sweepReports);
    assert.deepEqual(runs.map((r) => r.alpha), [1, 0.2]);
    assert.equal(runs[0].report.settings.extra.alpha, '1');
    assert.deepEqual(runs[0].report.per_episode.map((e) => e.hash), alone.per_episode.map((e) => e.hash), 'α = 1 changed a trajectory');
    assert.equal(alone.settings.extra.reasoner, undefined, 'the first run is the policy alone');
    assert.equal(await page.locator('#e-sweep circle').count(), 2);
    assert.equal(await page.locator('#e-sweep line.alone').count(), 1);
    assert.match(await page.textContent('#e-sweep-rows'), /α 1: .* paired Δ vs the policy alone \+0\.0 \(0\.0…0\.0\) over 2 episodes/);
    assert.equal(await page.isHidden('#errors'), true, await page.textContent('#errors'));
    assert.deepEqual(problems, []);
  } finally {
    await close();
  }
});

test('an ablation sweep in the page (Fig. 6): the runs and hashes of vla-lab sweep ablation, a bar per run', async () => {
  const out = join(mkdtempSync(join(tmpdir(), 'vla-sweep-')), 'sweep.json');
  execFileSync(cli(), ['sweep', 'ablation', '--policy', 'hybrid', ...PAGE_DECODE, '--suite', 'goal', '--task', '1', '--episodes-per-task', '2', '--seed', '0', '--threads', '1', '--json', out], { stdio: 'pipe' });
  const native = JSON.parse(readFileSync(out, 'utf8'));
  const { page, problems, close } = await openPage('?kernels=cpu&paused=1');
  try {
    await page.waitForFunction(() => document.body.dataset.policy === 'ready', null, { timeout: LIMIT });
    await page.evaluate(() => { document.getElementById('evaluate').open = true; });
    await page.selectOption('#e-suite', 'goal');
    await page.fill('#e-tasks', '1');
    await page.fill('#e-k', '2');
    await page.click('#e-ablate-run');
    await page.waitForFunction(() => document.getElementById('e-progress-text').textContent.startsWith('ablation sweep done'), null, { timeout: LIMIT });
    const { alone, runs } = await page.evaluate(() => window.vlaLab.evaluation.sweepReports);
    assert.deepEqual(runs.map((r) => r.label), ['reasoner', 'expansion=kde', 'value=token', 'world=oracle']);
    assert.deepEqual(native.runs.map((r) => r.name), ['policy', 'reasoner', 'expansion=kde', 'value=token', 'world=oracle']);
    const hashes = [alone, ...runs.map((r) => r.report)].map((r) => r.per_episode.map((e) => e.hash));
    assert.deepEqual(hashes, native.runs.map((r) => r.hashes), 'the page\'s ablation runs are not vla-lab sweep ablation\'s');
    assert.equal(await page.locator('#e-sweep rect').count(), 5);
    assert.match(await page.textContent('#e-sweep-rows'), /world=oracle: .* paired Δ vs the policy alone .* over 2 episodes/);
    assert.equal(await page.isHidden('#errors'), true, await page.textContent('#errors'));
    assert.deepEqual(problems, []);
  } finally {
    await close();
  }
});

test('Record writes the view with the instruction and the chain of thought to a WebM video', async () => {
  const { page, problems, close } = await openPage('?suite=goal&task=1&init=0&play=expert');
  try {
    await page.click('#record');
    assert.equal(await page.textContent('#record'), 'Stop recording');
    await ticks(page, 20);
    const download = page.waitForEvent('download', { timeout: LIMIT });
    await page.click('#record');
    const d = await download;
    assert.equal(d.suggestedFilename(), 'goal-1-init0.webm');
    await page.waitForFunction(() => Number(document.body.dataset.recorded) > 1000, null, { timeout: LIMIT });
    assert.equal(await page.isHidden('#errors'), true, await page.textContent('#errors'));
    assert.deepEqual(problems, []);
  } finally {
    await close();
  }
});

test('WebGPU device loss mid-episode: the page says so, goes on on the CPU engine, and the episode ends as the CLI\'s does', async () => {
  const line = execFileSync(cli(), ['episode', '--policy', 'hybrid', ...DEMO_EPISODE, ...PAGE_DECODE], { encoding: 'utf8' });
  const m = line.match(/success=true steps=(\d+) hash=([0-9a-f]{16})/);
  assert.ok(m, line);
  const { page, problems, close } = await openPage(`${DEMO_QUERY}&play=policy&kernels=webgpu`, [WEBGPU]);
  try {
    await page.waitForFunction(() => JSON.parse(window.vlaLab.lab.policyState()).decisions >= 2, null, { timeout: LIMIT });
    const ps = JSON.parse(await page.evaluate(() => window.vlaLab.lab.policyState()));
    assert.equal(ps.backend, 'webgpu', 'the policy did not start on the WebGPU kernels');
    // Destroy the device between two decisions (loseDevice refuses while one runs).
    await page.waitForFunction(() => {
      try { window.vlaLab.gpus.get('hybrid').loseDevice(); return true; } catch { return false; }
    }, null, { timeout: LIMIT, polling: 5 });
    await page.waitForFunction(() => JSON.parse(window.vlaLab.lab.taskState()).success_at != null, null, { timeout: LIMIT });
    const ts = JSON.parse(await page.evaluate(() => window.vlaLab.lab.taskState()));
    assert.deepEqual([ts.success_at, ts.success_hash], [Number(m[1]), m[2]], 'the episode did not go on as it would have');
    assert.match(await page.textContent('#errors'), /The WebGPU kernels failed \(.*lost.*\); the policy goes on on the CPU engine/);
    assert.equal(await page.inputValue('#kernels'), 'cpu');
    assert.match(await page.evaluate(() => window.vlaLab.gpus.get('hybrid').lost || ''), /Destroyed|Unknown/, 'the device\'s lost promise was not handled');
    assert.equal(JSON.parse(await page.evaluate(() => window.vlaLab.lab.policyState())).backend, 'cpu');
    assert.deepEqual(problems, []);
  } finally {
    await close();
  }
});

test('the reasoner\'s leaves on the WebGPU kernels: a live episode with the reasoner on is vla-lab eval --reasoner on\'s, hash for hash', async () => {
  // The demo task's first evaluation episode with the reasoner at its defaults, natively.
  const out = join(mkdtempSync(join(tmpdir(), 'vla-eval-')), 'report.json');
  execFileSync(cli(), ['eval', '--policy', 'hybrid', '--cot', 'full', ...PAGE_DECODE, '--reasoner', 'on', '--suite', DEMO.suite, '--task', String(DEMO.task), '--episodes-per-task', '1', '--seed', '0', '--threads', '1', '--json', out], { stdio: 'pipe', cwd: ROOT });
  const ep = JSON.parse(readFileSync(out, 'utf8')).per_episode[0];
  assert.ok(ep.success, `the reasoner's demo-task episode no longer succeeds natively: ${JSON.stringify(ep)}`);
  // Paused at the task's initial state until the weights, the reasoner and its WebGPU leaves are in.
  const { page, problems, close } = await openPage(`?suite=${DEMO.suite}&task=${DEMO.task}&init=${ep.init}&kernels=webgpu&reasoner=on&paused=1`, [WEBGPU]);
  try {
    await page.waitForFunction(() => document.body.dataset.policy === 'ready' && document.body.dataset.reasoner === 'ready', null, { timeout: LIMIT });
    await page.click('#play-policy');
    await page.waitForFunction(() => JSON.parse(window.vlaLab.lab.taskState() || 'null')?.success_at != null, null, { timeout: LIMIT });
    const ts = JSON.parse(await page.evaluate(() => window.vlaLab.lab.taskState()));
    assert.deepEqual([ts.success_at, ts.success_hash], [ep.steps, ep.hash], 'the page\'s reasoner episode is not the CLI\'s');
    const st = JSON.parse(await page.evaluate(() => window.vlaLab.lab.reasonerState()));
    // Every search was handed to the WebGPU leaves: taken, or set aside near a tie and made
    // again on the CPU; some were taken.
    assert.equal(st.searches_webgpu + st.searches_researched, st.searches, JSON.stringify(st));
    assert.ok(st.searches_webgpu >= 1, `no search was taken from the WebGPU leaves: ${JSON.stringify(st)}`);
    assert.equal(JSON.parse(await page.evaluate(() => window.vlaLab.lab.policyState())).backend, 'webgpu');
    assert.match(await page.textContent('#reasoner-info'), /searches \(\d+ on the WebGPU leaves/);
    assert.deepEqual(problems, []);
  } finally {
    await close();
  }
});

test('bench decode on the page\'s WebGPU kernels: the CLI\'s lines, one submission per Mask-CoT decision, the ratios last', async () => {
  const { page, problems, close } = await openPage('?paused=1', [WEBGPU]);
  try {
    const out = await page.evaluate(async () => {
      const m = await import('/vla-lab.js');
      const bytes = async (name) => new Uint8Array(await (await fetch(`policy/${name}/weights.bin`)).arrayBuffer());
      return m.benchDecodeGpu(await bytes('hybrid'), await bytes('ar'), await bytes('ar-cot'), 1);
    });
    const lines = out.split('\n');
    assert.match(lines[0], /^bench decode \(wasm, WebGPU kernels on .*\): 1 decisions each/);
    assert.match(out, /submissions per decision \(each with one read-back\): hybrid mask-cot 1\.0, full-cot \d+\.\d, ar 56\.0, ar-cot \d+\.\d/);
    assert.match(lines[lines.length - 1], /^mask_cot_over_ar=\d+\.\d{3} full_cot_over_ar_cot=\d+\.\d{3}$/);
    assert.deepEqual(problems, []);
  } finally {
    await close();
  }
});

test('a truncated weight file and a missing reasoner file: each named in the page, the rest working', async () => {
  const good = readFileSync(new URL('../dist/policy/hybrid/weights.bin', import.meta.url));
  const extra = (path) => {
    if (path === '/policy/hybrid/weights.bin') return { type: 'application/octet-stream', body: good.subarray(0, 1000) };
    if (path === '/reasoner/value.bin') return { type: 'text/html', body: 'not here', status: 404 };
    return null;
  };
  const { page, problems, close } = await openPage('?suite=goal&task=1&init=0&decoder=ar', [], extra);
  try {
    await page.waitForFunction(() => document.body.dataset.policy === 'ready', null, { timeout: LIMIT });
    // Each is fetched when first needed: the hybrid when selected, the reasoner when switched on.
    await page.selectOption('#decoder', 'hybrid');
    await page.waitForFunction(() => /The hybrid weights could not be loaded/.test(document.getElementById('errors').textContent), null, { timeout: LIMIT });
    assert.equal(await page.inputValue('#decoder'), 'ar', 'back to the decoder that loaded');
    await page.check('#r-on');
    await page.waitForFunction(() => ['ready', 'failed'].includes(document.body.dataset.reasoner), null, { timeout: LIMIT });
    const errors = await page.textContent('#errors');
    assert.match(errors, /The hybrid weights could not be loaded \(.*\); that decoder is unavailable/);
    assert.match(errors, /The reasoner could not be loaded \(reasoner\/value\.bin: HTTP 404\)/);
    assert.equal(await page.evaluate(() => document.body.dataset.reasoner), 'failed');
    assert.equal(await page.isDisabled('#r-on'), true);
    assert.equal(await page.evaluate(() => document.querySelector('#decoder option[value=hybrid]').disabled), true);
    // The rest works: the AR decoder plays the task.
    await page.click('#play-policy');
    await page.waitForFunction(() => JSON.parse(window.vlaLab.lab.policyState()).decisions >= 2, null, { timeout: LIMIT });
    await ticks(page, 5);
    // The browser itself logs the 404 as a console error; nothing else may.
    assert.deepEqual(problems.filter((p) => !/status of 404/.test(p)), []);
  } finally {
    await close();
  }
});
