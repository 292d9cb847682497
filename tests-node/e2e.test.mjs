// The page end to end in Debian's headless Chromium (playwright-core drives /usr/bin/chromium; no
// browser is downloaded): it loads, the 3D canvas is not blank, teleop keys move the arm, the
// scripted pick lifts the cube, and the console stays free of errors. Needs `trunk build` first
// (.ci/test does it); set VLA_SCREENSHOT=path.png to keep a screenshot.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { existsSync } from 'node:fs';
import { fileURLToPath } from 'node:url';
import { chromium } from 'playwright-core';
import { serveDir } from './static-server.mjs';

const DIST = fileURLToPath(new URL('../dist/', import.meta.url));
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

async function openPage(query = '', extraArgs = []) {
  assert.ok(existsSync(`${DIST}index.html`), 'dist/index.html is missing: run `trunk build --release` first');
  const { server, url } = await serveDir(DIST);
  const browser = await chromium.launch({ executablePath: '/usr/bin/chromium', args: [...ARGS, ...extraArgs] });
  const page = await browser.newPage({ viewport: { width: 1100, height: 760 } });
  const problems = [];
  page.on('console', (m) => {
    if (m.type() === 'error') problems.push(`console error: ${m.text()}`);
    if (m.type() === 'warning' && process.env.VLA_E2E_WARNINGS) console.log(`console warning: ${m.text()}`);
  });
  page.on('pageerror', (e) => problems.push(`page error: ${e.message}`));
  await page.goto(url + query);
  await page.waitForFunction(() => document.body.dataset.ready, null, { timeout: LIMIT });
  const close = async () => { await browser.close(); server.close(); };
  return { page, problems, close };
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
      const img = await createImageBitmap(await (await fetch(`data:image/png;base64,${b64}`)).blob());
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
      // The weights load asynchronously; the decoder options enable once they have.
      await page.waitForFunction(() => document.body.dataset.policy === 'ready', null, { timeout: LIMIT });
      assert.deepEqual(JSON.parse(await page.evaluate(() => window.vlaLab.lab.policyState())).loaded, ['hybrid', 'ar', 'ar-cot']);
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
  const { page, problems, close } = await openPage('?suite=goal&task=1&init=0');
  try {
    await page.waitForFunction(() => document.body.dataset.policy === 'ready' && document.body.dataset.reasoner === 'ready', null, { timeout: LIMIT });
    await page.check('#r-on');
    await page.click('#play-policy');
    await page.waitForFunction(() => JSON.parse(window.vlaLab.lab.reasonerState()).searches >= 2, null, { timeout: LIMIT });
    let st = JSON.parse(await page.evaluate(() => window.vlaLab.lab.reasonerState()));
    assert.equal(st.tree.parent.length, 1 + 2 * 4, 'depth 2, k 4: the root and 8 children');
    assert.ok(st.tree.chosen >= 1 && st.tree.chosen <= 4, 'the chosen child is a child of the root');
    assert.match(await page.textContent('#reasoner-info'), /policy [\d.]+ \+ world [\d.]+ \+ value [\d.]+ \+ search [\d.]+ ms/);
    assert.equal(await page.locator('#tree circle').count(), 9);
    assert.equal(await page.locator('#tree circle.chosen').count(), 1);
    // Clicking a node shows its imagined future.
    // (Dispatched in the page: the tree is redrawn after every search, so a located circle can be
    // replaced between locating and clicking it.)
    await page.evaluate(() => document.querySelectorAll('#tree circle')[5].dispatchEvent(new MouseEvent('click')));
    await page.waitForFunction(() => /node \d+ \(depth 2\)/.test(document.getElementById('ghost-caption').textContent), null, { timeout: LIMIT });
    // Live: α and depth change mid-episode, the oracle world model too.
    await page.fill('#r-depth', '3');
    await page.dispatchEvent('#r-depth', 'change');
    await page.selectOption('#r-world', 'oracle');
    const n0 = st.searches;
    await page.waitForFunction((n) => { const s = JSON.parse(window.vlaLab.lab.reasonerState()); return s.searches > n + 1 && s.tree.parent.length === 13; }, n0, { timeout: LIMIT });
    st = JSON.parse(await page.evaluate(() => window.vlaLab.lab.reasonerState()));
    assert.equal(st.settings.world, 'oracle');
    assert.equal(st.error, null);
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
  const query = '?suite=goal&task=1&init=3&cot=mask&execute=4&kernels=cpu&play=policy&reasoner=on&alpha=0.4&depth=3&k=3&n=32&world=oracle';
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
    const rs = JSON.parse(await page.evaluate(() => window.vlaLab.lab.reasonerState()));
    assert.equal(rs.settings.world, 'oracle');
    assert.equal(rs.settings.search.k, 3);
    assert.equal(rs.tree.parent.length, 1 + 3 * 3, 'depth 3, k 3: the root and k children at each of 3 levels');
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
